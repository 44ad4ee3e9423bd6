"""The numba DEM's pair law and the forces of a block of particles.

``_law`` is the contact law of one pair, the arithmetic of :func:`jamjax.dem.forces.slot_forces`
(LAMMPS gran/hooke/history) operation for operation, its conditionals written as selects;
``_branch`` the minimum-image branch vector. ``pairs_of`` turns a sample's (N, K) slots into a flat
pair list (``history_to_slots`` writes its history back); ``block_forces`` adds the forces of the
pairs of a block of particles: a gather (``gather_block``), ``law_block`` (the law over the block's
pairs, a loop LLVM vectorises; it writes the pairs' new history in place) and a scatter. Used by the time loop (:mod:`jamjax.dem.kernel_step`), setup and
the per-slot table (:mod:`jamjax.dem.kernel`) and the FIRE kernel (:mod:`jamjax.dem.relax_kernel`).
Imports numba.

numba's on-disk cache of a module does not follow edits of the functions it inlines from another
module: after editing this file, delete ``jamjax/dem/__pycache__/*.nbi`` and ``*.nbc`` (the
constants' check of :mod:`jamjax.dem.kernel` catches a changed parameter order, not a changed law).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from jamjax._prefetch_numba import prefetch_read, prefetch_write
from jamjax.dem.params import NUMBERS

# indices into the parameter vector ``prm`` (:meth:`jamjax.dem.params.DEMParams.vector`, the order
# of :data:`jamjax.dem.params.NUMBERS`):
KN, KT, GN, GT, MU, ETA, DT, SKIN = (NUMBERS.index(k) for k in ("kn", "kt", "gn", "gt", "mu", "eta", "dt", "skin"))


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _law(dx, dy, rsq, radsum, meff, vr1, vr2, wsum, s1, s2, prm, frictional, update):
    """The contact law of one touching pair (``slot_forces``, LAMMPS gran/hooke/history):
    (fx, fy, tor3, fn_mag, fs1, fs2, s1, s2), the force on i, (n x F_t) / r, |f_n|, the capped
    tangential force and the new history. The pair's constants come computed as LAMMPS does:
    ``radsum = R_i + R_j``, ``meff = m_i m_j / (m_i + m_j)``, ``wsum = R_i w_i + R_j w_j``
    (:func:`pair_terms`)."""
    kn = prm[KN]
    kt = prm[KT]
    gn = prm[GN]
    gt = prm[GT]
    mu = prm[MU]
    dt = prm[DT]
    r = math.sqrt(rsq)
    rinv = 1.0 / r
    rsqinv = 1.0 / rsq
    vnnr = vr1 * dx + vr2 * dy
    damp = meff * gn * vnnr * rsqinv
    ccel = kn * (radsum - r) * rinv - damp
    fn_mag = abs(ccel * r)
    if not frictional:
        return dx * ccel, dy * ccel, 0.0, fn_mag, 0.0, 0.0, s1, s2
    vn1 = dx * vnnr * rsqinv
    vn2 = dy * vnnr * rsqinv
    vt1 = vr1 - vn1
    vt2 = vr2 - vn2
    wr3 = wsum * rinv
    vtr1 = vt1 + dy * wr3
    vtr2 = vt2 - dx * wr3
    # the conditionals below are selects (every branch computed, one kept: the same values as the
    # branches of slot_forces), so that the loop of :func:`law_block` is vectorised
    s1 = s1 + vtr1 * dt if update else s1
    s2 = s2 + vtr2 * dt if update else s2
    shrmag_pos = (s1 * s1 + s2 * s2) > 0
    rsht = (s1 * dx + s2 * dy) * rsqinv
    s1 = s1 - rsht * dx if update else s1
    s2 = s2 - rsht * dy if update else s2
    gtm = meff * gt
    fs1 = -(kt * s1 + gtm * vtr1)
    fs2 = -(kt * s2 + gtm * vtr2)
    fsq = fs1 * fs1 + fs2 * fs2
    fs = math.sqrt(fsq) if fsq > 0 else 0.0
    fn = mu * fn_mag
    slip = fs > fn  # the Coulomb cap: rescale the history (when there is one) and the force onto the cone
    ratio = fn / fs
    c1 = gtm * vtr1 / kt
    c2 = gtm * vtr2 / kt
    cap = slip and shrmag_pos
    s1 = ratio * (s1 + c1) - c1 if cap else s1
    s2 = ratio * (s2 + c2) - c2 if cap else s2
    fs1 = (fs1 * ratio if shrmag_pos else 0.0) if slip else fs1
    fs2 = (fs2 * ratio if shrmag_pos else 0.0) if slip else fs2
    tor3 = rinv * (dx * fs2 - dy * fs1)
    return dx * ccel + fs1, dy * ccel + fs2, tor3, fn_mag, fs1, fs2, s1, s2


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def pair_terms(radi, radj, mi, mj, wi, wj):
    """(radsum, meff, wsum) of a pair, the inputs of :func:`_law`."""
    return radi + radj, mi * mj / (mi + mj), radi * wi + radj * wj


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _branch(pos, i, j, side, tilt):
    """Minimum-image x_i - x_j in the tilted cell, from fractional positions."""
    dsx = pos[i, 0] - pos[j, 0]
    dsy = pos[i, 1] - pos[j, 1]
    dsx = dsx - np.rint(dsx)
    dsy = dsy - np.rint(dsy)
    return side * (dsx + tilt * dsy), side * dsy


# particles per block of :func:`block_forces` (its buffers hold at most BLOCK K pairs, 1 MiB at K = 8).
# Blocks of 128 kept the buffers in L1/L2, but each block costs some 0.45 us besides its pairs:
# 2048 gave the time step 1.07-1.08x at N = 2000 and 1.02-1.05x at N = 16384 (AMD Zen 3, the same bits)
BLOCK = 2048
# from this many particles on, a sample's time step prefetches its pairs' second ends (:func:`gather_block`;
# one sample split over threads, :mod:`jamjax.dem.kernel_split`, its reads only: :func:`gather_pairs`). The
# gather reads the second ends in the pair list's order, which the hardware prefetchers do not follow;
# once they come from memory rather than the L3 (32 MiB on the machine measured, AMD Zen 3), the gather
# waits on them. Measured against no prefetch: N = 262,144 and 1,048,576 0.80x the time, 65,536 0.96x,
# 16384 1.16x (with 32 pairs ahead); 131,072 itself was not measured; the split pass at 262,144 on
# 2 threads 0.90x (0.99x in a run beside another job)
FAR_MIN_N = 131072
# pairs ahead of the gather that its prefetches reach: 16, 32, 64, 128 gave 0.86, 0.93, 0.80, 0.87x
# the time at N = 262,144, their ranges overlapping
AHEAD = 64
DX, DY, VR1, VR2, WSUM = range(5)  # rows of the gathered ``pair`` buffer
FX, FY, TOR3 = range(3)  # rows of the results ``res``


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def work_buffers(kk, n):
    """The buffers of :func:`block_forces` for K = ``kk`` slots and N = ``n`` particles: (pair (5, C),
    res (3, C)), C = min(BLOCK, N) K, the most pairs a block can hold."""
    cap = min(BLOCK, n) * kk
    # rows 4 KiB apart share one L1 set: pad them by a cache line
    row = cap + 8 if (cap * 8) % 4096 == 0 else cap
    return np.empty((5, row)), np.empty((3, row))


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def pairs_of(partner, hist, radius, mass, frictional):
    """The occupied slots of one sample's (N, K) list as a flat pair list in slot order (CSR):
    (start (N + 1,), pi, pj (P,) uint32, radsum, meff (P,) the pairs' constants, h (2, P) their
    history, zeros when frictionless)."""
    n, kk = partner.shape
    start = np.empty(n + 1, np.int64)
    start[0] = 0
    for i in range(n):
        c = 0
        for k in range(kk):
            if partner[i, k] < n:
                c += 1
        start[i + 1] = start[i] + c
    total = start[n]
    pi = np.empty(total, np.uint32)
    pj = np.empty(total, np.uint32)
    radsum = np.empty(total)
    meff = np.empty(total)
    h = np.zeros((2, total))
    for i in range(n):
        q = start[i]
        for k in range(start[i + 1] - start[i]):  # occupied slots are the first of each row
            j = partner[i, k]
            pi[q + k] = i
            pj[q + k] = j
            radsum[q + k], meff[q + k], _ = pair_terms(radius[i], radius[j], mass[i], mass[j], 0.0, 0.0)
            if frictional:
                h[0, q + k] = hist[i, k, 0]
                h[1, q + k] = hist[i, k, 1]
    return start, pi, pj, radsum, meff, h


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def history_to_slots(pairs, hist, frictional):
    """Write the pair list's history back into the (N, K, 2) slots (the empty ones zero)."""
    if not frictional:
        return
    start, h = pairs[0], pairs[5]
    n, kk = hist.shape[0], hist.shape[1]
    for i in range(n):
        q = start[i]
        m = start[i + 1] - q
        for k in range(kk):
            hist[i, k, 0] = h[0, q + k] if k < m else 0.0
            hist[i, k, 1] = h[1, q + k] if k < m else 0.0


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _law_loop(p0, p1, pair, radsum, meff, h, res, prm, frictional, update):
    """The loop of :func:`law_block`."""
    for p_ in range(p0, p1):
        # numba turns a signed index into a negative-index check and an add (wraparound) per array
        # access; unsigned ones go straight to the address (here, in the gather and in the scatter:
        # the time step 1.34-1.38x faster on AMD Zen 3, the same bits)
        p = np.uint64(p_)
        q = np.uint64(p_ - p0)
        dx = pair[DX, q]
        dy = pair[DY, q]
        rsq = dx * dx + dy * dy
        rs = radsum[p]
        touch = rsq < rs * rs
        fx, fy, tor3, _, _, _, s1, s2 = _law(
            dx, dy, rsq, rs, meff[p], pair[VR1, q], pair[VR2, q], pair[WSUM, q], h[0, p], h[1, p], prm, frictional,
            update,
        )  # fmt: skip
        res[FX, q] = fx if touch else 0.0
        res[FY, q] = fy if touch else 0.0
        res[TOR3, q] = tor3 if touch else 0.0
        # the new history in place (it is read only here): 1.05x the time step against a results
        # row copied back by the scatter
        h[0, p] = s1 if touch else 0.0
        h[1, p] = s2 if touch else 0.0


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def law_block(p0, p1, pair, radsum, meff, h, res, prm, frictional, update):
    """:func:`_law` of the pairs p0 <= p < p1 (gathered rows of ``pair`` at q = p - p0; their
    constants and history at p): force and torque into ``res[:, q]``, the new history into
    ``h[:, p]``; a pair not touching gets zero force and history. No branch inside: LLVM vectorises this loop (4 pairs per AVX2
    instruction), each lane's operations those of the scalar law, bit for bit.

    The loop is compiled once per value of the flags (constants in each copy): with the flags as
    run-time values LLVM kept a test per iteration and turned the frictional-only load of
    ``pair[WSUM]`` into a masked load (the time step 1.07-1.10x faster without, AMD Zen 3)."""
    if frictional:
        if update:
            _law_loop(p0, p1, pair, radsum, meff, h, res, prm, True, True)
        else:
            _law_loop(p0, p1, pair, radsum, meff, h, res, prm, True, False)
    else:  # the frictionless law reads no history: update changes nothing
        _law_loop(p0, p1, pair, radsum, meff, h, res, prm, False, False)


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def prefetches(n):
    """Whether the time step of a sample of ``n`` particles prefetches (:data:`FAR_MIN_N`)."""
    return n >= FAR_MIN_N


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _gather_loop(p0, p1, pi, pj, pos, vel, omega, radius, side, tilt, frictional, pair, far, scatter, force, torque):
    """The loop of :func:`gather_block` and :func:`gather_pairs`; ``far``, ``scatter`` constants in each copy."""
    for p_ in range(p0, p1):
        p = np.uint64(p_)  # unsigned indices: numba adds no negative-index wraparound (see _law_loop)
        q = np.uint64(p_ - p0)
        if far:  # the second end AHEAD pairs on: what this gather (and the scatter) will want of it
            jf = pj[np.uint64(min(p_ + AHEAD, p1 - 1))]
            prefetch_read(pos, jf)
            prefetch_read(vel, jf)
            prefetch_read(radius, jf)
            if scatter:
                prefetch_write(force, jf)
            if frictional:
                prefetch_read(omega, jf)
                if scatter:
                    prefetch_write(torque, jf)
        i = pi[p]
        j = pj[p]
        dx, dy = _branch(pos, i, j, side, tilt)
        pair[DX, q] = dx
        pair[DY, q] = dy
        pair[VR1, q] = vel[i, 0] - vel[j, 0]
        pair[VR2, q] = vel[i, 1] - vel[j, 1]
        pair[WSUM, q] = radius[i] * omega[i] + radius[j] * omega[j] if frictional else 0.0


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def gather_block(p0, p1, pi, pj, pos, vel, omega, radius, side, tilt, frictional, pair, far, force, torque):
    """The inputs of :func:`law_block` for the pairs p0 <= p < p1 into ``pair[:, p - p0]``: the
    branch vector, the relative velocity and R_i w_i + R_j w_j (zero when frictionless).

    ``far`` (a sample of :data:`FAR_MIN_N` particles or more): prefetch the second end's position,
    velocity, radius and, for the scatter after the law, its force (frictional: its spin, and its
    torque for the scatter), ``AHEAD`` pairs before the gather reaches them, or the block's last
    pair. The arithmetic is the same either way (the same bits); ``force``, ``torque`` are only
    prefetched, never read or written here."""
    if far:
        _gather_loop(p0, p1, pi, pj, pos, vel, omega, radius, side, tilt, frictional, pair, True, True, force, torque)
    else:
        _gather_loop(p0, p1, pi, pj, pos, vel, omega, radius, side, tilt, frictional, pair, False, False, force, torque)


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def gather_pairs(p0, p1, pi, pj, pos, vel, omega, radius, side, tilt, frictional, pair, far):
    """:func:`gather_block` for a pass that does not scatter (:mod:`jamjax.dem.kernel_split`'s
    pair pass, whose forces go to a per-pair table): with ``far`` it prefetches only what it reads
    of the second ends. The same bits either way."""
    if far:
        _gather_loop(p0, p1, pi, pj, pos, vel, omega, radius, side, tilt, frictional, pair, True, False, pos, omega)
    else:
        _gather_loop(p0, p1, pi, pj, pos, vel, omega, radius, side, tilt, frictional, pair, False, False, pos, omega)


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def block_forces(i0, i1, pairs, pos, vel, omega, radius, side, tilt, prm, frictional, update, force, torque, work):
    """Add the contact forces and torques of the pairs of particles i0 <= i < i1 (partners j > i,
    the pair list ``pairs`` of :func:`pairs_of`) to ``force`` and ``torque``; write their new
    history (zero where not touching). The gather prefetches (:func:`gather_block`) in samples of
    :data:`FAR_MIN_N` particles or more.

    Three loops without a data-dependent branch: gather each pair's branch vector and relative
    velocities (:func:`gather_block`), :func:`law_block` on them (vectorised), scatter the forces
    and torques to both particles.
    Blocks are taken in ascending order, so when a block is done the force and torque of each of
    its particles are complete: every contribution to particle i comes from pairs (i, j) and
    (i', i) with i' < i."""
    start, pi, pj, radsum, meff, h = pairs
    pair, res = work
    p0 = start[i0]
    p1 = start[i1]
    far = prefetches(pos.shape[0])
    gather_block(p0, p1, pi, pj, pos, vel, omega, radius, side, tilt, frictional, pair, far, force, torque)
    law_block(p0, p1, pair, radsum, meff, h, res, prm, frictional, update)
    for p_ in range(p0, p1):
        p = np.uint64(p_)
        q = np.uint64(p_ - p0)
        i = pi[p]
        j = pj[p]
        fx = res[FX, q]
        fy = res[FY, q]
        force[i, 0] += fx
        force[i, 1] += fy
        force[j, 0] -= fx
        force[j, 1] -= fy
        if frictional:
            tor3 = res[TOR3, q]
            torque[i] += -(radius[i] * tor3)
            torque[j] += -(radius[j] * tor3)
