"""Benchmark of the rigidity analysis on networks cut from the project's own packings; writes
benchmarks/results/rigidity.json and rigidity.png.

Networks: jammed frictionless packings of N = 1024 bidisperse disks (random start, FIRE with
``jamjax.minimize.Minimizer`` at phi = 0.845 and 0.86 in a cell of tilt 0.1; cached in
benchmarks/results/rigidity_packings.npz), rattlers removed, tiled periodically (exact in the
tilted cell, ``rigidity.tiling``) to N = 1024 ... 262,144. (2,2): the contact network, and the
same with contacts removed at random so that z sweeps through 4. (3,2): a random fraction of the
contacts marked mobilized (one edge instead of two) so that Z_mu = z - n_m sweeps through 3.
Timed: the full decomposition (``PebbleGame.compute``: counts, free pebbles, clusters, largest)
plus the wrapping test (``Percolation``), best of ``--repeat`` runs, one core, JIT excluded.
Usage: python benchmarks/bench_rigidity.py [--quick] [--no-pyrigi] [--reference]
"""

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from rigidity import (
    Contacts,
    PebbleGame,
    Percolation,
    Rattlers,
    box_matrix,
    pebble_edges,
)
from rigidity.tiling import image_shifts, tile_network

RESULTS = Path(__file__).resolve().parent / "results"
PACKINGS = RESULTS / "rigidity_packings.npz"
PHIS = (0.845, 0.86)
TILT = 0.1
TILINGS = [(1, 1), (2, 1), (2, 2), (4, 2), (4, 4), (8, 4), (8, 8), (16, 8), (16, 16)]


def packings():
    """Jammed packings {phi: (positions (N, 2), radii (N,), box (2, 2))}, made once and cached."""
    if PACKINGS.exists():
        d = np.load(PACKINGS)
        return {phi: (d[f"x{i}"], d[f"radii{i}"], d[f"box{i}"]) for i, phi in enumerate(PHIS)}
    from jamjax.minimize import Minimizer
    from jamjax.packing import random_packing

    out, res = {}, {}
    for i, phi in enumerate(PHIS):
        p = random_packing(1024, phi, seed=i)
        box = box_matrix(p.side, TILT)
        x = p.positions @ box.T
        r = Minimizer(p.radii, f_tol=1e-12).minimize(x[None], np.array([p.side]), np.array([TILT]))
        assert bool(r.converged[0]), f"packing at phi = {phi} did not converge"
        out[phi] = (np.asarray(r.x[0]), p.radii, box)
        res.update({f"x{i}": out[phi][0], f"radii{i}": p.radii, f"box{i}": box})
    RESULTS.mkdir(exist_ok=True)
    np.savez_compressed(PACKINGS, **res)
    return out


def base_network(x, radii, box):
    """Contacts between non-rattlers: (pairs (M, 2), branch (M, 2), image shifts (M, 2))."""
    c = Contacts().compute(x, radii, box)
    keep = Rattlers("frictionless").compute(c).active
    pairs, branch = c.pairs[keep], c.branch[keep]
    return pairs, branch, image_shifts(pairs, branch, x, box)


def timed(fn, repeat):
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def decomposition(k, l, e, mult, branch, box, n, method="auto", order="random"):
    """Pebble game plus wrapping test; returns (PebbleGame, Percolation)."""
    g = PebbleGame(k, l, method=method, order=order).compute(e, n, mult)
    pc = Percolation().compute(e, branch, box, g.clusters, n)
    return g, pc


def fit(ns, ts):
    return float(np.polyfit(np.log(ns), np.log(ts), 1)[0])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="tilings up to N = 16384")
    ap.add_argument("--no-pyrigi", action="store_true")
    ap.add_argument(
        "--reference", action="store_true", help="also time method='reference' (the node-level game) up to N = 16384"
    )
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--order", default="random", choices=("random", "local", "given"))
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    tilings = TILINGS[:5] if args.quick else TILINGS
    res = {
        "machine": platform.processor() or platform.machine(),
        "network": "jammed jamjax packings (N = 1024, phi = 0.845, 0.86, tilt 0.1), rattlers removed, tiled",
        "tilings": tilings,
        "order": args.order,
        "games": {},
    }
    bases = [base_network(*p) for p in packings().values()]
    e0, b0, _ = bases[0]
    decomposition(3, 2, e0, np.ones(len(e0), int), b0, box_matrix(1.0), 1024)  # JIT warm-up
    decomposition(2, 2, e0, None, b0, box_matrix(1.0), 1024, method="reference")
    # sweeps: (2,2) by the fraction of contacts kept, (3,2) by the fraction mobilized
    sweeps = {"k2_l2": [("keep", q) for q in (1.0, 0.97, 0.95)], "k3_l2": [("mob", f) for f in (0.45, 0.5, 0.55, 0.6)]}
    for game, sweep in sweeps.items():
        k = int(game[1])
        rows = []
        for kind, val in sweep:
            for bi, ((pairs, branch, sh), (x, radii, box)) in enumerate(zip(bases, packings().values())):
                for kx, ky in tilings:
                    n = 1024 * kx * ky
                    e = tile_network(pairs, sh, 1024, kx, ky)
                    br = np.tile(branch, (kx * ky, 1))
                    bt = box @ np.diag([kx, ky]).astype(float)
                    mob = np.zeros(len(e), bool)
                    if kind == "keep":
                        sel = rng.random(len(e)) < val
                        e, br = e[sel], br[sel]
                        mob = mob[sel]
                    else:
                        mob = rng.random(len(e)) < val
                    pe, mult = pebble_edges(e, k, mob)
                    t, (g, pc) = timed(lambda: decomposition(k, 2, pe, mult, br, bt, n, order=args.order), args.repeat)
                    z = 2 * len(e) / n
                    row = {
                        "packing": bi,
                        kind: val,
                        "n": n,
                        "seconds": t,
                        "z": z,
                        "z_mu": z - mob.sum() / n,
                        "n_redundant": g.n_redundant,
                        "n_free": g.n_free,
                        "n_clusters": g.n_clusters,
                        "largest_cluster": g.largest_cluster,
                        "n_wrapping": int(pc.wraps.sum()),
                    }
                    if args.reference and n <= 16384:
                        row["reference_seconds"], (g0, _) = timed(
                            lambda: decomposition(k, 2, pe, mult, br, bt, n, "reference"), 1
                        )
                        assert g0.summary() == g.summary()
                    rows.append(row)
                    print(
                        f"({k},2) {kind}={val} packing {bi} N={n:6d} z={z:.2f} "
                        f"z_mu={row['z_mu']:.2f}: {t:.4f} s, largest {g.largest_cluster}, "
                        f"wrapping {row['n_wrapping']}"
                        + (f", reference {row['reference_seconds']:.3f} s" if "reference_seconds" in row else ""),
                        flush=True,
                    )
        ns = np.array(sorted({r["n"] for r in rows}), float)
        worst = np.array([max(r["seconds"] for r in rows if r["n"] == m) for m in ns])
        per = {
            f"{kind}={val}": fit(
                ns, [np.mean([r["seconds"] for r in rows if r["n"] == m and r[kind] == val]) for m in ns]
            )
            for kind, val in sweep
        }
        res["games"][game] = {
            "points": rows,
            "n": ns.tolist(),
            "worst_seconds": worst.tolist(),
            "exponent_worst": fit(ns, worst),
            "exponent_per_sweep_point": per,
        }
        print(
            f"({k},2): worst case over the sweep ~ N^{fit(ns, worst):.2f}; per point "
            + ", ".join(f"{a}: {b:.2f}" for a, b in per.items())
        )
    if not args.no_pyrigi:
        import pyrigi

        pairs, branch, sh = bases[0]
        g = PebbleGame(2, 3)
        t_ours, _ = timed(lambda: g.compute(pairs, 1024), args.repeat)
        G = pyrigi.Graph([tuple(x) for x in pairs.tolist()])
        G.add_vertices(range(1024))
        t = time.perf_counter()
        comps = G.rigid_components()
        t_py = time.perf_counter() - t
        same = {frozenset(c) for c in comps if len(c) >= 2} == {frozenset(c.tolist()) for c in g.clusters}
        res["pyrigi_n1024_k2_l3"] = {"ours_s": t_ours, "pyrigi_s": t_py, "ratio": t_py / t_ours, "same_clusters": same}
        print(f"PyRigi rigid_components N=1024 (2,3): {t_py:.2f} s, ours {t_ours * 1e3:.2f} ms, same clusters: {same}")
    RESULTS.mkdir(exist_ok=True)
    tag = "" if args.order == "random" else f"_{args.order}"
    (RESULTS / f"rigidity{tag}.json").write_text(json.dumps(res, indent=2) + "\n")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.6))
        for game, mark in (("k2_l2", "o"), ("k3_l2", "s")):
            r = res["games"][game]
            ax.loglog(
                r["n"],
                r["worst_seconds"],
                mark + "-",
                label=f"({game[1]},2) worst of sweep, N^{r['exponent_worst']:.2f}",
            )
            if args.reference:
                pts = [p for p in r["points"] if "reference_seconds" in p]
                ns = sorted({p["n"] for p in pts})
                ax.loglog(
                    ns,
                    [max(p["reference_seconds"] for p in pts if p["n"] == m) for m in ns],
                    mark + ":",
                    color="gray",
                    label=f"({game[1]},2) node-level game (reference)",
                )
        ax.set_xlabel("N (tiled jammed packings)")
        ax.set_ylabel("full decomposition (s)")
        ax.legend(fontsize=7)
        fig.tight_layout()
        ax.set_title(f"edge order: {args.order}", fontsize=8)
        fig.savefig(RESULTS / f"rigidity{tag}.png", dpi=120)
    except ImportError as exc:  # the plot is optional
        print("no plot:", exc)


if __name__ == "__main__":
    main()
