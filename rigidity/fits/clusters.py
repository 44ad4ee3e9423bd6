"""Cluster-size distributions in three windows of x around Z_c, with a maximum-likelihood power-law
exponent where the sizes span enough decades."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ._records import FitError, _Record, _vector

#: Windows of the control variable, before / across / after the transition (see window_masks).
WINDOWS = ("before", "across", "after")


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
