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

Modules: :mod:`~rigidity.fits.logistic`, :mod:`~rigidity.fits.power_law`,
:mod:`~rigidity.fits.clusters`, :mod:`~rigidity.fits.jumps`; :mod:`~rigidity.fits._records`
(FitError, the records).
"""

from ._records import FitError
from .clusters import (
    MIN_CLUSTERS,
    MIN_DECADES,
    WINDOWS,
    Histogram,
    PowerLawMLE,
    cluster_sizes,
    log_binned_histogram,
    power_law_mle,
    power_law_support,
    window_distributions,
    window_masks,
)
from .jumps import Jump, detect_jumps
from .logistic import LogisticFit, collapse, fit_logistic, logistic
from .power_law import PowerLawFit, fit_power_law

__all__ = [
    "FitError",
    "Histogram",
    "Jump",
    "LogisticFit",
    "MIN_CLUSTERS",
    "MIN_DECADES",
    "PowerLawFit",
    "PowerLawMLE",
    "WINDOWS",
    "cluster_sizes",
    "collapse",
    "detect_jumps",
    "fit_logistic",
    "fit_power_law",
    "log_binned_histogram",
    "logistic",
    "power_law_mle",
    "power_law_support",
    "window_distributions",
    "window_masks",
]
