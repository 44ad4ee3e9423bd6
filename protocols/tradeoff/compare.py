"""Errors of a run against the reference: the series up to the first plastic event, the jamming
strain and the first plastic event, the mean stress past jamming (:func:`compare`)."""

from __future__ import annotations

import math

import numpy as np


# -- errors against the reference ----------------------------------------------------------------
def _per_sample(steps: dict, b: int, col: str):
    s = np.asarray(steps["sample"])
    k = s == b
    return np.asarray(steps["strain"])[k], np.asarray(steps[col])[k]


def _first(strain, mask):
    i = np.flatnonzero(mask)
    return float(strain[i[0]]) if i.size else math.nan


def _events(steps: dict, b: int, kind: str, sigma_scale: float):
    g, sig = _per_sample(steps, b, "shear_stress")
    if kind == "aqs":
        jam = _first(g, np.asarray(_per_sample(steps, b, "jammed")[1]) > 0)
    else:
        jam = _first(g, _per_sample(steps, b, "largest_cluster_fraction")[1] > 0.5)
    drop = np.zeros_like(sig, bool)
    drop[1:] = (sig[1:] < sig[:-1] - 0.01 * sigma_scale) & (g[1:] > (jam if math.isfinite(jam) else np.inf))
    return jam, _first(g, drop)


SERIES = [
    ("pressure", "rel"),
    ("shear_stress", "rel"),
    ("z_nr", "abs"),
    ("z_mu", "abs"),
    ("largest_cluster_fraction", "abs"),
]


def compare(run: dict, ref: dict, kind: str, common: bool = False) -> dict:
    """Errors of ``run`` against ``ref`` (see the module docstring); NaN where not measurable.
    ``common``: the series only at the reference strains the run has too (a knob that changes the
    strain step: interpolating a coarser run across a jump, e.g. the jamming step, is no error of
    the step)."""
    out = {}
    if "error" in run or "error" in ref:
        return out
    ss, sr = run["steps"], ref["steps"]
    samples = np.unique(np.asarray(ss["sample"])).astype(int)
    b_ref = int(np.unique(np.asarray(sr["sample"]))[0])
    sig_scale = float(np.max(np.abs(_per_sample(sr, b_ref, "shear_stress")[1])))
    jr, pr = _events(sr, b_ref, kind, sig_scale)
    # the series are compared up to the reference's first plastic event: past it the paths of two
    # runs that differ in round-off or tolerance part for good (avalanches are chaotic), and only
    # statistics can be compared (err_mean_shear_stress: the mean after jamming)
    window = pr if math.isfinite(pr) else np.inf
    for col, how in SERIES:
        if col not in ss or col not in sr:
            continue
        errs = []
        gr, xr = _per_sample(sr, b_ref, col)
        keep = gr < window - 1e-12
        gr, xr = gr[keep], xr[keep]
        for b in samples:
            g, x = _per_sample(ss, int(b), col)
            lo, hi = max(g.min(), gr.min()), min(g.max(), gr.max())
            k = (gr >= lo - 1e-12) & (gr <= hi + 1e-12)
            if common:
                k &= np.min(np.abs(gr[:, None] - g[None, :]), axis=1) < 1e-9
            d = np.abs(np.interp(gr[k], g, x) - xr[k])
            scale = np.max(np.abs(xr)) if how == "rel" else 1.0
            errs.append(float(np.max(d) / scale) if d.size and scale > 0 else math.nan)
        out[f"err_{col}"] = float(np.max(errs))
    gr, xr = _per_sample(sr, b_ref, "shear_stress")
    m_ref = float(np.mean(xr[gr >= jr])) if math.isfinite(jr) else math.nan
    means = []
    for b in samples:
        g, x = _per_sample(ss, int(b), "shear_stress")
        means.append(
            abs(float(np.mean(x[g >= jr])) - m_ref) / sig_scale if math.isfinite(jr) and np.any(g >= jr) else math.nan
        )
    out["err_mean_shear_stress"] = float(np.max(means))
    jam, plast = [], []
    for b in samples:
        j, p = _events(ss, int(b), kind, sig_scale)
        jam.append(
            abs(j - jr)
            if math.isfinite(j) and math.isfinite(jr)
            else (0.0 if not (math.isfinite(j) or math.isfinite(jr)) else math.inf)
        )
        plast.append(
            abs(p - pr)
            if math.isfinite(p) and math.isfinite(pr)
            else (0.0 if not (math.isfinite(p) or math.isfinite(pr)) else math.inf)
        )
    out.update(
        err_jamming_strain=float(np.max(jam)),
        err_first_plastic=float(np.max(plast)),
        ref_jamming_strain=jr,
        ref_first_plastic=pr,
    )
    return out
