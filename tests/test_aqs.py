"""AQS protocol end to end: outputs, resume bit for bit, scene validation, CLI."""

import json

import h5py
import numpy as np
import pytest

import jamjax
from protocols import aqs
from protocols.cli import main
from protocols.framework import scene
from protocols.framework.outputs import StepsTable, read_steps

TINY = [
    "system.n=32",
    "system.samples=2",
    "system.phi=0.83",
    "prepare.anneal_steps=2000",
    "prepare.search_dphi_min=1e-4",
    "protocol.dg=0.002",
    "protocol.gamma_max=0.02",
    "outputs.save_every=2",
    "outputs.checkpoint_every=4",
    "outputs.plot=false",
]


def _run(out, overrides=(), resume=False):
    sc = scene.load("frictionless-aqs-small", TINY + list(overrides))
    return aqs.run(sc, out, resume=resume, progress=False, log=lambda *a: None)


def test_outputs_have_the_contract_columns_and_shapes(tmp_path):
    summary = _run(tmp_path)
    d = read_steps(tmp_path / "steps.csv")
    for col in [
        "sample",
        "step",
        "strain",
        "energy_per_particle",
        "pressure",
        "shear_stress",
        "z",
        "z_nr",
        "n_rattlers",
        "max_force",
        "iterations",
        "converged",
        "jammed",
    ]:
        assert col in d
    assert len(d["step"]) == 2 * 11  # samples x (step 0 .. 10)
    np.testing.assert_allclose(d["strain"][d["sample"] == 0], np.arange(11) * 0.002, atol=1e-15)
    assert np.all(d["converged"] == 1) and np.all(d["max_force"] < 1e-12)
    assert np.all((d["jammed"] == 1) == (d["energy_per_particle"] > 1e-16))
    with h5py.File(tmp_path / "trajectory.h5") as h:
        assert h.attrs["format"] == "jamjax-trajectory-1"
        assert "jax" in json.loads(h.attrs["versions"])
        assert "frictionless-aqs-small" in h.attrs["scene"]
        assert h["positions"].shape == (2, 6, 32, 2)
        assert h["saved_steps"][:].tolist() == [0, 2, 4, 6, 8, 10]
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["samples"] == 2 and len(s["phi_j"]) == 2 and s == json.loads(json.dumps(summary, default=str))


def test_resume_after_a_kill_gives_bit_identical_results(tmp_path, monkeypatch):
    full, killed = tmp_path / "full", tmp_path / "killed"
    _run(full)
    calls = {"n": 0}
    orig = StepsTable.append

    def dying_append(self, rows):
        calls["n"] += 1
        if calls["n"] == 7:  # after the checkpoint at step 4, before step 6 is written
            raise KeyboardInterrupt("killed")
        return orig(self, rows)

    monkeypatch.setattr(StepsTable, "append", dying_append)
    with pytest.raises(KeyboardInterrupt):
        _run(killed)
    monkeypatch.setattr(StepsTable, "append", orig)
    assert len(read_steps(killed / "steps.csv")["step"]) == 2 * 6
    _run(killed, resume=True)
    assert (killed / "steps.csv").read_bytes() == (full / "steps.csv").read_bytes()
    with h5py.File(full / "trajectory.h5") as a, h5py.File(killed / "trajectory.h5") as b:
        for name in ("positions", "strain", "tilt", "saved_steps"):
            np.testing.assert_array_equal(a[name][:], b[name][:])


@pytest.mark.parametrize("engine", ["jax", "numba"])
def test_resume_with_a_cell_list_is_bit_identical(tmp_path, monkeypatch, engine):
    opts = [
        f'mechanics.engine="{engine}"',
        "system.n=200",
        "system.samples=1",
        'mechanics.neighbor="cell-list"',
        "system.phi=0.86",
        "prepare.anneal=false",
        "prepare.search_dphi_min=1e-3",
        "protocol.gamma_max=0.012",
    ]
    full, killed = tmp_path / "full", tmp_path / "killed"
    _run(full, opts)
    orig = StepsTable.append
    calls = {"n": 0}

    def dying_append(self, rows):
        calls["n"] += 1
        if calls["n"] == 6:
            raise KeyboardInterrupt("killed")
        return orig(self, rows)

    monkeypatch.setattr(StepsTable, "append", dying_append)
    with pytest.raises(KeyboardInterrupt):
        _run(killed, opts)
    monkeypatch.setattr(StepsTable, "append", orig)
    _run(killed, opts, resume=True)
    assert (killed / "steps.csv").read_bytes() == (full / "steps.csv").read_bytes()


@pytest.mark.parametrize(
    "override, key",
    [
        ("system.phi=1.2", "system.phi"),
        ("system.phi=0", "system.phi"),
        ("system.n=1", "system.n"),
        ("system.ratio=-1.4", "system.ratio"),
        ("mechanics.f_tol=1e-17", "mechanics.f_tol"),
        ("protocol.dg=-0.001", "protocol.dg"),
        ("system.bogus=3", "system.bogus"),
        ('system.n="many"', "system.n"),
        ("system.n=true", "system.n"),
        ("outputs.plot=1", "outputs.plot"),
        ('mechanics.neighbor="octree"', "mechanics.neighbor"),
        ('mechanics.engine="cuda"', "mechanics.engine"),
        ("mechanics.fire_dt_max=0", "mechanics.fire_dt_max"),
        ("mechanics.fire_dt_max=0.9", "mechanics.fire_dt_max"),
    ],
)
def test_impossible_scene_values_are_refused_naming_the_key(override, key):
    with pytest.raises(jamjax.InputError, match=key.replace(".", r"\.")):
        scene.load("frictionless-aqs-small", [override])


def test_fire2_needs_the_numba_engine(tmp_path):
    with pytest.raises(jamjax.InputError, match=r"mechanics\.fire_variant"):
        _run(tmp_path, ['mechanics.fire_variant="fire2"', 'mechanics.engine="jax"'])


def test_unknown_section_and_scene_are_refused(tmp_path):
    with pytest.raises(jamjax.InputError, match=r"unknown section \[sytem\]"):
        scene.load("frictionless-aqs-small", ["sytem.n=4"])
    with pytest.raises(jamjax.InputError, match="bundled scenes"):
        scene.load("no-such-scene")
    bad = tmp_path / "s.toml"
    bad.write_text("[protocol]\nkind = 'aqs'\n[system]\nn = 10\nn_samples = 2\n")
    with pytest.raises(jamjax.InputError, match=r"system\.n_samples"):
        scene.load(bad)


def test_bundled_scenes_load_and_paper_scene_matches_the_paper():
    names = scene.bundled_scenes()
    assert {"frictionless-aqs-small", "frictionless-aqs-paper"} <= set(names)
    for name in names:
        scene.load(name)
    small = scene.load("frictionless-aqs-small")
    assert small["system"]["n"] <= 256
    paper = scene.load("frictionless-aqs-paper")
    assert (paper["system"]["n"], paper["system"]["samples"], paper["system"]["phi"], paper["protocol"]["dg"]) == (
        16384,
        3,
        0.8485,
        5e-4,
    )


def test_cli_reports_errors_without_traceback(tmp_path, capsys):
    rc = main(["run", "frictionless-aqs-small", "--out", str(tmp_path), "--set", "system.phi=1.5"])
    err = capsys.readouterr().err
    assert rc == 2 and "system.phi" in err and "Traceback" not in err
    rc = main(["run", "frictionless-aqs-small", "--out", str(tmp_path), "--set", "nodot"])
    assert rc == 2 and "section.key=value" in capsys.readouterr().err


def test_rigidity_of_every_saved_frame(tmp_path):
    from protocols.rigidity_steps import COLUMNS, analyse_trajectory

    _run(tmp_path, ["system.phi=0.86", "prepare.anneal=false"])  # jammed from the start
    rows = analyse_trajectory(tmp_path / "trajectory.h5", tmp_path / "rigidity.csv")
    steps = read_steps(tmp_path / "steps.csv")
    assert len(rows) == 2 * 6 and list(read_steps(tmp_path / "rigidity.csv")) == COLUMNS
    assert steps["jammed"].any()
    for r in rows:
        k = (steps["sample"] == r["sample"]) & (steps["step"] == r["step"])
        # the NumPy analysis of the saved positions agrees with the engine's own counts
        assert r["n_contacts"] == steps["n_contacts"][k][0]
        assert r["n_rattlers"] == steps["n_rattlers"][k][0]
        np.testing.assert_allclose(r["z_nr"], steps["z_nr"][k][0], rtol=1e-12)
        if steps["jammed"][k][0]:
            # jammed above isostaticity: one (2,2) cluster spans every non-rattler
            assert r["z_nr"] > 4.0
            assert r["largest_cluster"] == 32 - r["n_rattlers"] and r["p_inf"] > 0
    # the run's own per-step columns (what the demo plots) equal the re-analysis at saved steps
    from protocols.rigidity_steps import plot_rigidity, rows_from_steps

    every = {(r["sample"], r["step"]): r for r in rows_from_steps(tmp_path / "steps.csv")}
    assert len(every) == len(steps["step"])
    for r in rows:
        e = every[(r["sample"], r["step"])]
        assert e["largest_cluster"] == r["largest_cluster"] and e["p_inf"] == pytest.approx(r["p_inf"], abs=1e-12)
        assert e["largest_fraction"] == pytest.approx(r["largest_fraction"], abs=1e-12)
    paths = plot_rigidity(list(every.values()), tmp_path / "trajectory.h5", tmp_path)
    assert [p.name for p in paths] == ["largest_cluster_vs_z.png", "rigid_clusters.png"]


def test_aqs_starts_from_a_lammps_data_file(tmp_path):
    from jamjax import lammps_io

    p = jamjax.random_packing(32, 0.86, seed=9)
    p = jamjax.Packing(p.radii, p.side, p.positions, tilt=0.2, strain=0.2)
    lammps_io.write_data(tmp_path / "start.data", p)
    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(
        '[protocol]\nkind = "aqs"\ndg = 0.002\ngamma_max = 0.004\n'
        '[system]\nn = 32\nsamples = 2\n[initial]\nlammps_data = "start.data"\n'
        "[outputs]\nplot = false\n"
    )
    sc = scene.load(scene_file)
    aqs.run(sc, tmp_path / "out", progress=False, log=lambda *a: None)
    d = read_steps(tmp_path / "out" / "steps.csv")
    # every sample starts from the file's cell: tilt 0.2, then two strain steps
    np.testing.assert_allclose(d["strain"][d["sample"] == 1], [0.2, 0.202, 0.204], atol=1e-15)
    np.testing.assert_allclose(d["phi"], p.phi, rtol=1e-12)
    assert np.all(d["jammed"] == 1) and np.all(d["converged"] == 1)
    # identical starts relax identically
    np.testing.assert_array_equal(
        d["energy_per_particle"][d["sample"] == 0], d["energy_per_particle"][d["sample"] == 1]
    )
    bad = tmp_path / "bad.toml"
    bad.write_text(scene_file.read_text().replace("n = 32", "n = 30"))
    with pytest.raises(jamjax.InputError, match="system.n"):
        aqs.run(scene.load(bad), tmp_path / "bad", progress=False, log=lambda *a: None)


@pytest.mark.parametrize("engine", ["numba", "jax"])
def test_a_start_with_a_repeated_position_is_refused_in_one_line(tmp_path, capsys, engine):
    # before: the numba engine's batch lost the error in its parallel loop ("internal error:
    # SystemError"), the jax engine said only "non-finite values"; now both name the two particles
    from jamjax import lammps_io

    p = jamjax.random_packing(32, 0.86, seed=9)
    pos = np.array(p.positions)
    pos[7] = pos[3]
    lammps_io.write_data(tmp_path / "start.data", jamjax.Packing(p.radii, p.side, pos, tilt=0.2, strain=0.2))
    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(
        '[protocol]\nkind = "aqs"\ndg = 0.002\ngamma_max = 0.004\n'
        '[system]\nn = 32\nsamples = 2\n[initial]\nlammps_data = "start.data"\n[outputs]\nplot = false\n'
    )
    rc = main(["run", str(scene_file), "--out", str(tmp_path / "out"), "--set", f"mechanics.engine={engine}"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "sample 0: particles 3 and 7" in err and "one position" in err
    assert not (tmp_path / "out").exists()


def test_moduli_columns_are_zero_unjammed_and_positive_jammed(tmp_path):
    _run(tmp_path, ["system.phi=0.87", "prepare.anneal=false", "outputs.moduli=true", "protocol.gamma_max=0.004"])
    d = read_steps(tmp_path / "steps.csv")
    assert "shear_modulus" in d and "bulk_modulus" in d
    jam = d["jammed"] == 1
    assert jam.any()
    assert np.all(d["bulk_modulus"][jam] > 0) and np.all(d["shear_modulus"][~jam] == 0)
    assert np.all(d["bulk_modulus"][~jam] == 0)


def test_final_state_is_written_as_a_lammps_data_file(tmp_path):
    from jamjax import lammps_io

    s = _run(tmp_path / "a", ["system.phi=0.86", "prepare.anneal=false"])
    d = lammps_io.read_data(tmp_path / "a" / "final_sample1.data")
    assert s["final_data"][1].endswith("final_sample1.data")
    np.testing.assert_allclose(d.packing.strain, s["final_strain"][1], atol=1e-15)
    with h5py.File(tmp_path / "a" / "trajectory.h5") as h:
        x = h["positions"][1, -1]
    dx = d.packing.cartesian() - x
    dx -= d.packing.side * np.round(dx / d.packing.side)
    assert np.max(np.abs(dx)) < 1e-9
