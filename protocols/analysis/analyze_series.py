"""A multi-rate directory (``index.json``, ``rate_*/``): Z_c and W per rate with bootstrap errors,
W = A gdot^beta over the rates chosen by ``analysis.w_fit_rates``, the weighted mean of Z_c
(docs/analysis.md, "W against the rate")."""

from __future__ import annotations

import math

import numpy as np

from protocols.analysis.analyze import Analysis, AnalyzeError, _read_json, analyze_run, load_run

MIN_LINE_RATES = 3  # W(gdot) is drawn as a line only through at least this many rates
RATE_RTOL = 1e-6  # a w_fit_rates entry names a rate when they agree to this relative tolerance


def compute(d, s_min=2, n_boot=200, half_width=None, w_fit_rates=None) -> Analysis:
    """Analyse every run of ``d/index.json`` and the rates together (nothing written)."""
    index = _read_json(d / "index.json")
    entries = index.get("runs")
    if not entries:
        raise AnalyzeError(
            f"{d / 'index.json'}: no 'runs' list; expected "
            '{"protocol": ..., "runs": [{"shear_rate", "effective_rate", "dir"}, ...]}'
        )
    runs, results = [], []
    for e in entries:
        if "dir" not in e:
            raise AnalyzeError(f"{d / 'index.json'}: run entry {e} has no 'dir'")
        rate = e.get("effective_rate", e.get("shear_rate"))
        run = load_run(d / e["dir"], rate=rate, nominal=e.get("shear_rate", rate))
        r = analyze_run(run, s_min, n_boot, half_width)
        r["shear_rate_nominal"] = e.get("shear_rate")
        runs.append(run)
        results.append(r)
    out = {
        "protocol": index.get("protocol"),
        "runs": results,
        "per_rate": [_per_rate(r, res) for r, res in zip(runs, results)],
    }
    setting, source = _w_fit_setting(runs, w_fit_rates)
    out["w_fit_rates"] = {"setting": setting, "source": source}
    fitted = [r for r in runs if r.fit is not None and r.rate is not None]
    chosen, unmatched = select_rates(fitted, setting)
    out["w_fit_rates"].update(
        used=[r.nominal_rate for r in chosen], effective=[r.rate for r in chosen], not_fitted=unmatched
    )
    out["w_vs_rate"] = w_power_law(chosen)
    if len(fitted) >= 2:
        z = np.array([r.fit.z_c for r in fitted])
        wt = 1 / np.array([r.fit.z_c_err for r in fitted]) ** 2
        zm = float(np.sum(wt * z) / wt.sum())
        out["z_c_weighted_mean"] = {
            "z_c": zm,
            "z_c_err": float(1 / math.sqrt(wt.sum())),
            "chi2_dof": float(np.sum(wt * (z - zm) ** 2) / (len(z) - 1)),
            "n_rates": len(fitted),
        }
    return Analysis(d, runs, results, out)


def _per_rate(run, res) -> dict:
    lg = res["logistic"]
    row = {"shear_rate": run.rate, "shear_rate_nominal": run.nominal_rate, "n_samples": res["n_samples"]}
    if "z_c" in lg:
        row.update({k: lg[k] for k in ("z_c", "z_c_err", "w", "w_err", "method", "n_boot", "n_boot_failed")})
    else:
        row["error"] = lg["error"]
    return row


def _w_fit_setting(runs, override):
    """The rates whose W enter the power law: ``override`` if given, else the runs' resolved scene
    ``analysis.w_fit_rates`` ([] = every rate). Returns (list, where it came from)."""
    if override is not None:
        return [float(v) for v in override], "given"
    for r in runs:
        v = ((r.scene or {}).get("analysis") or {}).get("w_fit_rates")
        if v is not None:
            v = [v] if isinstance(v, (int, float)) else list(v)
            return [float(u) for u in v], f"{r.dir.name}: scene analysis.w_fit_rates"
    return [], "default (no scene with analysis.w_fit_rates found): every rate"


def select_rates(runs, setting):
    """The runs whose nominal rate (effective rate when none) is in ``setting`` ([] = all), and the
    entries of ``setting`` that match no run with a logistic fit."""
    if not setting:
        return list(runs), []

    def rate(r):
        return r.nominal_rate if r.nominal_rate is not None else r.rate

    chosen = [r for r in runs if any(math.isclose(rate(r), s, rel_tol=RATE_RTOL) for s in setting)]
    unmatched = [s for s in setting if not any(math.isclose(rate(r), s, rel_tol=RATE_RTOL) for r in runs)]
    return chosen, unmatched


def w_power_law(runs) -> dict:
    """W = A gdot^beta through the W of ``runs`` (weighted by their errors), or {"error": reason}."""
    from rigidity import fits

    if len(runs) < 2:
        return {"error": f"{len(runs)} selected rate(s) with a logistic fit; W(rate) needs at least 2"}
    try:
        law = fits.fit_power_law([r.rate for r in runs], [r.fit.w for r in runs], [r.fit.w_err for r in runs])
    except fits.FitError as e:
        return {"error": str(e)}
    out = law.to_dict()
    out["rates"] = [r.rate for r in runs]
    out["draw_line"] = len(runs) >= MIN_LINE_RATES
    return out
