"""The logistic fit of the transition, y = 1 / (1 + exp(-(x - Z_c) / W)), and the collapse."""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np

from ._records import FitError, _Record, _vector


def logistic(x, z_c, w):
    """f(x) = 1 / (1 + exp(-(x - z_c) / w)), elementwise."""
    u = (np.asarray(x, dtype=np.float64) - z_c) / w
    return 0.5 * (1.0 + np.tanh(0.5 * u))  # the same function, no overflow


@dataclasses.dataclass(frozen=True)
class LogisticFit(_Record):
    """Logistic fit of y against x.

    z_c, w: centre and width (units of x); z_c_err, w_err: standard uncertainties;
    cov: (2, 2) covariance of (z_c, w); n_points: points fitted; method: "sandwich"
    (independent points, unequal noise), "curve_fit" (covariance scaled by the residual
    variance) or "bootstrap" (standard deviation over resamplings of whole groups); rms: root mean square residual;
    n_groups, n_boot, n_boot_failed: bootstrap bookkeeping (0 without bootstrap).
    """

    z_c: float
    w: float
    z_c_err: float
    w_err: float
    cov: np.ndarray
    n_points: int
    method: str
    rms: float
    n_groups: int = 0
    n_boot: int = 0
    n_boot_failed: int = 0

    def __call__(self, x):
        return logistic(x, self.z_c, self.w)


def _start(x, y):
    """Starting (z_c, w): the 0.5 crossing of y binned in x, the width from its 25-75 % spread."""
    order = np.argsort(x, kind="stable")
    xs, ys = x[order], y[order]
    nb = int(np.clip(len(x) // 5, 3, 30))
    chunks = np.array_split(np.arange(len(xs)), nb)
    xb = np.array([xs[c].mean() for c in chunks])
    yb = np.array([ys[c].mean() for c in chunks])
    lo, hi = yb.min(), yb.max()
    yn = (yb - lo) / (hi - lo)

    def crossing(level):
        i = np.flatnonzero((yn[:-1] < level) & (yn[1:] >= level))
        if i.size == 0:
            return xb[np.argmin(np.abs(yn - level))]
        i = i[0]
        t = (level - yn[i]) / (yn[i + 1] - yn[i])
        return xb[i] + t * (xb[i + 1] - xb[i])

    z0 = crossing(0.5)
    w0 = (crossing(0.75) - crossing(0.25)) / (2 * math.log(3.0))
    span = np.ptp(x)
    w0 = float(np.clip(abs(w0), span / 200, span))
    return float(z0), w0


def _fit_once(x, y, p0=None):
    """Least-squares (z_c, w, cov, rms) or FitError."""
    from scipy.optimize import OptimizeWarning, curve_fit

    z0, w0 = _start(x, y) if p0 is None else p0
    best = None
    for scale in (1.0, 0.3, 3.0):  # a few starting widths; keep the lowest residual
        with warnings.catch_warnings():
            warnings.simplefilter("error", OptimizeWarning)
            warnings.simplefilter("ignore", RuntimeWarning)
            try:
                p, cov = curve_fit(logistic, x, y, p0=(z0, w0 * scale), maxfev=5000)
            except (RuntimeError, OptimizeWarning, ValueError):
                continue
        sse = float(np.sum((y - logistic(x, *p)) ** 2))
        if best is None or sse < best[2]:
            best = (p, cov, sse)
    if best is None:
        order = np.argsort(x, kind="stable")
        high = y[order] >= 0.5 * (y.min() + y.max())
        if np.all(high[np.argmax(high) :]):  # every low point at smaller x than every high one
            k = np.argmax(high)
            raise FitError(
                f"y steps from {y[order][k - 1]:.3g} to {y[order][k]:.3g} between x = "
                f"{x[order][k - 1]:.4g} and {x[order][k]:.4g} with no point in between: the "
                "transition is sharper than the x sampling and W is not constrained; "
                "treat it as a jump (detect_jumps)"
            )
        raise FitError(
            f"logistic fit did not converge on {len(x)} points (start Z_c = {z0:.4g}, "
            f"W = {w0:.4g}); check that y rises from ~0 to ~1 across the x range"
        )
    (z_c, w), cov, sse = best
    if w <= 0:
        raise FitError(f"logistic fit gave W = {w:.3g} <= 0: y decreases with x; the fit expects y rising from 0 to 1")
    if not (x.min() <= z_c <= x.max()):
        raise FitError(
            f"fitted Z_c = {z_c:.4g} lies outside the sampled x range "
            f"[{x.min():.4g}, {x.max():.4g}]; sample x across the transition"
        )
    inside = int(np.sum(np.abs(x - z_c) <= 3 * w))
    if inside < 3:
        raise FitError(
            f"only {inside} points lie within 3 W of Z_c = {z_c:.4g} (W = {w:.3g}): the "
            "transition is sharper than the x sampling and W is not constrained; "
            "treat it as a jump (detect_jumps)"
        )
    if not np.all(np.isfinite(cov)) or cov[0, 0] <= 0 or cov[1, 1] <= 0:
        raise FitError(
            f"logistic fit on {len(x)} points has no finite covariance; W and Z_c are not constrained by these data"
        )
    return float(z_c), float(w), np.asarray(cov), math.sqrt(sse / len(x))


def _sandwich(x, y, z_c, w):
    """Heteroscedasticity-consistent covariance (J'J)^-1 J' diag(r^2) J (J'J)^-1 n/(n-2)."""
    f = logistic(x, z_c, w)
    u = (x - z_c) / w
    g = f * (1 - f) / w
    jac = np.stack([-g, -g * u], axis=1)  # d f / d(z_c, w)
    r = y - f
    bread = np.linalg.inv(jac.T @ jac)
    meat = (jac * (r * r)[:, None]).T @ jac
    return bread @ meat @ bread * len(x) / (len(x) - 2)


def fit_logistic(x, y, groups=None, n_boot=0, seed=0, errors="sandwich") -> LogisticFit:
    """Fit y = 1 / (1 + exp(-(x - Z_c) / W)) by least squares.

    x, y: (n,) points (e.g. Z_mu and N_largest/N of every analysed configuration), finite.
    Without ``n_boot`` the uncertainties take the points as independent: ``errors="sandwich"``
    (default) allows the noise to differ from point to point (it is largest inside the
    transition for N_largest/N); ``errors="curve_fit"`` is the curve_fit covariance scaled by
    the residual variance (equal noise everywhere; too small when the noise is not equal). With
    ``n_boot > 0`` and ``groups`` (n,) labels (e.g. the sample of each point), the points of
    whole groups are resampled with replacement ``n_boot`` times and the uncertainties are the
    standard deviations of the refits (correlations within a group are then accounted for).
    Raises FitError for fewer than 3 points, constant x or y, or a fit that is not constrained.
    """
    if errors not in ("sandwich", "curve_fit"):
        raise FitError(f"errors = {errors!r}; expected 'sandwich' or 'curve_fit'")
    x = _vector("x", x)
    y = _vector("y", y, len(x))
    if len(x) < 3:
        raise FitError(f"logistic fit needs at least 3 points; got {len(x)}")
    if np.ptp(x) == 0:
        raise FitError(f"all {len(x)} x values equal {x[0]:.6g}; the fit needs x across the transition")
    if np.ptp(y) == 0:
        raise FitError(f"all {len(y)} y values equal {y[0]:.6g}; no transition to fit (sample x on both sides of it)")
    half = x <= np.median(x)
    if 0 < half.sum() < len(x) and y[half].mean() > y[~half].mean():
        raise FitError(
            f"y decreases with x (mean {y[half].mean():.3g} below the median x, "
            f"{y[~half].mean():.3g} above): the fit expects y rising from 0 to 1"
        )
    z_c, w, cov, rms = _fit_once(x, y)
    if not n_boot:
        if errors == "sandwich":
            cov = _sandwich(x, y, z_c, w)
        err = np.sqrt(np.diag(cov))
        return LogisticFit(z_c, w, float(err[0]), float(err[1]), cov, len(x), errors, rms)
    if groups is None:
        raise FitError("n_boot > 0 needs groups (the configuration or sample of each point)")
    g = np.asarray(groups)
    if g.shape != x.shape:
        raise FitError(f"groups has shape {g.shape}; expected {x.shape} (one label per point)")
    labels, inv = np.unique(g, return_inverse=True)
    if len(labels) < 3:
        raise FitError(f"bootstrap over groups needs at least 3 groups; got {len(labels)}")
    members = [np.flatnonzero(inv == i) for i in range(len(labels))]
    rng = np.random.default_rng(seed)
    reps, failed = [], 0
    for _ in range(int(n_boot)):
        pick = np.concatenate([members[i] for i in rng.integers(0, len(labels), len(labels))])
        try:
            xb, yb = x[pick], y[pick]
            if np.ptp(yb) == 0 or np.ptp(xb) == 0:
                raise FitError("degenerate resample")
            zb, wb, _, _ = _fit_once(xb, yb, p0=(z_c, w))
            reps.append((zb, wb))
        except FitError:
            failed += 1
    if len(reps) < max(10, 0.9 * n_boot):
        raise FitError(
            f"{failed} of {n_boot} bootstrap refits failed; the groups do not each "
            "constrain the transition: use n_boot=0 (sandwich uncertainties)"
        )
    reps = np.array(reps)
    bcov = np.cov(reps.T)
    return LogisticFit(
        z_c,
        w,
        float(np.sqrt(bcov[0, 0])),
        float(np.sqrt(bcov[1, 1])),
        bcov,
        len(x),
        "bootstrap",
        rms,
        len(labels),
        int(n_boot),
        failed,
    )


def collapse(x, z_c, w):
    """Scaling variable (x - z_c) / w, elementwise; w > 0."""
    if not w > 0:
        raise FitError(f"collapse needs W > 0; got {w!r}")
    return (np.asarray(x, dtype=np.float64) - z_c) / w
