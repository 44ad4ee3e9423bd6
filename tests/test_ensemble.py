"""``jamjax run --scheduler``: ensembles of (rate, sample, segment) tasks on a real Dask cluster.

The drivers run as subprocesses (``python -m protocols.cli``), so that they can be killed; the
tcp:// tests share one 2-worker cluster (a LocalCluster in its own process), the worker-kill test
starts the driver's own ``--scheduler local``. Reference rows come from single-process runs
(:func:`protocols.framework.runner.run_series`). The scenes start from soft-DEM relaxed packings
(``prepare.minimize = false``); docs/scaling.md gives the rule for the FIRE preparation.
"""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import psutil
import pytest

from protocols import cli
from protocols import frictional_shear as fs
from protocols.ensemble import ensemble
from protocols.ensemble import tasks as tk
from protocols.framework import runner, scene

ROOT = pathlib.Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONWARNINGS="ignore")

BASE = """
[scene]
name = "ensemble-test"
[system]
n = 32
phi = 0.82
samples = 2
seed = 3
[prepare]
minimize = false
[protocol]
kind = "finite-rate"
dg = 1e-3
gamma_max = 0.008
shear_rate = {rate}
{extra}
[outputs]
save_every = 2
checkpoint_every = 2
plot = false
"""
LADDER = BASE.format(rate="[2e-3, 4e-3]", extra="rate_samples = [2, 1]")  # rate lists, 3 samples in all
SLOW = BASE.format(rate="2e-4", extra="")  # one rate, 2 samples, a few seconds per task


def _write(tmp_path, text, name="scene.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _driver(scene_path, out, *args):
    cmd = [sys.executable, "-m", "protocols.cli", "run", str(scene_path), "--out", str(out), "--no-progress", *args]
    return subprocess.Popen(cmd, env=ENV, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(proc, timeout=240):
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, err[-3000:]
    return out


def _reference(tmp_path, text):
    """The single-process run of the scene (a batch per rate), as `jamjax run` without --scheduler."""
    sc = scene.loads(text, path=tmp_path / "ref.toml")
    out = tmp_path / "ref"
    split = fs.rate_scenes(sc)
    if split:
        runner.run_series(split, out, fs.FrictionalShear, progress=False, log=lambda *a: None)
    else:
        runner.run(fs.FrictionalShear(sc, log=lambda *a: None), out, progress=False)
    return out


def _same_run(a: pathlib.Path, b: pathlib.Path):
    """steps.csv byte for byte, every dataset and contact list of trajectory.h5 bit for bit."""
    assert (a / "steps.csv").read_bytes() == (b / "steps.csv").read_bytes()
    with h5py.File(a / "trajectory.h5", "r") as x, h5py.File(b / "trajectory.h5", "r") as y:
        names = set()
        x.visit(names.add)
        other = set()
        y.visit(other.add)
        assert names == other
        for n in names:
            if isinstance(x[n], h5py.Dataset):
                assert np.array_equal(x[n][()], y[n][()]), n
                assert x[n].dtype == y[n].dtype, n
        assert x.attrs["scene"] == y.attrs["scene"]


def _kill_tree(pid):
    """SIGKILL a process and the processes it started (by their pids)."""
    try:
        kids = psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return
    os.kill(pid, signal.SIGKILL)
    for k in kids:
        try:
            os.kill(k.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


@pytest.fixture(scope="module")
def cluster():
    """The address of a 2-worker LocalCluster in a process of its own (shared by the tcp:// tests)."""
    code = (
        "import logging, time\nfrom distributed import LocalCluster\n"
        "c = LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None, silence_logs=logging.CRITICAL)\n"
        "print(c.scheduler_address, flush=True)\ntime.sleep(3600)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], env=ENV, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        yield proc.stdout.readline().strip()
    finally:
        _kill_tree(proc.pid)
        proc.communicate()


def _session_log(out, n=1, kind="finite-rate") -> str:
    """run.log from the n-th ensemble start (1: the first) on."""
    text = (out / "run.log").read_text()
    head = f"ensemble: {kind} scene"
    return head.join([""] + text.split(head)[n:])


def test_two_workers_give_the_rows_of_a_single_process_run(tmp_path, cluster):
    path = _write(tmp_path, LADDER)
    out = tmp_path / "ens"
    _finish(_driver(path, out, "--scheduler", cluster, "--segment", "4"))
    ref = _reference(tmp_path, LADDER)
    assert json.loads((out / "index.json").read_text()) == json.loads((ref / "index.json").read_text())
    for sub in ("rate_0.002", "rate_0.004"):
        _same_run(out / sub, ref / sub)
        for f in (ref / sub).glob("final_sample*.data"):
            assert (out / sub / f.name).read_bytes() == f.read_bytes()
    log = (out / "run.log").read_text()
    assert log.count(" retries 0, ") == 6  # 3 samples x 2 segments, one line each with its worker
    assert "worker tcp://" in log


def test_a_killed_worker_is_retried_from_its_checkpoint(tmp_path):
    path = _write(tmp_path, SLOW)
    out = tmp_path / "ens"
    proc = _driver(path, out, "--scheduler", "local", "--workers", "2", "--segment", "8")
    work = out / "tasks" / "work" / "r0"
    victim = None
    t0 = time.time()
    while victim is None and time.time() - t0 < 200 and proc.poll() is None:
        for s in (0, 1):
            att, ck = work / f"s{s}" / "attempts.log", work / f"s{s}" / "checkpoint.npz"
            step = tk._checkpoint_step(ck) if ck.exists() else None
            if step is not None and 0 < step < 8 and att.exists():
                victim = (s, int(att.read_text().split()[5]), step)
                os.kill(victim[1], signal.SIGKILL)  # the worker process running sample s, mid-task
                break
        time.sleep(0.02)
    assert victim is not None, "no task was seen running"
    _finish(proc)
    s, pid, step = victim
    task = tk.Task(0, 2e-4, s, 0, 8, final=True)
    meta, _ = tk.read_result(tk.result_path(out / "tasks", task))
    assert meta["attempts"] == 2 and meta["pid"] != pid
    assert meta["resumed_from"] >= step > 0  # from the checkpoint, not from cycle 0
    assert f"task {task.label()}: worker" in (out / "run.log").read_text()
    assert "retries 1" in (out / "run.log").read_text()
    _same_run(out, _reference(tmp_path, SLOW))


def test_a_killed_driver_resumes_without_redoing_finished_tasks(tmp_path, cluster):
    path = _write(tmp_path, SLOW)
    out = tmp_path / "ens"
    proc = _driver(path, out, "--scheduler", cluster, "--segment", "2")  # 2 samples x 4 segments
    plan, _ = ensemble.plan(scene.load(path), 2)
    all_tasks = plan[0][3]
    root = out / "tasks"
    t0 = time.time()
    while sum(tk.check_result(tk.result_path(root, t), t) is None for t in all_tasks) < 2:
        assert proc.poll() is None and time.time() - t0 < 200, proc.stderr.read() if proc.poll() is not None else ""
        time.sleep(0.05)
    # a second driver on the folder is refused (the lock), in one line, while the first runs
    assert cli.main(["run", str(path), "--out", str(out), "--scheduler", cluster, "--resume"]) == 2
    _kill_tree(proc.pid)
    proc.communicate()
    finished = {t.key for t in all_tasks if tk.check_result(tk.result_path(root, t), t) is None}
    assert 2 <= len(finished) < len(all_tasks)

    _finish(_driver(path, out, "--scheduler", cluster, "--resume"))
    log = _session_log(out, 2)
    skipped = [t for t in all_tasks if f"task {t.label()}: finished before (result verified), skipped" in log]
    ran = [t for t in all_tasks if f"task {t.label()}: worker" in log]
    assert {t.key for t in skipped} >= finished  # every task finished before the kill is skipped ...
    assert not {t.key for t in ran} & {t.key for t in skipped}  # ... and none of them ran again
    assert len(skipped) + len(ran) == len(all_tasks)
    assert f"{len(skipped)} finished tasks skipped" in log
    ref = _reference(tmp_path, SLOW)
    _same_run(out, ref)

    # a truncated result file is detected and redone; nothing else runs
    victim = next(t for t in all_tasks if t.key in finished)
    p = tk.result_path(root, victim)
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    assert tk.check_result(p, victim).startswith("sha256 mismatch")
    _finish(_driver(path, out, "--scheduler", cluster, "--resume"))
    log = _session_log(out, 3)
    assert f"task {victim.label()}: result file sha256 mismatch" in log
    assert f"{len(all_tasks) - 1} finished tasks skipped, 1 damaged ones redone, 1 to run" in log
    assert tk.check_result(p, victim) is None
    _same_run(out, ref)


def test_result_files_are_atomic_and_checksummed(tmp_path):
    task = tk.Task(0, 1e-3, 1, 0, 2)
    p = tmp_path / "r.npz"
    tk.write_result(p, dict(format=tk.RESULT_FORMAT, task=tk.dataclasses.asdict(task)), dict(x=np.arange(3)))
    assert tk.check_result(p, task) is None and not list(tmp_path.glob(".*tmp"))
    assert tk.check_result(p, tk.Task(0, 1e-3, 2, 0, 2)) == "written for another task or format"
    (tmp_path / "r.npz.sha256").unlink()  # killed between the data and its checksum
    assert tk.check_result(p, task).startswith("no checksum")
    with pytest.raises(Exception, match="not a valid task result"):
        tk.read_result(p)


@pytest.mark.parametrize(
    "flags, text",
    [
        (["--scheduler", "local", "--workers", "0"], "--workers 0: need at least 1"),
        (["--scheduler", "local", "--threads-per-worker", "0"], "--threads-per-worker 0"),
        (["--scheduler", "slurm"], "expected 'local' or tcp://HOST:PORT"),
        (["--scheduler", "tcp://127.0.0.1:9", "--workers", "2"], "has its own workers"),
        (["--workers", "2"], "need --scheduler"),
        (["--scheduler", "local", "--segment", "3"], "multiple of outputs.save_every = 2"),
        (["--scheduler", "tcp://127.0.0.1:9"], "no Dask scheduler answers there"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, flags, text):
    path = _write(tmp_path, LADDER)
    out = tmp_path / "never"
    assert cli.main(["run", str(path), "--out", str(out), *flags]) == 2
    err = capsys.readouterr().err
    assert text in err and err.count("\n") == 1
    assert not out.exists()


def test_other_protocols_are_refused_in_one_line(tmp_path, capsys):
    for name in ("frictionless-aqs-small", "dem-run-small"):
        assert cli.main(["run", name, "--out", str(tmp_path / "x"), "--scheduler", "local"]) == 2
        err = capsys.readouterr().err
        assert "--scheduler is supported for finite-rate and quasi-static scenes" in err and err.count("\n") == 1
        assert not (tmp_path / "x").exists()


def test_the_new_modules_are_named_in_the_architecture():
    text = (ROOT / "docs" / "architecture.md").read_text()
    for mod in ("ensemble.py", "ensemble_progress.py", "tasks.py", "gather.py"):
        assert f"`{mod}`" in text
        assert len((ROOT / "protocols" / "ensemble" / mod).read_text().splitlines()) < 450


def test_a_sample_of_an_ensemble_is_the_one_sample_run_with_the_fire_preparation(tmp_path):
    """The rule (docs/scaling.md): sample s in segments = the one-sample run of seed + s, also with the
    batched-FIRE preparation, where a batch of several samples differs in the last digits."""
    text = BASE.format(rate="2e-3", extra="").replace("minimize = false", "minimize = true")
    sc = scene.loads(text.replace("gamma_max = 0.008", "gamma_max = 0.004"))
    root = tmp_path / "tasks"
    for first, last in ((0, 2), (2, 4)):
        tk.run_task(tk.Task(0, 2e-3, 1, first, last, final=last == 4), sc, root, "s1")
    rows = [
        str(r)
        for first, last in ((0, 2), (2, 4))
        for r in tk.read_result(tk.result_path(root, tk.Task(0, 2e-3, 1, first, last, final=last == 4)))[1]["rows"]
    ]
    one = tmp_path / "one"
    runner.run(fs.FrictionalShear(tk.sample_scene(sc, 1), log=lambda *a: None), one, progress=False)
    expected = ["1," + line.split(",", 1)[1] for line in (one / "steps.csv").read_text().splitlines()[1:]]
    assert rows == expected
