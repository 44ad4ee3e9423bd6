"""What a person sees on the console: the demo without warnings, bundled scenes without rename notes,
a sample that starts jammed, the Ctrl-C message on its own line, `jamjax rigidity` readable or JSON,
`make test` with its skip reasons."""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

from protocols import cli
from protocols.framework import scene
from tests.test_frictional_inputs import jamjax

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_bundled_scenes_use_the_current_spelling():
    for name in scene.bundled_scenes():
        assert scene.load(name).notes == [], name


def test_the_demo_shears_aqs_to_0_2_without_the_stop_rule_and_the_readme_says_so():
    sc = scene.load(cli.DEMO_SCENE, cli.DEMO_AQS)
    assert sc["protocol"]["gamma_max"] == 0.2 and sc["protocol"]["stop_after_jammed"] == 0
    fr = scene.load(cli.DEMO_FRICTIONAL[0], cli.DEMO_FRICTIONAL[1])
    readme = (ROOT / "README.md").read_text()
    assert "strain 0.2 with the scene's stop rule off" in readme
    assert (
        f"N = {fr['system']['n']}, {fr['system']['samples']} samples, strain {fr['protocol']['gamma_max']:g}" in readme
    )


def test_a_sample_that_starts_jammed_is_said_on_the_console(tmp_path):
    sets = ["system.n=32", "system.samples=1", "system.phi=0.9", "prepare.anneal=false", "protocol.gamma_max=0.004"]
    sets += ["protocol.stop_after_jammed=0", "outputs.plot=false"]
    args = [a for s in sets for a in ("--set", s)]
    rc, out, err = jamjax("run", "frictionless-aqs-small", *args, "--out", str(tmp_path / "a"), "--no-progress")
    assert rc == 0, err
    assert "note: sample 0 starts jammed (phi_j = " in out and "<= phi = 0.9" in out
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["starts_jammed"] == [True]


def test_the_interrupt_message_starts_on_its_own_line(tmp_path):
    (tmp_path / "fake.toml").write_text('[protocol]\nkind = "fake"\nsteps = 40\nsleep = 0.2\n')
    code = (
        "import sys; from protocols import cli; from protocols.framework import registry\n"
        "registry.KINDS['fake'] = ('tests.fake_protocol', 'trivial')\n"
        "sys.exit(cli.main(['run', sys.argv[1], '--out', sys.argv[2]]))"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = tmp_path / "run"
    p = subprocess.Popen(
        [sys.executable, "-c", code, str(tmp_path / "fake.toml"), str(out)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    t0 = time.time()
    while not ((out / "steps.csv").exists() and len((out / "steps.csv").read_text().splitlines()) > 6):
        assert time.time() - t0 < 120 and p.poll() is None
        time.sleep(0.1)
    p.send_signal(signal.SIGINT)
    text, _ = p.communicate(timeout=60)
    assert p.returncode == 130
    lines = text.split("\n")
    assert any(line.startswith("interrupted at step") for line in lines), text
    assert any(line.startswith("jamjax: interrupted;") for line in lines), text


def test_rigidity_prints_a_readable_summary_or_json(tmp_path):
    from tests.test_frictional_inputs import _fake_run

    _fake_run(tmp_path / "run")
    f = str(tmp_path / "run" / "trajectory.h5")
    rc, text, err = jamjax("rigidity", f, "--frame", "1", "--text")
    assert rc == 0, err
    assert text.splitlines()[0].startswith(f"{f}, sample 0, frame 1 (step 2, strain ")
    assert "(2,2) pebble game on 2 nodes" in text and "independent" in text and "--json" in text
    with pytest.raises(json.JSONDecodeError):
        json.loads(text)
    for args in (["--json"], []):  # piped: JSON, as scripts read it
        rc, out, _ = jamjax("rigidity", f, "--frame", "1", *args)
        assert rc == 0 and json.loads(out)["frame"] == 1


def test_make_test_shows_the_skip_reasons():
    make = (ROOT / "Makefile").read_text()
    test = make[make.index("\ntest:") :].split("\n\n")[0]
    assert "pytest -q -rs" in test


def test_make_notebooks_installs_the_pinned_extra_and_executes_every_notebook():
    import tomllib

    extra = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]["notebooks"]
    assert sorted(e.split("==")[0] for e in extra) == ["ipykernel", "nbconvert"] and all("==" in e for e in extra)
    make = (ROOT / "Makefile").read_text()
    target = make[make.index("\nnotebooks:") :].split("\n\n")[0]
    assert '".[notebooks]"' in target and "nbconvert --to notebook --execute" in target and "*.ipynb" in target
    readme = (ROOT / "README.md").read_text()
    assert "source .venv/bin/activate" in readme and "make notebooks" in readme and "rigidity.PebbleGame" in readme
