"""The (k, l) pebble game with rigid-cluster (component) detection."""

import numpy as np

from . import _edge_order
from . import _pebble_contracted as contracted
from . import _pebble_core as core
from ._checks import Computed, NotComputedError, RigidityError, array
from ._checks import edges as _edges


def edge_input(edges, n_nodes, multiplicity=None):
    """Checked (n, edges (M, 2) int64, multiplicity (M,) int64 >= 1) of a multigraph."""
    n = int(n_nodes)
    if n < 0:
        raise RigidityError(f"n_nodes = {n_nodes!r} must be >= 0")
    e = _edges(edges, n)
    if multiplicity is None:
        return n, e, np.ones(len(e), dtype=np.int64)
    mult = array("multiplicity", multiplicity, (len(e),), np.int64)
    if mult.size and mult.min() < 1:
        raise RigidityError(f"multiplicity {mult.min()} < 1; every row is at least one edge")
    return n, e, mult


class PebbleGame(Computed):
    """(k, l) pebble game on a multigraph, with Lee & Streinu component detection.

    ``PebbleGame(k=2, l=2, order="local", seed=0).compute(edges, n_nodes, multiplicity=None)``.
    Edges are played in the order of a breadth-first numbering of the nodes, so that consecutive
    edges are neighbours and memory is reached in order (the default, ``"local"``: the fastest on
    large networks, docs/rigidity.md); ``order="random"``: a seeded random order (``seed``);
    ``"given"``: as listed. Counts and clusters do not depend on the order, which copies are
    called redundant does. Each row of ``edges``
    stands for ``multiplicity`` parallel edges (default 1). Rigid clusters are the maximal
    (k, l)-tight subgraphs with two or more nodes; they are disjoint for ``l <= k`` and may share
    single nodes (hinges) for ``k < l < 2k``. Clusters are numbered by size, largest first
    (ties: by smallest node).

    ``method="auto"``: for ``l <= k`` the contracted game (each component a union-find body
    with l pebbles, ``_pebble_contracted``), otherwise the node-level component game
    (``"reference"``, ``_pebble_core``); both give the same results.

    Results (after ``compute``):
      n_nodes, n_edges (edge copies), n_independent, n_redundant, n_free = k n_nodes - n_independent.
      independent: (E,) int, independent copies of each row; redundant: (E,) int.
      edge_cluster: (E,) int, cluster of each row (-1: in none).
      node_cluster: (n_nodes,) int, the cluster of each node (the largest one holding it when
        clusters share hinges), -1 if none.
      clusters: list of (n_c,) int node arrays; cluster_sizes: (C,) nodes; cluster_bonds: (C,)
        edge copies inside; cluster_redundant: (C,) redundant copies inside; overconstrained: (C,)
        bool; n_clusters; largest_cluster (0 when there is none).
    """

    def __init__(self, k=2, l=2, order="local", seed=0, method="auto"):
        k, l = int(k), int(l)
        if order not in ("random", "given", "local"):
            raise RigidityError(f"order = {order!r}; expected 'random', 'given' or 'local'")
        self.order, self.seed = order, seed
        if k < 1 or not 0 <= l < 2 * k:
            raise RigidityError(f"(k, l) = ({k}, {l}): need k >= 1 and 0 <= l < 2k")
        self.k, self.l = k, l
        if method not in ("auto", "contracted", "reference"):
            raise RigidityError(f"method = {method!r}; expected 'auto', 'contracted' or 'reference'")
        if method == "contracted" and l > k:
            raise RigidityError(f"method 'contracted' needs l <= k; got (k, l) = ({k}, {l})")
        self.method = ("contracted" if l <= k else "reference") if method == "auto" else method

    def compute(self, edges, n_nodes, multiplicity=None):
        n, e, mult = edge_input(edges, n_nodes, multiplicity)
        row = np.repeat(np.arange(len(e)), mult)
        eu = e[row, 0].copy()
        ev = e[row, 1].copy()
        # counts and clusters do not depend on the order; a random order keeps the giant
        # cluster from forming early and being re-walked at each step
        if self.order == "random":
            perm = np.random.default_rng(self.seed).permutation(len(eu))
        elif self.order == "local":
            rank = _edge_order.bfs_rank(n, eu, ev)
            perm = np.argsort(np.minimum(rank[eu], rank[ev]), kind="stable")
        else:
            perm = np.arange(len(eu))
        if self.method == "contracted":
            ind_p, nodes, comps, ecomp, anomalies = _contracted(n, self.k, self.l, eu, ev, perm)
        else:
            ind_p, nodes, comps, ecomp, anomalies = _reference(n, self.k, self.l, eu, ev, perm)
        ind = np.empty_like(ind_p)
        ind[perm] = ind_p
        if anomalies:
            raise RuntimeError(f"pebble game: {anomalies} redundant edges outside components (bug)")
        # dense labels by size, largest first, ties by smallest node
        live, comps_dense = np.unique(comps, return_inverse=True)
        sizes = np.bincount(comps_dense, minlength=len(live))
        first = np.full(len(live), n, dtype=np.int64)
        np.minimum.at(first, comps_dense, nodes)
        rank = np.lexsort((first, -sizes))
        relabel = np.empty(len(live), dtype=np.int64)
        relabel[rank] = np.arange(len(live))
        node_lab = relabel[comps_dense]
        ecl = -np.ones(len(ecomp), dtype=np.int64)
        has = ecomp >= 0
        ecl[has] = relabel[np.searchsorted(live, ecomp[has])]
        nc = len(live)
        self.n_nodes = n
        self.n_edges = int(len(eu))
        self.independent = np.bincount(row, weights=ind, minlength=len(e)).astype(np.int64)
        self.redundant = mult - self.independent
        self.n_independent = int(ind.sum())
        self.n_redundant = self.n_edges - self.n_independent
        self.n_free = self.k * n - self.n_independent
        erow = -np.ones(len(e), dtype=np.int64)
        erow[row] = ecl
        self.edge_cluster = erow
        so = np.lexsort((nodes, node_lab))
        self.clusters = np.split(nodes[so], np.cumsum(sizes[rank])[:-1]) if nc else []
        self.cluster_sizes = np.sort(sizes)[::-1].astype(np.int64) if nc else np.zeros(0, np.int64)
        inside = ecl >= 0
        self.cluster_bonds = np.bincount(ecl[inside], minlength=nc).astype(np.int64)
        self.cluster_redundant = np.bincount(ecl[inside], weights=~ind[inside], minlength=nc).astype(np.int64)
        self.overconstrained = self.cluster_redundant > 0
        nodecl = np.full(n, nc, dtype=np.int64)
        np.minimum.at(nodecl, nodes, node_lab)  # smallest label = largest cluster
        nodecl[nodecl == nc] = -1
        self.node_cluster = nodecl
        self.n_clusters = nc
        self.largest_cluster = int(self.cluster_sizes[0]) if nc else 0
        self._done = True
        return self

    def summary(self):
        """Dict of the counts, JSON-ready (cluster sizes in nodes, descending)."""
        self._need()
        return dict(
            n_nodes=self.n_nodes,
            n_edges=self.n_edges,
            k=self.k,
            l=self.l,
            n_independent=self.n_independent,
            n_redundant=self.n_redundant,
            n_free=self.n_free,
            n_clusters=self.n_clusters,
            largest_cluster=self.largest_cluster,
            cluster_sizes=[int(s) for s in self.cluster_sizes],
        )

    def __getattr__(self, name):
        if not name.startswith("_") and name in _RESULTS:
            raise NotComputedError(f"PebbleGame: call compute first (before reading {name})")
        raise AttributeError(name)


def _contracted(n, k, l, eu, ev, perm):
    """(independent in play order, nodes and components of (node, component) pairs, component
    of each edge copy or -1, anomalies) from the contracted game."""
    ind_p, root, body, anomalies = contracted.pebble_game(n, k, l, eu[perm], ev[perm])
    comp = np.where(body[root], root, -1)
    nodes = np.flatnonzero(comp >= 0)
    ecomp = np.where(root[eu] == root[ev], comp[eu], -1)
    return ind_p, nodes, comp[nodes], ecomp, anomalies


def _reference(n, k, l, eu, ev, perm):
    """As ``_contracted``, from the node-level component game (any 0 <= l < 2k)."""
    # undirected adjacency (CSR) of all copies, for the reverse search
    deg = np.bincount(np.concatenate([eu, ev]), minlength=n).astype(np.int64)
    start = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(deg, out=start[1:])
    order = np.argsort(np.concatenate([eu, ev]), kind="stable")
    adj = np.concatenate([ev, eu])[order].astype(np.int64)
    ind_p, clist, cstart, ccount, _, anomalies = core.pebble_game(n, k, l, eu[perm], ev[perm], start, adj)
    ecomp = core.edge_components(eu, ev, clist, cstart, ccount)
    nodes = np.repeat(np.arange(n), ccount)
    offset = np.arange(len(nodes)) - np.repeat(np.cumsum(ccount) - ccount, ccount)
    comps = clist[np.repeat(cstart, ccount) + offset]
    return ind_p, nodes, comps, ecomp, anomalies


_RESULTS = {
    "n_nodes",
    "n_edges",
    "independent",
    "redundant",
    "n_independent",
    "n_redundant",
    "n_free",
    "edge_cluster",
    "node_cluster",
    "clusters",
    "cluster_sizes",
    "cluster_bonds",
    "cluster_redundant",
    "overconstrained",
    "n_clusters",
    "largest_cluster",
}
