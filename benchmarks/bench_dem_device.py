"""The pure-JAX DEM on an accelerator, beside the CPU engines: particle-steps per second.

For each N and batch size B: random packings at phi = 0.81 (Morton-ordered), the paper's contact
law (mu = 1), a settling run, then ``--steps`` time steps of sheared DEM (``Simulator.shear``:
affine steps of dg = 1e-4 every 27 steps, gdot = 1e-4) timed after a warm-up call that compiles.
The jax engine runs the batch on the default JAX backend, sharded over the local devices when B
is a multiple of their count (``jamjax.dem.compiled.sharded_chunk``); the numba engine, on the
CPU, one thread (``--numba-threads``), is timed at the same N beside it. Writes
``benchmarks/results/dem_device.json`` with the device named (``jax.devices()``), the float64
check and every timing.

    python benchmarks/bench_dem_device.py                       # N = 16384 ... 1048576, B = 1, 4, 16
    python benchmarks/bench_dem_device.py --n 16384 --batch 1 --steps 270 --no-numba   # a quick check

An absolute time counts only on the accelerator it names; on a CPU backend the jax rows are the
jitted reference path, not an accelerator figure.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import time

import numpy as np

RESULTS = pathlib.Path(__file__).parent / "results"


def _states(dem, packing, n, b, engine, threads=None):
    packs = [packing.ordered(packing.random_packing(n, 0.81, seed=s)) for s in range(b)]
    sim = dem.simulator(packs[0].radii, packs[0].side, dem.DEMParams(mu=1.0), engine=engine, threads=threads)
    states = dem.stack([sim.init(p.positions) for p in packs])
    return sim, sim.run(states, 200, chunk=200)


def _time(sim, states, steps, per_cycle=27, dg=1e-4):
    cycles = max(1, steps // per_cycle)
    out = sim.shear(states, 1, dg, per_cycle)  # compile / warm the caches
    np.asarray(out.position)
    t0 = time.perf_counter()
    out = sim.shear(out, cycles, dg, per_cycle)
    np.asarray(out.position)  # wait for the device
    dt = time.perf_counter() - t0
    n, b = out.position.shape[1], out.position.shape[0]
    status = np.asarray(out.status)
    return dict(
        seconds=dt,
        steps=cycles * per_cycle,
        particle_steps_per_s=cycles * per_cycle * n * b / dt,
        status=status.tolist(),
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[16384, 65536, 262144, 1048576])
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 4, 16])
    ap.add_argument("--steps", type=int, default=2700, help="timed DEM steps per run")
    ap.add_argument("--no-numba", action="store_true", help="skip the CPU engine rows")
    ap.add_argument("--numba-threads", type=int, default=1)
    ap.add_argument("--max-particles", type=int, default=16_777_216, help="skip N x B above this (memory)")
    ap.add_argument("--out", default=str(RESULTS / "dem_device.json"))
    args = ap.parse_args()

    import jax

    import jamjax  # noqa: F401  (float64)
    from jamjax import dem, packing

    devices = [str(d) for d in jax.devices()]
    res = dict(
        backend=jax.default_backend(),
        devices=devices,
        device_kind=[getattr(d, "device_kind", "") for d in jax.devices()],
        float64=bool(jax.config.jax_enable_x64),
        host=platform.node(),
        cpu_count=os.cpu_count(),
        args=vars(args),
        rows=[],
    )
    print(f"backend {res['backend']}: {', '.join(res['device_kind']) or devices}", flush=True)
    for n in args.n:
        numba_rate = None
        if not args.no_numba:
            sim, st = _states(dem, packing, n, 1, "numba", args.numba_threads)
            r = _time(sim, st, args.steps)
            numba_rate = r["particle_steps_per_s"]
            res["rows"].append(dict(engine="numba", n=n, batch=1, threads=args.numba_threads, **r))
            print(
                f"N = {n:8d}  numba B = 1 ({args.numba_threads} thread): {numba_rate:.3g} particle-steps/s", flush=True
            )
        for b in args.batch:
            if n * b > args.max_particles:
                continue
            sim, st = _states(dem, packing, n, b, "jax")
            r = _time(sim, st, args.steps)
            row = dict(engine="jax", n=n, batch=b, **r)
            if numba_rate:
                row["vs_numba_one_core"] = r["particle_steps_per_s"] / numba_rate
            res["rows"].append(row)
            extra = f" ({row['vs_numba_one_core']:.1f}x numba on one core)" if numba_rate else ""
            print(f"N = {n:8d}  jax   B = {b:3d}: {r['particle_steps_per_s']:.3g} particle-steps/s{extra}", flush=True)
    pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    pathlib.Path(args.out).write_text(json.dumps(res, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
