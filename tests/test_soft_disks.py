"""Frictionless mechanics: forces, stress, remap invariance, neighbour lists, rattlers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jamjax
from jamjax import soft_disks
from jamjax.cell import box_matrix, remap_fractional, to_cartesian
from jamjax.neighbors import NeighborManager


def _config(n=48, phi=0.9, seed=3, tilt=0.23):
    p = jamjax.random_packing(n, phi, seed=seed)
    radii = jnp.asarray(p.radii)
    x = to_cartesian(jnp.asarray(p.positions), p.side, tilt)
    return x, radii, box_matrix(p.side, tilt), p


def test_float64_is_on():
    assert jamjax.X64 and jnp.zeros(1).dtype == jnp.float64


def test_forces_are_minus_grad_energy():
    x, radii, box, _ = _config()
    f = soft_disks.forces(x, radii, box, None)
    g = jax.grad(soft_disks.energy)(x, radii, box, None)
    assert float(jnp.max(jnp.abs(f))) > 0.01  # overlapping: forces are not trivially zero
    np.testing.assert_allclose(f, -g, rtol=0, atol=1e-13)


def test_energy_matches_brute_force_over_images():
    x, radii, box, p = _config(n=12, phi=0.8)
    e = 0.0
    xn, rn, bn = np.asarray(x), np.asarray(radii), np.asarray(box)
    for i in range(12):
        for j in range(i + 1, 12):
            for a in range(-2, 3):
                for b in range(-2, 3):
                    r = np.linalg.norm(xn[i] - xn[j] + bn @ np.array([a, b]))
                    s = rn[i] + rn[j]
                    if r < s:
                        e += 0.5 * (1 - r / s) ** 2
    assert e > 0
    np.testing.assert_allclose(float(soft_disks.energy(x, radii, box, None)), e, rtol=1e-13)


def test_energy_and_stress_invariant_under_strain_remap():
    # tilt 0.7 and the remapped tilt -0.3 describe the same lattice
    p = jamjax.random_packing(64, 0.88, seed=5)
    s = jnp.asarray(p.positions)
    radii = jnp.asarray(p.radii)
    s2, t2 = remap_fractional(s, jnp.asarray(0.7))
    assert abs(float(t2) + 0.3) < 1e-15

    def obs(s, t):
        x = to_cartesian(s, p.side, t)
        b = box_matrix(p.side, t)
        return soft_disks.energy(x, radii, b, None), soft_disks.stress_terms(x, radii, b, None)[:2]

    e1, (p1, tau1) = obs(s, 0.7)
    e2, (p2, tau2) = obs(s2, t2)
    assert float(e1) > 0
    np.testing.assert_allclose([e2, p2, tau2], [e1, p1, tau1], rtol=1e-12)


def test_shear_stress_is_dU_dgamma_and_pressure_is_minus_dU_dV():
    x, radii, box, p = _config(n=40, phi=0.9, tilt=0.1)
    s = jnp.linalg.solve(box, x.T).T
    L = p.side

    def u_of_tilt(g):
        return soft_disks.energy(to_cartesian(s, L, g), radii, box_matrix(L, g), None)

    def u_of_scale(lam):
        return soft_disks.energy(to_cartesian(s, lam * L, 0.1), radii, box_matrix(lam * L, 0.1), None)

    pres, tau, _ = soft_disks.stress_terms(x, radii, box, None)
    V = L * L
    np.testing.assert_allclose(float(tau), float(jax.grad(u_of_tilt)(0.1)) / V, rtol=1e-10)
    # V = lam^2 L^2: dU/dV = dU/dlam / (2 V) at lam = 1
    np.testing.assert_allclose(float(pres), -float(jax.grad(u_of_scale)(1.0)) / (2 * V), rtol=1e-10)
    assert float(pres) > 0


@pytest.mark.parametrize("tilt", [0.0, 0.5, -0.37])
def test_cell_list_equals_all_pairs(tilt):
    p = jamjax.random_packing(400, 0.86, seed=1)
    radii = p.radii
    x = to_cartesian(jnp.asarray(p.positions), p.side, tilt)[None]
    sides, tilts = jnp.array([p.side]), jnp.array([tilt])
    nm = NeighborManager(radii, mode="cell-list")
    idx = nm.build(x, sides, tilts)[0]
    box = box_matrix(p.side, tilt)
    assert idx.shape[0] == 2 and int(jnp.sum(idx[0] < 400)) > 400  # a padded half list
    assert bool(jnp.all((idx[0] < idx[1]) | (idx[0] == 400)))  # each pair once
    r = jnp.asarray(radii)
    f_cl = soft_disks.forces(x[0], r, box, idx)
    f_ap = soft_disks.forces(x[0], r, box, None)
    np.testing.assert_allclose(f_cl, f_ap, rtol=0, atol=1e-14)
    np.testing.assert_allclose(soft_disks.energy(x[0], r, box, idx), soft_disks.energy(x[0], r, box, None), rtol=1e-13)
    np.testing.assert_allclose(
        soft_disks.stress_terms(x[0], r, box, idx)[2], soft_disks.stress_terms(x[0], r, box, None)[2], rtol=1e-12
    )
    c_cl = soft_disks.contacts(x[0], r, box, idx, 1e-11)
    c_ap = soft_disks.contacts(x[0], r, box, None, 1e-11)
    assert int(soft_disks.count_contacts(c_cl, idx)) == int(soft_disks.count_contacts(c_ap, None)) > 0


def test_overflowing_list_is_reallocated_and_gives_the_same_minimum():
    """An AQS step relaxed with a list forced to overflow equals the one with ample capacity."""
    from jamjax.minimize import Minimizer

    p = jamjax.random_packing(400, 0.86, seed=2)
    sides = jnp.array([p.side])
    x0 = to_cartesian(jnp.asarray(p.positions), p.side, 0.0)[None]
    start = Minimizer(p.radii, 1e-12, 50_000).minimize(x0, sides, jnp.zeros(1))
    assert start.converged.all()
    # affine strain step dg = 1e-3 at fixed fractional coordinates
    s = jnp.linalg.solve(box_matrix(p.side, 0.0), start.x[0].T).T
    x = to_cartesian(s, p.side, 1e-3)[None]
    tilts = jnp.array([1e-3])
    tiny = NeighborManager(p.radii, mode="cell-list", capacity_multiplier=0.3)
    ample = NeighborManager(p.radii, mode="cell-list", capacity_multiplier=3.0)
    r_tiny = Minimizer(p.radii, 1e-12, 50_000, tiny).minimize(x, sides, tilts)
    r_ample = Minimizer(p.radii, 1e-12, 50_000, ample).minimize(x, sides, tilts)
    assert tiny.stats.reallocations >= 2 and tiny.stats.overflows >= 1  # overflowed, reallocated
    assert ample.stats.reallocations == 1
    assert r_tiny.idx.shape[-1] < r_ample.idx.shape[-1]
    assert r_tiny.converged.all() and r_ample.converged.all()
    box = box_matrix(p.side, 1e-3)
    e_t = soft_disks.energy(r_tiny.x[0], jnp.asarray(p.radii), box, None)
    e_a = soft_disks.energy(r_ample.x[0], jnp.asarray(p.radii), box, None)
    assert float(e_a) > 0
    np.testing.assert_allclose(float(e_t), float(e_a), rtol=1e-9)
    np.testing.assert_allclose(r_tiny.x, r_ample.x, rtol=0, atol=1e-8)


def test_cell_list_refused_for_a_tiny_box():
    p = jamjax.random_packing(8, 0.8, seed=0)
    nm = NeighborManager(p.radii, mode="cell-list")
    with pytest.raises(jamjax.InputError, match="all-pairs"):
        nm.build(jnp.asarray(p.cartesian())[None], jnp.array([p.side]), jnp.zeros(1))


def test_rattler_removal_on_a_hand_built_network():
    # a rigid core (0-5, each with >= 3 contacts), particle 6 hangs on 2 core contacts,
    # particle 7 on 6 and one core particle: removing 6 leaves 7 with 1 -> both rattlers, recursively.
    edges = [
        (0, 1),
        (0, 2),
        (1, 2),
        (1, 3),
        (2, 3),
        (3, 4),
        (2, 4),
        (4, 5),
        (3, 5),
        (0, 5),
        (0, 3),
        (6, 0),
        (6, 1),
        (7, 6),
        (7, 4),
        (8, 7),
    ]
    n = 9
    c = np.zeros((n, n), bool)
    for i, j in edges:
        c[i, j] = c[j, i] = True
    # the all-pairs form (an N x N contact matrix) ...
    nr, counts = soft_disks.remove_rattlers(jnp.asarray(c), None, n, 3)
    nr = np.asarray(nr)
    assert nr.tolist() == [True] * 6 + [False] * 3
    # counts are among non-rattlers only: 0 has 1,2,5,3 (6 removed)
    assert np.asarray(counts)[0] == 4 and np.asarray(counts)[6] == 0
    # ... and the half-list form with padding (pairs (2, P), padded with n) agree
    pairs = np.full((2, len(edges) + 3), n)
    pairs[:, : len(edges)] = np.array(edges).T
    contact = np.zeros(pairs.shape[1], bool)
    contact[: len(edges)] = True
    nr2, counts2 = soft_disks.remove_rattlers(jnp.asarray(contact), jnp.asarray(pairs), n, 3)
    np.testing.assert_array_equal(nr2, nr)
    np.testing.assert_array_equal(counts2, counts)
    # same answer from the rigidity package's independent NumPy implementation
    import rigidity

    r = rigidity.Rattlers("frictionless").compute(np.array(edges), n)
    assert np.array_equal(~np.asarray(r.rattler), nr)


def test_observables_on_a_relaxed_packing_agree_with_rigidity_package():
    import rigidity
    from jamjax.minimize import Minimizer
    from jamjax.observables import frictionless_observables

    p = jamjax.random_packing(64, 0.88, seed=7)
    x = jnp.asarray(p.cartesian())[None]
    res = Minimizer(p.radii, 1e-12).minimize(x, jnp.array([p.side]), jnp.zeros(1))
    box = box_matrix(p.side, 0.0)
    o = frictionless_observables(res.x[0], jnp.asarray(p.radii), box, None, 1e-11)
    c = rigidity.Contacts(contact_tol=1e-11).compute(np.asarray(res.x[0]), p.radii, np.asarray(box))
    r = rigidity.Rattlers("frictionless").compute(c)
    assert int(o["n_contacts"]) == c.n_contacts
    assert int(o["n_rattlers"]) == int(np.sum(r.rattler))
    np.testing.assert_allclose(float(o["z_nr"]), r.z_nr, rtol=1e-14)
    assert float(o["z_nr"]) > 4.0  # jammed at phi = 0.88: above isostaticity


def test_cell_too_small_after_compression_is_reallocated():
    """A list allocated for one box, reused after a compression whose cells would be too small."""
    p = jamjax.random_packing(600, 0.80, seed=4)
    radii = jnp.asarray(p.radii)
    nm = NeighborManager(p.radii, mode="cell-list")
    s = jnp.asarray(p.positions)
    nm.build(to_cartesian(s, p.side, 0.0)[None], jnp.array([p.side]), jnp.zeros(1))
    assert nm.stats.reallocations == 1
    side = p.side * 0.93  # compress: the cutoff spans a larger fraction of the cell
    x = to_cartesian(s, side, 0.5)
    pairs = nm.build(x[None], jnp.array([side]), jnp.array([0.5]))[0]
    assert nm.stats.reallocations >= 2 and nm.stats.cell_resizes >= 1
    box = box_matrix(side, 0.5)
    np.testing.assert_allclose(
        soft_disks.forces(x, radii, box, pairs), soft_disks.forces(x, radii, box, None), rtol=0, atol=1e-14
    )


def test_batched_shear_step_equals_single_cells():
    from jamjax.cell import Cell, shear_cell

    s = jnp.stack([jnp.asarray(jamjax.random_packing(16, 0.8, seed=b).positions) for b in range(3)])
    tilts = jnp.array([0.499, -0.2, 0.3])
    cell, s2 = shear_cell(Cell(jnp.full(3, 5.0), tilts, tilts + 2.0), s, 0.002)
    for b in range(3):
        c1, s1 = shear_cell(Cell(jnp.asarray(5.0), tilts[b], tilts[b] + 2.0), s[b], 0.002)
        np.testing.assert_array_equal(s2[b], s1)
        assert float(cell.tilt[b]) == float(c1.tilt) and float(cell.strain[b]) == float(c1.strain)
    assert abs(float(cell.tilt[0]) + 0.499) < 1e-12  # remapped past 1/2, strain kept
    assert float(cell.strain[0]) == pytest.approx(2.501)


def test_cell_arithmetic_in_numpy_is_jax_numpy_s_or_the_correctly_rounded_quotient():
    """``xp=numpy`` (the numba engines' host loops) runs the same operations as jax.numpy: the same
    bits for the box, x = B s and the shear step with its remap (products, sums, rounding, mod);
    s = B^-1 x divides by L, which NumPy rounds correctly (checked against Python's float
    division, element by element) and XLA:CPU does not always (within 1 ulp)."""
    from jamjax.cell import Cell, shear_cell, to_fractional

    rng = np.random.default_rng(3)
    s = rng.random((500, 2))
    s[:4] = [[0.0, 0.0], [1.0 - 2**-53, 0.5], [0.25, 1.0 - 2**-53], [2**-60, 0.75]]
    for side, tilt, dg in [(7.3, 0.2, 1e-3), (41.0, 0.4999, 2e-3), (12.1, -0.5, -0.3), (5.0, 0.45, 0.7)]:
        for a, b in [
            (box_matrix(side, tilt), box_matrix(side, tilt, xp=np)),
            (box_matrix([side, 2 * side], [tilt, -tilt]), box_matrix([side, 2 * side], [tilt, -tilt], xp=np)),
            (to_cartesian(s, side, tilt), to_cartesian(s, side, tilt, xp=np)),
        ]:
            assert isinstance(b, np.ndarray) and np.asarray(a).tobytes() == b.tobytes()
        (cj, sj), (cn, sn) = (shear_cell(Cell(side, tilt, 0.1), s, dg, xp=m) for m in (jnp, np))
        assert np.asarray(sj).tobytes() == sn.tobytes()
        assert float(cj.tilt) == float(cn.tilt) and float(cj.strain) == float(cn.strain) and abs(float(cn.tilt)) <= 0.5
        x = to_cartesian(s, side, tilt, xp=np) * 3.0 - 50.0  # outside the cell: the wrap matters
        got = to_fractional(x, side, tilt, xp=np)
        for i in range(0, 500, 7):  # Python floats: correctly rounded division, the same steps
            sy = float(x[i, 1]) / side
            sx = float(x[i, 0]) / side - tilt * sy
            assert got[i].tolist() == [sx % 1.0, sy % 1.0]
        ref, raw = (to_fractional(x, side, tilt, wrap=False, xp=m) for m in (jnp, np))
        scale = (np.abs(x[:, 0]) + np.abs(x[:, 1])) / side  # the size of the terms of s_x = x / L - g s_y
        assert np.all(np.abs(np.asarray(ref) - raw) <= 4 * np.spacing(scale)[:, None])
        assert np.any(np.asarray(ref) != raw)  # else this test would not need the bound
