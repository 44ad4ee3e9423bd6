"""DEM throughput: jamjax against LAMMPS gran/hooke/history, same machine, same run.

N = 2000 and 16384 bidisperse disks at phi = 0.81, mu = 1, kn = kt = 2, gn = 3, gt = 1.5,
eta = 3, dt = t_c / 50, skin 0.3. The start is the same for both codes: random positions
relaxed by 200 frictionless DEM steps, with small random velocities and spins, written to a
LAMMPS data file. Two cases per N: settling at rest (plain time steps) and sheared (an affine
step every CYCLE steps, ``sim.shear`` against ``change_box ... remap`` + ``run``).

One core: a worker pinned to one core runs jamjax (each batch size) and serial LAMMPS in the
same process, alternated REPEAT times; the best wall and CPU time of each are kept (the CPU
time of the process is what a loaded machine disturbs least). Whole machine: 8 samples of
N = 2000 on C = all cores (C JAX CPU devices, ``sim.run`` splits the batch) against C serial
LAMMPS processes at once, one per core. Writes ``benchmarks/results/dem_throughput.json``.
Usage: ``python benchmarks/bench_dem.py [--quick]``.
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
    os.environ["XLA_FLAGS"] = (
        f"--xla_force_host_platform_device_count={CORES} "
        "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
    )
    os.environ["OMP_NUM_THREADS"] = str(CORES)

import jax  # noqa: E402
import numpy as np  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import jamjax  # noqa: E402,F401
from jamjax import dem, lammps_io, packing  # noqa: E402

PARAMS = dict(kn=2.0, kt=2.0, gn=3.0, gt=1.5, mu=1.0, eta=3.0)
GAMMA_DOT = 1e-3  # shear rate of the sheared case (affine steps of GAMMA_DOT dt CYCLE every CYCLE steps)
CYCLE = 100
REPEAT = 2


def start(n, seed=0):
    p = packing.random_packing(n, 0.81, seed=seed)
    soft = dem.simulator(p.radii, p.side, dem.DEMParams(frictional=False))
    s = np.asarray(soft.run(dem.stack([soft.init(p.positions)]), 200).position[0])
    rng = np.random.default_rng(seed)
    return packing.Packing(p.radii, p.side, s), 0.05 * rng.normal(size=(n, 2)), 0.05 * rng.normal(size=n)


def clocks(fn):
    """(wall, CPU time of this process) of ``fn()``; the CPU time is what a loaded machine
    disturbs least (both codes run in this process, one thread each)."""
    c, t = time.process_time(), time.perf_counter()
    jax.block_until_ready(fn())
    return time.perf_counter() - t, time.process_time() - c


def jamjax_runner(pk, v, w, batch, steps, shear):
    """A function running ``steps`` time steps of a batch (settling, or ``shear``: affine steps
    of GAMMA_DOT dt CYCLE every CYCLE steps), warmed up (compiled, capacities settled)."""
    sim = dem.simulator(pk.radii, pk.side, dem.DEMParams(**PARAMS))
    states = dem.stack([sim.init(pk.positions, velocity=v, omega=w)] * batch)
    if shear:
        fn = lambda st: sim.shear(st, steps // CYCLE, GAMMA_DOT * sim.dt * CYCLE, CYCLE)  # noqa: E731
    else:
        fn = lambda st: sim.run(st, steps, chunk=steps)  # noqa: E731
    for _ in range(2):  # the second call sees the grown capacities: no compile in the timed calls
        jax.block_until_ready(fn(states))
    return sim, lambda: fn(states)


def lammps_runner(pk, v, w, steps, dt, shear, cores=1):
    from jamjax import lammps_decks as lammps_helpers

    if not lammps_helpers.available():
        return None
    lammps = lammps_helpers.load_lammps()
    args = ["-log", "none", "-screen", "none", "-nocite"]
    if cores > 1:
        args += ["-sf", "omp", "-pk", "omp", str(cores)]
    d = tempfile.mkdtemp()
    path = pathlib.Path(d) / "start.data"
    lammps_io.write_data(path, pk, v, w)
    lmp = lammps(cmdargs=args)
    for line in lammps_helpers.deck(path, dt=dt, **PARAMS):
        if line:
            lmp.command(line)
    lmp.command("run 50")

    def run():
        if not shear:
            lmp.command(f"run {steps}")
            return
        for _ in range(steps // CYCLE):
            lmp.command(f"change_box all xy delta {GAMMA_DOT * dt * CYCLE * pk.side!r} remap units box")
            lmp.command(f"run {CYCLE} post no")

    return run


def worker(quick):
    """One core: jamjax (each batch) and LAMMPS serial alternated, REPEAT rounds, best of each."""
    repeat = 1 if quick else REPEAT
    cases = [(2000, 200 if quick else 2000, [1, 4, 16]), (16384, 40 if quick else 300, [1, 4])]
    out = {"cores": 1, "cpus": sorted(os.sched_getaffinity(0)), "cases": []}
    for n, steps, bs in cases:
        pk, v, w = start(n)
        for shear in (False, True):
            mode = "shear" if shear else "settle"
            runners = {}
            for b in bs:
                s = max(steps // b // CYCLE, 1) * CYCLE
                sim, fn = jamjax_runner(pk, v, w, b, s, shear)
                runners[f"jamjax B={b}"] = (fn, n * b * s, sim)
            runners["lammps"] = (lammps_runner(pk, v, w, steps, sim.dt, shear), n * steps, None)
            best = {k: [float("inf"), float("inf")] for k in runners}
            for _ in range(repeat):
                for k, (fn, _, _) in runners.items():
                    if fn is not None:
                        wall, cpu = clocks(fn)
                        best[k] = [min(best[k][0], wall), min(best[k][1], cpu)]
            case = {"n": n, "mode": mode, "load_average": os.getloadavg(), "rows": {}}
            for k, (fn, work, sim) in runners.items():
                if fn is None:
                    continue
                row = {
                    "wall_s": best[k][0],
                    "cpu_s": best[k][1],
                    "particle_steps": work,
                    "particle_steps_per_s_wall": work / best[k][0],
                    "particle_steps_per_s_cpu": work / best[k][1],
                }
                if sim is not None:
                    row["capacities"] = sim.capacities.as_dict()
                case["rows"][k] = row
            if "lammps" in case["rows"]:
                lw = case["rows"]["lammps"]["particle_steps_per_s_wall"]
                lc = case["rows"]["lammps"]["particle_steps_per_s_cpu"]
                jj = [r for k, r in case["rows"].items() if k != "lammps"]
                case["best_jamjax_over_lammps_wall"] = max(r["particle_steps_per_s_wall"] for r in jj) / lw
                case["best_jamjax_over_lammps_cpu"] = max(r["particle_steps_per_s_cpu"] for r in jj) / lc
            for k, r in case["rows"].items():
                print(
                    f"[1 core] N={n} {mode} {k}: {r['particle_steps_per_s_wall']:.3g} (wall) "
                    f"{r['particle_steps_per_s_cpu']:.3g} (cpu) particle-steps/s",
                    file=sys.stderr,
                    flush=True,
                )
            out["cases"].append(case)
    print(json.dumps(out))


def machine_worker(quick):
    """Whole machine: 8 samples of N = 2000 on C devices (one per core) in this process."""
    steps = 100 if quick else 1000
    pk, v, w = start(2000)
    sim, fn = jamjax_runner(pk, v, w, 8, steps, False)
    best = min(clocks(fn)[0] for _ in range(1 if quick else REPEAT))
    print(
        json.dumps(
            {
                "cores": CORES,
                "devices": jax.local_device_count(),
                "batch": 8,
                "n": 2000,
                "steps": steps,
                "wall_s": best,
                "particle_steps_per_s": 2000 * 8 * steps / best,
            }
        )
    )


def lammps_worker(quick):
    """One serial LAMMPS process (pinned by the driver) running N = 2000 for the machine test."""
    steps = 100 if quick else 1000
    pk, v, w = start(2000)
    sim = dem.simulator(pk.radii, pk.side, dem.DEMParams(**PARAMS))
    fn = lammps_runner(pk, v, w, steps, sim.dt, False)
    print(json.dumps({"wall_s": clocks(fn)[0], "steps": steps}))


def _run_json(args, cpus):
    return subprocess.Popen(
        [sys.executable, __file__] + args,
        stdout=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: os.sched_setaffinity(0, cpus),
    )


def machine(quick):
    """8 samples of N = 2000 on all C cores (C devices) against C concurrent LAMMPS processes."""
    cpus = sorted(os.sched_getaffinity(0))
    flag = ["--quick"] if quick else []
    jj = json.loads(
        _run_json(["--worker", "machine", "--cores", str(len(cpus))] + flag, set(cpus))
        .communicate()[0]
        .splitlines()[-1]
    )
    procs = [_run_json(["--worker", "lammps"] + flag, {c}) for c in cpus]
    outs = [json.loads(p.communicate()[0].splitlines()[-1]) for p in procs]
    lmp = sum(2000 * o["steps"] / o["wall_s"] for o in outs)
    return {
        "jamjax": jj,
        "lammps_processes": outs,
        "lammps_particle_steps_per_s": lmp,
        "jamjax_over_lammps": jj["particle_steps_per_s"] / lmp,
        "load_average": os.getloadavg(),
    }


def main():
    quick = "--quick" in sys.argv
    if WORKER:
        kind = sys.argv[sys.argv.index("--worker") + 1]
        return {"core": worker, "machine": machine_worker, "lammps": lammps_worker}[kind](quick)
    results = {
        "machine": platform.processor() or platform.machine(),
        "jax": jax.__version__,
        "params": PARAMS,
        "phi": 0.81,
        "shear": {"gamma_dot": GAMMA_DOT, "cycle_steps": CYCLE},
        "command": " ".join(["python"] + sys.argv),
        "load_average_start": os.getloadavg(),
    }
    cpu0 = {sorted(os.sched_getaffinity(0))[0]}
    res = _run_json(["--worker", "core"] + (["--quick"] if quick else []), cpu0).communicate()[0]
    results["one_core"] = json.loads(res.strip().splitlines()[-1])
    results["whole_machine"] = machine(quick)
    out = ROOT / "benchmarks" / "results" / "dem_throughput.json"
    if not quick:
        out.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
