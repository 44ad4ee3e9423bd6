"""The run folder: checked before it is created, locked while a run writes it, left as it was
when a run is refused.

- :func:`check_folder`: ``--out`` is a directory or can be created (its nearest existing parent is
  a writable directory); nothing is created.
- :func:`created_folder`: creates the folder, and removes it again if the run fails while it is
  still empty (a refused run leaves no folder behind).
- :func:`run_lock`: the exclusive lock ``.jamjax.lock`` (a second run into the same folder is
  refused while one runs); the file is removed when the run ends.
- :class:`RunLog`: the run's ``run.log``; messages are printed at once and held back from the file
  until :meth:`RunLog.commit` (after the preparation or the resume checks), so a refused run
  writes no log.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import pathlib
import time

from jamjax.errors import InputError

LOCK = ".jamjax.lock"


def check_folder(out_dir: pathlib.Path) -> None:
    """Refuse an ``--out`` that is a file or that cannot be created or written; creates nothing."""
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"--out {out_dir} is a file; give a directory")
    parent = out_dir
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"--out {out_dir}: {parent} is a file, so the directory cannot be created")
    if not os.access(parent, os.W_OK | os.X_OK):
        what = "is not writable" if parent == out_dir else f"cannot be created ({parent} is not writable)"
        raise InputError(f"--out {out_dir} {what}; choose another directory")


@contextlib.contextmanager
def created_folder(out_dir: pathlib.Path):
    """Create ``out_dir`` (and missing parents); on an exception remove what was created if empty."""
    check_folder(out_dir)
    missing = []
    p = out_dir
    while not p.exists():
        missing.append(p)
        p = p.parent
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"--out {out_dir}: cannot create the directory ({e.strerror})") from None
    try:
        yield
    except BaseException:
        for d in missing:  # innermost first
            try:
                d.rmdir()
            except OSError:  # not empty: the run had started; keep it
                break
        raise


@contextlib.contextmanager
def run_lock(out_dir: pathlib.Path):
    """Exclusive lock on the run folder (``.jamjax.lock``) for the length of a run; removed after."""
    path = out_dir / LOCK
    while True:
        fh = open(path, "a+")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            who = fh.read().strip() or "another process"
            fh.close()
            raise InputError(
                f"{out_dir} is being written by another jamjax run ({who}); wait for it to end or choose another --out"
            ) from None
        try:  # the lock file may have been removed by the run that held it just before: lock the new one
            if os.stat(path).st_ino == os.fstat(fh.fileno()).st_ino:
                break
        except FileNotFoundError:
            pass
        fh.close()
    fh.seek(0)
    fh.truncate()
    fh.write(f"pid {os.getpid()}")
    fh.flush()
    try:
        yield
    finally:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        fh.close()


class RunLog:
    """``log`` that also appends each message, time-stamped, to ``path`` once :meth:`commit` is called."""

    def __init__(self, log, path: pathlib.Path):
        self.log, self.path, self.pending = log, path, []

    def __call__(self, msg):
        self.log(msg)
        line = f"{time.strftime('%Y-%m-%d %H:%M:%S')} {msg}\n"
        if self.pending is not None:
            self.pending.append(line)
        else:
            with open(self.path, "a") as fh:
                fh.write(line)

    def commit(self):
        """From now on the messages go to the file too (the ones held back first)."""
        if self.pending is not None:
            with open(self.path, "a") as fh:
                fh.writelines(self.pending)
            self.pending = None
