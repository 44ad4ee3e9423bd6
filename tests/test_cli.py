"""The command line: one line per error, the exit statuses (2 bad input, 1 a failed sample), and
the inputs that used to give tracebacks."""

import pytest

from protocols.cli import main
from protocols.framework import registry


@pytest.fixture
def fake_kind(monkeypatch):
    monkeypatch.setitem(registry.KINDS, "fake", ("tests.fake_protocol", "a protocol with trivial physics"))


def _scene(tmp_path, extra=""):
    f = tmp_path / "fake.toml"
    f.write_text(f'[protocol]\nkind = "fake"\nsteps = 3\n{extra}\n[outputs]\nsave_every = 1\ncheckpoint_every = 2\n')
    return str(f)


def test_a_failed_sample_exits_1_and_is_named(tmp_path, capsys, fake_kind):
    assert main(["run", _scene(tmp_path), "--out", str(tmp_path / "ok"), "--no-progress"]) == 0
    rc = main(["run", _scene(tmp_path, "fail_sample = 1"), "--out", str(tmp_path / "bad"), "--no-progress"])
    out = capsys.readouterr()
    assert rc == 1 and "FAILED: sample 1: made to fail at step 3" in out.out and "failed samples [1]" in out.err
    assert "Traceback" not in out.err


@pytest.mark.parametrize(
    "args, message",
    [
        (["run", "{dir}", "--out", "{out}"], "is a directory"),
        (["run", "{scene}", "--out", "{file}"], "is a file; give a directory"),
        (["rigidity", "{dir}"], "is a directory"),
        (["rigidity", "{empty}"], "is empty"),
        (["rigidity", "{binary}", "--format", "edgelist"], "not a text file"),
        (["rigidity", "{edges}", "--contact-tol", "-1"], "--contact-tol -1.0"),
        (["run", "{scene}", "--out", "{out}", "--resume"], "no checkpoint.npz"),
    ],
)
def test_bad_inputs_get_one_line_and_status_2(tmp_path, capsys, fake_kind, args, message):
    (tmp_path / "a_file").write_text("x")
    (tmp_path / "empty.txt").write_text("")
    (tmp_path / "bin.dat").write_bytes(b"\xff\xfe\x00\x01")
    (tmp_path / "edges.txt").write_text("0 1\n1 2\n")
    names = dict(
        dir=str(tmp_path),
        out=str(tmp_path / "out"),
        file=str(tmp_path / "a_file"),
        scene=_scene(tmp_path),
        empty=str(tmp_path / "empty.txt"),
        binary=str(tmp_path / "bin.dat"),
        edges=str(tmp_path / "edges.txt"),
    )
    rc = main([a.format(**names) for a in args])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_keys_lists_every_key_with_its_default(capsys):
    assert main(["keys", "quasi-static"]) == 0
    out = capsys.readouterr().out
    assert "protocol.ke_tol" in out and "1e-19" in out and "mechanics.mu" in out and "outputs.save_every" in out


def test_a_rate_series_prints_the_files_under_each_rate(tmp_path, capsys, monkeypatch):
    from protocols import cli

    runs = [{"shear_rate": r, "effective_rate": r, "dir": f"rate_{r:g}"} for r in (1e-3, 1e-4)]
    monkeypatch.setattr(cli, "_run_scene", lambda *a: {"protocol": "finite-rate", "runs": runs, "failed_samples": []})
    out = tmp_path / "series"
    assert main(["run", "frictional-rate-small", "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert str(out / "index.json") in text
    for r in runs:
        assert str(out / r["dir"] / "steps.csv") in text and str(out / r["dir"] / "trajectory.h5") in text
    assert str(out / "steps.csv") not in text and str(out / "trajectory.h5") not in text


def _files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_refused_run_leaves_no_folder_lock_or_log(tmp_path, capsys, fake_kind, monkeypatch):
    # a scene error found during the preparation (a missing data file)
    out = tmp_path / "a" / "b"
    rc = main(["run", "dem-run-small", "--set", "initial.lammps_data=nope.data", "--out", str(out), "--no-progress"])
    assert rc == 2 and "nope.data" in capsys.readouterr().err and not (tmp_path / "a").exists()
    # bad input refused before the protocol is built
    rc = main(["run", "dem-run-small", "--set", "outputs.save_every=7", "--out", str(out), "--no-progress"])
    assert rc == 2 and not (tmp_path / "a").exists()
    # too little memory
    from protocols.framework import cost

    monkeypatch.setattr(cost, "available_bytes", lambda: (1000, "MemAvailable in /proc/meminfo"))
    rc = main(["run", "dem-run-small", "--out", str(out)])
    assert rc == 2 and "estimated peak memory" in capsys.readouterr().err and not (tmp_path / "a").exists()
    # a refused --overwrite keeps the old run as it was
    monkeypatch.undo()
    monkeypatch.setitem(registry.KINDS, "fake", ("tests.fake_protocol", "a protocol with trivial physics"))
    done = tmp_path / "done"
    assert main(["run", _scene(tmp_path), "--out", str(done), "--no-progress"]) == 0
    before = _files(done)
    assert ".jamjax.lock" not in before and "run.log" in before  # a finished run removes its lock
    rc = main(["run", _scene(tmp_path, "fail_sample = -5"), "--out", str(done), "--overwrite"])
    assert rc == 2 and _files(done) == before


@pytest.mark.parametrize("damage", ["steps.csv deleted", "steps.csv cut", "trajectory.h5 truncated"])
def test_resume_checks_every_file_before_it_touches_anything(tmp_path, capsys, fake_kind, damage):
    out = tmp_path / "run"
    assert main(["run", _scene(tmp_path), "--out", str(out), "--no-progress"]) == 0
    if damage == "steps.csv deleted":
        (out / "steps.csv").unlink()
    elif damage == "steps.csv cut":
        lines = (out / "steps.csv").read_text().splitlines(keepends=True)
        (out / "steps.csv").write_text("".join(lines[:3]))
    else:
        data = (out / "trajectory.h5").read_bytes()
        (out / "trajectory.h5").write_bytes(data[: len(data) // 2])
    before = _files(out)
    capsys.readouterr()
    rc = main(["run", _scene(tmp_path), "--out", str(out), "--resume", "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--resume" in err[0] and "--overwrite" in err[0], err
    assert ("steps.csv" if "steps" in damage else "trajectory.h5") in err[0]
    assert _files(out) == before  # byte for byte, and no lock left


def test_the_finished_resume_and_a_dry_run_write_nothing_new(tmp_path, capsys, fake_kind):
    out = tmp_path / "run"
    assert main(["run", _scene(tmp_path), "--out", str(out), "--no-progress"]) == 0
    assert main(["run", _scene(tmp_path), "--out", str(out), "--resume", "--no-progress"]) == 0
    assert not (out / ".jamjax.lock").exists()
    assert main(["run", _scene(tmp_path), "--dry-run"]) == 0
    assert "no cost model for protocol 'fake'" in capsys.readouterr().out
