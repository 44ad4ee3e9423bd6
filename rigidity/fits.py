"""Fits of the rigidity transition (conventions and caveats in docs/analysis.md).

NumPy/SciPy only. Everything takes plain arrays and returns frozen records with ``to_dict()``:

- :func:`fit_logistic`: y = 1 / (1 + exp(-(x - Z_c) / W)) for y = N_largest/N against
  x = Z_mu (or Z_NR), with sandwich, curve_fit or bootstrap (over samples) uncertainties.
- :func:`fit_power_law`: W = A gdot^beta, a straight line in log-log.
- :func:`collapse`: the scaling variable (x - Z_c) / W.
- :func:`cluster_sizes`, :func:`log_binned_histogram`, :func:`power_law_mle`,
  :func:`window_masks`, :func:`window_distributions`, :func:`power_law_support`: cluster-size
  distributions in three windows of x, with a maximum-likelihood power-law exponent where the
  sizes span enough decades.
- :func:`detect_jumps`: per sample, the largest rise of y between consecutive saved steps.

Data that cannot constrain a fit raise :class:`FitError` with the reason, never a silent value.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np

from ._checks import RigidityError

#: Windows of the control variable, before / across / after the transition (see window_masks).
WINDOWS = ("before", "across", "after")


class FitError(RigidityError):
    """The data cannot constrain the fit; the message says why and what to do."""


def _vector(name, value, n=None):
    a = np.asarray(value, dtype=np.float64)
    if a.ndim != 1:
        raise FitError(f"{name} has shape {a.shape}; expected a 1-d array")
    if n is not None and a.shape[0] != n:
        raise FitError(f"{name} has {a.shape[0]} values; expected {n} (one per point)")
    if not np.all(np.isfinite(a)):
        raise FitError(f"{name} holds {int(np.sum(~np.isfinite(a)))} non-finite values; drop them first")
    return a


class _Record:
    def to_dict(self) -> dict:
        """JSON-ready dict (NaN becomes None, arrays become lists)."""

        def clean(v):
            if isinstance(v, np.ndarray):
                return [clean(u) for u in v.tolist()]
            if isinstance(v, (list, tuple)):
                return [clean(u) for u in v]
            if isinstance(v, (float, np.floating)):
                return None if not math.isfinite(v) else float(v)
            if isinstance(v, np.integer):
                return int(v)
            if isinstance(v, _Record):
                return v.to_dict()
            return v

        return {f.name: clean(getattr(self, f.name)) for f in dataclasses.fields(self)}


# ---------------------------------------------------------------- logistic fit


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


# ---------------------------------------------------------------- W(gdot)


@dataclasses.dataclass(frozen=True)
class PowerLawFit(_Record):
    """W = a rate^beta fitted as log W = log a + beta log rate.

    a, beta and their standard uncertainties a_err, beta_err (NaN with two rates: a line
    through two points has no uncertainty estimate); n_rates; weighted: whether the W
    uncertainties weighted the fit (then the errors are propagated from them, absolute);
    chi2_dof: reduced chi-square (NaN with two rates); note: a sentence on what the errors mean.
    """

    a: float
    beta: float
    a_err: float
    beta_err: float
    n_rates: int
    weighted: bool
    chi2_dof: float
    note: str

    def __call__(self, rate):
        return self.a * np.asarray(rate, dtype=np.float64) ** self.beta


def fit_power_law(rate, w, w_err=None) -> PowerLawFit:
    """Fit W = A rate^beta by linear least squares in log-log.

    rate, w: (m,) positive, at least 2 distinct rates. w_err: (m,) positive standard errors of W,
    optional; with them each point is weighted by 1/sigma_log^2, sigma_log = w_err / w, and the
    parameter errors are propagated from w_err (absolute); without them the errors come from
    the scatter about the line. Two rates give the line through both points and NaN errors.
    """
    r = _vector("rate", rate)
    wv = _vector("w", w, len(r))
    if len(r) < 2:
        raise FitError(f"W(rate) needs at least 2 rates; got {len(r)}")
    if np.any(r <= 0) or np.any(wv <= 0):
        raise FitError(f"rates and widths must be positive; got rate {r.tolist()}, W {wv.tolist()}")
    if len(np.unique(r)) < 2:
        raise FitError(f"W(rate) needs at least 2 distinct rates; got {np.unique(r).tolist()}")
    lx, ly = np.log(r), np.log(wv)
    if w_err is not None:
        e = _vector("w_err", w_err, len(r))
        if np.any(e <= 0):
            raise FitError(f"w_err must be positive; got {e.tolist()}")
        sig = e / wv
    else:
        sig = np.ones_like(lx)
    A = np.stack([np.ones_like(lx), lx], axis=1) / sig[:, None]
    b = ly / sig
    coef, *_ = np.linalg.lstsq(A, b, rcond=None)
    log_a, beta = coef
    a = math.exp(log_a)
    m = len(r)
    if m == 2:
        return PowerLawFit(
            a,
            float(beta),
            math.nan,
            math.nan,
            2,
            w_err is not None,
            math.nan,
            "two rates: the exponent is the slope through both points; no uncertainty estimate",
        )
    cov = np.linalg.inv(A.T @ A)
    chi2 = float(np.sum((A @ coef - b) ** 2))
    chi2_dof = chi2 / (m - 2)
    if w_err is None:
        cov = cov * chi2_dof
        note = "errors from the scatter about the line (m - 2 degrees of freedom)"
    else:
        note = "errors propagated from the W uncertainties (absolute); compare chi2_dof with 1"
    return PowerLawFit(
        a, float(beta), a * math.sqrt(cov[0, 0]), math.sqrt(cov[1, 1]), m, w_err is not None, chi2_dof, note
    )


# ---------------------------------------------------------------- cluster sizes


def cluster_sizes(labels) -> np.ndarray:
    """Sizes (C,) of the clusters of one frame from per-particle labels (N,), -1 = in none."""
    lab = np.asarray(labels)
    if lab.ndim != 1:
        raise FitError(f"labels has shape {lab.shape}; expected (N,) for one frame")
    lab = lab[lab >= 0].astype(np.int64)
    counts = np.bincount(lab) if lab.size else np.zeros(0, np.int64)
    return counts[counts > 0]


@dataclasses.dataclass(frozen=True)
class Histogram(_Record):
    """Log-binned histogram of integer sizes.

    edges: (B+1,) integer bin edges, bin i holds sizes in [edges[i], edges[i+1]);
    centers: (B,) geometric centres; counts: (B,) clusters per bin;
    density: (B,) counts / (width * total), width = integers in the bin, so density estimates
    P(s) (sum over all s = 1); n: total clusters counted.
    """

    edges: np.ndarray
    centers: np.ndarray
    counts: np.ndarray
    density: np.ndarray
    n: int


def log_binned_histogram(sizes, bins_per_decade=5, s_min=1) -> Histogram:
    """Histogram of integer ``sizes`` >= s_min in logarithmic bins with integer edges."""
    s = _vector("sizes", sizes)
    if bins_per_decade < 1:
        raise FitError(f"bins_per_decade = {bins_per_decade}; need >= 1")
    if s_min < 1:
        raise FitError(f"s_min = {s_min}; cluster sizes start at 1")
    s = s[s >= s_min]
    if s.size == 0:
        raise FitError(f"no sizes >= s_min = {s_min}; nothing to histogram")
    top = s.max() + 1
    nb = max(1, int(math.ceil(bins_per_decade * math.log10(top / s_min))))
    edges = np.unique(np.floor(np.logspace(math.log10(s_min), math.log10(top), nb + 1)).astype(np.int64))
    edges[-1] = max(edges[-1], int(top))
    counts = np.histogram(s, bins=edges)[0]
    width = np.diff(edges)
    centers = np.sqrt(edges[:-1] * (edges[1:] - 1.0).clip(min=edges[:-1]))
    return Histogram(edges, centers, counts, counts / (width * s.size), int(s.size))


@dataclasses.dataclass(frozen=True)
class PowerLawMLE(_Record):
    """Maximum-likelihood exponent of a discrete power law P(s) ~ s^-alpha for s >= s_min.

    alpha, alpha_err (standard error), n (sizes >= s_min used), s_min, method ("approx":
    Clauset, Shalizi & Newman 2009 eq. 3.7; "exact": the zeta-normalised likelihood maximised).
    """

    alpha: float
    alpha_err: float
    n: int
    s_min: int
    method: str


def power_law_mle(sizes, s_min, method="approx") -> PowerLawMLE:
    """Power-law exponent of the integer ``sizes`` >= ``s_min`` by maximum likelihood.

    method "approx": alpha = 1 + n / sum ln(s / (s_min - 1/2)), error (alpha - 1) / sqrt(n)
    (Clauset, Shalizi & Newman 2009, eqs. 3.7 and 3.2; good to about 1 % for s_min >~ 6, biased
    for smaller s_min). method "exact": maximise -n ln zeta(alpha, s_min) - alpha sum ln s
    (Hurwitz zeta), error 1 / sqrt(n I(alpha)) from the curvature of the log-likelihood.
    Both assume a pure power law above s_min: the cut-off of a finite system is not modelled.
    """
    s = _vector("sizes", sizes)
    if method not in ("approx", "exact"):
        raise FitError(f"method = {method!r}; expected 'approx' or 'exact'")
    if s_min < 1 or int(s_min) != s_min:
        raise FitError(f"s_min = {s_min!r}; need an integer >= 1")
    s_min = int(s_min)
    if s.size and np.any(s != np.round(s)):
        raise FitError("sizes must be integers (cluster sizes in particles)")
    s = s[s >= s_min]
    n = int(s.size)
    if n < 2:
        raise FitError(f"{n} sizes >= s_min = {s_min}; the exponent needs at least 2 (lower s_min)")
    if np.all(s == s_min) and method == "exact":
        raise FitError(f"all {n} sizes equal s_min = {s_min}; the exact likelihood has no maximum")
    if method == "approx":
        alpha = 1.0 + n / float(np.sum(np.log(s / (s_min - 0.5))))
        return PowerLawMLE(alpha, (alpha - 1.0) / math.sqrt(n), n, s_min, "approx")
    from scipy.optimize import minimize_scalar
    from scipy.special import zeta

    sum_log = float(np.sum(np.log(s)))

    def nll(a):
        return n * math.log(zeta(a, s_min)) + a * sum_log

    res = minimize_scalar(nll, bounds=(1.0 + 1e-6, 20.0), method="bounded", options={"xatol": 1e-10})
    a = float(res.x)
    if a > 19.9 or a < 1.0 + 1e-5:
        raise FitError(f"exact power-law MLE ran to the bound alpha = {a:.3g}; the sizes are not a power law")
    h = 1e-4 * a
    curv = (nll(a + h) - 2 * nll(a) + nll(a - h)) / h**2
    return PowerLawMLE(a, 1.0 / math.sqrt(curv), n, s_min, "exact")


def window_masks(x, z_c, half_width) -> dict[str, np.ndarray]:
    """Boolean masks (n,) of x in the three windows: before x < z_c - h, across |x - z_c| <= h,
    after x > z_c + h (h = half_width, e.g. 2 W of the logistic fit)."""
    x = _vector("x", x)
    if not half_width > 0:
        raise FitError(f"half_width = {half_width!r}; need > 0")
    return {"before": x < z_c - half_width, "across": np.abs(x - z_c) <= half_width, "after": x > z_c + half_width}


#: a power-law exponent is fitted only to sizes spanning at least this many decades ...
MIN_DECADES = 1.5
#: ... and at least this many clusters (s >= s_min, not giant)
MIN_CLUSTERS = 50


def power_law_support(sizes, s_min, min_decades=MIN_DECADES, min_clusters=MIN_CLUSTERS) -> str | None:
    """None when the sizes >= s_min can support a power-law exponent, else the reason why not:
    fewer than ``min_clusters`` of them, or a range max/s_min under ``min_decades`` decades."""
    s = np.asarray(sizes, np.float64)
    s = s[s >= s_min]
    if s.size < min_clusters:
        return f"{s.size} clusters of s >= {s_min} (< {min_clusters}): too few for an exponent"
    decades = math.log10(s.max() / s_min)
    if decades < min_decades:
        return f"sizes span {decades:.2f} decades ({s_min} to {int(s.max())}; < {min_decades}): no power law to fit"
    return None


def window_distributions(
    frame_sizes,
    x,
    z_c,
    half_width,
    s_min=2,
    bins_per_decade=5,
    giant=None,
    min_decades=MIN_DECADES,
    min_clusters=MIN_CLUSTERS,
) -> dict:
    """Cluster sizes pooled over frames in the three windows of x.

    frame_sizes: list of F arrays of cluster sizes (one per frame); x: (F,) control variable
    of each frame. The histogram holds every cluster; the exponent fits leave out clusters
    larger than ``giant`` (e.g. N/2: at most one per frame, the system-spanning one), counted
    in "n_giant". The exponents are fitted only where :func:`power_law_support` allows (at least
    ``min_clusters`` sizes spanning ``min_decades`` decades above s_min). Returns {window:
    {"range": [lo, hi] (None: unbounded), "n_frames", "n_clusters", "n_giant", "histogram"
    (Histogram dict or None), "power_law_note" (None or why no exponent), "approx", "exact"
    (PowerLawMLE dicts, or {"error": reason})}} and "z_c", "half_width", "s_min", "giant".
    """
    x = _vector("x", x, len(frame_sizes))
    masks = window_masks(x, z_c, half_width)
    out = {
        "z_c": float(z_c),
        "half_width": float(half_width),
        "s_min": int(s_min),
        "giant": None if giant is None else float(giant),
    }
    for name in WINDOWS:
        idx = np.flatnonzero(masks[name])
        pooled = np.concatenate([np.asarray(frame_sizes[i], np.float64) for i in idx]) if idx.size else np.zeros(0)
        big = pooled > giant if giant is not None else np.zeros(pooled.shape, bool)
        lo, hi = z_c - half_width, z_c + half_width
        rng = {"before": [None, lo], "across": [lo, hi], "after": [hi, None]}[name]
        entry = {
            "range": [None if v is None else float(v) for v in rng],
            "n_frames": int(idx.size),
            "n_clusters": int(pooled.size),
            "n_giant": int(big.sum()),
        }
        try:
            entry["histogram"] = log_binned_histogram(pooled, bins_per_decade, 1).to_dict()
        except FitError as e:
            entry["histogram"] = None
            entry["histogram_error"] = str(e)
        entry["power_law_note"] = why = power_law_support(pooled[~big], s_min, min_decades, min_clusters)
        for method in ("approx", "exact"):
            try:
                if why is not None:
                    raise FitError(why)
                entry[method] = power_law_mle(pooled[~big], s_min, method).to_dict()
            except FitError as e:
                entry[method] = {"error": str(e)}
        out[name] = entry
    return out


# ---------------------------------------------------------------- jumps


@dataclasses.dataclass(frozen=True)
class Jump(_Record):
    """The largest rise of y between consecutive saved steps of one sample.

    sample; step: the first step after the rise; jump: y there minus y at the step before;
    x_before, x_after: the control variable at both steps; y_before, y_after;
    discontinuous: jump >= the detector's threshold.
    """

    sample: int
    step: int
    jump: float
    x_before: float
    x_after: float
    y_before: float
    y_after: float
    discontinuous: bool


def detect_jumps(sample, step, x, y, threshold=0.5) -> list[Jump]:
    """Per sample, the largest one-step rise of y (e.g. N_largest/N) along the saved steps.

    sample, step, x, y: (n,) rows in any order; each sample needs at least 2 steps. A rise of at
    least ``threshold`` is flagged discontinuous (default 0.5: half of the system joins the
    largest cluster within one saved step). Returns one Jump per sample, in sample order.
    """
    smp = _vector("sample", sample)
    stp = _vector("step", step, len(smp))
    x = _vector("x", x, len(smp))
    y = _vector("y", y, len(smp))
    out = []
    for b in np.unique(smp):
        i = np.flatnonzero(smp == b)
        i = i[np.argsort(stp[i], kind="stable")]
        if len(i) < 2:
            raise FitError(f"sample {int(b)} has {len(i)} analysed step; a jump needs at least 2")
        dy = np.diff(y[i])
        k = int(np.argmax(dy))
        a, c = i[k], i[k + 1]
        out.append(
            Jump(
                int(b),
                int(stp[c]),
                float(dy[k]),
                float(x[a]),
                float(x[c]),
                float(y[a]),
                float(y[c]),
                bool(dy[k] >= threshold),
            )
        )
    return out
