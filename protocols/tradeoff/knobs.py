"""The knobs of ``jamjax bench``: the bench-sized scenes (:data:`BENCH`), each knob's values and
reference (:data:`KNOBS`), and how a value becomes scene overrides (:func:`overrides_for`).
No JAX at import (``jamjax bench --help`` lists the knobs)."""

from __future__ import annotations

import dataclasses
import math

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
