"""Bad input to the frictional protocols, rate series, `jamjax analyze` and `jamjax rigidity`: one line
naming the value, a non-zero exit, nothing run and nothing written (docs/bad-input.md)."""

import dataclasses
import os
import subprocess
import sys

import pytest

from jamjax.errors import InputError
from protocols.framework import folder, run_folders, runner, series
from tests.fake_protocol import Fake, scene

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def jamjax(*args, cwd=None):
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    code = "import sys; from protocols.cli import main; sys.exit(main(sys.argv[1:]))"
    p = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=env, cwd=cwd)
    return p.returncode, p.stdout, p.stderr


RATE, QS = "frictional-rate-small", "frictional-quasistatic-small"


@pytest.mark.parametrize(
    "name, sets, message",
    [
        (RATE, ["protocol.shear_rate=[1e-3,1e-4,1e-3]"], "the rate 0.001 is listed twice"),
        (RATE, ["protocol.shear_rate=[1e-4,1.000004e-4]"], "would both be written to rate_0.0001/"),
        # the second rate is refused before the first starts (no folder is created)
        (RATE, ["protocol.shear_rate=[1e-4,1.0]"], "protocol.shear_rate = 1: dg / (gdot dt)"),
        (RATE, ["protocol.shear_rate=[1e-4,-1e-3]"], "give a positive number"),
        (RATE, ["protocol.rate_samples=[1]"], "protocol.rate_samples has 1 entries for 2 shear rates"),
        (RATE, ["protocol.gamma_max=5e-5"], "protocol.gamma_max = 5e-05: less than one strain step"),
        (RATE, ["protocol.dg=0.1"], "protocol.dg = 0.1 is out of range"),
        (RATE, ["analysis.w_fit_rates=[3e-3]"], "0.003 is not one of the run's rates"),
        (RATE, ["analysis.delta_m=1.5"], "analysis.delta_m = 1.5 >= mechanics.mu = 1"),
        (RATE, ["analysis.force_threshold=1.0"], "analysis.force_threshold = 1.0 is out of range"),
        (RATE, ["mechanics.frictional=false", "analysis.l=4"], "(2, l) pebble game"),
        (RATE, ["mechanics.mu=-1"], "mechanics.mu = -1.0 is out of range"),
        (RATE, ["mechanics.dt=5.0"], "beyond the stability limit"),
        (RATE, ["prepare.f_tol=1e-20"], "prepare.f_tol = 1e-20 is below what float64 can resolve"),
        (RATE, ["protocol.force_tol=1e-9"], "protocol.force_tol belongs to the quasi-static protocol"),
        (RATE, ["prepare.anneal_steps=10"], "prepare.anneal_steps belongs to the aqs protocol"),
        (RATE, ["outputs.checkpoint_every=75"], "not a multiple of outputs.save_every"),
        (QS, ["protocol.shear_rate=1e-3"], "protocol.shear_rate belongs to the finite-rate protocol"),
        (QS, ["protocol.check_every=500", "protocol.max_relax_steps=100"], "protocol.check_every = 500 >"),
        (QS, ["protocol.max_relax_steps=0"], "protocol.max_relax_steps = 0 is out of range"),
        (QS, ["protocol.balance_tol=2.0"], "protocol.balance_tol = 2.0 is out of range"),
        (QS, ["analysis.w_fit_rates=[1e-3]"], "a quasi-static run has no shear rates"),
    ],
)
def test_impossible_frictional_values_are_refused_before_anything_runs(tmp_path, name, sets, message):
    out = tmp_path / "out"
    rc, _, err = jamjax("run", name, *[a for s in sets for a in ("--set", s)], "--out", str(out), "--no-progress")
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert not out.exists()


def test_a_gamma_max_at_or_below_the_start_strain_is_refused(tmp_path):
    from jamjax import lammps_io, packing

    pk = packing.random_packing(64, 0.82, seed=1)
    lammps_io.write_data(tmp_path / "start.data", dataclasses.replace(pk, tilt=0.05, strain=0.05))
    for gmax in ("0.03", "0.05"):
        sets = ["--set", "initial.lammps_data=start.data", "--set", f"protocol.gamma_max={gmax}"]
        rc, _, err = jamjax("run", QS, *sets, "--out", "out", cwd=tmp_path)
        assert rc == 2 and "is at or below the start's strain 0.05" in err and not (tmp_path / "out").exists(), err


def _series(out, rates=(1e-3, 1e-4), steps=3, seed=0, **kw):
    scenes = [(r, scene(protocol__steps=steps, system__seed=seed + k)) for k, r in enumerate(rates)]
    return runner.run_series(scenes, out, Fake, progress=False, log=lambda *a: None, **kw)


def _files(d):
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def test_a_series_folder_is_one_run(tmp_path):
    out = tmp_path / "s"
    with pytest.raises(InputError, match="nothing to resume"):
        _series(out, resume=True)
    assert not out.exists()
    out.mkdir()
    with pytest.raises(InputError, match="nothing to resume"):
        _series(out, resume=True)
    _series(out)
    assert {"series.json", "index.json", "summary.json", "rate_0.001/steps.csv"} <= set(_files(out))
    assert not (out / folder.LOCK).exists()
    before = _files(out)
    with pytest.raises(InputError, match="already holds a rate series"):
        _series(out)
    with pytest.raises(InputError, match="the scene now gives"):
        _series(out, rates=(1e-3, 2e-4), resume=True)
    with pytest.raises(InputError, match="written by a different scene"):
        _series(out, seed=5, resume=True)  # only the end of the run may change
    assert _files(out) == before
    _series(out, resume=True)  # finished: nothing rewritten
    assert _files(out) == before
    with folder.run_lock(out), pytest.raises(InputError, match="being written by another jamjax run"):
        _series(out, resume=True)
    # a single run never goes into a series folder, nor a series into a single run's folder
    with pytest.raises(InputError, match="a single run is never written into a series folder"):
        runner.run(Fake(scene(), log=lambda *a: None), out, overwrite=True, progress=False)
    single = tmp_path / "one"
    runner.run(Fake(scene(), log=lambda *a: None), single, progress=False)
    with pytest.raises(InputError, match="a rate series is never written into a single run's folder"):
        _series(single, overwrite=True)
    # --overwrite clears the old series whole (its rate folders included)
    _series(out, rates=(1e-2,), overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == ["index.json", "rate_0.01", "series.json", "summary.json"]


def test_a_finished_rate_is_kept_when_a_killed_series_resumes(tmp_path):
    out = tmp_path / "s"
    _series(out)
    (out / "index.json").unlink()
    (out / "summary.json").unlink()  # as if killed before the end of the series
    kept = _files(out / "rate_0.001")
    _series(out, steps=4, rates=(1e-3, 1e-4), resume=True)  # extended: both continue
    assert _files(out / "rate_0.001") != kept
    kept = _files(out / "rate_0.001")
    (out / "rate_0.0001" / "summary.json").unlink()
    _series(out, steps=4, resume=True)
    assert _files(out / "rate_0.001") == kept and (out / "index.json").exists()


def _fake_run(d):
    runner.run(Fake(scene(protocol__steps=4), log=lambda *a: None), d, progress=False)


@pytest.mark.parametrize("case", ["empty", "partial", "truncated steps", "truncated h5", "foreign", "locked"])
def test_analyze_and_rigidity_refuse_folders_they_cannot_read(tmp_path, case):
    d = tmp_path / "run"
    d.mkdir()
    if case != "empty":
        _fake_run(d)
    if case == "partial":
        (d / "summary.json").unlink()
    elif case == "truncated steps":
        (d / "steps.csv").write_bytes((d / "steps.csv").read_bytes()[:-3])
    elif case == "truncated h5":
        data = (d / "trajectory.h5").read_bytes()
        (d / "trajectory.h5").write_bytes(data[: len(data) // 2])
    before = _files(d)
    cmds = [["analyze", str(d)], ["rigidity", str(d)], ["rigidity", str(d / "trajectory.h5")]]
    # the frames of a killed run's trajectory.h5 (or one beside a cut steps.csv) can be read alone;
    # the fake run's trajectory is a valid one of 2 disks
    n = {"empty": 1, "partial": 2, "truncated steps": 2, "foreign": 1}.get(case, 3)
    for args in cmds[:n]:
        if case == "locked":
            with folder.run_lock(d):
                rc, _, err = jamjax(*args)
        else:
            rc, _, err = jamjax(*args)
        assert rc == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, (args, err)
        word = {"empty": "is empty", "partial": "has not finished", "truncated steps": "steps.csv is truncated"}
        word.update({"truncated h5": "truncated or damaged", "foreign": "protocol = 'fake'", "locked": "being written"})
        assert word[case] in err, (args, err)
        assert _files(d) == before


@pytest.mark.parametrize(
    "args, message",
    [
        (["--frame", "5"], "--frame 5 out of range"),
        (["--frame", "-6"], "--frame -6 out of range"),
        (["--sample", "-1"], "--sample -1 out of range"),
        (["--sample", "2"], "--sample 2 out of range"),
    ],
)
def test_rigidity_refuses_frames_and_samples_outside_the_trajectory(tmp_path, args, message):
    _fake_run(tmp_path / "run")  # 2 samples, frames at steps 0, 2, 4
    rc, _, err = jamjax("rigidity", str(tmp_path / "run" / "trajectory.h5"), *args)
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize(
    "args, message",
    [
        (["--n-boot", "-1"], "--n-boot -1"),
        (["--s-min", "0"], "--s-min 0"),
        (["--half-width", "nan"], "--half-width nan"),
        (["--w-fit-rates", "1e-3,x"], "--w-fit-rates '1e-3,x'"),
        (["--w-fit-rates=-1e-3"], "give positive shear rates"),
    ],
)
def test_analyze_refuses_impossible_options(tmp_path, args, message):
    _fake_run(tmp_path / "run")
    rc, _, err = jamjax("analyze", str(tmp_path / "run"), *args)
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1, err


def test_the_lock_name_is_the_runners():
    assert run_folders.LOCK == folder.LOCK and run_folders.SERIES == series.SERIES
