"""The numba DEM kernels (CPU) beside the time loop: rebuild, setup forces, the per-slot table.

The pure functions of :mod:`jamjax.dem.integrate` stay the reference (and the only path for
gradients, :mod:`jamjax.dem.rollout`); the numba engine does the same arithmetic in compiled
loops, so that each pair's force law is evaluated once per step (XLA:CPU evaluates it about
three times, docs/performance.md). Everything works on NumPy arrays of a batch (leading B) and
runs the samples in parallel with ``numba.prange`` (one sample per thread; threads: numba's
default, the number of cores, overridable with ``NUMBA_NUM_THREADS`` or the simulator's
``threads``). The modules:

* :mod:`jamjax.dem.kernel_law`: the force law of one pair (the operations of
  :func:`jamjax.dem.forces.slot_forces`: history increment, projection, Coulomb cap) and
  ``block_forces``, the forces of a block of particles from the flat pair list (the law
  vectorised over the pairs);
* :mod:`jamjax.dem.kernel_step`: the time loop (``run_steps``: half kick, drift with the
  tilted-cell wrap, the skin test, a rebuild when it fails, forces, drag, half kick; one pass
  over the particles per step);
* :mod:`jamjax.dem.kernel_cycles`: finite-rate shear cycles (affine step, setup, time steps)
  in one kernel call;
* :mod:`jamjax.dem.kernel_split`: the same time loop for one sample over several threads (a
  batch smaller than the thread count), the same bits;
* :mod:`jamjax.dem.kernel_rebuild`: the rebuild (the candidate list of
  :func:`jamjax.dem.contacts.build`: pairs j > i within R_i + R_j + skin from a 3 x 3 cell stencil
  or all pairs, partners sorted ascending, history carried by partner index, ``overflow`` when a
  particle has more than K candidates, ``lost`` when a touching pair still within reach finds no
  slot);
* here: the rebuild of a sample of the batch (its counts and status bits); setup (rebuild, then the
  forces without the history increment, LAMMPS run setup; in finite-rate cycles the rebuild only
  where a list built at an earlier tilt no longer holds every touching pair, :func:`skin_lim`);
  the per-slot table of
  ``contact_forces``; the separate kick and drift passes of the FIRE kernel.

Differences from the pure path, none of which changes a result beyond round-off: the force
sums run in a different order; each sample rebuilds when it needs to (the batched JAX chunk
rebuilds the whole batch when any sample needs it, and after every affine step; a rebuild
changes no result bit because the slots are sorted); the grid cells have no capacity (``max_cell`` is recorded, never an
overflow); the flat pair list is rebuilt with each list at its exact length (no capacity P). A sample whose rebuild overflows (or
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

from jamjax.dem.kernel_law import (
    BLOCK,
    DT,
    ETA,
    GN,
    GT,
    KN,
    KT,
    MU,
    SKIN,
    _branch,
    _law,
    block_forces,
    history_to_slots,
    pair_terms,
    pairs_of,
    work_buffers,
)
from jamjax.dem.kernel_rebuild import _rebuild
from jamjax.dem.state import Status

# Generated from their one definition (module-level ints: numba compiles them in as constants).
# The status bits of :class:`jamjax.dem.state.Status`:
OVERFLOW = int(Status.OVERFLOW)
LOST_CONTACT = int(Status.LOST_CONTACT)
NONFINITE = int(Status.NONFINITE)
_BIG = float(np.finfo(np.float64).max)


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
def _zero(force, torque, frictional):
    for i in range(force.shape[0]):
        force[i, 0] = 0.0
        force[i, 1] = 0.0
        if frictional:
            torque[i] = 0.0


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def _drag(force, vel, eta):
    for i in range(force.shape[0]):
        force[i, 0] = force[i, 0] - eta * vel[i, 0]
        force[i, 1] = force[i, 1] - eta * vel[i, 1]


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def _pair_forces(pairs, work, pos, vel, omega, radius, side, tilt, prm, frictional, update, force, torque):
    """Forces (contacts + drag) and torques of one sample from its pair list ``pairs``
    (:func:`jamjax.dem.kernel_law.pairs_of`, history updated in it), in blocks of particles."""
    n = pos.shape[0]
    _zero(force, torque, frictional)
    for i0 in range(0, n, BLOCK):
        block_forces(
            i0, min(i0 + BLOCK, n), pairs, pos, vel, omega, radius, side, tilt, prm, frictional, update, force, torque,
            work,
        )  # fmt: skip
    _drag(force, vel, prm[ETA])


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def _forces(pos, vel, omega, partner, hist, radius, mass, side, tilt, prm, frictional, update, force, torque):
    """Forces (contacts + drag) and torques of one sample into ``force``, ``torque``; the new
    history into ``hist`` (zero where not touching). The arithmetic of ``slot_forces``."""
    pairs = pairs_of(partner, hist, radius, mass, frictional)
    _pair_forces(
        pairs, work_buffers(partner.shape[1], partner.shape[0]), pos, vel, omega, radius, side, tilt, prm, frictional,
        update, force, torque,
    )  # fmt: skip
    history_to_slots(pairs, hist, frictional)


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
                radsum_, meff, wsum = pair_terms(radius[i], radius[j], mass[i], mass[j], wi, wj)
                fx, fy, _, fn_mag, fs1, fs2, _, _ = _law(
                    dx, dy, rsq, radsum_, meff, vel[b, i, 0] - vel[b, j, 0], vel[b, i, 1] - vel[b, j, 1], wsum, h1, h2,
                    prm, frictional, False,
                )  # fmt: skip
                touch[b, i, k] = True
                fsq = fs1 * fs1 + fs2 * fs2
                out[b, i, k, 0] = fx
                out[b, i, k, 1] = fy
                out[b, i, k, 2] = fn_mag
                out[b, i, k, 3] = math.sqrt(fsq) if fsq > 0 else 0.0


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _kick_factors_one(radius, mass, i, dt):
    """The half kick's factors of particle i: (dt / 2) / m_i and dt / (R_i^2 m_i) (the 2D disk's
    I = m R^2 / 2)."""
    return (0.5 * dt) / mass[i], dt / (radius[i] * radius[i] * mass[i])


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _kick_one(vel, omega, force, torque, radius, mass, i, dt, frictional):
    """Half kick of particle i: v += (dt / 2) F / m, w += dt T / (R^2 m)."""
    c, cw = _kick_factors_one(radius, mass, i, dt)
    vel[i, 0] = vel[i, 0] + c * force[i, 0]
    vel[i, 1] = vel[i, 1] + c * force[i, 1]
    if frictional:
        omega[i] = omega[i] + cw * torque[i]


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def _kick(vel, omega, force, torque, radius, mass, dt, frictional):
    for i in range(vel.shape[0]):
        _kick_one(vel, omega, force, torque, radius, mass, i, dt, frictional)


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _wrap_near(x):
    """(:func:`_wrap` of x for x in [-1, 2), whether x is outside that range (or NaN)), as selects
    (no branch: a loop of them vectorises). The three cases are exact, or the one rounding of
    x + 1 that fmod's path does too."""
    up = x + 1.0
    up = 0.0 if up >= 1.0 else up
    r = x if x < 1.0 else x - 1.0
    r = up if x < 0.0 else r
    return r, not (-1.0 <= x < 2.0)


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _wrap(x):
    """x mod 1 in [0, 1) as jnp.mod (the sign of the divisor); a value that rounds up to 1 becomes 0
    (cell.displace). A drift moves a fractional coordinate by far less than 1: within [-1, 2)
    :func:`_wrap_near` has it without fmod's libm call."""
    near, outside = _wrap_near(x)
    if not outside:
        return near
    r = np.fmod(x, 1.0)
    if r < 0.0:
        r = r + 1.0
    if r >= 1.0:
        r = 0.0
    return r


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _image_d2(ex, ey, side, tilt):
    """|d|^2 of the fractional displacement (ex, ey), already reduced to its minimum image, in the
    tilted cell."""
    dx = side * (ex + tilt * ey)
    dy = side * ey
    return dx * dx + dy * dy


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _skin_fold(d2, lim, big, nan):
    """Fold one particle's squared displacement into the skin test's (big, nan) (:func:`_drift_tested`)."""
    if d2 > lim:
        big = True
    elif not (d2 <= lim):
        nan = True
    return big, nan


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _frac_step(vx, vy, side, tilt, dt):
    """The fractional displacement of a drift dt v in the tilted cell (cell.displace)."""
    dsy = (dt * vy) / side
    return (dt * vx) / side - tilt * dsy, dsy


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _drift_one(pos, vel, ref, i, side, tilt, dt):
    """Drift particle i (cell.displace of dt v); its squared distance from the reference."""
    dsx, dsy = _frac_step(vel[i, 0], vel[i, 1], side, tilt, dt)
    sx = _wrap(pos[i, 0] + dsx)
    sy = _wrap(pos[i, 1] + dsy)
    pos[i, 0] = sx
    pos[i, 1] = sy
    ex = sx - ref[i, 0]
    ey = sy - ref[i, 1]
    return _image_d2(ex - np.rint(ex), ey - np.rint(ey), side, tilt)


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _drift_tested(pos, vel, ref, i, side, tilt, dt, lim, big, nan):
    """Drift particle i and fold its skin test into (big, nan): whether a particle moved more than
    skin/2 (``lim`` = (skin/2)^2), whether a displacement is not finite."""
    return _skin_fold(_drift_one(pos, vel, ref, i, side, tilt, dt), lim, big, nan)


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def _drift_and_test(pos, vel, ref, side, tilt, dt, skin):
    """Drift (cell.displace of dt v) and the skin test; True when a rebuild is needed (a
    non-finite displacement never asks for one, as jnp.max of a NaN in the pure path)."""
    lim = (0.5 * skin) * (0.5 * skin)
    big = False
    nan = False
    for i in range(pos.shape[0]):
        big, nan = _drift_tested(pos, vel, ref, i, side, tilt, dt, lim, big, nan)
    return big and not nan


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def _finite(pos, vel, omega, force, frictional):
    """Whether positions, velocities, forces (and spins) are all finite: |x| <= the largest double
    is False for an infinity and a NaN; a flag or-ed over (2N,) views without an early exit, a loop
    LLVM vectorises (3.8x the loop of isfinite tests that returned at the first one)."""
    n = pos.shape[0]
    p = pos.reshape(2 * n)
    v = vel.reshape(2 * n)
    f = force.reshape(2 * n)
    bad = 0
    for k in range(2 * n):
        bad |= not (abs(p[k]) <= _BIG)
        bad |= not (abs(v[k]) <= _BIG)
        bad |= not (abs(f[k]) <= _BIG)
    if frictional:
        for i in range(n):
            bad |= not (abs(omega[i]) <= _BIG)
    return bad == 0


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


@nb.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def skin_lim(skin, tilt, built, rmax):
    """The skin test's limit on a particle's squared displacement since the list's build, in a cell
    sheared by d = |tilt - built| since then (``built``: the tilt at the build; NaN: unknown).

    A pair touching now (|r| < R_i + R_j <= 2 rmax) was at the build at most (1 + d)(|r| + 2 m)
    apart, m the largest displacement measured in the current cell: the affine change of a
    separation r is d r_y, and a displacement measured in the build's cell is at most (1 + d) the
    one measured now. It was a candidate (closer than R_i + R_j + skin) while
    m <= s / 2, s = (skin - 2 rmax d) / (1 + d); at d = 0, s = skin (the Verlet rule, exactly). The
    limit is (s / 2)^2, or -1 (every particle fails: rebuild) when s <= 0 or d is NaN."""
    d = abs(tilt - built)
    s = (skin - 2.0 * rmax * d) / (1.0 + d)
    return (0.5 * s) * (0.5 * s) if s > 0.0 else -1.0


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def _list_holds(pos, ref, side, tilt, lim):
    """Whether every particle's displacement since the build passes the skin test of limit ``lim``
    (:func:`skin_lim`; False when one is not finite: rebuild)."""
    for i in range(pos.shape[0]):
        ex = pos[i, 0] - ref[i, 0]
        ey = pos[i, 1] - ref[i, 1]
        if not (_image_d2(ex - np.rint(ex), ey - np.rint(ey), side, tilt) <= lim):
            return False
    return True


@nb.njit(cache=True, fastmath=False, error_model="numpy", parallel=True)
def setup(
    frictional, pos, vel, omega, force, torque, ref, partner, hist, side, tilt, radius, mass, prm, grid, meta, status,
    built,
):  # fmt: skip
    """The run-setup forces (no history increment; the Coulomb cap applies) of every sample, in
    place (arrays as in :func:`jamjax.dem.kernel_step.run_steps`), after a rebuild unless the list
    built at tilt ``built[b]`` still holds every touching pair (:func:`skin_lim`); ``built`` (B,):
    NaN rebuilds; set to the tilt where a sample rebuilt."""
    rmax = np.max(radius)
    for b in nb.prange(pos.shape[0]):
        if not _list_holds(pos[b], ref[b], side[b], tilt[b], skin_lim(prm[SKIN], tilt[b], built[b], rmax)):
            _sample_rebuild(b, pos, ref, partner, hist, side, tilt, radius, prm, grid, meta, status, frictional)
            built[b] = tilt[b]
        _forces(
            pos[b], vel[b], omega[b], partner[b], hist[b], radius, mass, side[b], tilt[b], prm, frictional, False,
            force[b], torque[b],
        )  # fmt: skip
        if not _finite(pos[b], vel[b], omega[b], force[b], frictional):
            status[b] |= NONFINITE


@nb.njit(cache=True, fastmath=False, error_model="numpy", parallel=True)
def rebuild_sheared(frictional, pos, ref, partner, hist, side, tilt, radius, prm, grid, meta, status, built):
    """Rebuild the list of every sample whose list was built at another tilt (``built[b] != tilt[b]``)
    and whose status holds no overflow or lost contact: afterwards every list passes the plain
    skin test at its cell, the rule every other call assumes of a state."""
    for b in nb.prange(pos.shape[0]):
        if built[b] != tilt[b] and not (status[b] & (OVERFLOW | LOST_CONTACT)):
            _sample_rebuild(b, pos, ref, partner, hist, side, tilt, radius, prm, grid, meta, status, frictional)
            built[b] = tilt[b]
