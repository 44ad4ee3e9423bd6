"""All-pairs versus cell-list FIRE cost per iteration, to set ``neighbors.ALL_PAIRS_BELOW``.

Relaxes B = 4 random packings at phi = 0.86 for a fixed number of FIRE iterations in both modes
(compile excluded: each mode runs once before timing) and prints/saves seconds per iteration.
Usage: python benchmarks/bench_neighbors.py  -> benchmarks/results/neighbors.json
"""

import json
import pathlib
import time

import jax.numpy as jnp

import jamjax
from jamjax.minimize import Minimizer
from jamjax.neighbors import NeighborManager

OUT = pathlib.Path(__file__).parent / "results" / "neighbors.json"


def time_mode(n, mode, b=4, iters=2000):
    ps = [jamjax.random_packing(n, 0.86, seed=s) for s in range(b)]
    x = jnp.stack([jnp.asarray(p.cartesian()) for p in ps])
    sides = jnp.array([p.side for p in ps])
    m = Minimizer(ps[0].radii, 1e-12, iters, NeighborManager(ps[0].radii, mode=mode))
    m.minimize(x, sides, jnp.zeros(b))  # compile
    t = time.perf_counter()
    r = m.minimize(x, sides, jnp.zeros(b))
    dt = time.perf_counter() - t
    return dt / max(int(r.iterations.max()), 1), int(r.iterations.max()), m.neighbors.stats.builds


def main():
    rows = []
    for n in (32, 64, 96, 128, 192, 256, 512):
        ap = time_mode(n, "all-pairs")
        cl = time_mode(n, "cell-list") if n >= 96 else (float("nan"), 0, 0)
        rows.append(
            dict(
                n=n,
                all_pairs_s_per_iter=ap[0],
                cell_list_s_per_iter=cl[0],
                iterations=ap[1],
                cell_list_builds=cl[2],
                ratio_cell_over_all=cl[0] / ap[0],
            )
        )
        print(
            f"N = {n:4d}: all-pairs {ap[0] * 1e6:8.1f} us/iter, cell-list {cl[0] * 1e6:8.1f} us/iter "
            f"(B = 4; cell/all = {cl[0] / ap[0]:.2f})",
            flush=True,
        )
    OUT.parent.mkdir(exist_ok=True)
    OUT.write_text(json.dumps(dict(batch=4, phi=0.86, rows=rows), indent=2) + "\n")
    print(f"saved {OUT}")


if __name__ == "__main__":
    main()
