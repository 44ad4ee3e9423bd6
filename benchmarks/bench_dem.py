"""DEM throughput: jamjax (B = 1 and batched) against LAMMPS gran/hooke/history, same machine,
same run, same cores.

N = 2000 and 16384 bidisperse disks at phi = 0.81, mu = 1, kn = kt = 2, gn = 3, gt = 1.5,
eta = 3, dt = t_c / 50, skin 0.3. The start is the same for both codes: random positions
relaxed by 200 frictionless DEM steps, with small random velocities and spins, written to a
LAMMPS data file. The driver runs one worker process per core count C (1 and 2): the worker
pins itself to C cores before JAX or LAMMPS start, gives JAX C CPU devices
(``--xla_force_host_platform_device_count=C``, one thread each; ``sim.run`` splits a batch over
them) and runs LAMMPS serially (C = 1) or with ``-sf omp -pk omp C``, in the same process.
Writes ``benchmarks/results/dem_throughput.json``. Usage: ``python benchmarks/bench_dem.py [--quick]``.
"""
from __future__ import annotations

import json
import os
import pathlib
import platform
import subprocess
import sys
import tempfile
import time

WORKER = "--worker" in sys.argv
CORES = int(sys.argv[sys.argv.index("--cores") + 1]) if "--cores" in sys.argv else 1
if WORKER:
    _cpus = sorted(os.sched_getaffinity(0))[:CORES]
    os.sched_setaffinity(0, set(_cpus))
    os.environ["XLA_FLAGS"] = (f"--xla_force_host_platform_device_count={CORES} "
                               "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
    os.environ["OMP_NUM_THREADS"] = str(CORES)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import jamjax  # noqa: E402,F401
from jamjax import dem, lammps_io, packing  # noqa: E402
from jamjax.dem import contacts as dc  # noqa: E402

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
    """Cost of one rebuild and of one step inside the jitted loop (occupied slots only), and of
    a force evaluation and a single jitted step on all K slots (``sim.forces``, ``sim.step``)."""
    forces = jax.jit(lambda s: sim.forces(s, True))
    grid = dc.make_grid(pk.side, pk.radii, sim.params.skin, sim.capacities["cell"])
    rad = jnp.asarray(pk.radii)
    build = jax.jit(lambda s: dc.build(s.position, s.side, s.tilt, rad, sim.params.skin, grid, s.contacts))
    step = sim.step
    return {"force_eval_all_slots_s": timed(forces, st), "rebuild_s": timed(build, st),
            "single_step_all_slots_s": timed(step, st), "run_step_s": step_wall}


def bench_lammps(pk, v, w, steps, dt, cores):
    from jamjax import lammps_decks as lammps_helpers
    if not lammps_helpers.available():
        return None
    lammps = lammps_helpers.load_lammps()
    args = ["-log", "none", "-screen", "none", "-nocite"]
    if cores > 1:
        args += ["-sf", "omp", "-pk", "omp", str(cores)]
    with tempfile.TemporaryDirectory() as d:
        path = pathlib.Path(d) / "start.data"
        lammps_io.write_data(path, pk, v, w)
        lmp = lammps(cmdargs=args)
        for line in lammps_helpers.deck(path, dt=dt, **PARAMS):
            if line:
                lmp.command(line)
        lmp.command("run 50")
        t = time.perf_counter()
        lmp.command(f"run {steps}")
        wall = time.perf_counter() - t
        lmp.close()
    return {"steps": steps, "wall_s": wall, "particle_steps_per_s": pk.n * steps / wall,
            "mode": "serial" if cores == 1 else f"-sf omp -pk omp {cores}"}


def worker(quick):
    c = CORES
    batches = {1: ([1, 4, 16], [1, 4]), 2: ([2, 4, 16], [2, 4])}[min(c, 2)]
    cases = [(2000, 2000 if not quick else 200, batches[0]), (16384, 300 if not quick else 30, batches[1])]
    out = {"cores": c, "cpus": sorted(os.sched_getaffinity(0)), "devices": jax.local_device_count(), "cases": []}
    for n, steps, bs in cases:
        pk, v, w = start(n)
        case = {"n": n, "jamjax": []}
        for b in bs:
            s = max(steps // b, 20)
            sim, st, r = bench_jamjax(pk, v, w, b, s)
            print(f"[{c} core(s)] jamjax N={n} B={b}: {r['particle_steps_per_s']:.3g} particle-steps/s "
                  f"({r['rebuilds']} rebuilds in {s} steps, K={r['capacity_K']}, P={sim.capacities['P']})",
                  file=sys.stderr, flush=True)
            r["capacity_P"] = sim.capacities["P"]
            case["jamjax"].append(r)
            if b == bs[0] and c == 1:
                case["profile"] = profile(sim, st, pk, r["wall_s"] / s)
        lmp = bench_lammps(pk, v, w, steps * 2, sim.dt, c)
        case["lammps"] = lmp
        if lmp:
            print(f"[{c} core(s)] LAMMPS N={n}: {lmp['particle_steps_per_s']:.3g} particle-steps/s",
                  file=sys.stderr, flush=True)
            best = max(r["particle_steps_per_s"] for r in case["jamjax"])
            case["best_jamjax_over_lammps"] = best / lmp["particle_steps_per_s"]
        out["cases"].append(case)
    print(json.dumps(out))


def main():
    quick = "--quick" in sys.argv
    if WORKER:
        return worker(quick)
    results = {"machine": platform.processor() or platform.machine(), "jax": jax.__version__, "params": PARAMS,
               "phi": 0.81, "runs": []}
    ncpu = len(os.sched_getaffinity(0))
    for cores in [c for c in (1, 2) if c <= ncpu]:
        args = [sys.executable, __file__, "--worker", "--cores", str(cores)] + (["--quick"] if quick else [])
        res = subprocess.run(args, check=True, stdout=subprocess.PIPE, text=True)
        results["runs"].append(json.loads(res.stdout.strip().splitlines()[-1]))
    out = ROOT / "benchmarks" / "results" / "dem_throughput.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    if not quick:
        out.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
