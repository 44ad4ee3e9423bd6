"""RigidLibraryWalk: RigidLibrary's cluster-entry count, against its published table.

RigidLibrary (Pebbles.rigid_cluster) appends one entry per cluster walk, including a walk that
ends on bonds it labelled before ("Found a (part) duplicate cluster"). Its walk grows past the
first two neighbour checks only if both checks found a rigid neighbour, so a component can be
labelled in part first and found whole later, which makes the duplicate entry. Our maximal
components (PebbleGame) are the distinct labels; the entries are what RigidLibrary counts.
"""

import numpy as np
import pytest

from rigidity import NotComputedError, PebbleGame, RigidityError, RigidLibraryWalk
from tests.reference import DATASIM, SKIP_REASON


def load(snap):
    d = np.loadtxt(DATASIM / f"Contact{snap}.dat")
    return d[:, :2].astype(np.int64), d[:, 4] > 0


def nodesets(clusters):
    return {frozenset(c.tolist()) for c in clusters}


def test_small_part_duplicate():
    # 5 nodes, 7 bonds = 2*5 - 3: one (2,3)-tight component. The walk from bond 0 (3, 4) checks
    # node 3 (finding 0, 1, 4 rigid), then node 4, whose neighbours are all marked already, so it
    # stops with 4 nodes; bond 5 (1, 2) is unlabelled, its walk finds all 5 and overlaps.
    e = [[3, 4], [0, 1], [1, 4], [1, 3], [0, 3], [1, 2], [0, 2]]
    w = RigidLibraryWalk(2, 3).compute(e, 5)
    g = PebbleGame(2, 3).compute(e, 5)
    assert g.n_clusters == 1 and g.largest_cluster == 5
    assert w.n_entries == 2 and w.n_distinct == 1
    assert w.entry_sizes.tolist() == [4, 5] and w.entry_start.tolist() == [0, 5]
    assert w.duplicates.tolist() == [1] and w.entry_labels.tolist() == [0, 0]
    assert nodesets(w.clusters) == nodesets(g.clusters)


def test_no_duplicate_on_triangle_chain():
    e = [[0, 1], [1, 2], [0, 2], [2, 3], [3, 4], [2, 4]]
    w = RigidLibraryWalk(2, 3).compute(e, 5)
    assert (w.n_entries, w.n_distinct, len(w.duplicates)) == (2, 2, 0)
    assert nodesets(w.clusters) == {frozenset({0, 1, 2}), frozenset({2, 3, 4})}


@pytest.mark.skipif(not DATASIM.exists(), reason=SKIP_REASON)
@pytest.mark.parametrize(
    "k,l,redundant,free,entries,largest",
    [(3, 3, 330, 87, 1, 996), (3, 2, 329, 86, 1, 996), (2, 3, 0, 120, 1380, 7), (2, 2, 0, 120, 0, 0)],
)
def test_published_table(k, l, redundant, free, entries, largest):
    """Every row of the published table, clusters counted RigidLibrary's way."""
    e, mob = load(5000)
    mult = np.where(mob, 1, 2) if k == 3 else None
    w = RigidLibraryWalk(k, l).compute(e, 1024, mult)
    assert (w.n_redundant, w.n_free, w.n_entries, w.largest_entry) == (redundant, free, entries, largest)
    g = PebbleGame(k, l).compute(e, 1024, mult)
    assert nodesets(w.clusters) == nodesets(g.clusters)
    assert w.n_entries == g.n_clusters + len(w.duplicates)


@pytest.mark.skipif(not DATASIM.exists(), reason=SKIP_REASON)
def test_23_duplicates_snapshot_5000():
    e, _ = load(5000)
    w = RigidLibraryWalk(2, 3).compute(e, 1024)
    assert w.entry_start[w.duplicates].tolist() == [131, 451, 552, 1469]
    # each duplicate's walk is the whole component; its first walk had only part of it
    first = {}
    for i, lab in enumerate(w.entry_labels.tolist()):
        first.setdefault(lab, i)
    part = [int(w.entry_sizes[first[int(w.entry_labels[d])]]) for d in w.duplicates]
    assert w.entry_sizes[w.duplicates].tolist() == [7, 5, 5, 5] and part == [5, 4, 4, 4]


@pytest.mark.slow
@pytest.mark.skipif(not DATASIM.exists(), reason=SKIP_REASON)
def test_23_all_snapshots():
    """On all 11 snapshots the distinct labels are our components, entries = components + dups."""
    for snap in range(5000, 5011):
        e, _ = load(snap)
        w = RigidLibraryWalk(2, 3).compute(e, 1024)
        g = PebbleGame(2, 3).compute(e, 1024)
        assert nodesets(w.clusters) == nodesets(g.clusters)
        assert w.n_entries == g.n_clusters + len(w.duplicates) and len(w.duplicates) >= 3


def test_errors():
    with pytest.raises(RigidityError, match=r"\(k, l\) = \(2, 4\)"):
        RigidLibraryWalk(2, 4)
    with pytest.raises(RigidityError, match="self loop"):
        RigidLibraryWalk().compute([[1, 1]], 4)
    with pytest.raises(NotComputedError, match="call compute first"):
        RigidLibraryWalk().n_entries
    w = RigidLibraryWalk().compute(np.zeros((0, 2), int), 3)
    assert (w.n_entries, w.n_free, w.largest_entry) == (0, 6, 0)
