"""Contacts, rattlers and the wrapping test on hand-built and lattice configurations."""

import numpy as np
import pytest

from rigidity import (
    Contacts,
    NotComputedError,
    PebbleGame,
    Percolation,
    Rattlers,
    RigidityError,
    box_matrix,
    find_pairs,
)


def brute_pairs(x, box, r_cut):
    """All pairs closer than r_cut over the 9 nearest images (no minimum-image rounding)."""
    shifts = np.array([[a, b] for a in (-1, 0, 1) for b in (-1, 0, 1)]) @ box.T
    d = x[None, :, None, :] - x[:, None, None, :] + shifts[None, None]
    best = np.linalg.norm(d, axis=-1).min(-1)
    i, j = np.nonzero(np.triu(best < r_cut, 1))
    return list(zip(i.tolist(), j.tolist()))


@pytest.mark.parametrize("tilt", [0.0, 0.37, -0.5])
def test_cell_list_matches_all_images(tilt):
    rng = np.random.default_rng(int(10 * tilt) + 5)
    box = box_matrix(9.0, tilt)
    n = 120
    x = rng.random((n, 2)) @ box.T
    pairs, branch = find_pairs(x, box, 1.9)
    assert [tuple(p) for p in pairs.tolist()] == brute_pairs(x, box, 1.9)
    assert np.all(np.linalg.norm(branch, axis=1) < 1.9)


def tri_lattice(nx, ny, a=1.0):
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    x = np.stack([a * (i + 0.5 * (j % 2)), a * np.sqrt(3) / 2 * j], -1).reshape(-1, 2)
    return x + 0.1


def test_contacts_triangular_lattice_tilted_cell():
    n = 8
    a1, a2 = np.array([1.0, 0.0]), np.array([0.5, np.sqrt(3) / 2])
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    x = (i.reshape(-1, 1) * a1 + j.reshape(-1, 1) * a2) + 0.05
    box = np.array([[n, n * 0.5], [0.0, n * np.sqrt(3) / 2]])  # tilt 1/2
    c = Contacts().compute(x, np.full(len(x), 0.5 + 1e-6), box)
    assert c.n_contacts == 3 * n * n and np.all(c.z == 6)
    g = PebbleGame(2, 2).compute(c.pairs, len(x))
    pc = Percolation().compute(c.pairs, c.branch, box, g.clusters, len(x))
    assert g.largest_cluster == n * n and pc.wrap_rank.tolist() == [2] and pc.p_inf == 1.0


def test_wrapping_strip_and_open_patch():
    nx, ny = 10, 4
    x = tri_lattice(nx, ny)
    r = np.full(len(x), 0.5 + 1e-6)
    box = np.array([[nx, 0.0], [0.0, 20.0]])  # periodic along x only (tall box)
    c = Contacts().compute(x, r, box)
    g = PebbleGame(2, 3).compute(c.pairs, len(x))
    assert g.largest_cluster == len(x)
    pc = Percolation().compute(c.pairs, c.branch, box, g.clusters, len(x))
    assert pc.wraps.tolist() == [True] and pc.wrap_rank.tolist() == [1]
    assert pc.windings[0].tolist() == [[1, 0]]
    # an open patch in a bigger box: same lattice, no bond across the boundary
    big = np.array([[nx + 5.0, 0.0], [0.0, 20.0]])
    c2 = Contacts().compute(x, r, big)
    g2 = PebbleGame(2, 3).compute(c2.pairs, len(x))
    pc2 = Percolation().compute(c2.pairs, c2.branch, big, g2.clusters, len(x))
    assert g2.largest_cluster == len(x) and not pc2.wraps.any() and pc2.p_inf == 0


def test_contacts_threshold_and_mobilized():
    x = np.array([[0.0, 0.0], [0.999, 0.0], [0.0, 1.001]])
    c = Contacts(mu=0.5).compute(
        x,
        [0.5, 0.5, 0.5],
        None,
    )
    assert c.pairs.tolist() == [[0, 1]]
    c = Contacts(mu=0.5).compute(x, [0.5] * 3, None, pairs=[[0, 1], [0, 2]], f_n=[1.0, 1.0], f_t=[-0.5, 0.49])
    assert c.mobilized.tolist() == [True, False] and c.z.tolist() == [2, 1, 1]
    with pytest.raises(RigidityError, match=r"radii has shape \(2,\); expected \(3\)"):
        Contacts().compute(x, [0.5, 0.5])
    with pytest.raises(NotComputedError, match="call compute first"):
        Contacts().pairs


def k4_plus_tail():
    return np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3], [4, 0], [4, 1], [4, 5], [5, 2]])


def test_rattlers_frictionless_recursive():
    r = Rattlers("frictionless").compute(k4_plus_tail(), 7)
    # 6 (no contact) and 5 (2 contacts) go, then 4 drops to 2 contacts and goes too
    assert np.flatnonzero(r.rattler).tolist() == [4, 5, 6]
    assert r.n_nr == 4 and r.z_nr == pytest.approx(3.0) and r.z == pytest.approx(20 / 7)
    assert r.active.sum() == 6


def test_rattlers_frictional_and_mobilized_count():
    p = k4_plus_tail()
    mob = np.zeros(len(p), bool)
    mob[[0, 8]] = True
    r = Rattlers("frictional").compute(p, 7, mobilized=mob)
    assert np.flatnonzero(r.rattler).tolist() == [6]
    assert r.n_m == pytest.approx(2 / 6) and r.z_mu == pytest.approx(2 * 10 / 6 - 2 / 6)


@pytest.mark.parametrize("side", [-1, 1])
def test_force_balanced_angle_rule(side):
    mu = 0.3
    theta_c = np.pi - 2 * np.arctan(mu)
    theta = theta_c + side * 0.01
    # particle 0 touches 1 and 2 at angle theta; 1, 2, 3, 4 form a K4
    pos = np.array(
        [[0, 0], [np.cos(theta / 2), np.sin(theta / 2)], [np.cos(theta / 2), -np.sin(theta / 2)], [3, 1], [3, -1]],
        float,
    )
    p = np.array([[0, 1], [0, 2], [1, 2], [1, 3], [1, 4], [2, 3], [2, 4], [3, 4]])
    c = Contacts().compute(pos, np.full(5, 0.5), None, pairs=p)
    r = Rattlers("force_balanced", mu=mu).compute(c)
    assert bool(r.rattler[0]) == (side < 0)
    assert not Rattlers("frictional").compute(c).rattler[0]


def test_rattler_errors():
    with pytest.raises(RigidityError, match="rule = 'x'"):
        Rattlers("x")
    with pytest.raises(RigidityError, match="needs mu"):
        Rattlers("force_balanced")
    with pytest.raises(NotComputedError, match="call compute first"):
        Rattlers().z_nr
