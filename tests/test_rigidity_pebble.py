"""The (k, l) pebble game against brute force, PyRigi and the published RigidLibrary table."""

import itertools

import numpy as np
import pytest

from rigidity import NotComputedError, PebbleGame, RigidityError, RigidLibraryWalk
from tests.reference import DATASIM, SKIP_REASON


def random_multigraph(rng, n, m, max_mult=2):
    pairs = [p for p in itertools.combinations(range(n), 2)]
    pick = rng.choice(len(pairs), size=min(m, len(pairs)), replace=False)
    e = np.array([pairs[i] for i in pick], dtype=np.int64).reshape(-1, 2)
    mult = rng.integers(1, max_mult + 1, size=len(e))
    return e, mult


def span(copies, nodes_mask):
    return sum(1 for u, v in copies if nodes_mask[u] and nodes_mask[v])


def is_sparse(copies, n, k, l):
    """Every vertex subset with an edge spans at most k n' - l edges (subset enumeration)."""
    for r in range(2, n + 1):
        for sub in itertools.combinations(range(n), r):
            mask = np.zeros(n, bool)
            mask[list(sub)] = True
            s = span(copies, mask)
            if s and s > k * r - l:
                return False
    return True


def brute(copies, n, k, l):
    """Rank by greedy on the (k, l)-sparsity matroid, and maximal tight vertex sets (>= 2 nodes)."""
    ind = []
    for c in copies:
        if is_sparse(ind + [c], n, k, l):
            ind.append(c)
    tight = []
    for r in range(2, n + 1):
        for sub in itertools.combinations(range(n), r):
            mask = np.zeros(n, bool)
            mask[list(sub)] = True
            if span(ind, mask) == k * r - l:
                tight.append(frozenset(sub))
    maximal = {t for t in tight if not any(t < o for o in tight)}
    return len(ind), maximal


@pytest.mark.parametrize("k,l", [(2, 2), (2, 3), (3, 2), (3, 3)])
def test_brute_force_rank_and_clusters(k, l):
    rng = np.random.default_rng(100 * k + l)
    for trial in range(12):
        n = int(rng.integers(3, 8))
        m = int(rng.integers(2, n * (n - 1) // 2 + 1))
        e, mult = random_multigraph(rng, n, m, max_mult=2 if k == 3 else 1 + (trial % 2))
        copies = [tuple(x) for x, c in zip(e.tolist(), mult) for _ in range(c)]
        g = PebbleGame(k, l).compute(e, n, mult)
        rank, comps = brute(copies, n, k, l)
        assert g.n_independent == rank
        assert g.n_free == k * n - rank
        assert g.n_redundant == len(copies) - rank
        # the independent copies form a sparse set
        ind = [tuple(x) for x, c in zip(e.tolist(), g.independent) for _ in range(c)]
        assert is_sparse(ind, n, k, l)
        assert {frozenset(c.tolist()) for c in g.clusters} == comps
        assert sorted(g.cluster_sizes.tolist(), reverse=True) == g.cluster_sizes.tolist()
        if l <= k:  # vertex-disjoint clusters: node labels are exact
            for c, nodes in enumerate(g.clusters):
                assert np.all(g.node_cluster[nodes] == c)


def test_double_edges_make_pairs_rigid_in_22():
    # a double edge is (2,2)-tight; a third copy is redundant
    g = PebbleGame(2, 2).compute([[0, 1], [1, 2]], 3, multiplicity=[3, 1])
    assert (g.n_independent, g.n_redundant, g.n_clusters) == (3, 1, 1)
    assert g.clusters[0].tolist() == [0, 1] and g.overconstrained.tolist() == [True]
    assert g.cluster_bonds.tolist() == [3]


def test_finite_clusters_in_a_k2_game_are_found_when_they_have_one_edge_to_spare():
    # a finite cluster needs k n - 3 independent edges to be rigid; the (k,2) game calls it tight
    # only with k n - 2: a minimally rigid triangle is missed, an over-constrained K4 is found
    tri = PebbleGame(2, 2).compute([[0, 1], [1, 2], [0, 2]], 3)
    assert tri.n_clusters == 0 and tri.n_redundant == 0
    k4 = PebbleGame(2, 2).compute(list(itertools.combinations(range(4), 2)), 4)
    assert (k4.n_independent, k4.n_redundant, k4.n_clusters) == (2 * 4 - 2, 0, 1)
    assert k4.clusters[0].tolist() == [0, 1, 2, 3]
    # (3,2), the frictional game: 4 disks, 5 non-mobilized contacts (double edges) = 3 n - 2 edges
    g = PebbleGame(3, 2).compute(list(itertools.combinations(range(4), 2))[:5], 4, multiplicity=[2] * 5)
    assert (g.n_independent, g.n_clusters) == (3 * 4 - 2, 1) and g.clusters[0].tolist() == [0, 1, 2, 3]


def random_simple(rng, n, z):
    m = int(z * n / 2)
    e = set()
    while len(e) < m:
        i, j = sorted(rng.integers(0, n, 2).tolist())
        if i != j:
            e.add((i, j))
    return np.array(sorted(e))


def test_against_pyrigi_laman():
    pyrigi = pytest.importorskip("pyrigi")
    rng = np.random.default_rng(7)
    for n, z in [(30, 3.0), (40, 3.6), (30, 4.2)]:
        e = random_simple(rng, n, z)
        g = PebbleGame(2, 3).compute(e, n)
        G = pyrigi.Graph([tuple(x) for x in e.tolist()])
        G.add_vertices(range(n))
        ref = {frozenset(c) for c in G.rigid_components() if len(c) >= 2}
        assert {frozenset(c.tolist()) for c in g.clusters} == ref
        sub = pyrigi.Graph([tuple(x) for x, i in zip(e.tolist(), g.independent) if i])
        assert sub.is_kl_sparse(2, 3)
        for K, L in [(2, 2), (3, 3)]:
            gk = PebbleGame(K, L).compute(e, n)
            sub = pyrigi.Graph([tuple(x) for x, i in zip(e.tolist(), gk.independent) if i])
            assert sub.is_kl_sparse(K, L)
            assert gk.n_redundant == 0 or not G.is_kl_sparse(K, L)


def load_datasim(snap=5000):
    d = np.loadtxt(DATASIM / f"Contact{snap}.dat")
    return d[:, :2].astype(np.int64), d[:, 4] > 0


@pytest.mark.skipif(not DATASIM.exists(), reason=SKIP_REASON)
@pytest.mark.parametrize(
    "k,l,redundant,free,clusters,largest", [(3, 3, 330, 87, 1, 996), (3, 2, 329, 86, 1, 996), (2, 2, 0, 120, 0, 0)]
)
def test_rigidlibrary_published(k, l, redundant, free, clusters, largest):
    e, mob = load_datasim()
    g = PebbleGame(k, l).compute(e, 1024, np.where(mob, 1, 2) if k == 3 else None)
    assert (g.n_redundant, g.n_free, g.n_clusters, g.largest_cluster) == (redundant, free, clusters, largest)


@pytest.mark.skipif(not DATASIM.exists(), reason=SKIP_REASON)
def test_rigidlibrary_23():
    """Published: 0 redundant, 120 free, largest 7, 1380 clusters. The maximal (2,3)-tight
    subgraphs number exactly 1376 (PyRigi's rigid_components agrees, slow test). RigidLibrary
    counts one entry per cluster walk; its walk stops after the first two neighbour checks when
    the check around the second end finds no new rigid neighbour, so on this snapshot it first
    labels 4 components only in part (5 of 7 nodes, 4 of 5 three times); a later walk from an
    unlabelled bond of each finds it whole, overlaps the earlier labels ("Found a (part)
    duplicate cluster"), merges them, and still appends an entry: 1376 + 4 = 1380.
    RigidLibraryWalk re-implements that rule and derives the 1380 (see
    test_rigidity_rigidlibrary_walk.py and docs/rigidity.md)."""
    e, _ = load_datasim()
    g = PebbleGame(2, 3).compute(e, 1024)
    assert (g.n_redundant, g.n_free, g.largest_cluster) == (0, 120, 7)
    assert g.n_clusters == 1376
    w = RigidLibraryWalk(2, 3).compute(e, 1024)
    assert (w.n_redundant, w.n_free, w.largest_entry) == (0, 120, 7)
    assert w.n_entries == 1380 and len(w.duplicates) == 4 and w.n_distinct == 1376
    assert {frozenset(c.tolist()) for c in w.clusters} == {frozenset(c.tolist()) for c in g.clusters}
    # every cluster is (2,3)-tight and two clusters share at most one node
    for c, nodes in enumerate(g.clusters):
        assert g.cluster_bonds[c] == 2 * len(nodes) - 3
    owner = {}
    for c, nodes in enumerate(g.clusters):
        for a, b in itertools.combinations(nodes.tolist(), 2):
            assert (a, b) not in owner
            owner[(a, b)] = c


@pytest.mark.slow
def test_rigidlibrary_23_pyrigi():
    pyrigi = pytest.importorskip("pyrigi")
    e, _ = load_datasim()
    g = PebbleGame(2, 3).compute(e, 1024)
    ref = {frozenset(c) for c in pyrigi.Graph([tuple(x) for x in e.tolist()]).rigid_components() if len(c) >= 2}
    assert {frozenset(c.tolist()) for c in g.clusters} == ref


def isostatic_network(rng, n):
    """A random (2,2)-tight graph: Henneberg-like growth on a double edge, N_c = 2(N-1)."""
    e = [(0, 1), (0, 1)]
    for v in range(2, n):
        a, b = rng.choice(v, 2, replace=False)
        e += [(int(a), v), (int(b), v)]
    return np.array(e)


def test_isostatic_fig1():
    rng = np.random.default_rng(3)
    e = isostatic_network(rng, 30)
    # replace the double edge by a simple edge plus an edge elsewhere keeping N_c = 2(N-1)
    n = 30
    assert len(e) == 2 * (n - 1)
    g = PebbleGame(2, 2).compute(e, n)
    assert g.n_clusters == 1 and g.largest_cluster == n and g.n_redundant == 0
    for drop in range(len(e)):
        g2 = PebbleGame(2, 2).compute(np.delete(e, drop, axis=0), n)
        assert g2.largest_cluster < n


def test_errors():
    with pytest.raises(RigidityError, match=r"\(k, l\) = \(2, 4\)"):
        PebbleGame(2, 4)
    with pytest.raises(RigidityError, match=r"shape \(3,\); expected \(any, 2\)"):
        PebbleGame().compute([1, 2, 3], 4)
    with pytest.raises(RigidityError, match="edge end 5 is outside"):
        PebbleGame().compute([[0, 5]], 4)
    with pytest.raises(RigidityError, match="self loop"):
        PebbleGame().compute([[1, 1]], 4)
    with pytest.raises(NotComputedError, match="call compute first"):
        PebbleGame().largest_cluster
    with pytest.raises(NotComputedError, match="call compute first"):
        PebbleGame().summary()


def test_order_does_not_change_counts():
    rng = np.random.default_rng(11)
    e = random_simple(rng, 300, 4.0)
    mult = rng.integers(1, 3, len(e))
    a = PebbleGame(3, 2, order="given").compute(e, 300, mult)
    for seed in (1, 2):
        b = PebbleGame(3, 2, seed=seed).compute(e, 300, mult)
        assert (a.n_redundant, a.n_clusters) == (b.n_redundant, b.n_clusters)
        assert [c.tolist() for c in a.clusters] == [c.tolist() for c in b.clusters]
