"""One DEM sample on every core (``jamjax.dem.kernel_split``) against the serial kernel on one.

For each N a fresh process prepares the start of ``bench_dem.py`` (phi = 0.81, frictional, the
protocols' spatial order), then times the numba engine's ``sim.run`` on a batch of one sample two
ways, alternated ROUNDS times: the serial kernel (``kernel_step.run_steps``, one core busy: what a
sample gets below 2 x ``jamjax.dem.engine.SPLIT_PART_MIN`` particles) and the split kernel on all
numba threads, forced at every N. Two run
lengths m1 < m2 are differenced so that the call's fixed costs drop out; wall time per step (what
splitting is for) and the CPU time of the process are both recorded, best of the rounds, with a
bit-for-bit check of the two end states. Writes ``benchmarks/results/dem_split.json`` and
``dem_split.png``. Usage: ``python benchmarks/bench_dem_split.py [--max-n 262144] [--out STEM]``.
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
SIZES = (2048, 4096, 8192, 16384, 65536, 262144)
ROUNDS = 3


def child(n: int) -> dict:
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import jax
    import numba
    import numpy as np
    from bench_dem import PARAMS, start

    from jamjax import dem
    from jamjax.dem import engine

    pk, v, w = start(n)
    sim = dem.simulator(pk.radii, pk.side, dem.DEMParams(**PARAMS), engine="numba")
    st = jax.block_until_ready(sim.run(dem.stack([sim.init(pk.positions, velocity=v, omega=w)]), 100, chunk=100))
    m1 = max(50, int(2e6 // n))
    m2 = 3 * m1
    part_min = engine.SPLIT_PART_MIN

    def timed(split: bool, m: int):
        engine.SPLIT_PART_MIN = 1 if split else 1 << 62  # split: every thread at every N
        c, t = time.process_time(), time.perf_counter()
        out = jax.block_until_ready(sim.run(st, m, chunk=m))
        return time.perf_counter() - t, time.process_time() - c, out

    for split in (False, True):
        timed(split, 10)  # compile or load
    best = {k: [float("inf")] * 4 for k in ("serial", "split")}  # wall m1, wall m2, cpu m1, cpu m2
    ends = {}
    for _ in range(ROUNDS):
        for name in ("serial", "split"):
            for j, m in enumerate((m1, m2)):
                wall, cpu, out = timed(name == "split", m)
                best[name][j] = min(best[name][j], wall)
                best[name][2 + j] = min(best[name][2 + j], cpu)
                ends[name] = out
    engine.SPLIT_PART_MIN = part_min
    same = all(
        np.array_equal(np.asarray(a), np.asarray(b))
        for a, b in zip(jax.tree_util.tree_leaves(ends["serial"]), jax.tree_util.tree_leaves(ends["split"]))
    )
    per = lambda b, k: 1e9 * (b[k + 1] - b[k]) / ((m2 - m1) * n)  # noqa: E731
    row = dict(n=n, threads=numba.get_num_threads(), steps=[m1, m2], same_bits=bool(same))
    for name, b in best.items():
        row[f"{name}_wall_ns_per_particle_step"] = per(b, 0)
        row[f"{name}_cpu_ns_per_particle_step"] = per(b, 2)
    row["wall_speedup"] = row["serial_wall_ns_per_particle_step"] / row["split_wall_ns_per_particle_step"]
    return row


def main():
    max_n = int(sys.argv[sys.argv.index("--max-n") + 1]) if "--max-n" in sys.argv else SIZES[-1]
    stem = sys.argv[sys.argv.index("--out") + 1] if "--out" in sys.argv else "dem_split"
    rows = []
    load = [os.getloadavg()[0]]
    for n in (s for s in SIZES if s <= max_n):
        out = subprocess.run(
            [sys.executable, __file__, "--child", str(n)], capture_output=True, text=True, check=True, cwd=ROOT
        ).stdout
        rows.append(json.loads(out.strip().splitlines()[-1]))
        r = rows[-1]
        print(
            f"N = {n:7d}: serial {r['serial_wall_ns_per_particle_step']:6.1f} ns, split on {r['threads']} threads "
            f"{r['split_wall_ns_per_particle_step']:6.1f} ns per particle-step (wall): {r['wall_speedup']:.2f}x; "
            f"CPU {r['serial_cpu_ns_per_particle_step']:.1f} / {r['split_cpu_ns_per_particle_step']:.1f} ns; "
            f"same bits {r['same_bits']}",
            flush=True,
        )
        load.append(os.getloadavg()[0])
    res = dict(machine=platform.machine(), cpus=os.cpu_count(), load_average=load, rows=rows)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{stem}.json").write_text(json.dumps(res, indent=1))
    plot(stem, res)


def plot(stem: str, res: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = res["rows"]
    n = [r["n"] for r in rows]
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    ax.plot(n, [r["serial_wall_ns_per_particle_step"] for r in rows], "o-", label="serial kernel (one core)")
    ax.plot(
        n, [r["split_wall_ns_per_particle_step"] for r in rows], "s-", label=f"split over {rows[0]['threads']} threads"
    )
    ax.set_xscale("log", base=2)
    ax.set_xlabel("N (one sample)")
    ax.set_ylabel("wall ns per particle-step")
    ax.set_ylim(bottom=0)
    ax.legend()
    ax.set_title("numba DEM, one frictional sample settling")
    fig.tight_layout()
    fig.savefig(OUT / f"{stem}.png", dpi=120)
    print(f"wrote {OUT / stem}.json and .png")


if __name__ == "__main__":
    if {"-h", "--help"} & set(sys.argv[1:]):  # the flags are read by hand: say what they are, run nothing
        print(__doc__)
    elif "--child" in sys.argv:
        print(json.dumps(child(int(sys.argv[sys.argv.index("--child") + 1]))))
    else:
        main()
