"""Readers, the CLI piece and the pictures."""

import argparse
import json

import h5py
import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

import rigidity  # noqa: E402
from protocols.commands import rigidity as cli_rigidity  # noqa: E402
from tests.reference import DATASIM, SKIP_REASON


def cli(capsys, *argv):
    parser = argparse.ArgumentParser(prog="jamjax")
    cli_rigidity.add_parser(parser.add_subparsers(dest="command"))
    rc = cli_rigidity.run(parser.parse_args(["rigidity", *argv]))
    out, err = capsys.readouterr()
    return rc, out, err


def tri(n):
    a1, a2 = np.array([1.0, 0.0]), np.array([0.5, np.sqrt(3) / 2])
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    return i.reshape(-1, 1) * a1 + j.reshape(-1, 1) * a2 + 0.05


def write_traj(path, n=6):
    x = tri(n)  # fits the tilt-1/2 cell: 3 n^2 contacts in frame 1; frame 0 is dilute
    side = float(n)
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "jamjax-trajectory-1"
        f.attrs["scene"] = "[system]\n"
        f.attrs["versions"] = "{}"
        f["radii"] = np.full(len(x), 0.52)
        f["side"] = np.array([side])
        f["saved_steps"] = np.array([0, 10])
        f["strain"] = np.array([[0.0, 0.5]])
        f["tilt"] = np.array([[0.0, 0.5]])
        # a non-square lattice cell scaled to a square one: compress y so neighbours overlap
        s = np.linalg.solve(np.array([[n, n * 0.5], [0, n * np.sqrt(3) / 2]]), x.T).T
        pos1 = s @ np.array([[side, 0.5 * side], [0.0, side]]).T
        pos0 = pos1 * 1.0
        f["positions"] = np.stack([pos0 * 0 + np.random.default_rng(0).random(pos0.shape) * side, pos1])[None]
    return x


def test_jamjax_reader_and_cli(tmp_path, capsys):
    p = tmp_path / "trajectory.h5"
    write_traj(p)
    snap = rigidity.read_jamjax(p, sample=0, frame=1)
    assert snap.positions.shape == (36, 2) and np.allclose(snap.box, [[6, 3], [0, 6]])
    c = rigidity.Contacts().compute(snap.positions, snap.radii, snap.box)
    ref = rigidity.find_pairs(snap.positions, snap.box, 1.04)[0]
    d = np.linalg.norm(rigidity.minimum_image(snap.positions[ref[:, 1]] - snap.positions[ref[:, 0]], snap.box), axis=1)
    assert c.n_contacts == int((d < 1.04 - 1e-11).sum()) > 0
    rc, out, err = cli(capsys, str(p), "--k", "2", "--l", "2", "--frame", "1", "--json")
    assert rc == 0, err
    res = json.loads(out)
    for key in (
        "n_nodes",
        "n_edges",
        "k",
        "l",
        "n_independent",
        "n_redundant",
        "n_free",
        "n_clusters",
        "largest_cluster",
        "cluster_sizes",
    ):
        assert key in res
    g = rigidity.PebbleGame(2, 2).compute(c.pairs, 36)
    assert res["n_edges"] == c.n_contacts and res["largest_cluster"] == g.largest_cluster
    assert res["cluster_sizes"] == sorted(res["cluster_sizes"], reverse=True)
    rc, out, err = cli(capsys, str(p), "--frame", "7")
    assert rc == 2 and "frame 7 out of range" in err and "Traceback" not in err


def test_edgelist_reader_and_errors(tmp_path, capsys):
    p = tmp_path / "g.txt"
    p.write_text("# a double edge and a triangle\n0 1 2\n1 2\n2 0  # closing\n\n")
    s = rigidity.read_edgelist(p)
    assert s.pairs.tolist() == [[0, 1], [1, 2], [2, 0]] and s.multiplicity.tolist() == [2, 1, 1]
    rc, out, _ = cli(capsys, str(p), "--k", "2", "--l", "3", "--n", "5", "--json")
    res = json.loads(out)
    g = rigidity.PebbleGame(2, 3).compute(s.pairs, 5, s.multiplicity)
    assert rc == 0 and res["n_nodes"] == 5 and res["n_redundant"] == g.n_redundant == 1
    bad = tmp_path / "bad.txt"
    bad.write_text("0 1\n1 x\n")
    rc, out, err = cli(capsys, str(bad))
    assert rc == 2 and out == ""
    assert err.startswith("jamjax rigidity: error:") and "bad.txt:2:" in err
    bad.write_text("0 1\n\n3 3\n")
    assert "bad.txt:3: self loop" in cli(capsys, str(bad))[2]
    assert "no such file" in cli(capsys, str(tmp_path / "missing.txt"))[2]
    rc, _, err = cli(capsys, str(p), "--k", "2", "--l", "4")
    assert rc == 2 and "(k, l) = (2, 4)" in err


def write_lammps(tmp_path, x, r, box, pairs):
    atoms = tmp_path / "atoms.dump"
    lines = [
        "ITEM: TIMESTEP",
        "0",
        "ITEM: NUMBER OF ATOMS",
        str(len(x)),
        "ITEM: BOX BOUNDS xy xz yz pp pp pp",
        f"{min(0, box[0, 1])} {box[0, 0] + max(0, box[0, 1])} {box[0, 1]}",
        f"0 {box[1, 1]} 0",
        "-0.5 0.5 0",
        "ITEM: ATOMS id type x y z radius",
    ]
    ids = np.arange(len(x))[::-1] + 10  # unsorted, offset ids
    lines += [f"{i} 1 {a} {b} 0 {rr}" for i, (a, b), rr in zip(ids, x, r)]
    atoms.write_text("\n".join(lines) + "\n")
    con = tmp_path / "pairs.dump"
    lines = [
        "ITEM: TIMESTEP",
        "0",
        "ITEM: NUMBER OF ENTRIES",
        str(len(pairs)),
        "ITEM: BOX BOUNDS xy xz yz pp pp pp",
        f"{min(0, box[0, 1])} {box[0, 0] + max(0, box[0, 1])} {box[0, 1]}",
        f"0 {box[1, 1]} 0",
        "-0.5 0.5 0",
        "ITEM: ENTRIES c_p[1] c_p[2] c_f[1] c_f[2]",
    ]
    lines += [f"{ids[i]} {ids[j]} 1.0 {0.5 * (i % 2)}" for i, j in pairs]
    con.write_text("\n".join(lines) + "\n")
    return atoms, con, ids


def test_lammps_reader(tmp_path, capsys):
    x = tri(5)
    box = np.array([[5.0, 2.5], [0.0, 5 * np.sqrt(3) / 2]])
    r = np.full(len(x), 0.5 + 1e-6)
    c = rigidity.Contacts().compute(x, r, box)
    atoms, con, ids = write_lammps(tmp_path, x, r, box, c.pairs)
    s = rigidity.read_lammps(atoms, contacts=con, fn_col=2, ft_col=3)
    o = np.argsort(ids)  # reader orders atoms by id
    assert np.allclose(s.positions, x[o]) and np.allclose(s.box, box)
    c2 = rigidity.Contacts().compute(s.positions, s.radii, s.box)
    assert c2.n_contacts == c.n_contacts == len(s.pairs) == 75
    inv = np.argsort(o)
    assert sorted(map(tuple, np.sort(inv[c.pairs], 1).tolist())) == sorted(map(tuple, np.sort(s.pairs, 1).tolist()))
    mob = rigidity.Contacts(mu=0.3).compute(s.positions, s.radii, s.box, pairs=s.pairs, f_n=s.f_n, f_t=s.f_t).mobilized
    assert mob.sum() == (c.pairs[:, 0] % 2 == 1).sum()
    rc, out, err = cli(capsys, str(atoms), "--contacts", str(con), "--k", "2", "--l", "2")
    assert rc == 0, err
    assert json.loads(out)["n_edges"] == 75
    text = atoms.read_text().splitlines()
    text[12] = "12 1 0.3 oops 0 0.5"
    atoms.write_text("\n".join(text))
    rc, out, err = cli(capsys, str(atoms))
    assert rc == 2 and "atoms.dump:13:" in err


@pytest.mark.skipif(not DATASIM.exists(), reason=SKIP_REASON)
def test_rigidlibrary_reader_and_cli(capsys):
    s = rigidity.read_rigidlibrary(DATASIM / "Contact5000.dat")
    raw = np.loadtxt(DATASIM / "Contact5000.dat")
    assert s.n_particles == 1024 and len(s.pairs) == len(raw)
    unit = s.branch / np.linalg.norm(s.branch, axis=1, keepdims=True)
    assert np.abs(unit - raw[:, 2:4]).max() < 1e-2  # Lees-Edwards offset found
    rc, out, err = cli(capsys, str(DATASIM / "Contact5000.dat"), "--k", "3", "--l", "3", "--json")
    res = json.loads(out)
    assert rc == 0 and (res["n_edges"], res["n_redundant"], res["n_free"]) == (3315, 330, 87)
    assert res["n_wrapping"] == 1


def test_draw_and_networkx():
    import matplotlib.pyplot as plt

    x = tri(4)
    box = np.array([[4.0, 2.0], [0.0, 2 * np.sqrt(3)]])
    c = rigidity.Contacts().compute(x, np.full(16, 0.5 + 1e-6), box)
    g = rigidity.PebbleGame(2, 2).compute(c.pairs, 16)
    fig, ax = plt.subplots()
    rigidity.draw_clusters(
        ax, x, np.full(16, 0.5), c.pairs, g.node_cluster, rattler=np.arange(16) == 3, box=box, branch=c.branch
    )
    assert len(ax.collections) == 2
    faces = ax.collections[0].get_facecolors()
    assert np.allclose(faces[3][:3], 0.6) and not np.allclose(faces[0][:3], 0.6)
    plt.close(fig)
    G = rigidity.to_networkx(
        16, c.pairs, node_cluster=g.node_cluster, edge_cluster=g.edge_cluster, redundant=g.redundant
    )
    assert G.number_of_edges() == c.n_contacts and G.nodes[0]["cluster"] == g.node_cluster[0]
