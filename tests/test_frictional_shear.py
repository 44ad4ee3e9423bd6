"""The frictional shear protocols: finite rate against LAMMPS, the quasi-static stopping criteria,
bitwise resume, non-finite samples, and the per-frame rigidity columns on hand-built networks."""

import h5py
import numpy as np
import pytest

import jamjax  # noqa: F401
from jamjax import dem, lammps_decks, lammps_io, packing
from protocols import frictional_shear as fs
from protocols.framework import runner, scene
from protocols.framework.outputs import read_steps
from protocols.rigidity_steps import contact_rigidity


def _scene(text, path=None, overrides=()):
    sc = scene.loads(text, path=path, overrides=overrides)
    return sc


def _run(sc, out, **kw):
    return runner.run(fs.FrictionalShear(sc, log=lambda *a: None), out, progress=False, **kw)


RATE = """
[system]
n = 64
phi = 0.82
samples = 2
[protocol]
kind = "finite-rate"
dg = 1e-3
gamma_max = 0.012
shear_rate = 2e-3
[outputs]
save_every = 2
checkpoint_every = 4
plot = false
"""

QS = """
[system]
n = 64
phi = 0.86
samples = 2
[protocol]
kind = "quasi-static"
dg = 2e-3
gamma_max = 0.01
check_every = 50
max_relax_steps = 20000
ke_tol = 1e-8
force_tol = 1e-30
[outputs]
save_every = 1
checkpoint_every = 2
plot = false
"""


@pytest.mark.skipif(not lammps_decks.available(), reason="the lammps wheel is not installed")
def test_finite_rate_from_a_data_file_equals_lammps_change_box_and_run(tmp_path):
    n, tilt, dg = 128, 0.1, 1e-3
    p = packing.random_packing(n, 0.84, seed=4)
    pre = dem.simulator(p.radii, p.side, dem.DEMParams(frictional=False))
    s0 = np.asarray(pre.run(dem.stack([pre.init(p.positions)]), 300).position[0])
    rng = np.random.default_rng(2)
    pk = packing.Packing(p.radii, p.side, s0, tilt=tilt, strain=tilt)
    lammps_io.write_data(tmp_path / "start.data", pk, 0.05 * rng.normal(size=(n, 2)), 0.1 * rng.normal(size=n))
    dt = dem.choose_dt(p.radii, dem.DEMParams())
    steps = 40
    text = (
        f'[initial]\nlammps_data = "start.data"\n[system]\nsamples = 1\n[protocol]\nkind = "finite-rate"\n'
        f"dg = {dg!r}\ngamma_max = {tilt + 6 * dg!r}\nshear_rate = {dg / (steps * dt)!r}\n"
        "[outputs]\nsave_every = 1\ncheckpoint_every = 2\nplot = false\n"
    )
    summary = _run(_scene(text, path=tmp_path / "scene.toml"), tmp_path / "out")
    assert summary["steps_per_cycle"] == steps and summary["cycles"] == 6
    lmp = lammps_decks.GranularDeck(tmp_path / "start.data", kn=2.0, kt=2.0, gn=3.0, gt=1.5, mu=1.0, eta=3.0, dt=dt)
    try:
        with h5py.File(tmp_path / "out" / "trajectory.h5") as h:
            for cycle in range(1, 7):
                a = lmp.arrays()
                lmp.affine(dg * a["side"])
                lmp.run(steps)
                a = lmp.arrays()
                x = h["positions"][0, cycle]
                d = x - (a["x"] - a["lo"])
                g = a["xy"] / a["side"]
                ds = np.stack([(d[:, 0] - g * d[:, 1]) / a["side"], d[:, 1] / a["side"]], -1)
                ds -= np.round(ds)
                assert np.max(np.abs(ds)) * a["side"] < 1e-6
                v = h["velocities"][0, cycle]
                assert np.max(np.abs(v - a["v"])) / np.max(np.abs(a["v"])) < 1e-6
                assert abs(h["tilt"][0, cycle] - g) < 1e-12
    finally:
        lmp.lmp.close()


def test_rate_needs_at_least_one_step_per_cycle():
    sc = _scene(RATE.replace("shear_rate = 2e-3", "shear_rate = 1.0"))
    f = fs.FrictionalShear(sc, log=lambda *a: None)
    with pytest.raises(jamjax.InputError, match=r"protocol\.shear_rate = 1: .* DEM steps per cycle"):
        f.start(None)


def test_finite_rate_resume_is_bitwise(tmp_path):
    _run(_scene(RATE), tmp_path / "full")
    _run(_scene(RATE.replace("gamma_max = 0.012", "gamma_max = 0.008")), tmp_path / "part")
    _run(_scene(RATE), tmp_path / "part", resume=True)
    assert (tmp_path / "part" / "steps.csv").read_bytes() == (tmp_path / "full" / "steps.csv").read_bytes()
    d = read_steps(tmp_path / "full" / "steps.csv")
    assert d["step"].max() == 12 and np.all(d["status"] == 0)
    np.testing.assert_allclose(d["strain"][d["sample"] == 0], np.arange(0, 13, 2) * 1e-3, atol=1e-15)
    with h5py.File(tmp_path / "full" / "trajectory.h5") as a, h5py.File(tmp_path / "part" / "trajectory.h5") as b:
        for name in ("positions", "velocities", "omega", "cluster_label"):
            np.testing.assert_array_equal(a[name][:], b[name][:])
        assert sorted(a["contacts/1"].keys(), key=int) == [str(i) for i in range(7)]
        np.testing.assert_array_equal(a["contacts/1/6/f_n"][:], b["contacts/1/6/f_n"][:])


def test_quasi_static_criteria_and_resume(tmp_path, capsys):
    _run(_scene(QS), tmp_path / "full")
    d = read_steps(tmp_path / "full" / "steps.csv")
    # jammed start: every strain step needs a relaxation, ended by the kinetic criterion on a check
    # (or, for a slowly creeping state, by the step cap)
    kin = (d["step"] > 0) & (d["relax_criterion"] == fs.CRITERIA.index("kinetic"))
    cap = (d["step"] > 0) & (d["relax_criterion"] == fs.CRITERIA.index("cap"))
    assert kin.sum() >= 8 and np.all(kin | cap | (d["step"] == 0))
    assert np.all(d["relax_steps"][kin] > 0) and np.all(d["relax_steps"][kin] % 50 == 0)
    assert np.all(d["kinetic_energy"][kin] < 1e-8) and np.all(d["relax_steps"][cap] == 20000)
    # a huge force tolerance ends every relaxation at once; a tiny step cap ends them all at the cap
    _run(_scene(QS, overrides=["protocol.force_tol=1e3"]), tmp_path / "force")
    f = read_steps(tmp_path / "force" / "steps.csv")
    assert np.all(f["relax_criterion"][f["step"] > 0] == fs.CRITERIA.index("force"))
    assert np.all(f["relax_steps"] == 0)
    s = _run(_scene(QS, overrides=["protocol.max_relax_steps=100", "protocol.ke_tol=1e-30"]), tmp_path / "cap")
    c = read_steps(tmp_path / "cap" / "steps.csv")
    assert np.all(c["relax_criterion"][c["step"] > 0] == fs.CRITERIA.index("cap"))
    assert np.all(c["relax_steps"][c["step"] > 0] == 100)
    assert any("max_relax_steps" in p for p in s["problems"]) and s["failed_samples"] == []
    # resume bit for bit
    _run(_scene(QS.replace("gamma_max = 0.01", "gamma_max = 0.006")), tmp_path / "part")
    _run(_scene(QS), tmp_path / "part", resume=True)
    assert (tmp_path / "part" / "steps.csv").read_bytes() == (tmp_path / "full" / "steps.csv").read_bytes()
    # `jamjax rigidity` on a saved frame, with no options, reproduces the run's own row (the run's
    # game (3, 2), mu and force-balanced rattler rule are read from the trajectory's scene)
    import argparse
    import json

    from protocols.commands import rigidity as cli_rigidity

    parser = argparse.ArgumentParser(prog="jamjax")
    cli_rigidity.add_parser(parser.add_subparsers(dest="command"))
    for sample, frame in ((0, 3), (1, 5)):
        argv = ["rigidity", str(tmp_path / "full" / "trajectory.h5"), "--sample", str(sample), "--frame", str(frame)]
        assert cli_rigidity.run(parser.parse_args(argv)) == 0
        got = json.loads(capsys.readouterr().out)
        row = (d["sample"] == sample) & (d["step"] == got["step"])
        assert got["settings"] == dict(
            k=3,
            l=2,
            mu=1.0,
            rattlers="force_balanced",
            contact_tol=1e-11,
            delta_m=1e-12,
            force_threshold=1e-6,
            source="run",
        )
        assert got["largest_cluster"] == d["largest_cluster"][row][0] > 0
        assert got["n_rattlers"] == d["n_rattlers"][row][0]
        assert got["z_mu"] == pytest.approx(d["z_mu"][row][0], abs=1e-12)
        assert got["p_inf"] == pytest.approx(d["p_inf"][row][0], abs=1e-12)


def test_a_nonfinite_sample_is_stopped_and_reported_while_the_others_go_on():
    f = fs.FrictionalShear(_scene(RATE), log=lambda *a: None)
    f.start(None)
    v = np.asarray(f.states.velocity).copy()
    v[1, 0, 0] = np.nan
    f.states = type(f.states)(**{**f.states.__dict__, "velocity": np.asarray(v)})
    f.advance()
    f.advance()
    assert f.failed_at.tolist() == [-1, 2]
    st = np.asarray(f.states.status)
    assert st[0] == 0 and st[1] & int(dem.NONFINITE)
    assert np.all(np.isfinite(np.asarray(f.states.position[0]))) and not f.done
    ((b, text, failed),) = f.problems()
    assert b == 1 and failed and "non-finite by cycle 2" in text


def test_rigidity_columns_on_hand_built_networks():
    box = np.diag([10.0, 10.0])
    # a triangle 0-1-2 plus particle 3 hanging on one contact (a rattler), particle 4 alone
    pairs = np.array([[0, 1], [1, 2], [0, 2], [2, 3]])
    branch = np.array([[-1.0, 0.0], [0.5, -0.9], [-0.5, -0.9], [0.0, -1.0]])
    fn = np.array([1.0, 1.0, 1.0, 1.0])
    ft = np.array([0.5, 1.0 - 1e-13, 0.2, 0.0])  # mu = 1: the second is mobilized within delta_m
    cols, labels = contact_rigidity(5, box, pairs, branch, f_n=fn, f_t=ft, mu=1.0, rule="frictional", k=3, l=2)
    assert cols["n_rattlers"] == 2 and cols["n_mobilized"] == 1
    assert cols["z_nr"] == 2.0 and cols["z_mu"] == pytest.approx(2.0 - 1 / 3)
    # (3,2): 3 nodes x 3 - 2 = 7 needed; 2 + 1 + 2 = 5 edges: no rigid cluster of the triangle
    assert cols["largest_cluster"] == 0 and labels.shape == (5,)
    cols, _ = contact_rigidity(5, box, pairs, branch, f_n=fn, f_t=0 * ft, mu=1.0, rule="frictional", k=3, l=2)
    assert cols["n_mobilized"] == 0 and cols["z_mu"] == 2.0


def test_stress_from_contacts_is_the_strain_derivative_of_the_elastic_energy():
    # frictionless DEM at rest: tau = (1/V) dE/dgamma, P = -dE/dV (affine dilation)
    p = packing.random_packing(64, 0.9, seed=5)
    params = dem.DEMParams(frictional=False, eta=0.0, gn=0.0)
    sim = dem.simulator(p.radii, p.side, params)
    st = dem.stack([sim.init(p.positions, tilt=0.05)])
    ct = dem.contact_forces(sim, st)[0]
    box = np.array([[p.side, 0.05 * p.side], [0.0, p.side]])
    cols, _ = contact_rigidity(64, box, np.stack([ct["i"], ct["j"]], -1), -ct["branch"], ct["force"])
    h = 1e-6
    e = [float(sim.diagnostics(dem.unstack(sim.affine(st, d))[0]).elastic_energy) for d in (h, -h)]
    area = p.side**2
    assert cols["shear_stress"] == pytest.approx((e[0] - e[1]) / (2 * h * area), rel=1e-6)
    e = []
    for sign in (1, -1):
        side = p.side * (1 + sign * h)
        sim_v = dem.simulator(p.radii, side, params)
        e.append(float(sim_v.diagnostics(sim_v.init(p.positions, tilt=0.05)).elastic_energy))
    dv = area * ((1 + h) ** 2 - (1 - h) ** 2)
    assert cols["pressure"] == pytest.approx(-(e[0] - e[1]) / dv, rel=1e-6)


def test_the_scene_picks_the_engine_and_both_engines_agree(tmp_path):
    runs = {}
    for engine in ("jax", "numba"):
        s = _run(_scene(RATE, overrides=[f'mechanics.engine="{engine}"']), tmp_path / engine)
        assert s["engine"] == engine
        runs[engine] = read_steps(tmp_path / engine / "steps.csv")
    a, b = runs["jax"], runs["numba"]
    np.testing.assert_array_equal(a["n_contacts"], b["n_contacts"])
    np.testing.assert_array_equal(a["largest_cluster"], b["largest_cluster"])
    for col in ("pressure", "shear_stress", "kinetic_energy"):
        np.testing.assert_allclose(a[col], b[col], rtol=1e-9, atol=1e-15)
    with pytest.raises(jamjax.InputError, match="threads = 10000"):
        _run(_scene(RATE, overrides=['mechanics.engine="numba"', "mechanics.threads=10000"]), tmp_path / "t")


def _batch_and_second_alone(text, tmp_path):
    """steps.csv rows (sample column dropped) of the 2-sample scene ``text`` and of its sample 1 run
    alone (samples = 1, seed = 1)."""
    alone = text.replace("samples = 2", "samples = 1").replace("[system]\n", "[system]\nseed = 1\n")
    rows = {}
    for name, t in (("batch", text), ("alone", alone)):
        _run(_scene(t), tmp_path / name)
        rows[name] = [ln.split(",", 1)[1] for ln in (tmp_path / name / "steps.csv").read_text().splitlines()[1:]]
    return rows["batch"], rows["alone"]


def test_a_sample_of_a_batch_is_its_one_sample_run(tmp_path):
    # the FIRE preparation minimises each sample on its own: sample 1 of a batch of 2 is, to the bit,
    # the run of seed + 1 alone (what the ensembles' one-sample tasks rely on)
    batch, one = _batch_and_second_alone(RATE.replace("gamma_max = 0.012", "gamma_max = 0.004"), tmp_path)
    assert batch[1::2] == one and len(one) == 3


QS_FIRE = """
[system]
n = 32
phi = 0.85
samples = 2
[mechanics]
mu = 1.0
[protocol]
kind = "quasi-static"
relax = "fire"
dg = 1e-3
gamma_max = 0.004
check_every = 500
max_relax_steps = 200000
ke_tol = 0.0
force_tol = 1e-11
torque_tol = 1e-11
balance_tol = 1e-6
[outputs]
save_every = 1
checkpoint_every = 2
plot = false
"""


def test_a_quasi_static_sample_of_a_batch_is_its_one_sample_run(tmp_path):
    # the same for quasi-static shear from the FIRE preparation: a relaxation runs only the samples
    # still relaxing (each with its own arithmetic), so a sample that stops first is unchanged
    batch, one = _batch_and_second_alone(QS_FIRE, tmp_path)
    assert batch[1::2] == one and len(one) == 5
    d = read_steps(tmp_path / "batch" / "steps.csv")
    steps = d["relax_steps"].reshape(5, 2)
    assert np.any(steps[:, 0] != steps[:, 1])  # the samples' relaxations end apart
    assert np.all(d["relax_criterion"][d["step"] > 0] == fs.CRITERIA.index("force"))
