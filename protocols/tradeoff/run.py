"""One bench run in a child interpreter (:func:`run_one`), the shared AQS start, and a knob's
reference and runs (:func:`run_knob`)."""

from __future__ import annotations

import json
import math
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np

from protocols.tradeoff.compare import compare
from protocols.tradeoff.knobs import AQS_PREPARE, BENCH, KNOBS, overrides_for


# -- one run, in a child interpreter -------------------------------------------------------------
def _child(scene: str, out: str, overrides: list[str]) -> None:
    import resource

    import jamjax  # noqa: F401
    from protocols.framework import registry, runner
    from protocols.framework import scene as scene_mod

    sc = scene_mod.load(scene, overrides)
    proto = registry.protocol(sc.kind)(sc, log=lambda *a: None)
    t0 = time.perf_counter()
    summary = runner.run(proto, pathlib.Path(out), overwrite=True, progress=False)
    wall = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    res = dict(
        wall_s=wall,
        peak_rss_mb=rss,
        failed=summary.get("failed_samples") or [],
        first_jamming_strain=summary.get("first_jamming_strain"),
        dt=summary.get("dt"),
        timing=summary.get("timing"),
        engine=summary.get("engine"),
    )
    (pathlib.Path(out) / "bench.json").write_text(json.dumps(res))


def run_one(scene: str, overrides: list[str], work: pathlib.Path, cache: dict) -> dict:
    from protocols.framework import scene as scene_mod

    key = json.dumps(scene_mod.load(scene, overrides).config, sort_keys=True, default=str)  # the resolved scene
    if key in cache:
        return cache[key]
    out = work / f"run{len(cache)}"
    t0 = time.perf_counter()
    env = dict(os.environ)
    root = str(pathlib.Path(__file__).resolve().parents[2])  # the folder holding protocols/
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    p = subprocess.run(
        [sys.executable, "-m", "protocols.tradeoff", "_child", scene, str(out), json.dumps(overrides)],
        env=env,
        capture_output=True,
        text=True,
    )
    if p.returncode != 0:
        res = dict(error=(p.stderr.strip().splitlines() or ["?"])[-1])
    else:
        from protocols.framework.outputs import read_steps

        res = json.loads((out / "bench.json").read_text())
        res["steps"] = {k: v.tolist() for k, v in read_steps(out / "steps.csv").items()}
        res["work"] = work_of(res)
    res["total_s"] = time.perf_counter() - t0  # with the interpreter's start-up
    cache[key] = res
    return res


def work_of(res: dict) -> float | None:
    """The load-independent cost of a run: FIRE/L-BFGS iterations (AQS), DEM steps of the
    relaxations (quasi-static, every cycle saved in the bench) or DEM steps (finite rate)."""
    st = res["steps"]
    if "iterations" in st:
        return float(np.sum(st["iterations"]))
    if "relax_steps" in st:
        return float(np.sum(st["relax_steps"]))
    if "time" in st and res.get("dt"):
        n_samples = len(np.unique(st["sample"]))
        return float(np.max(st["time"]) / res["dt"] * n_samples)
    return None


def relaxed_share(steps: dict) -> dict:
    """Quasi-static: the share of the relaxations (every cycle saved) that a criterion ended
    (force or kinetic energy) rather than the step cap; {} for other protocols."""
    if "relax_criterion" not in steps:
        return {}
    c = np.asarray(steps["relax_criterion"])[np.asarray(steps["step"]) > 0]
    return {"relaxed_share": float(np.mean((c == 1) | (c == 2))) if c.size else math.nan}


# -- a knob ----------------------------------------------------------------------------------------
def aqs_start(work: pathlib.Path, scene: str, cache: dict, extra=()) -> str:
    """The prepared AQS start shared by every run (a LAMMPS data file in ``work``); ``extra``:
    bench overrides of the knob (another N gets its own start)."""
    tag = "".join(c if c.isalnum() else "_" for c in "_".join(o for o in extra if o.startswith("system.")))
    path = work / (f"aqs_start{('_' + tag) if tag else ''}.data")
    if not path.exists():
        res = run_one(scene, BENCH["aqs"] + list(extra) + AQS_PREPARE, work, cache)
        if "error" in res:
            from jamjax.errors import InputError

            raise InputError(f"preparing the AQS bench start failed: {res['error']}")
        src = work / f"run{len(cache) - 1}" / "final_sample0.data"
        path.write_bytes(src.read_bytes())
    return str(path)


def run_knob(
    scene: str,
    knob: str,
    values: list[str] | None = None,
    work: pathlib.Path | None = None,
    cache: dict | None = None,
    log=print,
) -> dict:
    """Reference and one run per value of ``knob`` on the bench-sized ``scene``: a dict with ``rows``."""
    from jamjax.errors import InputError
    from protocols.framework import scene as scene_mod

    if knob not in KNOBS:
        raise InputError(f"--knob {knob!r}: one of {', '.join(KNOBS)}")
    kb = KNOBS[knob]
    kind = scene_mod.load(scene).kind
    if kind != kb.kind:
        raise InputError(f"--knob {knob} applies to {kb.kind} scenes; {scene!r} is {kind}")
    work = pathlib.Path(work or tempfile.mkdtemp(prefix="jamjax-bench-")).resolve()  # --work may be relative
    work.mkdir(parents=True, exist_ok=True)
    cache = {} if cache is None else cache
    base = list(BENCH[kind]) + list(kb.bench)
    if kind == "aqs":
        base.append(f'initial.lammps_data="{aqs_start(work, scene, cache, kb.bench)}"')
    values = list(values or kb.values)
    ref = run_one(scene, base + overrides_for(knob, kb.reference), work, cache)
    if "error" in ref:
        raise InputError(f"the reference run ({knob} = {kb.reference}) failed: {ref['error']}")
    rows = []
    for v in [kb.reference] + values:
        ov = overrides_for(knob, v)
        res = run_one(scene, base + ov, work, cache)
        row = dict(
            value=v,
            overrides=ov,
            wall_s=res.get("wall_s"),
            peak_rss_mb=res.get("peak_rss_mb"),
            work=res.get("work"),
            error=res.get("error"),
            failed=res.get("failed"),
            engine=res.get("engine"),
        )
        if "steps" in res:
            n_rows = len(res["steps"]["sample"])
            row["samples"] = int(len(np.unique(res["steps"]["sample"])))
            row["sample_steps_per_s"] = n_rows / res["wall_s"]
            if res.get("work"):
                row["work_per_s"] = res["work"] / res["wall_s"]
                if (res.get("timing") or {}).get("dynamics_s"):
                    row["work_per_dynamics_s"] = res["work"] / res["timing"]["dynamics_s"]
            if res.get("dt"):
                row["dt"] = res["dt"]
            row.update(relaxed_share(res["steps"]))
            row.update(compare(res, ref, kind, common=kb.common))
            if res.get("timing"):
                row["analysis_s"] = res["timing"].get("analysis_s")
                row["dynamics_s"] = res["timing"].get("dynamics_s")
        rows.append(row)
        log(
            f"{knob} = {v:>14s}: "
            + (
                f"error: {row['error']}"
                if row.get("error")
                else f"{row['wall_s']:7.2f} s ({res.get('total_s', float('nan')):5.1f} s with start-up), "
                + ", ".join(f"{k[4:]} {row[k]:.2g}" for k in row if k.startswith("err_"))
            )
        )
    return dict(
        scene=scene,
        knob=knob,
        kind=kind,
        doc=kb.doc,
        label=kb.label,
        reference=kb.reference,
        bench_overrides=base,
        rows=rows,
    )
