"""Scene schema, checks across keys and ``steps.csv`` columns of the ``aqs`` protocol
(:mod:`protocols.aqs`)."""

from __future__ import annotations

import numpy as np

from jamjax.engines import resolve_engine
from jamjax.errors import InputError
from jamjax.packing import box_side
from protocols.framework.schema import Field

_pos = dict(lo=0.0, lo_open=True)
_frac = dict(lo=0.0, hi=1.0, lo_open=True, hi_open=True)
# FIRE's largest time step: measured in docs/speed-accuracy.md (knob fire_dt_max) and in
# benchmarks/bench_aqs_lammps.py; at 0.9 FIRE took ~10x the iterations of 0.8 and one step did not converge in 2e6
FIRE_DT_MAX = 0.6
FIRE_DT_LIMIT = 0.85


def _check_fire_dt_max(value, name):
    if value > FIRE_DT_LIMIT:
        raise InputError(
            f"{name} = {value!r}: FIRE's velocity Verlet turns unstable on these contacts near "
            f"2 / sqrt(lambda_max) ~ 0.92 (at 0.9 FIRE took ~10x the iterations and one step did not converge in 2e6); use {name} <= {FIRE_DT_LIMIT}"
        )


SCHEMA = {
    "system": {
        "n": Field(int, 128, lo=2, doc="number of disks, 50:50 small (d = 1) and large"),
        "ratio": Field(float, 1.4, **_pos, doc="diameter ratio large / small"),
        "phi": Field(float, 0.845, **_frac, doc="packing fraction of the sheared state"),
        "samples": Field(int, 4, lo=1, doc="independent samples, run as one vmapped batch"),
        "seed": Field(int, 0, lo=0, doc="sample b starts from random positions with seed + b"),
    },
    "initial": {
        "lammps_data": Field(str, "", doc="start every sample from this LAMMPS data file (skips preparation)"),
    },
    "prepare": {
        "anneal": Field(bool, True, doc="Brownian annealing before the jamming search"),
        "anneal_phi": Field(float, 0.90, **_frac, doc="packing fraction of the annealing run"),
        "anneal_temperature": Field(float, 1e-3, lo=0.0, doc="temperature (units of eps)"),
        "anneal_steps": Field(int, 100_000, lo=0, doc="Brownian steps"),
        "anneal_dt": Field(float, 0.1, lo=0.0, hi=0.2, lo_open=True, doc="Brownian time step (stable below ~0.17)"),
        "search_phi_start": Field(float, 0.80, **_frac, doc="start of the O'Hern search"),
        "search_dphi": Field(float, 1e-2, **_pos, doc="initial compression step"),
        "search_dphi_min": Field(float, 1e-6, **_pos, doc="stop when the step falls below this"),
    },
    "mechanics": {
        "f_tol": Field(float, 1e-12, tolerance=True, doc="FIRE stops at max_i |F_i| < f_tol"),
        "max_iterations": Field(int, 200_000, lo=1, doc="FIRE iteration cap per minimisation"),
        "contact_tol": Field(float, 1e-11, tolerance=True, doc="overlap above which a pair is a contact"),
        "e_tol": Field(float, 1e-16, lo=0.0, lo_open=True, doc="jammed if E/N > e_tol"),
        "neighbor": Field(str, "auto", choices=("auto", "all-pairs", "cell-list"), doc="pair search"),
        "skin": Field(float, 0.4, **_pos, doc="neighbour-list skin (cell-list mode)"),
        "minimizer": Field(str, "fire", choices=("fire", "lbfgs"), doc="FIRE or optax L-BFGS (jamjax.minimize.lbfgs)"),
        "engine": Field(
            str,
            "auto",
            choices=("auto", "jax", "numba"),
            doc="FIRE engine: jax (jamjax.minimize.fire, jitted) or numba (jamjax.minimize.fire_kernel, CPU, same iterations at a "
            "lower cost per iteration, docs/benchmarks-aqs.md); auto = numba on a CPU (jamjax.engines)",
        ),
        "threads": Field(
            int,
            0,
            lo=0,
            doc="numba FIRE engine: host threads running the samples' strain paths (0 = every core numba "
            "uses; no effect on the jax engine or L-BFGS; no effect on any result)",
        ),
        "fire_variant": Field(
            str, "fire", choices=("fire", "fire2"), doc="fire (Bitzek 2006) or fire2 (FIRE 2.0; engine = numba only)"
        ),
        "fire_dt_max": Field(
            float,
            FIRE_DT_MAX,
            lo=0.0,
            lo_open=True,
            check=_check_fire_dt_max,
            doc="FIRE's largest time step (unit masses): 0.6 takes fewer iterations than LAMMPS's 0.4 "
            "(timestep 0.1 x tmax 4) for the same minima (docs/speed-accuracy.md, knob fire_dt_max); velocity "
            "Verlet on these contacts is unstable above 2 / sqrt(lambda_max) ~ 0.92",
        ),
    },
    "protocol": {
        "dg": Field(float, 1e-3, **_pos, doc="strain step"),
        "gamma_max": Field(float, 0.5, **_pos, doc="largest strain"),
        "stop_after_jammed": Field(
            float, 0.0, lo=0.0, doc="stop once all samples are jammed for this strain (0: run to gamma_max)"
        ),
    },
    "outputs": {
        "save_every": Field(int, 10, lo=1, doc="steps between trajectory frames"),
        "checkpoint_every": Field(int, 20, lo=1, doc="steps between checkpoints"),
        "plot": Field(bool, True, doc="write pressure_vs_strain.png"),
        "moduli": Field(
            bool,
            False,
            doc="shear and bulk moduli of every step by automatic differentiation "
            "(affine part plus the non-affine Hessian correction): steps.csv columns "
            "shear_modulus, bulk_modulus",
        ),
        "rigidity": Field(
            bool,
            True,
            doc="(2,2) pebble game of every step: rigid-cluster columns in steps.csv and "
            "cluster labels in trajectory.h5",
        ),
    },
}

COLUMNS = [
    "sample",
    "step",
    "strain",
    "tilt",
    "phi",
    "energy_per_particle",
    "pressure",
    "shear_stress",
    "z",
    "z_nr",
    "n_contacts",
    "n_rattlers",
    "max_force",
    "iterations",
    "converged",
    "jammed",
]
# the (2,2) rigidity of every step (outputs.rigidity), after the engine's columns
MODULI_COLUMNS = ["shear_modulus", "bulk_modulus"]
RIGIDITY_COLUMNS = ["largest_cluster", "largest_cluster_fraction", "largest_cluster_fraction_nr", "n_clusters", "p_inf"]


def _check(cfg):
    p, m = cfg["protocol"], cfg["mechanics"]
    if p["dg"] > 0.05:
        raise InputError(f"protocol.dg = {p['dg']}: a strain step above 0.05 is not quasistatic; use dg <= 0.05")
    pr = cfg["prepare"]
    if pr["search_dphi_min"] > pr["search_dphi"]:
        raise InputError(
            f"prepare.search_dphi_min = {pr['search_dphi_min']:g} is above prepare.search_dphi = "
            f"{pr['search_dphi']:g}: the search would stop before its first halving; lower search_dphi_min"
        )
    if m["neighbor"] != "all-pairs" and not m["skin"] > 0.2:
        raise InputError(
            f"mechanics.skin = {m['skin']:g}: FIRE moves a particle by at most 0.1 per step, which must "
            "stay below half the skin; use mechanics.skin > 0.2 (default 0.4)"
        )
    if (
        m["fire_variant"] != "fire"
        and resolve_engine(m["engine"], kind="minimize", minimizer=m["minimizer"])[0] != "numba"
    ):
        raise InputError(
            f"mechanics.fire_variant = {m['fire_variant']!r} needs mechanics.minimizer = 'fire' and "
            f"mechanics.engine = 'numba' (got {m['minimizer']!r}, {m['engine']!r})"
        )
    if m["contact_tol"] < 10 * m["f_tol"]:
        raise InputError(
            f"mechanics.contact_tol = {m['contact_tol']:g} is within 10x of mechanics.f_tol = {m['f_tol']:g}: "
            "residual overlaps of unjammed states (~f_tol) would count as contacts; raise contact_tol or lower f_tol"
        )


def _check_box(cfg, radii) -> None:
    """Refuse systems whose box is too small for the minimum image of their contacts.

    The minimum image is exact for separations below L / (2 sqrt(1 + g^2)) (0.447 L at |g| = 1/2);
    the largest contact distance is the large diameter. The densest state the run visits is the
    annealing density or the jamming search's compressions (below 0.9)."""
    sy, pr = cfg["system"], cfg["prepare"]
    if cfg["initial"]["lammps_data"]:
        return
    phi = max(sy["phi"], pr["anneal_phi"] if pr["anneal"] else 0.0, 0.9)
    side = box_side(radii, phi)
    d = 2.0 * float(np.max(radii))
    need = d * 2.0 * np.sqrt(1.25)
    if side < need:
        n_min = int(np.ceil(sy["n"] * (need / side) ** 2))
        raise InputError(
            f"system.n = {sy['n']}: the box side L = {side:.3g} at phi = {phi:g} is too small for the "
            f"contact distance {d:g} (minimum image in a cell tilted to 1/2 needs L > {need:.3g}); "
            f"use system.n >= {n_min}"
        )
