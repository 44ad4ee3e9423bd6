"""Run outputs: ``steps.csv`` (one row per sample and step), ``trajectory.h5``, ``summary.json``,
and atomic checkpoints that make killed runs resumable with identical results.

``trajectory.h5`` layout (format ``jamjax-trajectory-1``):
  radii (N,), side (S,), saved_steps (F,), strain (S, F), tilt (S, F), positions (S, F, N, 2)
  Cartesian x = B(tilt) s with s in [0, 1)^2; optional per-frame fields such as
  velocities (S, F, N, 2), omega (S, F, N) and cluster_label (S, F, N) int32 (rigid-cluster label
  of each particle, -1 for none). Frictional runs keep the contact list of every saved frame in
  ``contacts/<sample>/<frame>/`` (pairs (M, 2) int, f_n, f_t (M,), branch (M, 2) = x_i - x_j), so
  that any frame can be re-analysed with ``jamjax rigidity``. Attributes: format, scene (the
  resolved scene as TOML, ``--set`` overrides applied), versions (JSON text).

The file is opened per frame without HDF5 file locking, so readers can open a running run's file.
"""

from __future__ import annotations

import csv
import json
import os
import pathlib
from typing import Iterable

import numpy as np

TRAJECTORY_FORMAT = "jamjax-trajectory-1"


def versions() -> dict:
    import importlib.metadata as md

    out = {}
    for pkg in ("jamjax", "jax", "jaxlib", "jax-md", "numba", "numpy", "h5py"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    import jamjax

    out["numba_cpu"] = jamjax.NUMBA_CPU  # the CPU model the numba kernels were tuned for (jamjax.numba_cpu)
    out["numba_slp"] = jamjax.NUMBA_SLP  # LLVM's SLP vectoriser switch at import (kernels cached before keep theirs)
    return out


def _fmt(v):
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return str(v)


class StepsTable:
    """Append-only CSV with a fixed header; on resume, rows past the checkpoint are cut off."""

    def __init__(self, path, columns: list[str], keep_rows: int | None = None):
        self.path = pathlib.Path(path)
        self.columns = list(columns)
        if keep_rows is None or not self.path.exists():
            with open(self.path, "w", newline="") as f:
                f.write(",".join(self.columns) + "\n")
            self.n_rows = 0
        else:
            with open(self.path) as f:
                lines = f.readlines()
            header = lines[0].strip().split(",")
            if header != self.columns:
                raise ValueError(f"{self.path}: header {header} differs from {self.columns}; cannot resume")
            if len(lines) - 1 < keep_rows:
                raise ValueError(f"{self.path}: has {len(lines) - 1} rows, checkpoint expects {keep_rows}")
            with open(self.path, "w") as f:
                f.writelines(lines[: keep_rows + 1])
            self.n_rows = keep_rows

    def append(self, rows: Iterable[dict]):
        rows = list(rows)
        with open(self.path, "a", newline="") as f:
            for r in rows:
                f.write(",".join(_fmt(r[c]) for c in self.columns) + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.n_rows += len(rows)


def read_steps(path) -> dict[str, np.ndarray]:
    """Read a steps.csv into columns of floats (ints where every value is integral)."""
    with open(path) as f:
        reader = csv.reader(f)
        header = next(reader)
        rows = [list(map(float, r)) for r in reader]
    arr = np.array(rows).reshape(-1, len(header))
    return {h: arr[:, i] for i, h in enumerate(header)}


class TrajectoryFile:
    """Frames of S samples appended to an HDF5 file (see the module docstring for the layout)."""

    def __init__(
        self, path, radii, sides, scene_text: str, extra: dict[str, tuple] | None = None, keep_frames: int | None = None
    ):
        import h5py

        self.path = pathlib.Path(path)
        radii = np.asarray(radii, np.float64)
        sides = np.asarray(sides, np.float64)
        S, N = sides.shape[0], radii.shape[0]
        # extra: name -> per-frame shape, or (shape, dtype)
        self.extra = {
            k: (v if len(v) == 2 and isinstance(v[1], str) else (tuple(v), "f8")) for k, v in (extra or {}).items()
        }
        if keep_frames is None or not self.path.exists():
            with h5py.File(self.path, "w", locking=False) as h:
                h.attrs["format"] = TRAJECTORY_FORMAT
                h.attrs["scene"] = scene_text
                h.attrs["versions"] = json.dumps(versions())
                h["radii"] = radii
                h["side"] = sides
                h.create_dataset("saved_steps", (0,), maxshape=(None,), dtype="i8")
                h.create_dataset("strain", (S, 0), maxshape=(S, None), dtype="f8")
                h.create_dataset("tilt", (S, 0), maxshape=(S, None), dtype="f8")
                h.create_dataset("positions", (S, 0, N, 2), maxshape=(S, None, N, 2), dtype="f8", chunks=(1, 1, N, 2))
                for name, (shape, dtype) in self.extra.items():
                    h.create_dataset(
                        name, (S, 0) + shape, maxshape=(S, None) + shape, dtype=dtype, chunks=(1, 1) + shape
                    )
            self.n_frames = 0
        else:
            with h5py.File(self.path, "a", locking=False) as h:
                if "contacts" in h:
                    for grp in h["contacts"].values():
                        for f in [f for f in grp if int(f) >= keep_frames]:
                            del grp[f]
                for name in ("saved_steps", "strain", "tilt", "positions", *self.extra):
                    d = h[name]
                    axis = 0 if name == "saved_steps" else 1
                    if d.shape[axis] < keep_frames:
                        raise ValueError(
                            f"{self.path}: {name} has {d.shape[axis]} frames, checkpoint expects {keep_frames}"
                        )
                    shape = list(d.shape)
                    shape[axis] = keep_frames
                    d.resize(tuple(shape))
            self.n_frames = keep_frames

    def append(self, step: int, strain, tilt, positions, contacts=None, **extra):
        """One frame; ``contacts`` (optional): per sample a dict of pairs, f_n, f_t, branch."""
        import h5py

        with h5py.File(self.path, "a", locking=False) as h:
            f = self.n_frames
            h["saved_steps"].resize((f + 1,))
            h["saved_steps"][f] = step
            for name, value in (("strain", strain), ("tilt", tilt), ("positions", positions), *extra.items()):
                d = h[name]
                shape = list(d.shape)
                shape[1] = f + 1
                d.resize(tuple(shape))
                d[:, f] = np.asarray(value)
            for b, c in enumerate(contacts or []):
                g = h.require_group(f"contacts/{b}").create_group(str(f))
                for name, value in c.items():
                    g[name] = np.asarray(value)
            h.flush()
        self.n_frames += 1


def check_resumable(out_dir, columns: list[str], rows: int, frames: int) -> None:
    """Refuse (InputError) a resume whose ``steps.csv`` or ``trajectory.h5`` lacks what the checkpoint
    counts (``rows`` rows, ``frames`` frames) or cannot be read; reads only, so a refused resume
    leaves the folder as it was."""
    from jamjax.errors import InputError

    out_dir = pathlib.Path(out_dir)
    again = "start again with --overwrite (or restore the file)"
    steps = out_dir / "steps.csv"
    try:
        with open(steps) as f:
            header = f.readline().strip().split(",")
            n = sum(1 for line in f if line.strip())
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"--resume: {steps} cannot be read ({type(e).__name__}: {e}); {again}") from None
    if header != list(columns):
        raise InputError(f"--resume: {steps} has the header {header}, the protocol writes {list(columns)}; {again}")
    if n < rows:
        raise InputError(f"--resume: {steps} has {n} rows, the checkpoint counts {rows}; {again}")
    traj = out_dir / "trajectory.h5"
    try:
        import h5py

        with h5py.File(traj, "r", locking=False) as h:
            if h.attrs.get("format") != TRAJECTORY_FORMAT:
                raise InputError(f"--resume: {traj} is not a jamjax trajectory; {again}")
            for name, d in h.items():
                if isinstance(d, h5py.Dataset) and name not in ("radii", "side"):
                    axis = 0 if name == "saved_steps" else 1
                    if d.shape[axis] < frames:
                        raise InputError(
                            f"--resume: {traj}: {name} has {d.shape[axis]} frames, the checkpoint counts {frames}; {again}"
                        )
                    if frames:  # read the last frame counted: a truncated file fails here
                        _ = d[frames - 1] if axis == 0 else d[:, frames - 1]
            for b, grp in h["contacts"].items() if "contacts" in h else []:
                for f in range(frames):
                    if str(f) not in grp:
                        raise InputError(f"--resume: {traj}: the contacts of sample {b} lack frame {f}; {again}")
                    for d in grp[str(f)].values():
                        _ = d[()]
    except InputError:
        raise
    except (OSError, KeyError, ValueError) as e:
        raise InputError(f"--resume: {traj} cannot be read ({type(e).__name__}: {e}); {again}") from None


def save_checkpoint(path, meta: dict, **arrays):
    """Atomically write arrays plus a JSON ``meta`` dict (write to a temp file, then rename)."""
    path = pathlib.Path(path)
    tmp = path.with_suffix(".tmp.npz")
    with open(tmp, "wb") as f:
        np.savez(f, __meta__=np.array(json.dumps(meta)), **{k: np.asarray(v) for k, v in arrays.items()})
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_checkpoint(path) -> tuple[dict, dict[str, np.ndarray]]:
    with open(path, "rb") as f, np.load(f, allow_pickle=False) as z:
        meta = json.loads(str(z["__meta__"]))
        arrays = {k: z[k] for k in z.files if k != "__meta__"}
    return meta, arrays


def write_summary(path, summary: dict):
    path = pathlib.Path(path)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
    os.replace(tmp, path)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o)}")
