"""Wrapping (percolation) test of rigid clusters in a periodic, possibly tilted cell."""

import numpy as np
from numba import njit

from ._checks import Computed, NotComputedError, RigidityError, array
from ._checks import box as _box
from ._checks import edges as _edges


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
        clusters = [np.asarray(c, dtype=np.int64) for c in clusters]
        nc = len(clusters)
        sizes = np.array([len(c) for c in clusters], dtype=np.int64)
        cnode = np.concatenate(clusters) if nc else np.zeros(0, np.int64)
        ccl = np.repeat(np.arange(nc), sizes)
        # (node, cluster) pairs are the nodes of the walk: a hinge is walked once per cluster
        key = cnode * max(nc, 1) + ccl
        if edge_cluster is None:
            if len(np.unique(cnode)) == len(cnode):
                lab = np.full(n, -1, dtype=np.int64)
                lab[cnode] = ccl
                ec = np.where(lab[e[:, 0]] == lab[e[:, 1]], lab[e[:, 0]], -1)
            else:  # hinges: an edge with both ends in a cluster (two clusters share <= 1 node)
                ec = np.full(len(e), -1, dtype=np.int64)
                for c, nodes in enumerate(clusters):
                    inside = np.zeros(n, bool)
                    inside[nodes] = True
                    ec[inside[e[:, 0]] & inside[e[:, 1]]] = c
        else:
            ec = array("edge_cluster", edge_cluster, (len(e),), np.int64)
            if ec.size and ec.max() >= nc:
                raise RigidityError(f"edge_cluster holds {ec.max()} for {nc} clusters")
            inside = np.zeros(len(e), bool)
            ok = ec >= 0
            ks = np.sort(key)
            for end in (0, 1):  # both ends must be in the edge's cluster
                kk = e[ok, end] * max(nc, 1) + ec[ok]
                pos = np.minimum(np.searchsorted(ks, kk), max(len(ks) - 1, 0))
                ok[ok] = ks[pos] == kk if len(ks) else False
            inside[ok] = True
            ec = np.where(inside, ec, -1)
        sel = np.flatnonzero(ec >= 0)
        if b is None or len(sel) == 0:
            w = np.zeros((0, 2), np.int64)
            wc = np.zeros(0, np.int64)
        else:
            ids, inv_ = np.unique(
                np.concatenate([e[sel, 0] * max(nc, 1) + ec[sel], e[sel, 1] * max(nc, 1) + ec[sel]]),
                return_inverse=True,
            )
            va, vb = inv_[: len(sel)], inv_[len(sel) :]
            keep = np.isin(key, ids)
            roots = np.searchsorted(ids, key[keep])  # cluster by cluster, in node order
            pos = _unwrap(len(ids), va, vb, br[sel], roots)
            d = pos[va] + br[sel] - pos[vb]
            w = np.rint(d @ np.linalg.inv(b).T).astype(np.int64)
            nz = np.any(w != 0, axis=1)
            w, wc = w[nz], ec[sel][nz]
            w = np.where((w[:, :1] < 0) | ((w[:, :1] == 0) & (w[:, 1:] < 0)), -w, w)
            if len(w):
                u = np.unique(np.stack([wc, w[:, 0], w[:, 1]], 1), axis=0)
                wc, w = u[:, 0], u[:, 1:]
        cut = np.searchsorted(wc, np.arange(1, nc)) if nc else []
        self.windings = [x.reshape(-1, 2) for x in np.split(w, cut)] if nc else []
        # rank: 0 without windings, 1 if all are parallel to the cluster's first, else 2
        first = np.searchsorted(wc, np.arange(nc))
        has = np.bincount(wc, minlength=nc) > 0
        f = w[np.minimum(first, max(len(w) - 1, 0))[wc]] if len(w) else w
        cross = (w[:, 0] * f[:, 1] - w[:, 1] * f[:, 0]) != 0 if len(w) else np.zeros(0, bool)
        two = np.bincount(wc[cross], minlength=nc) > 0
        self.wrap_rank = np.where(two, 2, np.where(has, 1, 0)).astype(np.int64)
        self.wraps = self.wrap_rank > 0
        covered = np.zeros(n, bool)
        covered[cnode[self.wraps[ccl]]] = True
        self.p_inf = covered.sum() / n if n else np.nan
        self._done = True
        return self

    @staticmethod
    def _windings_reference(e, br, nodes, n, inv):
        """Distinct windings of one cluster by a Python walk (the former implementation, kept
        for the tests)."""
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


@njit(cache=True)
def _unwrap(nv, a, b, vec, roots):
    """Unwrapped positions (nv, 2) of walk nodes joined by edges a -> b with vectors vec (E, 2):
    depth first from each root in turn, neighbours in edge order (ends a first)."""
    m = a.shape[0]
    deg = np.zeros(nv + 1, dtype=np.int64)
    for i in range(m):
        deg[a[i] + 1] += 1
        deg[b[i] + 1] += 1
    start = np.cumsum(deg)
    fill = start[:-1].copy()
    other = np.empty(2 * m, dtype=np.int64)
    dx = np.empty((2 * m, 2))
    for i in range(m):
        other[fill[a[i]]] = b[i]
        dx[fill[a[i]]] = vec[i]
        fill[a[i]] += 1
    for i in range(m):
        other[fill[b[i]]] = a[i]
        dx[fill[b[i]]] = -vec[i]
        fill[b[i]] += 1
    pos = np.zeros((nv, 2))
    seen = np.zeros(nv, dtype=np.bool_)
    stack = np.empty(nv, dtype=np.int64)
    for r in roots:
        if seen[r]:
            continue
        seen[r] = True
        top = 1
        stack[0] = r
        while top:
            top -= 1
            i = stack[top]
            for q in range(start[i], start[i + 1]):
                j = other[q]
                if not seen[j]:
                    seen[j] = True
                    pos[j] = pos[i] + dx[q]
                    stack[top] = j
                    top += 1
    return pos
