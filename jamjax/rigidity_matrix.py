"""Rigidity (compatibility) matrix of a contact network and its numerical rank.

Degrees of freedom: (u_x, u_y) per particle for frictionless disks (k = 2), (u_x, u_y, theta)
for frictional ones (k = 3); column k i + c. Contact (i, j) with branch vector b = x_j - x_i
(minimum image or any lattice image; the lattice is fixed), n = b / |b|, t = z x n, and lever arms
a_i + a_j = |b| (the contact point x_i + a_i n = x_j - a_j n; default a_i = |b| R_i / (R_i + R_j)).
The rows are the Jacobians (``jax.jacfwd``, one small one per contact, vmapped) of the contact
constraints with respect to the dofs of the two particles:

  * normal (every contact):   c_n = |b + u_j - u_i|             -> n . (u_j - u_i)
  * tangential (sticking contacts, k = 3 only): c_t = t . (d_j - d_i), d the displacement of the
    contact point carried by each disk's rigid motion -> t . (u_j - u_i) - a_i theta_i - a_j theta_j
    (the relative tangential displacement at the contact, as the DEM's v_tr).

A sliding (mobilized) contact keeps only its normal row; a frictionless network has only normal
rows. So rows per contact = the pebble-game multiplicity (``rigidity.pebble_edges``).

Counts (R the matrix, m rows, k N columns, rank r from the singular values above ``tol``):
  n_independent = r, n_redundant = m - r (states of self-stress),
  n_free = k N - r (zero modes, trivial motions included, as the pebble game's n_free),
  n_floppy = n_free - l (l trivial motions: 2 translations on a fixed periodic lattice, 2 + 1
  rotation in free space).
For generic geometry these equal the (k, l) pebble game's counts where the matroid of the
constraints is the (k, l) count matroid; docs/differentiable.md says where that holds.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.csgraph

from jamjax.errors import InputError


def _constraints(q_i, q_j, b, a_i, a_j):
    """(c_n, c_t) of one contact; q (k,) dofs of each end (u_x, u_y[, theta])."""
    n0 = b / jnp.linalg.norm(b)
    t0 = jnp.array([-n0[1], n0[0]])
    c_n = jnp.linalg.norm(b + q_j[:2] - q_i[:2])
    if q_i.shape[0] == 2:
        return jnp.stack([c_n, 0.0 * c_n])

    def carried(q, arm):  # displacement of the material point x + arm n0 of a disk moved by q
        c, s = jnp.cos(q[2]), jnp.sin(q[2])
        p = arm * n0
        return q[:2] + jnp.array([c * p[0] - s * p[1], s * p[0] + c * p[1]]) - p

    c_t = t0 @ (carried(q_j, -a_j) - carried(q_i, a_i))
    return jnp.stack([c_n, c_t])


@jax.jit
def _blocks2(b, a):
    z = jnp.zeros(2, b.dtype)
    jac = jax.vmap(lambda bb, aa: jnp.concatenate(jax.jacfwd(_constraints, (0, 1))(z, z, bb, aa[0], aa[1]), axis=1))
    return jac(b, a)


@jax.jit
def _blocks3(b, a):
    z = jnp.zeros(3, b.dtype)
    jac = jax.vmap(lambda bb, aa: jnp.concatenate(jax.jacfwd(_constraints, (0, 1))(z, z, bb, aa[0], aa[1]), axis=1))
    return jac(b, a)


def _check(pairs, branch, n, radii, levers, sticking):
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    m = len(pairs)
    branch = np.asarray(branch, np.float64)
    if branch.shape != (m, 2):
        raise InputError(f"branch has shape {branch.shape}; expected ({m}, 2), one vector x_j - x_i per contact")
    if m and (pairs.min() < 0 or pairs.max() >= n):
        raise InputError(f"particle indices span [{pairs.min()}, {pairs.max()}]; expected [0, {n - 1}] for n = {n}")
    if m and np.any(pairs[:, 0] == pairs[:, 1]):
        raise InputError("a contact joins a particle to itself; remove self-contacts")
    r = np.linalg.norm(branch, axis=1)
    if m and r.min() <= 0:
        raise InputError(f"a branch vector has length {r.min()}; contacts need distinct centres")
    if levers is None:
        if radii is None:
            levers = np.stack([r / 2, r / 2], 1)
        else:
            radii = np.asarray(radii, np.float64)
            if radii.shape != (n,):
                raise InputError(f"radii has shape {radii.shape}; expected ({n},)")
            ri, rj = radii[pairs[:, 0]], radii[pairs[:, 1]]
            levers = np.stack([r * ri / (ri + rj), r * rj / (ri + rj)], 1)
    levers = np.asarray(levers, np.float64)
    if levers.shape != (m, 2):
        raise InputError(f"levers has shape {levers.shape}; expected ({m}, 2)")
    sticking = np.ones(m, bool) if sticking is None else np.asarray(sticking, bool)
    if sticking.shape != (m,):
        raise InputError(f"sticking has shape {sticking.shape}; expected ({m},)")
    return pairs, branch, levers, sticking


def rigidity_matrix(pairs, branch, n: int, k: int = 2, sticking=None, radii=None, levers=None):
    """The rigidity matrix as a ``scipy.sparse.csr_matrix`` (rows, k n).

    Args:
      pairs: (M, 2) int contacts (i, j); branch: (M, 2) vectors x_j - x_i (the lattice image).
      n: number of particles (columns k n; particles without contacts give zero columns).
      k: 2 (frictionless, (u_x, u_y)) or 3 (frictional, (u_x, u_y, theta)).
      sticking: (M,) bool, k = 3 only: True two rows (normal, tangential), False one (sliding).
        Default: all sticking.
      radii: (N,) radii for the default lever arms; levers: (M, 2) arms (a_i, a_j) directly.
    Rows: contact order, the tangential row right after its contact's normal row.
    """
    if k not in (2, 3):
        raise InputError(f"k = {k}: the rigidity matrix has 2 (frictionless) or 3 (frictional) dofs per particle")
    n = int(n)
    pairs, branch, levers, sticking = _check(pairs, branch, n, radii, levers, sticking)
    m = len(pairs)
    if m == 0:
        return scipy.sparse.csr_matrix((0, k * n))
    blocks = np.asarray((_blocks2 if k == 2 else _blocks3)(jnp.asarray(branch), jnp.asarray(levers)))
    # blocks (M, 2 rows, 2k cols): columns k i .. k i + k - 1, then those of j
    cols = np.concatenate([k * pairs[:, :1] + np.arange(k), k * pairs[:, 1:] + np.arange(k)], 1)
    keep_t = sticking if k == 3 else np.zeros(m, bool)
    n_rows = 1 + keep_t.astype(np.int64)
    first = np.concatenate([[0], np.cumsum(n_rows)[:-1]])
    rows = np.stack([first, first + 1], 1)
    sel = np.stack([np.ones(m, bool), keep_t], 1)
    r_idx = np.broadcast_to(rows[:, :, None], blocks.shape)[sel]
    c_idx = np.broadcast_to(cols[:, None, :], blocks.shape)[sel]
    vals = blocks[sel]
    nz = vals != 0
    return scipy.sparse.csr_matrix((vals[nz], (r_idx[nz], c_idx[nz])), shape=(int(n_rows.sum()), k * n))


def singular_values(matrix, k: int) -> list[tuple[np.ndarray, int]]:
    """(singular values, max(block rows, block columns)) of each connected block (dense SVD).

    The rows of contacts in different connected components of the contact graph share no
    column, so the rank is the sum of the blocks' ranks; isolated particles are zero columns.
    """
    mat = scipy.sparse.csr_matrix(matrix)
    n = mat.shape[1] // k
    # particle adjacency through shared rows; every row has a stored entry (|n| = 1)
    part = scipy.sparse.csr_matrix((np.ones(mat.nnz), mat.indices // k, mat.indptr), shape=(mat.shape[0], n))
    n_comp, label = scipy.sparse.csgraph.connected_components(part.T @ part, directed=False)
    row_label = label[mat.indices[mat.indptr[:-1]] // k]
    out = []
    for c in range(n_comp):
        rows = np.flatnonzero(row_label == c)
        if len(rows) == 0:
            continue
        cols = (k * np.flatnonzero(label == c)[:, None] + np.arange(k)).ravel()
        block = mat[rows][:, cols].toarray()
        out.append((scipy.linalg.svdvals(block, check_finite=False), max(block.shape)))
    return out


class RigidityMatrix:
    """Rank counts of the rigidity matrix, in the pebble game's terms.

    ``RigidityMatrix(k=2, l=2, tol=None).compute(pairs, branch, n, sticking=None, radii=None,
    levers=None)``. ``tol``: singular values <= tol count as zero; default
    ``max(rows, cols) * eps * sigma_max`` per connected block (NumPy's ``matrix_rank`` rule).

    Results: n_nodes, n_rows, n_columns, rank, n_independent (= rank), n_redundant (states of
    self-stress), n_free (= k n - rank, trivial motions included), n_floppy (= n_free - l),
    sigma_min_kept (smallest singular value counted), sigma_max_dropped (largest counted as zero;
    0 if none): the gap between them says how clear-cut the rank is. matrix: the sparse matrix.
    """

    def __init__(self, k: int = 2, l: int = 2, tol: float | None = None):
        if k not in (2, 3):
            raise InputError(f"k = {k}: choose 2 (frictionless) or 3 (frictional)")
        if not 0 <= l <= k * (k + 1) // 2:
            raise InputError(f"l = {l}: trivial motions in 2D are 0..{k * (k + 1) // 2}")
        if tol is not None and not tol > 0:
            raise InputError(f"tol = {tol}: the singular-value threshold must be positive")
        self.k, self.l, self.tol = int(k), int(l), tol
        self._done = False

    def compute(self, pairs, branch, n, sticking=None, radii=None, levers=None):
        mat = rigidity_matrix(pairs, branch, n, self.k, sticking, radii, levers)
        rank, kept, dropped = 0, np.inf, 0.0
        eps = np.finfo(np.float64).eps
        for s, size in singular_values(mat, self.k):
            tol = self.tol if self.tol is not None else size * eps * (s[0] if len(s) else 0.0)
            nz = s > tol
            rank += int(nz.sum())
            if nz.any():
                kept = min(kept, float(s[nz].min()))
            if (~nz).any():
                dropped = max(dropped, float(s[~nz].max()))
        self.matrix = mat
        self.n_nodes = int(n)
        self.n_rows, self.n_columns = mat.shape
        self.rank = self.n_independent = rank
        self.n_redundant = self.n_rows - rank
        self.n_free = self.n_columns - rank
        self.n_floppy = self.n_free - self.l
        self.sigma_min_kept = kept if np.isfinite(kept) else 0.0
        self.sigma_max_dropped = dropped
        self._done = True
        return self

    def summary(self) -> dict:
        """JSON-ready counts (the pebble game's keys where they mean the same)."""
        if not self._done:
            raise InputError("RigidityMatrix: call compute first")
        return dict(
            method="matrix",
            n_nodes=self.n_nodes,
            n_edges=self.n_rows,
            k=self.k,
            l=self.l,
            n_independent=self.n_independent,
            n_redundant=self.n_redundant,
            n_free=self.n_free,
            n_floppy=self.n_floppy,
            rank=self.rank,
            sigma_min_kept=self.sigma_min_kept,
            sigma_max_dropped=self.sigma_max_dropped,
        )
