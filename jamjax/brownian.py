"""Overdamped Langevin (Brownian) dynamics of soft disks, for thermal annealing.

x += dt F + sqrt(2 T dt) xi, unit mobility, xi ~ N(0, 1). The noise of step k of sample b is
drawn from ``fold_in(key_b, k)``, so a step redone after a neighbour rebuild draws the same
numbers and the trajectory does not depend on when lists were rebuilt.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jamjax import soft_disks
from jamjax.cell import box_matrix
from jamjax.errors import InputError
from jamjax.neighbors import NeighborManager


def anneal(
    x,
    sides,
    tilts,
    radii,
    keys,
    temperature: float,
    n_steps: int,
    dt: float = 0.05,
    neighbors: NeighborManager | None = None,
    max_step: float = 0.1,
):
    """Run ``n_steps`` Brownian steps on a batch. x: (B, N, 2); keys: (B, 2) uint32 PRNG keys.

    Returns the final positions (B, N, 2).
    """
    if temperature < 0:
        raise InputError(f"anneal temperature = {temperature}: must be >= 0")
    if not 0 < dt <= 0.2:
        raise InputError(f"anneal dt = {dt}: need 0 < dt <= 0.2 (stiffness ~ 1/d^2 and ~6 contacts)")
    neighbors = neighbors or NeighborManager(radii)
    radii = jnp.asarray(radii, jnp.float64)
    half_skin_sq = (0.5 * neighbors.skin) ** 2
    amp = float(np.sqrt(2.0 * temperature * dt))
    boxes = box_matrix(jnp.asarray(sides), jnp.asarray(tilts))

    def run_one(x, x_ref, k0, key, idx, box):
        def cond(c):
            x, k, stale = c
            return (~stale) & (k < n_steps)

        def body(c):
            x, k, _ = c
            f = soft_disks.forces(x, radii, box, idx)
            noise = jax.random.normal(jax.random.fold_in(key, k), x.shape, jnp.float64)
            dx = dt * f + amp * noise
            dx = jnp.clip(dx, -max_step, max_step)
            x_new = x + dx
            stale = jnp.max(jnp.sum((x_new - x_ref) ** 2, -1)) > half_skin_sq
            return jnp.where(stale, x, x_new), jnp.where(stale, k, k + 1), stale

        x, k, stale = jax.lax.while_loop(cond, body, (x, k0, jnp.array(False)))
        return x, k

    run = jax.jit(jax.vmap(run_one))
    x = jnp.asarray(x, jnp.float64)
    k = jnp.zeros(x.shape[0], jnp.int32)
    while True:
        idx = neighbors.build(x, sides, tilts)
        x, k = run(x, x, k, keys, idx, boxes)
        if bool(jnp.all(k >= n_steps)):
            return x
