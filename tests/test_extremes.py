"""Stability at the extremes: mu = 0 and mu = 1e6, huge overlaps, strains past 10, tiny N."""

import jax.numpy as jnp
import numpy as np
import pytest

import jamjax  # noqa: F401  (float64)
import rigidity
from jamjax import dem, packing, soft_disks
from jamjax.cell import Cell, box_matrix, shear_cell, to_cartesian
from jamjax.errors import InputError
from jamjax.minimize import Minimizer
from jamjax.neighbors import NeighborManager


def _dense(n=64, phi=0.86, seed=3):
    p = packing.random_packing(n, phi, seed=seed)
    pre = dem.simulator(p.radii, p.side, dem.DEMParams(frictional=False))
    s0 = np.asarray(pre.run(dem.stack([pre.init(p.positions)]), 200).position[0])
    return p, s0


def test_mu_zero_frictional_law_equals_the_frictionless_model_over_a_sheared_run():
    """frictional=True with mu = 0 and frictional=False: same positions to round-off after 40
    shear cycles (2000 steps, through neighbour rebuilds) and no spin ever."""
    p, s0 = _dense()
    v0 = 0.05 * np.random.default_rng(1).normal(size=s0.shape)
    out = {}
    for fr in (True, False):
        sim = dem.simulator(p.radii, p.side, dem.DEMParams(mu=0.0, frictional=fr))
        b = sim.shear(dem.stack([sim.init(s0, velocity=v0)]), 40, 1e-3, 50)
        out[fr] = b
    a, f = out[True], out[False]
    assert f.omega is None and f.contacts.history is None
    np.testing.assert_allclose(np.asarray(a.omega), 0.0, atol=1e-15)
    dx = np.asarray(a.cartesian()) - np.asarray(f.cartesian())
    assert np.max(np.abs(dx)) < 1e-11, np.max(np.abs(dx))
    np.testing.assert_allclose(np.asarray(a.velocity), np.asarray(f.velocity), atol=1e-12)
    assert float(a.strain[0]) == pytest.approx(0.04)


def test_mu_huge_never_slides():
    """mu = 1e6: over a sheared run no contact is mobilized and none comes near the Coulomb limit
    (|f_t| / (mu |f_n|) < 1e-2; contacts about to open have |f_t| / |f_n| of order 1e3, far below
    1e6), while the tangential springs do load."""
    p, s0 = _dense(phi=0.87)
    sim = dem.simulator(p.radii, p.side, dem.DEMParams(mu=1e6))
    b = dem.stack([sim.init(s0)])
    worst, loaded = 0.0, 0.0
    for _ in range(10):
        b = sim.shear(b, 5, 1e-3, 40)
        ct = dem.contact_forces(sim, b)[0]
        fn = np.abs(np.asarray(ct["fn"]))
        ft = np.abs(np.asarray(ct["ft"]))
        k = fn > 0
        worst = max(worst, float(np.max(ft[k] / (1e6 * fn[k]))))
        assert not np.any(rigidity.mobilized(ct["fn"], ct["ft"], sim.params.mu))
        loaded = max(loaded, float(np.max(ft)))
    assert int(b.status[0]) == 0
    assert worst < 1e-2, worst
    assert loaded > 1e-6, loaded


@pytest.mark.parametrize("phi", [1.2, 2.0])
def test_very_large_initial_overlaps_relax_without_nan(phi):
    """Random positions at phi = 1.2 and 2.0 (disks overlapping by up to a diameter): FIRE
    converges to a finite state, and frictional DEM runs without a non-finite state."""
    n = 64
    p = packing.random_packing(n, 0.5, seed=4)
    side = packing.box_side(p.radii, phi) if phi < 1 else p.side * np.sqrt(0.5 / phi)
    x = to_cartesian(jnp.asarray(p.positions), side, 0.0)[None]
    m = Minimizer(p.radii, 1e-10, 500_000, NeighborManager(p.radii, mode="all-pairs"))
    r = m.minimize(x, jnp.array([side]), jnp.zeros(1))
    assert bool(r.converged[0]) and np.all(np.isfinite(np.asarray(r.x)))
    e = float(soft_disks.energy(r.x[0], m.radii, box_matrix(side, 0.0), None))
    assert np.isfinite(e) and e > 0
    sim = dem.simulator(p.radii, side, dem.DEMParams())
    b = sim.run(dem.stack([sim.init(p.positions)]), 2000)
    assert int(b.status[0]) & int(dem.NONFINITE) == 0
    assert np.all(np.isfinite(np.asarray(b.position))) and np.all(np.isfinite(np.asarray(b.velocity)))


def test_affine_sweep_past_strain_ten_through_many_remaps():
    """A fixed fractional configuration swept affinely to strain 11 (dg = 0.01, 11 tilt remaps):
    the strain accumulates exactly, the tilt stays in [-1/2, 1/2], and at every remap the energy
    and the stresses before and after it agree to round-off (a remap is a change of lattice
    basis, not a deformation).

    Note: E(gamma + 1) = E(gamma) does NOT hold for a fixed fractional configuration: a unit
    strain maps s to (s_x + s_y, s_y), another configuration of the same lattice. What is periodic
    is the cell (tilt g and g + 1 give the same lattice), which is what the remap uses."""
    p = packing.random_packing(64, 0.9, seed=6)
    radii = jnp.asarray(p.radii)
    side = p.side
    dg = 0.01
    cell = Cell(jnp.asarray(side), jnp.asarray(0.0), jnp.asarray(0.0))
    s = jnp.asarray(p.positions)

    def observables(s, tilt):
        x = to_cartesian(s, side, tilt)
        box = box_matrix(side, tilt)
        pr, tau, _ = soft_disks.stress_terms(x, radii, box, None)
        return np.array([float(soft_disks.energy(x, radii, box, None)), float(pr), float(tau)])

    remaps, worst, scale = 0, 0.0, 0.0
    for k in range(1100):
        before = observables(s, cell.tilt + dg)  # the unremapped next state (tilt up to 0.5 + dg)
        new_cell, s_new = shear_cell(cell, s, dg)
        after = observables(s_new, new_cell.tilt)
        if float(new_cell.tilt) < float(cell.tilt):
            remaps += 1
        worst = max(worst, float(np.max(np.abs(after - before))))
        scale = max(scale, float(np.max(np.abs(before))))
        cell, s = new_cell, s_new
        assert -0.5 - 1e-12 <= float(cell.tilt) <= 0.5 + 1e-12
    assert remaps == 11
    assert float(cell.strain) == pytest.approx(11.0, abs=1e-12)
    assert scale > 0 and worst < 1e-10 * scale, (worst, scale)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_tiny_systems_refused_by_aqs(n, tmp_path):
    from protocols import aqs
    from protocols.framework import scene

    with pytest.raises(InputError, match="use system.n >="):
        aqs.AQS(scene.load("frictionless-aqs-small", [f"system.n={n}"]), log=lambda *a: None)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_tiny_systems_run_in_the_dem(n):
    """N = 2, 3, 4 in the DEM: two overlapping disks push apart and every state stays finite
    (or the simulator refuses with an InputError naming the problem)."""
    radii = packing.bidisperse_radii(n)
    side = 4.0
    s = np.array(
        [[0.5, 0.5], [0.5 + 0.9 * (radii[0] + radii[1]) / side, 0.5]] + [[0.15 + 0.3 * k, 0.2] for k in range(n - 2)]
    )
    try:
        sim = dem.simulator(radii, side, dem.DEMParams())
    except InputError as e:  # a refusal is allowed, with a message
        assert str(e)
        return
    b = sim.run(dem.stack([sim.init(s)]), 500)
    assert int(b.status[0]) == 0
    x = np.asarray(b.cartesian()[0])
    d = np.linalg.norm(x[1] - x[0])
    assert d > 0.9 * (radii[0] + radii[1])  # pushed apart
    b = sim.shear(b, 3, 0.4, 20)  # through remaps
    assert int(b.status[0]) == 0 and np.all(np.isfinite(np.asarray(b.position)))


def test_float32_asked_for_a_tolerance_it_cannot_reach_is_refused_with_the_reachable_value():
    from protocols import aqs
    from protocols.framework import scene

    reach = 10 * float(np.finfo(np.float32).eps)
    with pytest.raises(InputError, match=r"mechanics\.dtype = 'float32' cannot reach mechanics\.f_tol = 1e-12") as e:
        aqs.AQS(scene.load("frictionless-aqs-small", ['mechanics.dtype="float32"']), log=lambda *a: None)
    assert f"mechanics.f_tol >= {reach:.1e}" in str(e.value) and f"{reach:.1e}" == "1.2e-06"
    # a reachable tolerance: still refused, with the measured reason (the f_tol = 1e-6 row)
    ok_tol = ['mechanics.dtype="float32"', "mechanics.f_tol=1e-5", "mechanics.contact_tol=1e-4"]
    with pytest.raises(InputError, match="not built.*rigid cluster"):
        aqs.AQS(scene.load("frictionless-aqs-small", ok_tol), log=lambda *a: None)
    # the DEM: slow shear moves a particle less than float32 resolves (the rate in the message)
    with pytest.raises(InputError, match=r"mechanics\.dtype = 'float32' is not built for the DEM.*6e-06"):
        scene.load("frictional-rate-small", ['mechanics.dtype="float32"'])
    assert "dtype" not in scene.load("frictional-rate-small").config["mechanics"]
