"""Periodic tiling of contact networks, and the contracted pebble game and vectorised wrapping
test against the node-level implementations they replace."""

import numpy as np
import pytest

from rigidity import (
    Contacts,
    PebbleGame,
    Percolation,
    RigidityError,
    box_matrix,
    pebble_edges,
)
from rigidity.readers import read_rigidlibrary
from rigidity.tiling import image_shifts, tile_network, tile_positions
from tests.reference import DATASIM, SKIP_REASON  # noqa: E402


def triangular(n_side, tilt=0.0):
    """Periodic triangular lattice of unit spacing, n_side^2 nodes, in the cell of sides
    (n, 0) and (tilt n, n sqrt(3)/2) (commensurate for 2 tilt n + n even): pairs, branch
    vectors, positions, box. Contacts are found by the cell list, with the tilt."""
    h = np.sqrt(3) / 2
    i, j = np.meshgrid(np.arange(n_side), np.arange(n_side), indexing="ij")
    x = np.stack([i.ravel() + 0.5 * j.ravel(), h * j.ravel()], 1)
    box = np.array([[n_side, tilt * n_side], [0.0, n_side * h]])
    c = Contacts().compute(x, np.full(len(x), 0.5 + 1e-6), box)
    assert c.n_contacts == 3 * len(x)
    return c.pairs, c.branch, x, box


def edge_set(p):
    return set(map(tuple, np.sort(p, 1).tolist()))


@pytest.mark.parametrize("tilt", [0.0, 0.3, -0.5])
def test_tiled_contacts_are_the_contacts_of_the_tiled_cell(tilt):
    rng = np.random.default_rng(5)
    n = 150
    radii = np.where(np.arange(n) < n // 2, 0.5, 0.7)
    side = np.sqrt(np.pi * (radii**2).sum() / 0.9)
    box = box_matrix(side, tilt)
    x = rng.random((n, 2)) @ box.T
    c = Contacts().compute(x, radii, box)
    sh = image_shifts(c.pairs, c.branch, x, box)
    assert np.abs(sh).max() == 1  # contacts do cross the boundary, with the tilt
    for kx, ky in [(2, 2), (3, 2), (1, 3)]:
        tiled = tile_network(c.pairs, sh, n, kx, ky)
        xt, bt = tile_positions(x, box, kx, ky)
        if kx == ky or tilt == 0:  # the contact search needs |tilt| <= 1/2 in the tiled cell
            ct = Contacts().compute(xt, np.tile(radii, kx * ky), bt)
            assert edge_set(ct.pairs) == edge_set(tiled)
        assert len(tiled) == kx * ky * len(c.pairs)
        deg = np.bincount(tiled.ravel(), minlength=kx * ky * n)
        assert np.array_equal(deg, np.tile(c.z, kx * ky))
        # branch vectors tile unchanged: every tiled contact is still a minimum image
        st = image_shifts(tiled, np.tile(c.branch, (kx * ky, 1)), xt, bt)
        assert np.abs(st).max() <= 1


@pytest.mark.parametrize("k_tile", [1, 2, 3])
def test_tiled_rigid_lattice_stays_one_rigid_cluster(k_tile):
    """A periodic triangular lattice is (2,2)-rigid with 2 free pebbles (the translations); the
    tiled torus too, so n_free stays 2 while edges grow k^2 times. Copies left unconnected
    (every partner in the same tile) would give 2 k^2 free pebbles and k^2 clusters; a wrong
    partner tile gives the wrong degree or wrapping."""
    pairs, branch, x, box = triangular(8, tilt=0.25)
    n = len(x)
    sh = image_shifts(pairs, branch, x, box)
    e = tile_network(pairs, sh, n, k_tile)
    nt = n * k_tile**2
    g = PebbleGame(2, 2).compute(e, nt)
    assert g.n_free == 2 and g.n_clusters == 1 and g.largest_cluster == nt
    assert g.n_redundant == 3 * nt - (2 * nt - 2)
    _, bt = tile_positions(x, box, k_tile)
    pc = Percolation().compute(e, np.tile(branch, (k_tile**2, 1)), bt, g.clusters, nt)
    assert pc.wrap_rank.tolist() == [2] and pc.p_inf == 1.0


def test_tiling_errors():
    with pytest.raises(RigidityError, match="both repetitions"):
        tile_network([[0, 1]], [[0, 0]], 2, 0)
    with pytest.raises(RigidityError, match="not cell images"):
        image_shifts([[0, 1]], [[0.3, 0.0]], [[0, 0], [0.5, 0]], box_matrix(1.0))


def random_multigraph(rng, n, m, max_mult):
    e = rng.integers(0, n, (m, 2))
    e = e[e[:, 0] != e[:, 1]]
    return e, rng.integers(1, max_mult + 1, len(e))


def same_game(a, b):
    assert a.summary() == b.summary()
    assert np.array_equal(a.independent, b.independent)
    assert np.array_equal(a.edge_cluster, b.edge_cluster)
    assert np.array_equal(a.node_cluster, b.node_cluster)
    assert [c.tolist() for c in a.clusters] == [c.tolist() for c in b.clusters]
    assert np.array_equal(a.cluster_redundant, b.cluster_redundant)


@pytest.mark.parametrize("k,l", [(2, 2), (3, 2), (3, 3), (2, 1), (3, 1)])
def test_contracted_equals_reference_on_random_graphs(k, l):
    rng = np.random.default_rng(10 * k + l)
    for trial in range(30):
        n = int(rng.integers(4, 60))
        m = int(rng.integers(n // 2, 3 * n))
        e, mult = random_multigraph(rng, n, m, 2 if trial % 2 else 1)
        for order in ("random", "given", "local"):
            ref = PebbleGame(k, l, order=order, method="reference").compute(e, n, mult)
            new = PebbleGame(k, l, order=order).compute(e, n, mult)
            assert new.method == "contracted"
            same_game(ref, new)


@pytest.mark.skipif(not DATASIM.exists(), reason=SKIP_REASON)
@pytest.mark.parametrize("k,l", [(3, 2), (3, 3), (2, 2)])
def test_contracted_equals_reference_on_tiled_diluted_rigidlibrary(k, l):
    snap = read_rigidlibrary(DATASIM, 5000)
    sh = image_shifts(snap.pairs, snap.branch, snap.positions, snap.box)
    rng = np.random.default_rng(1)
    for tiles, keep_frac in [(1, 1.0), (2, 1.0), (2, 0.9), (2, 0.8)]:
        e = tile_network(snap.pairs, sh, snap.n_particles, tiles)
        mob = np.tile(snap.mobilized, tiles**2)
        keep = rng.random(len(e)) < keep_frac
        pe, mult = pebble_edges(e[keep], k, mob[keep])
        n = snap.n_particles * tiles**2
        same_game(PebbleGame(k, l, method="reference").compute(pe, n, mult), PebbleGame(k, l).compute(pe, n, mult))


def test_method_errors():
    with pytest.raises(RigidityError, match="needs l <= k"):
        PebbleGame(2, 3, method="contracted")
    with pytest.raises(RigidityError, match="method = 'fast'"):
        PebbleGame(method="fast")
    assert PebbleGame(2, 3).method == "reference" and PebbleGame(3, 2).method == "contracted"


@pytest.mark.parametrize("k,l", [(2, 2), (2, 3), (3, 2)])
def test_percolation_matches_the_python_walk(k, l):
    pairs, branch, x, box = triangular(8, tilt=0.5)
    n = len(x)
    rng = np.random.default_rng(3)
    for trial in range(6):
        keep = rng.random(len(pairs)) < 0.75 + 0.04 * trial
        e, br = pairs[keep], branch[keep]
        pe, mult = pebble_edges(e, k, rng.random(len(e)) < 0.2)
        g = PebbleGame(k, l).compute(pe, n, mult)
        ec = g.edge_cluster if l > k else None
        pc = Percolation().compute(e, br, box, g.clusters, n, edge_cluster=ec)
        inv = np.linalg.inv(box)
        for c, nodes in enumerate(g.clusters):
            inside = np.zeros(n, bool)
            inside[nodes] = True
            sel = inside[e[:, 0]] & inside[e[:, 1]]
            if ec is not None:
                sel &= ec == c
            ref = Percolation._windings_reference(e[sel], br[sel], nodes, n, inv)
            assert np.array_equal(pc.windings[c], ref)
            rank = int(np.linalg.matrix_rank(ref)) if len(ref) else 0
            assert pc.wrap_rank[c] == rank
