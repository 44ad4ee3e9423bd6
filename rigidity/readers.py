"""Readers: jamjax trajectories, LAMMPS text dumps, edge lists, RigidLibrary simulation data.

Every reader returns a :class:`Snapshot`. Malformed files raise :class:`ReadError`, whose message
names the file and line.
"""

import dataclasses
import os
from pathlib import Path

import numpy as np

from ._checks import RigidityError, box_matrix
from .contacts import minimum_image


class ReadError(RigidityError):
    """A file could not be read; the message is ``FILE:LINE: what is wrong``."""


def _err(path, line, msg):
    return ReadError(f"{path}:{line}: {msg}" if line else f"{path}: {msg}")


@dataclasses.dataclass
class Snapshot:
    """One configuration or contact network.

    Attributes: n_particles; positions (N, 2) or None; radii (N,) or None; box (2, 2) or None;
    pairs (M, 2) or None (None: contacts to be found from positions); multiplicity (M,) or None;
    mobilized (M,) bool or None; f_n, f_t (M,) or None; branch (M, 2) or None.
    """

    n_particles: int
    positions: np.ndarray = None
    radii: np.ndarray = None
    box: np.ndarray = None
    pairs: np.ndarray = None
    multiplicity: np.ndarray = None
    mobilized: np.ndarray = None
    f_n: np.ndarray = None
    f_t: np.ndarray = None
    branch: np.ndarray = None


# ------------------------------------------------------------------------------------ jamjax
def read_jamjax(path, sample=0, frame=-1):
    """Frame ``frame`` of sample ``sample`` of a jamjax ``trajectory.h5`` (format
    "jamjax-trajectory-1"): positions, radii and the tilted box ``[[L, g L], [0, L]]``; for
    frictional runs also the saved contact list (pairs, f_n, f_t, branch vectors)."""
    import h5py

    try:
        f = h5py.File(path, "r", locking=False)
    except OSError as exc:
        raise _err(path, 0, f"not an HDF5 file ({exc})") from None
    with f:
        fmt = f.attrs.get("format", None)
        if isinstance(fmt, bytes):
            fmt = fmt.decode()
        if fmt != "jamjax-trajectory-1":
            raise _err(path, 0, f"format attribute is {fmt!r}; expected 'jamjax-trajectory-1'")
        for name in ("radii", "side", "tilt", "positions"):
            if name not in f:
                raise _err(path, 0, f"dataset {name!r} is missing")
        pos = f["positions"]
        if pos.ndim != 4 or pos.shape[-1] != 2:
            raise _err(path, 0, f"positions has shape {pos.shape}; expected (S, F, N, 2)")
        s_n, f_n = pos.shape[:2]
        if not -s_n <= sample < s_n:
            raise _err(path, 0, f"sample {sample} out of range: the file has {s_n} samples")
        if not -f_n <= frame < f_n:
            raise _err(path, 0, f"frame {frame} out of range: the file has {f_n} frames")
        x = np.asarray(pos[sample, frame], dtype=np.float64)
        radii = np.asarray(f["radii"], dtype=np.float64)
        side = float(np.asarray(f["side"])[sample])
        tilt = float(np.asarray(f["tilt"])[sample, frame])
        key = f"contacts/{sample % s_n}/{frame % f_n}"
        c = {k: np.asarray(v) for k, v in f[key].items()} if key in f else None
    if radii.shape != (x.shape[0],):
        raise _err(path, 0, f"radii has shape {radii.shape}; expected ({x.shape[0]},)")
    snap = Snapshot(n_particles=len(x), positions=x, radii=radii, box=box_matrix(side, tilt))
    if c is not None:
        # the file stores the DEM's x_i - x_j; rigidity's convention is i -> j (x_j - x_i)
        snap.pairs, snap.f_n, snap.f_t, snap.branch = c["pairs"].reshape(-1, 2), c["f_n"], c["f_t"], -c["branch"]
    return snap


# ------------------------------------------------------------------------------------ LAMMPS
def _lammps_frames(path):
    """Yield (item_line_number, frame dict) for each frame of a LAMMPS text dump."""
    with open(path) as fh:
        lines = fh.read().splitlines()
    i = 0
    n_lines = len(lines)

    def need(k, what):
        if k >= n_lines:
            raise _err(path, k + 1, f"file ends early: expected {what}")
        return lines[k]

    while i < n_lines:
        if not lines[i].strip():
            i += 1
            continue
        if not lines[i].startswith("ITEM: TIMESTEP"):
            raise _err(path, i + 1, f"expected 'ITEM: TIMESTEP', got {lines[i][:40]!r}")
        frame = {"line": i + 1}
        i += 2
        head = need(i, "'ITEM: NUMBER OF ATOMS' or 'ITEM: NUMBER OF ENTRIES'")
        if not head.startswith("ITEM: NUMBER OF"):
            raise _err(path, i + 1, f"expected 'ITEM: NUMBER OF ...', got {head[:40]!r}")
        try:
            count = int(need(i + 1, "a count"))
        except ValueError:
            raise _err(path, i + 2, f"count {lines[i + 1]!r} is not an integer") from None
        i += 2
        bb = need(i, "'ITEM: BOX BOUNDS'")
        if not bb.startswith("ITEM: BOX BOUNDS"):
            raise _err(path, i + 1, f"expected 'ITEM: BOX BOUNDS', got {bb[:40]!r}")
        tri = "xy" in bb.split()
        bounds = []
        for k in range(3):
            row = need(i + 1 + k, "box bounds")
            try:
                bounds.append([float(t) for t in row.split()])
            except ValueError:
                raise _err(path, i + 2 + k, f"box bounds {row!r} are not numbers") from None
            if len(bounds[-1]) != (3 if tri else 2):
                raise _err(path, i + 2 + k, f"box bounds {row!r}: expected {3 if tri else 2} numbers")
        (xlo, xhi, *rxy), (ylo, yhi, *_), _ = bounds
        xy = rxy[0] if tri else 0.0
        if tri:
            xlo -= min(0.0, xy)
            xhi -= max(0.0, xy)
        frame["box"] = np.array([[xhi - xlo, xy], [0.0, yhi - ylo]])
        frame["origin"] = np.array([xlo, ylo])
        i += 4
        cols = need(i, "'ITEM: ATOMS ...' or 'ITEM: ENTRIES ...'").split()
        if cols[:2] not in (["ITEM:", "ATOMS"], ["ITEM:", "ENTRIES"]):
            raise _err(path, i + 1, f"expected 'ITEM: ATOMS' or 'ITEM: ENTRIES', got {lines[i][:40]!r}")
        frame["kind"] = cols[1]
        frame["columns"] = cols[2:]
        rows = []
        for k in range(count):
            row = need(i + 1 + k, f"{count} data rows")
            try:
                vals = [float(t) for t in row.split()]
            except ValueError:
                raise _err(path, i + 2 + k, f"row {row[:60]!r} is not all numbers") from None
            if len(vals) != len(cols) - 2:
                raise _err(path, i + 2 + k, f"row has {len(vals)} values; the header names {len(cols) - 2} columns")
            rows.append(vals)
        frame["data"] = np.array(rows, dtype=np.float64).reshape(count, len(cols) - 2)
        frame["data_line"] = i + 2
        i += 1 + count
        yield frame


def _pick(path, frames, frame):
    frames = list(frames)
    if not frames:
        raise _err(path, 1, "no frames in the file")
    if not -len(frames) <= frame < len(frames):
        raise _err(path, 0, f"frame {frame} out of range: the file has {len(frames)} frames")
    return frames[frame]


def read_lammps(path, contacts=None, frame=-1, n=None, fn_col=None, ft_col=None):
    """A LAMMPS text dump. An atoms dump (``ITEM: ATOMS id ... x y ... radius|diameter``) gives
    positions, radii, box; ``contacts`` (a ``compute pair/local`` dump, ``ITEM: ENTRIES``) gives the
    pairs: its first two columns are atom ids; ``fn_col``/``ft_col`` (column names or 0-based
    indices) give normal and tangential forces. ``path`` itself may be a pair/local dump: then
    only the graph is read (nodes = atom ids mapped to 0..n-1 in sorted order, or ``id - 1`` with
    ``n``)."""
    fr = _pick(path, _lammps_frames(path), frame)
    if fr["kind"] == "ENTRIES":
        return _lammps_entries(path, fr, None, n, fn_col, ft_col)
    cols, data = fr["columns"], fr["data"]
    for c in ("id",):
        if c not in cols:
            raise _err(path, fr["data_line"] - 1, f"atoms dump has no {c!r} column (columns: {cols})")
    box = fr["box"]
    if "x" in cols and "y" in cols:
        x = data[:, [cols.index("x"), cols.index("y")]] - fr["origin"]
    elif "xu" in cols and "yu" in cols:
        x = data[:, [cols.index("xu"), cols.index("yu")]] - fr["origin"]
    elif "xs" in cols and "ys" in cols:
        x = data[:, [cols.index("xs"), cols.index("ys")]] @ box.T
    else:
        raise _err(path, fr["data_line"] - 1, f"atoms dump has no x y / xu yu / xs ys columns ({cols})")
    if "radius" in cols:
        r = data[:, cols.index("radius")]
    elif "diameter" in cols:
        r = 0.5 * data[:, cols.index("diameter")]
    else:
        raise _err(path, fr["data_line"] - 1, f"atoms dump has no radius or diameter column ({cols})")
    ids = data[:, cols.index("id")].astype(np.int64)
    o = np.argsort(ids)
    snap = Snapshot(n_particles=len(ids), positions=x[o], radii=r[o], box=box)
    if contacts is not None:
        cf = _pick(contacts, _lammps_frames(contacts), frame)
        if cf["kind"] != "ENTRIES":
            raise _err(contacts, cf["data_line"] - 1, "expected a pair/local dump (ITEM: ENTRIES)")
        c = _lammps_entries(contacts, cf, ids[o], None, fn_col, ft_col)
        snap.pairs, snap.f_n, snap.f_t = c.pairs, c.f_n, c.f_t
        snap.branch = minimum_image(snap.positions[c.pairs[:, 1]] - snap.positions[c.pairs[:, 0]], box)
    return snap


def _col(path, fr, col):
    cols = fr["columns"]
    if isinstance(col, str):
        if col not in cols:
            raise _err(path, fr["data_line"] - 1, f"no column {col!r} (columns: {cols})")
        col = cols.index(col)
    if not 0 <= col < len(cols):
        raise _err(path, fr["data_line"] - 1, f"column {col} out of range ({len(cols)} columns)")
    return fr["data"][:, col]


def _lammps_entries(path, fr, ids, n, fn_col, ft_col):
    data = fr["data"]
    if data.shape[1] < 2:
        raise _err(path, fr["data_line"] - 1, "a pair/local dump needs two atom-id columns")
    a = data[:, :2].astype(np.int64)
    if ids is None:
        if n is not None:
            ids = np.arange(1, int(n) + 1)
        else:
            ids = np.unique(a)
    idx = np.searchsorted(ids, a)
    idx = np.minimum(idx, len(ids) - 1) if len(ids) else idx
    bad = np.flatnonzero(~np.all(ids[idx] == a, axis=1)) if len(ids) else np.arange(len(a))
    if bad.size:
        raise _err(path, fr["data_line"] + bad[0], f"atom id in {a[bad[0]].tolist()} is unknown")
    fn = None if fn_col is None else _col(path, fr, fn_col)
    ft = None if ft_col is None else _col(path, fr, ft_col)
    return Snapshot(n_particles=len(ids), pairs=idx, f_n=fn, f_t=ft)


# ------------------------------------------------------------------------------------ edge list
def read_edgelist(path, n=None):
    """Plain edge list: ``i j [multiplicity]`` per line (0-based), ``#`` starts a comment.
    ``n`` nodes (default: largest index + 1)."""
    pairs, mult = [], []
    with open(path) as fh:
        for ln, line in enumerate(fh, 1):
            text = line.split("#", 1)[0].split()
            if not text:
                continue
            if len(text) not in (2, 3):
                raise _err(path, ln, f"expected 'i j [multiplicity]', got {line.strip()!r}")
            try:
                vals = [int(t) for t in text]
            except ValueError:
                raise _err(path, ln, f"{line.strip()!r} is not integers") from None
            if vals[0] < 0 or vals[1] < 0:
                raise _err(path, ln, f"negative node index in {line.strip()!r}")
            if vals[0] == vals[1]:
                raise _err(path, ln, f"self loop {vals[0]} {vals[1]}")
            m = vals[2] if len(vals) == 3 else 1
            if m < 1:
                raise _err(path, ln, f"multiplicity {m} must be >= 1")
            if n is not None and max(vals[:2]) >= n:
                raise _err(path, ln, f"node {max(vals[:2])} >= n = {n}")
            pairs.append(vals[:2])
            mult.append(m)
    p = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    n_nodes = int(n) if n is not None else (int(p.max()) + 1 if len(p) else 0)
    return Snapshot(n_particles=n_nodes, pairs=p, multiplicity=np.array(mult, dtype=np.int64))


# ------------------------------------------------------------------------------------ RigidLibrary
def _table(path, ncols):
    rows = []
    with open(path) as fh:
        for ln, line in enumerate(fh, 1):
            t = line.split()
            if not t:
                continue
            if len(t) != ncols:
                raise _err(path, ln, f"expected {ncols} columns, got {len(t)}")
            try:
                rows.append([float(v) for v in t])
            except ValueError:
                raise _err(path, ln, f"{line.strip()[:60]!r} is not all numbers") from None
    return np.array(rows, dtype=np.float64).reshape(-1, ncols)


def read_rigidlibrary(path, snap=None):
    """RigidLibrary simulation data: ``Contact<snap>.dat`` (``i j nx ny mobilized fn ft1 ft2``),
    with ``PosVel<snap>.dat``, ``posinit.dat`` (radii, 4th column) and ``Parameters_final.dat``
    (box side) read from the same folder when present. ``path`` is the contact file, or the
    folder with ``snap``. The Lees-Edwards offset is inferred from contacts across the y boundary;
    branch vectors are the minimum images in that tilted cell."""
    p = Path(path)
    if p.is_dir():
        if snap is None:
            raise ReadError(f"{path}: a folder needs snap (e.g. 5000)")
        p = p / f"Contact{snap}.dat"
    if snap is None:
        digits = "".join(ch for ch in p.stem if ch.isdigit())
        snap = digits or None
    if not p.exists():
        raise ReadError(f"{p}: no such file")
    c = _table(p, 8)
    pairs = c[:, :2].astype(np.int64)
    if len(pairs) and (pairs.min() < 0 or np.any(c[:, :2] != pairs)):
        bad = int(np.flatnonzero((c[:, :2] < 0).any(1) | (c[:, :2] != pairs).any(1))[0])
        raise _err(p, bad + 1, f"particle indices {c[bad, :2].tolist()} are not non-negative integers")
    folder = p.parent
    out = Snapshot(
        n_particles=int(pairs.max()) + 1 if len(pairs) else 0,
        pairs=pairs,
        mobilized=c[:, 4] > 0,
        f_n=c[:, 5],
        f_t=c[:, 6] + c[:, 7],
    )
    pv = folder / f"PosVel{snap}.dat"
    if snap is not None and pv.exists():
        d = _table(pv, 7)
        out.n_particles = len(d)
        out.positions = d[:, :2]
        if len(pairs) and pairs.max() >= len(d):
            bad = int(np.flatnonzero(pairs.max(1) >= len(d))[0])
            raise _err(p, bad + 1, f"particle {pairs[bad].max()} >= {len(d)} particles in {pv.name}")
    pi = folder / "posinit.dat"
    if pi.exists():
        r = _table(pi, 4)[:, 3]
        if len(r) == out.n_particles:
            out.radii = r
    side = _parameter(folder / "Parameters_final.dat", "boxVec1x")
    if side is not None and out.positions is not None:
        dr = out.positions[pairs[:, 1]] - out.positions[pairs[:, 0]]
        reach = out.radii[pairs].sum(1) if out.radii is not None else 2.0
        d = dr - c[:, 2:4] * np.reshape(reach, (-1, 1))  # lattice vectors (+ overlaps)
        ny = np.rint(d[:, 1] / side)
        cross = ny != 0
        offset = 0.0
        if cross.any():  # x shift of the image across the y boundary, circular mean
            ang = 2 * np.pi * np.mod(ny[cross] * d[cross, 0], side) / side
            offset = float(np.angle(np.exp(1j * ang).mean())) * side / (2 * np.pi)
        out.box = np.array([[side, offset], [0.0, side]])
        out.branch = minimum_image(dr, out.box)
    return out


def _parameter(path, name):
    if not os.path.exists(path):
        return None
    with open(path) as fh:
        for line in fh:
            t = line.split()
            if len(t) == 2 and t[0] == name:
                try:
                    return float(t[1])
                except ValueError:
                    return None
    return None
