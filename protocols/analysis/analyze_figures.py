"""The figures of ``jamjax analyze`` (captions in docs/analysis.md, "Figures").

:func:`build` returns matplotlib figures by name (the notebooks show them; the tests read their
labels); :func:`save` writes them as PNG. Units: lengths in small-disk diameters d; frictional
forces in kn d and 2D stresses (force per length) in kn; frictionless AQS in eps / d and eps / d^2;
rates in 1/tau, the DEM's time unit (docs/analysis.md, "Units").
"""

from __future__ import annotations

import math
import pathlib

import numpy as np

from protocols.analysis.analyze import ISOSTATIC, X_LABEL, Run

Z_UNIT = " (contacts per particle)"
RATE_LABEL = "shear rate $\\dot\\gamma$ ($1/\\tau$)"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _legend(ax, **kw):
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)


def _note(ax, text):
    """A sentence on the axes (why a fit is missing)."""
    import textwrap

    lines = [textwrap.fill(t, 52) for t in text.split("\n")]
    ax.text(0.97, 0.97, "\n".join(lines), transform=ax.transAxes, va="top", ha="right", fontsize=6.5, color="0.25")


def _isostatic(ax, x_name):
    v = ISOSTATIC[x_name]
    ax.axvline(v, color="0.4", lw=0.8, ls="--", label=f"isostatic {X_LABEL[x_name]} = {v:g}")


def _color(i):
    return f"C{i % 10}"


def pressure_label(run: Run) -> str:
    return "pressure $P/k_n$" if run.kn else "pressure $P$ ($\\epsilon/d^2$)"


def build(runs: list[Run], results: list[dict], series: dict | None = None) -> dict:
    """Every figure the runs support: {name: matplotlib Figure}."""
    figs = {"largest_cluster": largest_cluster(runs, results)}
    if any(r.p_inf is not None for r in runs):
        figs["p_inf"] = p_inf(runs)
    if any(r.fit is not None and res["transition"]["method"] == "logistic" for r, res in zip(runs, results)):
        figs["collapse"] = collapse(runs, results)
    if series is not None:
        figs["w_vs_rate"] = w_vs_rate(runs, series)
        figs["z_c_vs_rate"] = z_c_vs_rate(runs, series)
    if any(r.windows is not None for r in runs):
        figs["cluster_sizes"] = cluster_sizes(runs)
    if any("mean" in res["pressure"] for res in results):
        figs["pressure_strain"] = pressure_strain(runs, results)
    if any("x" in res.get("forces", {}) for res in results):
        figs["forces"] = forces(runs, results)
    if any("x" in res.get("redundant_fraction", {}) for res in results):
        figs["redundant_fraction"] = redundant_fraction(runs, results)
    jump = [(r, res) for r, res in zip(runs, results) if "per_sample" in res.get("jumps", {})]
    if jump:
        figs["largest_cluster_steps"] = largest_cluster_steps(*jump[0])
    return figs


def save(runs, results, d, series=None, dpi=120) -> dict:
    """Write :func:`build`'s figures into ``d`` as NAME.png; returns {name: path}."""
    plt = _plt()
    d = pathlib.Path(d)
    out = {}
    for name, fig in build(runs, results, series).items():
        fig.savefig(d / f"{name}.png", dpi=dpi)
        plt.close(fig)
        out[name] = str(d / f"{name}.png")
    return out


def _panels(n, w=4.2, h=3.4, **kw):
    plt = _plt()
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(w * cols, h * rows), squeeze=False, layout="constrained", **kw)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return fig, axes.flat[:n]


def largest_cluster(runs, results):
    """N_largest/N against x, one panel per run, with the logistic fit or the jump location."""
    fig, axes = _panels(len(runs), sharey=True)
    for ax, run, res in zip(axes, runs, results):
        ax.plot(run.x, run.y, "o", ms=2.5, color="C0", alpha=0.7, mew=0, label="$N_{largest}/N$")
        title, tr = run.label, res["transition"]
        if run.fit is not None and tr["method"] == "logistic":
            xs = np.linspace(run.x.min(), run.x.max(), 400)
            ax.plot(xs, run.fit(xs), "k-", lw=1.2, label="logistic fit")
            ax.axvline(run.fit.z_c, color="k", lw=0.7, ls=":", label=f"$Z_c$ = {run.fit.z_c:.3f}")
            title += f"\n$Z_c$ = {run.fit.z_c:.4f} $\\pm$ {run.fit.z_c_err:.4f}, W = {run.fit.w:.4f} $\\pm$ {run.fit.w_err:.4f}"
        elif tr["method"] == "jumps":
            ax.axvline(tr["z_c"], color="C3", lw=0.8, ls="-.", label=f"after the jumps, mean {tr['z_c']:.3f}")
            title += "\na jump: no logistic width"
        else:
            _note(ax, "no fit: " + str(tr.get("note", "")))
        _isostatic(ax, run.x_name)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel(X_LABEL[run.x_name] + Z_UNIT)
        ax.set_ylabel("$N_{largest}/N$ (fraction of particles)")
        _legend(ax, fontsize=7, loc="center left")
    return fig


def p_inf(runs):
    """P_inf (fraction of particles in wrapping clusters) against x, one panel per run."""
    fig, axes = _panels(len(runs), sharey=True)
    for ax, run in zip(axes, runs):
        if run.p_inf is not None:
            ax.plot(run.x, run.p_inf, "o", ms=2.5, mew=0, alpha=0.7, color="C1", label="$P_\\infty$")
        _isostatic(ax, run.x_name)
        ax.set(xlabel=X_LABEL[run.x_name] + Z_UNIT, ylabel="$P_\\infty$ (fraction of particles)", title=run.label)
        _legend(ax, fontsize=7, loc="center left")
    return fig


def collapse(runs, results):
    """N_largest/N against (x - Z_c)/W, every fitted run, with 1/(1 + e^-u)."""
    from rigidity import fits

    fig, ax = _plt().subplots(figsize=(4.8, 3.6), layout="constrained")
    xl = X_LABEL[runs[0].x_name].strip("$")
    for i, (r, res) in enumerate(zip(runs, results)):
        if r.fit is None or res["transition"]["method"] != "logistic":
            continue
        u = fits.collapse(r.x, r.fit.z_c, r.fit.w)
        ax.plot(u, r.y, "o", ms=2.2, mew=0, alpha=0.6, color=_color(i), label=r.label)
    u = np.linspace(-8, 8, 300)
    ax.plot(u, fits.logistic(u, 0, 1), "k-", lw=1.2, label="$1/(1+e^{-u})$")
    ax.set(
        xlim=(-8, 8),
        xlabel=f"$u = ({xl} - Z_c)/W$ (dimensionless)",
        ylabel="$N_{largest}/N$ (fraction of particles)",
        title="scaling collapse",
    )
    _legend(ax, fontsize=8)
    return fig


def _rate_points(runs, series):
    used = {id(r) for r in runs if r.rate in (series["w_vs_rate"].get("rates") or [])}
    return [(r, id(r) in used) for r in runs if r.fit is not None and r.rate is not None]


def w_vs_rate(runs, series):
    """W per rate with its error; the power law only through >= 3 selected rates."""
    fig, ax = _plt().subplots(figsize=(4.6, 3.6), layout="constrained")
    pts = _rate_points(runs, series)
    for used in (True, False):
        sel = [r for r, u in pts if u == used]
        if sel:
            ax.errorbar(
                [r.rate for r in sel],
                [r.fit.w for r in sel],
                yerr=[r.fit.w_err for r in sel],
                fmt="o" if used else "s",
                mfc=None if used else "none",
                capsize=3,
                color="C0" if used else "0.5",
                label="W, in the fit" if used else "W, not in the fit",
            )
    law = series["w_vs_rate"]
    if law.get("draw_line"):
        rate = np.array(law["rates"])
        g = np.geomspace(rate.min() / 1.5, rate.max() * 1.5, 50)
        be = law["beta_err"]
        lab = f"$W = A\\dot\\gamma^{{\\beta}}$, $\\beta$ = {law['beta']:.3f} $\\pm$ {be:.3f}"
        ax.plot(g, law["a"] * g ** law["beta"], "k-", lw=1, label=lab + f" ($\\chi^2$/dof {law['chi2_dof']:.2f})")
    elif "beta" in law:
        _note(ax, f"{law['n_rates']} rates in the fit: no line (needs >= 3); slope through them {law['beta']:.3f}")
    else:
        _note(ax, "no power law: " + law.get("error", ""))
    if not pts:
        _note(ax, "no rate with a logistic fit")
    ax.set(xscale="log", yscale="log", xlabel=RATE_LABEL, ylabel="width W (units of $Z_\\mu$)")
    ax.set_title("width of the transition (errors: " + _err_kind(runs) + ")", fontsize=9)
    _legend(ax, fontsize=7, loc="lower right")
    return fig


def _err_kind(runs):
    kinds = sorted({r.fit.method + (f", n_boot {r.fit.n_boot}" if r.fit.n_boot else "") for r in runs if r.fit})
    return "; ".join(kinds) or "none"


def z_c_vs_rate(runs, series):
    """Z_c per rate with its error, and the isostatic Z_mu = 3."""
    fig, ax = _plt().subplots(figsize=(4.6, 3.6), layout="constrained")
    pts = [r for r, _ in _rate_points(runs, series)]
    if pts:
        ax.errorbar(
            [r.rate for r in pts],
            [r.fit.z_c for r in pts],
            yerr=[r.fit.z_c_err for r in pts],
            fmt="o",
            capsize=3,
            label="$Z_c$",
        )
    zm = series.get("z_c_weighted_mean")
    if zm:
        ax.axhline(
            zm["z_c"], color="C0", lw=0.8, ls=":", label=f"weighted mean {zm['z_c']:.4f} $\\pm$ {zm['z_c_err']:.4f}"
        )
    x_name = runs[0].x_name
    ax.axhline(
        ISOSTATIC[x_name], color="0.4", lw=0.8, ls="--", label=f"isostatic {X_LABEL[x_name]} = {ISOSTATIC[x_name]:g}"
    )
    ax.set(xscale="log", xlabel=RATE_LABEL, ylabel="$Z_c$ (contacts per particle)", title="centre of the transition")
    _legend(ax, fontsize=7)
    return fig


def cluster_sizes(runs):
    """P(s) in the three windows of x (bounds in the legend), log-binned, with the exponent where the
    sizes span enough decades."""
    import matplotlib.ticker as mt
    from scipy.special import zeta

    from rigidity import fits

    fig, axes = _plt().subplots(1, 3, figsize=(13, 4.0), sharey=True, layout="constrained")
    xl = X_LABEL[runs[0].x_name]
    n_max = max(r.windows["n_particles"] for r in runs if r.windows)
    for ax, name in zip(axes, fits.WINDOWS):
        notes = []
        for i, r in enumerate(runs):
            if r.windows is None:
                continue
            w, c = r.windows[name], _color(i)
            lo, hi = w["range"]
            if name == "before":
                rng = f"{xl} < {hi:.3f}"
            elif name == "across":
                rng = f"{lo:.3f} $\\leq$ {xl} $\\leq$ {hi:.3f}"
            else:
                rng = f"{xl} > {lo:.3f}"
            h = w["histogram"]
            if h is None:
                notes.append(f"{r.label}: no cluster in {rng}")
                continue
            dens = np.array(h["density"], dtype=float)
            dens[dens == 0] = np.nan  # empty bins break the line
            ax.plot(h["centers"], dens, "o-", ms=3, lw=0.8, color=c, label=f"{r.label}: {rng}, {w['n_frames']} frames")
            m = w["exact"]
            if "alpha" in m:
                top = min(h["edges"][-1], r.windows["giant"] or np.inf)
                s = np.geomspace(m["s_min"], max(top, m["s_min"] + 1), 50)
                ax.plot(
                    s,
                    (m["n"] / h["n"]) * s ** -m["alpha"] / zeta(m["alpha"], m["s_min"]),
                    "--",
                    color=c,
                    lw=1,
                    label=f"$P \\propto s^{{-\\alpha}}$, $\\alpha$ = {m['alpha']:.2f} $\\pm$ {m['alpha_err']:.2f}",
                )
            else:
                why = w.get("power_law_note") or m.get("error")
                if w["n_giant"] and w["n_clusters"] == w["n_giant"]:
                    why = "only the spanning cluster (s > N/2) in this window"
                notes.append(f"{r.label}: no exponent: {why}")
        ax.set(xscale="log", yscale="log", xlim=(0.8, 1.5 * n_max), xlabel="cluster size s (particles)", title=name)
        ax.xaxis.set_major_locator(mt.LogLocator(base=10, numticks=6))
        ax.xaxis.set_minor_formatter(mt.NullFormatter())
        _legend(ax, fontsize=6, loc="lower left")
        if notes:
            _note(ax, "\n".join(notes))
    axes[0].set_ylabel("P(s) (probability per cluster)")
    return fig


def pressure_strain(runs, results):
    """Pressure against strain, mean and standard deviation over samples in strain bins."""
    fig, ax = _plt().subplots(figsize=(4.8, 3.6), layout="constrained")
    for i, (r, res) in enumerate(zip(runs, results)):
        p = res["pressure"]
        if "mean" not in p:
            continue
        scale = r.kn or 1.0
        g, m, s = (np.array(v, float) for v in (p["strain"], p["mean"], p["std"]))
        ax.plot(g, m / scale, "-", color=_color(i), label=r.label)
        ax.fill_between(g, (m - s) / scale, (m + s) / scale, color=_color(i), alpha=0.2, lw=0)
    ax.set(xlabel="shear strain $\\gamma$ (dimensionless)", ylabel=pressure_label(runs[0]))
    ax.set_title("pressure (mean $\\pm$ sd over samples, in strain bins)", fontsize=9)
    _legend(ax, fontsize=8)
    return fig


def forces(runs, results):
    """<|f_contact|> and <|f_net|> in bins of x (the paper's forces figure), log y."""
    fig, ax = _plt().subplots(figsize=(4.8, 3.6), layout="constrained")
    positive = False
    for i, (r, res) in enumerate(zip(runs, results)):
        f = res.get("forces", {})
        if "x" not in f:
            continue
        lab = "" if len(runs) == 1 else f" ({r.label})"
        fc, fn = (np.array(f[k], float) for k in ("mean_contact_force", "mean_net_force"))
        fc[fc <= 0], fn[fn <= 0] = np.nan, np.nan  # log y: a bin with no force is left out
        positive |= bool(np.isfinite(fc).any() or np.isfinite(fn).any())
        ax.plot(f["x"], fc, "o-", ms=3, color=_color(i), label="$\\langle|f_{contact}|\\rangle$" + lab)
        ax.plot(f["x"], fn, "s--", ms=3, mfc="none", color=_color(i), label="$\\langle|f_{net}|\\rangle$" + lab)
    if positive:
        ax.set_yscale("log")
    else:
        _note(ax, "no bin with a non-zero force")
    _isostatic(ax, runs[0].x_name)
    ax.set(xlabel=X_LABEL[runs[0].x_name] + Z_UNIT, ylabel="mean force ($k_n d$)")
    ax.set_title("contact and net forces (mean in bins)", fontsize=9)
    _legend(ax, fontsize=7)
    return fig


def redundant_fraction(runs, results):
    """n_redundant / (n_independent + n_redundant) of the pebble game in bins of x."""
    fig, ax = _plt().subplots(figsize=(4.8, 3.6), layout="constrained")
    for i, (r, res) in enumerate(zip(runs, results)):
        b = res.get("redundant_fraction", {})
        if "x" in b:
            ax.errorbar(
                b["x"], b["mean"], yerr=b["std"], fmt="o-", ms=3, lw=0.8, capsize=2, color=_color(i), label=r.label
            )
    _isostatic(ax, runs[0].x_name)
    ax.set(
        xlabel=X_LABEL[runs[0].x_name] + Z_UNIT,
        ylabel="redundant bonds $n_{red}/(n_{ind} + n_{red})$",
        title="over-constraint of the bond network (mean $\\pm$ sd in bins)",
    )
    ax.title.set_fontsize(9)
    _legend(ax, fontsize=7)
    return fig


def largest_cluster_steps(run, res):
    """N_largest/N along the strain of each sample, the jumps marked."""
    fig, ax = _plt().subplots(figsize=(4.8, 3.6), layout="constrained")
    c = run.cols
    for b in np.unique(c["sample"]):
        k = np.flatnonzero((c["sample"] == b) & np.isfinite(c["largest_cluster_fraction"]))
        k = k[np.argsort(c["step"][k])]
        ax.plot(c["strain"][k], c["largest_cluster_fraction"][k], "-", lw=0.8, alpha=0.8)
    strain = {(int(s), int(t)): g for s, t, g in zip(c["sample"], c["step"], c["strain"])}
    marked = False
    for j in res["jumps"]["per_sample"]:
        if j["discontinuous"]:
            ax.plot(
                strain[(j["sample"], j["step"])],
                j["y_after"],
                "kv",
                ms=4,
                label=None if marked else "jump (rise >= 0.5)",
            )
            marked = True
    ax.set(
        xlabel="shear strain $\\gamma$ (dimensionless)",
        ylabel="$N_{largest}/N$ (fraction of particles)",
        title=f"{res['jumps']['n_discontinuous']} of {len(res['jumps']['per_sample'])} samples jump",
    )
    _legend(ax, fontsize=7)
    return fig
