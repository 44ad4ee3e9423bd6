"""jamjax: sheared bidisperse disks in JAX.

Importing jamjax turns on 64-bit floats in JAX (``jax_enable_x64``): every physics tolerance of the
project (forces to 1e-12, contacts at 1e-11 overlap, energies at 1e-16 per particle) is far below
float32 resolution. The switch is logged on the ``jamjax`` logger and exposed as ``jamjax.X64``.
It also picks the CPU model numba tunes the CPU kernels for and whether LLVM's SLP vectoriser runs
(:mod:`jamjax.numba_cpu`), exposed as ``jamjax.NUMBA_CPU`` and ``jamjax.NUMBA_SLP``.
"""

import logging as _logging

from jamjax import numba_cpu as _numba_cpu

NUMBA_CPU = _numba_cpu.apply()
NUMBA_SLP = _numba_cpu.slp_on()

import jax as _jax  # noqa: E402

_jax.config.update("jax_enable_x64", True)
X64 = bool(_jax.config.read("jax_enable_x64"))
_logging.getLogger("jamjax").info("jamjax: jax_enable_x64 is on; all physics runs in float64")
_logging.getLogger("jamjax").info("jamjax: numba tunes for the CPU model %s (SLP vectoriser %s)", NUMBA_CPU, NUMBA_SLP)

from jamjax.cell import Cell, box_matrix, remap_fractional, shear_cell, to_cartesian, to_fractional  # noqa: E402
from jamjax.errors import InputError, JamjaxError, check_tolerance  # noqa: E402
from jamjax.packing import (  # noqa: E402
    Packing,
    bidisperse_radii,
    box_side,
    masses,
    moments_of_inertia,
    packing_fraction,
    random_packing,
)

__version__ = "0.1.0"
__all__ = [
    "X64",
    "NUMBA_CPU",
    "JamjaxError",
    "InputError",
    "check_tolerance",
    "Cell",
    "box_matrix",
    "shear_cell",
    "remap_fractional",
    "to_cartesian",
    "to_fractional",
    "Packing",
    "bidisperse_radii",
    "box_side",
    "masses",
    "moments_of_inertia",
    "random_packing",
    "packing_fraction",
]
