"""The ensemble's driver gathers the task results (:mod:`protocols.ensemble.tasks`) into the usual run folder:
``steps.csv`` (the rows in the order of a single-process run: every step, then every sample),
``trajectory.h5`` (samples stacked on the S axis, contacts per sample and frame), ``summary.json``,
``final_sample<s>.data``; for a list of rates one such folder per rate in ``rate_<rate>/`` and
``index.json`` with ``summary.json`` above them, as :func:`protocols.framework.runner.run_series` writes.
Every file is written to a temporary name and renamed; a result is read only after its checksum
passed (:func:`protocols.ensemble.tasks.read_result`).
"""

from __future__ import annotations

import os
import pathlib
import time

import numpy as np

from protocols.ensemble import tasks as tk
from protocols.framework.outputs import TrajectoryFile, versions, write_summary


def _write_text(path: pathlib.Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _load(root, tasks_of_sample) -> list[tuple[dict, dict]]:
    return [tk.read_result(tk.result_path(root, t)) for t in sorted(tasks_of_sample, key=lambda t: t.first)]


def _frames(results) -> dict:
    """One sample's frames over its segments: {field: (F, ...)}, ``contacts``: [F dicts]."""
    out, contacts = {}, []
    for _, a in results:
        for k, v in a.items():
            if k.startswith("frame_"):
                out.setdefault(k[len("frame_") :], []).append(v)
        for j in range(len(a["saved_steps"])):
            contacts.append({c: a[f"c{j}_{c}"] for c in tk.CONTACT_FIELDS})
    frames = {k: np.concatenate(v) for k, v in out.items()}
    frames["saved_steps"] = np.concatenate([a["saved_steps"] for _, a in results])
    frames["contacts"] = contacts
    return frames


def gather_rate(scene, root, tasks, dest: pathlib.Path, scheduler: str) -> dict:
    """Write one rate's run folder ``dest`` from the results of ``tasks`` (every sample and
    segment of the rate); returns its summary."""
    dest.mkdir(parents=True, exist_ok=True)
    samples = sorted({t.sample for t in tasks})
    per = {s: _load(root, [t for t in tasks if t.sample == s]) for s in samples}
    header = str(per[samples[0]][0][1]["header"])
    rows = {s: [str(r) for _, a in per[s] for r in a["rows"]] for s in samples}
    n_rows = {len(v) for v in rows.values()}
    if len(n_rows) != 1:
        raise ValueError(f"{dest}: the samples have different numbers of rows {sorted(n_rows)}")
    lines = [rows[s][u] for u in range(n_rows.pop()) for s in samples]
    _write_text(dest / "steps.csv", "\n".join([header, *lines]) + "\n")

    frames = {s: _frames(per[s]) for s in samples}
    first = frames[samples[0]]
    for s in samples:
        if not np.array_equal(frames[s]["saved_steps"], first["saved_steps"]):
            raise ValueError(f"{dest}: sample {s} saved other frames than sample {samples[0]}")
    extra = {
        k: (v.shape[1:], v.dtype.str)
        for k, v in first.items()
        if k not in (*tk.FRAME_FIELDS, "saved_steps", "contacts")
    }
    radii = per[samples[0]][0][1]["radii"]
    sides = np.array([float(per[s][0][1]["side"]) for s in samples])
    tmp = dest / ".trajectory.h5.tmp"
    traj = TrajectoryFile(tmp, radii, sides, scene.to_toml(), extra=extra)
    for f, step in enumerate(first["saved_steps"]):
        fields = {k: np.stack([frames[s][k][f] for s in samples]) for k in (*tk.FRAME_FIELDS, *extra)}
        traj.append(int(step), contacts=[frames[s]["contacts"][f] for s in samples], **fields)
    os.replace(tmp, dest / "trajectory.h5")

    finals = {s: per[s][-1][0]["summary"] for s in samples}
    for s in samples:
        _write_text(dest / f"final_sample{s}.data", str(per[s][-1][1]["final_data"]))
    one = finals[samples[0]]
    metas = [m for s in samples for m, _ in per[s]]
    summary = dict(protocol=one["protocol"], scene=one["scene"], last_step=one["last_step"])
    for k in (
        "n",
        "dt",
        "engine",
        "mu",
        "cycles",
        "rattler_rule",
        "shear_rate",
        "nominal_shear_rate",
        "steps_per_cycle",
    ):
        if k in one:
            summary[k] = one[k]
    if "relax" in one:  # quasi-static: the relaxation and its counts per criterion, over every sample
        summary["relax"] = one["relax"]
        summary["relaxations"] = {c: sum(finals[s]["relaxations"][c] for s in samples) for c in one["relaxations"]}
    summary["samples"] = len(samples)
    for k in ("final_strain", "status"):
        summary[k] = [v for s in samples for v in finals[s].get(k, [])]
    summary["problems"] = [p.replace("sample 0:", f"sample {s}:", 1) for s in samples for p in finals[s]["problems"]]
    summary["failed_samples"] = [s for s in samples if finals[s]["failed_samples"]]
    summary["final_data"] = [str(dest / f"final_sample{s}.data") for s in samples]
    summary["ensemble"] = dict(
        scheduler=scheduler,
        tasks=len(metas),
        task_seconds=sum(m["end"] - m["start"] for m in metas),
        retries=sum(max(0, m["attempts"] - 1) for m in metas),
        rule="sample s is the one-sample run of seed + s (docs/scaling.md)",
    )
    summary["versions"] = versions()
    write_summary(dest / "summary.json", summary)
    if scene.config["outputs"]["plot"]:
        from protocols.analysis import analyze

        try:
            res = analyze.analyze(dest, n_boot=50)
            summary.update(analysis=str(dest / "analysis.json"), figures=res.get("figures", []))
        except Exception as e:  # the data are written; a failed fit must not fail them
            summary["analysis_error"] = f"{type(e).__name__}: {e}"
        write_summary(dest / "summary.json", summary)
    return summary


def gather(plan: list, root, out_dir: pathlib.Path, series: bool, scheduler: str, t_start: float) -> dict:
    """All rates of ``plan`` ([(rate_index, rate, scene, tasks)]) into ``out_dir``."""
    if not series:
        (_, _, scene, tasks) = plan[0]
        summary = gather_rate(scene, root, tasks, out_dir, scheduler)
        summary["wall_seconds_this_session"] = time.time() - t_start
        write_summary(out_dir / "summary.json", summary)
        return summary
    runs, summaries = [], []
    for _, rate, scene, tasks in plan:
        sub = f"rate_{rate:g}"
        s = gather_rate(scene, root, tasks, out_dir / sub, scheduler)
        summaries.append(s)
        runs.append(dict(shear_rate=rate, effective_rate=s.get("shear_rate", rate), dir=sub))
    index = dict(protocol=plan[0][2].kind, runs=runs)
    write_summary(out_dir / "index.json", index)
    summary = dict(
        protocol=index["protocol"],
        runs=runs,
        failed_samples=[f"{r['dir']}: sample {b}" for r, s in zip(runs, summaries) for b in s["failed_samples"]],
        problems=[f"{r['dir']}: {p}" for r, s in zip(runs, summaries) for p in s["problems"]],
        wall_seconds_this_session=time.time() - t_start,
    )
    if plan[0][2].config["outputs"].get("plot", False):
        from protocols.analysis import analyze

        try:
            summary["figures"] = analyze.analyze(out_dir, n_boot=50).get("figures", [])
        except Exception as e:
            summary["analysis_error"] = f"{type(e).__name__}: {e}"
    write_summary(out_dir / "summary.json", summary)
    return summary
