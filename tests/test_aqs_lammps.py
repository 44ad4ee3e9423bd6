"""jamjax's frictionless soft disks against an independent reference, LAMMPS ``harmonic/cut``.

physics.md section 3: U = (eps/2)(1 - r/s_ij)^2 is LAMMPS' E = k (rc - r)^2 with k = eps / (2 s^2),
rc = s_ij. From the same data file (N = 64, overlapping, cell tilt 0.3) LAMMPS' ``run 0`` gives
the total energy (``compute pe``), per-atom forces and the virial pressure tensor
(``compute pressure NULL virial``: P_ab = W_ab / V, V the area in 2D, positive in compression),
compared with soft_disks.energy / forces / stress_terms (P = (pxx + pyy)/2, tau = -pxy).
Then one AQS step on a relaxed, pre-sheared state: ``change_box all xy delta dg*L remap`` in
LAMMPS, tilt += dg at fixed fractional coordinates in jamjax, FIRE to max_i |F_i| < 1e-10 in both
(``min_modify norm max``), and the relaxed energies and stresses compared.
"""

import jax.numpy as jnp
import numpy as np
import pytest

import jamjax  # noqa: F401
from jamjax import lammps_decks as lammps_helpers
from jamjax import lammps_io, packing, soft_disks
from jamjax.cell import box_matrix, to_cartesian
from jamjax.minimize import Minimizer

pytestmark = [pytest.mark.lammps, pytest.mark.skipif(not lammps_helpers.available(), reason="LAMMPS cannot be loaded")]

N = 64
TILT = 0.3
DG = 1e-3
F_TOL = 1e-10


def deck(data_file, radii):
    return lammps_io.harmonic_deck(data_file, radii, timestep=0.1, tmax=4.0, dmax=0.1)


class Lammps:
    def __init__(self, data_file, radii):
        self.lmp = lammps_helpers.load_lammps()(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
        for line in deck(data_file, radii):
            self.lmp.command(line)

    def state(self):
        lmp = self.lmp
        ids = np.array(lmp.numpy.extract_atom("id")[:N])
        order = np.argsort(ids)
        lo, hi, xy = lmp.extract_box()[:3]
        return {
            "energy": lmp.extract_compute("epot", 0, 0),
            "press": np.array([lmp.extract_compute("press", 0, 1)[i] for i in range(6)]),
            "f": np.array(lmp.numpy.extract_atom("f")[:N, :2])[order],
            "x": np.array(lmp.numpy.extract_atom("x")[:N, :2])[order] - np.array(lo[:2]),
            "side": hi[0] - lo[0],
            "tilt": xy / (hi[0] - lo[0]),
        }


def jamjax_terms(x, radii, side, tilt):
    box = box_matrix(side, tilt)
    x = jnp.asarray(x)
    r = jnp.asarray(radii)
    p, tau, w = soft_disks.stress_terms(x, r, box, None)
    return {
        "energy": float(soft_disks.energy(x, r, box, None)),
        "f": np.asarray(soft_disks.forces(x, r, box, None)),
        "pressure": float(p),
        "shear_stress": float(tau),
        "w_over_v": np.asarray(w) / side**2,
    }


def rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - b)) / np.max(np.abs(b)))


def test_energy_forces_pressure_tensor(tmp_path):
    p = packing.random_packing(N, 0.9, seed=11)
    pk = packing.Packing(p.radii, p.side, p.positions, tilt=TILT, strain=TILT)
    path = tmp_path / "overlapping.data"
    lammps_io.write_data(path, pk)
    lmp = Lammps(path, pk.radii)
    lmp.lmp.command("run 0")
    ref = lmp.state()
    lmp.lmp.close()
    assert ref["side"] == pytest.approx(pk.side, rel=1e-15) and ref["tilt"] == pytest.approx(TILT, rel=1e-14)
    jj = jamjax_terms(pk.cartesian(), pk.radii, pk.side, TILT)
    assert jj["energy"] > 1.0  # strongly overlapping: every term is exercised
    assert jj["energy"] == pytest.approx(ref["energy"], rel=1e-10)
    assert rel(jj["f"], ref["f"]) < 1e-10
    pxx, pyy, _, pxy = ref["press"][:4]
    assert jj["pressure"] == pytest.approx(0.5 * (pxx + pyy), rel=1e-10)
    # LAMMPS' pxy = W_xy / V; jamjax's tau = -W_xy / V = (1/V) dU/dgamma
    assert jj["shear_stress"] == pytest.approx(-pxy, rel=1e-10)
    np.testing.assert_allclose(jj["w_over_v"], [[pxx, pxy], [pxy, pyy]], rtol=1e-10, atol=1e-10 * abs(pxx))


def test_one_aqs_step(tmp_path):
    p = packing.random_packing(N, 0.88, seed=4)
    mz = Minimizer(p.radii, 1e-12, 200_000)
    L = p.side
    res = mz.minimize(jnp.asarray(to_cartesian(p.positions, L, TILT))[None], [L], [TILT])
    # pre-shear a little in jamjax: a fresh quench is fragile, its first strain step can trigger an
    # avalanche whose outcome depends on the minimiser's dynamics
    g, x = TILT, res.x
    for _ in range(3):
        s = jnp.asarray(packing.Packing.from_cartesian(p.radii, L, np.asarray(x[0]), tilt=g).positions)
        g += DG
        x = mz.minimize(to_cartesian(s, L, g)[None], [L], [g]).x
    pk = packing.Packing.from_cartesian(p.radii, L, np.asarray(x[0]), tilt=g, strain=g)
    before = jamjax_terms(pk.cartesian(), pk.radii, L, g)
    assert before["energy"] / N > 1e-6  # jammed

    path = tmp_path / "relaxed.data"
    lammps_io.write_data(path, pk)
    lmp = Lammps(path, pk.radii)
    lmp.lmp.command(f"change_box all xy delta {DG * L!r} remap units box")
    lmp.lmp.command(f"minimize 0.0 {F_TOL!r} 100000 100000")
    ref = lmp.state()
    lmp.lmp.close()
    assert ref["tilt"] == pytest.approx(g + DG, rel=1e-12)
    assert np.sqrt(np.max(np.sum(ref["f"] ** 2, 1))) < F_TOL

    mz10 = Minimizer(pk.radii, F_TOL, 200_000)
    out = mz10.minimize(to_cartesian(jnp.asarray(pk.positions), L, g + DG)[None], [L], [g + DG])
    assert bool(out.converged[0])
    jj = jamjax_terms(out.x[0], pk.radii, L, g + DG)
    # LAMMPS' relaxed state, evaluated by jamjax: same energy as LAMMPS reports
    at_ref = jamjax_terms(ref["x"], pk.radii, ref["side"], ref["tilt"])
    assert at_ref["energy"] == pytest.approx(ref["energy"], rel=1e-10)
    # the step changes the energy by far more than the two minimisers disagree
    assert abs(jj["energy"] - before["energy"]) > 1e-6 * before["energy"]
    assert jj["energy"] == pytest.approx(ref["energy"], rel=1e-10)
    assert jj["pressure"] == pytest.approx(0.5 * (ref["press"][0] + ref["press"][1]), rel=1e-6)
    assert jj["shear_stress"] == pytest.approx(-ref["press"][3], rel=1e-5, abs=1e-6 * jj["pressure"])
