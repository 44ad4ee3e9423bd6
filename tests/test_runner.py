"""The run loop on its own (a protocol with trivial physics): cadence, locks, refusals, resume
checks, interrupts. The physics protocols' own resume tests are in test_aqs.py and test_dem_run.py."""

import json
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from jamjax.errors import InputError
from protocols.framework import runner
from protocols.framework.outputs import read_steps
from tests.fake_protocol import Fake, scene

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run(out, resume=False, overwrite=False, **values):
    return runner.run(
        Fake(scene(**values), log=lambda *a: None), out, resume=resume, overwrite=overwrite, progress=False
    )


def test_cadence_rows_frames_and_summary(tmp_path):
    s = run(tmp_path, protocol__steps=5)
    d = read_steps(tmp_path / "steps.csv")
    assert d["step"].tolist() == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5]
    with h5py.File(tmp_path / "trajectory.h5") as h:
        assert h["saved_steps"][:].tolist() == [0, 2, 4, 5]  # save_every = 2, and the last step
        assert 'kind = "fake"' in h.attrs["scene"]  # the resolved scene, not the source text
    assert s["last_step"] == 5 and s["failed_samples"] == [] and s["protocol"] == "fake"
    assert json.loads((tmp_path / "summary.json").read_text())["last_step"] == 5


def test_failed_samples_are_named_in_the_summary(tmp_path):
    s = run(tmp_path, protocol__steps=3, protocol__fail_sample=1)
    assert s["failed_samples"] == [1] and s["problems"] == ["sample 1: made to fail at step 3"]
    assert json.loads((tmp_path / "summary.json").read_text())["failed_samples"] == [1]


def test_an_existing_run_is_not_overwritten_without_asking(tmp_path):
    run(tmp_path, protocol__steps=3)
    with pytest.raises(InputError, match="already holds a run.*--resume.*--overwrite"):
        run(tmp_path, protocol__steps=3)
    (tmp_path / "run.log").write_text("old")
    run(tmp_path, overwrite=True, protocol__steps=2)
    log = (tmp_path / "run.log").read_text()
    assert "old" not in log and "fake scene" in log  # the old run's files are gone, the new run logs
    assert read_steps(tmp_path / "steps.csv")["step"].max() == 2


def test_a_second_run_into_a_locked_folder_is_refused(tmp_path):
    with runner.run_lock(tmp_path):
        with pytest.raises(InputError, match="being written by another jamjax run"):
            run(tmp_path, protocol__steps=1)
    run(tmp_path, protocol__steps=1)  # the lock is released afterwards


def test_resume_refusals_name_the_problem(tmp_path):
    with pytest.raises(InputError, match="no checkpoint.npz"):
        run(tmp_path, resume=True)
    run(tmp_path, protocol__steps=4)
    with pytest.raises(InputError, match=r"system\.seed \(0 in the checkpoint, 3 now\)"):
        run(tmp_path, resume=True, protocol__steps=4, system__seed=3)
    (tmp_path / "checkpoint.npz").write_bytes((tmp_path / "checkpoint.npz").read_bytes()[:100])
    with pytest.raises(InputError, match="damaged or not a jamjax checkpoint"):
        run(tmp_path, resume=True, protocol__steps=4)
    (tmp_path / "checkpoint.npz").write_bytes(b"garbage")
    with pytest.raises(InputError, match="damaged or not a jamjax checkpoint"):
        run(tmp_path, resume=True, protocol__steps=4)


def test_a_finished_run_extends_to_the_same_result(tmp_path):
    run(tmp_path / "full", protocol__steps=8)
    run(tmp_path / "part", protocol__steps=4)
    run(tmp_path / "part", resume=True, protocol__steps=8)  # protocol.steps is extendable
    assert (tmp_path / "part" / "steps.csv").read_bytes() == (tmp_path / "full" / "steps.csv").read_bytes()


def _cmd(out, steps, *extra):
    return [sys.executable, os.path.join(ROOT, "tests", "fake_protocol.py"), str(out), str(steps), *extra]


def _run_to_end(out, steps, *extra) -> int:
    env = {**os.environ, "PYTHONPATH": ROOT}
    return subprocess.run(_cmd(out, steps, *extra), cwd=ROOT, env=env, capture_output=True, timeout=60).returncode


def _wait_for_rows(path, n, proc, timeout=60.0):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if path.exists() and len(path.read_text().splitlines()) - 1 >= n:
            return
        assert proc.poll() is None, "the run ended early"
        time.sleep(0.05)
    raise AssertionError("the run did not start")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_a_signalled_run_resumes_to_identical_outputs(tmp_path, sig):
    full, cut = tmp_path / "full", tmp_path / "cut"
    assert _run_to_end(full, 12) == 0
    proc = subprocess.Popen(
        _cmd(cut, 12, "--sleep", "0.2"),
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": ROOT},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    _wait_for_rows(cut / "steps.csv", 2 * 6, proc)
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=60)
    if sig == signal.SIGINT:
        assert proc.returncode == 130  # stopped at a step boundary with a checkpoint, not swallowed
        assert "interrupted at step" in out
    else:
        assert proc.returncode == -signal.SIGKILL
    assert len(read_steps(cut / "steps.csv")["step"]) < 2 * 13  # it was stopped before the end
    assert _run_to_end(cut, 12, "--resume", "--sleep", "0.2") == 0
    assert (cut / "steps.csv").read_bytes() == (full / "steps.csv").read_bytes()
    with h5py.File(full / "trajectory.h5") as a, h5py.File(cut / "trajectory.h5") as b:
        np.testing.assert_array_equal(a["positions"][:], b["positions"][:])
        np.testing.assert_array_equal(a["saved_steps"][:], b["saved_steps"][:])


def test_the_prepared_state_is_checkpointed_before_the_first_step(tmp_path, monkeypatch):
    def dying_advance(self):
        raise KeyboardInterrupt("killed during the first step")

    monkeypatch.setattr(Fake, "advance", dying_advance)
    with pytest.raises(KeyboardInterrupt):
        run(tmp_path, protocol__steps=5)
    monkeypatch.undo()
    assert (tmp_path / "checkpoint.npz").exists()
    starts = {"n": 0}
    orig = Fake.start

    def counting_start(self, out_dir):
        starts["n"] += 1
        return orig(self, out_dir)

    monkeypatch.setattr(Fake, "start", counting_start)
    run(tmp_path, resume=True, protocol__steps=5)
    assert starts["n"] == 0  # resumed from the prepared state, not prepared again
    run(tmp_path / "full", protocol__steps=5)
    assert (tmp_path / "steps.csv").read_bytes() == (tmp_path / "full" / "steps.csv").read_bytes()


def test_a_reader_holding_the_trajectory_open_does_not_stop_the_run(tmp_path):
    from protocols.framework.outputs import TrajectoryFile

    path = tmp_path / "t.h5"
    traj = TrajectoryFile(path, np.ones(2), np.ones(1), "scene")
    traj.append(0, np.zeros(1), np.zeros(1), np.zeros((1, 2, 2)))
    # another process inspecting the live run, with h5py's default file locking
    code = (
        f"import h5py, sys, time; f = h5py.File({str(path)!r}, 'r'); print(f['positions'].shape[1], flush=True); "
        "time.sleep(30)"
    )
    reader = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert reader.stdout.readline().strip() == "1"
        traj.append(1, np.ones(1), np.zeros(1), np.ones((1, 2, 2)))
    finally:
        reader.kill()
        reader.communicate()
    with h5py.File(path, "r") as h:
        assert h["saved_steps"][:].tolist() == [0, 1]


def test_resume_accepts_keys_added_or_retired_since_the_checkpoint():
    from protocols.framework import registry, schema
    from protocols.framework.runner import _config_diff

    defaults = schema.merge_schema(schema.COMMON, registry.schema("quasi-static"))
    old = {"protocol": {"force_tol": 1e-11}, "mechanics": {"dtype": "float64", "mu": 1.0}}
    # a key added later holding its default, and a retired key: the same run
    same = {"protocol": {"force_tol": 1e-11, "balance_tol": 0.0}, "mechanics": {"mu": 1.0}}
    assert _config_diff(old, same, frozenset(), defaults) == []
    # a key added later set to another value, or a changed key: refused, named
    other = {"protocol": {"force_tol": 1e-11, "balance_tol": 1e-6}, "mechanics": {"mu": 0.5}}
    diff = _config_diff(old, other, frozenset(), defaults)
    assert len(diff) == 2 and diff[0].startswith("mechanics.mu") and diff[1].startswith("protocol.balance_tol")
