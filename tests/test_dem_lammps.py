"""jamjax DEM against LAMMPS gran/hooke/history from the same data file (physics.md section 5).

Same initial configuration in both codes (N = 256, phi = 0.84 relaxed only briefly so that the
disks overlap, random velocities and spins so that contacts both stick and slide, tilt 0.1):
setup forces and torques, forces after step 1, the state after 1000 steps, and after affine
strain steps (change_box ... remap) that shift the images across the y boundary.
"""

import numpy as np
import pytest

import jamjax  # noqa: F401
import rigidity
from jamjax import dem, lammps_io, packing
from jamjax import lammps_decks as lammps_helpers

pytestmark = [
    pytest.mark.lammps,
    pytest.mark.skipif(not lammps_helpers.available(), reason="the lammps wheel is not installed"),
]

N = 256
TILT = 0.1
PARAMS = dict(kn=2.0, kt=2.0, gn=3.0, gt=1.5, eta=3.0)


@pytest.fixture(scope="module")
def data_file(tmp_path_factory):
    p = packing.random_packing(N, 0.84, seed=3)
    pre = dem.simulator(p.radii, p.side, dem.DEMParams(frictional=False))
    st = pre.run(dem.stack([pre.init(p.positions)]), 300)
    rng = np.random.default_rng(1)
    pk = packing.Packing(p.radii, p.side, np.asarray(st.position[0]), tilt=TILT, strain=TILT)
    path = tmp_path_factory.mktemp("lmp") / "start.data"
    lammps_io.write_data(path, pk, 0.3 * rng.normal(size=(N, 2)), 0.5 * rng.normal(size=N))
    return path


def rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - b)) / np.max(np.abs(b)))


def position_error(state, lmp_arrays):
    """Largest minimum-image distance between the two codes' positions, over the box side."""
    x = np.asarray(state.cartesian())
    xl = lmp_arrays["x"] - lmp_arrays["lo"]
    L, g = lmp_arrays["side"], lmp_arrays["xy"] / lmp_arrays["side"]
    d = x - xl
    ds = np.stack([(d[:, 0] - g * d[:, 1]) / L, d[:, 1] / L], -1)
    ds -= np.round(ds)
    return float(np.max(np.abs(ds)))


def start(data_file, mu, **changes):
    params = dict(PARAMS, **changes)
    d = lammps_io.read_data(data_file)
    sim = dem.simulator(d.packing.radii, d.packing.side, dem.DEMParams(mu=mu, **params))
    st = sim.init(d.packing.positions, tilt=d.packing.tilt, velocity=d.velocities, omega=d.omega)
    lmp = lammps_helpers.GranularDeck(data_file, mu=mu, dt=sim.dt, **params)
    return sim, st, lmp


@pytest.mark.parametrize("mu", [0.1, 1.0])
def test_first_step_and_1000_steps_match_lammps(data_file, mu):
    sim, st, lmp = start(data_file, mu)
    try:
        lmp.run(0)
        a = lmp.arrays()
        assert rel(st.force, a["f"]) < 1e-10
        assert rel(st.torque, a["torque"]) < 1e-10
        b = sim.run(dem.stack([st]), 1)
        lmp.run(1)
        a = lmp.arrays()
        one = dem.unstack(b)[0]
        assert rel(one.force, a["f"]) < 1e-10
        assert rel(one.torque, a["torque"]) < 1e-10
        assert rel(one.velocity, a["v"]) < 1e-10
        # every LAMMPS ``run`` starts with a setup force evaluation: mirror it
        b = sim.run(sim.setup(b), 999)
        lmp.run(999)
        a = lmp.arrays()
        end = dem.unstack(b)[0]
        assert int(end.step) == 1000
        assert position_error(end, a) < 1e-6 * 1e-2  # displacement ~ 1e-2 L
        assert rel(end.velocity, a["v"]) < 1e-6
        assert rel(end.omega, a["omega"]) < 1e-6
        assert rel(end.force, a["f"]) < 1e-6
        # the comparison exercised both regimes
        ct = dem.contact_forces(sim, end)
        assert 0 < rigidity.mobilized(ct["fn"], ct["ft"], sim.params.mu).sum() < len(ct["i"]), (
            "need sliding and sticking contacts"
        )
    finally:
        lmp.close()


@pytest.mark.parametrize("mu", [0.1, 1.0])
def test_affine_strain_steps_match_lammps(data_file, mu):
    # weaker drag (eta = 0.3) so that particles travel across the y boundary during the run
    sim, st, lmp = start(data_file, mu, eta=0.3)
    try:
        b = dem.stack([st])
        lmp.run(0)
        dg = 0.02
        for _ in range(5):
            b = sim.affine(b, dg)
            lmp.affine(dg * lmp.arrays()["side"])
            lmp.run(0)
            a = lmp.arrays()
            one = dem.unstack(b)[0]
            assert rel(one.force, a["f"]) < 1e-9
            assert rel(one.torque, a["torque"]) < 1e-9
            b = sim.run(b, 100)
            lmp.run(100)
        a = lmp.arrays()
        end = dem.unstack(b)[0]
        crossed = np.abs(np.asarray(end.position[:, 1]) - np.asarray(st.position[:, 1])) > 0.5
        assert crossed.sum() > 0, "no particle crossed the y boundary"
        assert abs(float(end.tilt) - a["xy"] / a["side"]) < 1e-12
        assert abs(float(end.strain) - (TILT + 5 * dg)) < 1e-12
        assert position_error(end, a) < 1e-8
        assert rel(end.velocity, a["v"]) < 1e-6
        assert rel(end.omega, a["omega"]) < 1e-6
    finally:
        lmp.close()
