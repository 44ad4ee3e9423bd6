"""RigidLibrary's cluster count: a behavioural re-implementation of its site walk.

Silke Henkes' RigidLibrary (``Pebbles.rigid_cluster``) reports one cluster entry per walk that
finds a rigid set, including walks that end on a set it has labelled before (it prints "Found a
(part) duplicate cluster", merges the bond labels, and still appends the entry). The walk can
stop early and label only part of a component; a later walk from an unlabelled bond of the same
component then finds it whole and becomes such a duplicate entry. The entries therefore depend
on the order in which the bonds are played and on the pebble arrangement, so this module plays
the game the way RigidLibrary does (bonds in list order, depth-first pebble searches over the
pebble slots in slot order) rather than reusing ``PebbleGame``. The rule is described below in
our own words; no RigidLibrary code is reproduced. Pure Python, meant for comparisons with
published RigidLibrary numbers on networks of a few thousand bonds.

The rule, for a (k, l) game:

1. Bond list: every row once, in the given order, then the second copies of rows with
   multiplicity 2 (then third copies, ...), in row order (RigidLibrary appends the doubled
   non-sliding contacts at the end).
2. Pebble game: each node holds k pebble slots (free, or pointing along the bond it covers). A
   pebble search from a node is a depth-first search along the covering pointers, slots in
   order, succeeding at the first node with a free slot; the pointers along the successful path
   are reversed. Adding bond (a, b) searches from a, then, if that fails and b was not reached,
   from b; the freed pebble covers the bond. A bond is independent when l + 1 such additions
   succeed on a scratch copy; it is then added once to the real arrangement.
3. Cluster walk, for each independent bond (a, b) in list order that has no cluster label yet
   (if another copy of the same pair is already labelled, the bond takes that label and makes
   no entry): on a scratch copy pin l pebbles by adding l copies of (a, b). "Checking" a node v
   runs, for each unmarked neighbour u of v (bonds of v in list order), a search from u in which
   a marked floppy node counts as a free pebble and a marked rigid node as a dead end; the nodes
   on the search's final path, except its last node (unless the path is u alone), are marked
   floppy if a pebble was found, rigid if not. Check a, then b. Only if both checks turned up a
   rigid neighbour are a and b set rigid and the checks repeated over all rigid nodes until a
   round adds nothing; otherwise the walk stops after these two checks.
4. If the walk marked any node rigid, bonds between two marked rigid nodes get the walk's new
   label; if one of them already carries another label, all of them get that older label
   instead (the duplicate). Either way the walk adds one entry (its rigid-node count); RigidLibrary
   counts entries.
"""

import numpy as np

from ._checks import Computed, NotComputedError, RigidityError
from .pebble import edge_input


class RigidLibraryWalk(Computed):
    """RigidLibrary's pebble game and cluster-entry count (see the module docstring).

    ``RigidLibraryWalk(k=2, l=3).compute(edges, n_nodes, multiplicity=None)``.

    Results (after ``compute``):
      n_edges (bond copies), n_independent, n_redundant, n_free.
      n_entries: cluster entries RigidLibrary reports (its cluster count).
      entry_sizes: (n_entries,) rigid nodes found by each walk, in walk order.
      entry_labels: (n_entries,) the label each entry ends under.
      entry_start: (n_entries,) the bond copy each walk started from.
      duplicates: (n_dup,) entry indices whose walk ended on an already labelled set.
      n_distinct: distinct labels (entries minus duplicates merged away).
      clusters: node arrays of the final labels (the nodes of the bonds carrying each label),
        largest first; largest_entry: max(entry_sizes) (0 when none).
    """

    def __init__(self, k=2, l=3):
        k, l = int(k), int(l)
        if k < 1 or not 0 <= l < 2 * k:
            raise RigidityError(f"(k, l) = ({k}, {l}): need k >= 1 and 0 <= l < 2k")
        self.k, self.l = k, l

    # --- pebble arrangement: P[v, s] = -1 (free) or the node the pebble's bond leads to ---
    def _search(self, P, root, seen, path, marked=None, rigid=None):
        """Depth-first pebble search from root (recursive order, explicit stack)."""

        def enter(v):
            seen[v] = True
            path[v] = -1
            if (P[v] == -1).any():
                return True
            if marked is not None and marked[v]:
                return not rigid[v]
            return None

        r = enter(root)
        if r is not None:
            return r
        stack = [[root, 0]]
        k = self.k
        while stack:
            top = stack[-1]
            v, s = top
            while s < k and seen[P[v, s]]:
                s += 1
            if s == k:
                stack.pop()
                continue
            w = int(P[v, s])
            top[1] = s + 1
            path[v] = w
            r = enter(w)
            if r is True:
                return True
            if r is None:
                stack.append([w, 0])
        return False

    @staticmethod
    def _reverse(P, a, b, path):
        while path[a] != -1:
            nxt = path[a]
            P[a, np.flatnonzero(P[a] == nxt)[0]] = b
            b, a = a, nxt
        P[a, np.flatnonzero(P[a] == -1)[0]] = b

    def _add(self, P, a, b):
        seen = np.zeros(self._n, bool)
        path = -np.ones(self._n, np.int64)
        if self._search(P, a, seen, path):
            self._reverse(P, a, b, path)
            return True
        if not seen[b] and self._search(P, b, seen, path):
            self._reverse(P, b, a, path)
            return True
        return False

    # --- the cluster walk ---
    def _check(self, v, Q, marked, rigid):
        hit = False
        for c in self._adj[v]:
            u = self._other(c, v)
            if marked[u]:
                continue
            seen = np.zeros(self._n, bool)
            path = -np.ones(self._n, np.int64)
            found = self._search(Q, u, seen, path, marked, rigid)
            if path[u] == -1:
                marked[u], rigid[u] = True, not found
            while path[u] != -1:
                marked[u], rigid[u] = True, not found
                u = path[u]
            hit |= not found
        return hit

    def _other(self, c, v):
        return self._J[c] if self._I[c] == v else self._I[c]

    def _label(self, marked, rigid, lab, tentative):
        for v in np.flatnonzero(marked):
            if not rigid[v]:
                continue
            for c in self._adj[v]:
                u = self._other(c, v)
                if marked[u] and rigid[u]:
                    if tentative and self._cl[c] > -1 and self._cl[c] != lab:
                        return int(self._cl[c])
                    self._cl[c] = lab
        return lab

    def compute(self, edges, n_nodes, multiplicity=None):
        n, e, mult = edge_input(edges, n_nodes, multiplicity)
        rows = np.concatenate([np.flatnonzero(mult > r) for r in range(int(mult.max(initial=1)))])
        self._n = n
        self._I = e[rows, 0].tolist()
        self._J = e[rows, 1].tolist()
        m = len(rows)
        self._adj = [[] for _ in range(n)]
        for c in range(m):
            self._adj[self._I[c]].append(c)
            self._adj[self._J[c]].append(c)
        k, l = self.k, self.l

        P = -np.ones((n, k), np.int64)
        ind = np.zeros(m, bool)
        for c in range(m):
            a, b = self._I[c], self._J[c]
            Q = P.copy()
            ok = False
            for _ in range(l + 1):
                ok = self._add(Q, a, b)
            if ok:
                self._add(P, a, b)
                ind[c] = True

        self._cl = -np.ones(m, np.int64)
        lab = -1
        sizes, labels, start, dups = [], [], [], []
        for c in range(m):
            if self._cl[c] != -1 or not ind[c]:
                continue
            a, b = self._I[c], self._J[c]
            at_b = set(self._adj[b])
            twins = [x for x in self._adj[a] if x in at_b]
            if len(twins) > 1:
                other = twins[1] if twins[0] == c else twins[0]
                if self._cl[other] != -1:
                    self._cl[c] = self._cl[other]
                    continue
            lab += 1
            marked = np.zeros(n, bool)
            rigid = np.zeros(n, bool)
            Q = P.copy()
            for _ in range(l):
                if not self._add(Q, a, b):
                    raise RuntimeError(f"walk: cannot pin {l} pebbles on bond {c} (bug)")
            r0 = self._check(a, Q, marked, rigid)
            r1 = self._check(b, Q, marked, rigid)
            grow = r0 and r1
            if grow:
                rigid[a] = rigid[b] = True
            while grow:
                grow = False
                for v in np.flatnonzero(rigid):
                    grow |= self._check(v, Q, marked, rigid)
            size = int(rigid.sum())
            if size == 0:
                lab -= 1
                continue
            got = self._label(marked, rigid, lab, True)
            if got != lab:
                self._label(marked, rigid, got, False)
                dups.append(len(sizes))
            sizes.append(size)
            labels.append(got)
            start.append(c)

        self.n_edges = m
        self.n_independent = int(ind.sum())
        self.n_redundant = m - self.n_independent
        self.n_free = int((P == -1).sum())
        self.n_entries = len(sizes)
        self.entry_sizes = np.array(sizes, np.int64)
        self.entry_labels = np.array(labels, np.int64)
        self.entry_start = np.array(start, np.int64)
        self.duplicates = np.array(dups, np.int64)
        self.largest_entry = int(max(sizes, default=0))
        groups = {}
        for c in np.flatnonzero(self._cl >= 0):
            groups.setdefault(int(self._cl[c]), set()).update((self._I[c], self._J[c]))
        cl = [np.array(sorted(s), np.int64) for s in groups.values()]
        self.clusters = sorted(cl, key=lambda x: (-len(x), x.tolist()))
        self.n_distinct = len(self.clusters)
        self._done = True
        return self

    def __getattr__(self, name):
        if not name.startswith("_") and name in _RESULTS:
            raise NotComputedError(f"RigidLibraryWalk: call compute first (before reading {name})")
        raise AttributeError(name)


_RESULTS = {
    "n_edges",
    "n_independent",
    "n_redundant",
    "n_free",
    "n_entries",
    "entry_sizes",
    "entry_labels",
    "entry_start",
    "duplicates",
    "n_distinct",
    "clusters",
    "largest_entry",
}
