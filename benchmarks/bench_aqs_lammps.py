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
Skin 0.4 on both sides.

The process pins itself to one CPU and XLA runs single-threaded (LAMMPS is serial): a one-core
comparison (``BENCH_CORE=k`` picks the core). jamjax compile time is measured apart (a warm-up minimisation before the timed steps).
Writes ``benchmarks/results/aqs_lammps.json``.
Usage: ``python benchmarks/bench_aqs_lammps.py [--steps 20] [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import sys
import tempfile
import time

CORE = int(os.environ.get("BENCH_CORE", sorted(os.sched_getaffinity(0))[0]))
os.sched_setaffinity(0, {CORE})
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import jamjax  # noqa: E402,F401
from jamjax import lammps_io, packing, soft_disks  # noqa: E402
from jamjax.cell import box_matrix, to_cartesian, to_fractional  # noqa: E402
from jamjax.minimize import Minimizer  # noqa: E402
from jamjax.neighbors import NeighborManager  # noqa: E402
from jamjax.observables import batched_observables  # noqa: E402

MAX_IT = 2_000_000
LMP_FIRE = dict(timestep=0.1, tmax=4.0, dmax=0.1)


def make_minimizer(radii, f_tol, mode="cell-list"):
    """A jamjax minimiser whose neighbour builds are timed (``bt[0]`` accumulates seconds)."""
    nm = NeighborManager(radii, mode=mode)
    mz = Minimizer(radii, f_tol, MAX_IT, nm)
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
    t = time.perf_counter()
    s = to_fractional(x, L, g)
    g = g + dg
    x = to_cartesian(s, L, g)
    res = mz.minimize(x, [L], [g])
    jax.block_until_ready(res.x)
    wall = time.perf_counter() - t
    x = res.x
    r = {
        "step": k + 1,
        "tilt": g,
        "wall_s": wall,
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


def per_iteration(pk, dg, mode, iterations):
    """Seconds per FIRE iteration (after compiling), from a capped minimisation of the first step."""
    nm = NeighborManager(pk.radii, mode=mode)
    mz = Minimizer(pk.radii, 1e-12, iterations, nm)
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
        "iterations": it,
        "wall_s": wall,
        "s_per_iteration": wall / it,
        "builds": nm.stats.builds - b0,
    }


def lammps_deck(data_file, pk):
    return lammps_io.harmonic_deck(data_file, pk.radii, **LMP_FIRE)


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

    def __init__(self, pk, f_tol, workdir):
        from jamjax import lammps_decks as lammps_helpers

        self.n, self.side, self.tilt, self.f_tol = pk.n, pk.side, pk.tilt, f_tol
        path = pathlib.Path(workdir) / "start.data"
        lammps_io.write_data(path, pk)
        self.lmp = lammps_helpers.load_lammps()(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
        self.version = self.lmp.version()
        for line in lammps_deck(path, pk):
            self.lmp.command(line)
        self.lmp.command("run 0")
        self.start = lammps_state(self.lmp, self.n)

    def step(self, dg, k):
        lmp = self.lmp
        t0 = int(lmp.extract_global("ntimestep"))
        t = time.perf_counter()
        lmp.command(f"change_box all xy delta {dg * self.side!r} remap units box")
        lmp.command(f"minimize 0.0 {self.f_tol!r} {MAX_IT} {MAX_IT}")
        wall = time.perf_counter() - t
        it = int(lmp.extract_global("ntimestep")) - t0
        self.tilt += dg
        st = lammps_state(lmp, self.n)
        r = {
            "step": k + 1,
            "tilt": self.tilt,
            "wall_s": wall,
            "iterations": it,
            "converged": st["max_force"] < self.f_tol,
            **st,
        }
        print(
            f"  LAMMPS step {k + 1}: {wall:.3f} s, {it} it, max|F|={st['max_force']:.3g}, "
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
    return {
        "force_eval_s": wall / repeats,
        "half_list_capacity_P": int(idx.shape[1]),
        "candidate_pairs": int(np.sum(np.asarray(idx[0]) < x.shape[0])),
        "overlapping_pairs": n_pairs,
    }


def rel_diff(a, b):
    return float(abs(a - b) / max(abs(b), 1e-300))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--phi", type=float, default=0.86)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--dg", type=float, default=1e-3)
    ap.add_argument("--ftol", type=float, default=1e-12)
    ap.add_argument("--preshear", type=int, default=10, help="jamjax AQS steps before the data file is written")
    ap.add_argument("--quick", action="store_true", help="N = 256, 3 steps, results not written")
    a = ap.parse_args()
    if a.quick:
        a.n, a.steps, a.preshear = 256, 5, 10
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
    # the same steps, interleaved (jamjax step k, then LAMMPS step k), so that load from other
    # processes on the shared machine hits both codes alike
    mz, nm, bt = mini
    x = jnp.asarray(pk.cartesian())[None]
    res = mz.minimize(x, [pk.side], [pk.tilt])  # already relaxed (0 iterations expected)
    jax.block_until_ready(res.x)
    warm_it = int(res.iterations[0])
    x, g = res.x, pk.tilt
    js, ls = [], []
    with tempfile.TemporaryDirectory() as d:
        lmp = LammpsAQS(pk, a.ftol, d)
        for k in range(a.steps):
            r, x, g = aqs_step(mz, nm, bt, x, pk.side, g, a.dg, k)
            js.append(r)
            ls.append(lmp.step(a.dg, k))
        lmp.close()
    jj = {"mode": nm.mode, "restart_iterations": warm_it, "steps": js}
    lm = {"version": lmp.version, "start": lmp.start, "fire": LMP_FIRE, "steps": ls}
    print("profile: force evaluation; per-iteration cost, all-pairs vs cell-list", flush=True)
    prof = force_profile(pk, mini)
    print(f"  {prof}", flush=True)
    per_it = [per_iteration(pk, a.dg, "cell-list", 2000), per_iteration(pk, a.dg, "all-pairs", 100)]
    for r in per_it:
        print(f"  {r['mode']}: {r['s_per_iteration'] * 1e3:.3f} ms/iteration ({r['iterations']} it)", flush=True)

    js, ls = jj["steps"], lm["steps"]
    j_wall = float(np.mean([r["wall_s"] for r in js]))
    l_wall = float(np.mean([r["wall_s"] for r in ls]))
    j_it = float(np.mean([r["iterations"] for r in js]))
    l_it = float(np.mean([r["iterations"] for r in ls]))
    comparison = []
    for rj, rl in zip(js, ls):
        comparison.append(
            {
                "step": rj["step"],
                **{
                    f"rel_diff_{k}": rel_diff(rj[k], rl[k]) for k in ("energy_per_particle", "pressure", "shear_stress")
                },
            }
        )
    keys = ("energy_per_particle", "pressure", "shear_stress")
    maxdiff = {k: max(c[f"rel_diff_{k}"] for c in comparison) for k in keys}
    # the codes follow the same branch of minima until a plastic event that each minimiser's
    # dynamics resolves into a different minimum; after that the states are different samples
    same = 0
    while same < len(comparison) and comparison[same]["rel_diff_energy_per_particle"] < 1e-9:
        same += 1
    maxdiff_same = {k: max((c[f"rel_diff_{k}"] for c in comparison[:same]), default=None) for k in keys}
    drops = [r["step"] for r, prev in zip(js[1:], js) if r["energy_per_particle"] < prev["energy_per_particle"]]
    build_s = sum(r["build_s"] for r in js)
    summary = {
        "jamjax_s_per_step": j_wall,
        "lammps_s_per_step": l_wall,
        "jamjax_over_lammps": j_wall / l_wall,
        "lammps_over_jamjax": l_wall / j_wall,
        "jamjax_iterations_per_step": j_it,
        "lammps_iterations_per_step": l_it,
        "jamjax_s_per_iteration": sum(r["wall_s"] for r in js) / sum(r["iterations"] for r in js),
        "lammps_s_per_iteration": sum(r["wall_s"] for r in ls) / max(sum(r["iterations"] for r in ls), 1),
        "jamjax_neighbor_builds_per_step": float(np.mean([r["builds"] for r in js])),
        "jamjax_neighbor_build_fraction": build_s / sum(r["wall_s"] for r in js),
        "jamjax_compile_s": prep["compile_s"],
        "jamjax_reallocations_in_timed_steps": int(sum(r["reallocations"] for r in js)),
        "all_converged": bool(all(r["converged"] for r in js) and all(r["converged"] for r in ls)),
        "steps_on_same_branch": same,
        "max_rel_diff_on_same_branch": maxdiff_same,
        "max_rel_diff_all_steps": maxdiff,
        "jamjax_energy_drops_at_steps": drops,
    }
    results = {
        "machine": platform.processor() or platform.machine(),
        "cores_used": 1,
        "core": CORE,
        "xla_flags": os.environ.get("XLA_FLAGS"),
        "jax": jax.__version__,
        "n": a.n,
        "phi": a.phi,
        "seed": a.seed,
        "dg": a.dg,
        "steps": a.steps,
        "f_tol": a.ftol,
        "lammps_version": lm["version"],
        "summary": summary,
        "preparation": prep,
        "force_profile": prof,
        "per_iteration": per_it,
        "jamjax": jj,
        "lammps": lm,
        "comparison": comparison,
    }
    print(json.dumps(summary, indent=2))
    if not a.quick:
        out = ROOT / "benchmarks" / "results" / "aqs_lammps.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(results, indent=2) + "\n")
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
