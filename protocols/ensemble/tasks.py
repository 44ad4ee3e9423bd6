"""Ensemble tasks, the worker side of ``jamjax run --scheduler``: one (rate, sample, strain segment)
of a finite-rate scene, or one (sample, strain segment) of a quasi-static one (``rate`` None,
``rate_index`` 0), and its result file.

Sample ``s`` of a rate is its own one-sample run (:func:`sample_scene`: ``system.samples = 1``,
``system.seed = seed + s``) in a work folder ``tasks/work/r<i>/s<s>/`` that the ordinary runner
(:func:`protocols.framework.runner.run`) writes: checkpoints every ``outputs.checkpoint_every`` cycles, bitwise
resume. A task runs that folder up to the end of its segment (:class:`SampleRun`), resuming from the
last checkpoint there (the previous segment's end, or a mid-segment checkpoint of an attempt that was
killed); a work folder that cannot be resumed is run again from cycle 0 (the same rows: a one-sample
run is deterministic). It then copies the segment's ``steps.csv`` rows and ``trajectory.h5`` frames
into its result file ``tasks/results/r<i>-s<s>-c<first>-<last>.npz``:

- written to a temporary file, synced and renamed; then its sha256 goes to ``<name>.sha256``
  (the same way). The old checksum is removed first, so a result without a matching checksum is
  always one that was being written: :func:`check_result` says why it is not valid, and such a file
  is redone, never read as data.
- ``__meta__`` (JSON: the task, worker, pid, start, end, attempts, the checkpoint step it resumed
  from, the summary entries of its session), ``rows`` (the CSV lines, ``sample`` set to ``s``),
  ``header``, ``radii``, ``side``, ``saved_steps`` (F,), the per-frame fields (F, ...) and
  ``c<f>_<name>`` (the contacts of frame f). The last segment adds ``final_data`` (the text of
  ``final_sample0.data``).

Each attempt appends a line to the work folder's ``attempts.log`` (driver session, task, pid,
worker) before it starts: a killed attempt is counted in the next one's ``attempts``.
"""

from __future__ import annotations

import copy
import dataclasses
import fcntl
import hashlib
import json
import os
import pathlib
import time

import numpy as np

from jamjax.errors import InputError
from protocols.framework import runner
from protocols.frictional_shear import FrictionalShear

RESULT_FORMAT = "jamjax-task-result-1"
FRAME_FIELDS = ("strain", "tilt", "positions")  # trajectory.h5 datasets every protocol writes (S, F, ...)
CONTACT_FIELDS = ("pairs", "f_n", "f_t", "branch")
LOCK_WAIT_S = 900.0  # a stale attempt (a worker cut off from its scheduler) holds the work folder this long at most


@dataclasses.dataclass(frozen=True)
class Task:
    """Cycles ``first`` (exclusive, but step 0 included when 0) to ``last`` of sample ``sample`` at
    the ``rate_index``-th shear rate ``rate`` (1/time) of the scene (None: a quasi-static scene,
    whose cycles are strain steps); ``final``: ``last`` is the run's last cycle."""

    rate_index: int
    rate: float | None
    sample: int
    first: int
    last: int
    final: bool = False

    @property
    def key(self) -> str:
        return f"r{self.rate_index}-s{self.sample}-c{self.first}-{self.last}"

    def label(self) -> str:
        rate = "" if self.rate is None else f"rate {self.rate:g} "
        return f"{rate}sample {self.sample} cycles {self.first}-{self.last}"


def sample_scene(scene, sample: int):
    """The one-sample scene of sample ``sample``: ``system.samples = 1``, ``system.seed = seed +
    sample``, one numba thread (a worker runs as many tasks at once as it has threads: a sample split
    over all of them by each task would oversubscribe its cores; the same bits either way), no
    figures (the driver draws them for the whole ensemble)."""
    cfg = copy.deepcopy(scene.config)
    cfg["system"]["samples"] = 1
    cfg["mechanics"]["threads"] = 1
    cfg["system"]["seed"] = int(cfg["system"]["seed"]) + int(sample)
    cfg["outputs"]["plot"] = False
    return type(scene)(cfg, scene.source, scene.path, scene.overrides)


class SampleRun(FrictionalShear):
    """A one-sample finite-rate or quasi-static run that stops at cycle ``stop`` (a segment's end). A sample that
    turns non-finite stays frozen to the end, as it does in a batch that goes on."""

    def __init__(self, scene, stop: int, log=print):
        super().__init__(scene, log)
        self.stop = int(stop)

    @property
    def total(self):
        return min(self.stop, self.n_cycles)

    @property
    def done(self):
        return self.step >= self.total


def work_dir(root, task: Task) -> pathlib.Path:
    return pathlib.Path(root) / "work" / f"r{task.rate_index}" / f"s{task.sample}"


def result_path(root, task: Task) -> pathlib.Path:
    return pathlib.Path(root) / "results" / f"{task.key}.npz"


def expected_steps(task: Task, save_every: int) -> list[int]:
    """The ``step`` values of the segment's rows and frames (the runner's cadence)."""
    steps = [0] if task.first == 0 else []
    steps += list(range(task.first + save_every, task.last, save_every))
    return steps + ([task.last] if task.last > task.first else [])


# -- result files -------------------------------------------------------------------------------
def _sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _replace(tmp: pathlib.Path, path: pathlib.Path) -> None:
    os.replace(tmp, path)
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_result(path, meta: dict, arrays: dict) -> None:
    """Atomically write a result file and then its checksum (see the module docstring)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sidecar = path.with_name(path.name + ".sha256")
    sidecar.unlink(missing_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        np.savez(f, __meta__=np.array(json.dumps(meta)), **{k: np.asarray(v) for k, v in arrays.items()})
        f.flush()
        os.fsync(f.fileno())
    digest = _sha256(tmp)
    _replace(tmp, path)
    tmp = sidecar.with_name(f".{sidecar.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as f:
        f.write(f"{digest}  {path.name}\n")
        f.flush()
        os.fsync(f.fileno())
    _replace(tmp, sidecar)


def check_result(path, task: Task | None = None) -> str | None:
    """None if ``path`` is a complete result (of ``task``), else why not (missing, no checksum,
    checksum mismatch, unreadable, another task's)."""
    path = pathlib.Path(path)
    sidecar = path.with_name(path.name + ".sha256")
    if not path.exists():
        return "missing"
    try:
        want = sidecar.read_text().split()[0]
    except (OSError, IndexError, UnicodeDecodeError):
        return "no checksum (written only in part)"
    if _sha256(path) != want:
        return f"sha256 mismatch (damaged or truncated, {path.stat().st_size} bytes)"
    try:
        meta, _ = read_result(path, verify=False)
    except Exception as e:  # a file with a valid checksum that is not a result: redo it as well
        return f"unreadable ({type(e).__name__}: {e})"
    if meta.get("format") != RESULT_FORMAT or (task is not None and meta.get("task") != dataclasses.asdict(task)):
        return "written for another task or format"
    return None


def read_result(path, verify: bool = True) -> tuple[dict, dict]:
    """(meta, arrays) of a result file; with ``verify``, only after :func:`check_result` passed."""
    if verify:
        why = check_result(path)
        if why is not None:
            raise InputError(f"{path}: not a valid task result ({why}); run again with --resume to redo it")
    with open(path, "rb") as f, np.load(f, allow_pickle=False) as z:
        meta = json.loads(str(z["__meta__"]))
        arrays = {k: z[k] for k in z.files if k != "__meta__"}
    return meta, arrays


# -- the task -----------------------------------------------------------------------------------
class _TaskLock:
    """Exclusive lock of a work folder for one attempt; waits for a stale attempt to end."""

    def __init__(self, work: pathlib.Path):
        self.path = work / ".task.lock"

    def __enter__(self):
        self.fh = open(self.path, "a")
        t0 = time.monotonic()
        while True:
            try:
                fcntl.flock(self.fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return self
            except BlockingIOError:
                if time.monotonic() - t0 > LOCK_WAIT_S:
                    self.fh.close()
                    raise TimeoutError(f"{self.path}: held by another attempt for {LOCK_WAIT_S:.0f} s") from None
                time.sleep(0.2)

    def __exit__(self, *exc):
        self.fh.close()
        return False


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return "driver"


def _checkpoint_step(path: pathlib.Path) -> int | None:
    if not path.exists():
        return None
    try:
        meta, _ = runner.read_checkpoint(path)
        return int(meta["step"])
    except (InputError, KeyError, ValueError, TypeError):
        return None


def _summarised(work: pathlib.Path, task: Task) -> bool:
    """The work folder's run ended at ``task.last`` and wrote its summary and final data."""
    try:
        done = json.loads((work / "summary.json").read_text()).get("last_step") == task.last
    except (OSError, ValueError):
        return False
    return done and (work / "final_sample0.data").exists()


def _advance(task: Task, scene, work: pathlib.Path, force: bool, fresh: bool) -> int:
    """Run the work folder up to ``task.last``; returns the step it started from."""
    quiet = lambda *a: None  # noqa: E731  (the work folder's run.log keeps the lines)
    step = None if fresh else _checkpoint_step(work / "checkpoint.npz")
    if step is not None and step >= task.last and (not task.final or _summarised(work, task)):
        return step
    if step is not None:
        try:
            runner.run(SampleRun(scene, task.last, quiet), work, resume=True, progress=False, force=force)
            return step
        except InputError:  # a damaged work folder: the sample again from cycle 0 (the same rows)
            pass
    runner.run(SampleRun(scene, task.last, quiet), work, overwrite=True, progress=False, force=force)
    return 0


def _extract(task: Task, work: pathlib.Path, sample: int, save_every: int) -> dict:
    """The segment's rows and frames from the work folder (ValueError if any is missing)."""
    import h5py

    want = expected_steps(task, save_every)
    lines = (work / "steps.csv").read_text().splitlines()
    header = lines[0].split(",")
    if header[:2] != ["sample", "step"]:
        raise ValueError(f"{work / 'steps.csv'}: header {header[:2]}")
    by_step = {}
    for line in lines[1:]:
        fields = line.split(",")
        if len(fields) == len(header):
            by_step[int(fields[1])] = f"{sample}," + line.split(",", 1)[1]
    missing = [s for s in want if s not in by_step]
    if missing:
        raise ValueError(f"{work / 'steps.csv'} lacks steps {missing[:4]}")
    out = dict(header=np.array(lines[0]), rows=np.array([by_step[s] for s in want]))
    with h5py.File(work / "trajectory.h5", "r", locking=False) as h:
        saved = list(h["saved_steps"][:])
        idx = [saved.index(s) for s in want if s in saved]
        if [saved[i] for i in idx] != want:
            raise ValueError(f"{work / 'trajectory.h5'} lacks frames of steps {sorted(set(want) - set(saved))[:4]}")
        out.update(radii=h["radii"][:], side=h["side"][0], saved_steps=np.array(want, np.int64))
        for name, d in h.items():
            if isinstance(d, h5py.Dataset) and name not in ("radii", "side", "saved_steps"):
                out[f"frame_{name}"] = d[0, idx] if idx else np.zeros((0,) + d.shape[2:], d.dtype)
        for j, i in enumerate(idx):
            g = h[f"contacts/0/{i}"]
            out.update({f"c{j}_{k}": g[k][()] for k in CONTACT_FIELDS})
    return out


def run_task(task: Task, scene, root, session: str, after=None, force: bool = False) -> dict:
    """Run one task (on a Dask worker, or anywhere): advance the sample's work folder to the end of
    the segment and write the result file; returns its meta. ``scene`` is the rate's scene (all
    samples); ``after`` (the previous segment's result, unused) orders the tasks of a sample."""
    root = pathlib.Path(root)
    work = work_dir(root, task)
    work.mkdir(parents=True, exist_ok=True)
    one = sample_scene(scene, task.sample)
    save_every = one.config["outputs"]["save_every"]
    worker, pid, start = _worker_name(), os.getpid(), time.time()
    with _TaskLock(work):
        with open(work / "attempts.log", "a") as f:
            f.write(f"{session} {task.key} start {start:.3f} pid {pid} worker {worker}\n")
            f.flush()
            os.fsync(f.fileno())
        from_step = _advance(task, one, work, force, fresh=False)
        try:
            arrays = _extract(task, work, task.sample, save_every)
        except (OSError, ValueError, KeyError):  # files that lack the segment: the sample again from cycle 0
            from_step = _advance(task, one, work, force, fresh=True)
            arrays = _extract(task, work, task.sample, save_every)
        summary = {}
        if task.final:  # the sample's last state: its summary entries and LAMMPS data file
            summary = json.loads((work / "summary.json").read_text())
            arrays["final_data"] = np.array((work / "final_sample0.data").read_text())
        with open(work / "attempts.log") as f:
            attempts = sum(1 for line in f if line.split()[:2] == [session, task.key])
        meta = dict(
            format=RESULT_FORMAT,
            task=dataclasses.asdict(task),
            worker=worker,
            pid=pid,
            start=start,
            end=time.time(),
            attempts=attempts,
            resumed_from=from_step,
            ran=from_step < task.last,
            summary=summary,
        )
        write_result(result_path(root, task), meta, arrays)
    return {k: meta[k] for k in ("task", "worker", "pid", "start", "end", "attempts", "resumed_from", "ran")}
