"""``jamjax analyze DIR``: the paper's fits and figures from a run directory (docs/analysis.md).

A run directory holds ``steps.csv``, ``summary.json`` (key ``protocol``: "aqs", "finite-rate" or
"quasi-static") and optionally ``trajectory.h5`` with ``cluster_label`` (S, F, N); a multi-rate
directory holds ``index.json`` = {"protocol": "finite-rate", "runs": [{"shear_rate",
"effective_rate", "dir"}, ...]}. Writes ``analysis.json`` and PNG figures next to the input (one
set per run, and a combined set at the top of a multi-rate directory).
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import sys

import numpy as np

from protocols.outputs import read_steps, write_summary

X_COLUMN = {"aqs": "z_nr", "finite-rate": "z_mu", "quasi-static": "z_mu"}
X_LABEL = {"z_nr": "$Z_{NR}$", "z_mu": "$Z_\\mu$"}
Y_COLUMN = "largest_cluster_fraction"
JUMP_PROTOCOLS = ("aqs", "quasi-static")
MIN_BOOT_SAMPLES = 5  # bootstrap over samples from this many samples on
DEFAULT_JUMP_HALF_WIDTH = 0.05  # window half-width around a jump when no W is measured


class AnalyzeError(ValueError):
    """A run directory that cannot be analysed; the message names the file and the fix."""


def add_parser(subparsers):
    """Add the ``analyze`` subcommand to an argparse ``subparsers`` object."""
    p = subparsers.add_parser(
        "analyze",
        help="fit the rigidity transition of a run directory and draw the paper's figures",
        description="Fit N_largest/N against Z_mu (Z_NR for AQS), W(rate), the "
        "cluster-size distributions and jumps; write DIR/analysis.json and PNG figures.",
    )
    p.add_argument(
        "dir", metavar="DIR", help="run directory (steps.csv, summary.json) or multi-rate directory (index.json)"
    )
    p.add_argument("--s-min", type=int, default=2, help="smallest cluster size in the power-law fit")
    p.add_argument(
        "--n-boot",
        type=int,
        default=200,
        help="bootstrap resamplings over samples "
        f"(used from {MIN_BOOT_SAMPLES} samples on; 0: sandwich errors, independent points)",
    )
    p.add_argument(
        "--half-width",
        type=float,
        default=None,
        help="half-width of the 'across' window in units of x (default 2 W, or 0.05 around a jump)",
    )
    p.add_argument("--no-figures", action="store_true", help="write analysis.json only")
    return p


def main(args) -> int:
    """Run the subcommand; print where the results are. Returns 0, or 2 on bad input."""
    try:
        out = analyze(
            args.dir, s_min=args.s_min, n_boot=args.n_boot, half_width=args.half_width, figures=not args.no_figures
        )
    except (ValueError, OSError) as e:
        print(f"jamjax analyze: error: {e}", file=sys.stderr)
        return 2
    print(f"analysis: {out['analysis']}")
    if out.get("figures"):
        print("figures: " + ", ".join(out["figures"].values()))
    return 0


@dataclasses.dataclass
class Run:
    """One run directory, read: rows with finite x and y, and its fits once done."""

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


def analyze(path, s_min=2, n_boot=200, half_width=None, figures=True) -> dict:
    """Analyse a run or multi-rate directory; returns the analysis.json content (plus its path)."""
    d = pathlib.Path(path)
    if not d.is_dir():
        raise AnalyzeError(f"{d}: no such directory")
    if (d / "index.json").exists():
        return _analyze_rates(d, s_min, n_boot, half_width, figures)
    run = load_run(d)
    result = _analyze_run(run, s_min, n_boot, half_width)
    if figures:
        result["figures"] = _figures([run], d, [result])
    return _write(d, result)


def load_run(d, rate=None, label=None) -> Run:
    """Read ``d/summary.json`` and ``d/steps.csv``; drop rows with NaN in x or y."""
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
    ok = np.isfinite(cols[x_name]) & np.isfinite(cols[Y_COLUMN])
    if rate is None:
        rate = summary.get("shear_rate")
    pressure = cols.get("pressure", np.full(len(ok), np.nan))
    return Run(
        d,
        protocol,
        x_name,
        None if rate is None else float(rate),
        label or (f"$\\dot\\gamma$ = {rate:.3g}" if rate is not None else protocol),
        cols["sample"][ok].astype(np.int64),
        cols["step"][ok].astype(np.int64),
        cols[x_name][ok],
        cols[Y_COLUMN][ok],
        cols["p_inf"][ok] if "p_inf" in cols else None,
        cols["strain"],
        pressure,
        len(ok),
    )


def _read_json(path) -> dict:
    try:
        v = json.loads(pathlib.Path(path).read_text())
    except json.JSONDecodeError as e:
        raise AnalyzeError(f"{path}: not JSON ({e})") from None
    if not isinstance(v, dict):
        raise AnalyzeError(f"{path}: expected a JSON object, got {type(v).__name__}")
    return v


def _analyze_run(run: Run, s_min, n_boot, half_width) -> dict:
    out = {
        "dir": str(run.dir),
        "protocol": run.protocol,
        "x": run.x_name,
        "y": Y_COLUMN,
        "shear_rate": run.rate,
        "n_rows": run.n_rows,
        "n_points": int(run.x.size),
        "n_dropped": run.n_rows - int(run.x.size),
        "n_samples": int(np.unique(run.sample).size),
    }
    out["logistic"] = _logistic(run, n_boot)
    jumps = None
    if run.protocol in JUMP_PROTOCOLS:
        out["jumps"] = jumps = _jumps(run)
    if run.fit is not None:
        z_c, h, how = run.fit.z_c, 2 * run.fit.w, "Z_c and 2 W of the logistic fit"
    elif jumps and jumps.get("n_discontinuous"):
        z_c, h, how = jumps["x_after_median"], DEFAULT_JUMP_HALF_WIDTH, "median x after the jumps"
    else:
        z_c = h = how = None
    if half_width is not None and z_c is not None:
        h, how = float(half_width), f"centre: {how}; half-width given"
    out["cluster_sizes"] = _cluster_windows(run, z_c, h, how, s_min)
    out["pressure"] = _pressure(run)
    return out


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


def _jumps(run: Run) -> dict:
    from rigidity import fits

    try:
        js = fits.detect_jumps(run.sample, run.step, run.x, run.y)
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
    run.windows = out
    return out


def _pressure(run: Run, n_bins=20) -> dict:
    ok = np.isfinite(run.pressure_all) & np.isfinite(run.strain_all)
    if not ok.any():
        return {"skipped": "no finite pressure in steps.csv"}
    g, p = run.strain_all[ok], run.pressure_all[ok]
    edges = np.linspace(g.min(), g.max(), n_bins + 1) if np.ptp(g) > 0 else np.array([g[0], g[0] + 1])
    k = np.clip(np.searchsorted(edges, g, side="right") - 1, 0, len(edges) - 2)
    n = np.bincount(k, minlength=len(edges) - 1)
    mean = np.bincount(k, p, len(edges) - 1) / np.maximum(n, 1)
    var = np.bincount(k, p * p, len(edges) - 1) / np.maximum(n, 1) - mean**2
    keep = n > 0
    return {
        "n_rows": int(ok.sum()),
        "strain_range": [float(g.min()), float(g.max())],
        "pressure_min": float(p.min()),
        "pressure_max": float(p.max()),
        "strain": (0.5 * (edges[:-1] + edges[1:]))[keep].tolist(),
        "mean": mean[keep].tolist(),
        "std": np.sqrt(np.clip(var, 0, None))[keep].tolist(),
        "n": n[keep].tolist(),
    }


def _analyze_rates(d, s_min, n_boot, half_width, figures) -> dict:
    from rigidity import fits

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
        run = load_run(d / e["dir"], rate=rate)
        r = _analyze_run(run, s_min, n_boot, half_width)
        r["shear_rate_nominal"] = e.get("shear_rate")
        if figures:
            r["figures"] = _figures([run], run.dir, [r])
        _write(run.dir, r)
        runs.append(run)
        results.append(r)
    out = {"protocol": index.get("protocol"), "runs": results}
    fitted = [(r.rate, r.fit) for r in runs if r.fit is not None and r.rate is not None]
    if len(fitted) >= 2:
        rate = np.array([f[0] for f in fitted])
        try:
            out["w_vs_rate"] = fits.fit_power_law(
                rate, [f[1].w for f in fitted], [f[1].w_err for f in fitted]
            ).to_dict()
        except fits.FitError as e:
            out["w_vs_rate"] = {"error": str(e)}
        z = np.array([f[1].z_c for f in fitted])
        wt = 1 / np.array([f[1].z_c_err for f in fitted]) ** 2
        zm = float(np.sum(wt * z) / wt.sum())
        out["z_c_weighted_mean"] = {
            "z_c": zm,
            "z_c_err": float(1 / math.sqrt(wt.sum())),
            "chi2_dof": float(np.sum(wt * (z - zm) ** 2) / (len(z) - 1)),
        }
    else:
        out["w_vs_rate"] = {"error": f"{len(fitted)} rate(s) with a logistic fit; W(rate) needs at least 2"}
    if figures:
        out["figures"] = _figures(runs, d, results, w_fit=out["w_vs_rate"])
    return _write(d, out)


def _write(d, result) -> dict:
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


# ---------------------------------------------------------------- figures


def _legend(ax, **kw):
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)


def _figures(runs: list[Run], d, results, w_fit=None) -> dict:
    """Draw the figures of ``runs`` into ``d``; returns {name: path}."""
    import matplotlib

    from rigidity import fits

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.special import zeta

    d = pathlib.Path(d)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    xl = X_LABEL[runs[0].x_name]
    out = {}

    def save(fig, name):
        fig.tight_layout()
        fig.savefig(d / name, dpi=120)
        plt.close(fig)
        out[name.removesuffix(".png")] = str(d / name)

    # N_largest/N (dots) and P_inf (open markers behind them) against x, one panel per run
    n = len(runs)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False, sharey=True)
    for ax, run in zip(axes.flat, runs):
        if run.p_inf is not None:
            ax.plot(
                run.x, run.p_inf, "o", ms=5, mfc="none", mec="C1", mew=0.7, alpha=0.6, zorder=1, label="$P_\\infty$"
            )
        ax.plot(run.x, run.y, "o", ms=2.2, color="C0", alpha=0.7, mew=0, zorder=2, label="$N_{largest}/N$")
        title = run.label
        if run.fit is not None:
            xs = np.linspace(run.x.min(), run.x.max(), 400)
            ax.plot(xs, run.fit(xs), "k-", lw=1.2, zorder=3, label="logistic fit")
            ax.axvline(run.fit.z_c, color="k", lw=0.6, ls=":")
            title += f"\n$Z_c$ = {run.fit.z_c:.4f} $\\pm$ {run.fit.z_c_err:.4f}, W = {run.fit.w:.4f} $\\pm$ {run.fit.w_err:.4f}"
        jumps = next((r.get("jumps") for r in results if r.get("dir") == str(run.dir)), None)
        if jumps and jumps.get("x_after_mean") is not None:
            ax.axvline(
                jumps["x_after_mean"],
                color="C3",
                lw=0.8,
                ls="--",
                label=f"after the jumps, mean {jumps['x_after_mean']:.3f}",
            )
        ax.set_title(title, fontsize=9)
        ax.set_xlabel(xl)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    axes[0, 0].set_ylabel("fraction of particles")
    _legend(axes[0, 0], fontsize=8, loc="upper left")
    save(fig, "largest_cluster.png")

    fitted = [(i, r) for i, r in enumerate(runs) if r.fit is not None]
    if fitted:  # the collapse against (x - Z_c) / W
        fig, ax = plt.subplots(figsize=(4.8, 3.6))
        for i, r in fitted:
            ax.plot(
                fits.collapse(r.x, r.fit.z_c, r.fit.w),
                r.y,
                "o",
                ms=2.2,
                mew=0,
                alpha=0.6,
                color=colors[i % len(colors)],
                label=r.label,
            )
        u = np.linspace(-8, 8, 300)
        ax.plot(u, fits.logistic(u, 0, 1), "k-", lw=1.2, label="$1/(1+e^{-u})$")
        ax.set(xlim=(-8, 8), xlabel=f"$({xl.strip('$')} - Z_c)/W$", ylabel="$N_{largest}/N$", title="scaling collapse")
        _legend(ax, fontsize=8)
        save(fig, "collapse.png")

    if w_fit is not None and len(fitted) >= 2:  # W against the rate, log-log
        rate = np.array([r.rate for _, r in fitted])
        fig, ax = plt.subplots(figsize=(4.4, 3.4))
        ax.errorbar(
            rate,
            [r.fit.w for _, r in fitted],
            yerr=[r.fit.w_err for _, r in fitted],
            fmt="o",
            capsize=3,
            label="logistic W",
        )
        if "beta" in w_fit:
            g = np.geomspace(rate.min() / 1.5, rate.max() * 1.5, 50)
            be = w_fit["beta_err"]
            lab = f"$W = A\\dot\\gamma^{{\\beta}}$, $\\beta$ = {w_fit['beta']:.3f}" + (
                f" $\\pm$ {be:.3f}" if be is not None else " (2 rates, no error)"
            )
            ax.plot(g, w_fit["a"] * g ** w_fit["beta"], "k-", lw=1, label=lab)
        ax.set(xscale="log", yscale="log", xlabel="$\\dot\\gamma$", ylabel="W", title="width of the transition")
        _legend(ax, fontsize=8)
        save(fig, "w_vs_rate.png")

    with_windows = [(i, r) for i, r in enumerate(runs) if r.windows is not None]
    if with_windows:  # cluster-size distributions in the three windows
        fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), sharey=True)
        for ax, name in zip(axes, fits.WINDOWS):
            for i, r in with_windows:
                w = r.windows[name]
                h = w["histogram"]
                if h is None:
                    continue
                c = colors[i % len(colors)]
                dens = np.array(h["density"], dtype=float)
                dens[dens == 0] = np.nan  # empty bins break the line
                ax.plot(h["centers"], dens, "o-", ms=3, lw=0.8, color=c, label=f"{r.label} ({w['n_frames']} frames)")
                m = w["exact"]
                if "alpha" in m:
                    top = min(h["edges"][-1], r.windows["giant"] or np.inf)
                    s = np.geomspace(m["s_min"], max(top, m["s_min"] + 1), 50)
                    frac = m["n"] / h["n"]  # fitted clusters: s >= s_min, not giant
                    ax.plot(
                        s,
                        frac * s ** -m["alpha"] / zeta(m["alpha"], m["s_min"]),
                        "--",
                        color=c,
                        lw=1,
                        label=f"$\\alpha$ = {m['alpha']:.2f} $\\pm$ {m['alpha_err']:.2f}",
                    )
            ww = with_windows[0][1].windows
            lo, hi = ww["z_c"] - ww["half_width"], ww["z_c"] + ww["half_width"]
            rng = {
                "before": f"{xl} < {lo:.3f}",
                "across": f"{lo:.3f} $\\leq$ {xl} $\\leq$ {hi:.3f}",
                "after": f"{xl} > {hi:.3f}",
            }[name]
            ax.set(
                xscale="log",
                yscale="log",
                xlabel="cluster size s",
                title=f"{name}: {rng}" if len(with_windows) == 1 else name,
            )
            _legend(ax, fontsize=7)
        axes[0].set_ylabel("P(s)")
        save(fig, "cluster_sizes.png")

    with_p = [(i, r, res) for i, (r, res) in enumerate(zip(runs, results)) if "mean" in res["pressure"]]
    fig, ax = plt.subplots(figsize=(4.8, 3.6)) if with_p else (None, None)
    for i, r, res in with_p:  # pressure against strain, binned over samples
        p = res["pressure"]
        g, m, s = map(np.array, (p["strain"], p["mean"], p["std"]))
        ax.plot(g, m, "-", color=colors[i % len(colors)], label=r.label)
        ax.fill_between(g, m - s, m + s, color=colors[i % len(colors)], alpha=0.2, lw=0)
    if with_p:
        ax.set(xlabel="strain $\\gamma$", ylabel="pressure P", title="pressure (mean $\\pm$ sd in strain bins)")
        _legend(ax, fontsize=8)
        save(fig, "pressure_strain.png")

    jump_runs = [(r, res) for r, res in zip(runs, results) if "per_sample" in res.get("jumps", {})]
    for r, res in jump_runs[:1]:  # N_largest/N along the strain of each sample, jumps marked
        fig, ax = plt.subplots(figsize=(4.8, 3.6))
        for b in np.unique(r.sample):
            k = np.flatnonzero(r.sample == b)
            k = k[np.argsort(r.step[k])]
            ax.plot(r.step[k], r.y[k], "-", lw=0.8, alpha=0.8)
        for j in res["jumps"]["per_sample"]:
            if j["discontinuous"]:
                ax.plot(j["step"], j["y_after"], "kv", ms=4)
        ax.set(
            xlabel="strain step",
            ylabel="$N_{largest}/N$",
            title=f"{res['jumps']['n_discontinuous']} of {len(res['jumps']['per_sample'])} samples jump",
        )
        save(fig, "largest_cluster_steps.png")
    return out
