"""Scene schemas and ``steps.csv`` columns of the ``finite-rate`` and ``quasi-static`` protocols
(:mod:`protocols.frictional_shear`)."""

from __future__ import annotations

import math

from jamjax.errors import InputError
from protocols import dem_run
from protocols.framework.schema import Field, merge_schema

_pos = dict(lo=0.0, lo_open=True)

COMMON_SCHEMA = {
    "system": dem_run.SCHEMA["system"],
    "initial": dem_run.SCHEMA["initial"],
    "mechanics": dem_run.SCHEMA["mechanics"],
    "prepare": {
        "minimize": Field(
            bool,
            True,
            doc="FIRE-minimise the frictionless energy of the random start (an "
            "unjammed, force-free state below phi_J; replaces system.relax_steps)",
        ),
        "f_tol": Field(float, 1e-12, tolerance=True, doc="FIRE stops at max_i |F_i| < f_tol"),
        "max_iterations": Field(int, 200_000, lo=1, doc="FIRE iteration cap"),
    },
    "analysis": {
        "delta_m": Field(float, 1e-12, lo=0.0, doc="mobilized if |f_t|/|f_n| > mu - delta_m"),
        "force_threshold": Field(
            float,
            1e-6,
            lo=0.0,
            hi=1.0,
            hi_open=True,
            doc="a contact with |f_n| <= force_threshold * mean |f_n| carries no force: not a contact for Z, "
            "rattlers and the pebble game (docs/frictional-shear.md)",
        ),
        "l": Field(int, 2, lo=0, hi=5, doc="trivial motions of the (3, l) pebble game (2: the paper)"),
        "w_fit_rates": Field(
            object,
            [],
            check=lambda v, name: _rates(v, name, empty_ok=True),
            doc="shear rates whose W enter the power-law fit of W(gdot) (a list; [] = every rate of the run)",
        ),
        "rattlers": Field(
            str,
            "auto",
            choices=("auto", "frictional", "force_balanced", "frictionless", "none"),
            doc="rattler rule (auto: frictional at finite rate, force_balanced quasi-statically)",
        ),
    },
    "outputs": {
        "save_every": Field(int, 10, lo=1, doc="shear cycles between analysed and saved steps"),
        "checkpoint_every": Field(int, 100, lo=1, doc="shear cycles between checkpoints (a multiple of save_every)"),
        "plot": Field(bool, True, doc="write pressure and rigidity figures"),
    },
}


def _rates(value, name, empty_ok=False):
    vals = value if isinstance(value, list) else [value]
    if empty_ok and vals == []:
        return
    if not vals or any(
        isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0 for v in vals
    ):
        raise InputError(f"{name} = {value!r}: give a positive number or a non-empty list of positive numbers")


def _counts(value, name):
    if not isinstance(value, list) or any(isinstance(v, bool) or not isinstance(v, int) or v < 1 for v in value):
        raise InputError(f"{name} = {value!r}: give a list of positive sample counts, one per shear rate (or [])")


SCHEMAS = {
    "finite-rate": merge_schema(
        COMMON_SCHEMA,
        {
            "protocol": {
                "dg": Field(float, 1e-4, **_pos, hi=0.05, doc="strain of one affine step"),
                "gamma_max": Field(float, 0.5, **_pos, doc="total strain (the start's included)"),
                "shear_rate": Field(object, 1e-4, check=_rates, doc="gdot, a number or a list (one run per rate)"),
                "rate_samples": Field(
                    object,
                    [],
                    check=_counts,
                    doc="samples per rate of a rate list (same length; [] = system.samples for every rate)",
                ),
            }
        },
    ),
    "quasi-static": merge_schema(
        COMMON_SCHEMA,
        {
            "protocol": {
                "dg": Field(float, 1e-3, **_pos, hi=0.05, doc="strain of one affine step"),
                "gamma_max": Field(float, 0.5, **_pos, doc="total strain (the start's included)"),
                "relax": Field(
                    str,
                    "damped",
                    choices=("damped", "fire"),
                    doc="relaxation after each strain step: FIRE on the DEM dynamics, or damped DEM (the paper's)",
                ),
                "force_tol": Field(
                    float, 1e-11, **_pos, doc="relaxed when sum_i |F_i| < force_tol and sum_i |T_i| < torque_tol"
                ),
                "torque_tol": Field(float, 0.0, lo=0.0, doc="torque tolerance (0: the same as force_tol)"),
                "balance_tol": Field(
                    float,
                    0.0,
                    lo=0.0,
                    hi=1.0,
                    doc="also needs max_i |F_i| < balance_tol * mean contact force to count as balanced (0: off)",
                ),
                "ke_tol": Field(float, 1e-19, lo=0.0, doc="also relaxed when the kinetic energy < ke_tol (0: off)"),
                "max_relax_steps": Field(int, 200_000, lo=1, doc="DEM steps cap per relaxation"),
                "check_every": Field(int, 100, lo=1, doc="DEM steps between checks of the criteria"),
            }
        },
    ),
}

BASE_COLUMNS = [
    "sample",
    "step",
    "strain",
    "tilt",
    "time",
    "kinetic_energy",
    "pressure",
    "shear_stress",
    "n_contacts",
    "z",
    "z_nr",
    "n_mobilized",
    "z_mu",
    "n_rattlers",
    "largest_cluster",
    "largest_cluster_fraction",
    "largest_cluster_fraction_nr",
    "n_clusters",
    "p_inf",
    "n_independent",
    "n_redundant",
    "n_weak_contacts",
    "mean_contact_force",
    "mean_net_force",
    "max_net_force",
    "status",
]


def schema_for(kind: str) -> dict:
    return SCHEMAS[kind]
