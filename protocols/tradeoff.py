"""Speed against accuracy: ``jamjax bench SCENE --knob NAME [--values v1,v2,...]``.

For one knob (a scene key, or a few keys that go together), the scene is shrunk to a bench size
(:data:`BENCH`: tens of seconds a run), run once at a tight reference setting and once per value,
each in a fresh interpreter (so that compile time counts and the peak RSS is the run's own), and
every run is compared with the reference:

- wall time of ``runner.run`` (compilation included; import of JAX excluded), peak RSS;
- error of the series that matter, interpolated onto the reference's strains: pressure and shear
  stress (max |x - x_ref| / max |x_ref| over the compared window), Z_NR, Z_mu and the largest-cluster fraction (max |x - x_ref|);
  all up to the reference's first plastic event (past it two runs part for good: avalanches are
  chaotic); past jamming, the mean shear stress (relative to the reference's largest);
- the jamming strain (AQS: first E/N > e_tol; frictional: first largest-cluster fraction > 1/2)
  and the first plastic event (first strain after jamming where the shear stress drops by more
  than 1 % of the reference's largest stress), as |gamma - gamma_ref|.

Knobs that change the strain step (``Knob.common``) compare the series only at the strains both
runs have. Every run of a knob starts from the same state (AQS: one prepared LAMMPS data file,
shared by all runs; frictional: the scene's own seeded, FIRE-prepared start, one per sample), so the
differences are the knob's. ``run_knob`` returns the rows; ``benchmarks/bench_tradeoff.py`` runs
every knob and writes ``docs/speed-accuracy.md``, whose last section renders :data:`RECOMMENDED`:
each bundled scene's default of each key the harness measures (:data:`MEASURED_KEYS`) with the
table row that justifies it (tests/test_tradeoff.py fails when a scene drifts from it).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np

# bench sizes: small enough for tens of seconds a run, big enough to jam within the strain
BENCH = {
    "aqs": [
        # every AQS table is measured at LAMMPS's FIRE dt_max 0.4; the table fire_dt_max compares the
        # scenes' 0.6 with it
        "mechanics.fire_dt_max=0.4",
        "system.n=64",
        "system.samples=1",
        "protocol.dg=2e-3",
        "protocol.gamma_max=0.16",
        "protocol.stop_after_jammed=0.0",
        "outputs.save_every=1000",
        "outputs.checkpoint_every=1000",
        "outputs.plot=false",
    ],
    "finite-rate": [
        "system.n=64",
        "system.samples=1",
        "system.phi=0.84",
        "protocol.shear_rate=1e-3",
        "protocol.dg=1e-3",
        "protocol.gamma_max=0.25",
        "outputs.save_every=5",
        "outputs.checkpoint_every=1000",
        "outputs.plot=false",
    ],
    "quasi-static": [  # the small scene's phi, dg and check_every
        "system.n=64",
        "system.samples=1",
        "system.phi=0.81",
        "protocol.dg=1e-3",
        "protocol.gamma_max=0.05",
        "protocol.check_every=500",
        "outputs.save_every=1",
        "outputs.checkpoint_every=1000",
        "outputs.plot=false",
    ],
}
# the AQS start: prepared once with these settings (anneal shortened) and written as a data file
AQS_PREPARE = ["system.phi=0.84", "prepare.anneal_steps=10000", "protocol.gamma_max=2e-3"]


@dataclasses.dataclass
class Knob:
    kind: str  # the protocol kind it applies to
    doc: str
    values: list  # default values (strings as on the command line)
    reference: str  # the tight reference value
    label: str  # column title
    bench: tuple = ()  # overrides of this knob's bench on top of BENCH (e.g. a larger N)
    common: bool = False  # compare the series only at the strains both runs have (a strain-step knob)


KNOBS = {
    "dt": Knob(
        "finite-rate",
        "DEM time step as a fraction of the contact time t_c; every row shears at the same rate "
        "gdot = 1e-3 with the same dg = gdot T, T = 27 t_c / 50 (27 steps of the default t_c / 50 a cycle), "
        "and dt = T / n with n whole ('limit' = the largest such dt below 0.99 dt_limit), so that rows "
        "differ in dt alone",
        ["0.01", "0.02", "limit", "0.05", "0.1"],
        "0.005",
        "dt / t_c",
    ),
    "f_tol": Knob(
        "aqs",
        "FIRE force tolerance, with contact_tol = max(1e-11, 10 f_tol)",
        ["1e-6", "1e-8", "1e-10", "1e-12"],
        "1e-13",
        "f_tol",
    ),
    "minimizer": Knob("aqs", "FIRE or optax L-BFGS at f_tol = 1e-12", ["fire", "lbfgs"], "fire@1e-13", "minimizer"),
    "neighbor": Knob(
        "aqs",
        "all pairs, or a cell list with the given skin",
        ["all-pairs", "cell-list:0.2", "cell-list:0.4", "cell-list:0.8"],
        "all-pairs@1e-13",
        "pair search",
    ),
    "aqs_dg": Knob(
        "aqs",
        "AQS strain step (f_tol = 1e-12); the reference is the paper's dg = 5e-4",
        ["1e-3", "2e-3", "5e-3"],
        "5e-4",
        "dg",
        common=True,
    ),
    "dg": Knob(
        "finite-rate",
        "affine strain step of a cycle at a fixed rate (dt = 0.025: whole steps per cycle)",
        ["5e-5", "1e-4", "1e-3", "5e-3", "1e-2"],
        "2.5e-5",
        "dg",
        common=True,
    ),
    "ke_tol": Knob(
        "quasi-static",
        "kinetic-energy threshold of a quasi-static relaxation, at the small scene's cap max_relax_steps = 2e4",
        ["1e-8", "1e-10", "1e-12"],
        "1e-14",
        "ke_tol",
    ),
    "max_relax_steps": Knob(
        "quasi-static",
        "step cap of a quasi-static relaxation, at the small scene's ke_tol = 1e-12",
        ["2000", "5000", "10000", "20000"],
        "60000",
        "max_relax_steps",
    ),
    "qs_dg": Knob(
        "quasi-static",
        "strain step of a quasi-static cycle, at the small scene's ke_tol = 1e-12 and max_relax_steps = 2e4",
        ["1e-3", "2e-3", "5e-3"],
        "5e-4",
        "dg",
        common=True,
    ),
    "check_every": Knob(
        "quasi-static",
        "DEM steps between checks of the relaxation criteria (ke_tol = 1e-12, max_relax_steps = 2e4)",
        ["500", "2000"],
        "100",
        "check_every",
    ),
    "samples": Knob(
        "aqs",
        "samples per batch (throughput and peak RSS; every sample starts alike)",
        ["1", "2", "4", "8"],
        "1@1e-13",
        "samples",
    ),
    "samples_aqs_256": Knob(
        "aqs",
        "samples per batch at N = 256 (throughput and peak RSS; every sample starts alike; strain 0.1)",
        ["2", "4", "8"],
        "1",
        "samples (N = 256)",
        bench=("system.n=256", "protocol.gamma_max=0.1"),
    ),
    "samples_rate_256": Knob(
        "finite-rate",
        "samples per batch at N = 256 (throughput and peak RSS; the bench's strain 0.25, analysed every 5e-3)",
        ["2", "4", "8"],
        "1",
        "samples (N = 256)",
        bench=("system.n=256",),
    ),
    "frictional": Knob(
        "finite-rate",
        "mu = 0: frictional contact law (rotations, history) or the frictionless model",
        ["true", "false"],
        "true",
        "frictional",
    ),
    "rigidity": Knob(
        "aqs", "AQS (2,2) pebble game of every step on or off", ["true", "false"], "true", "outputs.rigidity"
    ),
    "engine": Knob(
        "finite-rate",
        "DEM engine: the jitted JAX step (the reference) or the numba kernels (the same arithmetic to round-off)",
        ["numba"],
        "jax",
        "engine",
    ),
    "aqs_engine": Knob(
        "aqs",
        "FIRE engine: jitted JAX (the reference) or the numba kernel (the same iterations to round-off)",
        ["numba"],
        "jax",
        "engine",
    ),
    "fire_dt_max": Knob(
        "aqs",
        "FIRE's largest time step (unit masses, f_tol = 1e-12); the reference is LAMMPS's 0.4 "
        "(timestep 0.1, tmax 4) at f_tol = 1e-13",
        ["0.4", "0.6", "0.7", "0.8"],
        "0.4@1e-13",
        "dt_max",
    ),
    "save_every": Knob(
        "finite-rate",
        "cycles between analysed steps (contacts, rattlers, pebble game); the bench's dg = 1e-3, so "
        "save_every = k analyses every k x 1e-3 of strain (the small scene's 50 x 1e-4 = 5e-3 is the row 5, "
        "the paper scene's 20 x 1e-4 = 2e-3 the row 2)",
        ["2", "5", "20"],
        "1",
        "save_every",
    ),
}


# -- the bundled scenes' defaults and the rows that back them --------------------------------------
@dataclasses.dataclass(frozen=True)
class Default:
    """One default of a bundled scene and the table row that justifies it.

    ``key`` is ``section.key`` as :func:`protocols.scene.load` resolves it; ``value`` the scene's
    value (tests/test_tradeoff.py fails when the scene drifts from it); ``knob``/``row`` the table
    and its row (None where no knob measures the key); ``basis``: ``tables`` (the tables recommend
    this value), ``paper`` (the paper's value; the row says what it costs), ``model`` (set by the
    physics, not a trade-off), ``output`` (output cadence only: no effect on the measured series),
    ``not measured``.
    """

    scene: str
    key: str
    value: object
    knob: str | None
    row: str | None
    basis: str
    why: str


BASES = ("tables", "paper", "model", "output", "not measured")

# the scene keys the harness measures, per protocol kind (each bundled scene has a Default for each)
MEASURED_KEYS = {
    "aqs": [
        "mechanics.f_tol",
        "mechanics.contact_tol",
        "mechanics.minimizer",
        "mechanics.neighbor",
        "protocol.dg",
        "system.samples",
        "outputs.rigidity",
        "outputs.save_every",
        "mechanics.engine",
        "mechanics.fire_dt_max",
    ],
    "finite-rate": [
        "mechanics.dt",
        "protocol.dg",
        "outputs.save_every",
        "system.samples",
        "mechanics.frictional",
        "mechanics.engine",
    ],
    "quasi-static": [
        "mechanics.dt",
        "protocol.dg",
        "protocol.ke_tol",
        "protocol.max_relax_steps",
        "protocol.check_every",
        "outputs.save_every",
        "system.samples",
        "mechanics.frictional",
        "mechanics.engine",
    ],
    "dem-run": ["mechanics.dt", "outputs.save_every", "system.samples", "mechanics.frictional", "mechanics.engine"],
}

_FTOL = "the loosest f_tol whose row is within every tolerance; 1e-10 already moves a plastic event"
_CTOL = "goes with f_tol (contact_tol = max(1e-11, 10 f_tol)): the 1e-8 row, contact_tol 1e-7, loses the rigid cluster"
_FIRE = "L-BFGS needs fewer iterations but 1.8x the wall (a line search each) and leaves the reference's path"
_DT = (
    "dt = 0 means t_c / 50 (= 0.0373), the row 0.02: 1.6x outside the stress tolerance, but 25x below the "
    "error of the scenes' dg = 1e-4 (table dg), so t_c / 100 would double the steps for an error that is not "
    "the largest; a margin of 1.6 below the dense-packing limit dt_limit = t_c / 31"
)
_MU = (
    "mu = 1 needs the frictional law (rotations, tangential history); at mu = 0 (the table) the frictionless "
    "law gives the same dynamics at 0.79x the wall, so it is the choice only there"
)
_ENGINE = (
    "auto = numba on a CPU (jax on an accelerator): the row numba has the reference's errors to round-off "
    "and costs less time per unit of work (docs/performance.md: 1.1-1.5x LAMMPS per core against 0.4-0.55x "
    "for the jax engine); the jax engine stays for gradients and as the reference"
)
_AQS_ENGINE = (
    "auto = numba on a CPU (jax on an accelerator): the row numba has the reference's errors to round-off "
    "at a lower cost per FIRE iteration (docs/benchmarks-aqs.md: 2.7x faster per strain step at N = 2000)"
)
_FIRE_DT = (
    "FIRE's largest step: the row 0.6 follows the reference's path within every tolerance at 0.81x the "
    "iterations of the row 0.4 (LAMMPS's tmax 4; bench_aqs_lammps at N = 2000: 0.79x); 0.7 and 0.8 left "
    "the path at the first plastic event; at 0.9 FIRE took ~10x the iterations (velocity Verlet turns "
    "unstable near 2 / sqrt(lambda_max) ~ 0.92), so 0.6 also keeps a margin of 1.5 below that limit"
)
_RATE_SAMPLES = (
    "the samples are for statistics (sandwich errors of the fits); the DEM kernel gains only 1.2x from a "
    "batch of 4 on 2 cores, but the batch shares compile and preparation (2.6x the wall throughput at 4); "
    "RSS +11 % at 4"
)
_RATE_DG = (
    "the paper's dg (its protocol: affine step, then DEM at the rate); the row shows the price, a few % in "
    "the stress path against one DEM step a cycle, the mean stress within 1e-2; the largest error of the "
    "finite-rate defaults (25x that of dt)"
)
_AQS_FRAMES = "trajectory frames only: steps.csv and the pebble game cover every AQS step whatever save_every"
_QS_SAVE = "every cycle analysed: a quasi-static cycle is 1e3-2e4 DEM steps, so the analysis is a few % of the wall"

# every bundled scene's default of every key the harness measures, and the row that justifies it
RECOMMENDED: list[Default] = [
    # frictionless AQS, laptop scale
    Default("frictionless-aqs-small", "mechanics.f_tol", 1e-12, "f_tol", "1e-12", "tables", _FTOL),
    Default("frictionless-aqs-small", "mechanics.contact_tol", 1e-11, "f_tol", "1e-12", "tables", _CTOL),
    Default("frictionless-aqs-small", "mechanics.minimizer", "fire", "minimizer", "fire", "tables", _FIRE),
    Default(
        "frictionless-aqs-small",
        "mechanics.neighbor",
        "auto",
        "neighbor",
        "all-pairs",
        "tables",
        "auto = all pairs below N = 256, so all pairs at N = 128: the cell list gives the same answer at "
        "1.7x the wall at N = 64 (neighbors.json: parity at N = 128)",
    ),
    Default(
        "frictionless-aqs-small",
        "protocol.dg",
        2e-3,
        "aqs_dg",
        "2e-3",
        "tables",
        "the coarsest row with the jamming strain exact, the first plastic event within 5e-3 and the mean stress after jamming within tolerance; the path agrees with dg = 5e-4 to 1e-8 at common strains until that event, at 0.35x its FIRE iterations",
    ),
    Default(
        "frictionless-aqs-small",
        "system.samples",
        4,
        "samples_aqs_256",
        "4",
        "tables",
        "the scene is N = 128 (between the N = 64 and N = 256 tables): 4 samples give 3.1x the throughput of one at N = 256 for +2 % memory; 8 would give 5.2x, not taken because the demo's wall time and figures do not need them (a cost choice, not an accuracy one)",
    ),
    Default(
        "frictionless-aqs-small",
        "outputs.rigidity",
        True,
        "rigidity",
        "true",
        "tables",
        "rigidity against strain is the scene's point (largest_cluster_vs_z.png); the row false gives its cost",
    ),
    Default("frictionless-aqs-small", "outputs.save_every", 5, None, None, "output", _AQS_FRAMES),
    # frictionless AQS, the paper's setting
    Default("frictionless-aqs-paper", "mechanics.f_tol", 1e-12, "f_tol", "1e-12", "tables", _FTOL),
    Default("frictionless-aqs-paper", "mechanics.contact_tol", 1e-11, "f_tol", "1e-12", "tables", _CTOL),
    Default("frictionless-aqs-paper", "mechanics.minimizer", "fire", "minimizer", "fire", "tables", _FIRE),
    Default(
        "frictionless-aqs-paper",
        "mechanics.neighbor",
        "cell-list",
        "neighbor",
        "cell-list:0.4",
        "tables",
        "the same answer as all pairs; at N = 16384 all pairs is out of reach (neighbors.json: 7x slower "
        "than the cell list already at N = 512; 49 ms against 0.115 ms an iteration at N = 2000)",
    ),
    Default(
        "frictionless-aqs-paper",
        "mechanics.skin",
        0.4,
        "neighbor",
        "cell-list:0.4",
        "tables",
        "skin 0.2 is refused (FIRE's max_step 0.1 must stay below skin / 2); 0.4 and 0.8 give the same answer",
    ),
    Default(
        "frictionless-aqs-paper",
        "protocol.dg",
        5e-4,
        "aqs_dg",
        "5e-4",
        "paper",
        "the paper's dg; it is the table's reference: events resolved 4x finer than the small scene's 2e-3, at 2.9x its FIRE iterations",
    ),
    Default(
        "frictionless-aqs-paper",
        "system.samples",
        3,
        "samples_aqs_256",
        "4",
        "paper",
        "the paper's 3 samples (the row 4 is the nearest measured batch); the batch gain shrinks with N",
    ),
    Default(
        "frictionless-aqs-paper",
        "outputs.rigidity",
        True,
        "rigidity",
        "true",
        "tables",
        "the paper's observable; the row false gives its cost",
    ),
    Default("frictionless-aqs-paper", "outputs.save_every", 20, None, None, "output", _AQS_FRAMES),
    # frictional DEM run
    Default("dem-run-small", "mechanics.dt", 0.0, "dt", "0.02", "tables", _DT),
    Default(
        "dem-run-small",
        "outputs.save_every",
        500,
        None,
        None,
        "output",
        "frames and steps.csv rows of a plain DEM run: no analysis, no effect on the dynamics",
    ),
    Default(
        "dem-run-small",
        "system.samples",
        3,
        "samples_rate_256",
        "4",
        "tables",
        _RATE_SAMPLES,
    ),
    Default("dem-run-small", "mechanics.frictional", True, "frictional", "true", "model", _MU),
    # frictional finite rate
    Default("frictional-rate-small", "mechanics.dt", 0.0, "dt", "0.02", "tables", _DT),
    Default(
        "frictional-rate-small",
        "protocol.dg",
        1e-4,
        "dg",
        "1e-4",
        "paper",
        _RATE_DG,
    ),
    Default(
        "frictional-rate-small",
        "outputs.save_every",
        50,
        "save_every",
        "5",
        "tables",
        "every 5e-3 of strain (50 x 1e-4): the row 5, the bench's dg being 1e-3. The errors are the fluctuations between saved points (the dynamics are the same); every 2e-3 would raise the analysis share at N = 256 and gdot = 1e-3 from 19 % to about 36 % (docs/frictional-shear.md)",
    ),
    Default(
        "frictional-rate-small",
        "system.samples",
        3,
        "samples_rate_256",
        "4",
        "tables",
        _RATE_SAMPLES,
    ),
    Default("frictional-rate-small", "mechanics.frictional", True, "frictional", "true", "model", _MU),
    Default("frictional-rate-paper", "mechanics.dt", 0.0, "dt", "0.02", "tables", _DT),
    Default(
        "frictional-rate-paper",
        "protocol.dg",
        1e-4,
        "dg",
        "1e-4",
        "paper",
        _RATE_DG,
    ),
    Default(
        "frictional-rate-paper",
        "outputs.save_every",
        20,
        "save_every",
        "2",
        "paper",
        "the paper's every 2e-3 of strain (20 x 1e-4): the row 2",
    ),
    Default(
        "frictional-rate-paper",
        "system.samples",
        1,
        "samples_rate_256",
        "1",
        "paper",
        "the paper's one sample a rate: at N = 16384 one sample fills the cores (a batch buys little)",
    ),
    Default("frictional-rate-paper", "mechanics.frictional", True, "frictional", "true", "model", _MU),
    # frictional quasi-static
    Default(
        "frictional-quasistatic-small",
        "mechanics.dt",
        0.0,
        "dt",
        "0.02",
        "tables",
        _DT + " (the same integrator and contact law as the finite-rate table)",
    ),
    Default(
        "frictional-quasistatic-small",
        "protocol.dg",
        1e-3,
        "qs_dg",
        "1e-3",
        "tables",
        "changed from 2e-3: the coarsest row that keeps both events within 5e-3 and the mean stress after jamming within tolerance; 2e-3 missed the first plastic event and moved the mean stress by 8.9e-2, at 0.56x the steps of 1e-3",
    ),
    Default(
        "frictional-quasistatic-small",
        "protocol.ke_tol",
        1e-12,
        "ke_tol",
        "1e-12",
        "tables",
        "the loosest row with Z, the cluster and both events exact; tighter buys nothing while the 2e4 cap binds (the cap's own error is 50x larger, table max_relax_steps)",
    ),
    Default(
        "frictional-quasistatic-small",
        "protocol.max_relax_steps",
        20000,
        "max_relax_steps",
        "20000",
        "tables",
        "no cap up to 2e4 reproduces the 6e4 path (the error is not monotonic in the cap); 2e4 is the smallest cap at which most relaxations (56 %) end by ke_tol rather than the cap, against 6 % at 1e4 and none below",
    ),
    Default(
        "frictional-quasistatic-small",
        "protocol.check_every",
        500,
        "check_every",
        "500",
        "tables",
        "the fastest row within every tolerance: checking every 100 steps costs 2.3x the dynamics time for the same steps",
    ),
    Default(
        "frictional-quasistatic-small",
        "protocol.force_tol",
        1e-11,
        None,
        None,
        "not measured",
        "the paper's force criterion, not varied: it ended 0-12 % of the bench's relaxations (the kinetic "
        "criterion and the cap the rest)",
    ),
    Default("frictional-quasistatic-small", "outputs.save_every", 1, "ke_tol", "1e-12", "tables", _QS_SAVE),
    Default(
        "frictional-quasistatic-small",
        "system.samples",
        2,
        "samples_rate_256",
        "2",
        "tables",
        "the DEM kernel's batch throughput (finite-rate table, the same kernel; not measured quasi-statically, "
        "where a relaxed sample waits for the others); 2 samples keep the scene at tens of minutes",
    ),
    Default("frictional-quasistatic-small", "mechanics.frictional", True, "frictional", "true", "model", _MU),
    Default(
        "frictional-quasistatic-paper",
        "mechanics.dt",
        0.0,
        "dt",
        "0.02",
        "tables",
        _DT + " (the same integrator and contact law as the finite-rate table)",
    ),
    Default(
        "frictional-quasistatic-paper",
        "protocol.dg",
        1e-3,
        "qs_dg",
        "1e-3",
        "paper",
        "the paper's dg; at the small scene's cap the row is 0.10 from dg = 5e-4 in stress, a dependence the "
        "paper's cap (relaxations that end by the criterion) should remove; not measured at that cap",
    ),
    Default(
        "frictional-quasistatic-paper",
        "protocol.ke_tol",
        1e-19,
        "ke_tol",
        "1e-14",
        "paper",
        "the paper's, with its 2e9-step cap; the row 1e-14 (the table's reference) is the tightest measured: "
        "from 1e-12 to 1e-14 the path moved by 2.7e-3 in stress, so 1e-19 is well inside the converged range; "
        "its cost (relaxations run to the criterion) the bench cannot extrapolate",
    ),
    Default(
        "frictional-quasistatic-paper",
        "protocol.max_relax_steps",
        2000000000,
        "max_relax_steps",
        "60000",
        "paper",
        "the paper's 2e9: effectively no cap, so every relaxation ends by a criterion; the 6e4 reference row still ended 18 % of its relaxations at the cap",
    ),
    Default(
        "frictional-quasistatic-paper",
        "protocol.check_every",
        1000,
        "check_every",
        "2000",
        "tables",
        "between the rows 500 and 2000, both within every tolerance; at the paper's cap a check every 1000 steps is a negligible overshoot",
    ),
    Default("frictional-quasistatic-paper", "outputs.save_every", 1, "ke_tol", "1e-14", "tables", _QS_SAVE),
    Default(
        "frictional-quasistatic-paper",
        "system.samples",
        1,
        "samples_rate_256",
        "1",
        "paper",
        "the paper's one sample: at N = 16384 one sample fills the cores",
    ),
    Default("frictional-quasistatic-paper", "mechanics.frictional", True, "frictional", "true", "model", _MU),
    # engines: the same physics, chosen by cost
    *[
        Default(name, "mechanics.engine", "auto", "aqs_engine", "numba", "tables", _AQS_ENGINE)
        for name in ("frictionless-aqs-small", "frictionless-aqs-paper")
    ],
    *[
        Default(name, "mechanics.fire_dt_max", 0.6, "fire_dt_max", "0.6", "tables", _FIRE_DT)
        for name in ("frictionless-aqs-small", "frictionless-aqs-paper")
    ],
    *[
        Default(name, "mechanics.engine", "auto", "engine", "numba", "tables", _ENGINE)
        for name in (
            "dem-run-small",
            "frictional-rate-small",
            "frictional-rate-paper",
            "frictional-quasistatic-small",
            "frictional-quasistatic-paper",
        )
    ],
]


def overrides_for(knob: str, value: str, radii=None) -> list[str]:
    """The scene overrides of one knob value (on top of :data:`BENCH`)."""
    if knob == "dt":
        return _dt_overrides(value)
    if knob == "f_tol":
        f = float(value)
        return [f"mechanics.f_tol={f:g}", f"mechanics.contact_tol={max(1e-11, 10 * f):g}"]
    if "@" in value:  # a reference at another f_tol
        v, f = value.split("@")
        return overrides_for(knob, v) + overrides_for("f_tol", f)
    if knob == "minimizer":
        return [f'mechanics.minimizer="{value}"']
    if knob == "neighbor":
        mode, _, skin = value.partition(":")
        return [f'mechanics.neighbor="{mode}"'] + ([f"mechanics.skin={skin}"] if skin else [])
    if knob == "dg":
        return [
            "mechanics.dt=0.025",
            f"protocol.dg={value}",
            f"outputs.save_every={max(1, round(5e-3 / float(value)))}",
        ]
    if knob == "ke_tol":
        return [f"protocol.ke_tol={value}", "protocol.max_relax_steps=20000"]
    if knob == "max_relax_steps":
        return ["protocol.ke_tol=1e-12", f"protocol.max_relax_steps={value}"]
    if knob == "aqs_dg":
        return [f"protocol.dg={value}", "mechanics.f_tol=1e-12", "mechanics.contact_tol=1e-11"]
    if knob == "qs_dg":
        return [f"protocol.dg={value}", "protocol.ke_tol=1e-12", "protocol.max_relax_steps=20000"]
    if knob == "check_every":
        return [f"protocol.check_every={value}", "protocol.ke_tol=1e-12", "protocol.max_relax_steps=20000"]
    if knob in ("samples", "samples_aqs_256", "samples_rate_256"):
        return [f"system.samples={value}"]
    if knob == "frictional":
        return ["mechanics.mu=0.0", f"mechanics.frictional={value}"]
    if knob == "rigidity":
        return [f"outputs.rigidity={value}"]
    if knob == "fire_dt_max":
        return [f"mechanics.fire_dt_max={value}"]
    if knob in ("engine", "aqs_engine"):
        return [f'mechanics.engine="{value}"']
    if knob == "save_every":
        return [f"outputs.save_every={value}", "outputs.checkpoint_every=1000"]
    from jamjax.errors import InputError  # here, not at the top: `jamjax bench --help` needs no JAX

    raise InputError(f"--knob {knob!r}: one of {', '.join(KNOBS)}")


def _dt_limits():
    from jamjax import dem
    from jamjax.packing import bidisperse_radii

    return dem.time_step_limits(bidisperse_radii(128, 1.4), dem.DEMParams())


DT_RATE = 1e-3  # the dt knob's shear rate
DT_CYCLE = 27  # its cycle lasts 27 default steps t_c / 50


def _dt_overrides(value: str) -> list[str]:
    """dt = T / n (n whole) for a cycle of fixed length T = 27 t_c / 50 at the fixed rate: every row
    has the same dg and rate, and differs from the others in dt alone."""
    lim = _dt_limits()
    period = DT_CYCLE * lim["contact_time"] / 50.0
    if value == "limit":
        n = math.ceil(period / (0.99 * lim["dt_limit"]))
    else:
        n = max(1, round(period / (float(value) * lim["contact_time"])))
    return [f"mechanics.dt={period / n!r}", f"protocol.dg={DT_RATE * period!r}"]


# -- one run, in a child interpreter -------------------------------------------------------------
def _child(scene: str, out: str, overrides: list[str]) -> None:
    import resource

    import jamjax  # noqa: F401
    from protocols import registry, runner
    from protocols import scene as scene_mod

    sc = scene_mod.load(scene, overrides)
    proto = registry.protocol(sc.kind)(sc, log=lambda *a: None)
    t0 = time.perf_counter()
    summary = runner.run(proto, pathlib.Path(out), overwrite=True, progress=False)
    wall = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    res = dict(
        wall_s=wall,
        peak_rss_mb=rss,
        failed=summary.get("failed_samples") or [],
        first_jamming_strain=summary.get("first_jamming_strain"),
        dt=summary.get("dt"),
        timing=summary.get("timing"),
        engine=summary.get("engine"),
    )
    (pathlib.Path(out) / "bench.json").write_text(json.dumps(res))


def run_one(scene: str, overrides: list[str], work: pathlib.Path, cache: dict) -> dict:
    from protocols import scene as scene_mod

    key = json.dumps(scene_mod.load(scene, overrides).config, sort_keys=True, default=str)  # the resolved scene
    if key in cache:
        return cache[key]
    out = work / f"run{len(cache)}"
    env = dict(os.environ)
    root = str(pathlib.Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    p = subprocess.run(
        [sys.executable, "-m", "protocols.tradeoff", "_child", scene, str(out), json.dumps(overrides)],
        env=env,
        capture_output=True,
        text=True,
    )
    if p.returncode != 0:
        res = dict(error=(p.stderr.strip().splitlines() or ["?"])[-1])
    else:
        from protocols.outputs import read_steps

        res = json.loads((out / "bench.json").read_text())
        res["steps"] = {k: v.tolist() for k, v in read_steps(out / "steps.csv").items()}
        res["work"] = work_of(res)
    cache[key] = res
    return res


def work_of(res: dict) -> float | None:
    """The load-independent cost of a run: FIRE/L-BFGS iterations (AQS), DEM steps of the
    relaxations (quasi-static, every cycle saved in the bench) or DEM steps (finite rate)."""
    st = res["steps"]
    if "iterations" in st:
        return float(np.sum(st["iterations"]))
    if "relax_steps" in st:
        return float(np.sum(st["relax_steps"]))
    if "time" in st and res.get("dt"):
        n_samples = len(np.unique(st["sample"]))
        return float(np.max(st["time"]) / res["dt"] * n_samples)
    return None


def relaxed_share(steps: dict) -> dict:
    """Quasi-static: the share of the relaxations (every cycle saved) that a criterion ended
    (force or kinetic energy) rather than the step cap; {} for other protocols."""
    if "relax_criterion" not in steps:
        return {}
    c = np.asarray(steps["relax_criterion"])[np.asarray(steps["step"]) > 0]
    return {"relaxed_share": float(np.mean((c == 1) | (c == 2))) if c.size else math.nan}


# -- errors against the reference ----------------------------------------------------------------
def _per_sample(steps: dict, b: int, col: str):
    s = np.asarray(steps["sample"])
    k = s == b
    return np.asarray(steps["strain"])[k], np.asarray(steps[col])[k]


def _first(strain, mask):
    i = np.flatnonzero(mask)
    return float(strain[i[0]]) if i.size else math.nan


def _events(steps: dict, b: int, kind: str, sigma_scale: float):
    g, sig = _per_sample(steps, b, "shear_stress")
    if kind == "aqs":
        jam = _first(g, np.asarray(_per_sample(steps, b, "jammed")[1]) > 0)
    else:
        jam = _first(g, _per_sample(steps, b, "largest_cluster_fraction")[1] > 0.5)
    drop = np.zeros_like(sig, bool)
    drop[1:] = (sig[1:] < sig[:-1] - 0.01 * sigma_scale) & (g[1:] > (jam if math.isfinite(jam) else np.inf))
    return jam, _first(g, drop)


SERIES = [
    ("pressure", "rel"),
    ("shear_stress", "rel"),
    ("z_nr", "abs"),
    ("z_mu", "abs"),
    ("largest_cluster_fraction", "abs"),
]


def compare(run: dict, ref: dict, kind: str, common: bool = False) -> dict:
    """Errors of ``run`` against ``ref`` (see the module docstring); NaN where not measurable.
    ``common``: the series only at the reference strains the run has too (a knob that changes the
    strain step: interpolating a coarser run across a jump, e.g. the jamming step, is no error of
    the step)."""
    out = {}
    if "error" in run or "error" in ref:
        return out
    ss, sr = run["steps"], ref["steps"]
    samples = np.unique(np.asarray(ss["sample"])).astype(int)
    b_ref = int(np.unique(np.asarray(sr["sample"]))[0])
    sig_scale = float(np.max(np.abs(_per_sample(sr, b_ref, "shear_stress")[1])))
    jr, pr = _events(sr, b_ref, kind, sig_scale)
    # the series are compared up to the reference's first plastic event: past it the paths of two
    # runs that differ in round-off or tolerance part for good (avalanches are chaotic), and only
    # statistics can be compared (err_mean_shear_stress: the mean after jamming)
    window = pr if math.isfinite(pr) else np.inf
    for col, how in SERIES:
        if col not in ss or col not in sr:
            continue
        errs = []
        gr, xr = _per_sample(sr, b_ref, col)
        keep = gr < window - 1e-12
        gr, xr = gr[keep], xr[keep]
        for b in samples:
            g, x = _per_sample(ss, int(b), col)
            lo, hi = max(g.min(), gr.min()), min(g.max(), gr.max())
            k = (gr >= lo - 1e-12) & (gr <= hi + 1e-12)
            if common:
                k &= np.min(np.abs(gr[:, None] - g[None, :]), axis=1) < 1e-9
            d = np.abs(np.interp(gr[k], g, x) - xr[k])
            scale = np.max(np.abs(xr)) if how == "rel" else 1.0
            errs.append(float(np.max(d) / scale) if d.size and scale > 0 else math.nan)
        out[f"err_{col}"] = float(np.max(errs))
    gr, xr = _per_sample(sr, b_ref, "shear_stress")
    m_ref = float(np.mean(xr[gr >= jr])) if math.isfinite(jr) else math.nan
    means = []
    for b in samples:
        g, x = _per_sample(ss, int(b), "shear_stress")
        means.append(
            abs(float(np.mean(x[g >= jr])) - m_ref) / sig_scale if math.isfinite(jr) and np.any(g >= jr) else math.nan
        )
    out["err_mean_shear_stress"] = float(np.max(means))
    jam, plast = [], []
    for b in samples:
        j, p = _events(ss, int(b), kind, sig_scale)
        jam.append(
            abs(j - jr)
            if math.isfinite(j) and math.isfinite(jr)
            else (0.0 if not (math.isfinite(j) or math.isfinite(jr)) else math.inf)
        )
        plast.append(
            abs(p - pr)
            if math.isfinite(p) and math.isfinite(pr)
            else (0.0 if not (math.isfinite(p) or math.isfinite(pr)) else math.inf)
        )
    out.update(
        err_jamming_strain=float(np.max(jam)),
        err_first_plastic=float(np.max(plast)),
        ref_jamming_strain=jr,
        ref_first_plastic=pr,
    )
    return out


# -- a knob ----------------------------------------------------------------------------------------
def aqs_start(work: pathlib.Path, scene: str, cache: dict, extra=()) -> str:
    """The prepared AQS start shared by every run (a LAMMPS data file in ``work``); ``extra``:
    bench overrides of the knob (another N gets its own start)."""
    tag = "".join(c if c.isalnum() else "_" for c in "_".join(o for o in extra if o.startswith("system.")))
    path = work / (f"aqs_start{('_' + tag) if tag else ''}.data")
    if not path.exists():
        res = run_one(scene, BENCH["aqs"] + list(extra) + AQS_PREPARE, work, cache)
        if "error" in res:
            from jamjax.errors import InputError

            raise InputError(f"preparing the AQS bench start failed: {res['error']}")
        src = work / f"run{len(cache) - 1}" / "final_sample0.data"
        path.write_bytes(src.read_bytes())
    return str(path)


def run_knob(
    scene: str,
    knob: str,
    values: list[str] | None = None,
    work: pathlib.Path | None = None,
    cache: dict | None = None,
    log=print,
) -> dict:
    """Reference and one run per value of ``knob`` on the bench-sized ``scene``: a dict with ``rows``."""
    from jamjax.errors import InputError
    from protocols import scene as scene_mod

    if knob not in KNOBS:
        raise InputError(f"--knob {knob!r}: one of {', '.join(KNOBS)}")
    kb = KNOBS[knob]
    kind = scene_mod.load(scene).kind
    if kind != kb.kind:
        raise InputError(f"--knob {knob} applies to {kb.kind} scenes; {scene!r} is {kind}")
    work = pathlib.Path(work or tempfile.mkdtemp(prefix="jamjax-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    cache = {} if cache is None else cache
    base = list(BENCH[kind]) + list(kb.bench)
    if kind == "aqs":
        base.append(f'initial.lammps_data="{aqs_start(work, scene, cache, kb.bench)}"')
    values = list(values or kb.values)
    ref = run_one(scene, base + overrides_for(knob, kb.reference), work, cache)
    if "error" in ref:
        raise InputError(f"the reference run ({knob} = {kb.reference}) failed: {ref['error']}")
    rows = []
    for v in [kb.reference] + values:
        ov = overrides_for(knob, v)
        t0 = time.perf_counter()
        res = run_one(scene, base + ov, work, cache)
        row = dict(
            value=v,
            overrides=ov,
            wall_s=res.get("wall_s"),
            peak_rss_mb=res.get("peak_rss_mb"),
            work=res.get("work"),
            error=res.get("error"),
            failed=res.get("failed"),
            engine=res.get("engine"),
        )
        if "steps" in res:
            n_rows = len(res["steps"]["sample"])
            row["samples"] = int(len(np.unique(res["steps"]["sample"])))
            row["sample_steps_per_s"] = n_rows / res["wall_s"]
            if res.get("work"):
                row["work_per_s"] = res["work"] / res["wall_s"]
                if (res.get("timing") or {}).get("dynamics_s"):
                    row["work_per_dynamics_s"] = res["work"] / res["timing"]["dynamics_s"]
            if res.get("dt"):
                row["dt"] = res["dt"]
            row.update(relaxed_share(res["steps"]))
            row.update(compare(res, ref, kind, common=kb.common))
            if res.get("timing"):
                row["analysis_s"] = res["timing"].get("analysis_s")
                row["dynamics_s"] = res["timing"].get("dynamics_s")
        rows.append(row)
        log(
            f"{knob} = {v:>14s}: "
            + (
                f"error: {row['error']}"
                if row.get("error")
                else f"{row['wall_s']:7.2f} s ({time.perf_counter() - t0:5.1f} s with start-up), "
                + ", ".join(f"{k[4:]} {row[k]:.2g}" for k in row if k.startswith("err_"))
            )
        )
    return dict(
        scene=scene,
        knob=knob,
        kind=kind,
        doc=kb.doc,
        label=kb.label,
        reference=kb.reference,
        bench_overrides=base,
        rows=rows,
    )


def format_table(res: dict) -> str:
    cols = [
        ("wall_s", "wall s", "{:.2f}"),
        ("dynamics_s", "of it dynamics s", "{:.2f}"),
        ("analysis_s", "of it analysis s", "{:.2f}"),
        ("work", "work (iterations or DEM steps)", "{:.3g}"),
        ("peak_rss_mb", "peak RSS MB", "{:.0f}"),
        ("relaxed_share", "relaxations ended by force_tol or ke_tol (not the cap)", "{:.0%}"),
        ("sample_steps_per_s", "sample-steps/s", "{:.3g}"),
        ("work_per_s", "work/s (sample-iterations or sample-DEM-steps)", "{:.3g}"),
        ("work_per_dynamics_s", "work per dynamics s", "{:.3g}"),
        ("err_pressure", "err P (rel)", "{:.1e}"),
        ("err_shear_stress", "err sigma (rel)", "{:.1e}"),
        ("err_z_nr", "err Z_NR", "{:.2g}"),
        ("err_z_mu", "err Z_mu", "{:.2g}"),
        ("err_largest_cluster_fraction", "err cluster frac", "{:.2g}"),
        ("err_mean_shear_stress", "err mean sigma after jamming (rel)", "{:.1e}"),
        ("err_jamming_strain", "err gamma_J", "{:.2g}"),
        ("err_first_plastic", "err gamma_plastic", "{:.2g}"),
    ]
    present = [
        c
        for c in cols
        if any(
            r.get(c[0]) is not None and not (isinstance(r.get(c[0]), float) and math.isnan(r[c[0]]))
            for r in res["rows"]
        )
    ]
    head = f"| {res['label']} | " + " | ".join(c[1] for c in present) + " |"
    lines = [head, "|" + " --- |" * (len(present) + 1)]
    for i, r in enumerate(res["rows"]):
        name = f"{r['value']} (reference)" if i == 0 else r["value"]
        if r.get("error"):
            lines.append(f"| {name} | refused or failed: {r['error']} |" + " |" * (len(present) - 1))
            continue
        cells = []
        for key, _, fmt in present:
            v = r.get(key)
            cells.append("" if v is None else ("never" if v == math.inf else fmt.format(v)))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def pareto_plot(res: dict, path: pathlib.Path, err_keys=("err_shear_stress", "err_z_nr", "err_jamming_strain")):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.6))
    for key in err_keys:
        pts = [
            (r["wall_s"], r.get(key), r["value"])
            for r in res["rows"][1:]
            if r.get(key) is not None and not r.get("error") and math.isfinite(r[key])
        ]
        if not pts:
            continue
        floor = 1e-16
        ax.plot([p[0] for p in pts], [max(p[1], floor) for p in pts], "o-", label=key[4:])
        for x, y, v in pts:
            ax.annotate(v, (x, max(y, floor)), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set(
        xlabel="wall time (s)",
        ylabel="error vs reference (floored at 1e-16)",
        yscale="log",
        title=f"{res['knob']} ({res['scene']})",
    )
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(args) -> int:
    values = args.values.split(",") if args.values else None
    res = run_knob(args.scene, args.knob, values, work=args.work)
    print(format_table(res))
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(res, indent=1, default=float) + "\n")
        print(f"saved {args.json}")
    return 0


def add_parser(sub) -> None:
    b = sub.add_parser(
        "bench", help="speed against accuracy of one knob on a bench-sized scene (reference run plus one run per value)"
    )
    b.add_argument("scene", help="a bundled scene name or .toml of the knob's protocol")
    b.add_argument(
        "--knob", required=True, choices=list(KNOBS), help="; ".join(f"{k}: {v.doc}" for k, v in KNOBS.items())
    )
    b.add_argument("--values", default="", help="comma-separated values (default: the knob's list)")
    b.add_argument("--work", default=None, help="folder for the runs (default: a temporary folder)")
    b.add_argument("--json", default="", help="also save the rows to this JSON file")


if __name__ == "__main__":
    if len(sys.argv) >= 2 and sys.argv[1] == "_child":
        _child(sys.argv[2], sys.argv[3], json.loads(sys.argv[4]))
