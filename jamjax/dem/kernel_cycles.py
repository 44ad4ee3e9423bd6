"""Finite-rate shear cycles of the numba DEM engine in one kernel call, the same bits as the host loop.

A finite-rate cycle is an affine step, the run-setup forces and a few time steps
(:func:`jamjax.dem.kernel_host.shear`). At high rates the cycles are short (1-30 steps), and a
host loop that calls the setup and time-step kernels once per cycle rebuilds the flat pair list
and writes the history back to its slots twice per cycle, besides NumPy's affine step: about
1.5 force passes' worth per cycle at N = 16384. :func:`run_cycles` runs all the cycles of a
call per sample on one thread, the pair list carried from cycle to cycle (rebuilt only when the
list is), the affine step in the arithmetic of ``kernel_host._affine`` (NumPy's ``rint`` and
``mod``), the setup forces of :func:`jamjax.dem.kernel._forces` and the time steps of
:func:`jamjax.dem.kernel_step.sample_steps`. This module imports numba.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from jamjax.dem.kernel import NONFINITE, _finite, _list_holds, _pair_forces, _sample_rebuild, skin_lim
from jamjax.dem.kernel_law import DT, SKIN, history_to_slots, pairs_of, work_buffers
from jamjax.dem.kernel_step import _kick_factors, _rebuild_sample, sample_steps


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _mod1(v):
    """``np.mod(v, 1.0)`` (NumPy's remainder: fmod, moved into [0, 1) by + 1 when negative, a zero
    made +0)."""
    if 0.0 < v < 1.0:
        return v
    r = np.fmod(v, 1.0)
    if r != 0.0:
        if r < 0.0:
            r = r + 1.0
    else:
        r = 0.0
    return r


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _affine_sample(b, pos, tilt, strain, built, dg):
    """``kernel_host._affine`` for sample b: tilt and strain += dg at fixed s, remapped past 1/2
    (``built[b]`` NaN after a remap)."""
    t = tilt[b] + dg
    shift = np.rint(t)
    tilt[b] = t - shift
    for i in range(pos.shape[1]):
        pos[b, i, 0] = _mod1(pos[b, i, 0] + shift * pos[b, i, 1])
    strain[b] = strain[b] + dg
    if shift != 0.0:
        built[b] = np.nan


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def cycle_open(
    b, dg, pairs, rmax, pos, ref, partner, hist, side, tilt, strain, radius, mass, prm, grid, meta, status, frictional,
    built,
):  # fmt: skip
    """A cycle's start for sample b: the affine step ``dg``, then a rebuild unless the list still
    holds every touching pair (:func:`jamjax.dem.kernel.skin_lim`). Returns (stopped: the rebuild
    overflowed or lost a contact, rebuilt, the pair list)."""
    _affine_sample(b, pos, tilt, strain, built, dg)
    if _list_holds(pos[b], ref[b], side[b], tilt[b], skin_lim(prm[SKIN], tilt[b], built[b], rmax)):
        return False, False, pairs
    stopped, pairs = _rebuild_sample(
        b, pairs, pos, ref, partner, hist, side, tilt, radius, mass, prm, grid, meta, status, frictional, built
    )  # fmt: skip
    return stopped, True, pairs


@nb.njit(cache=True, fastmath=False, error_model="numpy", parallel=True)
def run_cycles(
    n_cycles, dg, n_steps, frictional, pos, vel, omega, force, torque, ref, partner, hist, side, tilt, strain, radius,
    mass, prm, grid, meta, status, done, built,
):  # fmt: skip
    """``n_cycles`` x {affine step ``dg``, setup forces, ``n_steps`` time steps} of every sample of
    a batch, in place, one sample per thread; then a list built at another tilt is rebuilt
    (``kernel.rebuild_sheared``).

    Arrays as in :func:`jamjax.dem.kernel_step.run_steps`, and strain (B,). Each setup keeps the
    list while it holds every touching pair (:func:`jamjax.dem.kernel.skin_lim`): the input list
    is trusted to pass the plain skin test in its cell, as ``run`` trusts it. A sample stops at a
    rebuild that overflows or loses a contact, mid-cycle (the driver redoes the call from its input
    unless that sample is also not finite, then it is a failed sample); the others go on to the end."""
    dt = prm[DT]
    rmax = np.max(radius)
    for b in nb.prange(pos.shape[0]):
        work = work_buffers(partner.shape[2], partner.shape[1])
        kick = _kick_factors(radius, mass, dt)
        pairs = pairs_of(partner[b], hist[b], radius, mass, frictional)
        stopped = False
        for _ in range(n_cycles):
            stopped, _, pairs = cycle_open(
                b, dg, pairs, rmax, pos, ref, partner, hist, side, tilt, strain, radius, mass, prm, grid, meta, status,
                frictional, built,
            )  # fmt: skip
            if stopped:
                break
            _pair_forces(
                pairs, work, pos[b], vel[b], omega[b], radius, side[b], tilt[b], prm, frictional, False, force[b],
                torque[b],
            )  # fmt: skip
            if not _finite(pos[b], vel[b], omega[b], force[b], frictional):
                status[b] |= NONFINITE
            stopped, pairs = sample_steps(
                b, n_steps, pairs, work, kick, rmax, frictional, pos, vel, omega, force, torque, ref, partner, hist,
                side, tilt, radius, mass, prm, grid, meta, status, done, built,
            )  # fmt: skip
            if stopped:
                break
            if not _finite(pos[b], vel[b], omega[b], force[b], frictional):
                status[b] |= NONFINITE
        if stopped:
            continue
        history_to_slots(pairs, hist[b], frictional)
        if built[b] != tilt[b]:
            built[b] = tilt[b]
            _sample_rebuild(b, pos, ref, partner, hist, side, tilt, radius, prm, grid, meta, status, frictional)
