"""W(gdot): the width of the transition against the shear rate, W = A gdot^beta."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ._records import FitError, _Record, _vector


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
