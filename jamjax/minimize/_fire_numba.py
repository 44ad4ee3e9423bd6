"""numba kernels of :mod:`jamjax.minimize.fire_kernel` (imported lazily there: importing numba costs a second):
the FIRE and FIRE 2.0 iterations; their forces are :mod:`jamjax.minimize._fire_forces`.

Module-level functions so that numba's on-disk cache (``cache=True``) holds across processes.
"""

import numba
import numpy as np
from numba import prange

from jamjax.minimize._fire_forces import forces_kick, forces_one, kick_range, pair_table, sorted_half_list

njit = numba.njit(cache=True, nogil=True)

# The parameter vector ``prm`` of the FIRE kernels, built by :class:`jamjax.minimize.fire_kernel.FireKernel`
# from these names (defaults: :data:`jamjax.minimize.fire.DEFAULTS`).
PRM = (
    "f_tol_sq", "half_skin_sq", "max_step", "dt_max", "f_inc", "f_dec", "alpha_start", "f_alpha", "epsilon", "n_min",
    "dt_min", "initial_delay",
)  # fmt: skip
# the same names upper-cased, in the order of PRM (tests/test_engine_constants.py checks them)
F_TOL_SQ, HALF_SKIN_SQ, MAX_STEP, DT_MAX, F_INC, F_DEC, ALPHA_START, F_ALPHA, EPSILON, N_MIN, DT_MIN, INITIAL_DELAY = (
    range(len(PRM))
)


@numba.njit(cache=True, nogil=True, inline="always")
def _place(x, x_ref, out, i, d0, d1):
    """out_i = x_i + (d0, d1); returns |out_i - x_ref_i|^2, the particle's term of the skin test."""
    a0 = x[i, 0] + d0
    a1 = x[i, 1] + d1
    out[i, 0] = a0
    out[i, 1] = a1
    e0 = a0 - x_ref[i, 0]
    e1 = a1 - x_ref[i, 1]
    return e0 * e0 + e1 * e1


@njit
def _trial_move(x, v, f, dt, h, x_ref, scale, out):
    """out = x + scale (dt v + h f): a call's first trial step (scale 1), and the trial step made
    again when FIRE's cap on the largest displacement binds; returns max_i |out_i - x_ref_i|^2 (the
    skin test)."""
    moved = 0.0
    for i_ in range(x.shape[0]):
        i = np.uint64(i_)
        s = _place(x, x_ref, out, i, (dt * v[i, 0] + h * f[i, 0]) * scale, (dt * v[i, 1] + h * f[i, 1]) * scale)
        if s > moved:
            moved = s
    return moved


@njit
def _next_move(x, vk, v, f, c, k, mix, dt, h, x_ref, out):
    """FIRE's mixing v = c vk + k f (v = 0 when not ``mix``) and the uncapped trial step
    out = x + dx, dx = dt v + h f, in one pass; returns (max_i |dx_i|^2, max_i |out_i - x_ref_i|^2)."""
    big = 0.0
    moved = 0.0
    for i_ in range(x.shape[0]):
        i = np.uint64(i_)
        if mix:
            v0 = c * vk[i, 0] + k * f[i, 0]
            v1 = c * vk[i, 1] + k * f[i, 1]
        else:
            v0 = 0.0
            v1 = 0.0
        v[i, 0] = v0
        v[i, 1] = v1
        dx0 = dt * v0 + h * f[i, 0]
        dx1 = dt * v1 + h * f[i, 1]
        s = dx0 * dx0 + dx1 * dx1
        if s > big:
            big = s
        s = _place(x, x_ref, out, i, dx0, dx1)
        if s > moved:
            moved = s
    return big, moved


@njit
def max_f2(f):
    m = 0.0
    for i in range(f.shape[0]):
        s = f[i, 0] * f[i, 0] + f[i, 1] * f[i, 1]
        if s > m:
            m = s
    return m


@njit
def fire_one(x, v, f, fn, st_f, st_i, x_ref, pairs, side, tilt, radii, prm, max_iterations):
    """Bitzek FIRE (jamjax.minimize.fire.step) on one sample. st_f = [dt, alpha], st_i = [n_pos, it,
    stale, code]: ``code`` is :func:`jamjax.minimize._fire_forces.forces_one`'s (0, or 1 + the
    pair that touches at zero distance at the trial positions: the iteration stops there, the
    state that of the iteration before).

    Two passes over the particles per iteration (same arithmetic, same order of every sum as
    jamjax.minimize.fire): the forces with the velocity half kick into a scratch array and the sums
    of F.v, |v|^2, |F|^2 (:func:`jamjax.minimize._fire_forces.forces_kick`: each particle kicked as
    soon as its force is complete), then the FIRE mixing with the next trial step
    x + dt v + (dt^2 / 2) F, its largest displacement and its skin test (:func:`_next_move`). When
    the largest displacement exceeds ``max_step`` the trial step is made again, scaled
    (:func:`_trial_move`). ``f`` and the scratch ``fn``, ``x`` and the scratch ``xt`` trade places
    instead of being copied (the caller's ``f`` and ``x`` hold the result at the end). Against four
    passes (a trial move, the forces, the kick, the mixing), an iteration 1.04x faster in three
    A/Bs and 0.97-0.98x in two later ones (N = 2000, AMD Zen 3, the same bits: not established);
    the kick is a separate pass on lists without fixed images or not sorted.
    """
    f_tol_sq, half_skin_sq, max_step = prm[F_TOL_SQ], prm[HALF_SKIN_SQ], prm[MAX_STEP]
    dt_max, f_inc, f_dec = prm[DT_MAX], prm[F_INC], prm[F_DEC]
    alpha_start, f_alpha, epsilon = prm[ALPHA_START], prm[F_ALPHA], prm[EPSILON]
    n_min = int(prm[N_MIN])
    n = x.shape[0]
    dt, alpha = st_f[0], st_f[1]
    n_pos, it = st_i[0], st_i[1]
    stale = False
    nv, q, s2, ab, im = pair_table(x_ref, pairs, radii, side, tilt)  # images where the list was built
    fixed = half_skin_sq < np.inf
    fused = fixed and im.shape[0] == nv and sorted_half_list(pairs, nv)
    f_caller = f
    flipped = False
    x_caller = x
    xt = np.empty_like(x)  # the trial positions: x and xt trade places at each move, as f and fn
    vt = np.empty_like(v)  # the kicked velocities (v keeps the last mixed ones until the forces succeed)
    sums = np.zeros(4)
    fmax2 = max_f2(f)
    h = 0.5 * (dt * dt)
    big = 0.0  # the first trial step, v as it is
    for i in range(n):
        dx0 = dt * v[i, 0] + h * f[i, 0]
        dx1 = dt * v[i, 1] + h * f[i, 1]
        s = dx0 * dx0 + dx1 * dx1
        if s > big:
            big = s
    moved = _trial_move(x, v, f, dt, h, x_ref, 1.0, xt)
    while fmax2 >= f_tol_sq and it < max_iterations:
        scale = min(1.0, max_step / max(np.sqrt(big), 1e-300))
        if scale < 1.0:  # the cap binds: the trial step again, scaled (x + dx 1.0 is x + dx)
            moved = _trial_move(x, v, f, dt, h, x_ref, scale, xt)
        if moved > half_skin_sq:
            stale = True  # the trial step is not taken; the host rebuilds at x
            break
        x, xt = xt, x
        hdt = 0.5 * dt
        if fused:
            code = forces_kick(x, ab, nv, q, s2, im, side, tilt, epsilon, fn, v, f, hdt, vt, sums)
        else:
            code = forces_one(x, ab, nv, q, s2, im, fixed, side, tilt, epsilon, fn)
            if not code:
                sums[:] = 0.0
                kick_range(0, n, v, f, fn, hdt, vt, sums)
        if code:
            st_i[3] = code
            x, xt = xt, x
            break
        power, vv, ff, fmax2 = sums[0], sums[1], sums[2], sums[3]
        if power > 0:
            fnorm = np.sqrt(ff)
            if not fnorm > 0:
                fnorm = 1.0
            c = 1.0 - alpha
            k = alpha * (np.sqrt(vv) / fnorm)
            if n_pos > n_min:
                dt = min(dt * f_inc, dt_max)
                alpha = alpha * f_alpha
            n_pos += 1
        else:
            c = 0.0
            k = 0.0
            dt = dt * f_dec
            alpha = alpha_start
            n_pos = 0
        h = 0.5 * (dt * dt)
        big, moved = _next_move(x, vt, v, fn, c, k, power > 0, dt, h, x_ref, xt)
        f, fn = fn, f  # fn holds the forces at x now
        flipped = not flipped
        it += 1
    if flipped:  # an odd number of moves: the forces and positions are in the scratch arrays
        for i in range(n):
            f_caller[i, 0] = f[i, 0]
            f_caller[i, 1] = f[i, 1]
            x_caller[i, 0] = x[i, 0]
            x_caller[i, 1] = x[i, 1]
    st_f[0], st_f[1] = dt, alpha
    st_i[0], st_i[1], st_i[2] = n_pos, it, stale


@njit
def fire2_one(x, v, f, fn, st_f, st_i, x_ref, pairs, side, tilt, radii, prm, max_iterations):
    """FIRE 2.0 (Guenole et al. 2020, algorithm 2, semi-implicit Euler) on one sample.

    The power P = F.v decides dt/alpha/v before the Euler step. The whole iteration is a trial: if it would leave skin/2 from
    x_ref nothing is changed. prm[N_MIN] = N_delay, prm[DT_MIN] = dt_min, prm[INITIAL_DELAY] = 1 for the initial delay.
    st_i[3]: the code of :func:`fire_one` (the state is then that of the failed iteration; the host raises).
    """
    f_tol_sq, half_skin_sq, max_step = prm[F_TOL_SQ], prm[HALF_SKIN_SQ], prm[MAX_STEP]
    dt_max, f_inc, f_dec = prm[DT_MAX], prm[F_INC], prm[F_DEC]
    alpha_start, f_alpha, epsilon = prm[ALPHA_START], prm[F_ALPHA], prm[EPSILON]
    n_delay = int(prm[N_MIN])
    dt_min = prm[DT_MIN]
    initial_delay = prm[INITIAL_DELAY] > 0
    n = x.shape[0]
    dt, alpha = st_f[0], st_f[1]
    n_pos, it = st_i[0], st_i[1]
    stale = False
    nv, q, s2, ab, im = pair_table(x_ref, pairs, radii, side, tilt)  # images where the list was built
    fixed = half_skin_sq < np.inf
    fmax2 = max_f2(f)
    while fmax2 >= f_tol_sq and it < max_iterations:
        power = 0.0
        for i in range(n):
            power += f[i, 0] * v[i, 0] + f[i, 1] * v[i, 1]
        if power > 0:
            new_pos = n_pos + 1
            new_dt, new_alpha = dt, alpha
            if new_pos > n_delay:
                new_dt = min(dt * f_inc, dt_max)
                new_alpha = alpha * f_alpha
            back = 0.0
            keep_v = 1.0
        else:
            new_pos = 0
            new_dt, new_alpha = dt, alpha
            if not (initial_delay and it < n_delay):
                if dt * f_dec >= dt_min:
                    new_dt = dt * f_dec
                new_alpha = alpha_start
            back = 0.5 * new_dt  # half a step back along the old velocity
            keep_v = 0.0
        # trial velocities u = keep_v v + dt F, mixed: w = (1 - a) u + a |u| / |F| F
        uu = 0.0
        ff = 0.0
        for i in range(n):
            u0 = keep_v * v[i, 0] + new_dt * f[i, 0]
            u1 = keep_v * v[i, 1] + new_dt * f[i, 1]
            uu += u0 * u0 + u1 * u1
            ff += f[i, 0] * f[i, 0] + f[i, 1] * f[i, 1]
        mix = new_alpha * np.sqrt(uu) / np.sqrt(ff) if ff > 0 else 0.0
        c = 1.0 - new_alpha
        big = 0.0
        for i in range(n):
            w0 = c * (keep_v * v[i, 0] + new_dt * f[i, 0]) + mix * f[i, 0]
            w1 = c * (keep_v * v[i, 1] + new_dt * f[i, 1]) + mix * f[i, 1]
            d0 = new_dt * w0 - back * v[i, 0]
            d1 = new_dt * w1 - back * v[i, 1]
            s = d0 * d0 + d1 * d1
            if s > big:
                big = s
        scale = min(1.0, max_step / max(np.sqrt(big), 1e-300))
        moved = 0.0
        for i in range(n):
            w0 = c * (keep_v * v[i, 0] + new_dt * f[i, 0]) + mix * f[i, 0]
            w1 = c * (keep_v * v[i, 1] + new_dt * f[i, 1]) + mix * f[i, 1]
            e0 = x[i, 0] + (new_dt * w0 - back * v[i, 0]) * scale - x_ref[i, 0]
            e1 = x[i, 1] + (new_dt * w1 - back * v[i, 1]) * scale - x_ref[i, 1]
            s = e0 * e0 + e1 * e1
            if s > moved:
                moved = s
        if moved > half_skin_sq:
            stale = True
            break
        for i in range(n):
            w0 = c * (keep_v * v[i, 0] + new_dt * f[i, 0]) + mix * f[i, 0]
            w1 = c * (keep_v * v[i, 1] + new_dt * f[i, 1]) + mix * f[i, 1]
            x[i, 0] = x[i, 0] + (new_dt * w0 - back * v[i, 0]) * scale
            x[i, 1] = x[i, 1] + (new_dt * w1 - back * v[i, 1]) * scale
            v[i, 0] = w0 * scale
            v[i, 1] = w1 * scale
        code = forces_one(x, ab, nv, q, s2, im, fixed, side, tilt, epsilon, f)
        if code:
            st_i[3] = code
            break
        fmax2 = max_f2(f)
        dt, alpha, n_pos = new_dt, new_alpha, new_pos
        it += 1
    st_f[0], st_f[1] = dt, alpha
    st_i[0], st_i[1], st_i[2] = n_pos, it, stale


@njit
def run_one(x, v, f, st_f, st_i, x_ref, pairs, box, radii, prm, max_iterations, variant):
    """One sample of :func:`run_batch` (arrays without the batch axis), on the calling thread: for hosts
    that run each sample in its own thread (the GIL is released)."""
    side = box[0, 0]
    tilt = box[0, 1] / box[0, 0]
    fn = np.empty_like(f)
    if variant == 0:
        fire_one(x, v, f, fn, st_f, st_i, x_ref, pairs, side, tilt, radii, prm, max_iterations)
    else:
        fire2_one(x, v, f, fn, st_f, st_i, x_ref, pairs, side, tilt, radii, prm, max_iterations)


@numba.njit(parallel=True, cache=True, nogil=True)
def run_batch(x, v, f, st_f, st_i, x_ref, pairs, boxes, radii, prm, max_iterations, variant):
    nb = x.shape[0]
    for b in prange(nb):
        side = boxes[b, 0, 0]
        tilt = boxes[b, 0, 1] / boxes[b, 0, 0]
        fn = np.empty_like(f[b])
        if variant == 0:
            fire_one(x[b], v[b], f[b], fn, st_f[b], st_i[b], x_ref[b], pairs[b], side, tilt, radii, prm, max_iterations)
        else:
            fire2_one(
                x[b], v[b], f[b], fn, st_f[b], st_i[b], x_ref[b], pairs[b], side, tilt, radii, prm, max_iterations
            )
