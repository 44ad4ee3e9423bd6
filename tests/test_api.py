"""protocols.api: run a scene as `jamjax run` does, open a run folder (scene, steps, frames, analysis)."""

import numpy as np
import pytest

from jamjax.errors import InputError
from protocols import api
from protocols.cli import main
from protocols.framework import registry
from tests.test_frictional_inputs import _series


@pytest.fixture
def fake_scene(tmp_path, monkeypatch):
    monkeypatch.setitem(registry.KINDS, "fake", ("tests.fake_protocol", "a protocol with trivial physics"))
    f = tmp_path / "fake.toml"
    f.write_text('[protocol]\nkind = "fake"\nsteps = 3\n[outputs]\nsave_every = 1\ncheckpoint_every = 2\n')
    return str(f)


def test_run_is_the_cli_run_and_open_run_reads_it(tmp_path, fake_scene):
    s = api.run(fake_scene, tmp_path / "api", overrides=["protocol.steps=4"])
    assert main(["run", fake_scene, "--set", "protocol.steps=4", "--out", str(tmp_path / "cli"), "--no-progress"]) == 0
    files = sorted(p.name for p in (tmp_path / "api").iterdir())
    assert files == sorted(p.name for p in (tmp_path / "cli").iterdir())
    for f in ("steps.csv", "checkpoint.npz"):
        assert (tmp_path / "api" / f).read_bytes() == (tmp_path / "cli" / f).read_bytes()
    assert s["last_step"] == 4
    r = api.open_run(tmp_path / "api")
    assert r.protocol == "fake" and r.scene["protocol"]["steps"] == 4 and r.analysis is None
    assert r.steps["step"].tolist() == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4] and r.saved_steps.tolist() == [0, 1, 2, 3, 4]
    snap = r.frame(step=2, sample=1)
    assert snap.positions.shape == (2, 2) and snap.step == 2 and snap.cluster_label is None
    assert np.array_equal(r.frame(sample=1).positions, r.frame(frame=4, sample=1).positions)
    with pytest.raises(ValueError, match="step 7 has no saved frame"):
        r.frame(step=7)
    with pytest.raises(ValueError, match="--sample 2 out of range"):
        r.frame(sample=2)
    with pytest.raises(InputError, match="already holds a run"):
        api.run(fake_scene, tmp_path / "api")
    api.run(fake_scene, tmp_path / "api", overrides=["protocol.steps=6"], resume=True)
    assert api.open_run(tmp_path / "api").steps["step"].max() == 6


def test_open_run_of_a_series_and_refusals(tmp_path):
    _series(tmp_path / "s")
    r = api.open_run(tmp_path / "s")
    assert sorted(r.runs) == [1e-4, 1e-3] and r.runs[1e-3].steps["step"].max() == 3
    with pytest.raises(ValueError, match="is a rate series"):
        r.frame()
    (tmp_path / "s" / "rate_0.001" / "summary.json").unlink()
    with pytest.raises(ValueError, match="has not finished"):
        api.open_run(tmp_path / "s")
    with pytest.raises(ValueError, match="no such directory"):
        api.open_run(tmp_path / "nope")
