"""The table and the Pareto plot of a knob's rows."""

from __future__ import annotations

import math
import pathlib


def format_table(res: dict) -> str:
    cols = [
        ("wall_s", "wall s", "{:.2f}"),
        ("dynamics_s", "of it dynamics s", "{:.2f}"),
        ("analysis_s", "of it analysis s", "{:.2f}"),
        ("work", "work (iterations or DEM steps)", "{:.3g}"),
        ("peak_rss_mb", "peak RSS MB", "{:.0f}"),
        ("relaxed_share", "relaxations ended by force_tol or ke_tol (not the cap)", "{:.0%}"),
        ("sample_steps_per_s", "sample-steps/s", "{:.3g}"),
        ("work_per_s", "work/s (sample-iterations or sample-DEM-steps)", "{:.3g}"),
        ("work_per_dynamics_s", "work per dynamics s", "{:.3g}"),
        ("err_pressure", "err P (rel)", "{:.1e}"),
        ("err_shear_stress", "err sigma (rel)", "{:.1e}"),
        ("err_z_nr", "err Z_NR", "{:.2g}"),
        ("err_z_mu", "err Z_mu", "{:.2g}"),
        ("err_largest_cluster_fraction", "err cluster frac", "{:.2g}"),
        ("err_mean_shear_stress", "err mean sigma after jamming (rel)", "{:.1e}"),
        ("err_jamming_strain", "err gamma_J", "{:.2g}"),
        ("err_first_plastic", "err gamma_plastic", "{:.2g}"),
    ]
    present = [
        c
        for c in cols
        if any(
            r.get(c[0]) is not None and not (isinstance(r.get(c[0]), float) and math.isnan(r[c[0]]))
            for r in res["rows"]
        )
    ]
    head = f"| {res['label']} | " + " | ".join(c[1] for c in present) + " |"
    lines = [head, "|" + " --- |" * (len(present) + 1)]
    for i, r in enumerate(res["rows"]):
        name = f"{r['value']} (reference)" if i == 0 else r["value"]
        if r.get("error"):
            lines.append(f"| {name} | refused or failed: {r['error']} |" + " |" * (len(present) - 1))
            continue
        cells = []
        for key, _, fmt in present:
            v = r.get(key)
            cells.append("" if v is None else ("never" if v == math.inf else fmt.format(v)))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def pareto_plot(res: dict, path: pathlib.Path, err_keys=("err_shear_stress", "err_z_nr", "err_jamming_strain")):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.6))
    for key in err_keys:
        pts = [
            (r["wall_s"], r.get(key), r["value"])
            for r in res["rows"][1:]
            if r.get(key) is not None and not r.get("error") and math.isfinite(r[key])
        ]
        if not pts:
            continue
        floor = 1e-16
        ax.plot([p[0] for p in pts], [max(p[1], floor) for p in pts], "o-", label=key[4:])
        for x, y, v in pts:
            ax.annotate(v, (x, max(y, floor)), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set(
        xlabel="wall time (s)",
        ylabel="error vs reference (floored at 1e-16)",
        yscale="log",
        title=f"{res['knob']} ({res['scene']})",
    )
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
