"""Does a long sheared run undo the start's spatial order? The numba DEM cost before, during and after it.

For each N, one process pinned to one core (``NUMBA_NUM_THREADS=1``) prepares bench_dem's start
(random disks at phi = 0.81 relaxed by 200 frictionless steps, put in the protocols' Morton order),
times a settling run (CPU ns per particle-step, two run lengths differenced as in
``bench_dem_scale.py``), shears the sample to a strain of ``--strain`` (default 1; one cycle at
least) at ``--rate`` (an affine step every 100 time steps, in one ``sim.shear`` call, compiled
before it is timed), and times the same settling run again on the sheared state. It records how
far the particles moved from their start (non-affinely, in the cell's fractional coordinates, in
small-disk diameters), how many of each particle's partners are within 64 places of it in memory
(the locality the order gives), the two settling costs, and the sheared run's own cost (CPU ns per
particle-step, its affine steps and setups included) and rebuilds a step, with the largest cost
over the smallest across the sizes (goal 2 of docs/performance.md asks it over a long sheared
run), and the process's peak resident memory (MiB, and bytes per particle). Writes
``benchmarks/results/STEM.json`` and the figure ``STEM.png`` (``--out STEM``, default
``dem_order``): the sheared run's cost against N, the settling costs before and after it, and
1.3 x the smallest sheared cost.
Usage: ``python benchmarks/bench_dem_order.py [--sizes 65536,262144] [--rate 1e-3] [--strain 1]
[--out STEM]``; ``python benchmarks/bench_dem_order.py --figure STEM[,STEM2...] [--out NAME]``
redraws the figure from saved results, running nothing: each run's sheared cost and its own 1.3 x
line, the first run's settling costs (``NAME.png``; one STEM: STEM.png by default, several: give
``--out``).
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
CYCLE = 100


def locality(partner, n):
    """The share of occupied slots whose partner is within 64 indices of the particle."""
    import numpy as np

    i = np.repeat(np.arange(n)[:, None], partner.shape[1], 1)
    occ = partner < n
    return float(np.mean(np.abs(partner[occ] - i[occ]) <= 64))


def child(n: int, rate: float, strain: float = 1.0) -> dict:
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import jax
    import numpy as np
    from bench_dem import PARAMS, start

    from jamjax import dem

    pk, v, w = start(n, ordered=True)
    sim = dem.simulator(pk.radii, pk.side, dem.DEMParams(**PARAMS), engine="numba")
    st = dem.stack([sim.init(pk.positions, velocity=v, omega=w)])
    st = jax.block_until_ready(sim.run(st, 100, chunk=100))
    m1 = max(100, int(4e6 // n))

    def cost(s):
        def cpu(m):
            c = time.process_time()
            jax.block_until_ready(sim.run(s, m, chunk=m))
            return time.process_time() - c

        t1, t3 = min(cpu(m1) for _ in range(2)), min(cpu(3 * m1) for _ in range(2))
        return 1e9 * (t3 - t1) / (2 * m1 * n)

    before = cost(st)
    loc0 = locality(np.asarray(st.contacts.partner[0]), n)
    s0 = np.asarray(st.position[0])
    cycles = max(1, int(round(strain / (rate * sim.dt * CYCLE))))
    jax.block_until_ready(sim.shear(st, 1, rate * sim.dt * CYCLE, CYCLE))  # compiled before it is timed
    builds0 = int(np.asarray(st.contacts.builds)[0])
    c = time.process_time()
    sheared = jax.block_until_ready(sim.shear(st, cycles, rate * sim.dt * CYCLE, CYCLE))
    shear_cpu = time.process_time() - c
    shear_builds = int(np.asarray(sheared.contacts.builds)[0]) - builds0
    # each remap of the tilt past 1/2 added s_y to s_x (the same physical positions): undo them, so
    # that d is the non-affine displacement in the cell's fractional coordinates
    remaps = int(round(float(sheared.strain[0]) - float(sheared.tilt[0])))
    s1 = np.asarray(sheared.position[0]).copy()
    s1[:, 0] -= remaps * s1[:, 1]
    d = s1 - s0
    d -= np.rint(d)
    after = cost(sheared)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # bytes (Linux gives KiB)
    return dict(
        n=n,
        rate=rate,
        strain=float(sheared.strain[0]),
        steps=cycles * CYCLE,
        shear_cpu_s=shear_cpu,
        ns_per_particle_step_sheared=1e9 * shear_cpu / (cycles * CYCLE * n),
        rebuilds_per_step_sheared=shear_builds / (cycles * CYCLE),
        ns_per_particle_step_start=before,
        ns_per_particle_step_after_strain=after,
        after_over_start=after / before,
        rms_nonaffine_displacement_in_small_diameters=float(
            np.sqrt(np.mean(np.sum(d**2, 1))) * pk.side / (2.0 * pk.radii.min())
        ),
        partners_within_64_start=loc0,
        partners_within_64_after=locality(np.asarray(sheared.contacts.partner[0]), n),
        peak_rss_mib=peak / 2**20,
        peak_rss_bytes_per_particle=peak / n,
    )


def main():
    from bench_dem_scale import _arg  # the value after a flag, one line when it is missing

    try:
        sizes = [int(x) for x in _arg("--sizes", "65536,262144").split(",")]
    except ValueError:
        sys.exit(f"--sizes {_arg('--sizes')}: give particle counts separated by commas (e.g. 65536,262144)")
    try:
        rate, strain = float(_arg("--rate", "1e-3")), float(_arg("--strain", "1"))
        if not (0 < rate < math.inf and 0 < strain < math.inf):
            raise ValueError
    except ValueError:
        sys.exit(f"--rate {_arg('--rate', '1e-3')}, --strain {_arg('--strain', '1')}: both must be finite numbers > 0")
    stem = _arg("--out", "dem_order")
    env = dict(os.environ, NUMBA_NUM_THREADS="1", XLA_FLAGS="--xla_cpu_multi_thread_eigen=false")
    rows = []
    for n in sizes:
        out = subprocess.run(
            [sys.executable, __file__, "--child", str(n), str(rate), str(strain)],
            env=env,
            capture_output=True,
            text=True,
            check=True,
        )
        r = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(r)
        print(
            f"N = {n}: {r['ns_per_particle_step_start']:.1f} ns at the start, "
            f"{r['ns_per_particle_step_after_strain']:.1f} after strain {r['strain']:.2f} "
            f"({r['after_over_start']:.2f}x); rms non-affine displacement {r['rms_nonaffine_displacement_in_small_diameters']:.2f} d; "
            f"partners within 64 places {r['partners_within_64_start']:.3f} -> {r['partners_within_64_after']:.3f}; "
            f"the sheared run {r['ns_per_particle_step_sheared']:.1f} ns, {r['rebuilds_per_step_sheared']:.4f} rebuilds a step",
            flush=True,
        )
    RES.mkdir(parents=True, exist_ok=True)
    cost = [r["ns_per_particle_step_sheared"] for r in rows]
    res = dict(
        engine="numba",
        one_core=True,
        load_average=os.getloadavg(),
        rate=rate,
        strain=strain,
        sheared_max_over_min=max(cost) / min(cost),
        rows=rows,
    )
    print(f"the sheared runs' cost, max / min over the sizes: {res['sheared_max_over_min']:.2f}")
    (RES / f"{stem}.json").write_text(json.dumps(res, indent=1) + "\n")
    plot(stem, [res], [stem])


def plot(name: str, runs: list[dict], stems: list[str]) -> None:
    """NAME.png: each run's sheared cost against N and 1.3 x its own smallest sheared cost (dashed,
    in the run's colour), each named by its STEM; the first run's settling costs dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.4))
    for k, (res, stem) in enumerate(zip(runs, stems)):
        n = [r["n"] for r in res["rows"]]
        cost = [r["ns_per_particle_step_sheared"] for r in res["rows"]]
        (line,) = ax.semilogx(
            n, cost, "os^v"[k % 4] + "-", label=f"{stem}: sheared, strain {res['strain']:g} at {res['rate']:.0e}"
        )
        ax.axhline(1.3 * min(cost), color=line.get_color(), ls="--", lw=0.8, label=f"{stem}: 1.3 x its smallest")
        if k == 0:
            for key, how in (
                ("start", f"{stem}: settling, at the start"),
                ("after_strain", f"{stem}: settling, after"),
            ):
                ax.semilogx(n, [r[f"ns_per_particle_step_{key}"] for r in res["rows"]], ".:", lw=0.8, label=how)
    ax.set(xlabel="N", ylabel="CPU ns per particle-step", title="numba DEM cost over a long sheared run (one core)")
    ax.set_ylim(0, None)
    ax.legend(fontsize=6.5)
    fig.tight_layout()
    fig.savefig(RES / f"{name}.png", dpi=120)
    print(f"wrote {RES / (name + '.png')}")


KEYS = ("n", "ns_per_particle_step_sheared", "ns_per_particle_step_start", "ns_per_particle_step_after_strain")


def _saved(stem: str) -> dict:
    """The results STEM.json of a run of this script, or exit with one line saying what is wrong."""
    if not stem or "/" in stem or stem.startswith("."):
        sys.exit(f"--figure {stem!r}: give the STEM of a saved run in benchmarks/results (--out STEM), no path")
    path = RES / f"{stem}.json"
    try:
        res = json.loads(path.read_text())
        rows = res["rows"]
        values = [res["strain"], res["rate"], *(r[k] for r in rows for k in KEYS)]
        ok = len(rows) > 0 and all(isinstance(x, (int, float)) and math.isfinite(x) for x in values)
    except FileNotFoundError:
        sys.exit(f"--figure {stem}: no benchmarks/results/{stem}.json; give the STEM of a saved run (--out STEM)")
    except OSError as e:
        sys.exit(f"--figure {stem}: benchmarks/results/{stem}.json cannot be read ({e.strerror})")
    except (ValueError, KeyError, TypeError, AttributeError):
        ok = False
    if not ok:
        sys.exit(f"--figure {stem}: benchmarks/results/{stem}.json is not a result of this script (rows, strain, rate)")
    return res


def figure() -> None:
    """``--figure STEM[,STEM2...]``: the plot of saved results, nothing run; several runs need ``--out``
    (so that no run's own figure is overwritten)."""
    from bench_dem_scale import _arg

    stems = _arg("--figure").split(",")
    if len(stems) > 1 and "--out" not in sys.argv:
        sys.exit(f"--figure {','.join(stems)}: several runs on one plot need --out NAME (the figure NAME.png)")
    runs = [_saved(stem) for stem in stems]
    plot(_arg("--out", stems[0]), runs, stems)


if __name__ == "__main__":
    if {"-h", "--help"} & set(sys.argv[1:]):  # the flags are read by hand: say what they are, run nothing
        print(__doc__)
        sys.exit(0)
    if "--child" in sys.argv:
        i = sys.argv.index("--child")
        print(json.dumps(child(int(sys.argv[i + 1]), *map(float, sys.argv[i + 2 : i + 4]))))
    elif "--figure" in sys.argv:
        figure()
    else:
        main()
