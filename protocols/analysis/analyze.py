"""``jamjax analyze DIR``: the paper's fits and figures from a run directory (docs/analysis.md).

A run directory holds ``steps.csv``, ``summary.json`` (key ``protocol``: "aqs", "finite-rate" or
"quasi-static") and optionally ``trajectory.h5`` with ``cluster_label`` (S, F, N); a multi-rate
directory holds ``index.json`` = {"protocol": "finite-rate", "runs": [{"shear_rate",
"effective_rate", "dir"}, ...]}. Writes ``analysis.json`` and PNG figures next to the input (one
set per run, and a combined set at the top of a multi-rate directory).

This module reads runs and computes the numbers of one run; ``protocols.analysis.analyze_series`` the
multi-rate ones (W per rate, W(gdot) over ``analysis.w_fit_rates``); ``protocols.analysis.analyze_figures``
draws them. :func:`compute` gives both without writing anything (the notebooks use it).
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib

import numpy as np

from protocols.analysis import analyze_binned as binned
from protocols.framework.outputs import read_steps, write_summary

X_COLUMN = {"aqs": "z_nr", "finite-rate": "z_mu", "quasi-static": "z_mu"}
X_LABEL = {"z_nr": "$Z_{NR}$", "z_mu": "$Z_\\mu$"}
ISOSTATIC = {"z_nr": 4.0, "z_mu": 3.0}  # Z_NR = 2 D, Z_mu = D + 1 in D = 2
Y_COLUMN = "largest_cluster_fraction"
JUMP_PROTOCOLS = ("aqs", "quasi-static")
MIN_BOOT_SAMPLES = 5  # bootstrap over samples from this many samples on
DEFAULT_JUMP_HALF_WIDTH = 0.05  # window half-width around a jump when no W is measured


class AnalyzeError(ValueError):
    """A run directory that cannot be analysed; the message names the file and the fix."""


@dataclasses.dataclass
class Run:
    """One run directory, read: rows with finite x and y, and its fits once done.

    sample, step, x, y, p_inf: the analysed rows (x defined: at least one non-rattler);
    cols: every column of steps.csv, all rows; scene: the run's resolved scene (dict) or None;
    n_particles: N or None; kn: the normal stiffness of a frictional run (units), else None.
    """

    dir: pathlib.Path
    protocol: str
    x_name: str
    rate: float | None
    label: str
    sample: np.ndarray
    step: np.ndarray
    x: np.ndarray
    y: np.ndarray
    p_inf: np.ndarray | None
    strain_all: np.ndarray
    pressure_all: np.ndarray
    n_rows: int
    fit: "rigidity.fits.LogisticFit | None" = None  # noqa: F821  (imported lazily)
    windows: dict | None = None
    cols: dict = dataclasses.field(default_factory=dict)
    scene: dict | None = None
    n_particles: int | None = None
    kn: float | None = None
    nominal_rate: float | None = None
    n_undefined: int = 0


@dataclasses.dataclass
class Analysis:
    """What :func:`compute` found: the runs, their results, and the multi-rate results (or None)."""

    dir: pathlib.Path
    runs: list[Run]
    results: list[dict]
    series: dict | None = None


def compute(path, s_min=2, n_boot=200, half_width=None, w_fit_rates=None) -> Analysis:
    """Analyse a run or multi-rate directory in memory (nothing written)."""
    d = pathlib.Path(path)
    if not d.is_dir():
        raise AnalyzeError(f"{d}: no such directory")
    if (d / "index.json").exists():
        from protocols.analysis import analyze_series

        return analyze_series.compute(d, s_min, n_boot, half_width, w_fit_rates)
    run = load_run(d)
    return Analysis(d, [run], [analyze_run(run, s_min, n_boot, half_width)])


def analyze(path, s_min=2, n_boot=200, half_width=None, figures=True, w_fit_rates=None) -> dict:
    """Analyse a run or multi-rate directory; write analysis.json (per run and at the top) and the
    figures; returns the top analysis.json content (plus its path under "analysis")."""
    a = compute(path, s_min, n_boot, half_width, w_fit_rates)
    from protocols.analysis import analyze_figures

    if a.series is None:
        if figures:
            a.results[0]["figures"] = analyze_figures.save(a.runs, a.results, a.dir)
        return write(a.dir, a.results[0])
    for run, r in zip(a.runs, a.results):
        if figures:
            r["figures"] = analyze_figures.save([run], [r], run.dir)
        write(run.dir, r)
    if figures:
        a.series["figures"] = analyze_figures.save(a.runs, a.results, a.dir, a.series)
    return write(a.dir, a.series)


def read_scene(d) -> dict | None:
    """The resolved scene of run directory ``d``: summary.json's "scene" when it is a table, else the
    TOML in trajectory.h5's ``scene`` attribute; None when neither is there."""
    d = pathlib.Path(d)
    s = _read_json(d / "summary.json").get("scene") if (d / "summary.json").exists() else None
    if isinstance(s, dict):
        return s
    if (d / "trajectory.h5").exists():
        import tomllib

        import h5py

        try:
            with h5py.File(d / "trajectory.h5") as f:
                text = f.attrs.get("scene")
        except OSError:
            return None
        if text is not None:
            try:
                return tomllib.loads(text.decode() if isinstance(text, bytes) else str(text))
            except tomllib.TOMLDecodeError:
                return None
    return None


def load_run(d, rate=None, label=None, nominal=None) -> Run:
    """Read ``d/summary.json`` and ``d/steps.csv``; keep the rows with finite x and y where x is
    defined (rows whose every particle is a rattler carry x = 0 by convention and are left out)."""
    d = pathlib.Path(d)
    if not (d / "steps.csv").exists():
        raise AnalyzeError(f"{d}: no steps.csv (nor index.json); expected a run directory written by `jamjax run`")
    if not (d / "summary.json").exists():
        raise AnalyzeError(f"{d}: no summary.json; the protocol of the run is unknown")
    summary = _read_json(d / "summary.json")
    protocol = summary.get("protocol")
    if protocol not in X_COLUMN:
        raise AnalyzeError(f"{d / 'summary.json'}: protocol = {protocol!r}; expected one of {sorted(X_COLUMN)}")
    try:
        cols = read_steps(d / "steps.csv")
    except (ValueError, StopIteration) as e:
        raise AnalyzeError(f"{d / 'steps.csv'}: not a steps table ({e or 'empty file'})") from None
    x_name = X_COLUMN[protocol]
    missing = [c for c in ("sample", "step", "strain", x_name, Y_COLUMN) if c not in cols]
    if missing:
        raise AnalyzeError(
            f"{d / 'steps.csv'}: no column {', '.join(missing)} (a {protocol} run needs "
            f"sample, step, strain, {x_name}, {Y_COLUMN})"
        )
    scene = read_scene(d)
    n = summary.get("n") or (scene or {}).get("system", {}).get("n")
    ok = np.isfinite(cols[x_name]) & np.isfinite(cols[Y_COLUMN])
    keep = binned.defined_rows(cols, x_name, n)
    undefined = ok & ~keep
    if rate is None:
        rate = summary.get("shear_rate")
    if nominal is None:
        nominal = summary.get("nominal_shear_rate", rate)
    kn = None
    if protocol != "aqs":
        kn = float((scene or {}).get("mechanics", {}).get("kn", 2.0))  # the schema's default
    pressure = cols.get("pressure", np.full(len(ok), np.nan))
    return Run(
        d,
        protocol,
        x_name,
        None if rate is None else float(rate),
        label or (f"$\\dot\\gamma$ = {rate:.3g}" if rate is not None else protocol),
        cols["sample"][keep].astype(np.int64),
        cols["step"][keep].astype(np.int64),
        cols[x_name][keep],
        cols[Y_COLUMN][keep],
        cols["p_inf"][keep] if "p_inf" in cols else None,
        cols["strain"],
        pressure,
        len(ok),
        cols=cols,
        scene=scene,
        n_particles=None if not n else int(n),
        kn=kn,
        nominal_rate=None if nominal is None else float(nominal),
        n_undefined=int(undefined.sum()),
    )


def _read_json(path) -> dict:
    try:
        v = json.loads(pathlib.Path(path).read_text())
    except json.JSONDecodeError as e:
        raise AnalyzeError(f"{path}: not JSON ({e})") from None
    if not isinstance(v, dict):
        raise AnalyzeError(f"{path}: expected a JSON object, got {type(v).__name__}")
    return v


def analyze_run(run: Run, s_min=2, n_boot=200, half_width=None) -> dict:
    """The analysis.json content of one run (docs/analysis.md, Output)."""
    out = {
        "dir": str(run.dir),
        "protocol": run.protocol,
        "x": run.x_name,
        "y": Y_COLUMN,
        "shear_rate": run.rate,
        "n_rows": run.n_rows,
        "n_points": int(run.x.size),
        "n_dropped": run.n_rows - int(run.x.size),
        "n_undefined_x": run.n_undefined,
        "n_samples": int(np.unique(run.sample).size),
    }
    out["logistic"] = _logistic(run, n_boot)
    jumps = None
    if run.protocol in JUMP_PROTOCOLS:
        out["jumps"] = jumps = _jumps(run)
    out["transition"] = _transition(run, out["logistic"], jumps)
    if run.fit is not None and out["transition"]["method"] == "logistic":
        z_c, h, how = run.fit.z_c, 2 * run.fit.w, "Z_c and 2 W of the logistic fit"
    elif jumps and jumps.get("n_discontinuous"):
        z_c, h, how = jumps["x_after_median"], DEFAULT_JUMP_HALF_WIDTH, "median x after the jumps"
    else:
        z_c = h = how = None
    if half_width is not None and z_c is not None:
        h, how = float(half_width), f"centre: {how}; half-width given"
    out["cluster_sizes"] = _cluster_windows(run, z_c, h, how, s_min)
    defined = _defined(run)
    out["pressure"] = binned.pressure(run.strain_all, run.pressure_all)
    out["forces"] = binned.forces(run.cols, run.x_name, defined, run.kn)
    out["redundant_fraction"] = binned.redundant_fraction(run.cols, run.x_name, defined)
    return out


def _defined(run: Run) -> np.ndarray:
    return binned.defined_rows(run.cols, run.x_name, run.n_particles)


def _logistic(run: Run, n_boot) -> dict:
    from rigidity import fits

    try:
        cf = fits.fit_logistic(run.x, run.y)
    except fits.FitError as e:
        return {"error": str(e)}
    res = cf
    boot_note = None
    n_samples = np.unique(run.sample).size
    if n_boot and n_samples >= MIN_BOOT_SAMPLES:
        try:
            res = fits.fit_logistic(run.x, run.y, groups=run.sample, n_boot=n_boot)
        except fits.FitError as e:
            boot_note = f"bootstrap failed ({e}); sandwich errors (independent points), a lower bound"
    else:
        boot_note = (
            f"{n_samples} samples (< {MIN_BOOT_SAMPLES}) or n_boot = 0: sandwich errors, which treat "
            "the correlated steps of one sample as independent and are a lower bound"
        )
    run.fit = res
    d = res.to_dict()
    d.pop("cov")
    d["independent_points"] = {"method": cf.method, "z_c_err": cf.z_c_err, "w_err": cf.w_err}
    if boot_note:
        d["note"] = boot_note
    return d


def _transition(run: Run, logistic: dict, jumps: dict | None) -> dict:
    """Where the transition is: the jumps in AQS and quasi-static runs whenever one sample jumps
    (a logistic cannot place a step: with the jammed plateau below 1, the rattlers, it sits a few
    W below the jump), else the logistic fit."""
    if jumps and jumps.get("n_discontinuous"):
        n = jumps["n_discontinuous"]
        return {
            "z_c": jumps["x_after_mean"],
            "z_c_err": jumps["x_after_sem"],
            "method": "jumps",
            "note": f"mean {run.x_name} just after the jump of {n} of {len(jumps['per_sample'])} samples; "
            "W is below the strain step (discontinuous)",
        }
    if "z_c" in logistic:
        return {
            "z_c": logistic["z_c"],
            "z_c_err": logistic["z_c_err"],
            "w": logistic["w"],
            "w_err": logistic["w_err"],
            "method": "logistic",
            "errors": logistic["method"],
            "n_boot": logistic.get("n_boot", 0),
        }
    return {"z_c": None, "method": None, "note": logistic.get("error", "no fit and no jump")}


def _jumps(run: Run) -> dict:
    from rigidity import fits

    # the unjammed rows (x undefined) belong to a sample's path: the jump starts from one of them
    c = run.cols
    ok = np.isfinite(c[Y_COLUMN]) & np.isfinite(c[run.x_name])
    try:
        js = fits.detect_jumps(c["sample"][ok], c["step"][ok], c[run.x_name][ok], c[Y_COLUMN][ok])
    except fits.FitError as e:
        return {"error": str(e)}
    disc = [j for j in js if j.discontinuous]
    xa = np.array([j.x_after for j in disc])
    return {
        "threshold": 0.5,
        "per_sample": [j.to_dict() for j in js],
        "n_discontinuous": len(disc),
        "x_after_mean": float(xa.mean()) if disc else None,
        "x_after_sem": float(xa.std(ddof=1) / math.sqrt(len(xa))) if len(disc) > 1 else None,
        "x_after_median": float(np.median(xa)) if disc else None,
        "x_before_mean": float(np.mean([j.x_before for j in disc])) if disc else None,
        "jump_mean": float(np.mean([j.jump for j in disc])) if disc else None,
    }


def _cluster_windows(run: Run, z_c, h, how, s_min) -> dict:
    from rigidity import fits

    path = run.dir / "trajectory.h5"
    if z_c is None:
        return {"skipped": "no transition located (no logistic fit, no jump): windows undefined"}
    if not path.exists():
        return {"skipped": f"no {path.name}: cluster-size distributions not computed"}
    import h5py

    with h5py.File(path) as f:
        if "cluster_label" not in f:
            return {"skipped": f"{path.name} has no cluster_label: cluster-size distributions not computed"}
        if "saved_steps" not in f:
            raise AnalyzeError(f"{path}: cluster_label without saved_steps; cannot match frames to steps.csv")
        saved = f["saved_steps"][:]
        labels = f["cluster_label"][:]
    if labels.ndim != 3 or labels.shape[1] != saved.shape[0]:
        raise AnalyzeError(f"{path}: cluster_label has shape {labels.shape}; expected (S, {saved.shape[0]}, N)")
    where = {(int(s), int(t)): v for s, t, v in zip(run.sample, run.step, run.x)}
    sizes, xs = [], []
    for s in range(labels.shape[0]):
        for f_, t in enumerate(saved):
            v = where.get((s, int(t)))
            if v is not None:
                sizes.append(fits.cluster_sizes(labels[s, f_]))
                xs.append(v)
    if not sizes:
        return {"skipped": f"no frame of {path.name} matches an analysed (sample, step) of steps.csv"}
    out = fits.window_distributions(sizes, np.array(xs), z_c, h, s_min, giant=labels.shape[2] / 2)
    out["centre"] = how
    out["n_particles"] = int(labels.shape[2])
    out["power_law_rule"] = (
        f"an exponent only for >= {fits.MIN_CLUSTERS} clusters spanning >= {fits.MIN_DECADES} decades of s above s_min"
    )
    run.windows = out
    return out


def write(d, result) -> dict:
    """Write ``d/analysis.json`` (NaN as null); returns ``result`` with its path under "analysis"."""
    path = pathlib.Path(d) / "analysis.json"
    write_summary(path, _clean(result))
    result["analysis"] = str(path)
    return result


def _clean(v):
    if isinstance(v, dict):
        return {k: _clean(u) for k, u in v.items() if k != "analysis"}
    if isinstance(v, (list, tuple)):
        return [_clean(u) for u in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v
