"""Speed against accuracy of every knob, and docs/speed-accuracy.md, in one command.

    PYTHONPATH=. python benchmarks/bench_tradeoff.py            # run every knob, write the doc
    PYTHONPATH=. python benchmarks/bench_tradeoff.py --doc-only # rewrite the doc from the saved JSON
    PYTHONPATH=. python benchmarks/bench_tradeoff.py --knobs f_tol,dt

Each knob is `jamjax bench SCENE --knob NAME` (protocols/tradeoff/): a reference run and one run
per value, each in a fresh interpreter, on a bench-sized copy of a bundled scene. Results:
benchmarks/results/tradeoff_<knob>.json and .png; the doc: docs/speed-accuracy.md.
"""

import argparse
import json
import math
import os
import pathlib
import platform
import subprocess
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
RES = ROOT / "benchmarks" / "results"
DOC = ROOT / "docs" / "speed-accuracy.md"

PLAN = [
    ("frictionless-aqs-small", "f_tol"),
    ("frictionless-aqs-small", "minimizer"),
    ("frictionless-aqs-small", "neighbor"),
    ("frictionless-aqs-small", "samples"),
    ("frictionless-aqs-small", "samples_aqs_256"),
    ("frictionless-aqs-small", "rigidity"),
    ("frictionless-aqs-small", "aqs_dg"),
    ("frictional-rate-small", "dt"),
    ("frictional-rate-small", "dg"),
    ("frictional-rate-small", "save_every"),
    ("frictional-rate-small", "samples_rate_256"),
    ("frictional-rate-small", "frictional"),
    ("frictional-quasistatic-small", "ke_tol"),
    ("frictional-quasistatic-small", "max_relax_steps"),
    ("frictional-rate-small", "engine"),
    ("frictionless-aqs-small", "aqs_engine"),
    ("frictional-quasistatic-small", "qs_dg"),
    ("frictional-quasistatic-small", "check_every"),
    ("frictionless-aqs-small", "fire_dt_max"),
]

# a value is "accurate enough" when every measured error is within these (the AQS strain step
# of the bench is 2e-3, the finite-rate save interval 5e-3, the quasi-static step 5e-3)
TOL = {
    "err_pressure": 1e-3,
    "err_shear_stress": 1e-3,
    "err_z_nr": 0.05,
    "err_z_mu": 0.05,
    "err_largest_cluster_fraction": 0.05,
    "err_mean_shear_stress": 0.05,
    "err_jamming_strain": 5e-3,
    "err_first_plastic": 5e-3,
}

SECTION = {  # hand-written reading of each table: what to use, per bundled scene
    "fire_dt_max": "Reading: FIRE's largest time step at f_tol = 1e-12, against the reference dt_max = 0.4 at "
    "1e-13 (LAMMPS's timestep 0.1 x tmax 4, the value at which the harness runs every other AQS table on "
    "this page). 0.6 takes 5.74e4 iterations against 7.08e4 for 0.4 (0.81x) and stays on the "
    "reference's path (sigma 3.9e-9, events exact, the mean stress after jamming within 5.5e-3); 0.7 "
    "and 0.8 take 4.96e4 and 5.37e4 but end the first plastic event in another minimum (and 0.7 jams 3 "
    "steps late). Which minimum an avalanche ends in is chaotic (an earlier run of this table, from "
    "another start, had 0.4 and 0.7 leave the path and 0.6 stay on it), so the rows above 0.6 are not "
    "wrong, only another sample; what decides is cost and stability: velocity Verlet on these "
    "contacts is stable below 2 / sqrt(lambda_max) = 0.92 (lambda_max = 4.69 at phi = 0.86), at 0.9 "
    "FIRE needed ~10x the iterations at N = 2000 and once did not converge in 2e6 "
    "(benchmarks/results/aqs_dt_scan.json), and scene values above 0.85 are refused. 0.6 "
    "(`mechanics.fire_dt_max`, frictionless-aqs-small and -paper) is the largest value with a margin "
    "of 1.5 below the limit; at N = 2000 it takes 0.79x the iterations of 0.4 "
    "(docs/benchmarks-aqs.md).",
    "engine": "The DEM engine: the numba kernels run the reference's physics (errors at round-off, the events "
    "exact) at a lower cost per DEM step (compare work per dynamics second); `mechanics.engine = auto` picks "
    "them on a CPU.",
    "aqs_engine": "The FIRE engine: the numba kernel takes the reference's FIRE iterations to round-off (the work "
    "column) at a lower cost per iteration; `mechanics.engine = auto` picks it on a CPU.",
    "f_tol": "Reading (run of this commit): f_tol = 1e-12 with contact_tol = 1e-11 (the bundled defaults of "
    "frictionless-aqs-small and -paper) is the loosest row that matches the reference in every "
    "observable and event. At 1e-8 the stresses still agree to 3e-5 and the events to the step, but "
    "contact_tol = 1e-7 drops the weakest contacts and the largest rigid cluster is lost (error 0.94): "
    "rigidity needs contact_tol near 1e-11, hence f_tol <= 1e-12. At 1e-10 and 1e-6 a plastic event "
    "comes one step early and the paths part. Compare the work column (FIRE iterations), not the wall "
    "times, which the shared machine's load dominated. float32 stays refused: its reachable force "
    "tolerance is about 10 eps_32 ~ 1e-6, the row that misses the jamming strain by 0.09 and Z_NR by 4.",
    "minimizer": "Reading: FIRE at f_tol = 1e-12 matches the reference (sigma 5e-9, events exact) with 7.12e4 "
    "iterations in 24.6 s. optax L-BFGS at the same f_tol needs 3.82e4 iterations (0.54x) but 44.4 s (1.8x: "
    "each iteration is a line search of several energy and gradient evaluations), and it leaves the "
    "reference's path: sigma 0.58, Z_NR 4, cluster 0.94, a plastic event 0.012 early (it settles into "
    "another minimum). FIRE stays the minimizer of every AQS scene.",
    "neighbor": "Reading: the pair search changes only the cost, never the answer: all pairs and cell lists of "
    "skin 0.4 and 0.8 give the same errors (sigma 4-5e-9, events exact). At N = 64 all pairs is the "
    "cheapest (16.7 s against 28.2 s for skin 0.4 and 26.6 s for 0.8; 649 against 937 MB); skin 0.2 is "
    "refused (FIRE's max_step 0.1 must stay below skin / 2). `auto` (all pairs below N = 256, a cell list "
    "above) stays for the small scenes; the paper scene's N = 16384 needs the cell list: "
    "benchmarks/results/neighbors.json has all pairs at 8.6 ms an iteration against 1.2 ms for the cell "
    "list at N = 512 (batch 4), and docs/benchmarks-aqs.md 49 ms against 0.115 ms at N = 2000.",
    "samples": "Reading: at N = 64 batching is nearly free: 1 -> 8 samples takes 24.6 -> 42.0 s, so the throughput "
    "goes from 3.29 to 15.4 sample-steps/s (4.7x) at a flat peak RSS (687 -> 692 MB), and every sample of "
    "the batch has the same errors (3.6e-9: every sample starts from the same state). The N = 256 tables "
    "below back the scenes' choices.",
    "rigidity": "Reading: the (2,2) pebble game of every step is 39 % of the wall time at N = 64 (24.6 s against "
    "15.0 s without; the same 7.12e4 FIRE iterations and bit-identical stresses; 687 against 642 MB). It "
    "stays on in the AQS scenes, whose point is rigidity against strain (largest_cluster_vs_z.png); "
    "`outputs.rigidity = false` when only stresses and Z are wanted (`jamjax rigidity` still analyses "
    "saved frames).",
    "dt": "Reading: t_c = 1.86 and dt_limit = 0.0596 = t_c / 31, so t_c / 20 and t_c / 10 are refused (as they "
    "should be). With dg and the rate the same in every row, the error is the integrator's and first order "
    "in dt: against t_c / 200, t_c / 100 is off by 7.7e-4 in sigma (within every tolerance, 2x the DEM "
    "steps of t_c / 50), t_c / 50 by 1.6e-3 in sigma, 3.0e-4 in P, 0.033 in Z (one contact in 64 disks) and "
    "1.4e-4 in the mean stress, with the events exact, and 0.94 dt_limit (t_c / 33) by 2.1e-3 at 0.67x the "
    "steps of t_c / 50. The default t_c / 50 (`dt = 0`: frictional-rate-small/-paper, "
    "frictional-quasistatic-small/-paper, dem-run-small) stays: it misses the 1e-3 stress tolerance by "
    "1.6x, but its error is 25x below that of the scenes' strain step (dg = 1e-4: sigma 3.9e-2, table "
    "`dg`) and 3x below that of the small scene's save interval (table `save_every`), so halving dt "
    "would double the cost to shrink an error that is not the largest; and it keeps a margin of 1.6 "
    "below the dense-packing limit, which 0.94 dt_limit does not. The wall times here are compile and "
    "start-up (dynamics 2-3 s of about 32 s): compare the work column.",
    "dg": "Reading: at a fixed rate (gdot = 1e-3, dt = 0.025, the same 1e4 DEM steps in every row, compared "
    "at common strains) the affine step changes the path at the few-percent level: against dg = 2.5e-5 "
    "(one DEM step a cycle), dg = 5e-5 (2 steps) is off by 3.1e-2 in sigma, dg = 1e-4 (4 steps; the "
    "paper's and the finite-rate scenes' value) by 3.9e-2 in sigma, 4.8e-3 in P, 0.10 in Z_NR and 0.13 in "
    "Z_mu, with the mean stress after jamming within 1.0e-2; 1e-3 by 4.6e-2, 1e-2 by 9.8e-2 (mean stress "
    "4.7e-2). This is not a clean convergence: the same runs compared with each other put 1e-4 only 1.6e-2 "
    "from 5e-5 in sigma (Z_NR 0.033, mean stress 3.6e-3), half the distance from 5e-5 to the one-step "
    "reference, so the table bounds the dg effect rather than measuring a limit. No row is within the "
    "1e-3 stress tolerance. The DEM work is the same in every row; a smaller dg costs one contact-list "
    "rebuild and setup evaluation a cycle (dynamics 3.1 s at 1e-4 against 6.1 s at 2.5e-5 here). dg = "
    "1e-4 stays in frictional-rate-small and -paper because it is the paper's: comparisons with the paper "
    "need its protocol; its error is 25x that of dt = t_c / 50 (table `dt`), so a run after the "
    "continuous-shear limit should lower dg before dt.",
    "frictional": "Reading: at mu = 0 both contact laws give the same dynamics to round-off (sigma 1.2e-14, P "
    "4.2e-15, Z_NR and Z_mu exact); the frictionless model is 0.79x the wall (20.1 s against 25.3 s) and "
    "0.90x the memory (832 against 922 MB). The cluster fraction (error 0.98, jamming `never`) differs "
    "because the analysis does: frictional = false runs the (2,2) pebble game of frictionless disks, "
    "frictional = true the (3,2) game with every mu = 0 contact mobilized. Use frictional = false for "
    "mu = 0; every bundled frictional scene has mu = 1, which needs the frictional law (a model "
    "choice, not a trade-off).",
    "save_every": "Reading: the dynamics are the same in every row (6.75e3 DEM steps); what changes is how finely "
    "the curves are sampled, measured as the error of the saved points interpolated onto every cycle "
    "(the reference: save_every = 1, every 1e-3 of strain). Every 2e-3 (the row 2: the paper scene's "
    "20 x 1e-4) the errors are sigma 1.4e-3, Z_NR 0.052, cluster 0.023; every 5e-3 (the row 5: the small "
    "scene's 50 x 1e-4) sigma 4.3e-3, Z_NR 0.087, Z_mu 0.053, cluster 0.041, the mean stress 2.2e-3 and "
    "the events exact; every 2e-2 sigma 3.9e-2 and Z 0.3. No row but the reference is within the 1e-3 "
    "stress tolerance, and none can be: these are the fluctuations between two saved points, not an "
    "error of the saved points themselves. The analysis is cheap at N = 64 (4.0 s for 250 analysed "
    "steps, about 2 s of it compile), but at the small scene's N = 256 and 3 samples it is 9 % of the "
    "wall at gdot = 1e-3 when saving every 50 cycles (docs/frictional-shear.md): saving every 2e-3 "
    "would make it about 20 %. The small scene keeps 50 (its fits use the saved points as samples); the "
    "paper scene keeps the paper's 20.",
    "ke_tol": "Reading: the bench has the small scene's phi = 0.81, dg = 1e-3 and check_every = 500 at N = 64 "
    "(it jams in its first step), every relaxation capped at the scene's 2e4 steps. ke_tol = 1e-12 (the "
    "small scene's) matches the 1e-14 reference in Z_NR, Z_mu, the cluster and both events exactly, with "
    "sigma 2.7e-3, P 2.2e-3 and the mean stress after jamming 7.2e-4, at 0.85x the reference's DEM steps "
    "(8.35e5 against 9.83e5): 56 % of its relaxations end by the criterion, 8 % of the reference's (the "
    "rest at the cap). 1e-10 already moves the jamming step (gamma_J 0.001, cluster 0.73, sigma 3.0e-2) "
    "and 1e-8 both events (sigma 9.9e-2). 1e-12 is the loosest row that keeps the events and the "
    "network; it misses the 1e-3 stress tolerance by 2.7x, but tighter is not better at this cap: the "
    "error of the cap itself is 50x larger (next table). The paper's 1e-19 goes with its 2e9-step cap "
    "(frictional-quasistatic-paper).",
    "max_relax_steps": "Reading: at ke_tol = 1e-12 against a cap of 6e4 steps, where 82 % of the relaxations end by a "
    "criterion (median 1.1e4 steps, the longest 4.25e4) and the rest still at the cap: an unjammed or "
    "marginal frictional packing creeps (docs/frictional-shear.md). No cap up to 2e4 reproduces that path: "
    "sigma 0.05-0.15 and Z 0.2 apart, and the jamming step moves by one strain step (1e-3; cluster 0.73) "
    "at caps of 2000, 1e4 and 2e4 but not at 5000 - the error is not monotonic in the cap, so which state "
    "a capped relaxation lands in is chance here, not a convergence; the mean stress after jamming stays "
    "within 0.5-2.6e-2 for every cap. The cost is linear in the cap (1e5, 2.5e5, 4.96e5, 8.35e5 and "
    "1.13e6 DEM steps). What the cap decides is whether the protocol is quasi-static at all: at 2000 and "
    "5000 no relaxation, at 1e4 6 % and at 2e4 56 % reach ke_tol, the others are fixed-time relaxations "
    "(a finite rate in disguise). The small scene keeps 2e4, the smallest cap at which most relaxations "
    "end by the criterion (at its N = 128 the jammed states needed 1e4-2e4 steps, "
    "docs/frictional-shear.md); a converged quasi-static path needs a far larger cap (the paper's 2e9).",
    "qs_dg": "Reading: at the small scene's ke_tol = 1e-12 and 2e4-step cap, compared at the strains both "
    "runs have. With relaxations capped, a smaller step means more relaxation per unit strain, and the "
    "stress keeps falling as dg does: against dg = 5e-4, dg = 1e-3 (the paper's) is off by 0.10 in sigma, "
    "0.095 in Z_NR, 0.047 in the cluster, 3.2e-2 in the mean stress after jamming, with the jamming strain "
    "exact and the first plastic event 0.0015 away, at 0.54x the DEM steps (8.35e5 against 1.56e6); dg = "
    "2e-3 (the small scene's value before this table) misses the first plastic event (`never`), moves "
    "the jamming strain by 0.001 and the mean stress by 8.9e-2 (outside the 0.05 tolerance), at 0.30x "
    "the steps; 5e-3 is off by 0.49 in sigma. No row is within the path tolerances (the protocol is "
    "not converged in dg at this cap), but 1e-3 is the coarsest row that keeps both events within 5e-3 "
    "and the mean stress within tolerance: frictional-quasistatic-small now uses dg = 1e-3 (1.8x the "
    "steps of 2e-3), the paper's value, which frictional-quasistatic-paper keeps.",
    "check_every": "Reading: how often the relaxation criteria are checked changes the answer only through where a "
    "relaxation stops (at most check_every steps past the criterion): against every 100 steps, every "
    "500 (the small scene's) is within every tolerance (sigma 1.9e-4, P 1.3e-4, Z and the events exact, "
    "mean stress 4.2e-5) with the same DEM steps (8.35e5 against 8.30e5), and every 2000 too (sigma "
    "7.1e-4, 8.5e5 steps). A check is not free: the dynamics took 81.6 s at 100 against 35.2 s at 500 "
    "for the same steps (a check ends a compiled loop and reads the criteria back). 500 is the fastest "
    "row within tolerance and stays; the paper scene's 1000 lies between the two rows within tolerance.",
    "aqs_dg": "Reading: compared at the strains both runs have, the AQS path does not depend on the strain step "
    "until the first plastic event: against dg = 5e-4 (the paper's), dg = 1e-3 and 2e-3 (the small scene's) "
    "agree to 1e-8 in stress at every common strain up to 0.106, the jamming strain is exact (0.098) and "
    "Z_NR too. Their one stress error (0.12, and P 4.4e-2) is the single point 0.108, where the coarser "
    "path has already been through the avalanche that the 5e-4 path meets at 0.1085; both rejoin it at 0.110, "
    "and their first plastic event is seen 0.0035 late (at 0.112, within the 5e-3 tolerance). The mean "
    "stress after jamming is within 1.8e-3 (1e-3) and 9.6e-3 (2e-3). dg = 5e-3 misses the jamming strain "
    "by 0.009, Z_NR by 4 and the cluster by 0.94. Cost: 2e-3 needs 0.35x the FIRE iterations of 5e-4 "
    "(7.12e4 against 2.04e5), 1e-3 0.57x. The small scene's 2e-3 is the coarsest row with both events "
    "within 5e-3 and the mean stress within tolerance; the paper scene keeps the paper's 5e-4 (the "
    "reference: events resolved 4x finer, 2.9x the iterations of 2e-3).",
    "samples_aqs_256": "Reading: at N = 256 (cell list) the AQS batch still pays: 1, 2, 4 and 8 samples give 1.91e3, "
    "4.37e3, 5.87e3 and 9.94e3 FIRE sample-iterations a second (2.3x, 3.1x and 5.2x one sample) for a "
    "flat peak RSS (909 -> 929 MB); 8 samples took 56 s against 36 s for one. Part of the gain is the "
    "compile and start-up shared by the batch (the wall includes them), part the vmapped FIRE. Every "
    "sample starts alike, so the errors are 0. frictionless-aqs-small keeps 4 samples (3.1x the "
    "throughput of one): 8 would be cheaper per sample still, but the demo's wall time (its AQS part is "
    "80 % of 3.0 minutes) and its figures do not need them; the paper scene keeps the paper's 3.",
    "samples_rate_256": "Reading: each sample of a frictional scene has its own seeded start, so the errors here compare "
    "different samples (they say how much two samples differ, not an error of the batch). The DEM kernel "
    "gains little from the batch on these 2 cores: 3.56e3, 3.60e3, 4.24e3 and 4.51e3 sample-DEM-steps per "
    "second of dynamics for 1, 2, 4 and 8 samples (1.0x, 1.2x, 1.3x); the wall throughput grows more "
    "(185, 321, 472, 520 a second: 2.8x at 8) because the batch shares the compile and the FIRE "
    "preparation of the starts, which dominate this short bench (dynamics 1.9 s of 36.5 s for one "
    "sample). Peak RSS 1152, 1246, 1274, 1409 MB. frictional-rate-small keeps 3 samples and dem-run-small "
    "3: the samples are for statistics (the sandwich errors of the fits), and a batch of 3 costs about 3 "
    "runs of one in dynamics but one start-up; the paper scenes keep the paper's single sample (at "
    "N = 16384 one sample already fills the cores).",
}


# knobs that change the cost of a unit of work (an iteration, a DEM step): rank their rows by wall time
BY_WALL = {"minimizer", "neighbor", "rigidity", "frictional", "save_every", "check_every"}


def within(row):
    return not row.get("error") and all(
        row.get(k) is None or (isinstance(row[k], float) and math.isnan(row[k])) or row[k] <= t for k, t in TOL.items()
    )


ERR_SHORT = [
    ("err_shear_stress", "sigma"),
    ("err_pressure", "P"),
    ("err_z_nr", "Z_NR"),
    ("err_z_mu", "Z_mu"),
    ("err_largest_cluster_fraction", "cluster"),
    ("err_mean_shear_stress", "mean sigma"),
    ("err_jamming_strain", "gamma_J"),
    ("err_first_plastic", "gamma_pl"),
]


def slug(res):
    """The GitHub anchor of a knob's section heading."""
    head = f"{res['knob']} ({res['scene']}, {res['kind']})"
    return "".join(c for c in head.lower() if c.isalnum() or c in " -_").replace(" ", "-")


def find_row(res, value):
    rows = res["rows"]
    return next((r for r in rows[1:] if r["value"] == value), rows[0] if rows[0]["value"] == value else None)


def row_summary(res, value):
    """Error and cost numbers of one row, for the recommendations table."""
    r, ref = find_row(res, value), res["rows"][0]
    if r is None:
        return f"row {value} not in the saved table"
    if r.get("error"):
        return "refused: " + r["error"].split(": ", 1)[-1][:80]
    if r is ref:
        head = "the reference row"
    elif res["knob"].startswith("samples") and res["kind"] != "aqs":
        head = "errors against one sample not comparable (each sample has its own start)"
    else:
        errs = []
        for k, short in ERR_SHORT:
            v = r.get(k)
            if v is None or (isinstance(v, float) and math.isnan(v)):
                continue
            errs.append(f"{short} {'never' if v == math.inf else f'{v:.1g}'}")
        bad = [short for k, short in ERR_SHORT if r.get(k) is not None and not r[k] <= TOL[k]]
        tol = "within tolerance" if within(r) else "outside tolerance in " + ", ".join(bad)
        head = f"errors {', '.join(errs)} ({tol})"
    cost = f"wall {r['wall_s']:.1f} s against {ref['wall_s']:.1f} s"
    if r.get("work") and ref.get("work"):
        cost = f"work {r['work']:.3g} ({r['work'] / ref['work']:.2f}x the reference), " + cost
    if res["knob"].startswith("samples"):
        one = find_row(res, "1") or ref
        if r.get("work_per_dynamics_s") and one.get("work_per_dynamics_s"):
            cost += (
                f"; {r['work_per_dynamics_s']:.3g} work per dynamics s "
                f"({r['work_per_dynamics_s'] / one['work_per_dynamics_s']:.2f}x one sample)"
            )
        cost += (
            f"; {r.get('work_per_s', 0):.3g} work/s ({r.get('work_per_s', 0) / one.get('work_per_s', 1):.1f}x one "
            f"sample), peak RSS {r['peak_rss_mb']:.0f} MB ({one['peak_rss_mb']:.0f} MB for one)"
        )
    if res["kind"] == "quasi-static" and r.get("analysis_s") is not None:
        cost += f"; analysis {r['analysis_s']:.1f} s of it"
    return head + "; " + cost


def recommendations(by_knob):
    """The section "Recommended defaults per bundled scene", from tradeoff.RECOMMENDED."""
    from protocols import tradeoff

    lines = [
        "## Recommended defaults per bundled scene",
        "",
        "One line per bundled scene and per default key the harness measures (the list is "
        "`protocols/tradeoff/recommended.json`, `RECOMMENDED`; tests/test_tradeoff.py fails when a scene's value "
        "drifts from it). *Basis*: `tables` = the tables recommend this value; `paper` = the paper's "
        "value, the row says what it costs; `model` = set by the physics; `output` = output cadence "
        "only, no effect on the measured series; `not measured` = no knob covers it. The numbers are "
        "the row's, against its table's reference (bench size, N = 64 unless the table says otherwise).",
        "",
        "| scene | key | value | table, row | basis | the row | why |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for d in tradeoff.RECOMMENDED:
        res = by_knob.get(d.knob) if d.knob else None
        if d.knob and res:
            where = f"[`{d.knob}`](#{slug(res)}), row {d.row}"
            nums = row_summary(res, d.row)
        elif d.knob:
            where, nums = f"`{d.knob}`, row {d.row}", "not measured in the last run"
        else:
            where, nums = "-", "-"
        val = d.value if not isinstance(d.value, bool) else str(d.value).lower()
        lines.append(f"| {d.scene} | `{d.key}` | {val} | {where} | {d.basis} | {nums} | {d.why} |")
    return lines + [""]


def write_doc(results, load):
    from protocols import tradeoff

    lines = [
        "# Speed against accuracy",
        "",
        "Generated by `PYTHONPATH=. python benchmarks/bench_tradeoff.py` (all knobs, this file, the plots "
        "`benchmarks/results/tradeoff_<knob>.png`); one knob: `jamjax bench SCENE --knob NAME [--values ...]`. "
        "Do not edit by hand.",
        "",
        "The defaults of every bundled scene and the rows that back them: "
        "[Recommended defaults per bundled scene](#recommended-defaults-per-bundled-scene), after the tables.",
        "",
        "Method (protocols/tradeoff/): every knob runs a bench-sized copy of a bundled scene (N = 64, one "
        "sample, unless the knob is the batch size; the `samples_*_256` tables run N = 256) once at a tight reference setting and once per value, "
        "each in a fresh interpreter: wall time is `runner.run` with compilation (JAX import excluded), "
        "peak RSS the child's. Errors are against the reference, on the reference's strains: pressure and "
        "shear stress relative to the reference's largest value, Z_NR, Z_mu and the largest-cluster "
        "fraction absolute, all up to the reference's first plastic event (beyond it two runs that differ "
        "in any round-off follow different avalanches, so only statistics compare: the mean shear stress "
        "after jamming); jamming strain (AQS: first E/N > e_tol; frictional: first largest-cluster "
        "fraction > 1/2) and first plastic event (first stress drop > 1 % of the largest stress after "
        "jamming) as |gamma - gamma_ref|; `never` = the event happened in one run only. Knobs that change "
        "the strain step (`aqs_dg`, `dg`, `qs_dg`) compare the series at the strains both runs have. The "
        "finite-rate bench (phi = 0.84, mu = 1) is rigid from its first step and has no stress drop within its "
        "strain: its event columns are 0 by construction and its series compare over the whole strain. "
        "Wall times include compilation and start-up, and the machine is shared: the *work* column "
        "(FIRE iterations, DEM steps, summed over samples) is the cost to compare; `dynamics s` and "
        "`analysis s` split the run where the protocol reports it. Each reference differs from its rows in "
        "the knob alone, except the AQS references written `value@1e-13`: the knob's default value at a "
        "tighter f_tol than the rows' 1e-12, whose own error is 5e-9 in stress (table `f_tol`).",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores shared with other jobs (each table gives the "
        "load average it ran under). Timings are noisy (compare rows within one table, run back to back).",
        "",
        "Engine: each saved table records the DEM engine it ran with (`engine` in its JSON; tables without it ran "
        "on the jitted JAX step, the default before the numba engine). The two engines give the same results to "
        "round-off (docs/dem.md), so the error columns hold for both; the numba engine's DEM time per step is "
        "about 5x lower (docs/performance.md), so compare the work column, not the wall times, across engines.",
        "",
        "A row is *within tolerance* when " + ", ".join(f"{k[4:]} <= {v:g}" for k, v in TOL.items()) + ".",
        "",
    ]
    for res in results:
        lines += [
            f"## `{res['knob']}` ({res['scene']}, {res['kind']})",
            "",
            res["doc"] + ".",
            "",
            "Bench overrides: `"
            + " ".join(o for o in res["bench_overrides"] if "lammps_data" not in o)
            + "`"
            + (" and a shared prepared start (LAMMPS data file)" if res["kind"] == "aqs" else "")
            + f". Load average (1, 5, 15 min) when this table was run: {res.get('load_average', '?').strip()}.",
            "",
            tradeoff.format_table(res),
            "",
            f"![{res['knob']}](../benchmarks/results/tradeoff_{res['knob']}.png)",
            "",
        ]
        ok = [r for r in res["rows"][1:] if within(r)]
        ref = res["rows"][0]
        if res["knob"].startswith("samples"):
            lines.append("Every row is the same physics (the batch size changes the cost only): read the throughput.")
        elif ok and res["knob"] not in BY_WALL and all(r.get("work") for r in ok + [ref]):
            best = min(ok, key=lambda r: (r["work"], r["wall_s"]))
            lines.append(
                f"Cheapest row within tolerance, by work (the load-independent cost): **{best['value']}** "
                f"(work {best['work']:.3g} against {ref['work']:.3g} for the reference; {best['wall_s']:.2f} s "
                f"against {ref['wall_s']:.2f} s)."
            )
        elif ok:
            best = min(ok, key=lambda r: r["wall_s"])
            lines.append(
                f"Fastest row within tolerance: **{best['value']}** ({best['wall_s']:.2f} s against "
                f"{ref['wall_s']:.2f} s for the reference)."
            )
        else:
            lines.append("No row is within tolerance of the reference.")
        lines += ["", SECTION.get(res["knob"], ""), ""]
    lines += recommendations({r["knob"]: r for r in results})
    done = {r["knob"] for r in results}
    missing = [f"`{k}` ({sc})" for sc, k in PLAN if k not in done]
    if missing:
        lines += [
            "## Not measured in the last run",
            "",
            "No saved result for: " + ", ".join(missing) + ". Run `PYTHONPATH=. python "
            "benchmarks/bench_tradeoff.py --knobs " + ",".join(k for _, k in PLAN if k not in done) + "`.",
            "",
        ]
    DOC.write_text("\n".join(lines) + "\n")
    print(f"wrote {DOC}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--doc-only", action="store_true")
    ap.add_argument("--knobs", default="")
    a = ap.parse_args()
    from protocols import tradeoff

    RES.mkdir(exist_ok=True)
    want = set(a.knobs.split(",")) if a.knobs else None
    load = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip().split("load average:")[-1]
    if not a.doc_only:
        work = pathlib.Path(tempfile.mkdtemp(prefix="jamjax-tradeoff-"))
        cache = {}
        for scene, knob in PLAN:
            if want and knob not in want:
                continue
            t0 = time.perf_counter()
            res = tradeoff.run_knob(scene, knob, work=work, cache=cache)
            res["load_average"] = load
            (RES / f"tradeoff_{knob}.json").write_text(json.dumps(res, indent=1, default=float) + "\n")
            tradeoff.pareto_plot(res, RES / f"tradeoff_{knob}.png")
            print(tradeoff.format_table(res), f"\n({time.perf_counter() - t0:.0f} s)\n", flush=True)
    results = [
        json.loads((RES / f"tradeoff_{k}.json").read_text()) for _, k in PLAN if (RES / f"tradeoff_{k}.json").exists()
    ]
    write_doc(results, results[0].get("load_average", load) if results else load)


if __name__ == "__main__":
    main()
