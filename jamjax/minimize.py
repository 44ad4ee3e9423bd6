"""Batched FIRE minimisation of soft-disk packings with a host loop that keeps lists valid.

``Minimizer(radii, f_tol, ...).minimize(x, sides, tilts)`` relaxes B configurations at once
(one jitted, vmapped ``while_loop`` per chunk). Between chunks the host rebuilds the neighbour
list for samples whose trial step left the skin, and checks overflow (see ``neighbors``). Each
sample reports its own convergence; a sample that hits the iteration cap does not stop the others.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jamjax import soft_disks
from jamjax.cell import box_matrix
from jamjax.errors import InputError, check_tolerance
from jamjax.fire import FireState, fire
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
      neighbors: a :class:`NeighborManager` (default: ``auto`` mode).
      method: ``"fire"`` (default) or ``"lbfgs"`` (optax L-BFGS, :mod:`jamjax.lbfgs`, same result
        and per-sample convergence).
    """

    def __init__(
        self,
        radii,
        f_tol: float = 1e-12,
        max_iterations: int = 200_000,
        neighbors: NeighborManager | None = None,
        dt_max: float = 0.4,
        method: str = "fire",
    ):
        self.radii = jnp.asarray(radii, jnp.float64)
        self.f_tol = check_tolerance("f_tol", f_tol)
        if max_iterations < 1:
            raise InputError(f"max_iterations = {max_iterations}: must be >= 1")
        self.max_iterations = int(max_iterations)
        self.neighbors = neighbors or NeighborManager(radii)
        if method not in ("fire", "lbfgs"):
            raise InputError(f"minimizer = {method!r}: use 'fire' or 'lbfgs'")
        self.method = method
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
