"""Periodic tiling of a contact network: a cell repeated kx x ky times, exact in a tilted cell.

A contact (i, j) with branch vector b_ij crosses the cell boundary by the image shift
``n = B^-1 (x_i + b_ij - x_j)`` (two integers). In the tiled cell, copy ``t = a + kx b`` of node
``i`` (tile (a, b)) touches the copy of ``j`` in tile ``((a + n_0) mod kx, (b + n_1) mod ky)``.
The tiled cell is ``B diag(kx, ky)``: the base cell's lattice, coarsened, so the tilt is kept for
``kx == ky``. Node ``i`` of tile ``t`` is ``t n + i``; edge ``e`` of tile ``t`` is row ``t M + e``,
so any per-edge array (branch, mobilized) tiles with ``np.tile(a, (kx ky, ...))``.
"""

import numpy as np

from ._checks import RigidityError, array
from ._checks import box as _box
from ._checks import edges as _edges


def image_shifts(pairs, branch, positions, box):
    """(M, 2) int image shift of each contact: ``rint(B^-1 (x_i + b_ij - x_j))``."""
    b = _box(box)
    if b is None:
        raise RigidityError("image_shifts needs the periodic cell (box is None)")
    x = array("positions", positions, (None, 2))
    p = _edges(pairs, len(x))
    br = array("branch", branch, (len(p), 2))
    d = x[p[:, 0]] + br - x[p[:, 1]]
    s = np.linalg.solve(b, d.T).T
    n = np.rint(s)
    if n.size and np.abs(s - n).max() > 1e-6:
        raise RigidityError(
            f"branch vectors are not cell images of the separations (off by {np.abs(s - n).max():.3g} cells)"
        )
    return n.astype(np.int64)


def tile_network(pairs, shift, n_nodes, kx, ky=None):
    """Edges (kx ky M, 2) of the network repeated over a kx x ky supercell (see module doc)."""
    ky = kx if ky is None else ky
    kx, ky = int(kx), int(ky)
    if kx < 1 or ky < 1:
        raise RigidityError(f"tiling ({kx}, {ky}): both repetitions must be >= 1")
    n = int(n_nodes)
    p = _edges(pairs, n)
    sh = array("shift", shift, (len(p), 2), np.int64)
    a, b = np.meshgrid(np.arange(kx), np.arange(ky), indexing="xy")
    a, b = a.ravel()[:, None], b.ravel()[:, None]  # (T, 1), tile t = a + kx b
    t_i = a + kx * b
    t_j = (a + sh[:, 0]) % kx + kx * ((b + sh[:, 1]) % ky)
    return np.stack([(t_i * n + p[:, 0]).ravel(), (t_j * n + p[:, 1]).ravel()], 1)


def tile_positions(positions, box, kx, ky=None):
    """Cartesian positions (kx ky N, 2) of the tiled cell and its box ``B diag(kx, ky)``."""
    ky = kx if ky is None else ky
    b = _box(box)
    x = array("positions", positions, (None, 2))
    a, c = np.meshgrid(np.arange(kx), np.arange(ky), indexing="xy")
    off = a.ravel()[:, None] * b[:, 0] + c.ravel()[:, None] * b[:, 1]  # (T, 2)
    return (off[:, None, :] + x[None]).reshape(-1, 2), b @ np.diag([kx, ky]).astype(float)
