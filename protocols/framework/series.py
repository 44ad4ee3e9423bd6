"""A rate series: one run per shear rate under ``out_dir/rate_<rate>/``, run as one run.

- The folder is checked whole before the first rate starts and locked as a whole
  (``out_dir/.jamjax.lock``, besides each rate's own lock); ``series.json`` records the rates
  when the series starts, ``index.json`` (the input of ``jamjax analyze``) when it ends.
- A series is never written into a single run's folder (``steps.csv`` ... at the top), nor a
  single run into a series folder (:func:`is_series`; :func:`protocols.framework.runner.run` refuses it).
- Without ``--resume`` or ``--overwrite`` a folder that holds anything is refused; ``--overwrite``
  clears the old series whole (every ``rate_*/``, ``index.json``, ``summary.json``,
  ``analysis.json``, the figures) once every rate has passed the checks.
- ``--resume``: refused when the folder holds no series ("nothing to resume") or when the rate list
  differs from the recorded one (naming both); every started rate's checkpoint is checked against
  its scene before anything runs; a finished rate (``summary.json`` and its checkpoint at the same
  ``gamma_max``) is kept as it is, never rewritten; the others continue or start.
"""

from __future__ import annotations

import json
import math
import pathlib
import shutil

from jamjax.errors import InputError
from protocols.framework import cost
from protocols.framework.folder import LOCK, created_folder, run_lock
from protocols.framework.outputs import write_summary

RATE_RTOL = 1e-6  # two rates closer than this (relative) are the same rate (as analyze_series.RATE_RTOL)


def rate_dir(rate: float) -> str:
    """The folder of one rate of a series (``rate_<rate:g>``)."""
    return f"rate_{rate:g}"


SERIES = "series.json"
TOP_FILES = ("steps.csv", "trajectory.h5", "summary.json", "checkpoint.npz")  # a single run (runner.RUN_FILES)


def is_series(d: pathlib.Path) -> bool:
    """Whether ``d`` holds a rate series (``series.json``, ``index.json`` or a ``rate_*/`` run)."""
    d = pathlib.Path(d)
    return (
        (d / SERIES).exists()
        or (d / "index.json").exists()
        or any(p.is_dir() and any((p / f).exists() for f in TOP_FILES) for p in d.glob("rate_*"))
    )


def recorded_rates(d: pathlib.Path) -> list[float] | None:
    """The rate list a series folder records (series.json, else index.json), or None."""
    for name, get in ((SERIES, lambda v: v["rates"]), ("index.json", lambda v: [r["shear_rate"] for r in v["runs"]])):
        if (d / name).exists():
            try:
                return [float(r) for r in get(json.loads((d / name).read_text()))]
            except (ValueError, KeyError, TypeError) as e:
                raise InputError(
                    f"{d / name}: damaged ({type(e).__name__}: {e}); start again with --overwrite"
                ) from None
    return None


def _same(a, b) -> bool:
    return len(a) == len(b) and all(math.isclose(x, y, rel_tol=RATE_RTOL) for x, y in zip(a, b))


def _finished(sub: pathlib.Path, cfg: dict) -> bool:
    """A rate whose run ended (summary.json) with the scene as it is now (not extended, e.g. to a
    larger gamma_max: that one continues)."""
    from protocols.framework.runner import Protocol, _config_diff, read_checkpoint

    if not (sub / "summary.json").exists() or not (sub / "checkpoint.npz").exists():
        return False
    return not _config_diff(read_checkpoint(sub / "checkpoint.npz")[0]["config"], cfg, Protocol.extendable)


def check_folder(out_dir: pathlib.Path, protocols, resume: bool, overwrite: bool) -> None:
    """Every refusal of a series folder, before anything is written (see the module docstring)."""
    from protocols.framework.runner import _config_diff, read_checkpoint

    rates = [r for r, _ in protocols]
    if not out_dir.exists():
        if resume:
            raise InputError(f"--resume: {out_dir} does not exist: there is nothing to resume; run without --resume")
        return
    single = [f for f in TOP_FILES if (out_dir / f).exists()]
    if any(f != "summary.json" for f in single) or (single and not is_series(out_dir)):
        raise InputError(
            f"{out_dir} holds a single run ({', '.join(single)}); a rate series is never written into a single "
            "run's folder: choose another --out"
        )
    content = [p.name for p in out_dir.iterdir() if p.name != LOCK]
    if resume:
        old = recorded_rates(out_dir)
        started = [rate_dir(r) for r in rates if (out_dir / rate_dir(r) / "checkpoint.npz").exists()]
        if old is None and not started:
            raise InputError(
                f"--resume: {out_dir} holds no rate series (no {SERIES}, index.json or rate_*/checkpoint.npz): "
                "there is nothing to resume; run without --resume"
            )
        if old is not None and not _same(old, rates):
            raise InputError(
                f"--resume: {out_dir} is a series of the rates {old!r}; the scene now gives {rates!r}. Resume with "
                "the same protocol.shear_rate list, or start again with --overwrite (or another --out)"
            )
        for rate, p in protocols:
            ck = out_dir / rate_dir(rate) / "checkpoint.npz"
            if ck.exists():
                meta = read_checkpoint(ck)[0]
                diff = _config_diff(meta["config"], p.cfg, p.extendable)
                if diff:
                    raise InputError(
                        f"{ck}: written by a different scene: {'; '.join(diff)}. Resume with the scene (and --set "
                        "values) of the series, or start again with --overwrite"
                    )
    elif content and not overwrite:
        raise InputError(
            f"{out_dir} already holds a rate series ({', '.join(sorted(content)[:4])}); use --resume to continue "
            "it, --overwrite to replace it, or another --out"
        )


def _clear(out_dir: pathlib.Path) -> None:
    for p in out_dir.iterdir():
        if p.name == LOCK:
            continue
        if p.is_dir() and p.name.startswith("rate_"):
            shutil.rmtree(p)
        elif p.is_file() and (p.suffix in (".json", ".png", ".log") or p.name in TOP_FILES):
            p.unlink()


def run_series(
    scenes, out_dir, protocol_cls, *, resume=False, overwrite=False, progress=True, log=print, force=False
) -> dict:
    """One complete run per ``(rate, scene)`` into ``out_dir/rate_<rate>/``, and ``out_dir/index.json``
    listing them (the input of ``jamjax analyze out_dir``). Returns the combined summary. Every rate's
    scene, memory and the folder are checked before the first starts; a refused series leaves no folder."""
    from protocols.framework.folder import check_folder as check_out
    from protocols.framework.runner import run

    out_dir = pathlib.Path(out_dir)
    protocols = [(rate, protocol_cls(sc, log)) for rate, sc in scenes]
    for _, p in protocols:
        cost.check_memory(p.scene, force)
    check_out(out_dir)
    runs, failed, summaries = [], [], []
    with created_folder(out_dir), run_lock(out_dir):
        check_folder(out_dir, protocols, resume, overwrite)
        if overwrite and not resume:
            _clear(out_dir)
        rates = [r for r, _ in protocols]
        if not (out_dir / SERIES).exists() or not resume:
            write_summary(
                out_dir / SERIES, dict(protocol=scenes[0][1].kind, rates=rates, dirs=list(map(rate_dir, rates)))
            )
        kept = 0
        try:
            for rate, p in protocols:
                sub = rate_dir(rate)
                if resume and _finished(out_dir / sub, p.cfg):
                    log(f"shear rate {rate:g}: finished in {out_dir / sub}; kept as it is")
                    s = json.loads((out_dir / sub / "summary.json").read_text())
                    kept += 1
                else:
                    log(f"shear rate {rate:g} -> {out_dir / sub}")
                    # a series killed part-way: the rates it had not started yet start now
                    again = resume and (out_dir / sub / "checkpoint.npz").exists()
                    s = run(
                        p, out_dir / sub, resume=again, overwrite=resume and not again, progress=progress, force=force
                    )
                summaries.append(s)
                runs.append(dict(shear_rate=rate, effective_rate=s.get("shear_rate", rate), dir=sub))
                failed += [f"{sub}: sample {b}" for b in s.get("failed_samples", [])]
        except BaseException:  # refused before any rate wrote anything: leave no series behind
            if not resume and not any((out_dir / rate_dir(r)).exists() for r in rates):
                (out_dir / SERIES).unlink(missing_ok=True)
            raise
        if kept == len(protocols) and (out_dir / "summary.json").exists() and (out_dir / "index.json").exists():
            return json.loads((out_dir / "summary.json").read_text())  # a finished series: nothing rewritten
        index = dict(protocol=scenes[0][1].kind, runs=runs)
        write_summary(out_dir / "index.json", index)
        summary = dict(
            protocol=index["protocol"],
            runs=runs,
            failed_samples=failed,
            problems=[f"{r['dir']}: {p}" for r, s in zip(runs, summaries) for p in s.get("problems", [])],
        )
        if scenes[0][1].config["outputs"].get("plot", False):
            from protocols.analysis import analyze

            try:
                res = analyze.analyze(out_dir, n_boot=50)
                summary["figures"] = res.get("figures", [])
            except Exception as e:  # the runs are written; a failed fit must not fail them
                summary["analysis_error"] = f"{type(e).__name__}: {e}"
        write_summary(out_dir / "summary.json", summary)
    return summary
