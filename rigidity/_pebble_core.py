"""Numba kernels of the (k, l) component pebble game (Lee & Streinu 2008).

State: ``out[v, s]`` for the ``k`` pebbles of node ``v``: ``-1`` is a free pebble, otherwise the
pebble covers the edge directed ``v -> out[v, s]``. Components (maximal tight subgraphs) are kept
as per-node lists of component ids (one id at most per node when ``l <= k``).
"""

import numpy as np
from numba import njit


@njit(cache=True)
def _n_free(out, v, k):
    c = 0
    for s in range(k):
        if out[v, s] < 0:
            c += 1
    return c


@njit(cache=True)
def _free_slot(out, v, k):
    for s in range(k):
        if out[v, s] < 0:
            return s
    return -1


@njit(cache=True)
def _search(root, out, k, visit, stamp, blocked, bval, parent, queue):
    """Breadth-first search from ``root`` for a free pebble, never entering nodes marked
    ``visit == stamp`` or ``blocked == bval``. On success the path is reversed, ``root`` gains a
    free pebble and -1 is returned; on failure the number of visited nodes (in ``queue``)."""
    visit[root] = stamp
    queue[0] = root
    head = 0
    tail = 1
    while head < tail:
        x = queue[head]
        head += 1
        for s in range(k):
            y = out[x, s]
            if y < 0 or visit[y] == stamp or blocked[y] == bval:
                continue
            visit[y] = stamp
            parent[y] = x
            if _free_slot(out, y, k) >= 0:
                # reverse the path root -> ... -> y
                while y != root:
                    p = parent[y]
                    fs = _free_slot(out, y, k)
                    out[y, fs] = p
                    for t in range(k):
                        if out[p, t] == y:
                            out[p, t] = -1
                            break
                    y = p
                return -1
            queue[tail] = y
            tail += 1
    return tail


@njit(cache=True)
def _common(u, v, clist, cstart, ccount):
    for a in range(ccount[u]):
        cu = clist[cstart[u] + a]
        for b in range(ccount[v]):
            if clist[cstart[v] + b] == cu:
                return cu
    return -1


@njit(cache=True)
def pebble_game(n, k, l, eu, ev, adj_start, adj):
    """Play the component pebble game on the edges ``(eu[i], ev[i])`` in order.

    Returns ``(independent (E,) bool, clist, cstart, ccount, n_comp, n_anomalies)``; the component
    ids of node ``v`` are ``clist[cstart[v]:cstart[v] + ccount[v]]``.
    """
    m = eu.shape[0]
    out = -np.ones((n, k), dtype=np.int64)
    visit = np.zeros(n, dtype=np.int64)
    inv = np.zeros(n, dtype=np.int64)
    bad = np.zeros(n, dtype=np.int64)
    noblock = np.zeros(n, dtype=np.int64)
    parent = np.zeros(n, dtype=np.int64)
    queue = np.zeros(n, dtype=np.int64)
    buf = np.zeros(n, dtype=np.int64)
    cstart = adj_start[:-1].copy()
    ccount = np.zeros(n, dtype=np.int64)
    clist = -np.ones(max(adj.shape[0], 1), dtype=np.int64)
    cnt = np.zeros(m + 1, dtype=np.int64)
    tmp = np.zeros(max(adj.shape[0], 1), dtype=np.int64)
    independent = np.zeros(m, dtype=np.bool_)
    share_min = 1 if l <= k else 2
    acc_deg = np.zeros(n, dtype=np.int64)
    stamp = 0
    rnd = 0
    n_comp = 0
    anomalies = 0
    for e in range(m):
        u = eu[e]
        v = ev[e]
        if _common(u, v, clist, cstart, ccount) >= 0:
            continue
        need = l + 1
        while _n_free(out, u, k) < k and _n_free(out, u, k) + _n_free(out, v, k) < need:
            stamp += 1
            visit[v] = stamp
            if _search(u, out, k, visit, stamp, noblock, 1, parent, queue) >= 0:
                break
        while _n_free(out, v, k) < k and _n_free(out, u, k) + _n_free(out, v, k) < need:
            stamp += 1
            visit[u] = stamp
            if _search(v, out, k, visit, stamp, noblock, 1, parent, queue) >= 0:
                break
        if _n_free(out, u, k) + _n_free(out, v, k) < need:
            anomalies += 1  # redundant although not inside a known component
            continue
        independent[e] = True
        s = _free_slot(out, u, k)
        if s >= 0:
            out[u, s] = v
        else:
            out[v, _free_slot(out, v, k)] = u
        acc_deg[u] += 1
        acc_deg[v] += 1
        if _n_free(out, u, k) + _n_free(out, v, k) != l:
            continue
        # for l <= k every node of a tight subgraph has >= k of its edges inside it
        if l <= k and (acc_deg[u] < k or acc_deg[v] < k):
            continue
        # --- component detection: Reach(u, v) must hold no other free pebble
        rnd += 1
        inv[u] = rnd
        inv[v] = rnd
        buf[0] = u
        buf[1] = v
        nb = 2
        head = 0
        found_free = False
        while head < nb and not found_free:
            x = buf[head]
            head += 1
            for s in range(k):
                y = out[x, s]
                if y < 0 or inv[y] == rnd:
                    continue
                if _free_slot(out, y, k) >= 0:
                    found_free = True
                    break
                inv[y] = rnd
                buf[nb] = y
                nb += 1
        if found_free:
            continue
        # --- grow by reverse search: w joins iff no free pebble is reachable from w
        head = 0
        while head < nb:
            x = buf[head]
            head += 1
            for a in range(adj_start[x], adj_start[x + 1]):
                w = adj[a]
                if inv[w] == rnd or bad[w] == rnd:
                    continue
                points = False
                for s in range(k):
                    if out[w, s] == x:
                        points = True
                        break
                if not points:
                    continue
                if _free_slot(out, w, k) >= 0:
                    bad[w] = rnd
                    continue
                stamp += 1
                q = _search(w, out, k, visit, stamp, inv, rnd, parent, queue)
                if q < 0:
                    bad[w] = rnd
                else:
                    for t in range(q):
                        z = queue[t]
                        inv[z] = rnd
                        buf[nb] = z
                        nb += 1
        # --- relabel: old components sharing >= share_min nodes are absorbed
        cid = n_comp
        n_comp += 1
        for t in range(nb):
            x = buf[t]
            for a in range(ccount[x]):
                cnt[clist[cstart[x] + a]] += 1
        for t in range(nb):
            x = buf[t]
            c0 = cstart[x]
            nk = 0
            for a in range(ccount[x]):
                c = clist[c0 + a]
                if cnt[c] < share_min:
                    tmp[nk] = c
                    nk += 1
            for a in range(nk):
                clist[c0 + a] = tmp[a]
            clist[c0 + nk] = cid
            ccount[x] = nk + 1
        for t in range(nb):
            x = buf[t]
            for a in range(ccount[x]):
                cnt[clist[cstart[x] + a]] = 0
    return independent, clist, cstart, ccount, n_comp, anomalies


@njit(cache=True)
def edge_components(eu, ev, clist, cstart, ccount):
    """Component id of each edge (the one component holding both ends), -1 if none."""
    m = eu.shape[0]
    res = -np.ones(m, dtype=np.int64)
    for e in range(m):
        res[e] = _common(eu[e], ev[e], clist, cstart, ccount)
    return res
