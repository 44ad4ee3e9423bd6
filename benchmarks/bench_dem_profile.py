"""Where the numba DEM engine's time goes, next to the jax engine's step, one core.

The state is bench_dem's start (phi = 0.81, mu = 1, paper parameters, the protocols' spatial
order) after 2000 settling steps, one sample. Each part of :func:`jamjax.dem.kernel_step.run_steps`
is timed on its own in a compiled loop over copies of that state (CPU time of the process,
best of REPEAT): the force pass (``kernel_law.block_forces`` over every block, the pair list held,
history updated: gather, vectorised law, scatter), the gather alone, the vectorised law alone (``law_block`` over
the same blocks, on their inputs gathered once before the loop; before 2026-12-22 it ran on
buffers never filled, whose garbage made the law 1.7x slower than on a real state), the pair list (``pairs_of``, once per rebuild) and the rebuild (cell binning,
sorted partners, history carried); the full step loop is timed as it runs (its rebuild count
recorded); the scatter is the force pass less the gather and the law, and the rest of the step (drag, kicks, drift, skin test) is the full step less the force
pass and the amortised rebuild. The jax engine's step (``sim.run``) on the same state is the
"before". Per pair: candidate pairs (within R_i + R_j + skin), ns, cycles at the core's clock,
and the share of the core's peak arithmetic (two FMA units: 32 float64 flops per cycle with
AVX-512, 16 with AVX2): of the force pass at ~100 flops a touching pair and ~12 a separated one
(the useful work), and of the law loop alone at ~100 flops for every candidate (the vectorised
law evaluates them all and keeps the touching ones).
Writes ``benchmarks/results/dem_profile.json``.
The clock is measured (a dependent integer chain of known latency), not read from /proc/cpuinfo,
whose figure is a VM's nominal clock. Usage: ``python benchmarks/bench_dem_profile.py [--quick]
[--out NAME]`` (``--out``: the results file under benchmarks/results/, default ``dem_profile.json``).
"""

from __future__ import annotations

import json
import os
import pathlib
import platform
import sys
import time

os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
os.environ["NUMBA_NUM_THREADS"] = "1"
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")

import jax  # noqa: E402
import numba as nb  # noqa: E402
import numpy as np  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_dem import PARAMS, start  # noqa: E402

import jamjax  # noqa: E402
from jamjax import dem  # noqa: E402
from jamjax.dem import contacts as dc  # noqa: E402
from jamjax.dem import kernel, kernel_host  # noqa: E402
from jamjax.dem import kernel_law as kl  # noqa: E402

REPEAT = 3
# flops of the force pass: a touching pair ~100 (the frictional law, 2 sqrt and the divisions counted
# as one each), a separated one ~12 (minimum image and the distance test)
FLOPS_TOUCHING, FLOPS_APART = 100, 12


def cpu_info():
    """(model name, peak float64 flops per cycle and core, clock in GHz) from /proc/cpuinfo: two FMA
    units of 8 (AVX-512) or 4 (AVX2) lanes; the clock is the highest "cpu MHz" listed."""
    flags, name, mhz = set(), platform.processor() or platform.machine(), []
    try:
        for ln in open("/proc/cpuinfo"):
            if ln.startswith("flags") and not flags:
                flags = set(ln.split(":")[1].split())
            if ln.startswith("model name"):
                name = ln.split(":")[1].strip()
            if ln.startswith("cpu MHz"):
                mhz.append(float(ln.split(":")[1]))
    except (OSError, ValueError):
        pass
    lanes = 8 if "avx512f" in flags else 4 if "avx2" in flags else 2
    return name, 2 * 2 * lanes, (max(mhz) / 1e3 if mhz else float("nan"))  # 2 units x (mul + add) x lanes


CPU_NAME, PEAK_FLOPS_PER_CYCLE, CLOCK_GHZ_CPUINFO = cpu_info()


@nb.njit(cache=False)
def _chain(m, x):
    for _ in range(m):
        x = (x ^ (x >> 7)) * 0x9E3779B97F4A7C15  # shift 1 + xor 1 + multiply 3 = 5 cycles of latency
    return x


def measured_clock_ghz(m=200_000_000):
    """The core's clock as it runs now, from a dependent chain of integer operations that takes 5
    cycles per link on every x86-64 core since 2011 (Intel and AMD alike: shift and xor 1 cycle,
    64-bit multiply 3). /proc/cpuinfo's figure is the nominal clock in a VM, not the boost the
    code runs at."""
    _chain(10, 1)
    best = np.inf
    for _ in range(3):
        c = time.perf_counter()
        _chain(m, 1)
        best = min(best, time.perf_counter() - c)
    return 5 * m / best / 1e9


CLOCK_GHZ = measured_clock_ghz() if platform.machine() in ("x86_64", "AMD64") else CLOCK_GHZ_CPUINFO


@nb.njit(cache=False)
def _loop_forces(m, pos, vel, omega, partner, hist, radius, mass, side, tilt, prm, fr, force, torque, part):
    """``m`` force passes (part 0), the law alone on gathered inputs (1) or the gather alone (2)."""
    n, kk = partner.shape
    pairs = kl.pairs_of(partner, hist, radius, mass, fr)
    start, pi, pj = pairs[0], pairs[1], pairs[2]
    work = kl.work_buffers(kk, n)
    far = kl.prefetches(n)  # the gather prefetches as block_forces has it do at this N
    # the law alone runs on each block's gathered inputs, gathered once here (as the force pass
    # gathers them); its in-place history update changes values, not the work of its branch-free loop
    nblock = (n + kl.BLOCK - 1) // kl.BLOCK
    gathered = np.empty((nblock,) + work[0].shape)
    for b in range(nblock):
        i0 = b * kl.BLOCK
        i1 = min(i0 + kl.BLOCK, n)
        kl.gather_block(
            start[i0], start[i1], pi, pj, pos, vel, omega, radius, side, tilt, fr, gathered[b], far, force, torque
        )
    for _ in range(m):
        for b in range(nblock):
            i0 = b * kl.BLOCK
            i1 = min(i0 + kl.BLOCK, n)
            if part == 1:
                kl.law_block(start[i0], start[i1], gathered[b], pairs[3], pairs[4], pairs[5], work[1], prm, fr, True)
            elif part == 2:
                kl.gather_block(
                    start[i0], start[i1], pi, pj, pos, vel, omega, radius, side, tilt, fr, work[0], far, force, torque
                )
            else:
                kl.block_forces(i0, i1, pairs, pos, vel, omega, radius, side, tilt, prm, fr, True, force, torque, work)


@nb.njit(cache=False)
def _loop_pairs(m, partner, hist, radius, mass, fr):
    for _ in range(m):
        kl.pairs_of(partner, hist, radius, mass, fr)


@nb.njit(cache=False)
def _loop_rebuild(m, pos, side, tilt, radius, skin, nx, ny, partner, hist, fr):
    for _ in range(m):
        kernel._rebuild(pos, side, tilt, radius, skin, nx, ny, partner, hist, fr)


def cpu_best(fn, repeat=REPEAT):
    best = np.inf
    for _ in range(repeat):
        c = time.process_time()
        fn()
        best = min(best, time.process_time() - c)
    return best


def profile(n, steps, rebuilds):
    pk, v, w = start(n)
    sim = dem.simulator(pk.radii, pk.side, dem.DEMParams(**PARAMS), engine="numba")
    st = sim.run(dem.stack([sim.init(pk.positions, velocity=v, omega=w)]), 2000)
    prm = sim.params
    g = dc.make_grid(pk.side, pk.radii, prm.skin, 1)
    model = kernel_host.Model(prm, pk.radii, np.asarray(sim.particles.mass), g.nx, g.ny)
    a0 = kernel_host.to_arrays(model, st)
    fr = model.frictional
    pairs = int(np.sum(a0["partner"][0] < n))
    touching = len(dem.contact_forces(sim, st)[0]["i"])  # occupied slots whose disks overlap

    def fresh():
        return {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in a0.items()}

    b = 0
    arg = lambda a: (a["pos"][b], a["vel"][b], a["omega"][b], a["partner"][b], a["hist"][b])  # noqa: E731

    def forces(part=0):
        x = fresh()
        _loop_forces(
            steps, *arg(x), model.radius, model.mass, x["side"][b], x["tilt"][b], model.prm, fr, x["force"][b],
            x["torque"][b], part,
        )  # fmt: skip

    def law():
        forces(1)

    def gather():
        forces(2)

    def pair_list():
        x = fresh()
        _loop_pairs(rebuilds, x["partner"][b], x["hist"][b], model.radius, model.mass, fr)

    def rebuild():
        x = fresh()
        _loop_rebuild(rebuilds, x["pos"][b], x["side"][b], x["tilt"][b], model.radius, prm.skin, g.nx, g.ny,
                      x["partner"][b], x["hist"][b], fr)  # fmt: skip

    builds = [0]

    def full():
        x = fresh()
        m0 = int(x["meta"][0, 4])
        kernel_host._steps(model, x, steps)
        builds[0] = int(x["meta"][0, 4]) - m0

    def copy_only():
        fresh()

    for f in (forces, law, gather, pair_list, rebuild, full):  # compile
        f()
    t = {name: cpu_best(f) for name, f in [("forces", forces), ("law", law), ("gather", gather), ("pair_list", pair_list),
                                             ("rebuild", rebuild), ("full", full), ("copy", copy_only)]}  # fmt: skip
    for k in ("forces", "law", "gather", "full"):
        t[k] = (t[k] - t["copy"]) / steps
    for k in ("rebuild", "pair_list"):
        t[k] = (t[k] - t["copy"]) / rebuilds
    per_step_rebuild = (t["rebuild"] + t["pair_list"]) * builds[0] / steps
    # the jax engine's step on the same state (the "before")
    sj = dem.simulator(pk.radii, pk.side, dem.DEMParams(**PARAMS), engine="jax")
    stj = sj.run(dem.stack([sj.init(pk.positions, velocity=v, omega=w)]), 2000)
    jsteps = max(200, steps // 4)
    jax.block_until_ready(sj.run(stj, jsteps, chunk=jsteps).position)
    tj = cpu_best(lambda: jax.block_until_ready(sj.run(stj, jsteps, chunk=jsteps).position)) / jsteps
    ghz = CLOCK_GHZ
    ns_pair = t["forces"] / pairs * 1e9
    flops_step = FLOPS_TOUCHING * touching + FLOPS_APART * (pairs - touching)
    flop_per_cycle = flops_step / (t["forces"] * ghz * 1e9)
    law_flop_per_cycle = FLOPS_TOUCHING * pairs / (t["law"] * ghz * 1e9)
    out = {
        "n": n,
        "pairs_in_half_list": pairs,
        "pairs_per_particle": pairs / n,
        "s_per_step": {
            "force_pass": t["forces"],
            "of_which_the_vectorised_law": t["law"],
            "of_which_the_gather": t["gather"],
            "of_which_the_scatter": t["forces"] - t["law"] - t["gather"],
            "rebuild_and_pair_list_amortised": per_step_rebuild,
            "drag_kicks_drift_skin_test": t["full"] - t["forces"] - per_step_rebuild,
            "full_step_numba": t["full"],
            "full_step_jax": tj,
        },
        "rebuild_s_each": t["rebuild"],
        "rebuilds_per_1000_steps": 1000.0 * builds[0] / steps,
        "ns_per_particle_step_numba": t["full"] / n * 1e9,
        "ns_per_particle_step_jax": tj / n * 1e9,
        "force_ns_per_pair": ns_pair,
        "clock_ghz": ghz,
        "clock_ghz_cpuinfo": CLOCK_GHZ_CPUINFO,
        "force_cycles_per_pair": ns_pair * ghz,
        "touching_pairs": touching,
        "force_flops_per_step": flops_step,
        "force_flops_per_cycle": flop_per_cycle,
        "fraction_of_peak_arithmetic": flop_per_cycle / PEAK_FLOPS_PER_CYCLE,
        "law_loop_flops_per_cycle": law_flop_per_cycle,
        "law_loop_fraction_of_peak": law_flop_per_cycle / PEAK_FLOPS_PER_CYCLE,
    }
    s = out["s_per_step"]
    print(
        f"N = {n}: {pairs} pairs ({pairs / n:.2f} per particle, {touching} touching), "
        f"{builds[0]} rebuilds in {steps} steps"
    )
    for k, val in s.items():
        print(f"  {k:22s} {val * 1e6:9.1f} us  ({val / s['full_step_numba']:5.2f} of the numba step)")
    print(
        f"  force pass: {ns_pair:.1f} ns = {ns_pair * ghz:.0f} cycles a pair at {ghz:.2f} GHz, "
        f"{flop_per_cycle:.2f} flop/cycle = {100 * out['fraction_of_peak_arithmetic']:.1f} % of peak; "
        f"the law loop alone {law_flop_per_cycle:.2f} flop/cycle = {100 * out['law_loop_fraction_of_peak']:.1f} %"
    )
    return out


def main():
    quick = "--quick" in sys.argv
    name = sys.argv[sys.argv.index("--out") + 1] if "--out" in sys.argv else "dem_profile.json"
    print(
        f"clock: {CLOCK_GHZ:.2f} GHz measured (a 5-cycle dependent chain), {CLOCK_GHZ_CPUINFO:.2f} GHz in /proc/cpuinfo"
    )
    rows = [profile(2000, 500 if quick else 4000, 20 if quick else 200)]
    if not quick:
        rows.append(profile(16384, 500, 20))
    res = {
        "machine": CPU_NAME,
        "numba_cpu": jamjax.NUMBA_CPU,
        "clock_ghz_measured": CLOCK_GHZ,
        "clock_ghz_cpuinfo": CLOCK_GHZ_CPUINFO,
        "peak_flops_per_cycle": PEAK_FLOPS_PER_CYCLE,
        "load_average_at_start": os.getloadavg(),
        "numba": nb.__version__,
        "jax": jax.__version__,
        "repeat": REPEAT,
        "rows": rows,
    }
    if not quick:
        out = ROOT / "benchmarks" / "results" / name
        out.write_text(json.dumps(res, indent=2) + "\n")
        print(f"wrote {out}")


if __name__ == "__main__":
    if {"-h", "--help"} & set(sys.argv[1:]):  # the flags are read by hand: say what they are, run nothing
        print(__doc__)
        sys.exit(0)
    main()
