"""Finite-rate shear cycles with the neighbour list kept across affine steps against a rebuild at
every cycle's setup (what LAMMPS's ``run`` setup does after ``change_box``), numba engine: the
host loop (one setup and one time-step kernel call per cycle) with a rebuild every cycle
(``rebuild``) and with kept lists (``kept_loop``), and all the cycles in one kernel call with kept
lists (``kept``, ``jamjax.dem.kernel_cycles``, what ``sim.shear`` runs on one thread per sample).

For each N a fresh process prepares the start of ``bench_dem.py`` (phi = 0.81, frictional, the
protocols' spatial order), then times ``sim.shear`` on a batch of one sample on one thread at
GAMMA_DOT, for several DEM steps per cycle (the cycle's strain step is GAMMA_DOT dt x steps), in
calls of CALL_CYCLES cycles as a run makes them (each with its end-of-call rebuild), the
three ways alternated ROUNDS times, best of the rounds, with a bit-for-bit check of the end states
and the rebuilds each made. Writes
``benchmarks/results/dem_kept_lists.json`` and ``.png``. ``--split``: one sample on every core,
the kept cycles on one thread (``kept_serial``, ``kernel_cycles.run_cycles``) against the same
split over the threads (``kept``, ``kernel_split.split_cycles``), N = 16384 and 65536, into
``dem_kept_lists_split.json`` and ``.png``.
Usage: ``python benchmarks/bench_dem_kept_lists.py [--split] [--sizes 2000,16384] [--out STEM]``.
"""

from __future__ import annotations

import json
import os
import pathlib
import platform
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results"
SIZES = (2000, 16384)
STEPS_PER_CYCLE = (1, 3, 10, 30, 100)
GAMMA_DOT = 1e-3
ROUNDS = 3
CALL_CYCLES = 50  # cycles per sim.shear call: the bundled finite-rate scenes' outputs.save_every


def child(n: int, split: bool) -> dict:
    os.environ["NUMBA_NUM_THREADS"] = str(os.cpu_count() if split else 1)
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import functools

    import jax
    import numpy as np
    from bench_dem import PARAMS, start

    from jamjax import dem
    from jamjax.dem import contacts as dc
    from jamjax.dem import kernel_host

    pk, v, w = start(n)
    sim = dem.simulator(pk.radii, pk.side, dem.DEMParams(**PARAMS), engine="numba")
    st = jax.block_until_ready(sim.run(dem.stack([sim.init(pk.positions, velocity=v, omega=w)]), 100, chunk=100))
    shear, cycles_kernel, parts = kernel_host.shear, kernel_host._cycles, kernel_host._parts
    total = max(300, int(3e6 // n))  # DEM steps per timed run, in calls of at most CALL_CYCLES cycles

    def loop(model, a, n_cycles, dg, n_steps):
        kernel_host._shear_loop(model, a, n_cycles, dg, n_steps, True)

    def timed(name: str, spc: int):
        kernel_host.shear = functools.partial(shear, keep=name != "rebuild")
        kernel_host._cycles = loop if name == "kept_loop" else cycles_kernel
        kernel_host._parts = (lambda a: 1) if name == "kept_serial" else parts
        cycles = max(1, total // spc)
        c, t = time.process_time(), time.perf_counter()
        out, left = st, cycles
        while left:  # as a run calls it: outputs.save_every cycles per call
            out = sim.shear(out, min(CALL_CYCLES, left), GAMMA_DOT * sim.dt * spc, spc)
            left -= min(CALL_CYCLES, left)
        jax.block_until_ready(out)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        kernel_host.shear, kernel_host._cycles, kernel_host._parts = shear, cycles_kernel, parts
        return wall / (cycles * spc), cpu / (cycles * spc), out, int(out.contacts.builds[0] - st.contacts.builds[0])

    names = ("kept_serial", "kept") if split else ("rebuild", "kept_loop", "kept")
    for name in names:
        timed(name, 10)  # compile or load
    rows = []
    for spc in STEPS_PER_CYCLE:
        best = {k: [float("inf"), float("inf")] for k in names}
        ends, builds = {}, {}
        for _ in range(ROUNDS):
            for name in names:
                wall, cpu, out, b = timed(name, spc)
                best[name] = [min(best[name][0], wall), min(best[name][1], cpu)]
                ends[name], builds[name] = out, b
        # the history by pair (the slots of a pair depend on when its list was built)
        leaves = lambda x: (x.position, x.velocity, x.omega, x.force, x.torque)  # noqa: E731
        hist = lambda x: dc.pair_history(dem.unstack(x)[0].contacts)  # noqa: E731
        h0 = hist(ends[names[0]])
        same = all(
            all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(leaves(ends[names[0]]), leaves(ends[o])))
            and h0.keys() == (h := hist(ends[o])).keys()
            and all(np.array_equal(h0[k], v) for k, v in h.items())
            for o in names[1:]
        )
        cycles = max(1, total // spc)
        row = dict(steps_per_cycle=spc, cycles=cycles, same_bits=bool(same), load_average=os.getloadavg())
        for name, (wall, cpu) in best.items():
            row[f"{name}_wall_us_per_step"] = 1e6 * wall
            row[f"{name}_cpu_us_per_step"] = 1e6 * cpu
            row[f"{name}_rebuilds_per_cycle"] = builds[name] / cycles
        base = names[0]
        row["wall_speedup"] = row[f"{base}_wall_us_per_step"] / row["kept_wall_us_per_step"]
        row["cpu_speedup"] = row[f"{base}_cpu_us_per_step"] / row["kept_cpu_us_per_step"]
        rows.append(row)
        text = ", ".join(
            f"{k} {row[f'{k}_wall_us_per_step']:8.1f} us/step ({row[f'{k}_rebuilds_per_cycle']:.3f} builds/cycle)"
            for k in names
        )
        print(
            f"N = {n:6d}  {spc:3d} steps/cycle: {text}: {row['wall_speedup']:.2f}x, same bits {same}",
            file=sys.stderr,
            flush=True,
        )
    threads = int(os.environ["NUMBA_NUM_THREADS"])
    return dict(n=n, gamma_dot=GAMMA_DOT, dt=float(sim.dt), threads=threads, call_cycles=CALL_CYCLES, rows=rows)


def plot(res, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for r in res["results"]:
        x = [row["steps_per_cycle"] for row in r["rows"]]
        labels = {
            "rebuild": "rebuild every cycle",
            "kept_loop": "list kept, host loop",
            "kept_serial": "list kept, one thread",
            "kept": f"list kept, one call on {r['threads']} thread(s)",
        }
        for name, style in (("rebuild", "o--"), ("kept_loop", "^:"), ("kept_serial", "^:"), ("kept", "s-")):
            if f"{name}_wall_us_per_step" not in r["rows"][0]:
                continue
            y = [1e3 * row[f"{name}_wall_us_per_step"] / r["n"] for row in r["rows"]]
            ax.plot(x, y, style, label=f"N = {r['n']}, {labels[name]}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("DEM steps per shear cycle")
    ax.set_ylabel("wall ns per particle-step")
    ax.set_title(f"finite-rate shear, numba engine ({res['cpu']})", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main():
    split = "--split" in sys.argv
    if "--child" in sys.argv:
        print(json.dumps(child(int(sys.argv[sys.argv.index("--child") + 1]), split)))
        return
    sizes = (16384, 65536) if split else SIZES
    if "--sizes" in sys.argv:
        sizes = tuple(int(x) for x in sys.argv[sys.argv.index("--sizes") + 1].split(","))
    stem = sys.argv[sys.argv.index("--out") + 1] if "--out" in sys.argv else "dem_kept_lists" + "_split" * split
    sys.path.insert(0, str(ROOT))
    from jamjax import numba_cpu

    res = dict(
        cpu=f"{platform.machine()} {numba_cpu.host_model()}",
        load_average_start=os.getloadavg(),
        results=[],
    )
    for n in sizes:
        args = [sys.executable, __file__, "--child", str(n)] + ["--split"] * split
        out = subprocess.run(args, capture_output=True, text=True, check=False)
        sys.stderr.write(out.stderr[-4000:])
        if out.returncode:
            raise SystemExit(f"bench_dem_kept_lists: the child for N = {n} failed")
        res["results"].append(json.loads(out.stdout.strip().splitlines()[-1]))
    res["load_average_end"] = os.getloadavg()
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{stem}.json").write_text(json.dumps(res, indent=1))
    plot(res, OUT / f"{stem}.png")
    print(f"wrote {OUT / (stem + '.json')} and .png")


if __name__ == "__main__":
    main()
