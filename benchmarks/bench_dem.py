"""DEM throughput: jamjax (both engines) against LAMMPS gran/hooke/history, same machine, same run.

N = 2000 and 16384 bidisperse disks at phi = 0.81, mu = 1, kn = kt = 2, gn = 3, gt = 1.5,
eta = 3, dt = t_c / 50, skin 0.3. The start is the same for both codes: random positions
relaxed by 200 frictionless DEM steps, with small random velocities and spins, written to a
LAMMPS data file. Two cases per N: settling at rest (plain time steps) and sheared (an affine
step every CYCLE steps, ``sim.shear`` against ``change_box ... remap`` + ``run``).

One core: a worker pinned to one core (``NUMBA_NUM_THREADS=1``) runs jamjax (the ``jax`` and
``numba`` engines, each batch size) and serial LAMMPS in the same process, alternated REPEAT
times; the best wall and CPU time of each are kept (the CPU time of the process is what a
loaded machine disturbs least). Whole machine: 8 samples of N = 2000 on C = all cores (numba:
C threads over the samples; jax: C JAX CPU devices, ``sim.run`` splits the batch) against C
serial LAMMPS processes at once, one per core. Scan: the numba engine's cost per particle-step
from N = 256 to 65536 (one core, settling). Writes ``benchmarks/results/dem_throughput.json``.
Usage: ``python benchmarks/bench_dem.py [--quick] [--no-jax] [--machine-only]`` (``--no-jax``:
skip the jax engine's rows, whose compiles take minutes at large N; ``--machine-only``: the
whole-machine comparison alone, written to ``benchmarks/results/dem_machine.json`` unless
``--no-write``, as ``bench_dem_ab.py`` runs it).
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
    os.environ["NUMBA_NUM_THREADS"] = str(CORES)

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
MACHINE_STEPS = 4000  # time steps of the whole-machine runs (LAMMPS ~1 s each: long enough to overlap)
ENGINES = ("numba",) if "--no-jax" in sys.argv else ("jax", "numba")


def start(n, seed=0, ordered=True):
    p = packing.random_packing(n, 0.81, seed=seed)
    p = packing.ordered(p) if ordered else p  # ordered: as the DEM protocols start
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


def jamjax_runner(pk, v, w, batch, steps, shear, engine):
    """A function running ``steps`` time steps of a batch (settling, or ``shear``: affine steps
    of GAMMA_DOT dt CYCLE every CYCLE steps), warmed up (compiled, capacities settled)."""
    sim = dem.simulator(pk.radii, pk.side, dem.DEMParams(**PARAMS), engine=engine)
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
    cases = [
        (2000, 200 if quick else 2000, {"jax": [1], "numba": [1, 4]}),
        (16384, 100 if quick else 300, {"jax": [1], "numba": [1]}),
    ]
    out = {"cores": 1, "cpus": sorted(os.sched_getaffinity(0)), "numba_threads": 1, "cases": []}
    for n, steps, engines in cases:
        pk, v, w = start(n)
        for shear in (False, True):
            mode = "shear" if shear else "settle"
            runners = {}
            for engine, bs in engines.items():
                if engine not in ENGINES:
                    continue
                for b in bs:
                    s = max(steps // b // CYCLE, 1) * CYCLE
                    sim, fn = jamjax_runner(pk, v, w, b, s, shear, engine)
                    runners[f"{engine} B={b}"] = (fn, n * b * s, sim)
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
                for engine in ENGINES:
                    jj = [r for k, r in case["rows"].items() if k.startswith(engine + " ")]
                    case[f"best_{engine}_over_lammps_wall"] = max(r["particle_steps_per_s_wall"] for r in jj) / lw
                    case[f"best_{engine}_over_lammps_cpu"] = max(r["particle_steps_per_s_cpu"] for r in jj) / lc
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
    """Whole machine: 8 samples of N = 2000 on C cores in this process (numba: C threads over
    the samples; jax: C devices, one per core)."""
    engine = sys.argv[sys.argv.index("--engine") + 1]
    steps = 100 if quick else MACHINE_STEPS
    pk, v, w = start(2000)
    sim, fn = jamjax_runner(pk, v, w, 8, steps, False, engine)
    times = [clocks(fn) for _ in range(1 if quick else REPEAT)]
    best = min(t[0] for t in times)
    print(
        json.dumps(
            {
                "engine": engine,
                "cores": CORES,
                "devices": jax.local_device_count(),
                "numba_threads": int(os.environ["NUMBA_NUM_THREADS"]),
                "batch": 8,
                "n": 2000,
                "steps": steps,
                "wall_s": best,
                "cpu_s": min(t[1] for t in times),
                "particle_steps_per_s": 2000 * 8 * steps / best,
            }
        )
    )


def scan_worker(quick):
    """The numba engine's CPU time per particle-step against N (one core, settling, B = 1)."""
    rows = []
    for n in (256, 1024, 2000, 4096, 16384) + (() if quick else (65536,)):
        steps = max(int(2e6 // n) // 50 * 50, 100)
        pk, v, w = start(n)
        sim, fn = jamjax_runner(pk, v, w, 1, steps, False, "numba")
        wall, cpu = min(clocks(fn) for _ in range(3))
        rows.append(
            {"n": n, "steps": steps, "wall_s": wall, "cpu_s": cpu, "ns_per_particle_step_cpu": 1e9 * cpu / n / steps}
        )
        print(f"[scan] N={n}: {rows[-1]['ns_per_particle_step_cpu']:.1f} ns per particle-step (cpu)", file=sys.stderr)
    low = min(r["ns_per_particle_step_cpu"] for r in rows)
    print(json.dumps({"rows": rows, "max_over_min": max(r["ns_per_particle_step_cpu"] for r in rows) / low}))


def lammps_worker(quick):
    """One serial LAMMPS process (pinned by the driver) running N = 2000 for the machine test."""
    steps = 100 if quick else MACHINE_STEPS
    pk, v, w = start(2000)
    sim = dem.simulator(pk.radii, pk.side, dem.DEMParams(**PARAMS))
    fn = lammps_runner(pk, v, w, steps, sim.dt, False)
    wall, cpu = clocks(fn)
    print(json.dumps({"wall_s": wall, "cpu_s": cpu, "steps": steps}))


def _run_json(args, cpus):
    return subprocess.Popen(
        [sys.executable, __file__] + args,
        stdout=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: os.sched_setaffinity(0, cpus),
    )


def machine(quick):
    """8 samples of N = 2000 on all C cores against C concurrent LAMMPS processes (LAMMPS
    measured before and after the jamjax engines, the better kept)."""
    cpus = sorted(os.sched_getaffinity(0))
    flag = ["--quick"] if quick else []

    def lammps():
        procs = [_run_json(["--worker", "lammps"] + flag, {c}) for c in cpus]
        outs = [json.loads(p.communicate()[0].splitlines()[-1]) for p in procs]
        return outs, sum(2000 * o["steps"] / o["wall_s"] for o in outs)

    out = {"load_average": os.getloadavg()}
    outs, lmp = lammps()
    for engine in ENGINES:
        args = ["--worker", "machine", "--cores", str(len(cpus)), "--engine", engine] + flag
        jj = json.loads(_run_json(args, set(cpus)).communicate()[0].splitlines()[-1])
        out[engine] = jj
        print(f"[machine] {engine}: {jj['particle_steps_per_s']:.3g} particle-steps/s (wall)", file=sys.stderr)
    outs2, lmp2 = lammps()
    if lmp2 > lmp:
        outs, lmp = outs2, lmp2
    print(f"[machine] {len(cpus)} x LAMMPS: {lmp:.3g} particle-steps/s (wall)", file=sys.stderr)
    out.update({"lammps_processes": outs, "lammps_particle_steps_per_s": lmp})
    for engine in ENGINES:
        out[f"{engine}_over_lammps"] = out[engine]["particle_steps_per_s"] / lmp
        # CPU time: particle-steps per CPU-second of the jamjax process (all its threads) times C
        # cores, over the sum of the C LAMMPS processes' particle-steps per CPU-second
        jj = out[engine]
        rate = len(cpus) * 2000 * jj["batch"] * jj["steps"] / jj["cpu_s"]
        out[f"{engine}_over_lammps_cpu"] = rate / sum(2000 * o["steps"] / o["cpu_s"] for o in outs)
    return out


def main():
    quick = "--quick" in sys.argv
    if WORKER:
        kind = sys.argv[sys.argv.index("--worker") + 1]
        return {"core": worker, "machine": machine_worker, "lammps": lammps_worker, "scan": scan_worker}[kind](quick)
    results = {
        "machine": platform.processor() or platform.machine(),
        "jax": jax.__version__,
        "numba_cpu": jamjax.NUMBA_CPU,  # the CPU model numba tuned for (jamjax.numba_cpu)
        "params": PARAMS,
        "phi": 0.81,
        "shear": {"gamma_dot": GAMMA_DOT, "cycle_steps": CYCLE},
        "command": " ".join(["python"] + sys.argv),
        "load_average_start": os.getloadavg(),
    }
    if "--machine-only" in sys.argv:  # the whole-machine comparison alone, into dem_machine.json
        results["whole_machine"] = machine(quick)
        if not quick and "--no-write" not in sys.argv:  # bench_dem_ab.py keeps its own results
            (ROOT / "benchmarks" / "results" / "dem_machine.json").write_text(json.dumps(results, indent=2) + "\n")
        print(json.dumps(results, indent=2))
        return
    cpu0 = {sorted(os.sched_getaffinity(0))[0]}
    res = _run_json(["--worker", "core"] + sys.argv[1:], cpu0).communicate()[0]
    results["one_core"] = json.loads(res.strip().splitlines()[-1])
    results["whole_machine"] = machine(quick)
    res = _run_json(["--worker", "scan"] + (["--quick"] if quick else []), cpu0).communicate()[0]
    results["numba_scan"] = json.loads(res.strip().splitlines()[-1])
    out = ROOT / "benchmarks" / "results" / "dem_throughput.json"
    if not quick:
        out.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    if {"-h", "--help"} & set(sys.argv[1:]):  # the flags are read by hand: say what they are, run nothing
        print(__doc__)
        sys.exit(0)
    main()
