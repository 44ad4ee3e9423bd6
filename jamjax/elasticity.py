"""Elastic moduli of minimised frictionless packings by automatic differentiation.

A configuration x (N, 2) at a minimum of U in the cell B = [[L, g L], [0, L]] is strained by a
map F(e): positions F x + u, cell F B, with u the non-affine displacements. Two strains:

  * simple shear: F = [[1, e], [0, 1]] (e = dgamma: the tilt grows by e),
  * dilation:     F = (1 + e) I (V = (1 + e)^2 V0).

With U(u, e) = energy(F x + u, F B), the derivatives at u = 0, e = 0 come from JAX:
U_e, U_ee (affine), Xi = d^2U/du de (N, 2), and Hessian-vector products H v = jvp(grad U). Along
the quasistatic path (u re-minimised at each e) d^2U/de^2 = U_ee - Xi . H^+ Xi; H^+ Xi is solved by
conjugate gradients on the Hessian-vector products (matrix-free, O(N) memory, jitted and vmapped
over samples) in the subspace orthogonal to the zero modes: rattlers are removed (their columns
are projected out) and so is the mean translation of the non-rattlers.

Conventions (V = L^2, energies in eps, lengths in small diameters):
  shear modulus  G = (1/V) d^2U/dgamma^2 along the quasistatic path = d tau / d gamma, with
                 tau = (1/V) dU/dgamma (:func:`jamjax.soft_disks.stress_terms`);
  bulk modulus   K = V d^2U/dV^2 = -V dP/dV along the quasistatic path, P = -dU/dV; with the
                 dilation above, K = (d^2U/de^2 - dU/de) / (4 V) and P = -(dU/de) / (2 V).

Only contacts (overlap > contact_tol, both ends non-rattlers) enter: a harmonic contact keeps its
full normal stiffness eps/s^2 however small its overlap, so the ~f_tol residual overlaps of
rattlers must not stiffen the Hessian. An unjammed sample (E/N <= e_tol, or ``jammed`` False)
gets exactly 0 for both moduli.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jamjax import soft_disks
from jamjax.cell import box_matrix
from jamjax.errors import InputError, check_tolerance

_SHEAR = np.array([[0.0, 1.0], [0.0, 0.0]])
_DILATION = np.eye(2)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ModuliResult:
    """Per-sample results (shapes (B,), or scalars for one sample).

    shear_modulus: G (energy / length^2); bulk_modulus: K; pressure: P; shear_stress: tau;
    born_shear, born_bulk: the affine parts (1/V) U_ee of G and of K (same conventions);
    converged: the CG solves reached ``cg_tol`` (True for unjammed samples, nothing is solved);
    cg_residual: the larger of the two relative residuals; n_rattlers: particles projected out.
    """

    shear_modulus: jax.Array
    bulk_modulus: jax.Array
    pressure: jax.Array
    shear_stress: jax.Array
    born_shear: jax.Array
    born_bulk: jax.Array
    converged: jax.Array
    cg_residual: jax.Array
    n_rattlers: jax.Array


def strained_energy(x, radii, box, pairs, strain, epsilon: float = 1.0):
    """U(F x, F B) with F = I + strain (2, 2); ``pairs`` as in :mod:`jamjax.soft_disks`.

    ``strain`` must keep the cell of the form [[L', g' L'], [0, L']] (shear or dilation).
    """
    f = jnp.eye(2, dtype=x.dtype) + strain
    return soft_disks.energy(x @ f.T, radii, f @ box, pairs, epsilon)


def _project(v, active):
    """Zero the rattlers and remove the mean translation of the non-rattlers; v (N, 2)."""
    w = active[:, None].astype(v.dtype)
    mean = jnp.sum(v * w, 0) / jnp.maximum(jnp.sum(w), 1.0)
    return (v - mean) * w


def moduli_one(x, radii, box, contact_pairs, active, jammed, epsilon=1.0, cg_tol=1e-10, max_iterations=None):
    """Moduli of one configuration (jit- and vmap-able); returns a :class:`ModuliResult`.

    Args:
      x: (N, 2) Cartesian positions at a minimum; radii: (N,); box: (2, 2) cell matrix.
      contact_pairs: (2, C) half list of the contacts that count (padded with N).
      active: (N,) bool, the non-rattlers; jammed: bool scalar (False: every modulus is 0).
      cg_tol: relative residual of the CG solves of H u = Xi.
      max_iterations: CG iteration cap (default 20 N, i.e. 10 per dof).
    """
    n = x.shape[0]
    maxiter = 20 * n if max_iterations is None else int(max_iterations)
    vol = jnp.abs(jnp.linalg.det(box))
    strains = jnp.asarray(np.stack([_SHEAR, _DILATION]), x.dtype)

    def u_of(u, e, mode):
        return strained_energy(x + u, radii, box, contact_pairs, e * strains[mode], epsilon)

    def affine(mode):
        # with u inside F (positions F (x + u)) the configurations are those of F x + u; at a
        # force-balanced x, U_e, U_ee, Xi and H (at e = 0) give the same quasistatic d^2U/de^2
        zero_u = jnp.zeros_like(x)
        de = jax.grad(lambda e: u_of(zero_u, e, mode))
        u_e, u_ee = jax.jvp(de, (0.0,), (1.0,))
        grad_u = lambda e: jax.grad(u_of)(zero_u, e, mode)
        xi = jax.jvp(grad_u, (0.0,), (1.0,))[1]
        return u_e, u_ee, xi

    u_e, u_ee, xi = jax.vmap(affine)(jnp.arange(2))
    grad_x = jax.grad(lambda y: soft_disks.energy(y, radii, box, contact_pairs, epsilon))

    def hvp(v):
        return _project(jax.jvp(grad_x, (x,), (_project(v, active),))[1], active)

    b = jax.vmap(_project, in_axes=(0, None))(xi, active) * jammed
    sol = jax.vmap(lambda bb: jax.scipy.sparse.linalg.cg(hvp, bb, tol=cg_tol, maxiter=maxiter)[0])(b)
    res = jax.vmap(hvp)(sol) - b
    bnorm = jnp.sqrt(jnp.sum(b * b, (1, 2)))
    rel = jnp.sqrt(jnp.sum(res * res, (1, 2))) / jnp.where(bnorm > 0, bnorm, 1.0)
    nonaffine = jnp.sum(b * sol, (1, 2))
    relaxed = u_ee - nonaffine
    zero = jnp.zeros((), x.dtype)
    g = jnp.where(jammed, relaxed[0] / vol, zero)
    k = jnp.where(jammed, (relaxed[1] - u_e[1]) / (4.0 * vol), zero)
    return ModuliResult(
        shear_modulus=g,
        bulk_modulus=k,
        pressure=-u_e[1] / (2.0 * vol),
        shear_stress=u_e[0] / vol,
        born_shear=jnp.where(jammed, u_ee[0] / vol, zero),
        born_bulk=jnp.where(jammed, (u_ee[1] - u_e[1]) / (4.0 * vol), zero),
        converged=jnp.all(rel <= 10.0 * cg_tol),
        cg_residual=jnp.max(rel),
        n_rattlers=jnp.sum(~active),
    )


@functools.partial(jax.jit, static_argnames=("max_iterations",))
def _moduli_batch(x, radii, boxes, cpairs, active, jammed, epsilon, cg_tol, max_iterations):
    fn = lambda xx, bb, cp, aa, jj: moduli_one(xx, radii, bb, cp, aa, jj, epsilon, cg_tol, max_iterations)
    return jax.vmap(fn)(x, boxes, cpairs, active, jammed)


@jax.jit
def _contacts_batch(x, radii, boxes, pairs, contact_tol):
    def one(xx, bb, pp):
        c = soft_disks.contacts(xx, radii, bb, pp, contact_tol)
        active, _ = soft_disks.remove_rattlers(c, pp, xx.shape[0])
        return c, active, soft_disks.energy(xx, radii, bb, pp) / xx.shape[0]

    if pairs is None:
        return jax.vmap(lambda xx, bb: one(xx, bb, None))(x, boxes)
    return jax.vmap(one)(x, boxes, pairs)


def contact_list(contact, active, pairs, n: int, capacity: int | None = None) -> np.ndarray:
    """Host-side compaction: (B, 2, C) half lists of the contacts between non-rattlers,
    padded with ``n``. ``contact`` as from :func:`jamjax.soft_disks.contacts` per sample
    ((B, N, N) for all pairs, or (B, P) with ``pairs`` (B, 2, P)); C is rounded up to 64."""
    contact = np.asarray(contact)
    active = np.asarray(active)
    lists = []
    for b in range(contact.shape[0]):
        if pairs is None:
            i, j = np.nonzero(np.triu(contact[b], 1))
        else:
            p = np.asarray(pairs[b])
            i, j = p[0][contact[b]], p[1][contact[b]]
        keep = active[b][i] & active[b][j]
        lists.append(np.stack([i[keep], j[keep]]))
    c_max = max([lst.shape[1] for lst in lists] + [1])
    cap = int(np.ceil(c_max / 64) * 64) if capacity is None else int(capacity)
    if cap < c_max:
        raise InputError(f"capacity = {capacity} < {c_max} contacts; leave capacity=None")
    out = np.full((len(lists), 2, cap), n, np.int64)
    for b, lst in enumerate(lists):
        out[b, :, : lst.shape[1]] = lst
    return out


def moduli(
    x,
    radii,
    sides,
    tilts,
    jammed=None,
    pairs=None,
    epsilon: float = 1.0,
    contact_tol: float = 1e-11,
    e_tol: float = 1e-16,
    cg_tol: float = 1e-10,
    max_iterations: int | None = None,
) -> dict:
    """Shear and bulk moduli of B minimised configurations (NumPy in, NumPy out).

    Args:
      x: (B, N, 2) Cartesian positions (or (N, 2) for one sample), at force balance.
      radii: (N,) radii; sides: (B,) box sides L; tilts: (B,) cell tilts g.
      jammed: (B,) bool or None (None: E/N > e_tol). Unjammed samples get 0 exactly.
      pairs: candidate half lists (B, 2, P) as in ``MinimizeResult.idx``, or None (all pairs).
      contact_tol: overlap above which a pair is a contact (as elsewhere in jamjax).
      cg_tol: relative residual of the non-affine solves; max_iterations: CG cap (default 20 N).
    Returns:
      dict of (B,) arrays (scalars for one sample): shear_modulus, bulk_modulus, pressure,
      shear_stress, born_shear, born_bulk, converged, cg_residual, n_rattlers.
    """
    x = np.asarray(x, np.float64)
    if x.ndim not in (2, 3) or x.shape[-1] != 2:
        raise InputError(f"x has shape {x.shape}; expected (B, N, 2) or (N, 2)")
    single = x.ndim == 2
    x = x[None] if single else x
    bsz, n = x.shape[:2]
    radii = np.asarray(radii, np.float64)
    if radii.shape != (n,):
        raise InputError(f"radii has shape {radii.shape}; expected ({n},) to match x {x.shape}")
    sides = np.broadcast_to(np.asarray(sides, np.float64), (bsz,))
    tilts = np.broadcast_to(np.asarray(tilts, np.float64), (bsz,))
    check_tolerance("cg_tol", cg_tol)
    boxes = box_matrix(sides, tilts)
    pj = None if pairs is None else jnp.asarray(pairs).reshape(bsz, 2, -1)
    c, active, e_per = _contacts_batch(jnp.asarray(x), jnp.asarray(radii), boxes, pj, contact_tol)
    jam = np.asarray(e_per) > e_tol
    if jammed is not None:
        jam = np.broadcast_to(np.asarray(jammed, bool), (bsz,))
    cp = contact_list(c, active, pj, n)
    r = _moduli_batch(
        jnp.asarray(x),
        jnp.asarray(radii),
        boxes,
        jnp.asarray(cp),
        active,
        jnp.asarray(jam),
        float(epsilon),
        float(cg_tol),
        max_iterations,
    )
    out = {f.name: np.asarray(getattr(r, f.name)) for f in dataclasses.fields(r)}
    return {k: v[0] for k, v in out.items()} if single else out
