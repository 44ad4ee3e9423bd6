"""Where the numba DEM engine's time goes, next to the jax engine's step, one core.

The state is bench_dem's start (phi = 0.81, mu = 1, paper parameters, the protocols' spatial
order) after 2000 settling steps, one sample. Each part of :func:`jamjax.dem.kernel.run_steps`
is timed on its own in a compiled loop over copies of that state (CPU time of the process,
best of REPEAT): the force law over the (N, K) slots (``_forces``, history updated), the two
half kicks, the drift with the skin test, and the rebuild (cell binning, sorted partners,
history carried); the full step loop is timed as it runs (its rebuild count recorded). The jax
engine's step (``sim.run``) on the same state is the "before". Per pair: occupied slots (pairs
within R_i + R_j + skin), ns, cycles at the core's clock, and the share of the core's peak
arithmetic (two FMA units: 32 float64 flops per cycle with AVX-512, 16 with AVX2) at ~100 flops a touching pair and
~12 an untouching one.
Writes ``benchmarks/results/dem_profile.json``.
Usage: ``python benchmarks/bench_dem_profile.py [--quick]``.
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

import jamjax  # noqa: E402,F401
from jamjax import dem  # noqa: E402
from jamjax.dem import contacts as dc  # noqa: E402
from jamjax.dem import kernel, kernel_host  # noqa: E402

REPEAT = 3
# flops of _forces: a touching slot ~100 (the frictional law, 2 sqrt and 2 divisions counted as one
# each), an untouching one ~12 (minimum image and the distance test)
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


CPU_NAME, PEAK_FLOPS_PER_CYCLE, CLOCK_GHZ = cpu_info()


@nb.njit(cache=False)
def _loop_forces(m, pos, vel, omega, partner, hist, radius, mass, side, tilt, prm, fr, force, torque):
    for _ in range(m):
        kernel._forces(pos, vel, omega, partner, hist, radius, mass, side, tilt, prm, fr, True, force, torque)


@nb.njit(cache=False)
def _loop_kicks(m, vel, omega, force, torque, radius, mass, dt, fr):
    for _ in range(2 * m):
        kernel._kick(vel, omega, force, torque, radius, mass, dt, fr)


@nb.njit(cache=False)
def _loop_drift(m, pos, vel, ref, side, tilt, dt, skin):
    k = 0
    for _ in range(m):
        if kernel._drift_and_test(pos, vel, ref, side, tilt, dt, skin):
            k += 1
    return k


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

    def forces():
        x = fresh()
        _loop_forces(
            steps, *arg(x), model.radius, model.mass, x["side"][b], x["tilt"][b], model.prm, fr, x["force"][b],
            x["torque"][b],
        )  # fmt: skip

    def kicks():
        x = fresh()
        _loop_kicks(steps, x["vel"][b], x["omega"][b], x["force"][b], x["torque"][b], model.radius, model.mass,
                    prm.dt, fr)  # fmt: skip

    def drift():
        x = fresh()
        _loop_drift(steps, x["pos"][b], x["vel"][b], x["ref"][b], x["side"][b], x["tilt"][b], prm.dt, prm.skin)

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

    for f in (forces, kicks, drift, rebuild, full):  # compile
        f()
    t = {name: cpu_best(f) for name, f in [("forces", forces), ("kicks", kicks), ("drift", drift),
                                             ("rebuild", rebuild), ("full", full), ("copy", copy_only)]}  # fmt: skip
    for k in ("forces", "kicks", "drift", "full"):
        t[k] = (t[k] - t["copy"]) / steps
    t["rebuild"] = (t["rebuild"] - t["copy"]) / rebuilds
    per_step_rebuild = t["rebuild"] * builds[0] / steps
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
    out = {
        "n": n,
        "pairs_in_half_list": pairs,
        "pairs_per_particle": pairs / n,
        "s_per_step": {
            "forces": t["forces"],
            "kicks_2": t["kicks"],
            "drift_and_skin_test": t["drift"],
            "rebuild_amortised": per_step_rebuild,
            "sum_of_parts": t["forces"] + t["kicks"] + t["drift"] + per_step_rebuild,
            "full_step_numba": t["full"],
            "full_step_jax": tj,
        },
        "rebuild_s_each": t["rebuild"],
        "rebuilds_per_1000_steps": 1000.0 * builds[0] / steps,
        "ns_per_particle_step_numba": t["full"] / n * 1e9,
        "ns_per_particle_step_jax": tj / n * 1e9,
        "force_ns_per_pair": ns_pair,
        "clock_ghz": ghz,
        "force_cycles_per_pair": ns_pair * ghz,
        "touching_pairs": touching,
        "force_flops_per_step": flops_step,
        "force_flops_per_cycle": flop_per_cycle,
        "fraction_of_peak_arithmetic": flop_per_cycle / PEAK_FLOPS_PER_CYCLE,
    }
    s = out["s_per_step"]
    print(
        f"N = {n}: {pairs} pairs ({pairs / n:.2f} per particle, {touching} touching), "
        f"{builds[0]} rebuilds in {steps} steps"
    )
    for k, val in s.items():
        print(f"  {k:22s} {val * 1e6:9.1f} us  ({val / s['full_step_numba']:5.2f} of the numba step)")
    print(
        f"  force law: {ns_pair:.1f} ns = {ns_pair * ghz:.0f} cycles a pair at {ghz:.2f} GHz, "
        f"{flop_per_cycle:.2f} flop/cycle = {100 * out['fraction_of_peak_arithmetic']:.1f} % of peak"
    )
    return out


def main():
    quick = "--quick" in sys.argv
    rows = [profile(2000, 500 if quick else 4000, 20 if quick else 200)]
    if not quick:
        rows.append(profile(16384, 500, 20))
    res = {
        "machine": CPU_NAME,
        "peak_flops_per_cycle": PEAK_FLOPS_PER_CYCLE,
        "load_average_at_start": os.getloadavg(),
        "numba": nb.__version__,
        "jax": jax.__version__,
        "repeat": REPEAT,
        "rows": rows,
    }
    if not quick:
        out = ROOT / "benchmarks" / "results" / "dem_profile.json"
        out.write_text(json.dumps(res, indent=2) + "\n")
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
