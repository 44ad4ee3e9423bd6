"""The protocols a scene can name (``[protocol] kind``), imported only when asked for.

Each protocol module holds ``SCHEMA`` (its scene keys) and ``PROTOCOL`` (a
:class:`protocols.framework.runner.Protocol` subclass); some serve several kinds and give
``schema_for(kind)``. Adding a protocol is one line here.
"""

from __future__ import annotations

import importlib

KINDS = {
    "aqs": ("protocols.aqs", "frictionless disks, athermal quasistatic shear (FIRE after each strain step)"),
    "dem-run": ("protocols.dem_run", "plain DEM for a number of time steps (frictional or not)"),
    "finite-rate": (
        "protocols.frictional_shear",
        "frictional disks sheared at a finite rate (affine dg + DEM for dg/gdot)",
    ),
    "quasi-static": ("protocols.frictional_shear", "frictional disks, affine dg + DEM relaxation to force balance"),
}


def module(kind: str):
    return importlib.import_module(KINDS[kind][0])


def schema(kind: str) -> dict:
    m = module(kind)
    return m.schema_for(kind) if hasattr(m, "schema_for") else m.SCHEMA


def protocol(kind: str):
    """The protocol class of ``kind``."""
    m = module(kind)
    return m.protocol_for(kind) if hasattr(m, "protocol_for") else m.PROTOCOL


def describe() -> str:
    return "; ".join(f"{k}: {d}" for k, (_, d) in KINDS.items())
