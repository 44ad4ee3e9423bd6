"""Quasi-static relaxation, damped DEM against FIRE on the DEM dynamics, at equal tolerances.

Runs the ``quasi-static`` protocol twice on the same samples (``protocol.relax = "damped"`` and
``"fire"``, everything else equal) and compares, per relaxation, the DEM steps and the wall time
(states that end rigid, ``largest_cluster_fraction_nr >= 0.5``, and the others separately), the
criteria that ended them, the force balance reached, and the jump statistics of each sample (the
first strain step where N_largest/N_NR goes from below 0.2 to above 0.9: Z_mu there, N_largest/N_NR
after, rattler fraction). Writes ``benchmarks/results/relax_compare.json``.

    python benchmarks/bench_relax.py                    # N = 128, 8 samples, strain 0.03
    python benchmarks/bench_relax.py --n 512 --samples 8 --modes fire --gamma-max 0.03
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import numpy as np

import jamjax  # noqa: F401  (float64)
from protocols import frictional_shear as fs
from protocols.framework import runner, scene
from protocols.framework.outputs import read_steps

RESULTS = pathlib.Path(__file__).parent / "results"

SCENE = """
[system]
n = {n}
phi = 0.81
samples = {samples}
seed = {seed}
[mechanics]
mu = 1.0
threads = {threads}
[protocol]
kind = "quasi-static"
relax = "{mode}"
dg = 1e-3
gamma_max = {gamma_max}
force_tol = {force_tol}
torque_tol = {force_tol}
ke_tol = 0.0
max_relax_steps = {cap}
check_every = 500
[outputs]
save_every = 1
checkpoint_every = 1
plot = false
"""


def jumps(d: dict) -> list[dict]:
    """Per sample: the first step where largest_cluster_fraction_nr goes from < 0.2 to > 0.9."""
    out = []
    for b in np.unique(d["sample"]).astype(int):
        m = d["sample"] == b
        y, z, rat = d["largest_cluster_fraction_nr"][m], d["z_mu"][m], d["n_rattlers"][m]
        found = None
        for k in range(1, len(y)):
            if y[k - 1] < 0.2 and y[k] > 0.9:
                found = dict(
                    sample=int(b),
                    step=int(d["step"][m][k]),
                    z_mu=float(z[k]),
                    frac_nr=float(y[k]),
                    rattlers=int(rat[k]),
                )
                break
        out.append(found or dict(sample=int(b), step=None))
    return out


def run_mode(mode: str, args, out: pathlib.Path) -> dict:
    text = SCENE.format(
        n=args.n, samples=args.samples, seed=args.seed, threads=args.threads, mode=mode, gamma_max=args.gamma_max,
        force_tol=args.force_tol, cap=args.cap,
    )  # fmt: skip
    proto = fs.FrictionalShear(scene.loads(text), log=lambda *a: None)
    t0 = time.perf_counter()
    summary = runner.run(proto, out, resume=args.resume, overwrite=not args.resume, progress=False)
    return summarize(mode, out, args.n, args.samples, wall=time.perf_counter() - t0, summary=summary)


def summarize(mode: str, out: pathlib.Path, n: int, samples: int, wall=None, summary=None, step_cost=None) -> dict:
    """The comparison's numbers from a run folder (also one still running: its rows so far).
    ``step_cost``: wall seconds per sample-step to price the relaxations (default: the run's
    dynamics time over its steps; a resumed run only knows the time since the resume)."""
    d = read_steps(out / "steps.csv")
    relaxed = d["step"] > 0
    steps = d["relax_steps"][relaxed]
    rigid = d["largest_cluster_fraction_nr"][relaxed] >= 0.5
    crit = d["relax_criterion"][relaxed].astype(int)
    dyn = summary["timing"]["dynamics_s"] if summary else None
    per_step = step_cost or (dyn / max(1, steps.sum()) if dyn else None)

    def stats(mask):
        s = steps[mask]
        return dict(
            relaxations=int(mask.sum()),
            mean_steps=float(s.mean()) if s.size else None,
            median_steps=float(np.median(s)) if s.size else None,
            max_steps=int(s.max()) if s.size else None,
            wall_s_per_relaxation=float(s.mean() * per_step) if s.size and per_step else None,
        )

    jammed = relaxed & (d["largest_cluster_fraction_nr"] >= 0.5) & (d["mean_contact_force"] > 0)
    ratio = d["max_net_force"][jammed] / d["mean_contact_force"][jammed]
    return dict(
        mode=mode,
        n=n,
        samples=samples,
        strain_steps=int(d["step"].max()),
        wall_s=wall,
        dynamics_s=dyn,
        seconds_per_sample_step=per_step,
        sample_steps=int(steps.sum()),
        rigid=stats(rigid),
        not_rigid=stats(~rigid),
        criteria={name: int((crit == k).sum()) for k, name in enumerate(fs.CRITERIA) if (crit == k).any()},
        max_net_over_mean_contact_force_jammed=float(ratio.max()) if ratio.size else None,
        jumps=jumps(d),
        relaxations=summary.get("relaxations") if summary else None,
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=128)
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--gamma-max", type=float, default=0.03)
    ap.add_argument("--force-tol", type=float, default=1e-11)
    ap.add_argument("--cap", type=int, default=5_000_000)
    ap.add_argument("--modes", default="damped,fire")
    ap.add_argument("--resume", action="store_true", help="continue the runs in --work (e.g. with other --threads)")
    ap.add_argument("--report", action="store_true", help="run nothing: the numbers of the runs in --work so far")
    ap.add_argument("--step-cost", type=float, default=None, help="with --report: wall seconds per sample-step")
    ap.add_argument("--work", default="runs/bench_relax")
    ap.add_argument("--out", default=str(RESULTS / "relax_compare.json"))
    args = ap.parse_args()
    work = pathlib.Path(args.work).resolve()
    res = {"args": vars(args), "load_average": list(map(float, open("/proc/loadavg").read().split()[:3]))}
    for mode in args.modes.split(","):
        if args.report:
            r = summarize(mode, work / mode, args.n, args.samples, step_cost=args.step_cost)
        else:
            r = run_mode(mode, args, work / mode)
        res[mode] = r
        print(json.dumps(r, indent=1), flush=True)
    res["load_average_end"] = list(map(float, open("/proc/loadavg").read().split()[:3]))
    pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    pathlib.Path(args.out).write_text(json.dumps(res, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
