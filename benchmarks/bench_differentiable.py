"""Benchmark of the differentiable-physics tools; writes benchmarks/results/differentiable.json.

  moduli:  wall time of ``elasticity.moduli`` (one sample, jit warm, compile time reported apart)
           on FIRE-minimised packings at phi = 0.88 versus N;
  rank:    wall time of ``RigidityMatrix.compute`` (matrix by jacfwd + dense SVD) versus N on
           diluted periodic triangular lattices (z = 3.4 frictionless k = 2; frictional k = 3 with
           15 % sliding contacts), with the (k, 2) pebble game's time and counts alongside;
  scaling: G and P of packings at several phi above phi_J (N = 128, 4 seeds each), and the
           fitted exponent of G ~ P^a.
Usage: PYTHONPATH=. python benchmarks/bench_differentiable.py [--part moduli|rank|scaling|all] [--quick]
Times are best-of-3 wall-clock seconds on this machine (2 shared cores: noisy).
"""

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

import jamjax
from jamjax import elasticity
from jamjax.minimize import Minimizer
from jamjax.rigidity_matrix import RigidityMatrix
from rigidity import PebbleGame, pebble_edges

OUT = Path(__file__).resolve().parent / "results" / "differentiable.json"


def timed(fn, repeat=3):
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def packings(n, phis, seeds):
    """Minimised (f_tol 1e-13) packings: x (B, N, 2), radii, sides, pairs, converged."""
    ps = [jamjax.random_packing(n, phi, seed=s) for phi in phis for s in seeds]
    x = np.stack([p.cartesian() for p in ps])
    sides = np.array([p.side for p in ps])
    m = Minimizer(ps[0].radii, f_tol=1e-13, max_iterations=400_000)
    r = m.minimize(x, sides, np.zeros(len(ps)))
    return np.asarray(r.x), ps[0].radii, sides, r.idx, r.converged


def bench_moduli(ns):
    rows = []
    for n in ns:
        t0 = time.perf_counter()
        x, radii, sides, idx, conv = packings(n, [0.88], [0])
        t_min = time.perf_counter() - t0
        t0 = time.perf_counter()
        out = elasticity.moduli(x, radii, sides, np.zeros(1), pairs=idx)
        t_first = time.perf_counter() - t0
        t, out = timed(lambda: elasticity.moduli(x, radii, sides, np.zeros(1), pairs=idx))
        rows.append(
            dict(
                n=n,
                seconds=t,
                first_call_seconds=t_first,
                minimise_seconds=t_min,
                shear_modulus=float(out["shear_modulus"][0]),
                bulk_modulus=float(out["bulk_modulus"][0]),
                converged=bool(out["converged"][0]),
                cg_residual=float(out["cg_residual"][0]),
                fire_converged=bool(conv[0]),
            )
        )
        print("moduli", rows[-1], flush=True)
    return rows


def lattice(n_side, z, rng):
    n = n_side * n_side
    i, j = np.meshgrid(np.arange(n_side), np.arange(n_side), indexing="ij")
    v = (i * n_side + j).ravel()
    nb = [
        (((i + 1) % n_side) * n_side + j, (1.0, 0.0)),
        ((i * n_side + (j + 1) % n_side), (0.5, 0.866)),
        ((((i + 1) % n_side) * n_side + (j - 1) % n_side), (0.5, -0.866)),
    ]
    e = np.concatenate([np.stack([v, w.ravel()], 1) for w, _ in nb])
    b = np.concatenate([np.tile(d, (n, 1)) for _, d in nb])
    b = b + rng.normal(scale=0.05, size=b.shape)  # generic directions
    keep = np.sort(rng.permutation(len(e))[: int(round(z * n / 2))])
    return n, e[keep], b[keep]


def bench_rank(sides_k2, sides_k3):
    rng = np.random.default_rng(0)
    rows = []
    for k, sides in ((2, sides_k2), (3, sides_k3)):
        for s in sides:
            n, e, b = lattice(s, 3.4 if k == 2 else 3.0, rng)
            stick = None if k == 2 else rng.random(len(e)) > 0.15
            rm = RigidityMatrix(k, 2)
            t, _ = timed(lambda: rm.compute(e, b, n, sticking=stick), repeat=1 if n * k > 3000 else 3)
            pe, mult = pebble_edges(e, k, None if stick is None else ~stick)
            g = PebbleGame(k, 2)
            tp, _ = timed(lambda: g.compute(pe, n, mult))
            rows.append(
                dict(
                    k=k,
                    n=n,
                    columns=k * n,
                    rows=rm.n_rows,
                    seconds=t,
                    pebble_seconds=tp,
                    matrix_independent=rm.n_independent,
                    pebble_independent=g.n_independent,
                    n_floppy=rm.n_floppy,
                    sigma_min_kept=rm.sigma_min_kept,
                    sigma_max_dropped=rm.sigma_max_dropped,
                )
            )
            print("rank", rows[-1], flush=True)
    return rows


def bench_scaling(quick):
    phis = [0.85, 0.86, 0.88, 0.90, 0.93] if quick else [0.85, 0.855, 0.86, 0.87, 0.88, 0.90, 0.93, 0.96]
    seeds = [1, 2, 3, 4]
    x, radii, sides, idx, conv = packings(128, phis, seeds)
    out = elasticity.moduli(x, radii, sides, np.zeros(len(sides)), pairs=idx)
    rows = [
        dict(
            phi=float(np.sum(np.pi * radii**2) / sides[b] ** 2),
            seed=seeds[b % len(seeds)],
            pressure=float(out["pressure"][b]),
            shear_modulus=float(out["shear_modulus"][b]),
            bulk_modulus=float(out["bulk_modulus"][b]),
            n_rattlers=int(out["n_rattlers"][b]),
            converged=bool(out["converged"][b] and conv[b]),
        )
        for b in range(len(sides))
    ]
    ok = [r for r in rows if r["converged"] and r["pressure"] > 0]
    pos = [r for r in ok if r["shear_modulus"] > 0]
    p = np.array([r["pressure"] for r in pos])
    fit = {}
    if len(pos) >= 3:
        a, c = np.polyfit(np.log(p), np.log([r["shear_modulus"] for r in pos]), 1)
        ak, ck = np.polyfit(np.log(p), np.log([r["bulk_modulus"] for r in pos]), 1)
        fit = dict(
            g_exponent=float(a),
            g_prefactor=float(np.exp(c)),
            k_exponent=float(ak),
            n_fit=len(pos),
            n_negative_g=len(ok) - len(pos),
            n_samples=len(rows),
        )
    for r in rows:
        print("scaling", r, flush=True)
    print("fit", fit, flush=True)
    return dict(n=128, samples=rows, fit=fit)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--part", default="all", choices=("moduli", "rank", "scaling", "all"))
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    res = json.loads(OUT.read_text()) if OUT.exists() else {}
    res["machine"] = platform.processor() or platform.machine()
    if args.part in ("moduli", "all"):
        res["moduli"] = bench_moduli([64, 128, 256] if args.quick else [64, 128, 256, 512, 1024, 2048])
    if args.part in ("rank", "all"):
        res["rank"] = bench_rank(
            [8, 16] if args.quick else [8, 16, 24, 32, 40], [8, 16] if args.quick else [8, 16, 24, 32]
        )
    if args.part in ("scaling", "all"):
        res["scaling"] = bench_scaling(args.quick)
    OUT.parent.mkdir(exist_ok=True)
    OUT.write_text(json.dumps(res, indent=1))
    print("wrote", OUT)


if __name__ == "__main__":
    main()
