"""One sample's numba DEM time steps split over the cores, the same bits as :mod:`jamjax.dem.kernel_step`.

:func:`jamjax.dem.kernel_step.run_steps` runs one sample per thread: a batch smaller than the
thread count leaves cores idle, and a single large sample runs on one. :func:`run_steps_split`
runs one sample on every numba thread, each step in two parallel passes:

1. the pair law of every pair (each thread a contiguous range of the pair list, gathered and
   evaluated in blocks as in :func:`jamjax.dem.kernel_law.block_forces`, the new history in
   place), the force and torque of each pair into a per-pair table;
2. per particle (each thread a contiguous range), its force and torque summed from that table in
   the order of the serial scatter (the pairs where it is the second end, in list order, then those
   where it is the first; the list is sorted by the first end, so these are the serial additions
   one by one), then its drag, kicks, drift and skin test (:func:`jamjax.dem.kernel_step._close_block`).

The pair list never changes within a step and every particle's arithmetic is that of the serial
kernel, so the results are the same bits whatever the thread count; a rebuild runs on one thread.
The host (:mod:`jamjax.dem.kernel_host`) takes this path for batches smaller than the thread count,
in parts of at least :data:`jamjax.dem.engine.SPLIT_PART_MIN` particles. This module imports numba.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from jamjax.dem.kernel import NONFINITE, _finite, _sample_rebuild, skin_lim
from jamjax.dem.kernel_cycles import cycle_open
from jamjax.dem.kernel_law import DT, ETA, SKIN, gather_pairs, law_block, pairs_of, prefetches
from jamjax.dem.kernel_step import (
    _close_block,
    _close_last,
    _finish_sample,
    _kick_factors,
    _open_sample,
    _rebuild_sample,
)

PAIR_BLOCK = 1024  # pairs per gathered block of pass 1 (its two buffers, 64 KiB, stay in L2)


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def incoming(pairs, n):
    """(start (N + 1,), p (P,)): for each particle k the pairs whose second end is k, in list order (CSR)."""
    pj = pairs[2]
    total = pairs[0][n]
    start = np.zeros(n + 1, np.int64)
    for p in range(total):
        start[pj[p] + 1] += 1
    for k in range(n):
        start[k + 1] += start[k]
    fill = start[:n].copy()
    out = np.empty(total, np.int64)
    for p in range(total):
        k = pj[p]
        out[fill[k]] = p
        fill[k] += 1
    return start, out


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def _pair_buffers(nt):
    """(gathered (nt, 5, B), res (nt, 3, B)): each part's pass-1 buffers, B = PAIR_BLOCK + 8 (rows
    8 KiB apart would share L1 sets: a cache line more)."""
    return np.empty((nt, 5, PAIR_BLOCK + 8)), np.empty((nt, 3, PAIR_BLOCK + 8))


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _pair_range(t, nt, pairs, pos, vel, omega, radius, side, tilt, prm, frictional, update, table, gathered, res):
    """Pass 1 for thread t of nt: the law of its pairs (the history increment when ``update``, off
    for setup forces), each pair's (fx, fy, tor3) into ``table`` (3, P); ``gathered``, ``res``: that
    part's buffers (:func:`_pair_buffers`)."""
    start, pi, pj, radsum, meff, h = pairs
    total = start[pos.shape[0]]
    far = prefetches(pos.shape[0])
    for p0 in range(total * t // nt, total * (t + 1) // nt, PAIR_BLOCK):
        p1 = min(p0 + PAIR_BLOCK, total * (t + 1) // nt)
        gather_pairs(p0, p1, pi, pj, pos, vel, omega, radius, side, tilt, frictional, gathered, far)
        law_block(p0, p1, gathered, radsum, meff, h, res, prm, frictional, update)
        for p_ in range(p0, p1):
            p = np.uint64(p_)
            q = np.uint64(p_ - p0)
            table[0, p] = res[0, q]
            table[1, p] = res[1, q]
            table[2, p] = res[2, q]


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _sum_range(k0, k1, pairs, inc, table, radius, frictional, force, torque):
    """Particles k0 <= k < k1: force and torque added up from ``table`` in the serial scatter's
    order, onto the values in ``force``, ``torque``."""
    start = pairs[0]
    in_start, in_p = inc
    for k_ in range(k0, k1):
        k = np.uint64(k_)
        fx = force[k, 0]
        fy = force[k, 1]
        tq = torque[k] if frictional else 0.0
        rk = radius[k]
        for m in range(in_start[k], in_start[k + 1]):  # k the second end: force[j] -= f
            p = np.uint64(in_p[m])
            fx -= table[0, p]
            fy -= table[1, p]
            if frictional:
                tq += -(rk * table[2, p])
        for p_ in range(start[k], start[k + 1]):  # k the first end: force[i] += f
            p = np.uint64(p_)
            fx += table[0, p]
            fy += table[1, p]
            if frictional:
                tq += -(rk * table[2, p])
        force[k, 0] = fx
        force[k, 1] = fy
        if frictional:
            torque[k] = tq


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _particle_range(
    t, nt, pairs, inc, table, pos, vel, omega, radius, side, tilt, prm, frictional, force, torque, ref, last, kick, lim
):
    """Pass 2 for thread t of nt: each of its particles' force and torque from ``table`` in the
    serial order, then its close (:func:`jamjax.dem.kernel_step._step_pass`'s, ``last`` as
    there; ``lim``: :func:`jamjax.dem.kernel.skin_lim`). Returns the skin test's (big, nan) of its
    particles."""
    eta = prm[ETA]
    dt = prm[DT]
    n = pos.shape[0]
    k0 = n * t // nt
    k1 = n * (t + 1) // nt
    _sum_range(k0, k1, pairs, inc, table, radius, frictional, force, torque)
    if not last:
        flat = (pos.reshape(2 * n), vel.reshape(2 * n), force.reshape(2 * n), ref.reshape(2 * n))
        return _close_block(k0, k1, flat, omega, torque, kick, eta, dt, lim, side, tilt, frictional, False, False)
    _close_last(k0, k1, vel, omega, force, torque, kick, eta, frictional)
    return False, False


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _setup_range(t, nt, pairs, inc, table, vel, radius, eta, frictional, force, torque):
    """Pass 2 of the setup forces for thread t of nt: each particle's sums from zero, then the drag
    (:func:`jamjax.dem.kernel._pair_forces`' arithmetic)."""
    n = vel.shape[0]
    k0 = n * t // nt
    k1 = n * (t + 1) // nt
    for k in range(k0, k1):
        force[k, 0] = 0.0
        force[k, 1] = 0.0
        if frictional:
            torque[k] = 0.0
    _sum_range(k0, k1, pairs, inc, table, radius, frictional, force, torque)
    for k in range(k0, k1):
        force[k, 0] = force[k, 0] - eta * vel[k, 0]
        force[k, 1] = force[k, 1] - eta * vel[k, 1]


def run_steps_split(
    b, nt, n_steps, frictional, pos, vel, omega, force, torque, ref, partner, hist, side, tilt, radius, mass, prm, grid,
    meta, status, done, built,
):  # fmt: skip
    """:func:`jamjax.dem.kernel_step.run_steps` for sample ``b`` of the batch arrays alone, each step
    in ``nt`` parts over the numba threads (``numba.get_num_threads()``, given by the host: read
    inside a kernel it would keep numba from caching it); the same bits for every ``nt``."""
    split_cycles(
        b, nt, 1, 0.0, n_steps, False, frictional, pos, vel, omega, force, torque, ref, partner, hist, side, tilt,
        np.zeros(pos.shape[0]), radius, mass, prm, grid, meta, status, done, built,
    )  # fmt: skip


@nb.njit(cache=True, fastmath=False, error_model="numpy", parallel=True)
def split_cycles(
    b, nt, n_cycles, dg, n_steps, shear, frictional, pos, vel, omega, force, torque, ref, partner, hist, side, tilt,
    strain, radius, mass, prm, grid, meta, status, done, built,
):  # fmt: skip
    """``n_cycles`` x {with ``shear``: the affine step ``dg`` and the setup forces; ``n_steps`` time
    steps} of sample ``b`` alone over ``nt`` parts, the setup's pair law and sums split as the
    steps' are: :func:`jamjax.dem.kernel_cycles.run_cycles` for one sample (``shear``), or
    :func:`run_steps_split` (``n_cycles`` = 1, no shear); the same bits for every ``nt``."""
    dt = prm[DT]
    n = pos.shape[1]
    rmax = np.max(radius)
    kick = _kick_factors(radius, mass, dt)
    pairs = pairs_of(partner[b], hist[b], radius, mass, frictional)
    inc = incoming(pairs, n)
    table = np.empty((3, pairs[1].shape[0]))
    flags = np.zeros((nt, 2), np.bool_)
    gathered, res = _pair_buffers(nt)
    stopped = False
    for _ in range(n_cycles):
        if shear:
            stopped, rebuilt, pairs = cycle_open(
                b, dg, pairs, rmax, pos, ref, partner, hist, side, tilt, strain, radius, mass, prm, grid, meta, status,
                frictional, built,
            )  # fmt: skip
            if stopped:
                break
            if rebuilt:
                inc = incoming(pairs, n)
                table = np.empty((3, pairs[1].shape[0]))
            for t in nb.prange(nt):
                _pair_range(
                    t, nt, pairs, pos[b], vel[b], omega[b], radius, side[b], tilt[b], prm, frictional, False, table,
                    gathered[t], res[t],
                )  # fmt: skip
            for t in nb.prange(nt):
                _setup_range(t, nt, pairs, inc, table, vel[b], radius, prm[ETA], frictional, force[b], torque[b])
            if not _finite(pos[b], vel[b], omega[b], force[b], frictional):
                status[b] |= NONFINITE
        lim = skin_lim(prm[SKIN], tilt[b], built[b], rmax)
        rebuild = n_steps > 0 and _open_sample(
            b, pos, vel, omega, force, torque, ref, radius, mass, side, tilt, prm, frictional, lim
        )
        for s in range(n_steps):
            if rebuild:
                stopped, pairs = _rebuild_sample(
                    b, pairs, pos, ref, partner, hist, side, tilt, radius, mass, prm, grid, meta, status, frictional,
                    built,
                )  # fmt: skip
                if stopped:
                    break
                lim = skin_lim(prm[SKIN], tilt[b], built[b], rmax)
                inc = incoming(pairs, n)
                table = np.empty((3, pairs[1].shape[0]))
            for t in nb.prange(nt):
                _pair_range(
                    t, nt, pairs, pos[b], vel[b], omega[b], radius, side[b], tilt[b], prm, frictional, True, table,
                    gathered[t], res[t],
                )  # fmt: skip
            last = s == n_steps - 1
            for t in nb.prange(nt):
                flags[t, 0], flags[t, 1] = _particle_range(
                    t, nt, pairs, inc, table, pos[b], vel[b], omega[b], radius, side[b], tilt[b], prm, frictional,
                    force[b], torque[b], ref[b], last, kick, lim,
                )  # fmt: skip
            big = False
            nan = False
            for t in range(nt):
                big = big or flags[t, 0]
                nan = nan or flags[t, 1]
            rebuild = big and not nan
            done[b] += 1
        if stopped:
            break
        if shear and not _finite(pos[b], vel[b], omega[b], force[b], frictional):
            status[b] |= NONFINITE
    if n_cycles > 0:  # (run_cycles checks nothing for no cycles)
        _finish_sample(b, stopped, pairs, pos, vel, omega, force, hist, frictional, status)
    if shear and not stopped and built[b] != tilt[b]:
        built[b] = tilt[b]
        _sample_rebuild(b, pos, ref, partner, hist, side, tilt, radius, prm, grid, meta, status, frictional)
