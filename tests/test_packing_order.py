"""Spatial ordering of random starts: a relabelling only, and neighbours in space near in memory."""

import numpy as np

from jamjax import dem, packing


def test_spatial_order_is_a_permutation_within_each_radius_and_local():
    p = packing.random_packing(5000, 0.81, seed=3)
    o = packing.spatial_order(p.positions, p.radii)
    assert np.array_equal(np.sort(o), np.arange(5000)) and np.array_equal(p.radii[o], p.radii)
    step = lambda x: np.linalg.norm(np.diff(x, axis=0), axis=1).mean()  # noqa: E731
    small = slice(0, 2500)
    # consecutive particles of one size: ~1/20 of the box apart instead of ~1/2 (random order)
    assert step(p.positions[o][small]) < 0.1 * step(p.positions[small])
    assert packing.ordered(packing.random_packing(64, 0.81)).positions.tolist() == (
        packing.random_packing(64, 0.81).positions.tolist()
    )


def test_an_ordered_start_runs_the_same_physics_relabelled():
    p = packing.random_packing(600, 0.84, seed=5)
    o = packing.spatial_order(p.positions, p.radii)
    rng = np.random.default_rng(0)
    v, w = 0.05 * rng.normal(size=(600, 2)), 0.05 * rng.normal(size=600)
    sim = dem.simulator(p.radii, p.side, dem.DEMParams())
    a = sim.run(dem.stack([sim.init(p.positions, velocity=v, omega=w)]), 300)
    b = sim.run(dem.stack([sim.init(p.positions[o], velocity=v[o], omega=w[o])]), 300)
    np.testing.assert_allclose(np.asarray(b.position[0]), np.asarray(a.position[0])[o], atol=1e-12)
    np.testing.assert_allclose(np.asarray(b.omega[0]), np.asarray(a.omega[0])[o], rtol=1e-9, atol=1e-12)
