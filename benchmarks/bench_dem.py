"""DEM throughput: jamjax (B = 1 and batched) against LAMMPS gran/hooke/history, same machine,
same run, same core (the process pins itself to one CPU before JAX or LAMMPS start).

N = 2000 and 16384 bidisperse disks at phi = 0.81, mu = 1, kn = kt = 2, gn = 3, gt = 1.5,
eta = 3, dt = t_c / 50, skin 0.3. The start is the same for both codes: random positions
relaxed by 200 frictionless DEM steps, with small random velocities and spins, written to a
LAMMPS data file. Writes ``benchmarks/results/dem_throughput.json`` (particle-steps per second
and a profile of the jamjax step). Usage: ``python benchmarks/bench_dem.py [--quick]``.
"""
from __future__ import annotations

import json
import os
import pathlib
import platform
import sys
import tempfile
import time

CORE = sorted(os.sched_getaffinity(0))[0]
os.sched_setaffinity(0, {CORE})
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import jamjax  # noqa: E402,F401
from jamjax import dem, dem_contacts as dc, lammps_io, packing  # noqa: E402

PARAMS = dict(kn=2.0, kt=2.0, gn=3.0, gt=1.5, mu=1.0, eta=3.0)


def start(n, seed=0):
    p = packing.random_packing(n, 0.81, seed=seed)
    soft = dem.simulator(p.radii, p.side, dem.DEMParams(frictional=False))
    s = np.asarray(soft.run(dem.stack([soft.init(p.positions)]), 200).position[0])
    rng = np.random.default_rng(seed)
    return packing.Packing(p.radii, p.side, s), 0.05 * rng.normal(size=(n, 2)), 0.05 * rng.normal(size=n)


def timed(fn, *args, repeat=5):
    out = fn(*args)
    jax.block_until_ready(out)
    t = time.perf_counter()
    for _ in range(repeat):
        out = fn(*args)
    jax.block_until_ready(out)
    return (time.perf_counter() - t) / repeat


def bench_jamjax(pk, v, w, batch, steps):
    sim = dem.simulator(pk.radii, pk.side, dem.DEMParams(**PARAMS))
    st = sim.init(pk.positions, velocity=v, omega=w)
    states = dem.stack([st] * batch)
    states = sim.run(states, 50, chunk=50)  # compile, settle capacities
    jax.block_until_ready(states)
    b0 = int(states.contacts.builds[0])
    t = time.perf_counter()
    states = sim.run(states, steps, chunk=steps)
    jax.block_until_ready(states)
    wall = time.perf_counter() - t
    builds = int(states.contacts.builds[0]) - b0
    return sim, dem.unstack(states)[0], {
        "batch": batch, "steps": steps, "wall_s": wall, "rebuilds": builds,
        "particle_steps_per_s": pk.n * batch * steps / wall, "capacity_K": int(states.contacts.capacity),
        "max_candidates": int(np.max(np.asarray(states.contacts.max_candidates))),
        "status": [dem.status_text(s) for s in np.asarray(states.status)],
    }


def profile(sim, st, pk, step_wall):
    """Cost of one force evaluation, one rebuild and one full step (one sample)."""
    forces = jax.jit(lambda s: sim.forces(s, True))
    grid = dc.make_grid(pk.side, pk.radii, sim.params.skin, sim.capacities()["cell"])
    rad = jnp.asarray(pk.radii)
    build = jax.jit(lambda s: dc.build(s.position, s.side, s.tilt, rad, sim.params.skin, grid, s.contacts))
    step = sim.step
    return {"force_eval_s": timed(forces, st), "rebuild_s": timed(build, st), "single_step_s": timed(step, st),
            "run_step_s": step_wall}


def bench_lammps(pk, v, w, steps, dt):
    import lammps_helpers
    if not lammps_helpers.available():
        return None
    with tempfile.TemporaryDirectory() as d:
        path = pathlib.Path(d) / "start.data"
        lammps_io.write_data(path, pk, v, w)
        deck = lammps_helpers.GranularDeck(path, dt=dt, **PARAMS)
        deck.run(50)
        t = time.perf_counter()
        deck.run(steps)
        wall = time.perf_counter() - t
        deck.close()
    return {"steps": steps, "wall_s": wall, "particle_steps_per_s": pk.n * steps / wall}


def main():
    quick = "--quick" in sys.argv
    cases = [(2000, 2000 if not quick else 200, [1, 4, 16]), (16384, 300 if not quick else 30, [1, 4])]
    results = {"machine": platform.processor() or platform.machine(), "cores_used": 1, "core": CORE,
               "jax": jax.__version__, "params": PARAMS, "phi": 0.81, "cases": []}
    for n, steps, batches in cases:
        pk, v, w = start(n)
        case = {"n": n, "jamjax": []}
        for b in batches:
            s = max(steps // b, 20)
            sim, st, r = bench_jamjax(pk, v, w, b, s)
            print(f"jamjax N={n} B={b}: {r['particle_steps_per_s']:.3g} particle-steps/s "
                  f"({r['rebuilds']} rebuilds in {s} steps, K={r['capacity_K']})", flush=True)
            case["jamjax"].append(r)
            if b == 1:
                case["profile"] = profile(sim, st, pk, r["wall_s"] / s)
                print("  profile:", case["profile"], flush=True)
        lmp = bench_lammps(pk, v, w, steps * 2, sim.dt)
        case["lammps"] = lmp
        if lmp:
            print(f"LAMMPS N={n}: {lmp['particle_steps_per_s']:.3g} particle-steps/s", flush=True)
            best = max(r["particle_steps_per_s"] for r in case["jamjax"])
            case["best_jamjax_over_lammps"] = best / lmp["particle_steps_per_s"]
        results["cases"].append(case)
    out = ROOT / "benchmarks" / "results" / "dem_throughput.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    if not quick:
        out.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
