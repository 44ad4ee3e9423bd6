"""Cost of the frictional shear protocols here: wall time per unit strain against N, batch size B
and shear rate, the share of the per-step rigidity analysis, and what the paper's scenes would cost.

For each (N, B, gdot) the finite-rate kernel (``Simulator.shear``: affine step dg = 1e-4, then
round(dg / (gdot dt)) DEM steps, paper parameters, mu = 1, phi = 0.81, from a FIRE-relaxed random
start sheared to strain 0.05 first so that contacts exist) is timed over a fixed number of
cycles after a warm-up; the analysis (contact table, rattlers, (3,2) pebble game, percolation) of
one saved step of the whole batch is timed apart. Time per unit strain = (1/dg) x time per cycle.
Writes ``benchmarks/results/frictional_shear.json``.
Usage: ``python benchmarks/bench_frictional_shear.py [--quick]``.
"""

from __future__ import annotations

import json
import pathlib
import platform
import sys
import time

import jamjax  # noqa: F401
from protocols import frictional_shear as fs
from protocols.framework import scene

ROOT = pathlib.Path(__file__).resolve().parent.parent
QUICK = "--quick" in sys.argv
DG = 1e-4


def measure(n: int, b: int, rate: float, cycles: int) -> dict:
    sc = scene.load(
        "frictional-rate-small",
        [f"system.n={n}", f"system.samples={b}", f"protocol.shear_rate={rate}", "outputs.plot=false"],
    )
    p = fs.FrictionalShear(sc, log=lambda *a: None)
    p.start(None)
    st = p.sim.shear(p.states, int(0.05 / DG), DG, 10)  # contacts exist: sheared to 0.05 at a high rate
    st.step.block_until_ready()
    k = p.steps_per_cycle
    p.sim.shear(st, 2, DG, k).step.block_until_ready()  # compile
    t0 = time.perf_counter()
    out = p.sim.shear(st, cycles, DG, k)
    out.step.block_until_ready()
    per_cycle = (time.perf_counter() - t0) / cycles
    p.states = out
    p._analyse()  # warm
    t0 = time.perf_counter()
    p._analyse()
    analysis = time.perf_counter() - t0
    return dict(
        n=n,
        samples=b,
        shear_rate=rate,
        effective_rate=p.effective_rate,
        steps_per_cycle=k,
        dt=p.sim.dt,
        seconds_per_cycle=per_cycle,
        seconds_per_unit_strain=per_cycle / DG,
        particle_steps_per_second=k * n * b / per_cycle,
        analysis_seconds_per_saved_step=analysis,
        analysis_share_saving_every_50_cycles=analysis / (analysis + 50 * per_cycle),
    )


def main():
    ns = [128, 256, 512] if QUICK else [128, 256, 512, 1024, 2048]
    rows = []
    for n in ns:
        for b in (1, 4):
            for rate in (1e-3, 1e-4):
                cycles = 20 if rate == 1e-4 else 100
                r = measure(n, b, rate, cycles if n <= 512 else cycles // 4)
                rows.append(r)
                print(
                    f"N={n:5d} B={b} gdot={rate:g} ({r['steps_per_cycle']} steps/cycle): "
                    f"{r['seconds_per_unit_strain'] / 60:8.2f} min per unit strain, "
                    f"{r['particle_steps_per_second']:.3g} particle-steps/s, analysis share at 50 cycles "
                    f"{100 * r['analysis_share_saving_every_50_cycles']:.1f} %",
                    flush=True,
                )
    # the paper's scenes (one sample: one core with the numba engine) from the one-sample throughput
    # at the largest N (steps dominate there)
    big = [r for r in rows if r["n"] == ns[-1] and r["shear_rate"] == 1e-4 and r["samples"] == 1]
    best = max(r["particle_steps_per_second"] for r in big)
    dt = rows[0]["dt"]
    paper = []
    for rate in (1e-6, 1e-7, 1e-8, 1e-9, 1e-10):
        steps = round(DG / (rate * dt)) / DG  # DEM steps per unit strain
        sec = steps * 16384 / best
        paper.append(dict(shear_rate=rate, steps_per_unit_strain=steps, hours_per_unit_strain=sec / 3600))
        print(
            f"paper scene N=16384, gdot={rate:g}: {steps:.3g} steps per unit strain, {sec / 3600:.3g} h "
            f"({sec / 86400 / 365:.3g} years) per unit strain at {best:.3g} particle-steps/s"
        )
    out = ROOT / "benchmarks" / "results" / "frictional_shear.json"
    out.write_text(
        json.dumps(
            dict(
                machine=platform.node(),
                processor=platform.processor(),
                rows=rows,
                paper=paper,
                note="2-core shared machine; other jobs may have run",
            ),
            indent=2,
        )
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    if {"-h", "--help"} & set(sys.argv[1:]):  # the flags are read by hand: say what they are, run nothing
        print(__doc__)
        sys.exit(0)
    main()
