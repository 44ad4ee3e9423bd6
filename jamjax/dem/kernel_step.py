"""The numba DEM time step: one pass over the particles per step, forces and integration fused.

:func:`run_steps` is the time loop of the numba engine (:mod:`jamjax.dem.kernel_host`): per step,
in the order of :func:`jamjax.dem.integrate.step`, the opening half kick and drift with the skin
test, a rebuild when it fails (:func:`jamjax.dem.kernel._sample_rebuild`), the forces of
:func:`jamjax.dem.kernel_law.block_forces` with the history increment, drag and the closing half
kick. The opening kick and drift of a step run in the closing pass of the step before
(:func:`_step_pass`); the arithmetic is that of the separate passes, so the results are the same
bits. This module imports numba.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from jamjax._cells_numba import rint_small as _rint_small
from jamjax.dem.kernel import (
    NONFINITE,
    _drift_tested,
    _finite,
    _frac_step,
    _image_d2,
    _kick_factors_one,
    _kick_one,
    _sample_rebuild,
    _skin_fold,
    _wrap,
    _wrap_near,
    skin_lim,
)
from jamjax.dem.kernel_law import BLOCK, DT, ETA, SKIN, block_forces, history_to_slots, pairs_of, work_buffers


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def _open(pos, vel, omega, force, torque, ref, radius, mass, side, tilt, dt, lim, frictional):
    """The opening half kick and the drift of a time step, one pass; the force and torque sums
    are zeroed behind it for the coming force pass. Returns :func:`_drift_and_test`'s answer
    (``lim``: :func:`jamjax.dem.kernel.skin_lim`)."""
    big = False
    nan = False
    for i in range(pos.shape[0]):
        _kick_one(vel, omega, force, torque, radius, mass, i, dt, frictional)
        force[i, 0] = 0.0
        force[i, 1] = 0.0
        if frictional:
            torque[i] = 0.0
        big, nan = _drift_tested(pos, vel, ref, i, side, tilt, dt, lim, big, nan)
    return big and not nan


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def _kick_factors(radius, mass, dt):
    """(2, N): the half kick's factors of :func:`jamjax.dem.kernel._kick_factors_one` (those of
    ``_kick_one``), once per call instead of twice per particle and step (3-7 % of the step on
    AMD Zen 3)."""
    out = np.empty((2, radius.shape[0]))
    for i in range(radius.shape[0]):
        out[0, i], out[1, i] = _kick_factors_one(radius, mass, i, dt)
    return out


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _close_block(i0, i1, flat, omega, torque, kick, eta, dt, lim, side, tilt, frictional, big, nan):
    """Particles i0 <= i < i1, their forces complete: drag, the closing half kick, the next step's
    opening half kick and drift with the skin test folded into (big, nan); force and torque zeroed.

    The arithmetic of ``_kick`` and :func:`jamjax.dem.kernel._drift_tested` in a loop LLVM
    vectorises: ``flat`` = (pos, vel, force, ref) as (2N,) views (with (N, 2) arrays LLVM cannot
    tell iterations apart), the wrap of a coordinate in [-1, 2) and the minimum image as plain
    arithmetic (:func:`jamjax.dem.kernel._wrap_near`, :func:`jamjax._cells_numba.rint_small`), the skin test as counts.
    A particle whose coordinate lands outside [-1, 2) (or is not finite) keeps it unwrapped and is
    wrapped and tested after the loop with ``_wrap``'s fmod. The same bits as the scalar passes;
    the whole step 1.02-1.04x faster (AMD Zen 3, N = 2000 and 16384)."""
    pos, vel, force, ref = flat
    k0 = kick[0]
    k1 = kick[1]
    nbig = 0
    nnan = 0
    nfar = 0
    for i_ in range(i0, i1):
        i = np.uint64(i_)
        ix = np.uint64(2 * i_)
        iy = ix + np.uint64(1)
        fx = force[ix] - eta * vel[ix]
        fy = force[iy] - eta * vel[iy]
        c = k0[i]
        vx = (vel[ix] + c * fx) + c * fx
        vy = (vel[iy] + c * fy) + c * fy
        vel[ix] = vx
        vel[iy] = vy
        force[ix] = 0.0
        force[iy] = 0.0
        if frictional:
            tq = torque[i]
            cw = k1[i]
            omega[i] = (omega[i] + cw * tq) + cw * tq
            torque[i] = 0.0
        dsx, dsy = _frac_step(vx, vy, side, tilt, dt)
        x = pos[ix] + dsx
        y = pos[iy] + dsy
        sx, farx = _wrap_near(x)
        sy, fary = _wrap_near(y)
        far = farx | fary
        pos[ix] = x if far else sx
        pos[iy] = y if far else sy
        ex = sx - ref[ix]
        ey = sy - ref[iy]
        d2 = _image_d2(ex - _rint_small(ex), ey - _rint_small(ey), side, tilt)
        over = d2 > lim
        nbig += over & (not far)
        nnan += (not over) & (not (d2 <= lim)) & (not far)
        nfar += far
    big = big or nbig > 0
    nan = nan or nnan > 0
    if nfar > 0:
        for i_ in range(i0, i1):
            ix = np.uint64(2 * i_)
            iy = ix + np.uint64(1)
            x = pos[ix]
            y = pos[iy]
            if not (-1.0 <= x < 2.0 and -1.0 <= y < 2.0):
                sx = _wrap(x)
                sy = _wrap(y)
                pos[ix] = sx
                pos[iy] = sy
                ex = sx - ref[ix]
                ey = sy - ref[iy]
                big, nan = _skin_fold(_image_d2(ex - np.rint(ex), ey - np.rint(ey), side, tilt), lim, big, nan)
    return big, nan


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _close_last(i0, i1, vel, omega, force, torque, kick, eta, frictional):
    """Particles i0 <= i < i1 at the last step of a call: drag (kept in ``force``) and the closing
    half kick only."""
    for i_ in range(i0, i1):
        i = np.uint64(i_)  # no wraparound per access (kernel_law._law_loop)
        fx = force[i, 0] - eta * vel[i, 0]
        fy = force[i, 1] - eta * vel[i, 1]
        c = kick[0, i]
        force[i, 0] = fx
        force[i, 1] = fy
        vel[i, 0] = vel[i, 0] + c * fx
        vel[i, 1] = vel[i, 1] + c * fy
        if frictional:
            omega[i] = omega[i] + kick[1, i] * torque[i]


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def _step_pass(
    pos, vel, omega, pairs, radius, side, tilt, prm, frictional, force, torque, ref, last, work, kick, lim,
):  # fmt: skip
    """The force pass of a time step fused with its integration (``force``, ``torque`` zeroed).

    When :func:`block_forces` is done with a block, the forces and torques of its particles are
    complete and no later block reads their positions or velocities (partners are j > i): their
    drag, closing half kick and, unless ``last``, the next step's opening half kick and drift run
    right there, in the arithmetic of the separate passes :func:`jamjax.dem.kernel._forces`,
    ``_kick`` and ``_drift_and_test`` (the same bits; ``kick``: :func:`_kick_factors`; ``lim``:
    :func:`jamjax.dem.kernel.skin_lim`). Returns whether the next step needs a rebuild (False when
    ``last``)."""
    eta = prm[ETA]
    dt = prm[DT]
    big = False
    nan = False
    n = pos.shape[0]
    flat = (pos.reshape(2 * n), vel.reshape(2 * n), force.reshape(2 * n), ref.reshape(2 * n))
    for i0 in range(0, n, BLOCK):
        i1 = min(i0 + BLOCK, n)
        block_forces(i0, i1, pairs, pos, vel, omega, radius, side, tilt, prm, frictional, True, force, torque, work)
        if not last:
            big, nan = _close_block(i0, i1, flat, omega, torque, kick, eta, dt, lim, side, tilt, frictional, big, nan)
            continue
        _close_last(i0, i1, vel, omega, force, torque, kick, eta, frictional)
    return big and not nan


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _open_sample(b, pos, vel, omega, force, torque, ref, radius, mass, side, tilt, prm, frictional, lim):
    """:func:`_open` of sample b of the batch arrays; returns whether it needs a rebuild."""
    return _open(
        pos[b], vel[b], omega[b], force[b], torque[b], ref[b], radius, mass, side[b], tilt[b], prm[DT], lim,
        frictional,
    )  # fmt: skip


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _rebuild_sample(
    b, pairs, pos, ref, partner, hist, side, tilt, radius, mass, prm, grid, meta, status, frictional, built
):  # fmt: skip
    """A rebuild of sample b between steps: the pair list's history back to its slots, the rebuild
    (``built[b]`` set to the tilt), the new pair list. Returns (stopped: the rebuild overflowed or
    lost a contact, the pair list)."""
    history_to_slots(pairs, hist[b], frictional)
    built[b] = tilt[b]
    if _sample_rebuild(b, pos, ref, partner, hist, side, tilt, radius, prm, grid, meta, status, frictional):
        return True, pairs
    return False, pairs_of(partner[b], hist[b], radius, mass, frictional)


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _finish_sample(b, stopped, pairs, pos, vel, omega, force, hist, frictional, status):
    """The end of sample b's call: its history back to the slots and the finiteness check (unless
    a rebuild stopped it: the driver redoes the call)."""
    if not stopped:
        history_to_slots(pairs, hist[b], frictional)
    if not stopped and not _finite(pos[b], vel[b], omega[b], force[b], frictional):
        status[b] |= NONFINITE


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def sample_steps(
    b, n_steps, pairs, work, kick, rmax, frictional, pos, vel, omega, force, torque, ref, partner, hist, side, tilt,
    radius, mass, prm, grid, meta, status, done, built,
):  # fmt: skip
    """``n_steps`` time steps of sample b of the batch arrays from its pair list ``pairs`` (forces of
    the step before in ``force``, ``torque``); ``rmax``: the largest radius. Returns (stopped: a
    rebuild overflowed or lost a contact, the pair list, history in it)."""
    stopped = False
    lim = skin_lim(prm[SKIN], tilt[b], built[b], rmax)
    rebuild = n_steps > 0 and _open_sample(
        b, pos, vel, omega, force, torque, ref, radius, mass, side, tilt, prm, frictional, lim
    )
    for s in range(n_steps):
        if rebuild:
            stopped, pairs = _rebuild_sample(
                b, pairs, pos, ref, partner, hist, side, tilt, radius, mass, prm, grid, meta, status, frictional, built
            )  # fmt: skip
            if stopped:
                break
            lim = skin_lim(prm[SKIN], tilt[b], built[b], rmax)
        rebuild = _step_pass(
            pos[b], vel[b], omega[b], pairs, radius, side[b], tilt[b], prm, frictional, force[b], torque[b], ref[b],
            s == n_steps - 1, work, kick, lim,
        )  # fmt: skip
        done[b] += 1
    return stopped, pairs


@nb.njit(cache=True, fastmath=False, error_model="numpy", parallel=True)
def run_steps(
    n_steps, frictional, pos, vel, omega, force, torque, ref, partner, hist, side, tilt, radius, mass, prm, grid, meta,
    status, done, built,
):  # fmt: skip
    """``n_steps`` time steps of every sample of a batch, in place.

    Arrays: pos, vel, ref, force (B, N, 2); omega, torque (B, N) (frictionless: any (B, 1));
    partner (B, N, K) int32; hist (B, N, K, 2) (frictionless: any (B, 1, 1, 2)); side, tilt (B,);
    radius, mass (N,); prm = DEMParams.vector() (kn, kt, gn, gt, mu, eta, dt, skin); grid (2,) = nx, ny (0: all
    pairs); meta (B, 5) int64 = max_candidates, max_cell, overflow, lost, builds (updated at
    each rebuild); status (B,) int32 (bits or-ed in); done (B,) int64: steps completed; built (B,)
    float64: the tilt at which each list was built (the skin test of :func:`jamjax.dem.kernel.skin_lim`
    counts the shear since then; NaN rebuilds at the first step), set at a rebuild. A sample
    stops at a rebuild that overflows or loses a contact (done < n_steps; its arrays are then
    mid-step: the driver redoes the call from its input). One pass over the particles per step
    (:func:`_step_pass`)."""
    nb_ = pos.shape[0]
    dt = prm[DT]
    rmax = np.max(radius)
    for b in nb.prange(nb_):
        work = work_buffers(partner.shape[2], partner.shape[1])
        kick = _kick_factors(radius, mass, dt)
        pairs = pairs_of(partner[b], hist[b], radius, mass, frictional)
        stopped, pairs = sample_steps(
            b, n_steps, pairs, work, kick, rmax, frictional, pos, vel, omega, force, torque, ref, partner, hist, side,
            tilt, radius, mass, prm, grid, meta, status, done, built,
        )  # fmt: skip
        _finish_sample(b, stopped, pairs, pos, vel, omega, force, hist, frictional, status)
