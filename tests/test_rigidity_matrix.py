"""Rigidity matrix: rows are the linearised contact constraints; generic counts = pebble game."""

import argparse
import json

import numpy as np
import pytest

import jamjax
from jamjax.rigidity_matrix import RigidityMatrix, rigidity_matrix
from rigidity import PebbleGame, pebble_edges

BOX = 10.0


def _network(rng, periodic):
    """Random positions in a BOX square, a random simple edge set of random density; periodic:
    each edge joins i to a random lattice image of j (images in [-2, 2]^2)."""
    n = int(rng.integers(5, 36))
    x = rng.random((n, 2)) * BOX
    iu, ju = np.triu_indices(n, 1)
    m = int(rng.integers(n // 2, min(3 * n, len(iu))))
    pick = np.sort(rng.choice(len(iu), m, replace=False))
    e = np.stack([iu[pick], ju[pick]], 1)
    b = x[e[:, 1]] - x[e[:, 0]]
    if periodic:
        b = b + BOX * rng.integers(-2, 3, (m, 2))
    return n, e, b


def _generic_levers(rng, b):
    """Contact points at a random point of each branch vector (a_i + a_j = |b|)."""
    t = rng.uniform(0.1, 0.9, len(b))
    r = np.linalg.norm(b, axis=1)
    return np.stack([t * r, (1 - t) * r], 1)


def _counts(obj):
    return obj.n_independent, obj.n_redundant, obj.n_free


@pytest.mark.parametrize("k, l, periodic", [(2, 3, False), (2, 2, True), (3, 3, False), (3, 2, True)])
def test_generic_counts_equal_the_pebble_game(k, l, periodic):
    """(2,3): bar-joint frameworks in the plane (Laman); (2,2): periodic bar-joint frameworks on
    a fixed lattice with edges to random lattice images (no balanced cycles, Ross 2015);
    (3,3)/(3,2): disks with sticking contacts only (a pin each: two rows, Tay-Whiteley)."""
    rng = np.random.default_rng(100 * k + l)
    seen_redundant = seen_floppy = 0
    for _ in range(25):
        n, e, b = _network(rng, periodic)
        lev = _generic_levers(rng, b) if k == 3 else None
        rm = RigidityMatrix(k, l).compute(e, b, n, levers=lev)
        pe, mult = pebble_edges(e, k)
        g = PebbleGame(k, l).compute(pe, n, mult)
        assert _counts(rm) == _counts(g), (n, len(e))
        assert rm.n_floppy == g.n_free - l
        assert rm.sigma_min_kept > 1e3 * max(rm.sigma_max_dropped, 1e-16)  # a clear rank gap
        seen_redundant += rm.n_redundant > 0
        seen_floppy += rm.n_floppy > 0
    assert seen_redundant > 3 and seen_floppy > 3  # both sides of rigidity were exercised


def test_periodic_networks_of_short_bonds_differ_from_the_22_game():
    """Without lattice images a cluster that does not wrap keeps its rotation: K4 (6 bonds on 4
    nodes) is (2,2)-tight for the pebble game, but its matrix has one self-stress."""
    x = np.array([[1.0, 1.0], [3.0, 1.2], [1.7, 2.9], [2.4, 2.0]])
    e = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
    b = x[e[:, 1]] - x[e[:, 0]]
    rm = RigidityMatrix(2, 2).compute(e, b, 4)
    g = PebbleGame(2, 2).compute(e, 4)
    assert (g.n_independent, g.n_redundant) == (6, 0)
    assert (rm.n_independent, rm.n_redundant, rm.n_floppy) == (5, 1, 1)


def test_sliding_contacts_through_the_centres_never_add_rank_and_can_remove_it():
    """A sliding contact is a bar through both centres; the (3, l) game counts it as a generic
    bar, so the matrix rank is at most the game's. A disk whose contacts all slide spins freely."""
    rng = np.random.default_rng(7)
    strict = 0
    for _ in range(30):
        n, e, b = _network(rng, periodic=True)
        stick = rng.random(len(e)) < 0.6
        rm = RigidityMatrix(3, 2).compute(e, b, n, sticking=stick, levers=_generic_levers(rng, b))
        pe, mult = pebble_edges(e, 3, ~stick)
        g = PebbleGame(3, 2).compute(pe, n, mult)
        assert rm.n_independent <= g.n_independent
        strict += rm.n_independent < g.n_independent
    assert strict > 0
    # a disk held by three sliding contacts to a pinned triangle: the game says rigid
    x = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.9], [0.5, 0.3]])
    e = np.array([[0, 1], [0, 2], [1, 2], [3, 0], [3, 1], [3, 2]])
    b = x[e[:, 1]] - x[e[:, 0]]
    stick = np.array([True, True, True, False, False, False])
    rm = RigidityMatrix(3, 3).compute(e, b, 4, sticking=stick, levers=_generic_levers(rng, b))
    pe, mult = pebble_edges(e, 3, ~stick)
    g = PebbleGame(3, 3).compute(pe, 4, mult)
    assert g.n_free == 3 and rm.n_free == 4
    spin = np.zeros(12)
    spin[3 * 3 + 2] = 1.0
    assert np.abs(rm.matrix @ spin).max() == 0.0


def test_rows_are_the_linearised_constraints_and_rigid_motions_are_zero_modes():
    rng = np.random.default_rng(3)
    n, e, _ = _network(rng, periodic=False)
    x = rng.random((n, 2)) * BOX
    b = x[e[:, 1]] - x[e[:, 0]]  # free space: no lattice images
    lev = _generic_levers(rng, b)
    sticking = rng.random(len(e)) < 0.5
    mat = rigidity_matrix(e, b, n, 3, sticking=sticking, levers=lev).toarray()
    q = rng.normal(size=(n, 3))
    r = np.linalg.norm(b, axis=1, keepdims=True)
    nrm = b / r
    t = np.stack([-nrm[:, 1], nrm[:, 0]], 1)
    du = q[e[:, 1], :2] - q[e[:, 0], :2]
    normal = np.sum(nrm * du, 1)
    tang = np.sum(t * du, 1) - lev[:, 0] * q[e[:, 0], 2] - lev[:, 1] * q[e[:, 1], 2]
    expect = np.concatenate([[normal[c]] + ([tang[c]] if sticking[c] else []) for c in range(len(e))])
    np.testing.assert_allclose(mat @ q.ravel(), expect, rtol=0, atol=1e-12)
    # translations and the rigid rotation (u = z x x, theta = 1) are zero modes in free space
    rot = np.concatenate([-x[:, 1:], x[:, :1], np.ones((n, 1))], 1)
    for v in (np.tile([1.0, 0, 0], n), np.tile([0, 1.0, 0], n), rot.ravel()):
        assert np.abs(mat @ v).max() < 1e-12


def test_bad_inputs_are_refused_with_the_value():
    with pytest.raises(jamjax.InputError, match=r"branch has shape \(1, 3\); expected \(2, 2\)"):
        rigidity_matrix([[0, 1], [1, 2]], np.ones((1, 3)), 3)
    with pytest.raises(jamjax.InputError, match=r"k = 4"):
        rigidity_matrix([[0, 1]], [[1.0, 0.0]], 2, k=4)
    with pytest.raises(jamjax.InputError, match=r"span \[0, 5\]; expected \[0, 2\]"):
        rigidity_matrix([[0, 5]], [[1.0, 0.0]], 3)
    with pytest.raises(jamjax.InputError, match="call compute first"):
        RigidityMatrix().summary()


from tests.reference import DATASIM, SKIP_REASON  # noqa: E402


def _cli(capsys, *argv):
    from protocols.commands import rigidity as cli_rigidity

    parser = argparse.ArgumentParser(prog="jamjax")
    cli_rigidity.add_parser(parser.add_subparsers(dest="command"))
    rc = cli_rigidity.run(parser.parse_args(["rigidity", *argv]))
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.skipif(not DATASIM.exists(), reason=SKIP_REASON)
def test_cli_matrix_method_on_a_frictional_packing(capsys):
    f = str(DATASIM / "Contact5000.dat")
    rc, out, _ = _cli(capsys, f, "--k", "3", "--l", "2", "--method", "matrix")
    mat = json.loads(out)
    rc2, out2, _ = _cli(capsys, f, "--k", "3", "--l", "2")
    peb = json.loads(out2)
    assert rc == rc2 == 0 and mat["method"] == "matrix"
    assert mat["n_edges"] == peb["n_edges"] == 3315  # rows = the game's edge copies
    assert mat["n_free"] == 3 * 1024 - mat["n_independent"] and mat["n_floppy"] == mat["n_free"] - 2
    # sliding contacts pass through the centres: the matrix can only have less rank
    assert mat["n_independent"] <= peb["n_independent"]


def test_cli_matrix_method_needs_branch_vectors(tmp_path, capsys):
    p = tmp_path / "g.txt"
    p.write_text("0 1\n1 2\n2 0\n")
    rc, _, err = _cli(capsys, str(p), "--n", "3", "--method", "matrix")
    assert rc == 2 and "needs branch vectors" in err
