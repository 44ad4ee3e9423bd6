"""Cell binning and the j > i candidate search of a tilted periodic cell, as numba functions.

Shared by the numba DEM rebuild (:mod:`jamjax.dem.kernel`) and the numba half lists of the
frictionless engine (:mod:`jamjax.neighbors`, ``builder = "numba"``). Positions are fractional
(N, 2); a pair (i, j) is a candidate when its minimum-image distance in the cell of side ``side``
and tilt ``tilt`` is below R_i + R_j + skin. ``nx = 0`` means no grid: every j > i is tried.
The grid must have at least 3 cells a side and cells wider than the cutoff at any tilt in
[-1/2, 1/2] (nx = floor(L / (1.5 r_cut)), ny = floor(L / r_cut), :func:`grid_shape`).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np


def grid_shape(side: float, r_cut: float) -> tuple[int, int]:
    """(nx, ny) of a grid valid at any tilt in [-1/2, 1/2], or (0, 0) when it would have fewer than 3 cells a side."""
    nx = int(math.floor(side / (1.5 * r_cut)))
    ny = int(math.floor(side / r_cut))
    return (nx, ny) if nx >= 3 and ny >= 3 else (0, 0)


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def rint_small(x):
    """np.rint(x) for |x| < 2**51, NaN and inf as np.rint (up to the sign of a zero): x rounded
    onto the float64 grid of step 1, half to even. Plain arithmetic, so a loop of it vectorises
    (numba's np.rint is a call)."""
    return (x + 6755399441055744.0) - 6755399441055744.0


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def within(pos, i, j, side, tilt, radius, skin):
    """Whether (i, j) is a candidate: minimum-image distance below R_i + R_j + skin (:func:`rint_small`
    is np.rint for the fractional differences up to a zero's sign, which the squared distance does
    not see: the same answers; with :func:`_wrap_cell`, the candidate search 1.11-1.12x faster)."""
    dsx = pos[i, 0] - pos[j, 0]
    dsy = pos[i, 1] - pos[j, 1]
    dsx = dsx - rint_small(dsx)
    dsy = dsy - rint_small(dsy)
    dx = side * (dsx + tilt * dsy)
    dy = side * dsy
    reach = radius[i] + radius[j] + skin
    return dx * dx + dy * dy < reach * reach


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def bin_cells(pos, nx, ny):
    """(cid (N,), start (nx ny + 1,), order (N,), max_cell): particles of cell c are
    ``order[start[c]:start[c + 1]]`` in increasing index (no capacity: nothing can overflow).
    ``nx = 0`` (no grid): placeholders, and :func:`above` tries every j > i."""
    n = pos.shape[0]
    if nx == 0:
        none = np.zeros(1, np.int64)
        return none, none, none, 0
    ncell = nx * ny
    cid = np.empty(n, np.int64)
    count = np.zeros(ncell + 1, np.int64)
    for i in range(n):
        ix = int(math.floor(pos[i, 0] * nx)) if math.isfinite(pos[i, 0]) else 0
        iy = int(math.floor(pos[i, 1] * ny)) if math.isfinite(pos[i, 1]) else 0
        ix = min(max(ix, 0), nx - 1)
        iy = min(max(iy, 0), ny - 1)
        cid[i] = ix * ny + iy
        count[cid[i] + 1] += 1
    max_cell = 0
    for c in range(ncell):
        if count[c + 1] > max_cell:
            max_cell = count[c + 1]
        count[c + 1] += count[c]
    fill = count.copy()
    order = np.empty(n, np.int64)
    for i in range(n):
        order[fill[cid[i]]] = i
        fill[cid[i]] += 1
    return cid, count, order, max_cell


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _wrap_cell(c, n):
    """c mod n for c in [-1, n]: a neighbour cell's index without an integer division (two per
    cell of the stencil were a third of the candidate search)."""
    if c < 0:
        return c + n
    if c >= n:
        return c - n
    return c


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def above(pos, i, side, tilt, radius, skin, nx, ny, cid, start, order, buf):
    """Write the candidates j > i of particle i into ``buf`` in ascending order; returns their
    number (``buf`` must hold N entries)."""
    n = pos.shape[0]
    m = 0
    if nx > 0:
        ix = cid[i] // ny
        iy = cid[i] - ix * ny
        for ox in range(-1, 2):
            jx = _wrap_cell(ix + ox, nx)
            for oy in range(-1, 2):
                c = jx * ny + _wrap_cell(iy + oy, ny)
                for a in range(start[c], start[c + 1]):
                    j = order[a]
                    if j > i and within(pos, i, j, side, tilt, radius, skin):
                        buf[m] = j
                        m += 1
    else:
        for j in range(i + 1, n):
            if within(pos, i, j, side, tilt, radius, skin):
                buf[m] = j
                m += 1
    # insertion sort of the (few) candidates
    for a in range(1, m):
        v = buf[a]
        b = a - 1
        while b >= 0 and buf[b] > v:
            buf[b + 1] = buf[b]
            b -= 1
        buf[b + 1] = v
    return m


@nb.njit(cache=True, fastmath=False, error_model="numpy", nogil=True)
def half_lists(x, sides, tilts, radius, skin, nx, ny, pairs):
    """Half lists of a batch: pairs (B, 2, P) gets, per sample, every candidate pair (i < j, sorted
    by i then j) of the Cartesian positions x (B, N, 2), padded with N; returns the pair counts (B,).
    A count above P means the list was cut at P: the caller must grow P and build again."""
    nb_, n = x.shape[0], x.shape[1]
    cap = pairs.shape[2]
    counts = np.zeros(nb_, np.int64)
    s = np.empty((n, 2))
    buf = np.empty(n, np.int64)
    for b in range(nb_):
        side, tilt = sides[b], tilts[b]
        for i in range(n):
            sy = x[b, i, 1] / side
            sx = x[b, i, 0] / side - tilt * sy
            s[i, 0] = sx - math.floor(sx)
            s[i, 1] = sy - math.floor(sy)
        cid, start, order, _ = bin_cells(s, nx[b], ny[b])
        p = 0
        for i in range(n):
            m = above(s, i, side, tilt, radius, skin, nx[b], ny[b], cid, start, order, buf)
            for a in range(m):
                if p < cap:
                    pairs[b, 0, p] = i
                    pairs[b, 1, p] = buf[a]
                p += 1
        for q in range(min(p, cap), cap):
            pairs[b, 0, q] = n
            pairs[b, 1, q] = n
        counts[b] = p
    return counts
