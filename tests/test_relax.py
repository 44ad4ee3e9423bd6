"""Relaxation to mechanical equilibrium: FIRE on the DEM dynamics in both engines, and the
quasi-static protocol's criteria (forces and torques, vanishing contact forces, the cap)."""

import numpy as np
import pytest

import jamjax  # noqa: F401
from jamjax import dem, packing
from protocols import frictional_shear as fs
from protocols import relaxation
from protocols.framework import runner, scene
from protocols.framework.outputs import read_steps


def _jammed_batch(engine, phi=0.86, n=96):
    p = packing.random_packing(n, phi, seed=1)
    sim = dem.simulator(p.radii, p.side, dem.DEMParams(mu=0.5), engine=engine)
    st = dem.stack([sim.init(packing.random_packing(n, phi, seed=s).positions) for s in (1, 2)])
    return sim, sim.affine(sim.run(st, 400), 1e-3)


def test_fire_numba_equals_jax():
    out = {}
    for engine in ("numba", "jax"):
        sim, st = _jammed_batch(engine)
        out[engine] = sim.fire(st, sim.fire_start(2), 300)
    dt, dt_max = sim.dt, sim.fire_params.dt_max
    (a, fa), (b, fb) = out["numba"], out["jax"]
    # the same arithmetic in another summation order: round-off, grown by the dense packing's
    # dynamics from ~1e-16 to ~1e-11 over 300 iterations (2e-12 after 100), same FIRE decisions
    np.testing.assert_allclose(np.asarray(a.position), np.asarray(b.position), rtol=0, atol=1e-12)
    for name in ("velocity", "omega", "force", "torque"):
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert np.abs(x - y).max() <= 1e-10 * np.abs(y).max(), name
    hist_a, hist_b = np.asarray(a.contacts.history), np.asarray(b.contacts.history)
    assert np.abs(hist_a - hist_b).max() <= 1e-10 * np.abs(hist_b).max()
    np.testing.assert_allclose(np.asarray(fa.dt), np.asarray(fb.dt), rtol=1e-14)
    np.testing.assert_array_equal(np.asarray(fa.n_pos), np.asarray(fb.n_pos))
    # the step was adapted above the DEM's and never beyond the stability limit
    assert dt_max > dt and np.all(np.asarray(fa.dt) > dt) and np.all(np.asarray(fa.dt) <= dt_max)


def _residuals(sim, st):
    f = np.linalg.norm(np.asarray(st.force), axis=-1)
    t = np.abs(np.asarray(st.torque))
    tables = dem.contact_forces(sim, st)
    mean = np.array([np.linalg.norm(c["force"], axis=1).mean() for c in tables])
    return f.sum(-1), t.sum(-1), f.max(-1) / mean


def test_fire_and_damped_reach_force_and_torque_balance_of_a_jammed_packing():
    sim, st = _jammed_batch("numba")
    x, fs_ = st, sim.fire_start(2)
    for _ in range(40):
        x, fs_ = sim.fire(x, fs_, 500)
        fsum, tsum, ratio = _residuals(sim, x)
        if fsum.max() < 1e-11 and tsum.max() < 1e-11:
            break
    fire_steps = int(np.asarray(x.step - st.step).max())
    assert fsum.max() < 1e-11 and tsum.max() < 1e-11 and ratio.max() < 1e-9
    y = st
    for _ in range(200):
        y = sim.run(y, 2000)
        fsum, tsum, ratio = _residuals(sim, y)
        if fsum.max() < 1e-11 and tsum.max() < 1e-11:
            break
    damped_steps = int(np.asarray(y.step - st.step).max())
    assert fsum.max() < 1e-11 and tsum.max() < 1e-11 and ratio.max() < 1e-9
    # a jammed packing of the paper's contact law: FIRE needs several times fewer steps
    assert fire_steps * 3 < damped_steps


QS = """
[system]
n = 64
phi = 0.86
samples = 2
[mechanics]
mu = 0.5
[protocol]
kind = "quasi-static"
relax = "{relax}"
dg = 2e-3
gamma_max = 0.006
check_every = 100
max_relax_steps = 400000
force_tol = {force_tol}
torque_tol = {torque_tol}
ke_tol = 0.0
[outputs]
save_every = 1
checkpoint_every = 2
plot = false
"""


def _qs(tmp_path, name, **kw):
    kw = dict(relax="fire", force_tol=1e-11, torque_tol=0.0) | kw
    out = tmp_path / name
    s = runner.run(fs.FrictionalShear(scene.loads(QS.format(**kw)), log=lambda *a: None), out, progress=False)
    return s, read_steps(out / "steps.csv")


@pytest.mark.parametrize("relax", ["fire", "damped"])
def test_quasi_static_relaxations_end_in_balance(tmp_path, relax):
    s, d = _qs(tmp_path, relax, relax=relax)
    moved = d["step"] > 0
    assert np.all(d["relax_criterion"][moved] == fs.CRITERIA.index("force"))
    assert np.all(d["sum_force"][moved] < 1e-11) and np.all(d["sum_torque"][moved] < 1e-11)
    assert np.all(d["max_net_force"][moved] / d["mean_contact_force"][moved] < 1e-6)
    assert s["relaxations"]["force"] == 2 * 3 and s["relaxations"]["cap"] == 0 and s["relax"] == relax


def test_the_torque_criterion_holds_a_relaxation_open():
    # a sheared jammed batch carries torques; a force tolerance any state meets ends the relaxation
    # at once only when the torques meet theirs too
    sim, st = _jammed_batch("numba")
    r = relaxation.residuals(st, dem.contact_forces(sim, st))
    tol = 2 * max(r["sum_force"].max(), r["sum_torque"].max())
    assert r["sum_torque"].min() > 1e-8 and r["sum_contact"].min() > tol  # torques, and no "free" state
    pc = dict(relax="fire", force_tol=tol, torque_tol=0.0, ke_tol=0.0, max_relax_steps=1000, check_every=100)
    kinetic = lambda states, tables: np.zeros(2)  # noqa: E731
    _, steps, reason = relaxation.relax_cycle(sim, st, np.zeros(2, bool), pc, kinetic)
    assert steps.tolist() == [0, 0] and list(reason) == ["force", "force"]
    _, steps, reason = relaxation.relax_cycle(sim, st, np.zeros(2, bool), pc | dict(torque_tol=1e-300), kinetic)
    assert steps.tolist() == [1000, 1000] and list(reason) == ["cap", "cap"]
    # a frozen sample is left as it is
    out, steps, reason = relaxation.relax_cycle(sim, st, np.array([True, False]), pc | dict(torque_tol=1e-300), kinetic)
    assert steps.tolist() == [0, 1000] and reason[1] == "cap"
    np.testing.assert_array_equal(np.asarray(out.position[0]), np.asarray(st.position[0]))


def test_an_unjammed_packing_ends_with_no_contact_forces(tmp_path):
    text = QS.format(relax="fire", force_tol=1e-11, torque_tol=0.0).replace("phi = 0.86", "phi = 0.70")
    out = tmp_path / "loose"
    runner.run(fs.FrictionalShear(scene.loads(text), log=lambda *a: None), out, progress=False)
    d = read_steps(out / "steps.csv")
    moved = d["step"] > 0
    assert np.all(np.isin(d["relax_criterion"][moved], [fs.CRITERIA.index("free"), fs.CRITERIA.index("force")]))
    assert np.all(d["largest_cluster"][moved] == 0)


def test_a_fire_run_resumes_bit_for_bit(tmp_path):
    text = QS.format(relax="fire", force_tol=1e-11, torque_tol=0.0)
    runner.run(fs.FrictionalShear(scene.loads(text), log=lambda *a: None), tmp_path / "full", progress=False)
    part = text.replace("gamma_max = 0.006", "gamma_max = 0.004")
    runner.run(fs.FrictionalShear(scene.loads(part), log=lambda *a: None), tmp_path / "part", progress=False)
    runner.run(
        fs.FrictionalShear(scene.loads(text), log=lambda *a: None), tmp_path / "part", progress=False, resume=True
    )
    assert (tmp_path / "part" / "steps.csv").read_bytes() == (tmp_path / "full" / "steps.csv").read_bytes()
