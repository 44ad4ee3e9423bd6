"""numba force kernels of the FIRE engine (:mod:`jamjax.minimize._fire_numba`, :func:`jamjax.minimize.fire_kernel.forces`):
the soft-disk forces of one sample on a half list, with fixed pair images on a skin-bounded list
(:func:`pair_table`) or the minimum image per pair. Module-level functions so that numba's on-disk
cache (``cache=True``) holds across processes; importing this module imports numba.
"""

import numba
import numpy as np
from numba import prange

njit = numba.njit(cache=True, nogil=True)


IMAGE_MAX = 32767  # the largest image count a pair's packed entry in :func:`pair_table` holds (an int16 half)


@njit
def pair_table(x, pairs, radii, side, tilt):
    """(nv, q, s2, ab, im): the number of real pairs of the half list ``pairs`` (2, P) (the padding
    with N comes last), 1 / sigma and sigma^2 (nv,), each pair's two ends in one word (nv,) uint64
    (a + 2^32 b, :func:`_ends`), and the image counts (kx, ky) of each pair's minimum image at x
    (the FIRE kernels pass x_ref, where the list was built) as two int16 halves of one int32 (nv,)
    (:func:`_image`): the branch vector is x_a - x_b plus the shift (-L (kx + tilt ky), -L ky).

    Between rebuilds of a skin-bounded list no particle moves more than skin / 2 from x_ref, so
    the image of a pair taken at x_ref stays the one within reach (two images of j within the
    cutoff of i would need L < 2 r_cut; lists need L > 3 r_cut): the kernels then use the images
    instead of a minimum image per pair and evaluation. Two int16 counts instead of the two
    float64 components of the shift make the table 4 B a pair instead of 16: a FIRE iteration
    1.01-1.03x faster at N = 2000 (AMD Zen 3; the same bits). One load a pair for both ends and one
    for both counts, instead of two each: the force loop with its kick 0.90-0.93x the time (the
    same bits). Unwrapped positions more than ``IMAGE_MAX`` cells apart (or not finite) give an
    empty image table (0,): :func:`forces_one` then takes the minimum image per evaluation (the
    same forces to round-off).
    """
    n = radii.shape[0]
    P = pairs.shape[1]
    nv = 0
    while nv < P and pairs[0, nv] < n:
        nv += 1
    q = np.empty(nv)
    s2 = np.empty(nv)
    ab = np.empty(nv, np.uint64)
    im = np.empty(nv, np.int32)
    inv_side = 1.0 / side
    far = False
    for p in range(nv):
        a = pairs[0, p]
        b = pairs[1, p]
        ab[p] = np.uint64(a) | (np.uint64(b) << np.uint64(32))
        sigma = radii[a] + radii[b]
        q[p] = 1.0 / sigma
        s2[p] = sigma * sigma
        sy = (x[a, 1] - x[b, 1]) * inv_side
        sx = (x[a, 0] - x[b, 0]) * inv_side - tilt * sy
        ky = np.rint(sy)
        kx = np.rint(sx)
        if abs(kx) <= IMAGE_MAX and abs(ky) <= IMAGE_MAX:
            im[p] = np.int32((np.int64(kx) & 0xFFFF) | (np.int64(ky) << 16))
        else:
            far = True
    return nv, q, s2, ab, np.empty(0, np.int32) if far else im


@numba.njit(cache=True, nogil=True, inline="always")
def _ends(w):
    """A pair's ends (a, b) from its word of :func:`pair_table`."""
    return w & np.uint64(0xFFFFFFFF), w >> np.uint64(32)


@numba.njit(cache=True, nogil=True, inline="always")
def _image(w):
    """A pair's image counts (kx, ky) as float64 from its int32 of :func:`pair_table`."""
    v = np.int64(w)
    return np.float64(np.int16(v & 0xFFFF)), np.float64(v >> 16)


BP = 256  # pairs per block of :func:`forces_one` on a skin-bounded list (its two (2, BP) buffers stay in L1)


@numba.njit(cache=True, nogil=True, inline="always")
def _magnitude(r2, qp, epsilon):
    """|f| / r of a touching pair at squared distance r2, qp = 1 / sigma: (eps / sigma)(1 - r / sigma) / r
    (soft_disks.forces)."""
    r = np.sqrt(r2)
    return epsilon * qp * (1.0 - r * qp) / r


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _law_block(m, p0, d, q, s2, epsilon, f):
    """f[:, k] = the force on the first end of pair p0 + k from its branch vector d[:, k] (zero
    when not touching), k < m; returns the number of touching pairs at zero distance (numpy's
    error model, which lets LLVM vectorise this loop, gives them NaN: the caller reports them)."""
    zero = 0
    for k_ in range(m):
        k = np.uint64(k_)
        p = np.uint64(p0 + k_)
        d0 = d[0, k]
        d1 = d[1, k]
        r2 = d0 * d0 + d1 * d1
        mag = _magnitude(r2, q[p], epsilon)
        touch = r2 < s2[p]
        f[0, k] = mag * d0 if touch else 0.0
        f[1, k] = mag * d1 if touch else 0.0
        zero += touch & (r2 == 0.0)
    return zero


@numba.njit(cache=True, nogil=True, inline="always")
def _flush(out, cur, acc0, acc1):
    """Add the first end's sums, kept in registers over its run of pairs, to ``out[cur]``; returns the
    cleared sums. The list is sorted by the first end: a run ends when it changes."""
    out[cur, 0] += acc0
    out[cur, 1] += acc1
    return 0.0, 0.0


@numba.njit(cache=True, nogil=True, inline="always")
def _scatter(out, b, f0, f1, acc0, acc1):
    """A pair's force f on its first end: +f to that end's register sums (returned), -f to ``out[b]``."""
    out[b, 0] -= f0
    out[b, 1] -= f1
    return acc0 + f0, acc1 + f1


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _forces_min_image(x, ab, nv, q, s2, side, tilt, epsilon, out):
    """:func:`forces_one` of all pairs (no skin): the minimum image of the tilted cell per pair."""
    inv_side = 1.0 / side
    cur = _ends(ab[0])[0]
    acc0 = 0.0
    acc1 = 0.0
    xa0 = x[cur, 0]
    xa1 = x[cur, 1]
    for p_ in range(nv):
        # unsigned indices: numba adds a negative-index check and add per access for signed ones
        # (this loop: 1.2x faster without, measured on AMD Zen 3; the same bits)
        p = np.uint64(p_)
        a, b = _ends(ab[p])
        if a != cur:
            acc0, acc1 = _flush(out, cur, acc0, acc1)
            cur = a
            xa0 = x[a, 0]
            xa1 = x[a, 1]
        sy = (xa1 - x[b, 1]) * inv_side
        sx = (xa0 - x[b, 0]) * inv_side - tilt * sy
        sy = sy - np.rint(sy)
        sx = sx - np.rint(sx)
        dr0 = side * (sx + tilt * sy)
        dr1 = side * sy
        r2 = dr0 * dr0 + dr1 * dr1
        if r2 < s2[p]:
            if r2 == 0.0:
                return p_ + 1
            mag = _magnitude(r2, q[p], epsilon)
            acc0, acc1 = _scatter(out, b, mag * dr0, mag * dr1, acc0, acc1)
    _flush(out, cur, acc0, acc1)
    return 0


@njit
def _first_at_zero_distance(m, p0, d, s2):
    """1 + the index of the first pair of a block (branch vectors d, as :func:`_law_block`) that
    touches at zero distance; 0 if none."""
    for k in range(m):
        r2 = d[0, k] * d[0, k] + d[1, k] * d[1, k]
        if r2 == 0.0 and r2 < s2[p0 + k]:
            return p0 + k + 1
    return 0


@numba.njit(cache=True, nogil=True, inline="always")
def kick_range(i0, i1, v, f, fn, hdt, vt, sums):
    """FIRE's half kick vt_i = v_i + hdt (f_i + fn_i) for i0 <= i < i1, carrying on the sums F.v,
    |v|^2, |F|^2 and max_i |F_i|^2 of ``sums`` (4,) in particle order (F = fn, v = vt)."""
    power, vv, ff, fmax2 = sums[0], sums[1], sums[2], sums[3]
    for i_ in range(i0, i1):
        i = np.uint64(i_)
        v0 = v[i, 0] + hdt * (f[i, 0] + fn[i, 0])
        v1 = v[i, 1] + hdt * (f[i, 1] + fn[i, 1])
        vt[i, 0] = v0
        vt[i, 1] = v1
        power += fn[i, 0] * v0 + fn[i, 1] * v1
        vv += v0 * v0 + v1 * v1
        fi = fn[i, 0] * fn[i, 0] + fn[i, 1] * fn[i, 1]
        ff += fi
        if fi > fmax2:
            fmax2 = fi
    sums[0], sums[1], sums[2], sums[3] = power, vv, ff, fmax2


@numba.njit(cache=True, nogil=True, inline="always")
def _blocked(x, ab, nv, q, s2, im, side, tilt, epsilon, out, kick, v, f, hdt, vt, sums):
    """:func:`forces_one` on a skin-bounded list (``out`` zeroed, nv > 0); ``kick``: with
    :func:`forces_kick`'s half kick of each particle whose force is complete."""
    d = np.empty((2, BP))
    fb = np.empty((2, BP))
    cur = _ends(ab[0])[0]
    acc0 = 0.0
    acc1 = 0.0
    done = 0
    for p0 in range(0, nv, BP):
        m = min(BP, nv - p0)
        for k_ in range(m):
            k = np.uint64(k_)
            p = np.uint64(p0 + k_)
            a, b = _ends(ab[p])
            kx, ky = _image(im[p])
            d[0, k] = x[a, 0] - x[b, 0] + -side * (kx + tilt * ky)
            d[1, k] = x[a, 1] - x[b, 1] + -side * ky
        if _law_block(m, p0, d, q, s2, epsilon, fb) > 0:
            return _first_at_zero_distance(m, p0, d, s2)
        for k_ in range(m):
            k = np.uint64(k_)
            p = np.uint64(p0 + k_)
            a, b = _ends(ab[p])
            if a != cur:
                acc0, acc1 = _flush(out, cur, acc0, acc1)
                cur = a
            acc0, acc1 = _scatter(out, b, fb[0, k], fb[1, k], acc0, acc1)
        if kick:
            c = np.int64(cur)  # every particle below the run in progress has its whole force
            if c > done:
                kick_range(done, c, v, f, out, hdt, vt, sums)
                done = c
    _flush(out, cur, acc0, acc1)
    if kick:
        kick_range(done, x.shape[0], v, f, out, hdt, vt, sums)
    return 0


@njit
def forces_one(x, ab, nv, q, s2, im, fixed, side, tilt, epsilon, out):
    """out = F(x) on the nv pairs of :func:`pair_table`'s ``ab``, a half list sorted by the first end
    (soft_disks.forces: f_ab = (eps/s)(1 - r/s) r_hat_ab). Returns 0, or 1 + the index of a pair
    that touches at zero distance, where the force has no direction (``out`` is then not the
    forces): the kernels never raise, because an exception inside numba's parallel loops is lost
    or garbled; the host names the pair (:func:`jamjax.minimize.fire_kernel.check_codes`). ``fixed``: each pair's image is the
    one of ``im`` of :func:`pair_table` (skin-bounded lists); otherwise, or when ``im`` is empty,
    the minimum image of the tilted cell per evaluation (all pairs, no skin).

    Per pair: 1 / sigma comes from the table ``q``; the first end's sum is kept in registers while
    it stays the same particle (the list is sorted by it), which breaks the store-to-load chain.
    On a skin-bounded list the pairs go in blocks of ``BP``: gather the branch vectors, the law
    over the block (:func:`_law_block`, vectorised: its square roots and divisions four at a time),
    scatter; the sums in the order of the scalar loop, so the same bits (1.08x faster at N = 2000
    on AMD Zen 3).
    """
    n = x.shape[0]
    for i in range(n):
        out[i, 0] = 0.0
        out[i, 1] = 0.0
    if nv == 0:
        return 0
    if not fixed or im.shape[0] < nv:
        return _forces_min_image(x, ab, nv, q, s2, side, tilt, epsilon, out)
    return _blocked(x, ab, nv, q, s2, im, side, tilt, epsilon, out, False, out, out, 0.0, out, np.empty(0))


@njit
def sorted_half_list(pairs, nv):
    """Whether the first nv pairs are sorted by their first end and each has its first end below its
    second (:func:`forces_kick`'s condition; the lists of both builders are so)."""
    for p in range(nv):
        if pairs[0, p] >= pairs[1, p] or (p > 0 and pairs[0, p] < pairs[0, p - 1]):
            return False
    return True


@njit
def forces_kick(x, ab, nv, q, s2, im, side, tilt, epsilon, out, v, f, hdt, vt, sums):
    """:func:`forces_one` (into ``out``) on a skin-bounded list (``im`` not empty) whose pairs have
    their first end below their second (:func:`sorted_half_list`), fused with FIRE's half kick
    :func:`kick_range` of all particles into ``vt`` and ``sums``: a particle is kicked once its force
    is complete, i.e. once the pairs reach a first end above it, so the kick runs in particle order
    and gives the bits of a separate pass, while the particle's data are still in cache. Returns
    forces_one's code (``vt`` and ``sums`` are then partial)."""
    n = x.shape[0]
    for i in range(n):
        out[i, 0] = 0.0
        out[i, 1] = 0.0
    sums[:] = 0.0
    if nv == 0:
        kick_range(0, n, v, f, out, hdt, vt, sums)
        return 0
    return _blocked(x, ab, nv, q, s2, im, side, tilt, epsilon, out, True, v, f, hdt, vt, sums)


@njit
def forces_one_sample(x, pairs, box, radii, epsilon, fixed, out):
    """One sample of :func:`forces_batch` on the calling thread; returns :func:`forces_one`'s code."""
    side, tilt = box[0, 0], box[0, 1] / box[0, 0]
    nv, q, s2, ab, im = pair_table(x, pairs, radii, side, tilt)
    return forces_one(x, ab, nv, q, s2, im, fixed, side, tilt, epsilon, out)


@numba.njit(parallel=True, cache=True, nogil=True)
def forces_batch(x, pairs, boxes, radii, epsilon, fixed, out, code):
    """out[b] = F(x[b]) and code[b] = :func:`forces_one`'s code, each sample on its own thread."""
    for b in prange(x.shape[0]):
        side = boxes[b, 0, 0]
        tilt = boxes[b, 0, 1] / boxes[b, 0, 0]
        nv, q, s2, ab, im = pair_table(x[b], pairs[b], radii, side, tilt)
        code[b] = forces_one(x[b], ab, nv, q, s2, im, fixed, side, tilt, epsilon, out[b])
