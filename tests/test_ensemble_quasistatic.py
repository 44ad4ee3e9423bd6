"""``jamjax run --scheduler`` on a quasi-static frictional scene: tasks of (sample, strain segment).

A shortened ``frictional-quasistatic-small`` (N = 32 at phi = 0.85 from soft-DEM relaxed packings,
``prepare.minimize = false``: jammed, every strain step relaxed by FIRE until forces and torques
balance, the two samples of the batch in different numbers of DEM steps at the first step) runs on a 2-worker LocalCluster in a process of its own, driven by ``python -m
protocols.cli`` subprocesses (so that a driver can be killed). The reference is the
single-process run of the whole batch (:func:`protocols.framework.runner.run`).
"""

import json
import time

import pytest

from protocols import cli
from protocols import frictional_shear as fs
from protocols.ensemble import ensemble
from protocols.ensemble import tasks as tk
from protocols.ensemble.ensemble_progress import Progress
from protocols.framework import runner, scene
from protocols.framework.outputs import read_steps
from tests import test_ensemble as te

NAME = "frictional-quasistatic-small"
SETS = [
    "system.n=32",
    "system.phi=0.85",
    "prepare.minimize=false",
    "protocol.gamma_max=0.004",
    "outputs.checkpoint_every=2",
    "outputs.plot=false",
]
FLAGS = [a for s in SETS for a in ("--set", s)]

cluster = te.cluster  # the 2-worker LocalCluster of this module (warm workers for every test here)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The single-process run of the scene (one batch of 2 samples), and its summary."""
    out = tmp_path_factory.mktemp("qs") / "ref"
    summary = runner.run(fs.FrictionalShear(scene.load(NAME, SETS), log=lambda *a: None), out, progress=False)
    return out, summary


def _tasks(segment):
    plan, _ = ensemble.plan(scene.load(NAME, SETS), segment)
    assert len(plan) == 1 and plan[0][1] is None  # one entry, no rate
    return plan[0][3]


def test_quasi_static_tasks_are_sample_and_strain_segment():
    ts = _tasks(2)
    assert [(t.sample, t.first, t.last, t.final) for t in ts] == [
        (0, 0, 2, False),
        (0, 2, 4, True),
        (1, 0, 2, False),
        (1, 2, 4, True),
    ]
    assert ts[1].label() == "sample 0 cycles 2-4" and ts[1].key == "r0-s0-c2-4"
    bar = Progress(ts, {0: (None, 0.0, 1e-3, 2)}, show=False)
    for t in ts[:3]:
        bar.finish(t)
    assert bar.line().startswith("ensemble: 3/4 tasks done, 0 running; strain 0.002/0.004; left ")


def test_two_workers_give_the_rows_of_a_single_process_run(tmp_path, cluster, reference):
    ref, ref_summary = reference
    out = tmp_path / "ens"
    te._finish(te._driver(NAME, out, *FLAGS, "--scheduler", cluster, "--segment", "2"))
    te._same_run(out, ref)
    steps = read_steps(ref / "steps.csv")["relax_steps"].reshape(-1, 2)
    assert (steps[:, 0] != steps[:, 1]).any()  # in the batch, a sample's relaxation ends before the other's
    for s in (0, 1):
        name = f"final_sample{s}.data"
        assert (out / name).read_bytes() == (ref / name).read_bytes()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["relaxations"] == ref_summary["relaxations"]  # the counts per criterion, summed over samples
    assert sum(summary["relaxations"].values()) == 8  # 2 samples x 4 strain steps
    for k in ("protocol", "last_step", "samples", "relax", "final_strain", "status", "problems", "failed_samples"):
        assert summary[k] == ref_summary[k], k
    assert summary["ensemble"]["tasks"] == 4
    log = (out / "run.log").read_text()
    assert "2 samples (quasi-static), 4 tasks of up to 2 cycles" in log
    assert log.count(" retries 0, ") == 4 and "worker tcp://" in log


def test_a_killed_driver_resumes_without_redoing_finished_tasks(tmp_path, cluster, reference):
    ref, _ = reference
    out = tmp_path / "ens"
    root = out / "tasks"
    all_tasks = _tasks(1)  # 2 samples x 4 segments of one strain step
    proc = te._driver(NAME, out, *FLAGS, "--scheduler", cluster, "--segment", "1")
    done = lambda: {t.key for t in all_tasks if tk.check_result(tk.result_path(root, t), t) is None}  # noqa: E731
    t0 = time.time()
    while len(done()) < 2:
        assert proc.poll() is None and time.time() - t0 < 200, proc.stderr.read() if proc.poll() is not None else ""
        time.sleep(0.05)
    # a second driver on the folder is refused (the lock) while the first runs
    assert cli.main(["run", NAME, "--out", str(out), *FLAGS, "--scheduler", cluster, "--resume"]) == 2
    te._kill_tree(proc.pid)
    proc.communicate()
    finished = done()
    assert 2 <= len(finished) < len(all_tasks)

    te._finish(te._driver(NAME, out, *FLAGS, "--scheduler", cluster, "--resume"))
    log = te._session_log(out, 2, "quasi-static")
    skipped = {t.key for t in all_tasks if f"task {t.label()}: finished before (result verified), skipped" in log}
    ran = {t.key for t in all_tasks if f"task {t.label()}: worker" in log}
    assert skipped >= finished and not ran & skipped  # no task finished before the kill ran again
    assert len(skipped) + len(ran) == len(all_tasks)
    assert f"{len(skipped)} finished tasks skipped, 0 damaged ones redone, {len(ran)} to run" in log
    te._same_run(out, ref)

    # a truncated result file is detected and redone; nothing else runs
    victim = next(t for t in all_tasks if t.key in finished)
    p = tk.result_path(root, victim)
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    assert tk.check_result(p, victim).startswith("sha256 mismatch")
    te._finish(te._driver(NAME, out, *FLAGS, "--scheduler", cluster, "--resume"))
    log = te._session_log(out, 3, "quasi-static")
    assert f"task {victim.label()}: result file sha256 mismatch" in log
    assert f"{len(all_tasks) - 1} finished tasks skipped, 1 damaged ones redone, 1 to run" in log
    assert tk.check_result(p, victim) is None
    te._same_run(out, ref)
