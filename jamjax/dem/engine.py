"""The two engines that run a DEM simulator's batched calls, chosen once by :func:`jamjax.dem.simulator`.

An engine runs one call on a batch (leading B) and returns the new states with their ``status``
bits; it does no overflow handling (the simulator's host loop grows the capacities and redoes the
call). :class:`JaxEngine` runs the jitted pure functions of :mod:`jamjax.dem.compiled` (the
reference); :class:`NumbaEngine` the hand-written CPU kernels of :mod:`jamjax.dem.kernel`, the same
arithmetic to round-off. A new batched operation is one method on each engine (same name, same
arguments) and one guarded call in :func:`jamjax.dem.driver.simulator`.
"""

from __future__ import annotations

from typing import Protocol

import jax
import jax.numpy as jnp
import numpy as np

from jamjax.capacities import Capacities
from jamjax.dem import contacts as dc
from jamjax.dem import integrate as ig
from jamjax.dem.compiled import Compiled, compiled, sharded_chunk
from jamjax.dem.params import DEMParams
from jamjax.dem.relax import FireParams, FireState, compiled_fire
from jamjax.dem.state import DEMState
from jamjax.errors import check_threads

# a sample of a batch smaller than the thread count runs over several threads (jamjax.dem.kernel_split)
# in parts of at least this many particles: 1.50-1.71x the wall speed of one thread from N = 4096 on
# 2 threads in every run; N = 2048 gave 0.76-0.80x in two runs of five (docs/performance.md,
# benchmarks/bench_dem_split.py)
SPLIT_PART_MIN = 2048


def split_parts(batch: int, n: int, threads: int) -> int:
    """Threads each sample of the numba engine's time loop runs over: 1 (samples in parallel, one
    per thread) unless the batch is smaller than ``threads``; then ``min(threads, n // SPLIT_PART_MIN)``."""
    return max(1, min(threads, n // SPLIT_PART_MIN)) if batch < threads else 1


class Engine(Protocol):
    """What runs a simulator's batched calls (each on a batch, no overflow handling)."""

    name: str

    def run(self, states: DEMState, n_steps: int) -> DEMState:
        """``n_steps`` time steps."""

    def affine(self, states: DEMState, dg: float) -> DEMState:
        """Affine strain step ``dg``, remap, rebuild, setup forces."""

    def shear(self, states: DEMState, n_cycles: int, dg: float, n_steps: int) -> DEMState:
        """``n_cycles`` x {affine step ``dg``, ``n_steps`` time steps}, stopping at an overflow."""

    def setup(self, states: DEMState) -> DEMState:
        """Rebuild, then the run-setup forces (no history increment)."""

    def fire(self, states: DEMState, fs: FireState, fp: FireParams, n_steps: int) -> tuple[DEMState, FireState]:
        """``n_steps`` FIRE iterations on the DEM dynamics (:mod:`jamjax.dem.relax`)."""


class JaxEngine:
    """The jitted, vmapped pure functions, compiled for the current capacities (``caps`` grows in place).

    Args:
      p: the parameters as float64 leaves (:meth:`DEMParams.arrays`); q: the particle constants;
      grid0: the cell grid of the box (its capacity comes from ``caps["cell"]``); caps: the
      simulator's :class:`Capacities`.
    """

    name = "jax"

    def __init__(self, p: DEMParams, q: ig.Particles, grid0: dc.Grid, caps: Capacities):
        self.p, self.q, self._grid0, self._caps = p, q, grid0, caps

    def _grid(self) -> dc.Grid:
        g = self._grid0
        return dc.Grid(g.nx, g.ny, self._caps["cell"]) if g.nx else g

    def fns(self) -> Compiled:
        """The compiled functions for the current capacities (shared by simulators of the same shapes)."""
        return compiled(self._grid(), self._caps["P"])

    def run(self, states: DEMState, n_steps: int) -> DEMState:
        d, batch = jax.local_device_count(), states.step.shape[0]
        if d > 1 and batch >= d and batch % d == 0:
            chunk = sharded_chunk(self._grid(), self._caps["P"], d)
        else:
            chunk = self.fns().chunk
        return chunk(self.p, self.q, states, jnp.int32(n_steps))

    def affine(self, states: DEMState, dg: float) -> DEMState:
        return self.fns().affine(self.p, self.q, states, jnp.asarray(dg, jnp.float64))

    def shear(self, states: DEMState, n_cycles: int, dg: float, n_steps: int) -> DEMState:
        return self.fns().cycles(
            self.p, self.q, states, jnp.int32(n_cycles), jnp.asarray(dg, jnp.float64), jnp.int32(n_steps)
        )

    def setup(self, states: DEMState) -> DEMState:
        return self.fns().setup(self.p, self.q, states)

    def fire(self, states: DEMState, fs: FireState, fp: FireParams, n_steps: int) -> tuple[DEMState, FireState]:
        return compiled_fire(self._grid(), fp)(self.p, self.q, states, fs, jnp.int32(n_steps))


class NumbaEngine:
    """The numba kernels (:mod:`jamjax.dem.kernel`, imported on the first call: numba compiles or loads
    its cache then), samples of a batch on parallel threads; a batch smaller than the thread count
    runs each sample over several (:func:`split_parts`, :mod:`jamjax.dem.kernel_split`).

    Args:
      params: the checked parameters (float leaves, dt resolved); radii, mass: (N,); grid0: the
      cell grid of the box; threads: numba threads for the samples of a batch, set here, once
      (``numba.set_num_threads``: for the thread that builds the engine, numba's setting is per
      thread), after :func:`jamjax.errors.check_threads`; None: numba's (``NUMBA_NUM_THREADS`` or
      the number of cores).
    """

    name = "numba"

    def __init__(self, params: DEMParams, radii, mass, grid0: dc.Grid, threads: int | None = None):
        if threads is not None:
            import numba

            numba.set_num_threads(int(check_threads("threads", threads)))
        self._args = (params, radii, mass, grid0.nx, grid0.ny)
        self._built = None

    def _kernels(self):
        """(the kernels' host side, its :class:`jamjax.dem.kernel_host.Model` of this simulator), built once."""
        if self._built is None:
            from jamjax.dem import kernel_host as kernel

            params, radii, mass, nx, ny = self._args
            self._built = kernel, kernel.Model(params, radii, np.asarray(mass), nx, ny)
        return self._built

    def run(self, states: DEMState, n_steps: int) -> DEMState:
        kernel, model = self._kernels()
        return kernel.run(model, states, int(n_steps))

    def affine(self, states: DEMState, dg: float) -> DEMState:
        kernel, model = self._kernels()
        return kernel.affine(model, states, float(dg))

    def shear(self, states: DEMState, n_cycles: int, dg: float, n_steps: int) -> DEMState:
        kernel, model = self._kernels()
        return kernel.shear(model, states, int(n_cycles), float(dg), int(n_steps))

    def setup(self, states: DEMState) -> DEMState:
        kernel, model = self._kernels()
        return kernel.setup_states(model, states)

    def fire(self, states: DEMState, fs: FireState, fp: FireParams, n_steps: int) -> tuple[DEMState, FireState]:
        from jamjax.dem import relax_kernel

        _, model = self._kernels()
        return relax_kernel.fire(model, states, fs, fp, int(n_steps))
