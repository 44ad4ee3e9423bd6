"""Numba kernel of the (k, l) component pebble game with components contracted, for l <= k.

For ``l <= k`` a rigid component C (a maximal (k, l)-tight set) can be replaced by a single
"body" holding ``l`` pebbles: adding edges outside C keeps the graph sparse iff it does in the
contracted graph (a set S cutting C has span(S) <= span(S u C) + span(S n C) - span(C)
<= k|S| - l, using span(S n C) <= k|S n C| - l, true for l <= k). Components are kept as
union-find sets; a new component is found on the contracted graph (Lee & Streinu's detection:
Reach(u, v) holds no other free pebble, then reverse searches grow it) and its members are
merged in time proportional to the number of bodies merged, never their nodes. A fresh body has
l free pebbles and no out-edges (everything reachable from its members lies inside it).

State, on union-find roots ``r`` (a single node or a body): ``cap[r]`` pebbles (k, or l for a
body), ``out[r, s]`` for ``s < cap[r]``: -1 a free pebble, else a node id (resolved with ``find``)
that the edge covered by pebble s points to. In-lists: slot ``q = r k + s`` sits in a circular
doubly linked list of the root ``t`` it points to; merging splices. Each root has two: an active
list (sentinel ``n k + t``) of slots whose owner has no free pebble, and a passive list (sentinel
``n k + n + t``) of the others. A reverse search can only grow a component through an owner with
no free pebble, so it scans active lists only; a probe that fails to join leaves its owner with a
free pebble, hence passive. Every scanned entry therefore pays for a change of state, and the
boundary of a large component is not re-scanned at each detection.
"""

import numpy as np
from numba import njit

from ._edge_order import bfs_walk


@njit(cache=True)
def _find(parent, x):
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@njit(cache=True)
def _link(nxt, prv, q, head):
    """Insert slot q into the list of sentinel ``head``."""
    last = prv[head]
    nxt[last] = q
    prv[q] = last
    nxt[q] = head
    prv[head] = q


@njit(cache=True)
def _unlink(nxt, prv, q):
    nxt[prv[q]] = nxt[q]
    prv[nxt[q]] = prv[q]
    nxt[q] = q
    prv[q] = q


@njit(cache=True)
def _n_free(out, cap, x):
    c = 0
    for s in range(cap[x]):
        if out[x, s] < 0:
            c += 1
    return c


@njit(cache=True)
def _free_slot(out, cap, x):
    for s in range(cap[x]):
        if out[x, s] < 0:
            return s
    return -1


@njit(cache=True)
def _cover(out, active, nxt, prv, k, n, x, s, y):
    """Pebble s of root x covers an edge towards root y (in y's list for x's current state)."""
    out[x, s] = y
    _link(nxt, prv, x * k + s, n * k + y if active[x] else n * k + n + y)


@njit(cache=True)
def _restate(out, cap, uf, active, nxt, prv, k, n, x):
    """Move x's slots to the active (no free pebble) or passive lists after a change."""
    now = _free_slot(out, cap, x) < 0
    if now == active[x]:
        return
    active[x] = now
    for s in range(cap[x]):
        t = out[x, s]
        if t >= 0:
            y = _find(uf, t)
            out[x, s] = y
            _unlink(nxt, prv, x * k + s)
            _link(nxt, prv, x * k + s, n * k + y if now else n * k + n + y)


@njit(cache=True)
def _search(root, out, cap, uf, active, k, n, nxt, prv, visit, stamp, blocked, bval, par, pslot, queue):
    """Breadth-first search over roots from ``root`` for a free pebble, never entering roots
    marked ``visit == stamp`` or ``blocked == bval``. On success the path is reversed (``root``
    gains a free pebble) and -1 is returned; on failure the number of roots visited (in
    ``queue``)."""
    visit[root] = stamp
    queue[0] = root
    head = 0
    tail = 1
    while head < tail:
        x = queue[head]
        head += 1
        for s in range(cap[x]):
            t = out[x, s]
            if t < 0:
                continue
            y = _find(uf, t)
            out[x, s] = y
            if visit[y] == stamp or blocked[y] == bval:
                continue
            visit[y] = stamp
            par[y] = x
            pslot[y] = s
            if _free_slot(out, cap, y) >= 0:
                end = y
                while y != root:
                    p = par[y]
                    t = pslot[y]
                    _unlink(nxt, prv, p * k + t)
                    out[p, t] = -1
                    _cover(out, active, nxt, prv, k, n, y, _free_slot(out, cap, y), p)
                    y = p
                _restate(out, cap, uf, active, nxt, prv, k, n, end)
                _restate(out, cap, uf, active, nxt, prv, k, n, root)
                return -1
            queue[tail] = y
            tail += 1
    return tail


@njit(cache=True)
def _merge(buf, nb, out, cap, uf, size, body, active, nxt, prv, k, n, l):
    """Merge the roots ``buf[:nb]`` (a tight set) into one body with l free pebbles and no
    out-edges (the largest becomes the root)."""
    r = buf[0]
    for t in range(nb):
        if size[buf[t]] > size[r]:
            r = buf[t]
    for t in range(nb):
        x = buf[t]
        for s in range(cap[x]):
            if out[x, s] >= 0:
                _unlink(nxt, prv, x * k + s)
                out[x, s] = -1
    for t in range(nb):
        x = buf[t]
        if x == r:
            continue
        for h in range(2):  # splice x's active and passive lists into r's
            a = n * k + h * n + x
            b = n * k + h * n + r
            if nxt[a] != a:
                first = nxt[a]
                last = prv[a]
                nxt[prv[b]] = first
                prv[first] = prv[b]
                nxt[last] = b
                prv[b] = last
                nxt[a] = a
                prv[a] = a
        uf[x] = r
        size[r] += size[x]
        body[x] = False
    body[r] = True
    cap[r] = l
    active[r] = l == 0


@njit(cache=True)
def _gather(u, v, need, out, cap, uf, active, k, n, nxt, prv, visit, stamp, noblock, par, pslot, queue):
    """Bring up to ``need`` free pebbles onto roots u and v; returns (gathered, stamp)."""
    while _n_free(out, cap, u) < cap[u] and _n_free(out, cap, u) + _n_free(out, cap, v) < need:
        stamp += 1
        visit[v] = stamp
        if _search(u, out, cap, uf, active, k, n, nxt, prv, visit, stamp, noblock, 1, par, pslot, queue) >= 0:
            break
    while _n_free(out, cap, v) < cap[v] and _n_free(out, cap, u) + _n_free(out, cap, v) < need:
        stamp += 1
        visit[u] = stamp
        if _search(v, out, cap, uf, active, k, n, nxt, prv, visit, stamp, noblock, 1, par, pslot, queue) >= 0:
            break
    return _n_free(out, cap, u) + _n_free(out, cap, v), stamp


@njit(cache=True)
def _reach(u, v, rnd, out, cap, uf, inv, buf):
    """Roots reachable from u and v into ``buf`` (marked ``inv == rnd``); returns (count, whether
    one of them other than u, v holds a free pebble)."""
    inv[u] = rnd
    inv[v] = rnd
    buf[0] = u
    buf[1] = v
    nb = 2
    head = 0
    while head < nb:
        x = buf[head]
        head += 1
        for s in range(cap[x]):
            t = out[x, s]
            if t < 0:
                continue
            y = _find(uf, t)
            out[x, s] = y
            if inv[y] == rnd:
                continue
            if _free_slot(out, cap, y) >= 0:
                return nb, True
            inv[y] = rnd
            buf[nb] = y
            nb += 1
    return nb, False


@njit(cache=True)
def _grow(nb, rnd, out, cap, uf, active, k, n, nxt, prv, visit, stamp, inv, bad, par, pslot, queue, buf, snap):
    """Lee & Streinu's reverse growth of the closed set ``buf[:nb]``: a root w pointing into it
    joins iff no free pebble is reachable from w outside it. Active in-lists only (an owner with
    a free pebble cannot join); each list is copied first, as a probe moves its owner to the
    passive lists. Returns (count, stamp)."""
    head = 0
    while head < nb:
        x = buf[head]
        head += 1
        ns = 0
        q = nxt[n * k + x]
        while q != n * k + x:
            snap[ns] = q
            ns += 1
            q = nxt[q]
        for a in range(ns):
            w = snap[a] // k
            if inv[w] == rnd or bad[w] == rnd:
                continue
            if _free_slot(out, cap, w) >= 0:
                bad[w] = rnd
                continue
            stamp += 1
            nq = _search(w, out, cap, uf, active, k, n, nxt, prv, visit, stamp, inv, rnd, par, pslot, queue)
            if nq < 0:
                bad[w] = rnd
            else:
                for t in range(nq):
                    z = queue[t]
                    inv[z] = rnd
                    buf[nb] = z
                    nb += 1
    return nb, stamp


@njit(cache=True)
def _core(n, eu, ev, independent, uf, cap):
    """Roots left after pruning, again and again, every root with fewer independent edges to
    other live roots than its pebbles (a root of a tight set T of two roots or more has at least
    cap edges inside T: span(T) - span(T minus it) >= cap, so pruned roots are in no component).
    Returns (alive (n,) bool, order (n,) position in ``seq`` or -1, seq: live roots breadth
    first, start (n + 1,), adj: CSR adjacency of the roots by independent edges)."""
    deg = np.zeros(n + 1, dtype=np.int64)
    for e in range(eu.shape[0]):
        if independent[e]:
            u = _find(uf, eu[e])
            v = _find(uf, ev[e])
            if u != v:
                deg[u + 1] += 1
                deg[v + 1] += 1
    start = np.cumsum(deg)
    fill = start[:-1].copy()
    adj = np.empty(start[n], dtype=np.int64)
    for e in range(eu.shape[0]):
        if independent[e]:
            u = _find(uf, eu[e])
            v = _find(uf, ev[e])
            if u != v:
                adj[fill[u]] = v
                fill[u] += 1
                adj[fill[v]] = u
                fill[v] += 1
    d = start[1:] - start[:-1]
    alive = np.zeros(n, dtype=np.bool_)
    queue = np.empty(n, dtype=np.int64)
    nq = 0
    for x in range(n):
        if uf[x] == x:
            alive[x] = True
            if d[x] < cap[x]:
                alive[x] = False
                queue[nq] = x
                nq += 1
    head = 0
    while head < nq:
        x = queue[head]
        head += 1
        for a in range(start[x], start[x + 1]):
            y = adj[a]
            if alive[y]:
                d[y] -= 1
                if d[y] < cap[y]:
                    alive[y] = False
                    queue[nq] = y
                    nq += 1
    # breadth-first order of the live roots: pass 2 then meets edges near each other, and a
    # gather mostly finds the pebbles that the previous one brought close
    order, seq, ns = bfs_walk(n, start, adj, alive)
    return alive, order, seq[:ns], start, adj


@njit(cache=True)
def pebble_game(n, k, l, eu, ev):
    """The contracted game (l <= k) on the edges ``(eu[i], ev[i])`` in order, then the rigid
    components.

    Pass 1 plays every edge; the cheap half of Lee & Streinu's detection merges Reach(u, v)
    into a body whenever it holds no free pebble besides the l on u and v (after an accepted
    edge, or when no pebble can be gathered: the edge is redundant). Bodies are then tight,
    maybe not maximal. A component of two roots or more holds a body: the last of its edges
    played made it tight, with l pebbles on its ends and nothing else free in Reach, so that
    Reach was merged then. Pass 2, on the final pebbles, therefore visits only the independent
    edges from a body of pass 1 to another root that survive the pruning of ``_core``: if l + 1 pebbles can be gathered on (u, v) no tight set holds both;
    otherwise Reach(u, v) grown by reverse searches is the maximal one, and is merged. Each
    component is grown once, so each in-list is scanned once per component it borders.
    Returns ``(independent (E,) bool, root (n,) int: the union-find root of each node,
    body (n,) bool: root r is a rigid component, n_anomalies)``.
    """
    m = eu.shape[0]
    out = -np.ones((n, k), dtype=np.int64)
    cap = np.full(n, k, dtype=np.int64)
    uf = np.arange(n)
    size = np.ones(n, dtype=np.int64)
    body = np.zeros(n, dtype=np.bool_)
    active = cap == 0
    nxt = np.arange(n * k + 2 * n)
    prv = np.arange(n * k + 2 * n)
    snap = np.zeros(n * k, dtype=np.int64)
    visit = np.zeros(n, dtype=np.int64)
    inv = np.zeros(n, dtype=np.int64)
    bad = np.zeros(n, dtype=np.int64)
    noblock = np.zeros(n, dtype=np.int64)
    par = np.zeros(n, dtype=np.int64)
    pslot = np.zeros(n, dtype=np.int64)
    queue = np.zeros(n, dtype=np.int64)
    buf = np.zeros(n, dtype=np.int64)
    acc_deg = np.zeros(n, dtype=np.int64)
    independent = np.zeros(m, dtype=np.bool_)
    need = l + 1
    stamp = 0
    rnd = 0
    anomalies = 0
    for e in range(m):
        u = _find(uf, eu[e])
        v = _find(uf, ev[e])
        if u == v:
            continue  # both ends in one body: redundant
        got, stamp = _gather(u, v, need, out, cap, uf, active, k, n, nxt, prv, visit, stamp, noblock, par, pslot, queue)
        if got < need:  # redundant: Reach(u, v) holds only the l pebbles on u and v
            rnd += 1
            nb, found = _reach(u, v, rnd, out, cap, uf, inv, buf)
            if found:
                anomalies += 1
                continue
            _merge(buf, nb, out, cap, uf, size, body, active, nxt, prv, k, n, l)
            continue
        independent[e] = True
        s = _free_slot(out, cap, u)
        if s >= 0:
            _cover(out, active, nxt, prv, k, n, u, s, v)
            _restate(out, cap, uf, active, nxt, prv, k, n, u)
        else:
            _cover(out, active, nxt, prv, k, n, v, _free_slot(out, cap, v), u)
            _restate(out, cap, uf, active, nxt, prv, k, n, v)
        acc_deg[eu[e]] += 1
        acc_deg[ev[e]] += 1
        if _n_free(out, cap, u) + _n_free(out, cap, v) != l:
            continue
        # a single node of a tight set has >= k of its edges inside it (l <= k)
        if (not body[u] and acc_deg[u] < k) or (not body[v] and acc_deg[v] < k):
            continue
        rnd += 1
        nb, found = _reach(u, v, rnd, out, cap, uf, inv, buf)
        if not found:
            _merge(buf, nb, out, cap, uf, size, body, active, nxt, prv, k, n, l)
    alive, order, seq, start, adj = _core(n, eu, ev, independent, uf, cap)
    seed = body.copy()
    for i in range(seq.shape[0]):
        x = seq[i]
        if not seed[x]:
            continue
        for a in range(start[x], start[x + 1]):
            y = adj[a]
            if not alive[y] or (seed[y] and order[y] < i):
                continue
            u = _find(uf, x)
            v = _find(uf, y)
            if u == v:
                continue
            got, stamp = _gather(
                u, v, need, out, cap, uf, active, k, n, nxt, prv, visit, stamp, noblock, par, pslot, queue
            )
            if got >= need:
                continue
            rnd += 1
            nb, found = _reach(u, v, rnd, out, cap, uf, inv, buf)
            if found:
                anomalies += 1
                continue
            nb, stamp = _grow(
                nb, rnd, out, cap, uf, active, k, n, nxt, prv, visit, stamp, inv, bad, par, pslot, queue, buf, snap
            )
            _merge(buf, nb, out, cap, uf, size, body, active, nxt, prv, k, n, l)
    root = np.empty(n, dtype=np.int64)
    for i in range(n):
        root[i] = _find(uf, i)
    return independent, root, body, anomalies
