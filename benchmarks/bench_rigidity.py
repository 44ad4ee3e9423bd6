"""Benchmark of the rigidity pebble game; writes benchmarks/results/rigidity.json (+ PNG).

Networks: diluted periodic triangular lattices with z contacts per particle (random bonds
removed), a fraction ``f_mob`` of contacts mobilized; frictional (3,2) games double the
non-mobilized contacts. Times are wall-clock on one core, after a warm-up (JIT excluded).
Usage: python benchmarks/bench_rigidity.py [--no-pyrigi] [--quick]
"""
import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

import sys

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rigidity import PebbleGame, pebble_edges  # noqa: E402


def network(n_side, z, rng):
    n = n_side * n_side
    i, j = np.meshgrid(np.arange(n_side), np.arange(n_side), indexing="ij")
    v = (i * n_side + j).ravel()
    nb = [((i + 1) % n_side) * n_side + j, i * n_side + (j + 1) % n_side,
          ((i + 1) % n_side) * n_side + (j - 1) % n_side]
    e = np.concatenate([np.stack([v, w.ravel()], 1) for w in nb])
    keep = rng.permutation(len(e))[: int(round(z * n / 2))]
    return n, e[np.sort(keep)]


def timed(fn, repeat=3):
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--no-pyrigi", action="store_true")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    z, f_mob = 3.4, 0.15
    res = {"machine": platform.processor() or platform.machine(), "z": z, "f_mob": f_mob,
           "network": "diluted periodic triangular lattice"}
    n0, e0 = network(16, z, rng)
    PebbleGame(3, 2).compute(e0, n0, np.ones(len(e0), int))  # JIT warm-up
    PebbleGame(2, 3).compute(e0, n0)

    def frictional(n_side):
        n, e = network(n_side, z, rng)
        mob = rng.random(len(e)) < f_mob
        pe, mult = pebble_edges(e, 3, mob)
        t, g = timed(lambda: PebbleGame(3, 2).compute(pe, n, mult))
        return n, t, g

    n, t, g = frictional(128)
    res["n16384_k3_l2"] = {"n": n, "seconds": t, "n_edges": g.n_edges,
                           "n_redundant": g.n_redundant, "largest_cluster": g.largest_cluster}
    print(f"(3,2) N={n}: {t:.3f} s, edges {g.n_edges}, largest cluster {g.largest_cluster}")
    sides = [32, 64, 128] if args.quick else [32, 45, 64, 90, 128, 181, 256]
    scale = []
    for s in sides:
        n, t, g = frictional(s)
        scale.append({"n": n, "seconds": t, "largest_cluster": g.largest_cluster})
        print(f"  N={n:6d}: {t:.4f} s")
    ns = np.array([r["n"] for r in scale], float)
    ts = np.array([r["seconds"] for r in scale])
    slope = float(np.polyfit(np.log(ns), np.log(ts), 1)[0])
    res["scaling_k3_l2"] = {"points": scale, "exponent": slope}
    print(f"cost ~ N^{slope:.2f}")
    if not args.no_pyrigi:
        import pyrigi

        n, e = network(45, z, rng)  # N = 2025
        g = PebbleGame(2, 3)
        t_ours, _ = timed(lambda: g.compute(e, n))
        G = pyrigi.Graph([tuple(x) for x in e.tolist()])
        G.add_vertices(range(n))
        t = time.perf_counter()
        comps = G.rigid_components()
        t_py = time.perf_counter() - t
        ref = {frozenset(c) for c in comps if len(c) >= 2}
        same = ref == {frozenset(c.tolist()) for c in g.clusters}
        res["pyrigi_n2025_k2_l3"] = {"n": n, "ours_s": t_ours, "pyrigi_s": t_py,
                                     "ratio": t_py / t_ours, "same_clusters": same}
        print(f"PyRigi rigid_components N={n}: {t_py:.2f} s, ours {t_ours * 1e3:.2f} ms, "
              f"ratio {t_py / t_ours:.0f}, same clusters: {same}")
    out = Path(__file__).parent / "results"
    out.mkdir(exist_ok=True)
    (out / "rigidity.json").write_text(json.dumps(res, indent=2) + "\n")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(4, 3))
        ax.loglog(ns, ts, "o-", label=f"(3,2), slope {slope:.2f}")
        ax.set_xlabel("N")
        ax.set_ylabel("time (s)")
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "rigidity.png", dpi=120)
    except Exception as exc:  # the plot is optional
        print("no plot:", exc)


if __name__ == "__main__":
    main()
