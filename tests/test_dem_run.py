"""The dem-run protocol: outputs, LAMMPS data in and dumps out, bitwise resume."""

import json
import pathlib

import h5py
import numpy as np
import pytest

import jamjax  # noqa: F401
from jamjax import lammps_io, packing
from jamjax.errors import InputError
from protocols import dem_run
from protocols.framework import scene as scene_mod
from protocols.framework.outputs import read_steps

SCENE = """
[system]
n = 64
phi = 0.82
samples = 2
relax_steps = 50
[protocol]
kind = "dem-run"
steps = {steps}
save_every = 50
checkpoint_every = 100
[outputs]
dumps = true
"""


def make_scene(text, path=None):
    import tomllib

    raw = tomllib.loads(text)
    schema = scene_mod.merge_schema(scene_mod.COMMON, dem_run.SCHEMA)
    return scene_mod.Scene(scene_mod.validate(raw, schema), text, path)


def test_run_writes_outputs_and_resume_is_bitwise(tmp_path):
    full = make_scene(SCENE.format(steps=300))
    s_full = dem_run.run(full, tmp_path / "full", progress=False)
    assert s_full["all_ok"] and s_full["steps"] == 300
    # "killed" at step 200 (the last checkpoint), then resumed to 300
    dem_run.run(make_scene(SCENE.format(steps=200)), tmp_path / "part", progress=False)
    dem_run.run(full, tmp_path / "part", resume=True, progress=False)
    a, b = read_steps(tmp_path / "full" / "steps.csv"), read_steps(tmp_path / "part" / "steps.csv")
    assert len(a["step"]) == 2 * 7
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    with h5py.File(tmp_path / "full" / "trajectory.h5") as f, h5py.File(tmp_path / "part" / "trajectory.h5") as g:
        assert f["positions"].shape == (2, 7, 64, 2) and f["omega"].shape == (2, 7, 64)
        for name in ("positions", "velocities", "omega", "saved_steps"):
            np.testing.assert_array_equal(f[name][:], g[name][:])
    for s in range(2):
        assert (tmp_path / "full" / f"dump_sample{s}.lammpstrj").read_text() == (
            tmp_path / "part" / f"dump_sample{s}.lammpstrj"
        ).read_text()
    assert json.loads((tmp_path / "full" / "summary.json").read_text())["status"] == ["ok", "ok"]


def test_start_from_lammps_data_and_dump_round_trip(tmp_path):
    p = packing.random_packing(64, 0.8, seed=2)
    rng = np.random.default_rng(0)
    lammps_io.write_data(tmp_path / "start.data", p, 0.1 * rng.normal(size=(64, 2)), 0.1 * rng.normal(size=64))
    text = """
[initial]
lammps_data = "start.data"
[protocol]
kind = "dem-run"
steps = 100
save_every = 100
checkpoint_every = 100
"""
    sc = make_scene(text, tmp_path / "scene.toml")
    dem_run.run(sc, tmp_path / "out", progress=False)
    dump = (tmp_path / "out" / "dump_sample0.lammpstrj").read_text().split("ITEM: TIMESTEP\n")[1:]
    assert len(dump) == 2
    first = np.array([list(map(float, l.split())) for l in dump[0].splitlines()[8:]])
    np.testing.assert_allclose(first[:, 3:5], p.cartesian(), atol=1e-12)
    with h5py.File(tmp_path / "out" / "trajectory.h5") as f:
        np.testing.assert_allclose(f["positions"][0, 0], p.cartesian(), atol=1e-12)


def test_bad_scene_values_are_refused(tmp_path):
    with pytest.raises(InputError, match="protocol.checkpoint_every = 75"):
        dem_run.run(
            make_scene(SCENE.format(steps=100).replace("checkpoint_every = 100", "checkpoint_every = 75")),
            tmp_path,
            progress=False,
        )
    with pytest.raises(InputError, match="initial.lammps_data"):
        dem_run.run(
            make_scene('[initial]\nlammps_data = "nope.data"\n[protocol]\nkind = "dem-run"\n', tmp_path / "s.toml"),
            tmp_path,
            progress=False,
        )
    with pytest.raises(InputError, match="dem.mu"):
        make_scene('[dem]\nmu = -1.0\n[protocol]\nkind = "dem-run"\n')


def test_bundled_scene_validates():
    path = pathlib.Path(dem_run.__file__).parent / "scenes" / "dem-run-small.toml"
    sc = make_scene(path.read_text(), path)
    assert sc["system"]["n"] == 256 and sc["protocol"]["steps"] >= 1000


def test_frictionless_scene_carries_no_rotations(tmp_path):
    text = SCENE.format(steps=100) + "[dem]\nfrictional = false\n"
    s = dem_run.run(make_scene(text), tmp_path, progress=False)
    assert s["all_ok"]
    with h5py.File(tmp_path / "trajectory.h5") as f:
        np.testing.assert_array_equal(f["omega"][:], 0.0)
    rows = read_steps(tmp_path / "steps.csv")
    np.testing.assert_array_equal(rows["rotational_energy"], 0.0)
    assert np.all(rows["n_contacts"] > 0)
