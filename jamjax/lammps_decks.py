"""LAMMPS as an independent reference: load the Python wheel (with the mpich wheel's libmpi) and
drive the DEM deck of the frictional model (docs/physics.md, section 5).

Used by the tests and the benchmarks; the frictionless deck is :func:`jamjax.lammps_io.harmonic_deck`.

``available()`` says whether LAMMPS can be loaded; ``GranularDeck`` writes and drives the deck
(``units lj``, 2D, ``atom_style sphere``, triclinic periodic box, ``gran/hooke/history``,
``fix nve/sphere disc``, ``fix viscous``) from a jamjax data file.
"""

from __future__ import annotations

import ctypes
import pathlib
import sys

import numpy as np

_LOADED = None


def load_lammps():
    """The ``lammps`` class, or raise ImportError with the reason."""
    global _LOADED
    if _LOADED is not None:
        return _LOADED
    lib = pathlib.Path(sys.prefix) / "lib" / "libmpi.so.12"
    if lib.exists():
        ctypes.CDLL(str(lib), mode=ctypes.RTLD_GLOBAL)
    from lammps import lammps  # noqa: E402

    _LOADED = lammps
    return lammps


def available() -> bool:
    try:
        load_lammps()
        return True
    except Exception:  # noqa: BLE001 - any load failure means "not available"
        return False


def deck(data_file, *, kn, kt, gn, gt, mu, eta, dt, skin=0.3) -> list[str]:
    """The LAMMPS input (one command per line) for a jamjax data file."""
    return [
        "units lj",
        "dimension 2",
        "atom_style sphere",
        "boundary p p p",
        "atom_modify map array",
        "newton off",
        "comm_modify vel yes",
        f"read_data {data_file}",
        "set type * density/disc 1.0",
        f"pair_style gran/hooke/history {kn!r} {kt!r} {gn!r} {gt!r} {mu!r} 1",
        "pair_coeff * *",
        f"neighbor {skin!r} bin",
        "neigh_modify delay 0 every 1 check yes",
        f"timestep {dt!r}",
        "fix integrate all nve/sphere disc",
        f"fix drag all viscous {eta!r}" if eta else "",
        "fix twod all enforce2d",
        "thermo_modify lost error",
    ]


class GranularDeck:
    """A LAMMPS instance running :func:`deck`; ``run(n)``, ``affine(dg_box)``, ``arrays()``."""

    def __init__(self, data_file, **params):
        lammps = load_lammps()
        self.lmp = lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
        for line in deck(data_file, **params):
            if line:
                self.lmp.command(line)

    def run(self, n: int):
        self.lmp.command(f"run {int(n)}")

    def affine(self, dxy: float):
        """``change_box all xy delta dxy remap units box`` (dxy = dg L, a length)."""
        self.lmp.command(f"change_box all xy delta {dxy!r} remap units box")

    def arrays(self) -> dict[str, np.ndarray]:
        """x, v (N, 2), omega, torque (N,), f (N, 2), sorted by atom id; box side and xy."""
        lmp = self.lmp
        n = lmp.get_natoms()
        ids = np.array(lmp.numpy.extract_atom("id")[:n])
        order = np.argsort(ids)
        out = {"id": ids[order]}
        for name, key in (("x", "x"), ("v", "v"), ("f", "f")):
            out[name] = np.array(lmp.numpy.extract_atom(key)[:n, :2])[order]
        out["omega"] = np.array(lmp.numpy.extract_atom("omega")[:n, 2])[order]
        out["torque"] = np.array(lmp.numpy.extract_atom("torque")[:n, 2])[order]
        box = lmp.extract_box()
        out["lo"] = np.array(box[0][:2])
        out["side"] = box[1][0] - box[0][0]
        out["xy"] = box[2]
        return out

    def close(self):
        self.lmp.close()
