"""The DEM time loop as hand-written numba kernels (CPU), an engine beside the pure-JAX path.

The pure functions of :mod:`jamjax.dem.integrate` stay the reference (and the only path for
gradients, :mod:`jamjax.dem.rollout`); this module does the same arithmetic pair by pair in
compiled loops, so that each pair's force law is evaluated once per step (XLA:CPU evaluates it
about three times, docs/performance.md). Everything here works on NumPy arrays of a batch
(leading B) and runs the samples in parallel with ``numba.prange`` (one sample per thread;
threads: numba's default, the number of cores, overridable with ``NUMBA_NUM_THREADS`` or the
simulator's ``threads``).

What each kernel does, in the order of :func:`jamjax.dem.integrate.step`:

* time step: half kick of v and w, drift with the tilted-cell wrap, the skin test (a particle
  moved more than skin/2 since the reference positions), a rebuild when it fails, the forces
  of :func:`jamjax.dem.forces.slot_forces` on the occupied slots (history increment,
  projection, Coulomb cap, same operations in the same order), viscous drag, half kick;
* rebuild: the candidate list of :func:`jamjax.dem.contacts.build` (pairs j > i within
  R_i + R_j + skin from a 3 x 3 cell stencil or all pairs, partners sorted ascending, history
  carried by partner index, ``overflow`` when a particle has more than K candidates, ``lost``
  when a touching pair still within reach finds no slot);
* setup: rebuild, then the forces without the history increment (LAMMPS run setup).

Differences from the pure path, none of which changes a result beyond round-off: the force
sums run in a different order; each sample rebuilds when it needs to (the batched JAX chunk
rebuilds the whole batch when any sample needs it; a rebuild changes no result bit because the
slots are sorted); the grid cells have no capacity (``max_cell`` is recorded, never an
overflow); no flat pair list of fixed length P is used. A sample whose rebuild overflows (or
loses a contact) stops there with the status bit set: the driver grows the capacities and redoes
the chunk, as for the JAX path.

The host side (a batch of DEMState <-> these kernels' NumPy arrays, the batched calls) is
:mod:`jamjax.dem.kernel_host`. This module imports numba; import it only when the numba engine is
asked for.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from jamjax._cells_numba import above, bin_cells, within
from jamjax.dem.params import NUMBERS
from jamjax.dem.state import Status

# Generated from their one definition (module-level ints: numba compiles them in as constants).
# The status bits of :class:`jamjax.dem.state.Status`:
OVERFLOW = int(Status.OVERFLOW)
LOST_CONTACT = int(Status.LOST_CONTACT)
NONFINITE = int(Status.NONFINITE)
# indices into the parameter vector ``prm`` (:meth:`jamjax.dem.params.DEMParams.vector`, the order
# of :data:`jamjax.dem.params.NUMBERS`):
KN, KT, GN, GT, MU, ETA, DT, SKIN = (NUMBERS.index(k) for k in ("kn", "kt", "gn", "gt", "mu", "eta", "dt", "skin"))


@nb.njit(cache=True)
def compiled_constants():
    """The constants as the compiled kernels hold them: (KN, ..., SKIN), (OVERFLOW, LOST_CONTACT,
    NONFINITE). numba's on-disk cache keeps the values of compile time; :class:`Model` compares."""
    return (KN, KT, GN, GT, MU, ETA, DT, SKIN), (OVERFLOW, LOST_CONTACT, NONFINITE)


def _check_compiled_constants() -> None:
    held = compiled_constants()
    want = ((KN, KT, GN, GT, MU, ETA, DT, SKIN), (OVERFLOW, LOST_CONTACT, NONFINITE))
    if held != want:
        raise RuntimeError(
            f"numba's cache of jamjax/dem/kernel.py holds the constants {held}, the source {want} (the parameter "
            f"order or the status bits changed without kernel.py): delete jamjax/dem/__pycache__/kernel.*.nbi/.nbc"
        )


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def _rebuild(pos, side, tilt, radius, skin, nx, ny, partner, hist, frictional):
    """Rebuild one sample's list in place (partner (N, K), hist (N, K, 2)).

    Returns (max_candidates, max_cell, overflow, lost)."""
    n, kk = partner.shape
    old_partner = partner.copy()
    old_hist = hist.copy() if frictional else hist
    buf = np.empty(n, np.int32)
    cid, start, order, max_cell = bin_cells(pos, nx, ny)
    max_cand = 0
    for i in range(n):
        m = above(pos, i, side, tilt, radius, skin, nx, ny, cid, start, order, buf)
        if m > max_cand:
            max_cand = m
        for k in range(kk):
            partner[i, k] = buf[k] if k < m else n
    lost = False
    if frictional:
        for i in range(n):
            for k in range(kk):
                j = partner[i, k]
                h0 = 0.0
                h1 = 0.0
                if j < n:
                    for o in range(kk):
                        if old_partner[i, o] == j:
                            h0 = old_hist[i, o, 0]
                            h1 = old_hist[i, o, 1]
                            break
                hist[i, k, 0] = h0
                hist[i, k, 1] = h1
            # a touching pair still within reach must have found its slot
            for o in range(kk):
                j = old_partner[i, o]
                if j < n and (old_hist[i, o, 0] != 0.0 or old_hist[i, o, 1] != 0.0):
                    if within(pos, i, j, side, tilt, radius, skin):
                        found = False
                        for k in range(kk):
                            if partner[i, k] == j:
                                found = True
                                break
                        if not found:
                            lost = True
    return max_cand, max_cell, max_cand > kk, lost


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _law(dx, dy, rsq, radi, radj, mi, mj, vr1, vr2, wi, wj, s1, s2, prm, frictional, update):
    """The contact law of one touching slot (``slot_forces``, LAMMPS gran/hooke/history):
    (fx, fy, tor3, fn_mag, fs1, fs2, s1, s2), the force on i, (n x F_t) / r, |f_n|, the capped
    tangential force and the new history."""
    kn = prm[KN]
    kt = prm[KT]
    gn = prm[GN]
    gt = prm[GT]
    mu = prm[MU]
    dt = prm[DT]
    radsum = radi + radj
    r = math.sqrt(rsq)
    rinv = 1.0 / r
    rsqinv = 1.0 / rsq
    meff = mi * mj / (mi + mj)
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
    wr3 = (radi * wi + radj * wj) * rinv
    vtr1 = vt1 + dy * wr3
    vtr2 = vt2 - dx * wr3
    if update:
        s1 = s1 + vtr1 * dt
        s2 = s2 + vtr2 * dt
    shrmag_pos = (s1 * s1 + s2 * s2) > 0
    if update:
        rsht = (s1 * dx + s2 * dy) * rsqinv
        s1 = s1 - rsht * dx
        s2 = s2 - rsht * dy
    gtm = meff * gt
    fs1 = -(kt * s1 + gtm * vtr1)
    fs2 = -(kt * s2 + gtm * vtr2)
    fsq = fs1 * fs1 + fs2 * fs2
    fs = math.sqrt(fsq) if fsq > 0 else 0.0
    fn = mu * fn_mag
    if fs > fn:
        if shrmag_pos:
            ratio = fn / fs
            c1 = gtm * vtr1 / kt
            c2 = gtm * vtr2 / kt
            s1 = ratio * (s1 + c1) - c1
            s2 = ratio * (s2 + c2) - c2
            fs1 = fs1 * ratio
            fs2 = fs2 * ratio
        else:
            fs1 = 0.0
            fs2 = 0.0
    tor3 = rinv * (dx * fs2 - dy * fs1)
    return dx * ccel + fs1, dy * ccel + fs2, tor3, fn_mag, fs1, fs2, s1, s2


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _branch(pos, i, j, side, tilt):
    """Minimum-image x_i - x_j in the tilted cell, from fractional positions."""
    dsx = pos[i, 0] - pos[j, 0]
    dsy = pos[i, 1] - pos[j, 1]
    dsx = dsx - np.rint(dsx)
    dsy = dsy - np.rint(dsy)
    return side * (dsx + tilt * dsy), side * dsy


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def _forces(pos, vel, omega, partner, hist, radius, mass, side, tilt, prm, frictional, update, force, torque):
    """Forces (contacts + drag) and torques of one sample into ``force``, ``torque``; the new
    history into ``hist`` (zero where not touching). The arithmetic of ``slot_forces``."""
    eta = prm[ETA]
    n, kk = partner.shape
    for i in range(n):
        force[i, 0] = 0.0
        force[i, 1] = 0.0
        if frictional:
            torque[i] = 0.0
    for i in range(n):
        fxi = 0.0
        fyi = 0.0
        ti = 0.0
        radi = radius[i]
        mi = mass[i]
        wi = omega[i] if frictional else 0.0
        for k in range(kk):
            j = partner[i, k]
            if j >= n:  # slots are sorted: the rest are empty
                break
            dx, dy = _branch(pos, i, j, side, tilt)
            radj = radius[j]
            radsum = radi + radj
            rsq = dx * dx + dy * dy
            if not (rsq < radsum * radsum):
                if frictional:
                    hist[i, k, 0] = 0.0
                    hist[i, k, 1] = 0.0
                continue
            wj = omega[j] if frictional else 0.0
            h1 = hist[i, k, 0] if frictional else 0.0
            h2 = hist[i, k, 1] if frictional else 0.0
            fx, fy, tor3, _, _, _, s1, s2 = _law(
                dx, dy, rsq, radi, radj, mi, mass[j], vel[i, 0] - vel[j, 0], vel[i, 1] - vel[j, 1], wi, wj,
                h1, h2, prm, frictional, update,
            )  # fmt: skip
            if frictional:
                hist[i, k, 0] = s1
                hist[i, k, 1] = s2
                ti += -(radi * tor3)
                torque[j] += -(radj * tor3)
            fxi += fx
            fyi += fy
            force[j, 0] -= fx
            force[j, 1] -= fy
        force[i, 0] += fxi
        force[i, 1] += fyi
        if frictional:
            torque[i] += ti
    for i in range(n):
        force[i, 0] = force[i, 0] - eta * vel[i, 0]
        force[i, 1] = force[i, 1] - eta * vel[i, 1]


@nb.njit(cache=True, fastmath=False, error_model="numpy", parallel=True)
def slot_table(frictional, pos, vel, omega, partner, hist, side, tilt, radius, mass, prm, out, touch):
    """Per-slot setup forces of a batch (no history increment; :func:`jamjax.dem.driver._slot_table`):
    ``out`` (B, N, K, 6) = fx, fy, |f_n|, |f_t|, dx, dy; ``touch`` (B, N, K) bool."""
    n, kk = partner.shape[1], partner.shape[2]
    for b in nb.prange(pos.shape[0]):
        for i in range(n):
            wi = omega[b, i] if frictional else 0.0
            for k in range(kk):
                j = partner[b, i, k]
                touch[b, i, k] = False
                for c in range(6):
                    out[b, i, k, c] = 0.0
                if j >= n:
                    continue
                dx, dy = _branch(pos[b], i, j, side[b], tilt[b])
                out[b, i, k, 4] = dx
                out[b, i, k, 5] = dy
                radsum = radius[i] + radius[j]
                rsq = dx * dx + dy * dy
                if not (rsq < radsum * radsum):
                    continue
                wj = omega[b, j] if frictional else 0.0
                h1 = hist[b, i, k, 0] if frictional else 0.0
                h2 = hist[b, i, k, 1] if frictional else 0.0
                fx, fy, _, fn_mag, fs1, fs2, _, _ = _law(
                    dx, dy, rsq, radius[i], radius[j], mass[i], mass[j], vel[b, i, 0] - vel[b, j, 0],
                    vel[b, i, 1] - vel[b, j, 1], wi, wj, h1, h2, prm, frictional, False,
                )  # fmt: skip
                touch[b, i, k] = True
                fsq = fs1 * fs1 + fs2 * fs2
                out[b, i, k, 0] = fx
                out[b, i, k, 1] = fy
                out[b, i, k, 2] = fn_mag
                out[b, i, k, 3] = math.sqrt(fsq) if fsq > 0 else 0.0


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def _kick(vel, omega, force, torque, radius, mass, dt, frictional):
    n = vel.shape[0]
    h = 0.5 * dt
    for i in range(n):
        c = h / mass[i]
        vel[i, 0] = vel[i, 0] + c * force[i, 0]
        vel[i, 1] = vel[i, 1] + c * force[i, 1]
        if frictional:
            omega[i] = omega[i] + (dt / (radius[i] * radius[i] * mass[i])) * torque[i]


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def _wrap(x):
    r = np.fmod(x, 1.0)  # jnp.mod: the sign of the divisor
    if r < 0.0:
        r = r + 1.0
    if r >= 1.0:  # a value that rounds up to 1 becomes 0 (cell.displace)
        r = 0.0
    return r


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def _drift_and_test(pos, vel, ref, side, tilt, dt, skin):
    """Drift (cell.displace of dt v) and the skin test; True when a rebuild is needed (a
    non-finite displacement never asks for one, as jnp.max of a NaN in the pure path)."""
    n = pos.shape[0]
    lim = (0.5 * skin) * (0.5 * skin)
    big = False
    nan = False
    for i in range(n):
        dsy = (dt * vel[i, 1]) / side
        dsx = (dt * vel[i, 0]) / side - tilt * dsy
        sx = _wrap(pos[i, 0] + dsx)
        sy = _wrap(pos[i, 1] + dsy)
        pos[i, 0] = sx
        pos[i, 1] = sy
        ex = sx - ref[i, 0]
        ey = sy - ref[i, 1]
        ex = ex - np.rint(ex)
        ey = ey - np.rint(ey)
        dx = side * (ex + tilt * ey)
        dy = side * ey
        d2 = dx * dx + dy * dy
        if d2 > lim:
            big = True
        elif not (d2 <= lim):
            nan = True
    return big and not nan


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def _finite(pos, vel, omega, force, frictional):
    for i in range(pos.shape[0]):
        for c in range(2):
            if not (math.isfinite(pos[i, c]) and math.isfinite(vel[i, c]) and math.isfinite(force[i, c])):
                return False
        if frictional and not math.isfinite(omega[i]):
            return False
    return True


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def _sample_rebuild(b, pos, ref, partner, hist, side, tilt, radius, prm, grid, meta, status, frictional):
    mc, mcell, over, lost = _rebuild(
        pos[b], side[b], tilt[b], radius, prm[SKIN], grid[0], grid[1], partner[b], hist[b], frictional
    )
    ref[b, :, :] = pos[b]
    meta[b, 0] = mc
    meta[b, 1] = mcell
    meta[b, 2] = 1 if over else 0
    meta[b, 3] = 1 if lost else 0
    meta[b, 4] += 1
    if over:
        status[b] |= OVERFLOW
    if lost:
        status[b] |= LOST_CONTACT
    return over or lost


@nb.njit(cache=True, fastmath=False, error_model="numpy", parallel=True)
def run_steps(
    n_steps, frictional, pos, vel, omega, force, torque, ref, partner, hist, side, tilt, radius, mass, prm, grid, meta,
    status, done,
):  # fmt: skip
    """``n_steps`` time steps of every sample of a batch, in place.

    Arrays: pos, vel, ref, force (B, N, 2); omega, torque (B, N) (frictionless: any (B, 1));
    partner (B, N, K) int32; hist (B, N, K, 2) (frictionless: any (B, 1, 1, 2)); side, tilt (B,);
    radius, mass (N,); prm = DEMParams.vector() (kn, kt, gn, gt, mu, eta, dt, skin); grid (2,) = nx, ny (0: all
    pairs); meta (B, 5) int64 = max_candidates, max_cell, overflow, lost, builds (updated at
    each rebuild); status (B,) int32 (bits or-ed in); done (B,) int64: steps completed. A sample
    stops at a rebuild that overflows or loses a contact (done < n_steps)."""
    nb_ = pos.shape[0]
    dt = prm[DT]
    for b in nb.prange(nb_):
        stopped = False
        for s in range(n_steps):
            _kick(vel[b], omega[b], force[b], torque[b], radius, mass, dt, frictional)
            if _drift_and_test(pos[b], vel[b], ref[b], side[b], tilt[b], dt, prm[SKIN]):
                if _sample_rebuild(b, pos, ref, partner, hist, side, tilt, radius, prm, grid, meta, status, frictional):
                    stopped = True
                    break
            _forces(
                pos[b], vel[b], omega[b], partner[b], hist[b], radius, mass, side[b], tilt[b], prm, frictional, True,
                force[b], torque[b],
            )  # fmt: skip
            _kick(vel[b], omega[b], force[b], torque[b], radius, mass, dt, frictional)
            done[b] += 1
        if not stopped and not _finite(pos[b], vel[b], omega[b], force[b], frictional):
            status[b] |= NONFINITE


@nb.njit(cache=True, fastmath=False, error_model="numpy", parallel=True)
def setup(
    frictional, pos, vel, omega, force, torque, ref, partner, hist, side, tilt, radius, mass, prm, grid, meta, status
):
    """Rebuild, then the run-setup forces (no history increment; the Coulomb cap applies) of
    every sample, in place (arrays as in :func:`run_steps`)."""
    for b in nb.prange(pos.shape[0]):
        _sample_rebuild(b, pos, ref, partner, hist, side, tilt, radius, prm, grid, meta, status, frictional)
        _forces(
            pos[b], vel[b], omega[b], partner[b], hist[b], radius, mass, side[b], tilt[b], prm, frictional, False,
            force[b], torque[b],
        )  # fmt: skip
        if not _finite(pos[b], vel[b], omega[b], force[b], frictional):
            status[b] |= NONFINITE
