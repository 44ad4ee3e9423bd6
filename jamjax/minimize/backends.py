"""The engines that run a :class:`jamjax.minimize.Minimizer`'s minimisations, chosen once when it is built.

A backend relaxes a batch (``minimize``) or one sample on the calling thread (``minimize_one``)
and returns a :class:`~jamjax.minimize.result.MinimizeResult`; the host loop that rebuilds the
neighbour list when a trial step leaves the skin is the backend's own. :class:`JaxFire` runs
:mod:`jamjax.minimize.fire` (jitted, vmapped; the reference), :class:`NumbaFire` the same iterations
in the compiled CPU kernels of :mod:`jamjax.minimize.fire_kernel`, :class:`Lbfgs` optax L-BFGS
(:mod:`jamjax.minimize.lbfgs`, jax only). A new way to minimise is one class with these two methods
and one line in :func:`make_backend`.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import threading
from typing import Protocol

import jax
import jax.numpy as jnp
import numpy as np

from jamjax import soft_disks
from jamjax.cell import box_matrix
from jamjax.minimize.fire import FireState, fire
from jamjax.minimize.result import MinimizeResult
from jamjax.neighbors import NeighborManager


class Backend(Protocol):
    """What runs a minimiser's minimisations (to ``max_i |F_i| < f_tol``, per-sample convergence)."""

    name: str

    def minimize(self, x, sides, tilts) -> MinimizeResult:
        """Relax a batch x (B, N, 2) in boxes of ``sides``, ``tilts`` (B,)."""

    def minimize_one(self, x, side: float, tilt: float) -> MinimizeResult:
        """Relax one sample x (N, 2) on the calling thread; a result of batch 1, the same bits as
        :meth:`minimize` gives that sample."""


def _one(x, side, tilt):
    """A batch of one: a copy of x (N, 2) as (1, N, 2) (the numba kernel iterates it in place), and its box."""
    return np.array(x, np.float64, order="C")[None], np.array([float(side)]), np.array([float(tilt)])


class JaxFire:
    """FIRE of :func:`jamjax.minimize.fire.fire`, jitted and vmapped over the batch; between calls the
    host rebuilds the lists of the whole batch when some sample's trial step left the skin.

    ``init``, ``apply``, ``converged``: the jitted, vmapped FIRE functions (``apply(state,
    max_iterations, idx, boxes)``)."""

    name = "jax"

    def __init__(self, radii, f_tol: float, max_iterations: int, neighbors: NeighborManager, dt_max: float):
        self.max_iterations, self.neighbors = max_iterations, neighbors
        radii_j = jnp.asarray(radii, jnp.float64)

        def force_fn(x, idx, box):
            return soft_disks.forces(x, radii_j, box, idx)

        init, apply, conv = fire(force_fn, f_tol, skin=neighbors.skin, dt_max=dt_max)
        self.init = jax.jit(jax.vmap(lambda x, idx, box: init(x, idx=idx, box=box)))
        self.apply = jax.jit(jax.vmap(lambda st, m, idx, box: apply(st, m, idx=idx, box=box), in_axes=(0, None, 0, 0)))
        self.converged = jax.jit(jax.vmap(conv))
        self._rebase = jax.jit(lambda st: dataclasses.replace(st, x_ref=st.x, stale=jnp.zeros_like(st.stale)))

    def minimize(self, x, sides, tilts) -> MinimizeResult:
        x = jnp.asarray(x, jnp.float64)
        sides = jnp.asarray(sides, jnp.float64)
        tilts = jnp.asarray(tilts, jnp.float64)
        boxes = box_matrix(sides, tilts)
        idx = self.neighbors.build(x, sides, tilts)
        st: FireState = self.init(x, idx, boxes)
        while True:
            st = self.apply(st, self.max_iterations, idx, boxes)
            if not bool(jnp.any(st.stale)):
                break
            idx = self.neighbors.build(st.x, sides, tilts)
            st = self._rebase(st)
        conv = np.asarray(self.converged(st))
        fmax = np.asarray(jax.vmap(FireState.max_force)(st))
        return MinimizeResult(st.x, idx, fmax, np.asarray(st.it), conv)

    def minimize_one(self, x, side: float, tilt: float) -> MinimizeResult:
        return self.minimize(*_one(x, side, tilt))


class Lbfgs:
    """optax L-BFGS (:class:`jamjax.minimize.lbfgs.LBFGS`), the same contract as FIRE."""

    name = "lbfgs"

    def __init__(self, radii, f_tol: float, max_iterations: int, neighbors: NeighborManager):
        from jamjax.minimize.lbfgs import LBFGS

        self._lbfgs = LBFGS(jnp.asarray(radii, jnp.float64), f_tol, max_iterations, neighbors)

    def minimize(self, x, sides, tilts) -> MinimizeResult:
        return self._lbfgs.minimize(x, sides, tilts)

    def minimize_one(self, x, side: float, tilt: float) -> MinimizeResult:
        return self.minimize(*_one(x, side, tilt))


class NumbaFire:
    """FIRE in the numba kernels of :mod:`jamjax.minimize.fire_kernel` (``variant`` ``"fire"`` or
    ``"fire2"``), the same host loop as :class:`JaxFire`.

    A batch on more than one numba thread runs one host loop per sample in a thread pool: a sample
    whose trial step leaves the skin rebuilds its own list while the others go on, and a free
    thread takes the next sample. Each sample's iterations are those it has alone (the same bits).
    :meth:`minimize_together` is the other way, the one a single thread takes: the whole batch in
    each kernel call (samples in parallel, ``numba.prange``), the lists of the batch rebuilt together.
    ``minimize_one`` is thread-safe: the neighbour manager's builds run under a lock.
    """

    name = "numba"

    def __init__(
        self, radii, f_tol: float, max_iterations: int, neighbors: NeighborManager, dt_max: float, variant: str
    ):
        from jamjax.minimize.fire_kernel import FireKernel

        self.f_tol, self.max_iterations, self.neighbors = f_tol, max_iterations, neighbors
        self.kernel = FireKernel(f_tol, skin=neighbors.skin, dt_max=dt_max, variant=variant)
        self._radii = np.asarray(radii, np.float64)
        self._all_pairs = {}
        self._lock = threading.Lock()  # guards the neighbour manager when samples run on threads

    def _pairs_np(self, idx, batch: int) -> np.ndarray:
        if idx is not None:
            return np.asarray(idx)
        if batch not in self._all_pairs:
            from jamjax.minimize.fire_kernel import all_pairs

            self._all_pairs[batch] = all_pairs(self._radii.shape[0], batch)
        return self._all_pairs[batch]

    def _start(self, x, sides, tilts):
        x = np.asarray(x, np.float64)
        sides = np.asarray(sides, np.float64)
        tilts = np.asarray(tilts, np.float64)
        boxes = box_matrix(sides, tilts, xp=np)
        idx = self.neighbors.build(x, sides, tilts)
        st = self.kernel.init(x, self._pairs_np(idx, x.shape[0]), boxes, self._radii)
        return st, idx, sides, tilts, boxes

    def minimize(self, x, sides, tilts) -> MinimizeResult:
        import numba

        st, idx, sides, tilts, boxes = self._start(x, sides, tilts)
        threads = min(st.x.shape[0], numba.get_num_threads())
        if threads > 1:
            return self._per_sample(st, idx, sides, tilts, boxes, threads)
        return self._together(st, idx, sides, tilts, boxes)

    def minimize_together(self, x, sides, tilts) -> MinimizeResult:
        """The whole batch in each kernel call, rebuilt together (what :meth:`minimize` does on one thread)."""
        return self._together(*self._start(x, sides, tilts))

    def _together(self, st, idx, sides, tilts, boxes) -> MinimizeResult:
        k, radii = self.kernel, self._radii
        while True:
            st = k.apply(st, self.max_iterations, self._pairs_np(idx, st.x.shape[0]), boxes, radii)
            if not st.stale.any():
                break
            idx = self.neighbors.build(st.x, sides, tilts)
            st = k.rebase(st)
        return self._result(st, idx)

    def _result(self, st, idx) -> MinimizeResult:
        f2 = np.max(np.sum(st.f * st.f, -1), -1)
        conv = f2 < self.f_tol * self.f_tol
        return MinimizeResult(jnp.asarray(st.x), idx, np.sqrt(f2), st.it.astype(np.int32), conv)

    def _host_loop_one(self, st, b: int, pairs_b, side, tilt, box):
        """Iterate sample ``b`` of ``st`` on the calling thread, rebuilding its own list (under the
        manager's lock) whenever its trial step leaves the skin; returns (the list valid at the
        result, whether it rebuilt)."""
        k, radii, rebuilt = self.kernel, self._radii, False
        while True:
            k.apply_one(st, b, self.max_iterations, pairs_b, box, radii)
            if not st.stale[b]:
                return pairs_b, rebuilt
            with self._lock:  # the neighbour manager (capacities, statistics) is not thread-safe
                pairs_b = np.asarray(self.neighbors.build(st.x[b][None], np.array([side]), np.array([tilt])))[0]
            st.x_ref[b] = st.x[b]
            st.stale[b] = False
            rebuilt = True

    def minimize_one(self, x, side: float, tilt: float) -> MinimizeResult:
        from jamjax.minimize import _fire_forces
        from jamjax.minimize.fire_kernel import check_codes

        x, sides, tilts = _one(x, side, tilt)
        k = self.kernel
        boxes = box_matrix(sides, tilts, xp=np)
        with self._lock:
            idx = self.neighbors.build(x, sides, tilts)
        pairs = self._pairs_np(idx, 1)
        f = np.empty_like(x)
        code = _fire_forces.forces_one_sample(x[0], pairs[0], boxes[0], self._radii, k.epsilon, k.fixed_images, f[0])
        check_codes([code], pairs)
        st = k.state(x, f)
        pb, _ = self._host_loop_one(st, 0, pairs[0], sides[0], tilts[0], boxes[0])
        return self._result(st, None if idx is None else pb[None])

    def _per_sample(self, st, idx, sides, tilts, boxes, threads: int) -> MinimizeResult:
        """Each sample's host loop (iterate, rebuild its own list when stale) in a pool of ``threads``."""
        pairs = self._pairs_np(idx, st.x.shape[0])

        def one(b):
            return self._host_loop_one(st, b, pairs[b], sides[b], tilts[b], boxes[b])[1]

        with concurrent.futures.ThreadPoolExecutor(threads) as pool:
            rebuilt = list(pool.map(one, range(st.x.shape[0])))
        if any(rebuilt):  # one list of the batch, valid at the result
            idx = self.neighbors.build(st.x, sides, tilts)
        return self._result(st, idx)


def make_backend(
    method: str, engine: str, radii, f_tol: float, max_iterations: int, neighbors, dt_max: float, variant: str
) -> Backend:
    """The backend of a resolved ``(method, engine)`` (:func:`jamjax.engines.resolve_engine`)."""
    if method == "lbfgs":
        return Lbfgs(radii, f_tol, max_iterations, neighbors)
    if engine == "numba":
        return NumbaFire(radii, f_tol, max_iterations, neighbors, dt_max, variant)
    return JaxFire(radii, f_tol, max_iterations, neighbors, dt_max)
