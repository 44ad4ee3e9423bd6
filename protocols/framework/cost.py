"""Cost model of a scene: wall time and peak memory predicted from the scene alone.

Nothing is prepared, compiled or allocated: the model counts the work a scene asks for
(particle-steps of the DEM, FIRE iterations of the AQS minimisations, Brownian steps of the
annealing, rigidity analyses of the saved frames) and multiplies it by throughputs measured on
this machine (two cores of an Intel Xeon, the bundled small scenes; how and how close:
docs/cost-model.md). ``jamjax run SCENE --dry-run`` prints it (:func:`dry_run`); every run checks
its peak memory against the memory available before anything is allocated (:func:`check_memory`).

What the model cannot know in advance is stated as an estimate with its basis: the DEM steps of a
quasi-static relaxation (a measured typical value per ``protocol.relax``, capped by
``protocol.max_relax_steps``), the FIRE iterations of an AQS strain step and of the jamming
search, and where an AQS run's stop rule ends it (the model runs to ``gamma_max``: an upper bound).
"""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib

import numpy as np

from jamjax.errors import InputError

# -- throughputs and counts measured on this machine (docs/cost-model.md) ----------------------------
# 2 cores of an Intel Xeon (Sapphire Rapids) shared with another job (load average 5-7), numba
# kernels loaded from the on-disk cache. The first run after an install or a change of the kernels
# compiles them: COMPILE_FIRST_S more (measured 20-45 s; not in the estimate).
COMPILE_FIRST_S = 30.0
# interpreter and imports (JAX, numba, h5py) before the run starts
STARTUP_S = {"dem-run": 5.5, "finite-rate": 3.0, "quasi-static": 3.0, "aqs": 4.0}
# the JAX traces of a frictional FIRE preparation (prepare.minimize): all pairs below N = 256, the
# jax-md cell list from N = 256; the first run of a process only
PREPARE_TRACE_S = (6.5, 12.0)
# the frictional FIRE preparation itself (JAX engine, random positions at phi = 0.81 to f_tol), seconds
# per particle of the batch (measured at N = 16384, 2 samples); random packings (and their Morton
# order), seconds per particle of the batch (measured at N = 65536, 2 samples)
FIRE_PREP_S_PER_PARTICLE = 6.4e-4
PACKING_S_PER_PARTICLE = 3.0e-5
# after the last step: final data files, summary (FINISH_S[0]) and with outputs.plot the figures and
# fits of a frictional run (FINISH_S[1]); a rate list adds one analysis of the series
FINISH_S = (1.0, 4.0)
SERIES_ANALYSIS_S = 4.5
# numba DEM, one thread: ns per particle-step against N (benchmarks/results/dem_scale.json, ordered
# starts, a quiet core) times DEM_LOAD, the protocols' measured cost over the bench's here
DEM_NS = ((128, 52.0), (1024, 52.3), (4096, 60.2), (16384, 73.2), (65536, 79.4), (262144, 97.6))
DEM_LOAD = 2.5
# one sample split over P threads runs SPLIT_EFFICIENCY x P times as fast as on one (0.77-0.86 at P = 2,
# N = 4096 .. 65,536: benchmarks/results/dem_split.json)
SPLIT_EFFICIENCY = 0.8
# each call into the DEM kernels from the host: the finite-rate shear cycles of one
# outputs.save_every chunk (one kernel call), a dem-run chunk of outputs.save_every steps, a
# quasi-static cycle's affine step (CYCLE_S); one check of a quasi-static relaxation (contact
# tables, kinetic energy, criteria: CHECK_S)
CYCLE_S = 0.0095
# a neighbour-list rebuild of the numba engine in DEM steps of the same batch (about 8 ms against
# 0.8 ms a step at N = 16384, 0.6 against 0.1 ms at N = 2000: docs/performance.md)
REBUILD_STEPS = 10
CHECK_S = 0.016
# the rigidity analysis (contacts, rattlers, (3,2) pebble game, percolation) of one saved frame of
# one sample, seconds per particle (N = 128-256)
ANALYSIS_S_PER_PARTICLE = 3.0e-5
# quasi-static: DEM steps of one relaxation, N = 128, mu = 1, phi = 0.81 (benchmarks/results/relax_compare.json:
# damped mean 5.3e5, FIRE 7.3e3; FIRE 1.3e4 at N = 512)
RELAX_STEPS = {"damped": 5.0e5, "fire": 1.0e4}
# frictionless AQS, numba FIRE, one thread per sample. Seconds per iteration: all pairs (below
# N = 256) FIRE_S_PER_PAIR_ITER x N^2 / 2 (measured at N = 128); cell lists the larger of
# FIRE_S_MIN_ITER (measured at N = 256) and FIRE_S_PER_PARTICLE_ITER x N (
# measured at N = 4096; benchmarks/results/aqs_lammps.json: 2.0e-8 on a quiet core at N = 2000)
FIRE_S_PER_PAIR_ITER = 1.13e-8
FIRE_S_MIN_ITER = 4.3e-5
FIRE_S_PER_PARTICLE_ITER = 8.7e-8
FIRE_ITERATIONS_PER_STEP = 1400.0  # mean of an AQS strain step (N = 128, dg = 2e-3, to f_tol = 1e-12)
SEARCH_ITERATIONS = 1700.0  # mean of one minimisation of the O'Hern search (same scene)
PHI_J_GUESS = 0.846  # where the search of the 1 : 1.4 mixture ends (phi_j of the small scene)
# Brownian annealing (JAX, one jitted step of the batch), seconds per step: all pairs
# BROWNIAN_PAIRS_S x (N / 128)^2 x B / 2 (measured at N = 128, B = 2); cell lists BROWNIAN_CELLS_S
# x max(1, N B / 512) (measured at N = 256, B = 2)
BROWNIAN_PAIRS_S = 2.8e-4
BROWNIAN_CELLS_S = 1.4e-4
# memory: the process with its imports, and bytes per particle of one sample (peak RSS measured)
BASE_BYTES = {"dem-run": 600e6, "finite-rate": 850e6, "quasi-static": 850e6, "aqs": 770e6}
DEM_BYTES = 2600.0  # dem-run: the DEM state (240 B), the relaxation's copy, packings, output buffers
FRICTIONAL_BYTES = 4000.0  # + the state kept for frozen samples, the contact tables and the analysis
TRACE_BYTES = 300e6  # the jax-md cell list traced for a frictional FIRE preparation from N = 256
AQS_BYTES = 3000.0  # FIRE's arrays, the half list, the observables and the analysis
ALL_PAIRS_BYTES = 48.0  # per pair of an all-pairs evaluation (below N = 256): (N, N) temporaries


def cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def available_bytes() -> tuple[int, str]:
    """Memory a run can use: ``MemAvailable`` of /proc/meminfo, else the free physical pages."""
    try:
        for line in pathlib.Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024, "MemAvailable in /proc/meminfo"
    except OSError:
        pass
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), "free physical pages (sysconf)"


def fmt_bytes(b: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if b >= size:
            return f"{b / size:.3g} {unit}"
    return f"{b / 1e3:.3g} kB"


def fmt_seconds(s: float) -> str:
    for unit, size in (("years", 3.156e7), ("days", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if s >= size:
            return f"{s / size:.3g} {unit}"
    return f"{s:.3g} s"


@dataclasses.dataclass
class Estimate:
    """Predicted wall time (``parts``: (what, seconds)) and peak memory of one run."""

    label: str
    parts: list
    peak_bytes: float
    basis: list

    @property
    def seconds(self) -> float:
        return sum(s for _, s in self.parts)

    def line(self) -> str:
        parts = ", ".join(f"{what} {fmt_seconds(s)}" for what, s in self.parts)
        return f"{self.label}: {fmt_seconds(self.seconds)} ({parts}); peak memory {fmt_bytes(self.peak_bytes)}"


def _dem_s_per_particle_step(n: int) -> float:
    xs, ys = zip(*DEM_NS)
    return float(np.interp(math.log(max(n, 1)), np.log(xs), ys)) * 1e-9 * DEM_LOAD


def _threads(cfg) -> int:
    asked = cfg["mechanics"].get("threads") or cores()
    return max(1, min(cfg["system"]["samples"], cores(), asked))


def _rounds(cfg) -> int:
    """Passes of the thread pool over the samples: ceil(samples / threads)."""
    return math.ceil(cfg["system"]["samples"] / _threads(cfg))


def _split_parts(cfg, n: int) -> int:
    """Threads each DEM sample runs over (:func:`jamjax.dem.engine.split_parts`; 1: one per thread)."""
    from jamjax.dem.engine import split_parts

    return split_parts(cfg["system"]["samples"], n, min(cores(), cfg["mechanics"].get("threads") or cores()))


def _dem_rounds(cfg, n: int) -> float:
    """One-thread sample-steps a DEM step of the batch costs: :func:`_rounds`, or, for a batch smaller
    than the threads (each sample split over P threads, :func:`_split_parts`), samples /
    (``SPLIT_EFFICIENCY`` x P)."""
    parts = _split_parts(cfg, n)
    return cfg["system"]["samples"] / (SPLIT_EFFICIENCY * parts) if parts > 1 else _rounds(cfg)


def data_file_n(scene) -> int | None:
    """N of ``initial.lammps_data`` from its header (None without one, or if it cannot be read)."""
    f = scene.data_file(must_exist=False)
    if f is None:
        return None
    try:
        with open(f, errors="replace") as fh:
            for _, line in zip(range(50), fh):
                words = line.split()
                if len(words) >= 2 and words[1] == "atoms":
                    return int(words[0])
    except (OSError, ValueError):
        return None
    return None


def _n(scene) -> int:
    return data_file_n(scene) or scene.config["system"]["n"]


def _dem_dt(cfg) -> float:
    from jamjax.dem.params import time_step_limits
    from protocols.dem_run import dem_params

    p = dem_params(cfg)
    if p.dt > 0:
        return float(p.dt)
    return time_step_limits(np.array([0.5, 0.7]), p)["dt_default"]


def _dem_preparation(scene, n: int) -> tuple[str, float]:
    cfg = scene.config
    pr = cfg.get("prepare", {})
    per = _dem_s_per_particle_step(n) * n * _dem_rounds(cfg, n)
    if cfg["initial"]["lammps_data"]:
        return "start from the data file", 0.0
    if pr.get("minimize"):
        fire = FIRE_PREP_S_PER_PARTICLE * n * cfg["system"]["samples"]
        return "FIRE preparation", PREPARE_TRACE_S[n >= 256] + fire + PACKING_S_PER_PARTICLE * n * cfg["system"][
            "samples"
        ]
    packing = PACKING_S_PER_PARTICLE * n * cfg["system"]["samples"]
    return f"{cfg['system']['relax_steps']} relaxation steps", cfg["system"]["relax_steps"] * per + packing


def _fire_s_per_iteration(n: int, all_pairs: bool) -> float:
    if all_pairs:
        return FIRE_S_PER_PAIR_ITER * n * n / 2
    return max(FIRE_S_MIN_ITER, FIRE_S_PER_PARTICLE_ITER * n)


def _estimate_dem(scene, label: str) -> Estimate:
    cfg, kind = scene.config, scene.kind
    n, b = _n(scene), cfg["system"]["samples"]
    per_step = _dem_s_per_particle_step(n) * n * _dem_rounds(cfg, n)  # one DEM step of the batch
    parts = [("start-up", STARTUP_S[kind]), _dem_preparation(scene, n)]
    parts_ = _split_parts(cfg, n)
    run_on = (
        f"one after another, each split over {parts_} threads ({SPLIT_EFFICIENCY:g} x {parts_} the speed of one)"
        if parts_ > 1
        else f"on {_threads(cfg)} threads"
    )
    basis = [
        f"N = {n} x {b} samples {run_on}; numba DEM at {1 / _dem_s_per_particle_step(n):.3g} particle-steps/s "
        "per thread"
    ]
    if kind == "dem-run":
        steps = cfg["protocol"]["steps"]
        calls = math.ceil(steps / cfg["outputs"]["save_every"])
        parts.append((f"{steps} DEM steps", steps * per_step + calls * CYCLE_S))
        parts.append(("outputs", FINISH_S[0]))
        return Estimate(label, parts, BASE_BYTES[kind] + DEM_BYTES * n * b, basis)
    pc, oc = cfg["protocol"], cfg["outputs"]
    cycles = int(math.floor(pc["gamma_max"] / pc["dg"] + 1e-9))  # from strain 0 (a data file may start later)
    if kind == "finite-rate":
        dt = _dem_dt(cfg)
        spc = max(1, round(pc["dg"] / (float(pc["shear_rate"]) * dt)))
        # each cycle: its steps and the setup's force pass (about one more); the cycles of a saved
        # chunk in one kernel call of the numba engine, which keeps the neighbour list across the
        # cycles and rebuilds it at the call's end (REBUILD_STEPS); the JAX engine keeps its lists by the same rule
        calls = math.ceil(cycles / oc["save_every"])
        dyn = cycles * (spc + 1) * per_step + calls * (CYCLE_S + REBUILD_STEPS * per_step)
        parts.append((f"{cycles} cycles x {spc} DEM steps", dyn))
    else:
        relax = RELAX_STEPS[pc.get("relax", "damped")]
        steps = min(relax, pc["max_relax_steps"])
        checks = math.ceil(steps / pc["check_every"])
        parts.append(
            (f"{cycles} relaxations x ~{steps:.3g} DEM steps", cycles * (steps * per_step + checks * CHECK_S + CYCLE_S))
        )
        basis.append(
            f"~{relax:.3g} DEM steps per {pc.get('relax', 'damped')} relaxation (measured at N = 128; not known in "
            f"advance), at most protocol.max_relax_steps = {pc['max_relax_steps']}"
        )
    frames = cycles // oc["save_every"] + 2
    parts.append((f"{frames} analyses", frames * b * n * ANALYSIS_S_PER_PARTICLE))
    parts.append(("outputs" + (" and figures" if oc["plot"] else ""), FINISH_S[bool(oc["plot"])]))
    trace = TRACE_BYTES if cfg["prepare"]["minimize"] and not cfg["initial"]["lammps_data"] and n >= 256 else 0.0
    return Estimate(label, parts, BASE_BYTES[kind] + trace + FRICTIONAL_BYTES * n * b, basis)


def _search_minimisations(pr) -> float:
    approach = max(0.0, PHI_J_GUESS - pr["search_phi_start"]) / pr["search_dphi"] + 1
    return approach + 2 * max(0.0, math.log2(pr["search_dphi"] / pr["search_dphi_min"]))


def _estimate_aqs(scene, label: str) -> Estimate:
    cfg = scene.config
    sy, pr, me, pc = cfg["system"], cfg["prepare"], cfg["mechanics"], cfg["protocol"]
    n, b = _n(scene), sy["samples"]
    all_pairs = me["neighbor"] == "all-pairs" or (me["neighbor"] == "auto" and n < 256)
    fire = _fire_s_per_iteration(n, all_pairs)
    parts = [("start-up", STARTUP_S["aqs"])]
    if not cfg["initial"]["lammps_data"]:
        if pr["anneal"] and pr["anneal_steps"]:
            if all_pairs:
                per = BROWNIAN_PAIRS_S * (n / 128) ** 2 * b / 2
            else:
                per = BROWNIAN_CELLS_S * max(1.0, n * b / 512)
            parts.append((f"{pr['anneal_steps']} annealing steps", pr["anneal_steps"] * per))
        m = _search_minimisations(pr)
        parts.append((f"~{m:.0f} search minimisations", m * SEARCH_ITERATIONS * fire * _rounds(cfg)))
    steps = int(math.floor(pc["gamma_max"] / pc["dg"] + 1e-9))
    parts.append((f"{steps} strain steps", steps * FIRE_ITERATIONS_PER_STEP * fire * _rounds(cfg)))
    parts.append(("outputs and figures" if cfg["outputs"]["plot"] else "outputs", FINISH_S[0]))
    basis = [
        f"N = {n} x {b} samples on {_threads(cfg)} threads; ~{FIRE_ITERATIONS_PER_STEP:.3g} FIRE iterations per strain "
        f"step and ~{SEARCH_ITERATIONS:.3g} per search minimisation (typical values, not known in advance)",
    ]
    if pc["stop_after_jammed"] > 0:
        basis.append(f"runs to gamma_max = {pc['gamma_max']:g}; the stop rule (stop_after_jammed) may end it earlier")
    peak = BASE_BYTES["aqs"] + AQS_BYTES * n * b + (ALL_PAIRS_BYTES * n * n * b if all_pairs else 0.0)
    return Estimate(label, parts, peak, basis)


def estimate(scene, label: str | None = None) -> Estimate:
    """The cost of one run of ``scene`` (a single rate for finite-rate)."""
    label = label or f"{scene.kind} {scene.config['scene']['name']}"
    if scene.kind == "aqs":
        return _estimate_aqs(scene, label)
    return _estimate_dem(scene, label)


def estimates(scene) -> list[Estimate]:
    """One estimate per run the scene makes: one per shear rate of a rate list, else one."""
    from protocols.framework import registry

    if scene.kind not in STARTUP_S:  # a protocol without a cost model (tests' fake protocols)
        return []
    module = registry.module(scene.kind)
    split = module.rate_scenes(scene) if hasattr(module, "rate_scenes") else None
    if not split:
        return [estimate(scene)]
    out = [estimate(sc, f"rate {rate:g} ({sc.config['system']['samples']} samples)") for rate, sc in split]
    for e in out[1:]:  # one process runs the rates one after the other: one start-up, one trace
        e.parts = [
            p if p[0] != "FIRE preparation" else (p[0], p[1] - PREPARE_TRACE_S[_n(scene) >= 256]) for p in e.parts
        ]
        e.parts = [p for p in e.parts if p[0] != "start-up"]
    if scene.config["outputs"]["plot"]:
        out[-1].parts.append(("analysis of the series", SERIES_ANALYSIS_S))
    return out


def check_memory(scene, force: bool = False) -> Estimate | None:
    """Refuse (InputError) a scene whose estimated peak memory exceeds the memory available,
    unless ``force``; the runs of a rate list run one after the other (their largest counts)."""
    ests = estimates(scene)
    if not ests:
        return None
    est = max(ests, key=lambda e: e.peak_bytes)
    avail, source = available_bytes()
    if est.peak_bytes > avail and not force:
        n, b = _n(scene), scene.config["system"]["samples"]
        raise InputError(
            f"system.n = {n} x system.samples = {b}: estimated peak memory {fmt_bytes(est.peak_bytes)}, "
            f"{fmt_bytes(avail)} available ({source}); lower system.n or system.samples, or add --force to run anyway"
        )
    return est


def dry_run(scene, log=print) -> list[Estimate]:
    """Print the resolved scene and the cost of each run; prepares, compiles and writes nothing."""
    log(scene.to_toml())
    ests = estimates(scene)
    if not ests:
        log(f"estimated cost: no cost model for protocol {scene.kind!r}")
        return ests
    avail, source = available_bytes()
    for e in ests:
        log(f"estimated cost: {e.line()}")
        for line in e.basis:
            log(f"  basis: {line}")
    if len(ests) > 1:
        peak = max(e.peak_bytes for e in ests)
        log(
            f"estimated cost: total {fmt_seconds(sum(e.seconds for e in ests))} for {len(ests)} runs one after the "
            f"other; peak memory {fmt_bytes(peak)}"
        )
    peak = max(e.peak_bytes for e in ests)
    fits = "fits in" if peak <= avail else "does NOT fit in"
    log(f"memory: {fmt_bytes(peak)} {fits} the {fmt_bytes(avail)} available ({source})")
    return ests
