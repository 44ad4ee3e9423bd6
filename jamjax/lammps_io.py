"""LAMMPS interop: data files (atom_style sphere, 2D, tilted cell) and text dumps.

Mass convention: jamjax uses discs, m = pi r^2 (areal density 1). LAMMPS' ``atom_style sphere``
turns the ``density`` column into a sphere mass 4/3 pi r^3 rho even in 2D, so the writer stores
``density = 3 / (4 r)``, for which LAMMPS' sphere mass equals the disc mass pi r^2 exactly as
jamjax has it. (``set type * density/disc 1.0`` in the input deck gives the same masses.)
The reader ignores the density column and recomputes disc masses from the diameters.
"""

from __future__ import annotations

import dataclasses
import io
import os

import numpy as np

from jamjax.errors import InputError
from jamjax.packing import Packing


@dataclasses.dataclass(frozen=True)
class LammpsData:
    """What a LAMMPS data file holds, in jamjax's conventions.

    Attributes:
      packing: radii, side, fractional positions and tilt (strain = tilt on read).
      ids: (N,) LAMMPS atom ids, in file order after sorting by id.
      types: (N,) atom types.
      velocities: (N, 2) or None.
      omega: (N,) angular velocities about z, or None.
    """

    packing: Packing
    ids: np.ndarray
    types: np.ndarray
    velocities: np.ndarray | None = None
    omega: np.ndarray | None = None


def radius_types(radii: np.ndarray) -> np.ndarray:
    """Atom type 1, 2, ... by increasing distinct radius (small disks are type 1)."""
    _, inv = np.unique(np.round(np.asarray(radii), 12), return_inverse=True)
    return inv.astype(np.int64) + 1


def write_data(path, packing: Packing, velocities=None, omega=None, title="LAMMPS data file written by jamjax"):
    """Write a 2D ``atom_style sphere`` data file with a triclinic (xy-tilted) box."""
    p = packing
    n = p.n
    x = p.cartesian()
    types = radius_types(p.radii)
    L = p.side
    out = io.StringIO()
    out.write(f"{title} (tilt {p.tilt:.17g}, strain {p.strain:.17g})\n\n")
    out.write(f"{n} atoms\n{int(types.max())} atom types\n\n")
    out.write(f"0 {L:.17g} xlo xhi\n0 {L:.17g} ylo yhi\n-0.5 0.5 zlo zhi\n")
    out.write(f"{p.tilt * L:.17g} 0 0 xy xz yz\n\nAtoms # sphere\n\n")
    for i in range(n):
        r = p.radii[i]
        out.write(f"{i + 1} {types[i]} {2 * r:.17g} {3.0 / (4.0 * r):.17g} {x[i, 0]:.17g} {x[i, 1]:.17g} 0 0 0 0\n")
    if velocities is not None or omega is not None:
        v = np.zeros((n, 2)) if velocities is None else np.asarray(velocities)
        w = np.zeros(n) if omega is None else np.asarray(omega)
        out.write("\nVelocities\n\n")
        for i in range(n):
            out.write(f"{i + 1} {v[i, 0]:.17g} {v[i, 1]:.17g} 0 0 0 {w[i]:.17g}\n")
    with open(path, "w") as f:
        f.write(out.getvalue())


_HEADER_KEYS = {
    "atoms": 1,
    "atom types": 2,
    "xlo xhi": 2,
    "ylo yhi": 2,
    "zlo zhi": 2,
    "xy xz yz": 3,
}


def read_data(path) -> LammpsData:
    """Read a 2D ``atom_style sphere`` data file (orthogonal or xy-tilted box)."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise InputError(f"{path} is a directory; give a LAMMPS data file")
    try:
        with open(path) as f:
            lines = f.read().splitlines()
    except UnicodeDecodeError:
        raise InputError(f"{path} is not a text file (not UTF-8); give a LAMMPS data file") from None
    header: dict[str, list[float]] = {}
    i = 1
    sections: dict[str, list[tuple[int, str]]] = {}
    current = None
    while i < len(lines):
        raw = lines[i]
        line = raw.split("#")[0].strip()
        i += 1
        if not line:
            continue
        words = line.split()
        if current is None:
            matched = False
            for key, nval in _HEADER_KEYS.items():
                kw = key.split()
                if words[nval:] == kw:
                    try:
                        header[key] = [float(w) for w in words[:nval]]
                    except ValueError:
                        raise InputError(f"{path}:{i}: cannot read the numbers of header line {raw!r}") from None
                    matched = True
                    break
            if matched:
                continue
        if words[0] in ("Atoms", "Velocities", "Masses", "Bonds"):
            current = words[0]
            sections[current] = []
            continue
        if current is None:
            continue  # other header keywords (bonds, extra ...) are not used
        sections[current].append((i, line))
    if "atoms" not in header or "Atoms" not in sections:
        raise InputError(f"{path}: not a LAMMPS data file with an 'atoms' count and an Atoms section")
    n = int(header["atoms"][0])
    xlo, xhi = header.get("xlo xhi", [None, None])
    ylo, yhi = header.get("ylo yhi", [None, None])
    if xlo is None or ylo is None:
        raise InputError(f"{path}: missing 'xlo xhi' or 'ylo yhi' header line")
    lx, ly = xhi - xlo, yhi - ylo
    if abs(lx - ly) > 1e-9 * lx:
        raise InputError(f"{path}: box is {lx} x {ly}; jamjax needs a square box")
    xy, xz, yz = header.get("xy xz yz", [0.0, 0.0, 0.0])
    if xz != 0.0 or yz != 0.0:
        raise InputError(
            f"{path}: tilt factors xz = {xz:g}, yz = {yz:g}: a 2D sheared box has only xy; "
            "write the file from a 2D simulation"
        )
    bad = [k for k, v in header.items() if not np.all(np.isfinite(v))]
    if bad:
        raise InputError(f"{path}: header {bad[0]!r} holds a non-finite number")
    rows = sections["Atoms"]
    if len(rows) != n:
        raise InputError(f"{path}: header says {n} atoms but the Atoms section has {len(rows)} rows")
    ids = np.empty(n, np.int64)
    types = np.empty(n, np.int64)
    diam = np.empty(n)
    x = np.empty((n, 2))
    for k, (lineno, line) in enumerate(rows):
        w = line.split()
        if len(w) < 7:
            raise InputError(
                f"{path}:{lineno}: an atom_style sphere row needs 'id type diameter density x y z', got {line!r}"
            )
        try:
            ids[k], types[k] = int(w[0]), int(w[1])
            diam[k], x[k, 0], x[k, 1] = float(w[2]), float(w[4]), float(w[5])
        except ValueError:
            raise InputError(f"{path}:{lineno}: cannot parse atom row {line!r}") from None
        if w[6] != "0" and float(w[6]) != 0.0:
            raise InputError(f"{path}:{lineno}: z = {w[6]} in a 2D data file (atom {w[0]}); jamjax is 2D: write z = 0")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(diam)) and np.all(diam > 0)):
        k = int(np.flatnonzero(~(np.isfinite(x).all(1) & np.isfinite(diam) & (diam > 0)))[0])
        raise InputError(
            f"{path}: atom {ids[k]} has a non-finite position or a non-positive or non-finite "
            f"diameter ({diam[k]}, {x[k, 0]}, {x[k, 1]})"
        )
    order = np.argsort(ids)
    ids, types, diam, x = ids[order], types[order], diam[order], x[order]
    tilt = xy / lx
    x = x - np.array([xlo, ylo])
    packing = Packing.from_cartesian(diam / 2, lx, x, tilt=tilt, strain=tilt)
    vel = omega = None
    if "Velocities" in sections:
        vrows = sections["Velocities"]
        if len(vrows) != n:
            raise InputError(f"{path}: {len(vrows)} Velocities rows for {n} atoms")
        vid = np.empty(n, np.int64)
        vel = np.empty((n, 2))
        omega = np.empty(n)
        for k, (lineno, line) in enumerate(vrows):
            w = line.split()
            if len(w) < 7:
                raise InputError(f"{path}:{lineno}: a sphere Velocities row needs 'id vx vy vz wx wy wz', got {line!r}")
            try:
                vid[k] = int(w[0])
                vel[k] = float(w[1]), float(w[2])
                omega[k] = float(w[6])
            except ValueError:
                raise InputError(f"{path}:{lineno}: cannot parse velocity row {line!r}") from None
        if not (np.all(np.isfinite(vel)) and np.all(np.isfinite(omega))):
            raise InputError(f"{path}: a Velocities row holds a non-finite number")
        o = np.argsort(vid)
        if not np.array_equal(vid[o], ids):
            raise InputError(f"{path}: the Velocities ids do not match the Atoms ids")
        vel, omega = vel[o], omega[o]
    return LammpsData(packing, ids, types, vel, omega)


def write_dump(f, timestep: int, packing: Packing, velocities=None, omega=None, forces=None, append=True):
    """Append one LAMMPS text-dump frame with columns ``id type radius x y vx vy omegaz fx fy``.

    ``f`` is a path or an open text file.
    """
    if isinstance(f, (str, os.PathLike)):
        with open(f, "a" if append else "w") as fh:
            return write_dump(fh, timestep, packing, velocities, omega, forces)
    p = packing
    n = p.n
    x = p.cartesian()
    v = np.zeros((n, 2)) if velocities is None else np.asarray(velocities)
    w = np.zeros(n) if omega is None else np.asarray(omega)
    fo = np.zeros((n, 2)) if forces is None else np.asarray(forces)
    types = radius_types(p.radii)
    L, xy = p.side, p.tilt * p.side
    f.write(f"ITEM: TIMESTEP\n{int(timestep)}\nITEM: NUMBER OF ATOMS\n{n}\n")
    f.write("ITEM: BOX BOUNDS xy xz yz pp pp pp\n")
    f.write(f"{min(0.0, xy):.17g} {L + max(0.0, xy):.17g} {xy:.17g}\n0 {L:.17g} 0\n-0.5 0.5 0\n")
    f.write("ITEM: ATOMS id type radius x y vx vy omegaz fx fy\n")
    for i in range(n):
        f.write(
            f"{i + 1} {types[i]} {p.radii[i]:.17g} {x[i, 0]:.17g} {x[i, 1]:.17g} {v[i, 0]:.17g} "
            f"{v[i, 1]:.17g} {w[i]:.17g} {fo[i, 0]:.17g} {fo[i, 1]:.17g}\n"
        )


def harmonic_deck(
    data_file, radii, timestep: float = 0.1, tmax: float = 4.0, dmax: float = 0.1, skin: float = 0.4
) -> list[str]:
    """LAMMPS commands for jamjax's frictionless model on a data file written by :func:`write_data`.

    ``pair_style harmonic/cut`` is E = k (r_c - r)^2 for r < r_c; with k_ij = eps / (2 s_ij^2) and
    r_c = s_ij = R_i + R_j per type pair it equals (eps/2)(1 - r/s_ij)^2 (eps = 1). Unit masses,
    as jamjax's FIRE; ``min_style fire`` with ``min_modify norm max`` (max per-atom |F|), start
    step ``timestep``, largest step ``tmax * timestep`` and step cap ``dmax`` (jamjax's FIRE
    defaults: 0.1, 0.4, 0.1). Computes ``c_epot`` and the virial pressure tensor ``c_press``.
    """
    radii = np.asarray(radii)
    types = radius_types(radii)
    rad = {int(t): float(radii[types == t][0]) for t in np.unique(types)}
    lines = [
        "units lj",
        "dimension 2",
        "atom_style sphere",
        "boundary p p p",
        "atom_modify map array",
        f"read_data {data_file}",
        "set type * mass 1.0",
        "pair_style harmonic/cut",
    ]
    for i in rad:
        for j in rad:
            if i <= j:
                s = rad[i] + rad[j]
                lines.append(f"pair_coeff {i} {j} {1.0 / (2.0 * s * s)!r} {s!r}")
    lines += [
        f"neighbor {skin!r} bin",
        "neigh_modify delay 0 every 1 check yes",
        "fix twod all enforce2d",
        "compute epot all pe",
        "compute press all pressure NULL virial",
        "thermo_style custom step c_epot c_press[1] c_press[2] c_press[4] fmax fnorm",
        "thermo 0",
        "thermo_modify norm no",
        "min_style fire",
        f"min_modify norm max dmax {dmax!r} tmax {tmax!r}",
        f"timestep {timestep!r}",
    ]
    return lines
