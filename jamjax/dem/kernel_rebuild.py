"""The numba DEM engine's list rebuild of one sample (:func:`_rebuild`), called through
:func:`jamjax.dem.kernel._sample_rebuild`: the candidate list of :func:`jamjax.dem.contacts.build`
(pairs j > i within R_i + R_j + skin, from a 3 x 3 cell stencil or all pairs, each row's partners
ascending with N in its empty slots), the tangential history carried over by partner index.
This module imports numba.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from jamjax._cells_numba import above, bin_cells, within


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _ascending(row, n):
    """Whether a partner row (K,) holds its partners below ``n`` strictly ascending, with ``n``
    (empty) only after them: the list's contract (:class:`jamjax.dem.contacts.ContactList`)."""
    prev = -1
    for k in range(row.shape[0]):
        j = row[k]
        if j < n:
            if j <= prev:
                return False
            prev = j
        else:
            prev = n
    return True


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _slot(row, j):
    """The first slot of ``row`` (K,) that holds partner ``j``, or -1."""
    for k in range(row.shape[0]):
        if row[k] == j:
            return k
    return -1


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _carry_row(i, n, partner, hist, old_p, old_h):
    """Row i's new history: each new partner's old slot values, zero for a new partner. Both rows
    ascending (the contract): one merge; otherwise a search of the old row for each."""
    kk = partner.shape[1]
    merge = _ascending(old_p, n)
    o = 0
    for k in range(kk):
        j = partner[i, k]
        h0 = 0.0
        h1 = 0.0
        if j < n:
            if merge:
                while o < kk and old_p[o] < j:
                    o += 1
                if o < kk and old_p[o] == j:
                    h0 = old_h[o, 0]
                    h1 = old_h[o, 1]
            else:
                q = _slot(old_p, j)
                if q >= 0:
                    h0 = old_h[q, 0]
                    h1 = old_h[q, 1]
        hist[i, k, 0] = h0
        hist[i, k, 1] = h1


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def _rebuild(pos, side, tilt, radius, skin, nx, ny, partner, hist, frictional):
    """Rebuild one sample's list in place (partner (N, K), hist (N, K, 2)), row by row: each row's
    old partners and history are kept aside only while that row is rebuilt (no copy of the lists).

    Returns (max_candidates, max_cell, overflow, lost)."""
    n, kk = partner.shape
    buf = np.empty(n, np.int32)
    old_p = np.empty(kk, partner.dtype)
    old_h = np.empty((kk, 2))
    cid, start, order, max_cell = bin_cells(pos, nx, ny)
    max_cand = 0
    lost = False
    for i in range(n):
        m = above(pos, i, side, tilt, radius, skin, nx, ny, cid, start, order, buf)
        if m > max_cand:
            max_cand = m
        if frictional:
            for o in range(kk):
                old_p[o] = partner[i, o]
                old_h[o, 0] = hist[i, o, 0]
                old_h[o, 1] = hist[i, o, 1]
        for k in range(kk):
            partner[i, k] = buf[k] if k < m else n
        if not frictional:
            continue
        _carry_row(i, n, partner, hist, old_p, old_h)
        # a touching pair still within reach must have found its slot
        for o in range(kk):
            j = old_p[o]
            if j < n and (old_h[o, 0] != 0.0 or old_h[o, 1] != 0.0):
                if within(pos, i, j, side, tilt, radius, skin) and _slot(partner[i], j) < 0:
                    lost = True
    return max_cand, max_cell, max_cand > kk, lost
