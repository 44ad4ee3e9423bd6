"""Rigidity analysis of disk packings: contacts, rattlers, (k, l) pebble game, percolation,
and fits of the transition (rigidity.fits).

NumPy arrays in, NumPy arrays out; no JAX. See docs/rigidity.md.
"""

from ._checks import NotComputedError, RigidityError, box_matrix
from .analysis import analyse, pebble_edges
from .contacts import Contacts, find_pairs, force_carrying, minimum_image, mobilized
from .draw import draw_clusters, to_networkx
from .fits import (
    FitError,
    LogisticFit,
    PowerLawFit,
    PowerLawMLE,
    collapse,
    detect_jumps,
    fit_logistic,
    fit_power_law,
    log_binned_histogram,
    power_law_mle,
)
from .pebble import PebbleGame
from .percolation import Percolation
from .rattlers import Rattlers
from .readers import ReadError, Snapshot, read_edgelist, read_jamjax, read_lammps, read_rigidlibrary
from .rigidlibrary_walk import RigidLibraryWalk

__all__ = [
    "Contacts",
    "FitError",
    "LogisticFit",
    "NotComputedError",
    "PebbleGame",
    "Percolation",
    "PowerLawFit",
    "PowerLawMLE",
    "Rattlers",
    "ReadError",
    "RigidLibraryWalk",
    "RigidityError",
    "Snapshot",
    "analyse",
    "box_matrix",
    "collapse",
    "detect_jumps",
    "draw_clusters",
    "find_pairs",
    "force_carrying",
    "fit_logistic",
    "fit_power_law",
    "log_binned_histogram",
    "minimum_image",
    "mobilized",
    "pebble_edges",
    "power_law_mle",
    "read_edgelist",
    "read_jamjax",
    "read_lammps",
    "read_rigidlibrary",
    "to_networkx",
]
