"""Batched L-BFGS (optax) minimisation of soft-disk packings, the same contract as FIRE.

``LBFGS(radii, f_tol, max_iterations, neighbors).minimize(x, sides, tilts)`` returns the same
:class:`jamjax.minimize.MinimizeResult` as :class:`jamjax.minimize.Minimizer` with FIRE: it stops
at ``max_i |F_i| < f_tol`` per sample and reports each sample's convergence and iterations.

The optimiser is ``optax.lbfgs`` (memory ``memory``, zoom line search with the approximate Wolfe
conditions) on the energy of :func:`jamjax.soft_disks.energy`, in a vmapped ``lax.while_loop``.
Neighbour lists (cell-list mode): every accepted step that leaves some particle more than
``skin / 2`` from where the list was built stops the loop for that sample (``stale``); the host
rebuilds the list at the new positions and restarts L-BFGS there (its memory reset). The last
minimisation of every sample therefore ran, and was checked, on a list valid at its positions.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jamjax import soft_disks
from jamjax.cell import box_matrix
from jamjax.minimize.result import MinimizeResult


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LBFGSState:
    x: jax.Array
    opt: optax.OptState
    f: jax.Array
    it: jax.Array
    x_ref: jax.Array
    stale: jax.Array


class LBFGS:
    """L-BFGS to ``max_i |F_i| < f_tol`` for batches of the same disks (see the module docstring)."""

    def __init__(
        self, radii, f_tol: float, max_iterations: int, neighbors, memory: int = 10, max_linesearch_steps: int = 30
    ):
        self.radii = jnp.asarray(radii, jnp.float64)
        self.f_tol = float(f_tol)
        self.max_iterations = int(max_iterations)
        self.neighbors = neighbors
        radii_j = self.radii
        half_skin_sq = (0.5 * neighbors.skin) ** 2 if neighbors.mode == "cell-list" else jnp.inf
        opt = optax.lbfgs(
            memory_size=memory, linesearch=optax.scale_by_zoom_linesearch(max_linesearch_steps=max_linesearch_steps)
        )
        tol_sq = self.f_tol**2

        def init(x, idx, box):
            f = soft_disks.forces(x, radii_j, box, idx)
            z = jnp.zeros((), jnp.int32)
            return LBFGSState(x, opt.init(x), f, z, x, jnp.array(False))

        def run(st, max_it, idx, box):
            value_fn = lambda y: soft_disks.energy(y, radii_j, box, idx)  # noqa: E731
            vg = optax.value_and_grad_from_state(value_fn)

            def cond(s):
                return (jnp.max(jnp.sum(s.f * s.f, -1)) >= tol_sq) & (~s.stale) & (s.it < max_it)

            def body(s):
                value, grad = vg(s.x, state=s.opt)
                upd, o = opt.update(grad, s.opt, s.x, value=value, grad=grad, value_fn=value_fn)
                x = optax.apply_updates(s.x, upd)
                stale = jnp.max(jnp.sum((x - s.x_ref) ** 2, -1)) > half_skin_sq
                f = soft_disks.forces(x, radii_j, box, idx)
                return LBFGSState(x, o, f, s.it + 1, s.x_ref, stale)

            return jax.lax.while_loop(cond, body, st)

        self._init = jax.jit(jax.vmap(init))
        self._run = jax.jit(jax.vmap(run, in_axes=(0, None, 0, 0)))

    def minimize(self, x, sides, tilts) -> MinimizeResult:
        x = jnp.asarray(x, jnp.float64)
        sides = jnp.asarray(sides, jnp.float64)
        tilts = jnp.asarray(tilts, jnp.float64)
        boxes = box_matrix(sides, tilts)
        b = x.shape[0]
        it_done = np.zeros(b, np.int64)
        while True:
            idx = self.neighbors.build(x, sides, tilts)
            st = self._init(x, idx, boxes)
            left = max(1, self.max_iterations - int(it_done.max()))
            st = self._run(st, left, idx, boxes)
            it_done += np.asarray(st.it)
            x = st.x
            stale = np.asarray(st.stale)
            if not stale.any() or it_done.max() >= self.max_iterations:
                break
        fmax = np.sqrt(np.asarray(jnp.max(jnp.sum(st.f * st.f, -1), -1)))
        conv = (fmax < self.f_tol) & ~stale
        return MinimizeResult(x, idx, fmax, it_done, conv)
