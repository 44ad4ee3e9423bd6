"""Batched FIRE minimisation of soft-disk packings with a host loop that keeps lists valid.

``Minimizer(radii, f_tol, ...).minimize(x, sides, tilts)`` relaxes B configurations at once
(one jitted, vmapped ``while_loop`` per chunk). Between chunks the host rebuilds the neighbour
list for samples whose trial step left the skin, and checks overflow (see ``neighbors``). Each
sample reports its own convergence; a sample that hits the iteration cap does not stop the others.
"""

from __future__ import annotations

import dataclasses
import threading

import jax
import jax.numpy as jnp
import numpy as np

from jamjax import soft_disks
from jamjax.cell import box_matrix
from jamjax.engines import neighbor_builder, resolve_engine
from jamjax.errors import InputError, check_tolerance
from jamjax.fire import DEFAULTS, FireState, fire
from jamjax.neighbors import NeighborManager


@dataclasses.dataclass(frozen=True)
class MinimizeResult:
    """x: (B, N, 2) relaxed positions; idx: the candidate pairs valid at x ((B, 2, P) half lists,
    or None for all pairs);
    max_force, iterations, converged: (B,) per sample."""

    x: jax.Array
    idx: jax.Array
    max_force: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray


class Minimizer:
    """FIRE to ``max_i |F_i| < f_tol`` for batches of the same disks.

    Args:
      radii: (N,) radii.
      f_tol: force tolerance (refused below what float64 resolves for unit-size forces).
      max_iterations: iteration cap per minimisation and sample.
      neighbors: a :class:`NeighborManager` (default: ``auto`` mode, built by the engine's builder,
        :func:`jamjax.engines.neighbor_builder`: jax-md for the jax engine, numba for the numba one).
      dt_max: FIRE's largest time step (unit masses; default 0.4, LAMMPS's ``timestep 0.1`` with
        ``tmax 4``; the AQS scenes use 0.6, ``mechanics.fire_dt_max``).
      method: ``"fire"`` (default) or ``"lbfgs"`` (optax L-BFGS, :mod:`jamjax.lbfgs`, same result
        and per-sample convergence).
      engine: FIRE's engine: ``"jax"`` (default; :mod:`jamjax.fire`, jitted and vmapped),
        ``"numba"`` (:mod:`jamjax.fire_kernel`: the same iterations as a compiled CPU loop over the
        half list, samples in parallel threads; same contract, agrees to round-off) or ``"auto"``
        (:func:`jamjax.engines.resolve_engine`). L-BFGS runs on jax whatever is asked; ``engine``
        and ``engine_reason`` say what runs and why.
      variant: ``"fire"`` (Bitzek 2006, default) or ``"fire2"`` (FIRE 2.0, numba engine only).
    """

    # numba engine, batch on several threads: one host loop per sample (False: the whole batch in
    # each kernel call, rebuilt together; the benchmark's comparison)
    per_sample_threads = True

    def __init__(
        self,
        radii,
        f_tol: float = DEFAULTS.f_tol,
        max_iterations: int = 200_000,
        neighbors: NeighborManager | None = None,
        dt_max: float = DEFAULTS.dt_max,
        method: str = "fire",
        engine: str = "jax",
        variant: str = "fire",
    ):
        self.radii = jnp.asarray(radii, jnp.float64)
        self.f_tol = check_tolerance("f_tol", f_tol)
        if max_iterations < 1:
            raise InputError(f"max_iterations = {max_iterations}: must be >= 1")
        self.max_iterations = int(max_iterations)
        if not (np.isfinite(dt_max) and dt_max > 0):
            raise InputError(
                f"dt_max = {dt_max!r}: FIRE's largest time step must be a positive number (default {DEFAULTS.dt_max})"
            )
        self.method = method
        # L-BFGS runs on jax whatever was asked: the resolver says so in engine_reason
        self.engine, self.engine_reason = resolve_engine(engine, kind="minimize", minimizer=method)
        if variant not in ("fire", "fire2"):
            raise InputError(f"variant = {variant!r}: use 'fire' or 'fire2'")
        if variant != "fire" and self.engine != "numba":
            raise InputError(
                f"variant = {variant!r} needs engine = 'numba' (got {self.engine!r}: {self.engine_reason})"
            )
        self.neighbors = neighbors or NeighborManager(radii, builder=neighbor_builder(self.engine))
        self.variant = variant
        self._kernel = None
        if self.engine == "numba":
            from jamjax.fire_kernel import FireKernel

            self._kernel = FireKernel(self.f_tol, skin=self.neighbors.skin, dt_max=dt_max, variant=variant)
            self._radii_np = np.asarray(radii, np.float64)
            self._all_pairs = {}
        self._lock = threading.Lock()  # guards the neighbour manager when samples run on threads
        self._lbfgs = None
        if method == "lbfgs":
            from jamjax.lbfgs import LBFGS

            self._lbfgs = LBFGS(self.radii, self.f_tol, self.max_iterations, self.neighbors)
        radii_j = self.radii

        def force_fn(x, idx, box):
            return soft_disks.forces(x, radii_j, box, idx)

        init, apply, conv = fire(force_fn, self.f_tol, skin=self.neighbors.skin, dt_max=dt_max)
        self._init = jax.jit(jax.vmap(lambda x, idx, box: init(x, idx=idx, box=box)))
        self._apply = jax.jit(jax.vmap(lambda st, m, idx, box: apply(st, m, idx=idx, box=box), in_axes=(0, None, 0, 0)))
        self._conv = jax.jit(jax.vmap(conv))
        self._rebase = jax.jit(lambda st: dataclasses.replace(st, x_ref=st.x, stale=jnp.zeros_like(st.stale)))

    def minimize(self, x, sides, tilts) -> MinimizeResult:
        if self._lbfgs is not None:
            return self._lbfgs.minimize(x, sides, tilts)
        if self._kernel is not None:
            return self._minimize_numba(x, sides, tilts)
        x = jnp.asarray(x, jnp.float64)
        sides = jnp.asarray(sides, jnp.float64)
        tilts = jnp.asarray(tilts, jnp.float64)
        boxes = box_matrix(sides, tilts)
        idx = self.neighbors.build(x, sides, tilts)
        st: FireState = self._init(x, idx, boxes)
        while True:
            st = self._apply(st, self.max_iterations, idx, boxes)
            if not bool(jnp.any(st.stale)):
                break
            idx = self.neighbors.build(st.x, sides, tilts)
            st = self._rebase(st)
        conv = np.asarray(self._conv(st))
        fmax = np.asarray(jax.vmap(FireState.max_force)(st))
        return MinimizeResult(st.x, idx, fmax, np.asarray(st.it), conv)

    def _pairs_np(self, idx, batch: int) -> np.ndarray:
        if idx is not None:
            return np.asarray(idx)
        if batch not in self._all_pairs:
            from jamjax.fire_kernel import all_pairs

            self._all_pairs[batch] = all_pairs(self._radii_np.shape[0], batch)
        return self._all_pairs[batch]

    def _minimize_numba(self, x, sides, tilts) -> MinimizeResult:
        """The same host loop with :mod:`jamjax.fire_kernel` doing the iterations.

        A batch on more than one numba thread runs one host loop per sample in a thread pool
        (:meth:`_per_sample`): a sample whose trial step leaves the skin rebuilds its own list
        while the others go on, and a free thread takes the next sample. Each sample's
        iterations are those it has alone (the same bits)."""
        import numba

        k, radii = self._kernel, self._radii_np
        x = np.asarray(x, np.float64)
        sides = np.asarray(sides, np.float64)
        tilts = np.asarray(tilts, np.float64)
        boxes = np.asarray(box_matrix(sides, tilts))
        idx = self.neighbors.build(x, sides, tilts)
        st = k.init(x, self._pairs_np(idx, x.shape[0]), boxes, radii)
        threads = min(x.shape[0], numba.get_num_threads())
        if threads > 1 and self.per_sample_threads:
            return self._per_sample(st, idx, sides, tilts, boxes, threads)
        while True:
            st = k.apply(st, self.max_iterations, self._pairs_np(idx, x.shape[0]), boxes, radii)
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
        k, radii, rebuilt = self._kernel, self._radii_np, False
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
        """One sample x (N, 2) on the calling thread (thread-safe: several threads may call it at
        once); a result of batch 1, with the same bits as :meth:`minimize` gives that sample.
        The jax engine (and L-BFGS) call :meth:`minimize` with a batch of one."""
        x = np.array(x, np.float64, order="C")[None]  # a copy: the kernel iterates it in place
        sides, tilts = np.array([float(side)]), np.array([float(tilt)])
        if self._kernel is None:
            return self.minimize(x, sides, tilts)
        from jamjax import _fire_numba

        k = self._kernel
        boxes = np.asarray(box_matrix(sides, tilts))
        with self._lock:
            idx = self.neighbors.build(x, sides, tilts)
        pairs = self._pairs_np(idx, 1)
        f = np.empty_like(x)
        _fire_numba.forces_one_sample(x[0], pairs[0], boxes[0], self._radii_np, k.epsilon, k.fixed_images, f[0])
        st = k.state(x, f)
        pb, _ = self._host_loop_one(st, 0, pairs[0], sides[0], tilts[0], boxes[0])
        return self._result(st, None if idx is None else pb[None])

    def _per_sample(self, st, idx, sides, tilts, boxes, threads: int) -> MinimizeResult:
        """Each sample's host loop (iterate, rebuild its own list when stale) in a pool of ``threads``."""
        import concurrent.futures

        pairs = self._pairs_np(idx, st.x.shape[0])

        def one(b):
            return self._host_loop_one(st, b, pairs[b], sides[b], tilts[b], boxes[b])[1]

        with concurrent.futures.ThreadPoolExecutor(threads) as pool:
            rebuilt = list(pool.map(one, range(st.x.shape[0])))
        if any(rebuilt):  # one list of the batch, valid at the result
            idx = self.neighbors.build(st.x, sides, tilts)
        return self._result(st, idx)
