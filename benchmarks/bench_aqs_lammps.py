"""AQS benchmark (issue 2): jamjax FIRE against LAMMPS ``min_style fire``, same steps, same core.

One jammed configuration (N = 2000, phi = 0.86: uniformly random positions FIRE-minimised with
jamjax to max_i |F_i| < f_tol at tilt 0) is written to a LAMMPS data file. Then both codes run
the same AQS steps: affine shear x += dg y (jamjax: tilt += dg at fixed fractional coordinates;
LAMMPS: ``change_box all xy delta dg*L remap units box``) followed by FIRE down to
max_i |F_i| < f_tol (LAMMPS: ``min_modify norm max``, ``minimize 0.0 f_tol maxiter maxeval``).

Same model: harmonic/cut with k_ij = eps / (2 s_ij^2), cutoff s_ij, so that
E = k (s - r)^2 = (eps/2)(1 - r/s)^2. Same FIRE knobs where the variants share them: unit masses
(``set type * mass 1.0``), dt_start 0.1, dt_max 0.4 (``timestep 0.1``, ``min_modify tmax 4``),
largest move per step 0.1 (``min_modify dmax 0.1``); the rest is each code's FIRE (jamjax:
Bitzek 2006, velocity Verlet; LAMMPS 2025: FIRE 2.0 of Guenole et al. 2020, its defaults).
Skin 0.4 on both sides. LAMMPS runs twice, at tmax 4 and 6 (dt_max 0.4 and 0.6); the engine
``numba-dt0.6`` is the AQS scenes' FIRE (``mechanics.fire_dt_max = 0.6``), and every ratio is given
against LAMMPS at tmax 4 and against LAMMPS's faster setting.

The process pins itself to one CPU and XLA runs single-threaded (LAMMPS is serial): a one-core
comparison (``BENCH_CORE=k`` picks the core). jamjax compile time is measured apart (a warm-up minimisation before the timed steps).
Writes ``benchmarks/results/aqs_lammps.json``.
Usage: ``python benchmarks/bench_aqs_lammps.py [--steps 20] [--quick] [--dt-scan] [--fire-scan]`` (``--dt-scan``:
FIRE iterations per step against dt_max alone, ``benchmarks/results/aqs_dt_scan.json``; ``--fire-scan``:
against FIRE's other constants and a predictor start, three seeds, ``aqs_fire_scan.json``).

The batch row (goal 4): B samples on all cores against B serial LAMMPS runs packed onto the same
cores. ``numba-dt0.6-paths`` is what the AQS scenes do (each sample's strain path on its own host
loop, 20 steps ahead, ``jamjax.minimize.paths``); the plain engines synchronise the batch at every step.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import os
import pathlib
import platform
import subprocess
import sys
import tempfile
import time

ALL_CORES = sorted(os.sched_getaffinity(0))
if os.environ.get("BENCH_CORE") == "all":  # the batch part: the cores the parent was started with
    ALL_CORES = sorted(int(c) for c in os.environ["BENCH_CORES"].split(","))
    os.sched_setaffinity(0, ALL_CORES)
    CORE = None
else:
    CORE = int(os.environ.get("BENCH_CORE", ALL_CORES[0]))
    os.sched_setaffinity(0, {CORE})
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import jamjax  # noqa: E402
from jamjax import lammps_io, packing, soft_disks  # noqa: E402
from jamjax.cell import box_matrix, to_cartesian, to_fractional  # noqa: E402
from jamjax.minimize import Minimizer  # noqa: E402
from jamjax.neighbors import NeighborManager  # noqa: E402
from jamjax.observables import batched_observables  # noqa: E402

MAX_IT = 2_000_000
LMP_FIRE = dict(timestep=0.1, tmax=4.0, dmax=0.1)
# the jamjax engines compared (Minimizer keyword arguments; "builder": the neighbour lists, numba for
# the numba engine as in the AQS scenes)
ENGINES = {
    "jax": dict(engine="jax"),
    "numba": dict(engine="numba"),
    "numba-fire2": dict(engine="numba", variant="fire2"),
    # the AQS scenes' FIRE (mechanics.fire_dt_max = 0.6)
    "numba-dt0.6": dict(engine="numba", dt_max=0.6),
    # the same with jax-md's lists (the numba engine before its own lists)
    "numba-dt0.6-jax-lists": dict(engine="numba", dt_max=0.6, builder="jax"),
}
# LAMMPS's largest FIRE step tmax x timestep: 4 (0.4, the settings jamjax's default shares) and 6 (0.6)
LAMMPS_TMAX = (4.0, 6.0)


def make_minimizer(radii, f_tol, mode="cell-list", builder=None, **engine):
    """A jamjax minimiser whose neighbour builds are timed (``bt[0]`` accumulates seconds)."""
    builder = builder or ("numba" if engine.get("engine") == "numba" else "jax")
    nm = NeighborManager(radii, mode=mode, builder=builder)
    mz = Minimizer(radii, f_tol, MAX_IT, nm, **engine)
    bt = [0.0]
    orig_build = nm.build

    def timed_build(*a):
        t = time.perf_counter()
        r = orig_build(*a)
        jax.block_until_ready(r)
        bt[0] += time.perf_counter() - t
        return r

    nm.build = timed_build
    return mz, nm, bt


def aqs_step(mz, nm, bt, x, L, g, dg, k, label="jamjax"):
    """One jamjax AQS step (B = 1); the wall time covers affine step + minimisation."""
    b0, bt0, r0 = nm.stats.builds, bt[0], nm.stats.reallocations
    t, c = time.perf_counter(), time.process_time()
    s = to_fractional(x, L, g, xp=np)  # the cell arithmetic in NumPy, as the AQS scenes' paths
    g = g + dg
    x = to_cartesian(s, L, g, xp=np)
    res = mz.minimize(x, [L], [g])
    jax.block_until_ready(res.x)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    x = res.x
    r = {
        "step": k + 1,
        "tilt": g,
        "wall_s": wall,
        "cpu_s": cpu,
        "iterations": int(res.iterations[0]),
        "converged": bool(res.converged[0]),
        "builds": nm.stats.builds - b0,
        "reallocations": nm.stats.reallocations - r0,
        "build_s": bt[0] - bt0,
        **observe(x, mz.radii, L, g, res.idx),
    }
    print(
        f"  {label} step {k + 1}: {wall:.3f} s, {r['iterations']} it, {r['builds']} builds, "
        f"max|F|={r['max_force']:.3g}, E/N={r['energy_per_particle']:.12g}",
        flush=True,
    )
    return r, x, g


def aqs_steps(mz, nm, bt, x, L, g, steps, dg, label="jamjax"):
    rows = []
    for k in range(steps):
        r, x, g = aqs_step(mz, nm, bt, x, L, g, dg, k, label)
        rows.append(r)
    return rows, x, g


def prepare(n, phi, seed, f_tol, preshear_steps, dg):
    """Random positions, FIRE to f_tol, then ``preshear_steps`` AQS steps in jamjax (which also
    compile every shape the timed run needs). Returns (packing at the pre-sheared tilt, info, minimiser)."""
    p = packing.random_packing(n, phi, seed=seed)
    quencher = Minimizer(p.radii, f_tol, MAX_IT, NeighborManager(p.radii, mode="cell-list"))
    t = time.perf_counter()
    res = quencher.minimize(jnp.asarray(p.cartesian())[None], [p.side], [0.0])
    jax.block_until_ready(res.x)
    wall = time.perf_counter() - t
    if not res.converged[0]:
        raise RuntimeError(f"preparation did not converge: max|F| = {res.max_force[0]:.3g}")
    quench = observe(res.x, p.radii, p.side, 0.0, res.idx)
    # the benchmark's own minimiser: its first call (0 iterations, the state is relaxed) is compile time
    mz, nm, bt = make_minimizer(p.radii, f_tol)
    t = time.perf_counter()
    res0 = mz.minimize(res.x, [p.side], [0.0])
    jax.block_until_ready(res0.x)
    compile_s = time.perf_counter() - t
    rows, x, g = aqs_steps(mz, nm, bt, res.x, p.side, 0.0, preshear_steps, dg, label="pre-shear")
    pk = packing.Packing.from_cartesian(p.radii, p.side, np.asarray(x[0]), tilt=g, strain=g)
    info = {
        "compile_s": compile_s,
        "compile_call_iterations": int(res0.iterations[0]),
        "quench_iterations": int(res.iterations[0]),
        "quench_wall_s_incl_compile": wall,
        "quench": quench,
        "preshear_steps": preshear_steps,
        "preshear_tilt": g,
        "preshear": [
            {k: r[k] for k in ("step", "iterations", "energy_per_particle", "pressure", "shear_stress")} for r in rows
        ],
    }
    return pk, info, (mz, nm, bt)


def observe(x, radii, side, tilt, idx):
    o = batched_observables(
        jnp.asarray(x), jnp.asarray(radii), box_matrix(jnp.array([side]), jnp.array([tilt])), idx, 1e-11
    )
    return {k: float(np.asarray(v)[0]) for k, v in o.items()}


def per_iteration(pk, dg, mode, iterations, engine="jax"):
    """Seconds per FIRE iteration (after compiling), from a capped minimisation of the first step."""
    nm = NeighborManager(pk.radii, mode=mode, builder="numba" if engine == "numba" else "jax")
    mz = Minimizer(pk.radii, 1e-12, iterations, nm, engine=engine)
    L = pk.side
    g = pk.tilt + dg
    x = to_cartesian(jnp.asarray(pk.positions)[None], L, g)
    jax.block_until_ready(mz.minimize(x, [L], [g]).x)  # compile
    b0 = nm.stats.builds
    t = time.perf_counter()
    res = mz.minimize(x, [L], [g])
    jax.block_until_ready(res.x)
    wall = time.perf_counter() - t
    it = int(res.iterations[0])
    return {
        "mode": mode,
        "engine": engine,
        "iterations": it,
        "wall_s": wall,
        "s_per_iteration": wall / it,
        "builds": nm.stats.builds - b0,
    }


def lammps_deck(data_file, pk, tmax=LMP_FIRE["tmax"]):
    return lammps_io.harmonic_deck(data_file, pk.radii, **{**LMP_FIRE, "tmax": tmax})


def lammps_state(lmp, n):
    f = np.array(lmp.numpy.extract_atom("f")[:n, :2])
    boxlo, boxhi, xy = lmp.extract_box()[0], lmp.extract_box()[1], lmp.extract_box()[2]
    area = (boxhi[0] - boxlo[0]) * (boxhi[1] - boxlo[1])
    press = [lmp.extract_compute("press", 0, 1)[i] for i in range(6)]
    e = lmp.extract_compute("epot", 0, 0)
    return {
        "energy_per_particle": e / n,
        "pressure": 0.5 * (press[0] + press[1]),
        "shear_stress": -press[3],
        "max_force": float(np.sqrt(np.max(np.sum(f * f, 1)))),
        "area": area,
        "xy": xy,
    }


class LammpsAQS:
    """LAMMPS running the same AQS steps from the same data file."""

    def __init__(self, pk, f_tol, workdir, tmax=LMP_FIRE["tmax"]):
        from jamjax import lammps_decks as lammps_helpers

        self.n, self.side, self.tilt, self.f_tol, self.tmax = pk.n, pk.side, pk.tilt, f_tol, tmax
        path = pathlib.Path(workdir) / "start.data"
        lammps_io.write_data(path, pk)
        self.lmp = lammps_helpers.load_lammps()(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
        self.version = self.lmp.version()
        for line in lammps_deck(path, pk, tmax):
            self.lmp.command(line)
        self.lmp.command("run 0")
        self.start = lammps_state(self.lmp, self.n)

    def step(self, dg, k):
        lmp = self.lmp
        t0 = int(lmp.extract_global("ntimestep"))
        t, c = time.perf_counter(), time.process_time()
        lmp.command(f"change_box all xy delta {dg * self.side!r} remap units box")
        lmp.command(f"minimize 0.0 {self.f_tol!r} {MAX_IT} {MAX_IT}")
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        it = int(lmp.extract_global("ntimestep")) - t0
        self.tilt += dg
        st = lammps_state(lmp, self.n)
        r = {
            "step": k + 1,
            "tilt": self.tilt,
            "wall_s": wall,
            "cpu_s": cpu,
            "iterations": it,
            "converged": st["max_force"] < self.f_tol,
            **st,
        }
        print(
            f"  LAMMPS tmax {self.tmax:g} step {k + 1}: {wall:.3f} s, {it} it, max|F|={st['max_force']:.3g}, "
            f"E/N={st['energy_per_particle']:.12g}",
            flush=True,
        )
        return r

    def close(self):
        self.lmp.close()


def force_profile(pk, minimizer, repeats=500):
    """Seconds per force evaluation at the written state (jitted loop of ``repeats`` evaluations)
    with the benchmark's cell list, and the list width M (candidates per particle, padded)."""
    mz, nm, _ = minimizer
    x = jnp.asarray(pk.cartesian())
    idx = nm.build(x[None], jnp.array([pk.side]), jnp.array([pk.tilt]))[0]
    box = box_matrix(pk.side, pk.tilt)
    r = mz.radii

    @jax.jit
    def loop(x):
        return jax.lax.fori_loop(0, repeats, lambda i, y: y + 1e-12 * soft_disks.forces(y, r, box, idx), x)

    jax.block_until_ready(loop(x))
    t = time.perf_counter()
    jax.block_until_ready(loop(x))
    wall = time.perf_counter() - t
    n_pairs = int(soft_disks.count_contacts(soft_disks.contacts(x, r, box, idx, 0.0), idx))
    from jamjax.minimize import fire_kernel

    xb, ib, bb, rn = np.asarray(x)[None], np.asarray(idx)[None], np.asarray(box)[None], np.asarray(r)
    fire_kernel.forces(xb, ib, bb, rn)
    t = time.perf_counter()
    for _ in range(repeats):
        fire_kernel.forces(xb, ib, bb, rn)
    wall_nb = time.perf_counter() - t
    return {
        "force_eval_s": wall / repeats,
        "numba_force_eval_s_incl_call": wall_nb / repeats,
        "half_list_capacity_P": int(idx.shape[1]),
        "candidate_pairs": int(np.sum(np.asarray(idx[0]) < x.shape[0])),
        "overlapping_pairs": n_pairs,
    }


def rel_diff(a, b):
    return float(abs(a - b) / max(abs(b), 1e-300))


def summarize(rows, ref):
    """Per-engine summary against the LAMMPS rows ``ref`` (same steps)."""
    wall = float(np.mean([r["wall_s"] for r in rows]))
    l_wall = float(np.mean([r["wall_s"] for r in ref]))
    cpu = float(np.mean([r["cpu_s"] for r in rows]))
    l_cpu = float(np.mean([r["cpu_s"] for r in ref]))
    keys = ("energy_per_particle", "pressure", "shear_stress")
    comparison = [{k: rel_diff(rj[k], rl[k]) for k in keys} for rj, rl in zip(rows, ref)]
    # the codes follow the same branch of minima until a plastic event that each minimiser's
    # dynamics resolves into a different minimum; after that the states are different samples
    same = 0
    while same < len(comparison) and comparison[same]["energy_per_particle"] < 1e-9:
        same += 1
    its = sum(r["iterations"] for r in rows)
    out = {
        "s_per_step": wall,
        "cpu_s_per_step": cpu,
        "over_lammps": wall / l_wall,
        "cpu_over_lammps": cpu / l_cpu,
        "iterations_per_step": float(np.mean([r["iterations"] for r in rows])),
        "s_per_iteration": sum(r["wall_s"] for r in rows) / max(its, 1),
        "all_converged": bool(all(r["converged"] for r in rows)),
        "steps_on_same_branch_as_lammps": same,
        "max_rel_diff_on_same_branch": {k: max((c[k] for c in comparison[:same]), default=None) for k in keys},
        "max_rel_diff_all_steps": {k: max(c[k] for c in comparison) for k in keys},
    }
    if "builds" in rows[0]:
        out["neighbor_builds_per_step"] = float(np.mean([r["builds"] for r in rows]))
        out["neighbor_build_fraction"] = sum(r["build_s"] for r in rows) / sum(r["wall_s"] for r in rows)
        out["reallocations_in_timed_steps"] = int(sum(r["reallocations"] for r in rows))
        out["energy_drops_at_steps"] = [
            r["step"] for r, prev in zip(rows[1:], rows) if r["energy_per_particle"] < prev["energy_per_particle"]
        ]
    return out


def print_table(summary, lammps):
    """``lammps``: tmax -> summary; the ratio columns are against tmax 4 and against the best tmax."""
    base = lammps[LAMMPS_TMAX[0]]
    head = f"{'':16s} {'s/step':>8s} {'cpu s/step':>10s} {'it/step':>8s} {'us/it':>7s} {'/LAMMPS4':>8s} {'/best':>6s}"
    print(head + f" {'branch':>6s}")
    for name, r in summary.items():
        print(
            f"{name:16s} {r['s_per_step']:8.4f} {r['cpu_s_per_step']:10.4f} {r['iterations_per_step']:8.0f} "
            f"{r['s_per_iteration'] * 1e6:7.1f} {r['over_lammps']:8.3f} {r['over_lammps_best']:6.3f} "
            f"{r['steps_on_same_branch_as_lammps']:6d}"
        )
    for t, r in lammps.items():
        print(
            f"{'LAMMPS tmax ' + format(t, 'g'):16s} {r['s_per_step']:8.4f} {r['cpu_s_per_step']:10.4f} "
            f"{r['iterations_per_step']:8.0f} {r['s_per_iteration'] * 1e6:7.1f} {r['s_per_step'] / base['s_per_step']:8.3f}"
        )


def lammps_summary(rows):
    return {
        "s_per_step": float(np.mean([r["wall_s"] for r in rows])),
        "cpu_s_per_step": float(np.mean([r["cpu_s"] for r in rows])),
        "iterations_per_step": float(np.mean([r["iterations"] for r in rows])),
        "s_per_iteration": sum(r["wall_s"] for r in rows) / max(sum(r["iterations"] for r in rows), 1),
        "all_converged": bool(all(r["converged"] for r in rows)),
    }


# -- batch of B samples: jamjax (numba, B samples in one call, all cores) against B LAMMPS runs ------------


def _lammps_worker(data_file, pk_n, side, tilt, f_tol, steps, dg, workdir, tmax=LMP_FIRE["tmax"]):
    """One LAMMPS AQS run in its own process: per-step rows."""
    from jamjax import lammps_decks

    lmp = lammps_decks.load_lammps()(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    radii = np.load(pathlib.Path(workdir) / "radii.npy")
    for line in lammps_io.harmonic_deck(data_file, radii, **{**LMP_FIRE, "tmax": tmax}):
        lmp.command(line)
    lmp.command("run 0")
    rows = []
    t0 = time.perf_counter()
    for k in range(steps):
        n0 = int(lmp.extract_global("ntimestep"))
        t, c = time.perf_counter(), time.process_time()
        lmp.command(f"change_box all xy delta {dg * side!r} remap units box")
        lmp.command(f"minimize 0.0 {f_tol!r} {MAX_IT} {MAX_IT}")
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        tilt += dg
        st = lammps_state(lmp, pk_n)
        it = int(lmp.extract_global("ntimestep")) - n0
        rows.append(
            {"step": k + 1, "wall_s": wall, "cpu_s": cpu, "iterations": it, "converged": st["max_force"] < f_tol, **st}
        )
    total = time.perf_counter() - t0
    lmp.close()
    return {"rows": rows, "steps_wall_s": total}


def _jamjax_paths(radii, side, x, g, a, engine):
    """The AQS scenes' way: each sample's strain path on its own host loop, ``a.segment`` steps at a time
    (the scenes run ahead to the next checkpoint, ``outputs.checkpoint_every`` = 20 by default)."""
    from jamjax.minimize import shear_paths

    B = x.shape[0]
    sides = np.full(B, side)
    mz, nm, bt = make_minimizer(radii, a.ftol, **ENGINES[engine.removesuffix("-paths")])
    s = np.asarray(to_fractional(x, side, g))
    shear_paths(mz, s, side, np.full(B, g - a.dg), np.full(B, g - a.dg), a.dg, 1)  # compile
    tilt = strain = np.full(B, g)
    rows = []
    while len(rows) < a.steps:
        k0 = len(rows)
        m = min(a.segment, a.steps - k0)
        t, c = time.perf_counter(), time.process_time()
        p = shear_paths(mz, s, side, tilt, strain, a.dg, m)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        s, tilt, strain = p.s[-1], p.tilt[-1], p.strain[-1]
        for k in range(m):
            idx = nm.build(p.x[k], sides, p.tilt[k])
            obs = batched_observables(
                jnp.asarray(p.x[k]), mz.radii, box_matrix(jnp.asarray(sides), p.tilt[k]), idx, 1e-11
            )
            rows.append(
                {
                    "step": k0 + k + 1,
                    "wall_s": wall / m,  # the segment's time, spread over its steps
                    "cpu_s": cpu / m,
                    "iterations": p.iterations[k].tolist(),
                    "converged": bool(p.converged[k].all()),
                    "energy_per_particle": np.asarray(obs["energy_per_particle"]).tolist(),
                }
            )
        print(f"  jamjax {engine} batch steps {k0 + 1}-{k0 + m}: {wall:.3f} s, it {p.iterations.sum(0).tolist()}")
    return rows


def _jamjax_batch(radii, side, x, g, a, engine):
    """The timed AQS steps of B samples in one call (numba threads over the samples)."""
    if engine.endswith("-paths"):
        return _jamjax_paths(radii, side, x, g, a, engine)
    B = x.shape[0]
    sides = np.full(B, side)
    mz, nm, bt = make_minimizer(radii, a.ftol, **ENGINES[engine.removesuffix("-batch-call")])
    # "-batch-call": the whole batch in each kernel call, rebuilt together (before per-sample threads)
    minimize = mz.backend.minimize_together if engine.endswith("-batch-call") else mz.minimize
    minimize(x, sides, np.full(B, g))  # compile; the state is relaxed
    # and the single-sample rebuilds of a strain step (compiled here, not in the timed steps)
    minimize(to_cartesian(to_fractional(x, side, g), side, g + a.dg), sides, np.full(B, g + a.dg))
    rows = []
    for k in range(a.steps):
        t, c = time.perf_counter(), time.process_time()
        s = to_fractional(x, side, g)
        g = g + a.dg
        res = minimize(to_cartesian(s, side, g), sides, np.full(B, g))
        x = res.x
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        obs = batched_observables(x, mz.radii, box_matrix(jnp.asarray(sides), jnp.full(B, g)), res.idx, 1e-11)
        rows.append(
            {
                "step": k + 1,
                "wall_s": wall,
                "cpu_s": cpu,
                "iterations": res.iterations.tolist(),
                "converged": bool(res.converged.all()),
                "energy_per_particle": np.asarray(obs["energy_per_particle"]).tolist(),
            }
        )
        print(f"  jamjax {engine} batch step {k + 1}: {wall:.3f} s, it {res.iterations.tolist()}", flush=True)
    return rows


def _lammps_batch(radii, side, x0, g0, a, tmax):
    """The same B starts in LAMMPS, one serial run per sample, as many at a time as there are cores."""
    import multiprocessing

    B = x0.shape[0]
    with tempfile.TemporaryDirectory() as d:
        np.save(pathlib.Path(d) / "radii.npy", np.asarray(radii))
        files = []
        for b in range(B):
            pk = packing.Packing.from_cartesian(radii, side, np.asarray(x0[b]), tilt=g0, strain=g0)
            f = pathlib.Path(d) / f"start{b}.data"
            lammps_io.write_data(f, pk)
            files.append(f)
        ctx = multiprocessing.get_context("spawn")
        t = time.perf_counter()
        with concurrent.futures.ProcessPoolExecutor(len(ALL_CORES), mp_context=ctx) as pool:
            futs = [pool.submit(_lammps_worker, str(f), a.n, side, g0, a.ftol, a.steps, a.dg, d, tmax) for f in files]
            lres = [fu.result() for fu in futs]
        makespan = time.perf_counter() - t
    return lres, makespan


def batch_part(a):
    """B samples (seeds seed..seed+B-1): prepared with the numba engine, then timed (this process is not
    pinned): each jamjax engine of ``a.batch_engines`` against LAMMPS at each tmax of LAMMPS_TMAX."""
    B = a.batch
    ps = [packing.random_packing(a.n, a.phi, seed=a.seed + b) for b in range(B)]
    radii, side = ps[0].radii, ps[0].side
    mz, nm, bt = make_minimizer(radii, a.ftol, **ENGINES["numba"])
    x = jnp.stack([jnp.asarray(p.cartesian()) for p in ps])
    sides = np.full(B, side)
    t = time.perf_counter()
    res = mz.minimize(x, sides, np.zeros(B))
    print(f"batch: quench of {B} samples {time.perf_counter() - t:.1f} s, iterations {res.iterations}", flush=True)
    g = 0.0
    x = res.x
    for k in range(a.preshear):
        s = to_fractional(x, side, g)
        g = g + a.dg
        x = mz.minimize(to_cartesian(s, side, g), sides, np.full(B, g)).x
    x0, g0 = x, g
    # a.batch_repeat rounds, every jamjax engine and every LAMMPS setting in each round, jamjax first and
    # LAMMPS first in turn (so that load from other jobs on the shared machine hits all alike); each keeps
    # its fastest round
    engines = a.batch_engines.split(",")
    rounds_j, rounds_l = {e: [] for e in engines}, {tmax: [] for tmax in LAMMPS_TMAX}
    for rep in range(a.batch_repeat):
        jamjax_first = rep % 2 == 0  # the order alternates from round to round
        for part in ("jamjax", "lammps") if jamjax_first else ("lammps", "jamjax"):
            if part == "jamjax":
                for e in engines:
                    rounds_j[e].append(_jamjax_batch(radii, side, x0, g0, a, e))
            else:
                for tmax in LAMMPS_TMAX:
                    rounds_l[tmax].append(_lammps_batch(radii, side, x0, g0, a, tmax))
    # seconds per strain step of every round (LAMMPS: its runs packed onto the cores)
    each_round = {
        **{e: [sum(x["wall_s"] for x in rows) / a.steps for rows in r] for e, r in rounds_j.items()},
        **{
            f"lammps_tmax{t:g}": [sum(x["steps_wall_s"] for x in lr[0]) / len(ALL_CORES) / a.steps for lr in r]
            for t, r in rounds_l.items()
        },
    }
    jj = {e: r[int(np.argmin(each_round[e]))] for e, r in rounds_j.items()}
    ll = {t: r[int(np.argmin(each_round[f"lammps_tmax{t:g}"]))] for t, r in rounds_l.items()}
    # LAMMPS' batch time: the runs' timed steps packed onto the cores (what running them two at a time costs,
    # without process start-up and deck reading)
    l_busy = {tmax: sum(r["steps_wall_s"] for r in lres) / len(ALL_CORES) for tmax, (lres, _) in ll.items()}
    best = min(l_busy, key=l_busy.get)
    summary = {
        "samples": B,
        "cores": len(ALL_CORES),
        "numba_threads": int(__import__("numba").get_num_threads()),
        "lammps": {
            f"tmax{tmax:g}": {
                "s_per_step": l_busy[tmax] / a.steps,
                "cpu_s_per_step": sum(sum(r["cpu_s"] for r in lr["rows"]) for lr in lres) / a.steps,
                "makespan_incl_startup_s": span,
                "iterations_per_step_per_sample": float(np.mean([r["iterations"] for lr in lres for r in lr["rows"]])),
                "all_converged": all(r["converged"] for lr in lres for r in lr["rows"]),
            }
            for tmax, (lres, span) in ll.items()
        },
        "lammps_best": f"tmax{best:g}",
        "rounds": a.batch_repeat,
        "s_per_step_each_round": each_round,
        "jamjax": {},
    }
    for e, rows in jj.items():
        j_total = sum(r["wall_s"] for r in rows)
        lres = ll[LAMMPS_TMAX[0]][0]
        same = []
        for b in range(B):
            n = 0
            while (
                n < a.steps
                and rel_diff(rows[n]["energy_per_particle"][b], lres[b]["rows"][n]["energy_per_particle"]) < 1e-9
            ):
                n += 1
            same.append(n)
        summary["jamjax"][e] = {
            "s_per_step": j_total / a.steps,
            "cpu_s_per_step": float(np.mean([r["cpu_s"] for r in rows])),
            "iterations_per_step_per_sample": float(np.mean([np.mean(r["iterations"]) for r in rows])),
            "over_lammps_tmax4": (j_total / a.steps) / (l_busy[LAMMPS_TMAX[0]] / a.steps),
            "over_lammps_best": (j_total / a.steps) / (l_busy[best] / a.steps),
            "all_converged": bool(all(r["converged"] for r in rows)),
            "steps_on_same_branch_as_lammps_tmax4_per_sample": same,
        }
    print(json.dumps(summary, indent=2), flush=True)
    return {
        "summary": summary,
        "jamjax": jj,
        "lammps": {f"tmax{t:g}": [lr["rows"] for lr in lres] for t, (lres, _) in ll.items()},
    }


def dt_scan(a, values=(0.4, 0.5, 0.6, 0.7, 0.8, 0.9), cap=200_000):
    """FIRE iterations per strain step against dt_max (numba engine, the same start and steps; one
    core): ``benchmarks/results/aqs_dt_scan.json``. ``cap`` bounds each minimisation."""
    pk, prep, _ = prepare(a.n, a.phi, a.seed, a.ftol, a.preshear, a.dg)
    out = {"n": a.n, "phi": a.phi, "dg": a.dg, "steps": a.steps, "f_tol": a.ftol, "cap": cap, "rows": []}
    for dt in values:
        nm = NeighborManager(pk.radii, mode="cell-list", builder="numba")
        mz = Minimizer(pk.radii, a.ftol, cap, nm, engine="numba", dt_max=dt)
        x = jnp.asarray(pk.cartesian())[None]
        x = mz.minimize(x, [pk.side], [pk.tilt]).x
        g, its, conv, e = pk.tilt, [], [], []
        for k in range(a.steps):
            r, x, g = aqs_step(mz, nm, [0.0], x, pk.side, g, a.dg, k, label=f"dt_max {dt}")
            its.append(r["iterations"])
            conv.append(r["converged"])
            e.append(r["energy_per_particle"])
        out["rows"].append(
            {
                "dt_max": dt,
                "iterations_per_step": float(np.mean(its)),
                "iterations": its,
                "unconverged_steps": int(len(conv) - sum(conv)),
                "energy_per_particle": e,
            }
        )
        print(f"dt_max {dt}: {np.mean(its):.0f} iterations per step, {len(conv) - sum(conv)} unconverged", flush=True)
    path = ROOT / "benchmarks" / "results" / "aqs_dt_scan.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


# FIRE's constants varied one at a time (Bitzek et al.'s values otherwise), and the predictor start
FIRE_SCAN = (
    {},
    {"alpha_start": 0.05},
    {"alpha_start": 0.2},
    {"alpha_start": 0.25},
    {"f_alpha": 0.98},
    {"f_alpha": 0.995},
    {"n_min": 3},
    {"n_min": 10},
    {"f_inc": 1.2},
    {"f_dec": 0.7},
    {"dt_start": 0.3},
    {"max_step": 0.15},
    {"predictor": True},
)


def _scan_path(pk, cfg, a):
    """One sample's ``a.steps`` AQS steps (dt_max 0.6, numba, one core) with FIRE's constants of
    ``cfg`` set in the kernel's parameter vector; ``predictor``: each step starts from the affine
    step plus the last step's non-affine displacement (in fractional coordinates) instead of the
    affine step alone. Returns (iterations, E/N per step, CPU seconds of the minimisations)."""
    from jamjax.minimize import _fire_numba

    mz, _, _ = make_minimizer(pk.radii, a.ftol, **ENGINES["numba-dt0.6"])
    kernel = mz.backend.kernel
    for name, v in cfg.items():
        if name == "dt_start":
            kernel.dt_start = v
        elif name != "predictor":
            kernel.prm[_fire_numba.PRM.index(name)] = v
            if name == "alpha_start":
                kernel.alpha_start = v
    side, g = pk.side, float(pk.tilt)
    x = np.asarray(pk.cartesian())
    mz.minimize_one(x, side, g)  # compiled, 0 iterations
    s, ds, its, e, cpu = to_fractional(x, side, g, xp=np), None, [], [], 0.0
    for _ in range(a.steps):
        g += a.dg
        start = s + ds if cfg.get("predictor") and ds is not None else s
        c = time.process_time()
        res = mz.minimize_one(to_cartesian(start, side, g, xp=np), side, g)
        cpu += time.process_time() - c
        if not res.converged[0]:
            raise RuntimeError(f"FIRE scan {cfg}: a step did not converge")
        xn = np.asarray(res.x)[0]
        sn = to_fractional(xn, side, g, xp=np)
        ds = sn - s - np.rint(sn - s)
        s = sn
        its.append(int(res.iterations[0]))
        e.append(observe(xn[None], mz.radii, side, g, res.idx)["energy_per_particle"])
    return its, e, cpu


def fire_scan(a, seeds=3):
    """FIRE iterations per strain step against FIRE's constants and with a predictor start (numba,
    dt_max 0.6, seeds 0..seeds-1, the same starts and steps; one core):
    ``benchmarks/results/aqs_fire_scan.json``. Each row also gives, per seed, the first step whose
    E/N differs from the first row's by more than 1e-12 relative (``a.steps``: none)."""
    starts = [prepare(a.n, a.phi, seed, a.ftol, a.preshear, a.dg)[0] for seed in range(seeds)]
    out = {"n": a.n, "phi": a.phi, "dg": a.dg, "steps": a.steps, "f_tol": a.ftol, "seeds": seeds, "rows": []}
    ref = None
    for cfg in FIRE_SCAN:
        runs = [_scan_path(pk, cfg, a) for pk in starts]
        e = [r[1] for r in runs]
        ref = ref or e
        same = [
            next((k for k in range(a.steps) if abs(x[k] - y[k]) > 1e-12 * abs(y[k])), a.steps) for x, y in zip(e, ref)
        ]
        its = sum(sum(r[0]) for r in runs)
        row = {
            "change": cfg,
            "iterations_per_step": its / (seeds * a.steps),
            "us_per_iteration": 1e6 * sum(r[2] for r in runs) / its,
            "same_minimum_to_step": same,
            "iterations": [r[0] for r in runs],
            "energy_per_particle": e,
        }
        out["rows"].append(row)
        print(
            f"{cfg or 'Bitzek defaults'}: {row['iterations_per_step']:.1f} iterations per step, "
            f"{row['us_per_iteration']:.1f} us each, the first row's minima up to step {same}",
            flush=True,
        )
    path = ROOT / "benchmarks" / "results" / "aqs_fire_scan.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--phi", type=float, default=0.86)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--dg", type=float, default=1e-3)
    ap.add_argument("--ftol", type=float, default=1e-12)
    ap.add_argument("--preshear", type=int, default=10, help="jamjax AQS steps before the data file is written")
    ap.add_argument("--engines", default=",".join(ENGINES), help="jamjax engines to time, comma separated")
    ap.add_argument("--batch", type=int, default=4, help="samples of the batch row (0: no batch row)")
    ap.add_argument(
        "--batch-engines",
        default="numba-dt0.6-paths,numba-paths,numba-dt0.6,numba-dt0.6-batch-call",
        help="jamjax engines of the batch row (-paths: each sample's path on its own host loop, as the AQS "
        "scenes; plain: one batched minimisation per strain step; -batch-call: the whole batch per kernel call)",
    )
    ap.add_argument("--segment", type=int, default=20, help="-paths engines: steps run ahead (checkpoint_every)")
    ap.add_argument("--batch-repeat", type=int, default=3, help="rounds of the batch row (each code keeps its best)")
    ap.add_argument("--batch-part", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--out", default=None, help="results file (default benchmarks/results/aqs_lammps.json)")
    ap.add_argument("--quick", action="store_true", help="N = 256, 5 steps, results not written")
    ap.add_argument("--dt-scan", action="store_true", help="FIRE iterations against dt_max alone (numba)")
    ap.add_argument(
        "--fire-scan", action="store_true", help="FIRE iterations against FIRE's constants and a predictor start"
    )
    a = ap.parse_args()
    if a.dt_scan:
        dt_scan(a)
        return
    if a.fire_scan:
        fire_scan(a)
        return
    if a.quick:
        a.n, a.steps, a.preshear = 256, 5, 10
    if a.batch_part:  # run by main() in a fresh, unpinned process
        print("BATCH_JSON " + json.dumps(batch_part(a)), flush=True)
        return
    engines = a.engines.split(",")
    print(f"preparing N={a.n} phi={a.phi}", flush=True)
    t = time.perf_counter()
    pk, prep, mini = prepare(a.n, a.phi, a.seed, a.ftol, a.preshear, a.dg)
    q = prep["quench"]
    print(
        f"  quench: {prep['quench_iterations']} FIRE iterations, E/N={q['energy_per_particle']:.4g}, "
        f"P={q['pressure']:.4g}, Z_NR={q['z_nr']:.3f}; pre-sheared to tilt {pk.tilt:.4g} "
        f"({time.perf_counter() - t:.1f} s incl. compile)",
        flush=True,
    )
    # one minimiser per engine, each warmed up (compiled) on the relaxed state (0 iterations expected)
    runs = {}
    for e in engines:
        mz, nm, bt = mini if e == "jax" else make_minimizer(pk.radii, a.ftol, **ENGINES[e])
        x = jnp.asarray(pk.cartesian())[None]
        t = time.perf_counter()
        res = mz.minimize(x, [pk.side], [pk.tilt])
        jax.block_until_ready(res.x)
        runs[e] = {
            "mz": (mz, nm, bt),
            "x": res.x,
            "g": pk.tilt,
            "rows": [],
            "warm_up_s": time.perf_counter() - t,
            "restart_iterations": int(res.iterations[0]),
        }
    # the same steps, interleaved (each engine's step k, then LAMMPS step k), so that load from
    # other processes on the shared machine hits all codes alike
    ls = {tmax: [] for tmax in LAMMPS_TMAX}
    with tempfile.TemporaryDirectory() as d:
        lmps = {tmax: LammpsAQS(pk, a.ftol, d, tmax) for tmax in LAMMPS_TMAX}
        lmp = lmps[LAMMPS_TMAX[0]]
        for k in range(a.steps):
            for e, run in runs.items():
                r, run["x"], run["g"] = aqs_step(*run["mz"], run["x"], pk.side, run["g"], a.dg, k, label=e)
                run["rows"].append(r)
            for tmax, lm in lmps.items():
                ls[tmax].append(lm.step(a.dg, k))
        for lm in lmps.values():
            lm.close()
    print("profile: force evaluation; per-iteration cost, all-pairs vs cell-list", flush=True)
    prof = force_profile(pk, mini)
    print(f"  {prof}", flush=True)
    per_it = [per_iteration(pk, a.dg, "cell-list", 2000), per_iteration(pk, a.dg, "all-pairs", 100)]
    per_it.append(per_iteration(pk, a.dg, "cell-list", 2000, engine="numba"))
    for r in per_it:
        print(f"  {r['engine']} {r['mode']}: {r['s_per_iteration'] * 1e6:.1f} us/iteration ({r['iterations']} it)")

    # the ratios against LAMMPS at tmax 4 (jamjax's default settings) and against LAMMPS's best tmax
    summary = {e: summarize(run["rows"], ls[LAMMPS_TMAX[0]]) for e, run in runs.items()}
    lsums = {tmax: lammps_summary(rows) for tmax, rows in ls.items()}
    best = min(lsums, key=lambda t: lsums[t]["s_per_step"])
    for r in summary.values():
        r["over_lammps_best"] = r["s_per_step"] / lsums[best]["s_per_step"]
        r["cpu_over_lammps_best"] = r["cpu_s_per_step"] / lsums[best]["cpu_s_per_step"]
    lsum = lsums[LAMMPS_TMAX[0]]
    if "jax" in runs:  # the numba engines against the JAX one, same steps
        for e in runs:
            if e != "jax":
                d = [
                    rel_diff(rn["energy_per_particle"], rj["energy_per_particle"])
                    for rn, rj in zip(runs[e]["rows"], runs["jax"]["rows"])
                ]
                summary[e]["max_rel_diff_energy_vs_jax_first_3_steps"] = max(d[:3])
    batch = None
    if a.batch > 0:
        cmd = [sys.executable, __file__, "--batch-part", "--n", str(a.n), "--phi", str(a.phi), "--seed", str(a.seed)]
        cmd += ["--steps", str(a.steps), "--dg", str(a.dg), "--ftol", str(a.ftol), "--preshear", str(a.preshear)]
        cmd += ["--batch", str(a.batch), "--batch-engines", a.batch_engines, "--segment", str(a.segment)]
        cmd += ["--batch-repeat", str(a.batch_repeat)]
        env = {**os.environ, "BENCH_CORE": "all", "BENCH_CORES": ",".join(map(str, ALL_CORES))}
        env.pop("XLA_FLAGS", None)
        print(f"batch of {a.batch}: {' '.join(cmd)}", flush=True)
        out = subprocess.run(cmd, env=env, capture_output=True, text=True)
        print(out.stdout[-3000:], out.stderr[-3000:] if out.returncode else "", flush=True)
        line = [ln for ln in out.stdout.splitlines() if ln.startswith("BATCH_JSON ")]
        batch = json.loads(line[-1][len("BATCH_JSON ") :]) if line else {"error": out.stderr[-2000:]}
    print_table(summary, lsums)
    if batch and "summary" in batch:
        bs = batch["summary"]
        for t, r in bs["lammps"].items():
            print(f"batch of {bs['samples']} on {bs['cores']} cores: LAMMPS {t} {r['s_per_step']:.4f} s/step")
        for e, r in bs["jamjax"].items():
            print(
                f"batch of {bs['samples']} on {bs['cores']} cores: jamjax {e} {r['s_per_step']:.4f} s/step, "
                f"over LAMMPS tmax 4 {r['over_lammps_tmax4']:.3f}, over LAMMPS's best {r['over_lammps_best']:.3f}"
            )
    results = {
        "machine": platform.processor() or platform.machine(),
        "cores_used": 1,
        "core": CORE,
        "xla_flags": os.environ.get("XLA_FLAGS"),
        "jax": jax.__version__,
        # the numba build: the CPU model and the SLP switch at import (jamjax.numba_cpu)
        "numba_cpu": jamjax.NUMBA_CPU,
        "numba_slp": jamjax.NUMBA_SLP,
        "n": a.n,
        "phi": a.phi,
        "seed": a.seed,
        "dg": a.dg,
        "steps": a.steps,
        "f_tol": a.ftol,
        "lammps_version": lmp.version,
        "summary": {
            "engines": summary,
            "lammps": lsum,
            "lammps_by_tmax": {f"tmax{t:g}": v for t, v in lsums.items()},
            "lammps_best": f"tmax{best:g}",
            "batch": batch["summary"] if batch and "summary" in batch else batch,
        },
        "preparation": prep,
        "force_profile": prof,
        "per_iteration": per_it,
        "jamjax": {e: {k: v for k, v in run.items() if k not in ("mz", "x")} for e, run in runs.items()},
        "lammps": {
            "version": lmp.version,
            "start": lmp.start,
            "fire": LMP_FIRE,
            "tmax": list(LAMMPS_TMAX),
            "steps": ls[LAMMPS_TMAX[0]],
            "steps_by_tmax": {f"tmax{t:g}": v for t, v in ls.items()},
        },
        "batch": batch,
    }
    for run in results["jamjax"].values():
        run["g"] = float(run["g"])
    print(json.dumps(results["summary"], indent=2, default=float))
    if not a.quick:
        out = pathlib.Path(a.out) if a.out else ROOT / "benchmarks" / "results" / "aqs_lammps.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(results, indent=2, default=float) + "\n")
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
