"""Whether a run folder can be read by ``jamjax analyze`` and ``jamjax rigidity``, checked before
either reads or writes anything (docs/bad-input.md). NumPy and h5py only: no JAX import.

Each check returns ``None`` or the one line that says what is wrong and what to do: a folder that
is empty, being written (its ``.jamjax.lock`` held by a running run), partial (a run or rate series
that has not finished: no ``summary.json`` / no ``index.json``), truncated (a ``steps.csv`` or
``trajectory.h5`` that does not read) or foreign (not written by ``jamjax run``); an analysis
option out of range; a ``--sample`` or ``--frame`` outside the trajectory (negative included).
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import pathlib

LOCK = ".jamjax.lock"  # protocols.framework.folder.LOCK (not imported: that module imports jamjax)
SERIES = "series.json"  # protocols.framework.series.SERIES
RUN_MARKS = ("steps.csv", "trajectory.h5", "summary.json", "checkpoint.npz", "index.json", SERIES)


def held_lock(d: pathlib.Path) -> str | None:
    """Who holds ``d/.jamjax.lock`` (a run writing the folder), or None when no run holds it."""
    p = pathlib.Path(d) / LOCK
    try:
        fd = os.open(p, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return os.read(fd, 100).decode(errors="replace").strip() or "another process"
    finally:
        os.close(fd)
    return None


def _h5_problem(path: pathlib.Path, format_needed: bool = True) -> str | None:
    import h5py

    try:
        with h5py.File(path, "r", locking=False) as h:
            fmt = h.attrs.get("format")
            if format_needed and fmt not in ("jamjax-trajectory-1", b"jamjax-trajectory-1"):
                return f"{path}: not a jamjax trajectory (no format attribute 'jamjax-trajectory-1')"
    except OSError as e:
        return f"{path} is truncated or damaged ({str(e).splitlines()[0][:120]}); rerun or resume the run"
    return None


def run_problem(d, what: str = "analyse") -> str | None:
    """The problem of run folder (or rate-series folder) ``d`` for ``what``, or None."""
    d = pathlib.Path(d)
    if not d.is_dir():
        return f"{d}: no such directory" if not d.exists() else f"{d} is a file; give a run folder"
    who = held_lock(d)
    if who:
        return f"{d} is being written by a jamjax run ({who}); {what} it when the run has ended"
    names = {p.name for p in d.iterdir()} - {LOCK}
    if not names:
        return (
            f"{d} is empty (no steps.csv nor index.json): not a run folder; write one with `jamjax run SCENE --out {d}`"
        )
    if SERIES in names and "index.json" not in names:
        return (
            f"{d} is a rate series that has not finished (series.json, no index.json); continue it with "
            f"`jamjax run SCENE --out {d} --resume`, then {what} it"
        )
    if "index.json" in names:
        try:
            runs = json.loads((d / "index.json").read_text())["runs"]
            subs = [d / r["dir"] for r in runs]
        except (ValueError, KeyError, TypeError) as e:
            return f"{d / 'index.json'}: not a rate-series index ({type(e).__name__}: {e})"
        for sub in subs:
            p = run_problem(sub, what)
            if p:
                return p
        return None
    if not names & set(RUN_MARKS):
        return f"{d} holds no run (no steps.csv, summary.json or index.json): not a folder written by `jamjax run`"
    if "summary.json" not in names:
        return (
            f"{d}: the run has not finished (no summary.json); continue it with `jamjax run SCENE --out {d} "
            f"--resume`, then {what} it"
        )
    if "steps.csv" not in names:
        return f"{d}: no steps.csv; the run folder is incomplete (rerun it with --overwrite)"
    try:
        text = (d / "steps.csv").read_text()
    except (OSError, UnicodeDecodeError) as e:
        return f"{d / 'steps.csv'}: unreadable ({e})"
    lines = text.splitlines()
    width = len(lines[0].split(",")) if lines else 0
    if not text.endswith("\n") or any(len(x.split(",")) != width for x in lines[1:]):
        return f"{d / 'steps.csv'} is truncated or not a steps table (a cut last line, or rows of another width than its header)"
    if "checkpoint.npz" in names:
        from protocols.framework.outputs import load_checkpoint

        try:
            rows = int(load_checkpoint(d / "checkpoint.npz")[0]["rows"])
        except Exception as e:  # a damaged checkpoint: the run cannot be vouched for
            return f"{d / 'checkpoint.npz'} is damaged ({type(e).__name__}); rerun the run with --overwrite"
        if len(lines) - 1 < rows:
            return f"{d / 'steps.csv'} is truncated: {len(lines) - 1} rows, the run's checkpoint counts {rows}"
    if "trajectory.h5" in names:  # analyze reads its cluster labels only
        return _h5_problem(d / "trajectory.h5", format_needed=what != "analyse")
    return None


def analyze_problem(args) -> str | None:
    """The problem of ``jamjax analyze`` arguments (the folder and the options), or None."""
    if args.s_min < 1:
        return f"--s-min {args.s_min}: give the smallest cluster size of the power-law fit, at least 1"
    if args.n_boot < 0:
        return f"--n-boot {args.n_boot}: give a number of bootstrap resamplings >= 0"
    hw = args.half_width
    if hw is not None and not (math.isfinite(hw) and hw > 0):
        return f"--half-width {hw!r}: give a positive window half-width (in units of x)"
    rates = getattr(args, "w_fit_rates", None)
    if rates is not None and rates.strip() != "all":
        try:
            vals = [float(v) for v in rates.split(",") if v.strip()]
        except ValueError:
            return f"--w-fit-rates {rates!r}: give comma-separated shear rates, or 'all'"
        if not vals or any(not (math.isfinite(v) and v > 0) for v in vals):
            return f"--w-fit-rates {rates!r}: give positive shear rates, or 'all'"
    return run_problem(args.dir, "analyse")


def trajectory_problem(path, sample: int, frame: int) -> str | None:
    """The problem of reading ``--sample``/``--frame`` of a jamjax ``trajectory.h5``, or None."""
    path = pathlib.Path(path)
    who = held_lock(path.parent)
    if who:
        return f"{path.parent} is being written by a jamjax run ({who}); read its frames when the run has ended"
    p = _h5_problem(path)
    if p:
        return p
    import h5py

    with h5py.File(path, "r", locking=False) as h:
        if "positions" not in h:
            return f"{path}: dataset 'positions' is missing; not a complete jamjax trajectory"
        s_n, f_n = h["positions"].shape[:2]
    if not 0 <= sample < s_n:
        return f"--sample {sample} out of range: {path} has samples 0 to {s_n - 1}"
    if not -f_n <= frame < f_n:
        return f"--frame {frame} out of range: {path} has frames 0 to {f_n - 1} (or -1 to -{f_n} from the end)"
    return None
