"""The local edge order of the pebble game (numba): edges played in the order of a breadth-first
numbering of the nodes, so that consecutive edges are neighbours and memory is reached in order
(:class:`rigidity.PebbleGame`'s default, ``order="local"``)."""

import numpy as np
from numba import njit


@njit(cache=True)
def bfs_rank(n, eu, ev):
    """(n,) int: position of each node in a breadth-first walk of the graph (components one
    after another, each from its lowest node); edges sorted by it are played near each other."""
    deg = np.zeros(n + 1, dtype=np.int64)
    for e in range(eu.shape[0]):
        deg[eu[e] + 1] += 1
        deg[ev[e] + 1] += 1
    start = np.cumsum(deg)
    fill = start[:-1].copy()
    adj = np.empty(start[n], dtype=np.int64)
    for e in range(eu.shape[0]):
        adj[fill[eu[e]]] = ev[e]
        fill[eu[e]] += 1
        adj[fill[ev[e]]] = eu[e]
        fill[ev[e]] += 1
    rank, _, _ = bfs_walk(n, start, adj, np.ones(n, dtype=np.bool_))
    return rank


@njit(cache=True)
def bfs_walk(n, start, adj, alive):
    """Breadth-first numbering of the ``alive`` nodes of the graph in CSR form (``adj[start[x]:
    start[x + 1]]`` the neighbours of x), components one after another, each from its lowest node:
    (rank (n,) int, -1 for dead nodes; seq (n,) the nodes in walk order, the first ``ns`` valid; ns)."""
    rank = np.full(n, -1, dtype=np.int64)
    seq = np.empty(n, dtype=np.int64)
    ns = 0
    for x0 in range(n):
        if not alive[x0] or rank[x0] >= 0:
            continue
        rank[x0] = ns
        seq[ns] = x0
        ns += 1
        head = ns - 1
        while head < ns:
            x = seq[head]
            head += 1
            for a in range(start[x], start[x + 1]):
                y = adj[a]
                if alive[y] and rank[y] < 0:
                    rank[y] = ns
                    seq[ns] = y
                    ns += 1
    return rank, seq, ns
