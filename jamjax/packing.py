"""Bidisperse disk packings: radii, masses, box side from phi, random configurations."""

from __future__ import annotations

import dataclasses

import numpy as np

from jamjax.errors import InputError

SIZE_RATIO = 1.4
D_SMALL = 1.0


def _check_n(n) -> int:
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool):
        raise InputError(f"n = {n!r}: the number of disks must be an integer")
    if n < 2:
        raise InputError(f"n = {n}: need at least 2 disks")
    return int(n)


def _check_phi(phi) -> float:
    phi = float(phi)
    if not (0.0 < phi < 1.0):
        raise InputError(f"phi = {phi}: the packing fraction must lie in (0, 1)")
    return phi


def bidisperse_radii(n: int, ratio: float = SIZE_RATIO, d_small: float = D_SMALL) -> np.ndarray:
    """Radii (n,) of a 50:50 mixture: the first ceil(n/2) small (d_small/2), the rest large.

    For odd n the extra disk is small.
    """
    n = _check_n(n)
    if ratio <= 0 or d_small <= 0:
        raise InputError(f"ratio = {ratio}, d_small = {d_small}: sizes must be positive")
    n_small = (n + 1) // 2
    r = np.full(n, 0.5 * d_small * ratio)
    r[:n_small] = 0.5 * d_small
    return r


def packing_fraction(radii: np.ndarray, side: float) -> float:
    return float(np.sum(np.pi * np.asarray(radii) ** 2) / side**2)


def box_side(radii: np.ndarray, phi: float) -> float:
    """L such that sum(pi r^2) / L^2 = phi."""
    phi = _check_phi(phi)
    return float(np.sqrt(np.sum(np.pi * np.asarray(radii) ** 2) / phi))


def masses(radii) -> np.ndarray:
    """m = pi r^2 (2D disc, areal density 1)."""
    return np.pi * np.asarray(radii) ** 2


def moments_of_inertia(radii) -> np.ndarray:
    """I = m r^2 / 2 (solid disc)."""
    r = np.asarray(radii)
    return 0.5 * masses(r) * r**2


@dataclasses.dataclass(frozen=True)
class Packing:
    """One configuration in the sheared cell (NumPy, host side).

    Attributes:
      radii: (N,) disk radii.
      side: box side L.
      positions: (N, 2) fractional coordinates in [0, 1).
      tilt: cell tilt g in [-1/2, 1/2].
      strain: accumulated strain.
    """

    radii: np.ndarray
    side: float
    positions: np.ndarray
    tilt: float = 0.0
    strain: float = 0.0

    def __post_init__(self):
        r = np.asarray(self.radii, dtype=np.float64)
        s = np.asarray(self.positions, dtype=np.float64)
        if r.ndim != 1 or s.shape != (r.shape[0], 2):
            raise InputError(
                f"positions shape {s.shape} does not match radii shape {r.shape}: expected (N, 2) and (N,)"
            )
        if np.any(r <= 0):
            raise InputError(f"radii must be positive; min radius is {r.min()}")
        if not self.side > 0:
            raise InputError(f"side = {self.side}: the box side must be positive")
        if abs(self.tilt) > 0.5 + 1e-12:
            raise InputError(f"tilt = {self.tilt}: remap the cell to |tilt| <= 1/2 first")
        object.__setattr__(self, "radii", r)
        object.__setattr__(self, "positions", s)

    @property
    def n(self) -> int:
        return self.radii.shape[0]

    @property
    def phi(self) -> float:
        return packing_fraction(self.radii, self.side)

    def cartesian(self) -> np.ndarray:
        s = self.positions
        return np.stack([self.side * (s[:, 0] + self.tilt * s[:, 1]), self.side * s[:, 1]], -1)

    @staticmethod
    def from_cartesian(radii, side, x, tilt=0.0, strain=0.0) -> "Packing":
        x = np.asarray(x, dtype=np.float64)
        sy = x[:, 1] / side
        sx = x[:, 0] / side - tilt * sy
        return Packing(radii, side, np.mod(np.stack([sx, sy], -1), 1.0), tilt, strain)


def random_packing(n: int, phi: float, seed: int = 0, ratio: float = SIZE_RATIO) -> Packing:
    """Uniformly random positions (overlapping) of a 50:50 bidisperse mixture at ``phi``."""
    radii = bidisperse_radii(n, ratio)
    side = box_side(radii, phi)
    rng = np.random.default_rng(seed)
    return Packing(radii, side, rng.random((radii.shape[0], 2)))


SORT_MIN_N = 4096  # from this N on, random DEM starts are spatially ordered (see spatial_order)


def spatial_order(positions, radii) -> np.ndarray:
    """A permutation (N,) that puts the particles of each radius in Morton (Z-curve) order of
    their fractional ``positions`` (N, 2) in [0, 1), keeping every radius at its index
    (``radii[order] == radii``): neighbours in space become neighbours in memory, so the DEM's
    partner reads stay in cache at large N (as LAMMPS ``atom_modify sort``)."""
    s = np.mod(np.asarray(positions, np.float64), 1.0)
    r = np.asarray(radii)
    bits = max(1, int(np.ceil(np.log2(max(2.0, np.sqrt(len(r)))))))  # about one cell per particle
    c = np.minimum((s * (1 << bits)).astype(np.int64), (1 << bits) - 1)
    code = np.zeros(len(r), np.int64)
    for b in range(bits):
        code |= ((c[:, 0] >> b) & 1) << (2 * b) | ((c[:, 1] >> b) & 1) << (2 * b + 1)
    order = np.arange(len(r))
    for value in np.unique(r):
        idx = np.flatnonzero(r == value)
        order[idx] = idx[np.argsort(code[idx], kind="stable")]
    return order


def ordered(p: Packing, min_n: int = SORT_MIN_N) -> Packing:
    """``p`` with its particles in :func:`spatial_order` when N >= ``min_n`` (else ``p``)."""
    if p.n < min_n:
        return p
    o = spatial_order(p.positions, p.radii)
    return dataclasses.replace(p, positions=p.positions[o])
