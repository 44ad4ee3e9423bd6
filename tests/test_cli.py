"""The command line: one line per error, the exit statuses (2 bad input, 1 a failed sample), and
the inputs that used to give tracebacks."""

import pytest

from protocols import registry
from protocols.cli import main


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
