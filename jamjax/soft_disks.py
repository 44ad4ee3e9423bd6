"""Frictionless harmonic soft disks: energy, forces, stress and contacts.

U = sum_{i<j} (eps/2) (1 - r_ij / s_ij)^2 for r_ij < s_ij, s_ij = R_i + R_j (jax-md
``energy.soft_sphere`` with alpha = 2). Positions here are Cartesian ``x`` (N, 2), unwrapped;
pair vectors use the minimum image of the tilted cell ``B`` (2, 2). Pairs come from a dense
neighbour index ``idx`` (N, M): row i lists candidate partners of i, padded with N, or
``idx=None`` for all pairs by broadcasting (M = N, the diagonal masked; fastest for small N). Every
pair appears twice (i in j's row and j in i's row), so pair sums carry a factor 1/2.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from jax_md import energy as jmd_energy


def all_pairs_index(n: int) -> jax.Array:
    """Dense index (n, n-1) listing every other particle: the all-pairs 'neighbour list'."""
    j = jnp.arange(n - 1)[None, :]
    i = jnp.arange(n)[:, None]
    return (j + (j >= i)).astype(jnp.int32)


def partners(a, idx):
    """a_j for every candidate pair: (N, M, ...) gathered by ``idx``, or (1, N, ...) for all pairs."""
    if idx is None:
        return a[None]
    return a[jnp.minimum(idx, a.shape[0] - 1)]


def pair_mask(n, idx):
    if idx is None:
        return ~jnp.eye(n, dtype=bool)
    return idx < n


def pair_vectors(x, box, idx):
    """Minimum-image r_ij = x_i - x_j for each candidate pair; returns (dr (N,M,2), mask (N,M))."""
    n = x.shape[0]
    mask = pair_mask(n, idx)
    d = x[:, None, :] - partners(x, idx)
    side, tilt = box[0, 0], box[0, 1] / box[0, 0]
    # s = B^-1 d, wrapped to [-1/2, 1/2), then back: elementwise, so XLA fuses it
    sy = d[..., 1] / side
    sx = d[..., 0] / side - tilt * sy
    sy = sy - jnp.round(sy)
    sx = sx - jnp.round(sx)
    dr = jnp.stack([side * (sx + tilt * sy), side * sy], -1)
    return dr, mask


def _pair_terms(x, radii, box, idx):
    n = x.shape[0]
    dr, mask = pair_vectors(x, box, idx)
    sigma = radii[:, None] + partners(radii, idx)
    r2 = jnp.sum(dr * dr, -1)
    inside = mask & (r2 < sigma * sigma)
    r = jnp.sqrt(jnp.where(inside, r2, 1.0))  # safe: no sqrt(0) gradient on padding
    return dr, r, sigma, inside


def energy(x, radii, box, idx, epsilon: float = 1.0):
    """Total energy (scalar)."""
    _, r, sigma, inside = _pair_terms(x, radii, box, idx)
    e = jmd_energy.soft_sphere(r, sigma=sigma, epsilon=epsilon, alpha=2)
    return 0.5 * jnp.sum(jnp.where(inside, e, 0.0))


def pair_forces(x, radii, box, idx, epsilon: float = 1.0):
    """Analytic pair forces: (f_ij on i from j (N,M,2), r_ij (N,M,2), overlap (N,M), inside (N,M)).

    For U = (eps/2)(1 - r/s)^2, f_ij = (eps/s)(1 - r/s) r_hat_ij (repulsive).
    """
    dr, r, sigma, inside = _pair_terms(x, radii, box, idx)
    mag = jnp.where(inside, epsilon / sigma * (1.0 - r / sigma), 0.0)
    f = (mag / r)[..., None] * dr
    return f, dr, jnp.where(inside, sigma - r, 0.0), inside


def forces(x, radii, box, idx, epsilon: float = 1.0):
    """F_i = -dU/dx_i, (N, 2), from the analytic pair forces (tests check it against -grad U)."""
    f, *_ = pair_forces(x, radii, box, idx, epsilon)
    return jnp.sum(f, axis=1)


def stress_terms(x, radii, box, idx, epsilon: float = 1.0):
    """(pressure, shear_stress, virial (2,2)) for one configuration.

    virial W_ab = sum_{i<j} r_ij,a f_ij,b. Pressure P = tr(W) / (2V), positive in compression;
    shear stress tau = -W_xy / V = (1/V) dU/dgamma (the stress a shear has to work against).
    """
    f, dr, _, _ = pair_forces(x, radii, box, idx, epsilon)
    w = 0.5 * jnp.einsum("nma,nmb->ab", dr, f)
    vol = jnp.abs(jnp.linalg.det(box))
    return jnp.trace(w) / (2.0 * vol), -w[0, 1] / vol, w


def contact_matrix(x, radii, box, idx, contact_tol: float):
    """Boolean (N, M): pair (i, idx[i,m]) overlaps by more than ``contact_tol``."""
    _, _, overlap, inside = pair_forces(x, radii, box, idx)
    return inside & (overlap > contact_tol)


def remove_rattlers(contacts, idx, min_contacts: int = 3):
    """Recursive rattler removal on a dense contact matrix.

    Args:
      contacts: (N, M) bool, symmetric in the pair sense.
      idx: (N, M) neighbour index (padding N).
      min_contacts: particles with fewer contacts among non-rattlers are rattlers (3 in 2D).
    Returns:
      (non_rattler (N,) bool, n_contacts_nr (N,) int): contacts counted among non-rattlers.
    """
    n = contacts.shape[0]

    def count(active):
        partner_active = partners(active, idx) & pair_mask(n, idx)
        return jnp.sum(contacts & partner_active, axis=1) * active

    def cond(c):
        active, changed = c
        return changed

    def body(c):
        active, _ = c
        new = active & (count(active) >= min_contacts)
        return new, jnp.any(new != active)

    active, _ = jax.lax.while_loop(cond, body, (jnp.ones(n, bool), jnp.array(True)))
    return active, count(active)
