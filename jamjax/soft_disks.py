"""Frictionless harmonic soft disks: energy, forces, stress and contacts.

U = sum_{i<j} (eps/2) (1 - r_ij / s_ij)^2 for r_ij < s_ij, s_ij = R_i + R_j (jax-md
``energy.soft_sphere`` with alpha = 2). Positions here are Cartesian ``x`` (N, 2), unwrapped;
pair vectors use the minimum image of the tilted cell ``B`` (2, 2).

Candidate pairs come in one of two forms, ``pairs``:
  * ``None``: all pairs by broadcasting, (N, N) with the diagonal masked; every pair is seen from
    both ends (weight 1/2). Fastest for small N: no gathers at all.
  * an int array (2, P): a half list of pairs (i, j), each pair once, padded with N (from
    :class:`jamjax.neighbors.NeighborManager`); per-particle sums are scatter-adds.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _ends(n, pairs):
    """(a, b, valid): clipped pair ends and padding mask, shapes (N,1)/(1,N) or (P,)."""
    if pairs is None:
        a = jnp.arange(n)[:, None]
        b = jnp.arange(n)[None, :]
        return a, b, a != b
    a, b = pairs[0], pairs[1]
    return jnp.minimum(a, n - 1), jnp.minimum(b, n - 1), a < n


def pair_vectors(x, box, pairs):
    """Minimum-image r_ab = x_a - x_b for every candidate pair; returns (dr (..., 2), valid (...))."""
    n = x.shape[0]
    a, b, valid = _ends(n, pairs)
    d = x[a] - x[b] if pairs is not None else x[:, None, :] - x[None, :, :]
    side, tilt = box[0, 0], box[0, 1] / box[0, 0]
    # s = B^-1 d, wrapped to [-1/2, 1/2), then back: elementwise, so XLA fuses it
    sy = d[..., 1] / side
    sx = d[..., 0] / side - tilt * sy
    sy = sy - jnp.round(sy)
    sx = sx - jnp.round(sx)
    dr = jnp.stack([side * (sx + tilt * sy), side * sy], -1)
    return dr, valid


def _pair_terms(x, radii, box, pairs):
    n = x.shape[0]
    a, b, _ = _ends(n, pairs)
    dr, valid = pair_vectors(x, box, pairs)
    sigma = radii[a] + radii[b]
    r2 = jnp.sum(dr * dr, -1)
    inside = valid & (r2 < sigma * sigma)
    r = jnp.sqrt(jnp.where(inside, r2, 1.0))  # safe: no sqrt(0) gradient on padding
    return dr, r, sigma, inside


def _weight(pairs):
    """Each pair is seen twice by broadcasting, once in a half list."""
    return 0.5 if pairs is None else 1.0


def per_particle(values, n, pairs, antisymmetric=False):
    """Sum pair values onto particles: (N, ...). With ``antisymmetric`` the b end gets -value."""
    if pairs is None:
        return jnp.sum(values, axis=1)
    a, b, _ = _ends(n, pairs)
    out = jnp.zeros((n,) + values.shape[1:], values.dtype)
    return out.at[a].add(values).at[b].add(-values if antisymmetric else values)


def energy(x, radii, box, pairs, epsilon: float = 1.0):
    """Total energy (scalar)."""
    _, r, sigma, inside = _pair_terms(x, radii, box, pairs)
    from jax_md import energy as jmd_energy  # imported when first traced: importing jax_md costs seconds

    e = jmd_energy.soft_sphere(r, sigma=sigma, epsilon=epsilon, alpha=2)
    return _weight(pairs) * jnp.sum(jnp.where(inside, e, 0.0))


def pair_forces(x, radii, box, pairs, epsilon: float = 1.0):
    """Analytic pair forces: (f_ab on a from b (..., 2), r_ab (..., 2), overlap (...), inside (...)).

    For U = (eps/2)(1 - r/s)^2, f_ab = (eps/s)(1 - r/s) r_hat_ab (repulsive).
    """
    dr, r, sigma, inside = _pair_terms(x, radii, box, pairs)
    mag = jnp.where(inside, epsilon / sigma * (1.0 - r / sigma) / r, 0.0)
    return mag[..., None] * dr, dr, jnp.where(inside, sigma - r, 0.0), inside


def forces(x, radii, box, pairs, epsilon: float = 1.0):
    """F_i = -dU/dx_i, (N, 2), from the analytic pair forces (tests check it against -grad U)."""
    f, *_ = pair_forces(x, radii, box, pairs, epsilon)
    return per_particle(f, x.shape[0], pairs, antisymmetric=True)


def stress_terms(x, radii, box, pairs, epsilon: float = 1.0):
    """(pressure, shear_stress, virial (2,2)) for one configuration.

    virial W_ab = sum_{i<j} r_ij,a f_ij,b. Pressure P = tr(W) / (2V), positive in compression;
    shear stress tau = -W_xy / V = (1/V) dU/dgamma (the stress a shear has to work against).
    """
    f, dr, _, _ = pair_forces(x, radii, box, pairs, epsilon)
    w = _weight(pairs) * jnp.einsum("...a,...b->ab", dr, f)
    vol = jnp.abs(jnp.linalg.det(box))
    return jnp.trace(w) / (2.0 * vol), -w[0, 1] / vol, w


def contacts(x, radii, box, pairs, contact_tol: float):
    """Boolean per candidate pair: overlap larger than ``contact_tol``."""
    _, _, overlap, inside = pair_forces(x, radii, box, pairs)
    return inside & (overlap > contact_tol)


def count_contacts(contact, pairs):
    """Number of contacts N_c (each pair once)."""
    return jnp.sum(contact) // 2 if pairs is None else jnp.sum(contact)


def remove_rattlers(contact, pairs, n: int, min_contacts: int = 3):
    """Recursive rattler removal.

    Args:
      contact: per candidate pair bool, as from :func:`contacts` ((N, N) or (P,)).
      pairs: ``None`` or the (2, P) half list the contacts refer to.
      n: number of particles.
      min_contacts: particles with fewer contacts among non-rattlers are rattlers (3 in 2D).
    Returns:
      (non_rattler (N,) bool, n_contacts_nr (N,) int): contacts counted among non-rattlers.
    """
    a, b, _ = _ends(n, pairs)

    def count(active):
        live = (contact & active[a] & active[b]).astype(jnp.int32)
        return per_particle(live, n, pairs) * active

    def body(c):
        active, _ = c
        new = active & (count(active) >= min_contacts)
        return new, jnp.any(new != active)

    active, _ = jax.lax.while_loop(lambda c: c[1], body, (jnp.ones(n, bool), jnp.array(True)))
    return active, count(active)
