"""The sheared periodic cell (Lees-Edwards boundaries as a tilted box).

Box matrix ``B(g) = [[L, g L], [0, L]]``; particles live at fractional coordinates ``s`` in
``[0, 1)^2`` with Cartesian ``x = B s``. An affine strain step keeps ``s`` and adds ``dg`` to the
tilt ``g``; the accumulated ``strain`` is kept apart from the tilt. Past ``g > 1/2`` the cell is
remapped to the same lattice with ``g - 1`` and ``s_x -> (s_x + s_y) mod 1`` (no particle moves),
so minimum image stays valid (``|g| <= 1/2``).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Cell:
    """A sheared square periodic cell.

    Attributes:
      side: L, box side (length units of the small diameter), scalar or (B,).
      tilt: g in [-1/2, 1/2], the cell tilt (x offset of the top edge over L), scalar or (B,).
      strain: accumulated shear strain gamma (not remapped), scalar or (B,).
    """

    side: jax.Array
    tilt: jax.Array
    strain: jax.Array

    @staticmethod
    def square(side, tilt=0.0, strain=None) -> "Cell":
        tilt = jnp.asarray(tilt, jnp.float64)
        strain = tilt if strain is None else jnp.asarray(strain, jnp.float64)
        return Cell(jnp.asarray(side, jnp.float64), tilt, strain)

    @property
    def box(self) -> jax.Array:
        """Box matrix B, shape (2, 2) (or (B, 2, 2) for a batch)."""
        return box_matrix(self.side, self.tilt)

    @property
    def area(self) -> jax.Array:
        return self.side * self.side


def box_matrix(side, tilt, xp=jnp) -> jax.Array:
    """``[[L, g L], [0, L]]`` for scalar or batched ``side``/``tilt`` (float64).

    ``xp``: the array module of this and the other functions here, ``jax.numpy`` (default) or
    ``numpy``: the same operations, the same bits up to the sign of a zero, except that NumPy's
    division is correctly rounded and XLA:CPU's by a scalar not always (:func:`to_fractional`;
    the host loops of the numba engines pass ``numpy`` and save JAX's dispatch of a dozen small
    operations a step)."""
    side = xp.asarray(side, xp.float64)
    tilt = xp.asarray(tilt, xp.float64)
    side, tilt = xp.broadcast_arrays(side, tilt)
    zero = xp.zeros_like(side)
    return xp.stack([xp.stack([side, tilt * side], -1), xp.stack([zero, side], -1)], -2)


def remap_fractional(s: jax.Array, tilt: jax.Array, xp=jnp):
    """Bring the tilt back to [-1/2, 1/2] by lattice-preserving remaps.

    Args:
      s: fractional positions, (N, 2) or batched (B, N, 2).
      tilt: cell tilt, scalar or (B,).
    Returns:
      ``(s, tilt)`` with the same Cartesian positions (mod the lattice) and |tilt| <= 1/2.
    """
    tilt = xp.asarray(tilt)
    s = xp.asarray(s)
    shift = xp.round(tilt)  # number of whole remaps: g -> g - k, s_x -> s_x + k s_y
    tilt = tilt - shift
    sx = xp.mod(s[..., 0] + shift[..., None] * s[..., 1], 1.0)
    return xp.stack([sx, s[..., 1]], -1), tilt


def shear_cell(cell: Cell, s: jax.Array, dg, xp=jnp) -> tuple[Cell, jax.Array]:
    """Affine shear step: strain and tilt grow by ``dg`` at fixed ``s``, then remap if needed.

    Works on one cell and s (N, 2) or on a batched cell (fields (B,)) and s (B, N, 2).
    """
    tilt = cell.tilt + dg
    s, tilt = remap_fractional(s, tilt, xp)
    return Cell(cell.side, tilt, cell.strain + dg), s


def min_image(ds, side, tilt):
    """Cartesian minimum-image separation ``(dx, dy)`` of fractional differences ``ds`` (..., 2).

    Valid for |tilt| <= 1/2 and separations below about L / (2 sqrt(1 + tilt^2)).
    """
    ds = ds - jnp.round(ds)
    return side * (ds[..., 0] + tilt * ds[..., 1]), side * ds[..., 1]


def displace(s, dx, side, tilt):
    """Fractional positions ``s`` (..., 2) moved by Cartesian displacements ``dx`` (..., 2),
    wrapped into [0, 1) (a value that rounds up to 1 becomes 0)."""
    dsy = dx[..., 1] / side
    dsx = dx[..., 0] / side - tilt * dsy
    s = jnp.mod(s + jnp.stack([dsx, dsy], -1), 1.0)
    return jnp.where(s >= 1.0, 0.0, s)


def to_cartesian(s, side, tilt, xp=jnp):
    """x = B s for fractional ``s`` (..., 2)."""
    s = xp.asarray(s)
    x = side * (s[..., 0] + tilt * s[..., 1])
    y = side * s[..., 1]
    return xp.stack([x, y], -1)


def to_fractional(x, side, tilt, wrap: bool = True, xp=jnp):
    """s = B^-1 x, wrapped into [0, 1) unless ``wrap=False``."""
    x = xp.asarray(x, xp.float64)
    sy = x[..., 1] / side
    sx = x[..., 0] / side - tilt * sy
    s = xp.stack([sx, sy], -1)
    return xp.mod(s, 1.0) if wrap else s
