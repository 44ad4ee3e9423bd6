"""Scene schemas: old spellings still read (with a note), values that must be finite, the registry."""

import pytest

import jamjax
from protocols.framework import registry, scene


def test_old_dem_section_and_cadence_keys_are_read_with_a_note():
    text = '[protocol]\nkind = "dem-run"\nsteps = 10\nsave_every = 5\ncheckpoint_every = 10\n[dem]\nmu = 0.3\n'
    sc = scene.loads(text)
    assert sc["mechanics"]["mu"] == 0.3 and sc["outputs"]["save_every"] == 5 and sc["outputs"]["checkpoint_every"] == 10
    assert any("[dem] is now [mechanics]" in n for n in sc.notes)
    assert any("protocol.save_every is now outputs.save_every" in n for n in sc.notes)
    assert sc.name("mechanics", "mu") == "dem.mu" and sc.name("mechanics", "kn") == "mechanics.kn"
    with pytest.raises(jamjax.InputError, match=r"dem\.mu and mechanics\.mu are both set"):
        scene.loads(text + "[mechanics]\nmu = 0.5\n")


@pytest.mark.parametrize("name", ["frictionless-aqs-small", "frictional-rate-small"])
def test_the_retired_dtype_key_reads_float64_with_a_note_and_refuses_float32_in_one_line(name):
    sc = scene.load(name, ['mechanics.dtype="float64"'])
    assert "dtype" not in sc["mechanics"]
    assert any("mechanics.dtype is no longer a key: jamjax runs in float64 only" in n for n in sc.notes)
    with pytest.raises(jamjax.InputError, match="float32") as e:
        scene.load(name, ['mechanics.dtype="float32"'])
    assert "\n" not in str(e.value) and "float64" in str(e.value)
    with pytest.raises(jamjax.InputError, match=r"mechanics\.dtype = 'float16': no longer a key"):
        scene.load(name, ['mechanics.dtype="float16"'])


@pytest.mark.parametrize(
    "override, key",
    [
        ("system.phi=nan", "system.phi"),
        ("prepare.anneal_temperature=inf", "prepare.anneal_temperature"),
        ("protocol.gamma_max=inf", "protocol.gamma_max"),
        ("protocol.dg=nan", "protocol.dg"),
        ("system.ratio=nan", "system.ratio"),
        ("system.seed=-1", "system.seed"),
        ("prepare.search_dphi_min=0.1", "prepare.search_dphi_min"),
    ],
)
def test_non_finite_and_impossible_values_name_the_key(override, key):
    with pytest.raises(jamjax.InputError, match=key.replace(".", r"\.")):
        sc = scene.load("frictionless-aqs-small", [override])
        registry.protocol(sc.kind)(sc)  # cross-key rules are checked when the protocol is built


def test_every_bundled_scene_names_a_registered_protocol():
    for name in scene.bundled_scenes():
        assert scene.load(name).kind in registry.KINDS
    with pytest.raises(jamjax.InputError, match="choose one of aqs, dem-run"):
        scene.loads('[protocol]\nkind = "nope"\n')


@pytest.mark.parametrize("n", [2, 3, 4, 6])
def test_aqs_refuses_boxes_too_small_for_the_minimum_image(n):
    sc = scene.load("frictionless-aqs-small", [f"system.n={n}"])
    with pytest.raises(jamjax.InputError, match=rf"system\.n = {n}: the box side .* use system\.n >= \d+"):
        registry.protocol(sc.kind)(sc)
    registry.protocol(sc.kind)(scene.load("frictionless-aqs-small", ["system.n=16"]))  # large enough


def test_a_skin_too_thin_for_fire_names_the_key():
    sc = scene.load("frictionless-aqs-small", ["mechanics.skin=0.2", 'mechanics.neighbor="cell-list"'])
    with pytest.raises(jamjax.InputError, match=r"mechanics\.skin = 0\.2: .* use mechanics\.skin > 0\.2"):
        registry.protocol(sc.kind)(sc)


def test_paths_given_with_set_are_relative_to_the_working_directory(tmp_path, monkeypatch):
    """--set initial.lammps_data=start.data is the working directory's start.data (not protocols/scenes/);
    a path inside a scene file is relative to that file."""
    from jamjax import lammps_io, packing
    from protocols.cli import main
    from protocols.framework import cost

    work, elsewhere = tmp_path / "work", tmp_path / "scenes"
    work.mkdir(), elsewhere.mkdir()
    lammps_io.write_data(work / "start.data", packing.random_packing(64, 0.8, seed=2))
    lammps_io.write_data(elsewhere / "start.data", packing.random_packing(80, 0.8, seed=2))
    monkeypatch.chdir(work)
    sc = scene.load("dem-run-small", ["initial.lammps_data=start.data"])
    assert sc.config["initial"]["lammps_data"] == str(work / "start.data") and cost.data_file_n(sc) == 64
    (elsewhere / "s.toml").write_text('[initial]\nlammps_data = "start.data"\n[protocol]\nkind = "dem-run"\n')
    assert cost.data_file_n(scene.load(str(elsewhere / "s.toml"))) == 80  # the scene file's neighbour
    set_ = ["--set", "initial.lammps_data=start.data", "--set", "protocol.steps=10", "--set", "outputs.dumps=false"]
    set_ += ["--set", "outputs.save_every=10", "--set", "outputs.checkpoint_every=10"]
    assert main(["run", "dem-run-small", *set_, "--out", "out", "--no-progress"]) == 0
    import h5py

    with h5py.File(work / "out" / "trajectory.h5") as h:
        assert h["radii"].shape == (64,)


def test_bench_takes_a_relative_work_folder(tmp_path, monkeypatch):
    from protocols import tradeoff
    from protocols.tradeoff import run as tradeoff_run

    seen = []

    def fake_run_one(scene_name, overrides, work, cache):
        seen.append((work, overrides))
        return dict(error="stop here")

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(tradeoff_run, "run_one", fake_run_one)  # where run_knob looks it up
    with pytest.raises(ValueError, match="failed: stop here"):
        tradeoff.run_knob("frictionless-aqs-small", "aqs_dg", work="runs/bench", log=lambda *a: None)
    assert seen and seen[0][0] == tmp_path / "runs" / "bench" and seen[0][0].is_absolute()
    assert (tmp_path / "runs" / "bench").is_dir()
