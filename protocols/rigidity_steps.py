"""Rigidity analysis of every saved frame of a jamjax trajectory (one row per sample and frame).

Uses the NumPy ``rigidity`` package: contacts from positions, recursive rattler removal, the
(k, l) pebble game (default (2, 2) as in the paper) and the wrapping test. Writes
``rigidity.csv`` with columns :data:`COLUMNS` (``z_nr`` is 0 when every particle is a rattler,
as in ``steps.csv``), and draws the paper's figures at laptop scale.
"""

from __future__ import annotations

import pathlib

import h5py
import numpy as np

import rigidity
from protocols.framework.outputs import StepsTable

COLUMNS = [
    "sample",
    "step",
    "strain",
    "n_contacts",
    "z",
    "z_nr",
    "n_rattlers",
    "n_independent",
    "n_redundant",
    "n_free",
    "n_clusters",
    "largest_cluster",
    "largest_fraction",
    "p_inf",
]


def analyse_trajectory(
    path, out_csv=None, k: int = 2, l: int = 2, rattlers: str = "frictionless", contact_tol: float = 1e-11
) -> list[dict]:
    """Analyse every (sample, frame) of ``trajectory.h5``; optionally write the rows to ``out_csv``."""
    path = pathlib.Path(path)
    with h5py.File(path) as h:
        n_samples, n_frames = h["strain"].shape
        steps = h["saved_steps"][:]
        strain = h["strain"][:]
    rows = []
    for b in range(n_samples):
        for f in range(n_frames):
            snap = rigidity.read_jamjax(path, sample=b, frame=f)
            d = rigidity.analyse(snap, k, l, rattlers=rattlers, contact_tol=contact_tol, wrapping=True)
            n = snap.n_particles
            rows.append(
                dict(
                    sample=b,
                    step=int(steps[f]),
                    strain=float(strain[b, f]),
                    n_contacts=d["n_contacts"],
                    z=d["z"],
                    z_nr=0.0 if d["n_rattlers"] == n else d["z_nr"],
                    n_rattlers=d["n_rattlers"],
                    n_independent=d["n_independent"],
                    n_redundant=d["n_redundant"],
                    n_free=d["n_free"],
                    n_clusters=d["n_clusters"],
                    largest_cluster=d["largest_cluster"],
                    largest_fraction=d["largest_cluster"] / n,
                    p_inf=d["p_inf"],
                )
            )
    if out_csv is not None:
        StepsTable(out_csv, COLUMNS).append(rows)
    return rows


def rows_from_steps(steps_csv) -> list[dict]:
    """The rigidity rows of every step of an AQS run, read from its ``steps.csv`` (which carries
    the (2,2) columns of every step), in the form :func:`plot_rigidity` takes."""
    from protocols.framework.outputs import read_steps

    d = read_steps(steps_csv)
    ints, floats = ("sample", "step", "largest_cluster"), ("strain", "z_nr", "p_inf")
    return [
        dict(
            {k: int(d[k][i]) for k in ints},
            **{k: float(d[k][i]) for k in floats},
            largest_fraction=float(d["largest_cluster_fraction"][i]),
        )
        for i in range(len(d["step"]))
    ]


def plot_rigidity(rows: list[dict], trajectory, out_dir) -> list[pathlib.Path]:
    """N_largest/N and P_inf against Z_NR (all frames), and a cluster picture of one jammed frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = pathlib.Path(out_dir)
    z = np.array([r["z_nr"] for r in rows])
    frac = np.array([r["largest_fraction"] for r in rows])
    pinf = np.array([r["p_inf"] for r in rows])
    fig, ax = plt.subplots(figsize=(4.5, 3.5))
    ax.plot(z, pinf, "x", ms=5, color="C1", alpha=0.6, zorder=1, label="$P_\\infty$")  # behind N_largest/N
    ax.plot(z, frac, "o", ms=2.5, color="C0", zorder=2, label="$N_{largest}/N$")
    ax.axvline(4.0, color="k", lw=0.8, ls="--", label="isostatic $Z_{NR}$ = 4")
    ax.set(
        xlabel="$Z_{NR}$ (contacts per particle)",
        ylabel="fraction of particles",
        title="(2,2) rigid clusters, frictionless AQS",
    )
    ax.legend()
    fig.tight_layout()
    p1 = out_dir / "largest_cluster_vs_z.png"
    fig.savefig(p1, dpi=120)
    plt.close(fig)
    paths = [p1]
    with h5py.File(trajectory) as h:
        saved = h["saved_steps"][:].tolist()
    jammed = [r for r in rows if r["largest_cluster"] > 0 and r["step"] in saved]  # a frame to draw
    if jammed:
        r = max(jammed, key=lambda r: (r["z_nr"] < 4.2, r["largest_cluster"]))
        frame = saved.index(r["step"])
        snap = rigidity.read_jamjax(trajectory, sample=r["sample"], frame=frame)
        d = rigidity.analyse(snap, 2, 2, rattlers="frictionless", wrapping=True)
        objs = d["_objects"]
        c = rigidity.Contacts().compute(snap.positions, snap.radii, snap.box)
        fig, ax = plt.subplots(figsize=(5, 5.6))
        rigidity.draw_clusters(
            ax,
            snap.positions,
            snap.radii,
            c.pairs,
            objs["pebble"].node_cluster,
            rattler=objs["rattlers"].rattler,
            box=snap.box,
            branch=c.branch,
        )
        ax.set_title(f"sample {r['sample']}, strain {r['strain']:.3f}, $Z_{{NR}}$ = {r['z_nr']:.3f}")
        fig.tight_layout()
        p2 = out_dir / "rigid_clusters.png"
        fig.savefig(p2, dpi=120, bbox_inches="tight")
        plt.close(fig)
        paths.append(p2)
    return paths


def contact_rigidity(
    n: int,
    box,
    pairs,
    branch,
    force=None,
    f_n=None,
    f_t=None,
    *,
    mu=None,
    rule="frictionless",
    k: int = 2,
    l: int = 2,
    delta_m: float = 1e-12,
    force_threshold: float = 0.0,
) -> tuple[dict, np.ndarray]:
    """Rigidity columns of one frame from its contact list, and the cluster label of every particle.

    Args:
      n: number of particles; box: (2, 2) cell matrix; pairs (M, 2); branch (M, 2) = x_j - x_i
        (the convention of :class:`rigidity.Contacts`).
      force (M, 2): force on i from j (for the stress and the net forces), or None.
      f_n, f_t (M,): normal and tangential forces (frictional: mobilized by
        :func:`rigidity.mobilized`, ``|f_t| / |f_n| > mu - delta_m``), or None.
      force_threshold: with ``f_n``, a contact with ``|f_n| <= force_threshold * mean |f_n|``
        carries no force (:func:`rigidity.force_carrying`): it is left out of Z, the rattlers and
        the pebble game (not of the stress and net forces); ``n_weak_contacts`` counts them.
      rule: rattler rule (``frictionless``, ``frictional``, ``force_balanced``); k, l: the game.
    Returns ``(columns, labels)``: n_contacts (force-carrying), z, z_nr, n_mobilized, z_mu,
    n_rattlers, largest_cluster, largest_cluster_fraction (N_largest / N),
    largest_cluster_fraction_nr (N_largest / N_NR), n_clusters, p_inf, n_independent and
    n_redundant (edges of the pebble game), and with ``f_n``
    n_weak_contacts, with ``force`` pressure, shear_stress, mean_contact_force, mean_net_force,
    max_net_force (over non-rattlers); labels (N,) int32, -1 for none.
    """
    pairs_all = np.asarray(pairs, np.int64).reshape(-1, 2)
    branch_all = np.asarray(branch, np.float64).reshape(-1, 2)
    mob = None
    keep = np.ones(len(pairs_all), bool)
    if f_n is not None:
        keep = rigidity.force_carrying(f_n, force_threshold)
        if mu is not None:
            mob = rigidity.mobilized(f_n, f_t, mu, delta_m)[keep]
    pairs, branch = pairs_all[keep], branch_all[keep]
    r = rigidity.Rattlers(rule, mu=mu).compute(pairs, n, branch=branch, mobilized=mob)
    act = r.active
    e, mult = rigidity.pebble_edges(pairs[act], k, None if mob is None else mob[act])
    # edges in breadth-first order: the same counts and clusters as any order, faster on large networks
    g = rigidity.PebbleGame(k, l, order="local").compute(e, n, mult)
    pc = rigidity.Percolation().compute(
        e, branch[act], box, g.clusters, n, edge_cluster=None if l <= k else g.edge_cluster[: len(e)]
    )
    n_nr = n - int(r.rattler.sum())
    nan0 = lambda v: 0.0 if n_nr == 0 else float(v)  # noqa: E731  (as steps.csv: 0 when all are rattlers)
    cols = dict(
        n_contacts=int(len(pairs)),
        z=2.0 * len(pairs) / n,
        z_nr=nan0(r.z_nr),
        n_mobilized=int(mob[act].sum()) if mob is not None else 0,
        z_mu=nan0(r.z_mu),
        n_rattlers=int(r.rattler.sum()),
        largest_cluster=int(g.largest_cluster),
        largest_cluster_fraction=g.largest_cluster / n,
        largest_cluster_fraction_nr=g.largest_cluster / n_nr if n_nr else 0.0,
        n_clusters=int(g.n_clusters),
        p_inf=float(pc.p_inf),
        n_independent=int(g.n_independent),
        n_redundant=int(g.n_redundant),
    )
    if f_n is not None:
        cols["n_weak_contacts"] = int((~keep).sum())
    if force is not None:
        f = np.asarray(force, np.float64).reshape(-1, 2)
        area = abs(float(np.linalg.det(box)))
        # W = sum r_ij (x) f_ij with r_ij = x_i - x_j = -branch and f_ij the force on i: P = tr(W) / (2V)
        # > 0 in compression, tau = -W_yx / V = (1/V) dU/dgamma (affine shear x += gamma y)
        cols["pressure"] = -float(np.sum(branch_all * f)) / (2.0 * area)
        cols["shear_stress"] = float(np.sum(branch_all[:, 1] * f[:, 0])) / area
        net = np.zeros((n, 2))
        np.add.at(net, pairs_all[:, 0], f)
        np.add.at(net, pairs_all[:, 1], -f)
        keep_p = ~r.rattler
        cols["mean_contact_force"] = float(np.mean(np.linalg.norm(f, axis=1))) if len(f) else 0.0
        netm = np.linalg.norm(net[keep_p], axis=1)
        cols["mean_net_force"] = float(netm.mean()) if netm.size else 0.0
        cols["max_net_force"] = float(netm.max()) if netm.size else 0.0
    return cols, np.asarray(g.node_cluster, np.int32)
