"""Batched minimisation of soft-disk packings with a host loop that keeps neighbour lists valid.

``Minimizer(radii, f_tol, ...).minimize(x, sides, tilts)`` relaxes B configurations at once. The
minimiser checks its settings, resolves the engine (:func:`jamjax.engines.resolve_engine`) and
picks its backend once (:mod:`jamjax.minimize.backends`: FIRE on jax or numba, or L-BFGS); the
backend's host loop rebuilds the neighbour list for samples whose trial step left the skin and
checks overflow (see ``neighbors``). Each sample reports its own convergence; a sample that hits
the iteration cap does not stop the others.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jamjax.engines import neighbor_builder, resolve_engine
from jamjax.errors import CoincidentError, InputError, NonFiniteError, check_tolerance
from jamjax.minimize.backends import Backend, make_backend
from jamjax.minimize.fire import DEFAULTS
from jamjax.minimize.result import MinimizeResult
from jamjax.neighbors import NeighborManager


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
      method: ``"fire"`` (default) or ``"lbfgs"`` (optax L-BFGS, :mod:`jamjax.minimize.lbfgs`, same
        result and per-sample convergence).
      engine: FIRE's engine: ``"jax"`` (default; :mod:`jamjax.minimize.fire`, jitted and vmapped),
        ``"numba"`` (:mod:`jamjax.minimize.fire_kernel`: the same iterations as a compiled CPU loop
        over the half list, samples in parallel threads; same contract, agrees to round-off) or
        ``"auto"`` (:func:`jamjax.engines.resolve_engine`). L-BFGS runs on jax whatever is asked;
        ``engine`` and ``engine_reason`` say what runs and why.
      variant: ``"fire"`` (Bitzek 2006, default) or ``"fire2"`` (FIRE 2.0, numba engine only).

    ``backend``: what runs the minimisations (:mod:`jamjax.minimize.backends`).
    """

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
        self.backend: Backend = make_backend(
            method, self.engine, radii, self.f_tol, self.max_iterations, self.neighbors, dt_max, variant
        )

    def minimize(self, x, sides, tilts) -> MinimizeResult:
        """Relax a batch x (B, N, 2) in boxes of ``sides``, ``tilts`` (B,).

        Non-finite inputs raise :class:`jamjax.errors.InputError`, two touching particles at one
        position :class:`jamjax.errors.CoincidentError`, and forces that stop being finite
        :class:`jamjax.errors.NonFiniteError`: a result is never NaN."""
        x_np = self._check_input(x, sides, tilts)
        return self._check_result(self.backend.minimize(x, sides, tilts), x_np)

    def minimize_one(self, x, side: float, tilt: float) -> MinimizeResult:
        """One sample x (N, 2) on the calling thread (thread-safe on the numba engine: several threads
        may call it at once); a result of batch 1, with the same bits as :meth:`minimize` gives that
        sample. The jax engine (and L-BFGS) call :meth:`minimize` with a batch of one. Errors as
        :meth:`minimize`'s."""
        x_np = self._check_input(np.asarray(x)[None], [side], [tilt])
        return self._check_result(self.backend.minimize_one(x, side, tilt), x_np)

    def _check_input(self, x, sides, tilts) -> np.ndarray:
        """x (B, N, 2) as NumPy, after refusing a wrong shape or a non-finite position, side or tilt."""
        x = np.asarray(x, np.float64)
        n = self.radii.shape[0]
        if x.ndim != 3 or x.shape[1:] != (n, 2):
            raise InputError(f"positions of shape {x.shape}: expected (batch, {n}, 2) for these {n} radii")
        for name, v in (("sides", sides), ("tilts", tilts)):
            v = np.asarray(v, np.float64)
            if v.shape != (x.shape[0],):
                raise InputError(f"{name} of shape {v.shape}: expected ({x.shape[0]},), one per sample")
            ok = np.isfinite(v) & ((v > 0) if name == "sides" else True)
            if not ok.all():
                b = int(np.flatnonzero(~ok)[0])
                what = "a positive finite number" if name == "sides" else "a finite number"
                raise InputError(f"{name}[{b}] = {float(v[b])!r}: must be {what}")
        bad = ~np.isfinite(x).all(-1)
        if bad.any():
            b, i = (int(k[0]) for k in np.nonzero(bad))
            raise InputError(f"x[{b}, {i}] = {x[b, i].tolist()}: positions must be finite numbers")
        return x

    @staticmethod
    def _check_result(res: MinimizeResult, x) -> MinimizeResult:
        """``res``, unless some sample's forces or positions are not finite: then the error that says
        why (two particles at one position in the input ``x`` (B, N, 2), or non-finite forces)."""
        fmax = np.asarray(res.max_force)
        bad = np.flatnonzero(~(np.isfinite(fmax) & np.isfinite(np.asarray(res.x)).all((1, 2))))
        if bad.size == 0:
            return res
        b = int(bad[0])
        _, first, counts = np.unique(x[b], axis=0, return_index=True, return_counts=True)
        if (counts > 1).any():
            i = int(first[np.argmax(counts > 1)])
            j = int(np.flatnonzero((x[b] == x[b, i]).all(-1))[1])
            raise CoincidentError.of(b, i, j, f" {x[b, i].tolist()}")
        raise NonFiniteError(
            f"sample {b}: the forces or positions stopped being finite (max |F| = {fmax[b]}) after "
            f"{int(res.iterations[b])} "
            "iterations from finite positions; report this with the input packing"
        )
