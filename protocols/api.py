"""The Python way in: run a scene and open a run folder, without shelling out.

>>> from protocols import api
>>> api.run("frictionless-aqs-small", "runs/a", overrides=["system.n=64"], overwrite=True)  # doctest: +SKIP
>>> r = api.open_run("runs/a")                                                             # doctest: +SKIP
>>> r.steps["z_nr"], r.scene["system"]["n"], r.analysis                                    # doctest: +SKIP
>>> snap = r.frame(step=40, sample=0)       # positions, box, contacts and cluster labels  # doctest: +SKIP

:func:`run` is the code path of ``jamjax run`` (the same checks, files and summary);
:func:`open_run` reads a finished run folder (or a rate series: ``r.runs`` by rate) and refuses
one it cannot read as ``jamjax analyze`` does (:mod:`protocols.framework.run_folders`).
"""

from __future__ import annotations

import json
import pathlib
import tomllib

import numpy as np


def run(scene, out, overrides=(), *, resume=False, overwrite=False, progress=False, force=False) -> dict:
    """Run ``scene`` (a bundled name or a .toml path) into folder ``out`` with ``--set`` style
    ``overrides`` (``["system.n=64", ...]``), exactly as ``jamjax run``; returns the summary (a rate
    list: the series' summary, ``runs`` listing the rates). Bad input raises
    :class:`jamjax.errors.InputError` with the one line the CLI prints."""
    from protocols import cli

    return cli._run_scene(str(scene), str(out), list(overrides), resume, progress, overwrite, False, force)


class RunFolder:
    """A run folder, read. ``scene``: the resolved scene (dict of sections); ``summary``;
    ``steps``: steps.csv as a dict of NumPy columns (one row per sample and step); ``saved_steps``:
    the steps of the frames in trajectory.h5; ``analysis``: analysis.json or None; for a rate
    series ``runs``: {rate: RunFolder} and ``index``."""

    def __init__(self, path):
        self.path = pathlib.Path(path)
        p = self.path
        self.summary = json.loads((p / "summary.json").read_text()) if (p / "summary.json").exists() else {}
        self.analysis = json.loads((p / "analysis.json").read_text()) if (p / "analysis.json").exists() else None
        self.runs, self.index = {}, None
        if (p / "index.json").exists():
            self.index = json.loads((p / "index.json").read_text())
            self.runs = {float(r["shear_rate"]): RunFolder(p / r["dir"]) for r in self.index["runs"]}
            self.steps, self.saved_steps = {}, np.zeros(0, np.int64)
            first = next(iter(self.runs.values()), None)
            self.scene = first.scene if first is not None else None
            return
        from protocols.framework.outputs import read_steps

        self.steps = read_steps(p / "steps.csv")
        self.scene, self.saved_steps = None, np.zeros(0, np.int64)
        if (p / "trajectory.h5").exists():
            import h5py

            with h5py.File(p / "trajectory.h5", "r", locking=False) as h:
                text = h.attrs.get("scene")
                self.saved_steps = np.asarray(h["saved_steps"][:], np.int64) if "saved_steps" in h else self.saved_steps
            if text is not None:
                self.scene = tomllib.loads(text.decode() if isinstance(text, bytes) else str(text))

    @property
    def protocol(self) -> str | None:
        return self.summary.get("protocol") or (self.index or {}).get("protocol")

    def frame(self, step=None, sample=0, frame=None):
        """A :class:`rigidity.readers.Snapshot` of one saved frame (``step``, or ``frame`` index; the
        last if neither) of ``sample``: positions, radii, the box, the saved contacts (frictional
        runs: pairs, f_n, f_t, branch) and ``cluster_label`` (N,) where the run saved them."""
        import h5py

        import rigidity

        if self.runs:
            raise ValueError(f"{self.path} is a rate series: open one rate, e.g. .runs[{next(iter(self.runs))!r}]")
        if step is not None:
            hits = np.flatnonzero(self.saved_steps == step)
            if not hits.size:
                raise ValueError(f"step {step} has no saved frame in {self.path}; saved: {self.saved_steps.tolist()}")
            frame = int(hits[0])
        frame = -1 if frame is None else frame
        from protocols.framework.run_folders import trajectory_problem

        problem = trajectory_problem(self.path / "trajectory.h5", sample, frame)
        if problem:
            raise ValueError(problem)
        snap = rigidity.read_jamjax(self.path / "trajectory.h5", sample=sample, frame=frame)
        with h5py.File(self.path / "trajectory.h5", "r", locking=False) as h:
            snap.cluster_label = np.asarray(h["cluster_label"][sample, frame]) if "cluster_label" in h else None
            snap.step = int(h["saved_steps"][frame]) if "saved_steps" in h else None
        return snap

    def __repr__(self):
        what = f"{len(self.runs)} rates" if self.runs else f"{len(self.saved_steps)} frames"
        return f"RunFolder({str(self.path)!r}, {self.protocol}, {what})"


def open_run(path) -> RunFolder:
    """Open a finished run folder or rate series (refused, with the reason, when it is empty,
    partial, being written, truncated or foreign)."""
    from protocols.framework.run_folders import run_problem

    problem = run_problem(path, "open")
    if problem:
        raise ValueError(problem)
    return RunFolder(path)
