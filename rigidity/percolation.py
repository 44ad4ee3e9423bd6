"""Wrapping (percolation) test of rigid clusters in a periodic, possibly tilted cell."""
import numpy as np

from ._checks import Computed, NotComputedError, array, box as _box, edges as _edges


class Percolation(Computed):
    """Which clusters wrap around the periodic cell: ``Percolation().compute(...)``.

    ``compute(edges (E, 2), branch (E, 2), box (2, 2), clusters, n_particles)``: ``branch`` are
    the minimum-image vectors i -> j of each edge (with the cell tilt, so Lees-Edwards aware);
    ``clusters`` a list of node arrays (as ``PebbleGame.clusters``). Each cluster is walked from a
    root, giving nodes unwrapped positions; an edge inside the cluster whose unwrapped ends
    disagree closes a loop around the cell with winding ``B^-1 (x_i + b_ij - x_j)`` (integers).
    Edges with both ends in a cluster are used (for hinge-sharing clusters, pass ``edge_cluster``
    to use only that cluster's edges).

    Results: windings list of (w, 2) int arrays (distinct independent windings per cluster),
    wrap_rank (C,) int 0, 1 or 2, wraps (C,) bool, p_inf = fraction of particles in wrapping
    clusters.
    """

    def compute(self, edges, branch, box, clusters, n_particles, edge_cluster=None):
        n = int(n_particles)
        e = _edges(edges, n)
        br = array("branch", branch, (len(e), 2))
        b = _box(box)
        winds, ranks = [], []
        inv = None if b is None else np.linalg.inv(b)
        for c, nodes in enumerate(clusters):
            nodes = np.asarray(nodes, dtype=np.int64)
            inside = np.zeros(n, bool)
            inside[nodes] = True
            sel = inside[e[:, 0]] & inside[e[:, 1]]
            if edge_cluster is not None:
                sel &= np.asarray(edge_cluster) == c
            w = self._windings(e[sel], br[sel], nodes, n, inv)
            winds.append(w)
            ranks.append(int(np.linalg.matrix_rank(w)) if len(w) else 0)
        self.windings = winds
        self.wrap_rank = np.array(ranks, dtype=np.int64)
        self.wraps = self.wrap_rank > 0
        covered = np.zeros(n, bool)
        for nodes, w in zip(clusters, self.wraps):
            if w:
                covered[np.asarray(nodes, dtype=np.int64)] = True
        self.p_inf = covered.sum() / n if n else np.nan
        self._done = True
        return self

    @staticmethod
    def _windings(e, br, nodes, n, inv):
        if inv is None or len(e) == 0:
            return np.zeros((0, 2), dtype=np.int64)
        # adjacency of the cluster's edges; breadth-first unwrapping from a root
        ends = np.concatenate([e[:, 0], e[:, 1]])
        other = np.concatenate([e[:, 1], e[:, 0]])
        vec = np.concatenate([br, -br])
        o = np.argsort(ends, kind="stable")
        ends, other, vec = ends[o], other[o], vec[o]
        start = np.searchsorted(ends, np.arange(n + 1))
        pos = np.full((n, 2), np.nan)
        for root in nodes:
            if not np.isnan(pos[root, 0]):
                continue
            pos[root] = 0.0
            queue = [int(root)]
            while queue:
                i = queue.pop()
                for a in range(start[i], start[i + 1]):
                    j = other[a]
                    if np.isnan(pos[j, 0]):
                        pos[j] = pos[i] + vec[a]
                        queue.append(int(j))
        d = pos[e[:, 0]] + br - pos[e[:, 1]]
        w = np.rint(d @ inv.T).astype(np.int64)
        w = w[np.any(w != 0, axis=1)]
        w = np.where((w[:, :1] < 0) | ((w[:, :1] == 0) & (w[:, 1:] < 0)), -w, w)
        return np.unique(w, axis=0) if len(w) else w.reshape(0, 2)

    def __getattr__(self, name):
        if name in ("windings", "wrap_rank", "wraps", "p_inf"):
            raise NotComputedError(f"Percolation: call compute first (before reading {name})")
        raise AttributeError(name)
