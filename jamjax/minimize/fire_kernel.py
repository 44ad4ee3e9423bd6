"""FIRE on harmonic soft disks as a numba kernel: the CPU engine of :class:`jamjax.minimize.Minimizer`.

``run_fire(state, pairs, boxes, radii, ...)`` advances a batch of FIRE states in place with exactly
the contract of :func:`jamjax.minimize.fire.fire`'s ``apply_fn``: per sample, iterate until
``max_i |F_i| < f_tol``, until ``it`` reaches ``max_iterations``, or until a trial step would move
some particle more than ``skin / 2`` from ``x_ref`` (then the step is not taken and ``stale`` is
set; the host rebuilds the list and calls again). Samples run in parallel (``numba.prange``), each
one sequentially, so results do not depend on the batch size or the thread count. The kernels never
raise: an exception inside numba's parallel loop is lost in a batch of two or more (that sample
comes back with zero forces) or reaches Python as a ``SystemError``. Two touching particles at one
position stop their sample with a code (``st_i[:, 3]``: 1 + the pair's index), which the host turns
into :class:`jamjax.errors.CoincidentError` naming the sample and the particles (:func:`check_codes`).

The arithmetic is that of :mod:`jamjax.minimize.fire` (Bitzek et al. 2006, velocity Verlet) and of
:func:`jamjax.soft_disks.forces` (minimum image of the tilted cell, analytic pair forces on the
half list), operation by operation, with two differences: the order of the per-particle and
global sums, and, on a skin-bounded list, each pair's periodic image, taken once per kernel call
(its image counts, :func:`jamjax.minimize._fire_forces.pair_table`) instead of a minimum image per
evaluation (25-40 % of the force loop at N = 2000). The two engines agree to round-off over the
first iterations and reach the same minimum.

``variant = "fire2"`` is FIRE 2.0 (Guenole et al., Comput. Mater. Sci. 175, 109584, 2020):
semi-implicit Euler, mixing after the velocity update, ``n_min`` = N_delay steps before dt grows,
no dt/alpha change during the first N_delay steps, half a step back when the power turns negative.

numba is imported when the kernel is first built, so ``import jamjax`` stays cheap.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jamjax.errors import CoincidentError
from jamjax.minimize.fire import DEFAULTS

VARIANTS = ("fire", "fire2")
# FIRE 2.0's defaults where they differ from :data:`jamjax.minimize.fire.DEFAULTS` (Guenole et al. 2020): N_delay,
# alpha_start, and dt_min as a fraction of dt_start
FIRE2_DEFAULTS = dict(n_min=20, alpha_start=0.25, dt_min_factor=0.02)


@dataclasses.dataclass
class KernelState:
    """FIRE state of a batch, as contiguous NumPy arrays (the fields of :class:`jamjax.minimize.fire.FireState`)."""

    x: np.ndarray  # (B, N, 2)
    v: np.ndarray  # (B, N, 2)
    f: np.ndarray  # (B, N, 2)
    dt: np.ndarray  # (B,)
    alpha: np.ndarray  # (B,)
    n_pos: np.ndarray  # (B,) int64
    it: np.ndarray  # (B,) int64
    x_ref: np.ndarray  # (B, N, 2)
    stale: np.ndarray  # (B,) bool


def _build():
    from jamjax.minimize import _fire_forces, _fire_numba

    return _fire_numba.run_batch, _fire_forces.forces_batch


def all_pairs(n: int, batch: int) -> np.ndarray:
    """Every pair i < j once, as a (batch, 2, n (n - 1) / 2) half list (the all-pairs mode)."""
    a, b = np.triu_indices(n, 1)
    return np.ascontiguousarray(np.broadcast_to(np.stack([a, b]).astype(np.int64), (batch, 2, a.size)))


def check_codes(codes, pairs, iterations=None, first: int = 0) -> None:
    """Raise :class:`jamjax.errors.CoincidentError` naming the sample and the two particles if a
    kernel's code (B,) (0: fine; 1 + a pair index into ``pairs`` (B, 2, P)) reports a pair that
    touches at zero distance; ``iterations`` (B,): the samples' FIRE iterations then; ``first``:
    the batch index of sample 0."""
    bad = np.flatnonzero(np.asarray(codes))
    if bad.size:
        b = int(bad[0])
        p = int(codes[b]) - 1
        i, j = int(pairs[b][0, p]), int(pairs[b][1, p])
        when = "" if iterations is None else f" after {int(iterations[b])} FIRE iterations"
        raise CoincidentError.of(first + b, i, j, when)


def forces(x, pairs, boxes, radii, epsilon: float = 1.0, fixed_images: bool = False) -> np.ndarray:
    """F (B, N, 2) for positions x (B, N, 2) on half lists (B, 2, P) in boxes (B, 2, 2).

    ``fixed_images``: each pair's periodic image is taken once, at x (what the kernel does on a
    skin-bounded list); otherwise the minimum image per pair (all pairs). Two touching particles
    at one position raise :class:`jamjax.errors.CoincidentError`."""
    _, forces_batch = _build()
    x = np.ascontiguousarray(x, np.float64)
    pairs = np.ascontiguousarray(pairs)
    out = np.empty_like(x)
    codes = np.zeros(x.shape[0], np.int64)
    forces_batch(
        x,
        pairs,
        np.ascontiguousarray(boxes, np.float64),
        np.ascontiguousarray(radii, np.float64),
        float(epsilon),
        bool(fixed_images),
        out,
        codes,
    )
    check_codes(codes, pairs)
    return out


class FireKernel:
    """The FIRE parameters of :func:`jamjax.minimize.fire.fire` (the defaults of :data:`jamjax.minimize.fire.DEFAULTS`),
    bound to the numba kernel.

    ``variant = "fire2"`` uses FIRE 2.0's defaults (:data:`FIRE2_DEFAULTS`) where the arguments are
    left out: ``n_min`` (N_delay), ``alpha_start``, ``dt_min`` (a fraction of ``dt_start``); initial
    delay on.
    """

    def __init__(
        self,
        f_tol: float = DEFAULTS.f_tol,
        skin: float = np.inf,
        dt_start: float = DEFAULTS.dt_start,
        dt_max: float = DEFAULTS.dt_max,
        n_min: int | None = None,
        f_inc: float = DEFAULTS.f_inc,
        f_dec: float = DEFAULTS.f_dec,
        alpha_start: float | None = None,
        f_alpha: float = DEFAULTS.f_alpha,
        max_step: float = DEFAULTS.max_step,
        variant: str = "fire",
        dt_min: float | None = None,
        initial_delay: bool = True,
        epsilon: float = 1.0,
    ):
        if variant not in VARIANTS:
            raise ValueError(f"variant {variant!r}: use one of {VARIANTS}")
        if not max_step < 0.5 * skin:
            raise ValueError(f"max_step = {max_step} must be below skin / 2 = {0.5 * skin}")
        from jamjax.minimize._fire_numba import PRM  # the kernels' parameter order (imports numba)

        two = variant == "fire2"
        base = FIRE2_DEFAULTS if two else DEFAULTS._asdict()
        n_min = base["n_min"] if n_min is None else n_min
        alpha_start = base["alpha_start"] if alpha_start is None else alpha_start
        dt_min = FIRE2_DEFAULTS["dt_min_factor"] * dt_start if dt_min is None else dt_min
        self.variant = variant
        self.fixed_images = bool(np.isfinite(skin))  # a skin-bounded list: each pair's image is fixed
        self.dt_start, self.alpha_start, self.epsilon = float(dt_start), float(alpha_start), float(epsilon)
        values = dict(
            f_tol_sq=f_tol * f_tol,
            half_skin_sq=(0.5 * skin) ** 2,
            max_step=max_step,
            dt_max=dt_max,
            f_inc=f_inc,
            f_dec=f_dec,
            alpha_start=alpha_start,
            f_alpha=f_alpha,
            epsilon=epsilon,
            n_min=n_min,
            dt_min=dt_min,
            initial_delay=1.0 if initial_delay else 0.0,
        )
        self.prm = np.array([values[k] for k in PRM], np.float64)

    def init(self, x, pairs, boxes, radii) -> KernelState:
        """A fresh state at x (B, N, 2): zero velocities, forces at x, x_ref = x."""
        x = np.array(x, np.float64, order="C")
        return self.state(x, forces(x, pairs, boxes, radii, self.epsilon, self.fixed_images))

    def state(self, x: np.ndarray, f: np.ndarray) -> KernelState:
        """A fresh state at x (B, N, 2) (taken, not copied) with forces f there."""
        b = x.shape[0]
        return KernelState(
            x,
            np.zeros_like(x),
            f,
            np.full(b, self.dt_start),
            np.full(b, self.alpha_start),
            np.zeros(b, np.int64),
            np.zeros(b, np.int64),
            x.copy(),
            np.zeros(b, bool),
        )

    def apply(self, st: KernelState, max_iterations: int, pairs, boxes, radii) -> KernelState:
        """Iterate in place (see the module docstring for when each sample stops); returns ``st``."""
        run_batch, _ = _build()
        st_f = np.stack([st.dt, st.alpha], 1)
        st_i = np.stack([st.n_pos, st.it, st.stale.astype(np.int64), np.zeros_like(st.it)], 1)
        pairs = np.ascontiguousarray(pairs)
        run_batch(
            st.x,
            st.v,
            st.f,
            st_f,
            st_i,
            st.x_ref,
            pairs,
            np.ascontiguousarray(boxes, np.float64),
            np.ascontiguousarray(radii, np.float64),
            self.prm,
            int(max_iterations),
            VARIANTS.index(self.variant),
        )
        st.dt, st.alpha = st_f[:, 0].copy(), st_f[:, 1].copy()
        st.n_pos, st.it, st.stale = st_i[:, 0].copy(), st_i[:, 1].copy(), st_i[:, 2].astype(bool)
        check_codes(st_i[:, 3], pairs, st_i[:, 1])
        return st

    def apply_one(self, st: KernelState, b: int, max_iterations: int, pairs, box, radii) -> None:
        """Iterate sample ``b`` of ``st`` in place on the calling thread (``pairs`` (2, P) and ``box``
        (2, 2) of that sample); the same iterations as :meth:`apply` gives that sample."""
        from jamjax.minimize import _fire_numba

        st_f = np.array([st.dt[b], st.alpha[b]])
        st_i = np.array([st.n_pos[b], st.it[b], int(st.stale[b]), 0], np.int64)
        pairs = np.ascontiguousarray(pairs)
        _fire_numba.run_one(
            st.x[b],
            st.v[b],
            st.f[b],
            st_f,
            st_i,
            st.x_ref[b],
            pairs,
            np.ascontiguousarray(box, np.float64),
            np.ascontiguousarray(radii, np.float64),
            self.prm,
            int(max_iterations),
            VARIANTS.index(self.variant),
        )
        st.dt[b], st.alpha[b] = st_f
        st.n_pos[b], st.it[b], st.stale[b] = st_i[0], st_i[1], bool(st_i[2])
        check_codes(st_i[3:], pairs[None], st_i[1:2], first=b)

    @staticmethod
    def rebase(st: KernelState) -> KernelState:
        st.x_ref[...] = st.x
        st.stale[...] = False
        return st
