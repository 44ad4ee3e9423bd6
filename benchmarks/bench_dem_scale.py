"""DEM cost and memory against N (numba engine, one core, settling or sheared, one sample).

For each N from 256 to 1,048,576 a fresh process pinned to one core (``NUMBA_NUM_THREADS=1``)
prepares the start of ``bench_dem.py`` (random disks at phi = 0.81 relaxed by 200 frictionless
steps, small random velocities and spins; in the spatial order the DEM protocols use from
N = 4096 on, and, for comparison, in random order), warms the engine up, then times two run lengths
m1 < m2 and reports the CPU-time difference per particle-step, so that the fixed costs of a
call (state conversion, the first rebuild) drop out. The run lengths are m1 = max(100, 4e6 / N)
and 3 m1 settling steps, so small N are timed over thousands of steps long after the start and
large N over its first few hundred, when the disks move most and the list is rebuilt most often.
``--sheared RATE`` times every N over the same steps instead: after the 100 warm-up steps,
SHEAR_WARMUP steps sheared at RATE (an affine step every SHEAR_CYCLE steps, ``sim.shear``), then
SHEAR_STEPS sheared steps differenced, the best of three of each (of more at small N, so that the
longer run's tries add up to at least 4e6 particle-steps).
Both modes record the rebuilds a step in the timed window. Memory: the bytes of the DEM state per
particle and the peak resident set of the process. Writes
``benchmarks/results/dem_scale.json`` and ``dem_scale.png``.
Usage: ``python benchmarks/bench_dem_scale.py [--max-n 1048576] [--no-random] [--out STEM]
[--before FILE] [--repeats R] [--against TREE] [--sheared RATE]`` (``--no-random``: the protocols' order only;
``--out``: results as STEM.json and STEM.png, default ``dem_scale``; ``--before``: another run's
results file, drawn in the figure too; ``--repeats``: R fresh processes per N and order, the median
reported (the lower middle of an even R), default 1; ``--against``: another checkout of jamjax, e.g.
a ``git worktree`` of an earlier commit, whose own copy of this script runs each ordered child right
after this tree's, its rows saved as ``against_rows`` and drawn as "before"); ``--replot STEM
[--before FILE]`` redraws STEM.png from STEM.json without running (with the stored ``against_rows``
when there is no ``--before``).
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import resource
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
RES = ROOT / "benchmarks" / "results"
SIZES = (256, 1024, 4096, 16384, 65536, 262144, 1048576)
RANDOM_MAX_N = 262144  # the random-order comparison stops here (it only shows why the start is ordered)
SORT_MIN_N = 4096  # jamjax.packing.SORT_MIN_N: from here on the protocols' random starts are ordered


SHEAR_CYCLE = 100  # --sheared: an affine step every SHEAR_CYCLE time steps, as bench_dem.py's sheared case
SHEAR_WARMUP = 2000  # --sheared: steps sheared after the warm-up, before the timed window, the same for every N
SHEAR_STEPS = (200, 600)  # --sheared: the two run lengths differenced, the same for every N


def child(n: int, order: str = "ordered", rate: str = "") -> dict:
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import jax
    import numpy as np
    from bench_dem import PARAMS, start

    from jamjax import dem

    pk, v, w = start(n, ordered=order == "ordered")
    sim = dem.simulator(pk.radii, pk.side, dem.DEMParams(**PARAMS), engine="numba")
    st = dem.stack([sim.init(pk.positions, velocity=v, omega=w)])
    st = jax.block_until_ready(sim.run(st, 100, chunk=100))  # compile, grow capacities
    if rate:  # the same steps of every N: sheared from the start, then timed from one state
        dg = float(rate) * sim.dt * SHEAR_CYCLE

        def steps(s, m):
            return sim.shear(s, m // SHEAR_CYCLE, dg, SHEAR_CYCLE)

        st = jax.block_until_ready(steps(st, SHEAR_WARMUP))
        (m1, m2) = SHEAR_STEPS
        tries = max(3, -(-4_000_000 // (n * m2)))  # the longer run's tries: at least 4e6 particle-steps
    else:  # settling: short runs timed long after the start at small N, early in it at large N

        def steps(s, m):
            return sim.run(s, m, chunk=m)

        m1, tries = max(100, int(4e6 // n)), 2
        m2 = 3 * m1
    builds0 = int(np.asarray(st.contacts.builds)[0])

    def cpu(m):
        c = time.process_time()
        out = jax.block_until_ready(steps(st, m))
        return time.process_time() - c, int(np.asarray(out.contacts.builds)[0]) - builds0

    timed = {m: [cpu(m) for _ in range(tries)] for m in (m1, m2)}
    t = {m: min(c for c, _ in timed[m]) for m in (m1, m2)}
    builds = {m: timed[m][0][1] for m in (m1, m2)}
    state_bytes = sum(np.asarray(a).nbytes for a in jax.tree_util.tree_leaves(st))
    return dict(
        n=n,
        order=order,
        steps=[m1, m2],
        cpu_s=[t[m1], t[m2]],
        ns_per_particle_step=1e9 * (t[m2] - t[m1]) / ((m2 - m1) * n),
        ns_per_particle_step_one_call=1e9 * t[m2] / (m2 * n),
        rebuilds_per_step=(builds[m2] - builds[m1]) / (m2 - m1),
        shear_rate=float(rate) if rate else None,
        state_bytes_per_particle=state_bytes / n,
        peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        contact_capacity=int(np.asarray(st.contacts.capacity)),
    )


def _arg(flag: str, default=None):
    if flag not in sys.argv:
        return default
    if sys.argv.index(flag) + 1 == len(sys.argv):
        sys.exit(f"{flag}: give its value after it (see --help)")
    return sys.argv[sys.argv.index(flag) + 1]


def _run_child(tree: pathlib.Path, n: int, order: str, env: dict) -> dict:
    rate = [_arg("--sheared")] if "--sheared" in sys.argv else []
    out = subprocess.run(
        [sys.executable, str(tree / "benchmarks" / "bench_dem_scale.py"), "--child", str(n), order, *rate],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _median_row(runs: list) -> dict:
    """The run of median cost (the lower middle of an even count), with every run's cost kept."""
    cost = sorted(r["ns_per_particle_step"] for r in runs)
    row = dict(next(r for r in runs if r["ns_per_particle_step"] == cost[(len(cost) - 1) // 2]))
    row["ns_per_particle_step_runs"] = [r["ns_per_particle_step"] for r in runs]
    return row


def main():
    max_n = int(_arg("--max-n", SIZES[-1]))
    repeats = int(_arg("--repeats", 1))
    against = pathlib.Path(_arg("--against")).resolve() if "--against" in sys.argv else None
    if "--sheared" in sys.argv:
        try:
            if not 0 < float(_arg("--sheared")) < math.inf:
                raise ValueError
        except ValueError:
            sys.exit(f"--sheared {_arg('--sheared')}: give the shear rate, a finite number > 0 (e.g. --sheared 1e-4)")
        if against is not None and "SHEAR_WARMUP" not in (against / "benchmarks" / "bench_dem_scale.py").read_text():
            sys.exit(f"--against {against}: its bench_dem_scale.py has no --sheared mode; compare settling runs")
    env = dict(os.environ, NUMBA_NUM_THREADS="1", XLA_FLAGS="--xla_cpu_multi_thread_eigen=false")
    rows, unordered, against_rows = [], [], []
    for n in (s for s in SIZES if s <= max_n):
        random = SORT_MIN_N <= n <= RANDOM_MAX_N and "--no-random" not in sys.argv
        for order in ("ordered", "random") if random else ("ordered",):
            runs, other = [], []
            for _ in range(repeats):
                runs.append(_run_child(ROOT, n, order, env))
                if against is not None and order == "ordered":
                    other.append(_run_child(against, n, order, env))
            r = _median_row(runs)
            (rows if order == "ordered" else unordered).append(r)
            print(
                f"N = {n:7d} {order:8s}: {r['ns_per_particle_step']:6.1f} ns per particle-step (CPU, differenced, "
                f"median of {repeats}; {r['ns_per_particle_step_one_call']:.1f} in one call of {r['steps'][1]} "
                f"steps), state {r['state_bytes_per_particle']:.0f} B per particle, peak RSS {r['peak_rss_mb']:.0f} MB"
            )
            if other:
                against_rows.append(_median_row(other))
                print(f"            {against.name}: {against_rows[-1]['ns_per_particle_step']:6.1f} ns")
    low = min(r["ns_per_particle_step"] for r in rows)
    stem = _arg("--out", "dem_scale")
    from bench_dem_ab import cpu_model

    import jamjax

    res = dict(
        engine="numba",
        cpu=cpu_model(),
        numba_cpu=jamjax.NUMBA_CPU,
        one_core=True,
        load_average=os.getloadavg(),
        rows=rows,
        random_order_rows=unordered,
        max_over_min=max(r["ns_per_particle_step"] for r in rows) / low,
        max_over_min_to_65536=max(r["ns_per_particle_step"] for r in rows if r["n"] <= 65536) / low,
        peak_rss_bytes_per_particle_largest=rows[-1]["peak_rss_mb"] * 2**20 / rows[-1]["n"],
        repeats=repeats,
        shear_rate=float(_arg("--sheared")) if "--sheared" in sys.argv else None,
    )
    if against is not None:
        lo = min(r["ns_per_particle_step"] for r in against_rows)
        res.update(
            against=str(against),
            against_rows=against_rows,
            against_max_over_min=max(r["ns_per_particle_step"] for r in against_rows) / lo,
        )
    print(
        f"max / min cost per particle-step: {res['max_over_min']:.2f} (N <= 65536: {res['max_over_min_to_65536']:.2f})"
    )
    RES.mkdir(parents=True, exist_ok=True)
    (RES / f"{stem}.json").write_text(json.dumps(res, indent=1))
    plot(stem, res, _before(res))


def _before(res: dict | None = None) -> dict | None:
    """The results file given by ``--before`` (a path), drawn next to this run's curve; else the
    ``--against`` tree's rows of ``res``, if any."""
    if "--before" in sys.argv:
        return json.loads(pathlib.Path(_arg("--before")).read_text())
    if res and res.get("against_rows"):
        return dict(rows=res["against_rows"], tree=pathlib.Path(res["against"]).name)
    return None


def plot(stem: str, res: dict, before: dict | None = None) -> None:
    """STEM.png from the results ``res`` (and a ``before`` run's rows, dotted)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, unordered = res["rows"], res["random_order_rows"]
    low = min(r["ns_per_particle_step"] for r in rows)
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.semilogx(
        [r["n"] for r in rows],
        [r["ns_per_particle_step"] for r in rows],
        "o-",
        label="after" if before else "numba, the protocols' start",
    )
    if unordered:
        ax.semilogx(
            [r["n"] for r in unordered],
            [r["ns_per_particle_step"] for r in unordered],
            "s--",
            label="numba, random particle order",
        )
    if before:
        ax.semilogx(
            [r["n"] for r in before["rows"]],
            [r["ns_per_particle_step"] for r in before["rows"]],
            "^:",
            color="grey",
            label=f"before ({before.get('tree', 'earlier run')})",
        )
    ax.axhline(1.3 * low, color="k", ls="--", lw=0.8, label="1.3 x minimum")
    how = f"sheared at {res['shear_rate']:g}" if res.get("shear_rate") else "settling"
    ax.set(xlabel="N", ylabel="CPU ns per particle-step", title=f"DEM cost against N ({how})")
    ax.set_ylim(0, None)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(RES / f"{stem}.png", dpi=120)
    print(f"wrote {RES / (stem + '.json')} and {RES / (stem + '.png')}")


if __name__ == "__main__":
    if {"-h", "--help"} & set(sys.argv[1:]):  # the flags are read by hand: say what they are, run nothing
        print(__doc__)
        sys.exit(0)
    if "--child" in sys.argv:
        i = sys.argv.index("--child")
        print(json.dumps(child(int(sys.argv[i + 1]), *sys.argv[i + 2 : i + 4])))
    elif "--replot" in sys.argv:  # redraw STEM.png from STEM.json, nothing run
        stem = sys.argv[sys.argv.index("--replot") + 1]
        res = json.loads((RES / f"{stem}.json").read_text())
        plot(stem, res, _before(res))
    else:
        main()
