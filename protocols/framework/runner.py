"""One run loop for every protocol: cadence, checkpoints, resume and its checks, the summary.

A protocol (:class:`Protocol`) holds the physics of a run and nothing else: ``start`` prepares
step 0, ``advance`` does one unit of work, ``rows``/``frame`` say what to write, ``checkpoint``/
``restore`` give and take back the complete state. :func:`run` owns the rest:

- the run folder (:mod:`protocols.framework.folder`): checked before it is created, a lock (a second run into
  the same ``--out`` is refused while one is running; removed when the run ends), a finished or
  started run is never overwritten without ``overwrite=True`` (which clears it once the preparation
  has succeeded); a run refused before its first step leaves no folder, lock or log behind;
- the peak memory of the cost model (:mod:`protocols.framework.cost`) checked against the memory available
  before anything is allocated (``force=True`` runs anyway);
- ``steps.csv`` (``protocol.rows()`` after every unit), ``trajectory.h5`` (every
  ``outputs.save_every`` steps and the last), ``checkpoint.npz`` (right after the preparation,
  every ``outputs.checkpoint_every`` steps and at the last; atomic), ``summary.json``, ``run.log``;
- ``resume=True``: continues from the checkpoint with bit-for-bit the same rows and frames; it
  refuses a checkpoint written by a different scene and names the keys that differ (only the
  protocol's ``extendable`` keys, such as the end of the run, may change), and a ``steps.csv`` or
  ``trajectory.h5`` that lacks the rows or frames the checkpoint counts, before it cuts anything;
- Ctrl-C (SIGINT) stops at the next unit boundary, writes a checkpoint and raises
  ``KeyboardInterrupt`` (the CLI exits 130 and says how to resume); a protocol whose units run
  long polls ``protocol.stop_requested()`` to cut them short;
- per-sample problems (``protocol.problems()``) end up as one line each in the log and in
  ``summary.json`` (``problems``, ``failed_samples``).
"""

from __future__ import annotations

import json
import pathlib
import signal
import threading
import time
import zipfile

from jamjax.errors import InputError, JamjaxError
from protocols.framework import cost
from protocols.framework.folder import RunLog, created_folder, run_lock
from protocols.framework.outputs import (
    StepsTable,
    TrajectoryFile,
    check_resumable,
    load_checkpoint,
    save_checkpoint,
    versions,
    write_summary,
)
from protocols.framework.schema import RETIRED_KEYS

RUN_FILES = ("steps.csv", "trajectory.h5", "summary.json", "checkpoint.npz")  # a run has started here
CHECKPOINT_FORMAT = "jamjax-checkpoint-2"


class Protocol:
    """What the runner needs from a protocol (subclass it; about a hundred lines of physics).

    Attributes set by the subclass: ``kind``; ``columns`` (steps.csv header); ``step`` (the
    protocol's own counter: strain steps, time steps or shear cycles; cadence keys count it);
    ``extendable`` (scene keys a resume may change, e.g. ``"protocol.gamma_max"``).
    """

    kind = ""
    columns: list[str] = []
    extendable: frozenset[str] = frozenset({"scene.description", "outputs.plot"})

    def __init__(self, scene, log=print):
        self.scene = scene
        self.cfg = scene.config
        self.log = log
        self.step = 0
        # polled by long units of work (the runner sets it: True once Ctrl-C asked for a stop)
        self.stop_requested = lambda: False

    # -- lifecycle -----------------------------------------------------------------------------
    def start(self, out_dir: pathlib.Path) -> None:
        """Prepare the state of step 0 (the first rows and frame are written from it)."""
        raise NotImplementedError

    def advance(self) -> None:
        """One unit of work (one strain step, one chunk of time steps, one shear cycle)."""
        raise NotImplementedError

    @property
    def done(self) -> bool:
        raise NotImplementedError

    @property
    def total(self) -> int | None:
        """The last value of ``step`` if known in advance (progress bar), else None."""
        return None

    # -- outputs -------------------------------------------------------------------------------
    def rows(self) -> list[dict]:
        """steps.csv rows of the current step, one per sample."""
        raise NotImplementedError

    def trajectory(self) -> dict:
        """``radii`` (N,), ``sides`` (S,), ``extra`` {name: per-frame shape} of trajectory.h5."""
        raise NotImplementedError

    def frame(self) -> dict:
        """``strain`` (S,), ``tilt`` (S,), ``positions`` (S, N, 2) and the ``extra`` fields."""
        raise NotImplementedError

    def checkpoint(self) -> tuple[dict, dict]:
        """(JSON-able meta, NumPy arrays) from which :meth:`restore` rebuilds the exact state."""
        raise NotImplementedError

    def restore(self, meta: dict, arrays: dict, out_dir: pathlib.Path) -> None:
        raise NotImplementedError

    def estimate(self) -> dict | None:
        """After :meth:`start`: the protocol's own timing of its work, or None. Neither the runner nor
        ``--dry-run`` calls it: both use the cost model of :mod:`protocols.framework.cost`."""
        return None

    def summary(self) -> dict:
        return {}

    def problems(self) -> list[tuple[int, str, bool]]:
        """Per-sample problems ``(sample, text, failed)``; ``failed`` makes the run fail."""
        return []

    def finish(self, out_dir: pathlib.Path) -> dict:
        """After the last step: figures etc.; returns entries for the summary."""
        return {}


class _Interrupt:
    """SIGINT sets a flag; the run stops at the next unit boundary. A second Ctrl-C stops at once."""

    def __init__(self):
        self.requested = False
        self._old = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)
        return self

    def _handler(self, signum, frame):
        if self.requested:
            signal.signal(signal.SIGINT, signal.default_int_handler)
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        return False


def _config_diff(old: dict, new: dict, allowed: frozenset[str], defaults: dict | None = None) -> list[str]:
    """The keys whose values differ (as ``"key (old in the checkpoint, new now)"``), except the
    ``allowed`` ones, a key the checkpoint predates (added to the schema later) that holds its
    default now (a new key's default keeps the behaviour the checkpoint was written with), and a
    key retired since (:data:`protocols.framework.schema.RETIRED_KEYS`)."""
    keys = sorted({f"{s}.{k}" for cfg in (old, new) for s, body in cfg.items() for k in body})
    defaults = defaults or {}
    out = []
    for key in keys:
        s, k = key.split(".", 1)
        a, b = old.get(s, {}).get(k, "<unset>"), new.get(s, {}).get(k, "<unset>")
        field = defaults.get(s, {}).get(k)
        if a == "<unset>" and field is not None and b == field.default:
            continue
        if b == "<unset>" and (s, k) in RETIRED_KEYS:  # a key retired since: its rule was applied on load
            continue
        if a != b and key not in allowed:
            out.append(f"{key} ({a!r} in the checkpoint, {b!r} now)")
    return out


def read_checkpoint(path: pathlib.Path) -> tuple[dict, dict]:
    """Load a checkpoint, or refuse a damaged or foreign one with a clear message."""
    try:
        meta, arrays = load_checkpoint(path)
    except (zipfile.BadZipFile, OSError, ValueError, KeyError, EOFError, json.JSONDecodeError) as e:
        raise InputError(
            f"{path} is damaged or not a jamjax checkpoint ({type(e).__name__}: {e}); "
            "it cannot be resumed: start again with --overwrite"
        ) from None
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise InputError(
            f"{path}: checkpoint format {meta.get('format')!r}, this version reads "
            f"{CHECKPOINT_FORMAT!r}; start again with --overwrite"
        )
    return meta, arrays


def check_memory(protocol: Protocol, force: bool = False):
    """The cost model's estimate of a bundled protocol's run (None for others); refuses a run whose
    peak memory would not fit (:func:`protocols.framework.cost.check_memory`) unless ``force``."""
    return cost.check_memory(protocol.scene, force)


def run(
    protocol: Protocol, out_dir, *, resume: bool = False, overwrite: bool = False, progress: bool = True, force=False
) -> dict:
    """Run ``protocol`` into ``out_dir`` (see the module docstring); returns the summary. A run refused
    before its first step (bad input, too little memory, a damaged resume) leaves nothing behind."""
    out_dir = pathlib.Path(out_dir)
    est = check_memory(protocol, force)
    from protocols.framework.series import is_series

    if out_dir.is_dir() and is_series(out_dir):
        raise InputError(
            f"{out_dir} holds a rate series (series.json, index.json or rate_*/); a single run is never written "
            "into a series folder: choose another --out"
        )
    with created_folder(out_dir), run_lock(out_dir), _Interrupt() as interrupt:
        return _run_locked(protocol, out_dir, resume, overwrite, progress, interrupt, est)


def _run_locked(protocol: Protocol, out_dir, resume, overwrite, progress, interrupt, est) -> dict:
    scene, cfg = protocol.scene, protocol.cfg
    oc = cfg["outputs"]
    save_every, ck_every = oc["save_every"], oc["checkpoint_every"]
    ck_path = out_dir / "checkpoint.npz"
    t_start = time.time()
    existing = [f for f in RUN_FILES if (out_dir / f).exists()]
    if not resume and existing and not overwrite:
        raise InputError(
            f"{out_dir} already holds a run ({', '.join(existing)}); use --resume to continue it, "
            "--overwrite to replace it, or another --out"
        )
    log = protocol.log = RunLog(protocol.log, out_dir / "run.log")  # to the file from log.commit() on
    log(
        f"jamjax {versions().get('jamjax', '?')}: {protocol.kind} scene {cfg['scene']['name']!r} into {out_dir}"
        + (" (resumed)" if resume else "")
    )
    for note in scene.notes:
        log(f"note: {note}")
    if resume:  # every file the resume depends on is checked before anything is cut or written
        if not ck_path.exists():
            raise InputError(
                f"--resume: {out_dir} has no checkpoint.npz to resume from; run without --resume "
                "to start (add --overwrite to replace what is there)"
            )
        meta, arrays = read_checkpoint(ck_path)
        if meta.get("kind") != protocol.kind:
            raise InputError(f"{ck_path}: written by protocol {meta.get('kind')!r}, the scene is {protocol.kind!r}")
        from protocols.framework import registry, schema

        defaults = (
            schema.merge_schema(schema.COMMON, registry.schema(protocol.kind))
            if protocol.kind in registry.KINDS
            else {}
        )
        diff = _config_diff(meta["config"], cfg, protocol.extendable, defaults)
        if diff:
            raise InputError(
                f"{ck_path}: written by a different scene: "
                + "; ".join(diff)
                + ". Resume with the scene (and --set values) of the checkpoint, or start again with --overwrite"
            )
        check_resumable(out_dir, protocol.columns, meta["rows"], meta["frames"])
        protocol.step = int(meta["step"])
        protocol.restore(meta["protocol"], arrays, out_dir)
        log.commit()
        layout = protocol.trajectory()
        table = StepsTable(out_dir / "steps.csv", protocol.columns, keep_rows=meta["rows"])
        traj = TrajectoryFile(
            out_dir / "trajectory.h5",
            layout["radii"],
            layout["sides"],
            scene.to_toml(),
            extra=layout.get("extra"),
            keep_frames=meta["frames"],
        )
        log(f"resuming at step {protocol.step} from {ck_path}")
    else:
        if est is not None:
            log(f"estimated cost: {est.line()}")
        protocol.start(out_dir)
        # the preparation succeeded: the run replaces what --overwrite was asked to replace
        for f in (
            existing
            + ["run.log"] * (out_dir / "run.log").exists()
            + [p.name for p in out_dir.glob("final_sample*.data")]
        ):
            (out_dir / f).unlink()
        log.commit()
        layout = protocol.trajectory()
        table = StepsTable(out_dir / "steps.csv", protocol.columns)
        traj = TrajectoryFile(
            out_dir / "trajectory.h5", layout["radii"], layout["sides"], scene.to_toml(), extra=layout.get("extra")
        )
        table.append(protocol.rows())
        traj.append(protocol.step, **protocol.frame())

    def write_checkpoint():
        meta, arrays = protocol.checkpoint()
        save_checkpoint(
            ck_path,
            dict(
                format=CHECKPOINT_FORMAT,
                kind=protocol.kind,
                config=cfg,
                step=protocol.step,
                rows=table.n_rows,
                frames=traj.n_frames,
                protocol=meta,
            ),
            **arrays,
        )

    if not resume:
        write_checkpoint()  # the preparation (annealing, jamming search) survives a kill from here on
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=protocol.total, initial=protocol.step, desc=protocol.kind, unit="step")
    try:
        protocol.stop_requested = lambda: interrupt.requested
        while not protocol.done:
            before = protocol.step
            protocol.advance()
            table.append(protocol.rows())
            done = protocol.done
            if protocol.step % save_every == 0 or done:
                traj.append(protocol.step, **protocol.frame())
            if (protocol.step % ck_every == 0 and protocol.step > 0) or done:
                write_checkpoint()
            elif interrupt.requested:
                write_checkpoint()
            if bar is not None:
                bar.update(protocol.step - before)
            if interrupt.requested and not done:
                if bar is not None:
                    bar.close()  # the message on its own line, not glued to the bar
                log(
                    f"interrupted at step {protocol.step}: checkpoint written; continue with the same command "
                    f"and --resume"
                )
                raise KeyboardInterrupt
    finally:
        if bar is not None:
            if protocol.done:  # a stop rule may end the run before the planned last step
                bar.total = protocol.step
                bar.refresh()
            bar.close()

    summary = dict(protocol=protocol.kind, scene=cfg["scene"]["name"], last_step=protocol.step)
    summary.update(protocol.summary())
    problems = protocol.problems()
    summary["problems"] = [f"sample {b}: {text}" for b, text, _ in problems]
    summary["failed_samples"] = sorted({b for b, _, failed in problems if failed})
    summary["wall_seconds_this_session"] = time.time() - t_start
    summary["versions"] = versions()
    write_summary(out_dir / "summary.json", summary)
    extra = protocol.finish(out_dir)  # figures and fits may read summary.json
    if extra:
        summary.update(extra)
        write_summary(out_dir / "summary.json", summary)
    for b, text, failed in problems:
        log(f"{'FAILED' if failed else 'warning'}: sample {b}: {text}")
    return summary


def run_series(scenes, out_dir, protocol_cls, **kw) -> dict:
    """A rate series run as one run (:func:`protocols.framework.series.run_series`)."""
    from protocols.framework import series

    return series.run_series(scenes, out_dir, protocol_cls, **kw)


__all__ = [
    "CHECKPOINT_FORMAT",
    "JamjaxError",
    "Protocol",
    "check_memory",
    "read_checkpoint",
    "run",
    "run_lock",
    "run_series",
]
