"""LAMMPS data files and dumps: our round trip, and LAMMPS itself reading and writing them."""

import numpy as np
import pytest

import jamjax
from jamjax import lammps_io
from jamjax.lammps_decks import available, load_lammps


def _packing():
    p = jamjax.random_packing(20, 0.82, seed=4)
    return jamjax.Packing(p.radii, p.side, p.positions, tilt=0.31, strain=1.31)


def test_round_trip(tmp_path):
    p = _packing()
    v = np.random.default_rng(0).normal(size=(20, 2))
    w = np.arange(20.0)
    lammps_io.write_data(tmp_path / "a.data", p, v, w)
    d = lammps_io.read_data(tmp_path / "a.data")
    np.testing.assert_allclose(d.packing.radii, p.radii, rtol=1e-15)
    np.testing.assert_allclose(d.packing.cartesian(), p.cartesian(), rtol=0, atol=1e-12)
    assert d.packing.tilt == pytest.approx(0.31, abs=1e-15)
    np.testing.assert_array_equal(d.types, lammps_io.radius_types(p.radii))
    np.testing.assert_allclose(d.velocities, v, rtol=1e-15)
    np.testing.assert_allclose(d.omega, w, rtol=1e-15)


@pytest.mark.lammps
@pytest.mark.skipif(not available(), reason="LAMMPS wheel not loadable")
def test_lammps_reads_our_file_and_writes_one_we_read(tmp_path):
    p = _packing()
    lammps_io.write_data(tmp_path / "a.data", p)
    lmp = load_lammps()(cmdargs=["-log", "none", "-screen", "none"])
    lmp.commands_list(
        [
            "units lj",
            "dimension 2",
            "atom_style sphere",
            "boundary p p p",
            f"read_data {tmp_path / 'a.data'}",
            f"write_data {tmp_path / 'b.data'}",
        ]
    )
    ids = lmp.numpy.extract_atom("id").copy()
    order = np.argsort(ids)
    rmass = lmp.numpy.extract_atom("rmass")[order]
    radius = lmp.numpy.extract_atom("radius")[order]
    x = lmp.numpy.extract_atom("x")[order][:, :2]
    assert lmp.extract_box()[2] == pytest.approx(0.31 * p.side)  # xy tilt
    lmp.close()
    # LAMMPS' sphere mass from our density column equals the disc mass pi r^2
    np.testing.assert_allclose(rmass, jamjax.masses(p.radii), rtol=1e-14)
    np.testing.assert_allclose(radius, p.radii, rtol=1e-15)
    # LAMMPS wraps positions into its triclinic box: equal modulo the lattice
    s_ours = p.positions
    s_lmp = jamjax.Packing.from_cartesian(p.radii, p.side, x, tilt=0.31).positions
    ds = s_lmp - s_ours
    np.testing.assert_allclose(ds - np.round(ds), 0, atol=1e-13)
    d = lammps_io.read_data(tmp_path / "b.data")  # LAMMPS' own writer
    np.testing.assert_allclose(d.packing.radii, p.radii, rtol=1e-15)
    ds = d.packing.positions - s_ours
    np.testing.assert_allclose(ds - np.round(ds), 0, atol=1e-13)
    assert d.packing.tilt == pytest.approx(0.31, abs=1e-14)


def test_dump_columns_and_lammps_box(tmp_path):
    p = _packing()
    f = np.ones((20, 2))
    lammps_io.write_dump(tmp_path / "d.lammpstrj", 7, p, forces=f, append=False)
    lines = (tmp_path / "d.lammpstrj").read_text().splitlines()
    assert lines[0] == "ITEM: TIMESTEP" and lines[1] == "7"
    assert lines[8] == "ITEM: ATOMS id type radius x y vx vy omegaz fx fy"
    xlo_b, xhi_b, xy = map(float, lines[5].split())
    assert xy == pytest.approx(0.31 * p.side) and xhi_b == pytest.approx(p.side + xy) and xlo_b == 0.0
    rows = np.array([list(map(float, l.split())) for l in lines[9:]])
    np.testing.assert_allclose(rows[:, 3:5], p.cartesian(), atol=1e-12)
    np.testing.assert_allclose(rows[:, 8:10], f)


def test_malformed_data_file_names_the_line(tmp_path):
    path = tmp_path / "bad.data"
    path.write_text(
        "title\n\n2 atoms\n1 atom types\n0 5 xlo xhi\n0 5 ylo yhi\n\nAtoms # sphere\n\n1 1 1.0 1.0 0.5 0.5 0\n2 1 x 1.0 1 1 0\n"
    )
    with pytest.raises(jamjax.InputError, match=r"bad.data:11"):
        lammps_io.read_data(path)


@pytest.mark.parametrize(
    "change, message",
    [
        (("0.5 0.5 0\n", "0.5 0.5 0.3\n"), "z = 0.3 in a 2D data file"),
        (("1 1 1.0 1.0 0.5 0.5 0", "1 1 1.0 1.0 nan 0.5 0"), "non-finite position"),
        (("0 0 0 xy xz yz", "0 0.1 0 xy xz yz"), "xz = 0.1"),
    ],
)
def test_data_files_that_are_not_2d_or_not_finite_are_refused(tmp_path, change, message):
    from jamjax import lammps_io

    text = (
        "LAMMPS data\n\n2 atoms\n1 atom types\n0 5 xlo xhi\n0 5 ylo yhi\n-0.5 0.5 zlo zhi\n0 0 0 xy xz yz\n\n"
        "Atoms # sphere\n\n1 1 1.0 1.0 0.5 0.5 0\n2 1 1.0 1.0 3.0 3.0 0\n"
    )
    good = tmp_path / "good.data"
    good.write_text(text)
    assert lammps_io.read_data(good).packing.n == 2
    bad = tmp_path / "bad.data"
    bad.write_text(text.replace(*change, 1))
    with pytest.raises(jamjax.InputError, match=message):
        lammps_io.read_data(bad)
    (tmp_path / "bin.data").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(jamjax.InputError, match="not a text file"):
        lammps_io.read_data(tmp_path / "bin.data")
    with pytest.raises(jamjax.InputError, match="is a directory"):
        lammps_io.read_data(tmp_path)
