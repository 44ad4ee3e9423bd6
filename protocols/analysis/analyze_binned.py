"""Quantities of ``steps.csv`` averaged in bins, for ``jamjax analyze`` (docs/analysis.md): the
pressure against strain, the forces and the redundant-bond fraction against x (Z_mu or Z_NR).

Every function takes the columns of ``steps.csv`` ({name: (rows,) array}) and returns a JSON-ready
dict, or {"skipped": reason} when the run does not have what it needs.
"""

from __future__ import annotations

import numpy as np

Y_COLUMN = "largest_cluster_fraction"
X_BINS = 20  # bins of x for the forces and the redundant-bond fraction
STRAIN_BINS = 20


def defined_rows(cols, x_name, n_particles=None) -> np.ndarray:
    """(rows,) bool: x and N_largest/N finite and x defined. steps.csv writes x = 0 for a state
    whose every particle is a rattler (no contact network: Z_NR, Z_mu undefined); those rows are
    known from n_rattlers = N, or, without N or that column, from x = 0."""
    ok = np.isfinite(cols[x_name]) & np.isfinite(cols[Y_COLUMN])
    if n_particles and "n_rattlers" in cols:
        return ok & (cols["n_rattlers"] < n_particles)
    return ok & (cols[x_name] != 0)


def binned(x, v, n_bins=X_BINS) -> dict:
    """Mean, standard deviation and count of v in ``n_bins`` equal bins of x (empty bins left out);
    "x" holds the bin centres."""
    x, v = np.asarray(x, float), np.asarray(v, float)
    edges = np.linspace(x.min(), x.max(), n_bins + 1) if np.ptp(x) > 0 else np.array([x[0], x[0] + 1])
    k = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
    n = np.bincount(k, minlength=len(edges) - 1)
    mean = np.bincount(k, v, len(edges) - 1) / np.maximum(n, 1)
    var = np.bincount(k, v * v, len(edges) - 1) / np.maximum(n, 1) - mean**2
    keep = n > 0
    return {
        "x": (0.5 * (edges[:-1] + edges[1:]))[keep].tolist(),
        "mean": mean[keep].tolist(),
        "std": np.sqrt(np.clip(var, 0, None))[keep].tolist(),
        "n": n[keep].tolist(),
    }


def pressure(strain, p) -> dict:
    """Pressure in STRAIN_BINS equal strain bins over every row with a finite pressure (units as
    in steps.csv)."""
    ok = np.isfinite(p) & np.isfinite(strain)
    if not ok.any():
        return {"skipped": "no finite pressure in steps.csv"}
    g, p = strain[ok], p[ok]
    b = binned(g, p, STRAIN_BINS)
    return {
        "n_rows": int(ok.sum()),
        "strain_range": [float(g.min()), float(g.max())],
        "pressure_min": float(p.min()),
        "pressure_max": float(p.max()),
        "strain": b["x"],
        "mean": b["mean"],
        "std": b["std"],
        "n": b["n"],
    }


def forces(cols, x_name, defined, kn=None) -> dict:
    """<|f_contact|> and <|f_net|> (columns mean_contact_force, mean_net_force) over the rows
    ``defined``, in X_BINS bins of x, divided by ``kn``: units of kn d (the paper's forces figure)."""
    need = [c for c in ("mean_contact_force", "mean_net_force") if c not in cols]
    if need:
        return {"skipped": f"steps.csv has no {', '.join(need)} (a frictional run writes them)"}
    ok = defined & np.isfinite(cols["mean_contact_force"]) & np.isfinite(cols["mean_net_force"])
    if not ok.any():
        return {"skipped": "no analysed row with finite forces"}
    kn = kn or 1.0
    x = cols[x_name][ok]
    bc, bn = binned(x, cols["mean_contact_force"][ok] / kn), binned(x, cols["mean_net_force"][ok] / kn)
    return {
        "unit": "kn d" if kn != 1.0 else "as in steps.csv",
        "kn": kn,
        "x": bc["x"],
        "mean_contact_force": bc["mean"],
        "mean_contact_force_std": bc["std"],
        "mean_net_force": bn["mean"],
        "mean_net_force_std": bn["std"],
        "n": bc["n"],
    }


def redundant_fraction(cols, x_name, defined) -> dict:
    """n_redundant / (n_independent + n_redundant) of the pebble game over the rows ``defined``
    with at least one edge, in X_BINS bins of x (the paper's supplementary figure)."""
    need = [c for c in ("n_independent", "n_redundant") if c not in cols]
    if need:
        return {
            "skipped": f"steps.csv has no {', '.join(need)}: a run written before these columns existed; "
            "rerun it to get the redundant-bond fraction"
        }
    ni, nr = cols["n_independent"], cols["n_redundant"]
    ok = defined & np.isfinite(ni) & np.isfinite(nr) & (ni + nr > 0)
    if not ok.any():
        return {"skipped": "no analysed row with pebble-game edges"}
    b = binned(cols[x_name][ok], nr[ok] / (ni[ok] + nr[ok]))
    return {"x": b["x"], "mean": b["mean"], "std": b["std"], "n": b["n"], "n_rows": int(ok.sum())}
