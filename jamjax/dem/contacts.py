"""DEM contact state: candidate partners per particle with the tangential history of each pair.

Every particle ``i`` has K slots; slot ``k`` holds a partner index ``partner[i, k] > i`` (``N``
marks an empty slot; a half list: each pair is held once, by its lower index) and, for
frictional models, the history ``xi`` of the pair (i, partner). Slots are
sorted by partner index, so the state (and the order of every force sum) depends only on which
pairs are candidates, never on when the list was rebuilt: a rebuild changes no result bit.

Candidates are the pairs with ``r < R_i + R_j + skin``. The search bins fractional coordinates
into a grid whose cells are at least ``rc`` tall and ``1.5 rc`` wide (``rc = 2 R_max + skin``),
which covers every pair within ``rc`` in any cell with ``|tilt| <= 1/2``; small systems (fewer
than 3 cells a side) use all pairs. On a rebuild the history of every pair is looked up by its
partner index in the old slots and carried over; a pair that touched (non-zero history) and is
missing from the new list raises the ``lost`` flag, and a particle with more candidates than K (or
a grid cell with more particles than its capacity) raises ``overflow``: the host loop must then
grow the capacities and redo the chunk (see :meth:`jamjax.dem.Simulator.run`). A run never continues on a
truncated list.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jamjax.cell import min_image
from jamjax.errors import InputError


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ContactList:
    """Candidate partners and tangential history of one sample (add a leading (B,) when batched).

    Attributes:
      partner: (N, K) int32 partner indices j > i sorted ascending, ``N`` in empty slots.
      history: (N, K, 2) tangential displacement xi of pair (i, partner[i, k]), zero when the pair
        is not touching; ``None`` for frictionless models.
      reference: (N, 2) fractional positions at the last build (for the skin test).
      max_candidates: () int32, the largest candidate count of a particle at the last build.
      max_cell: () int32, the largest grid-cell occupancy at the last build (0 for all pairs).
      overflow: () bool, the last build ran out of slots or cell capacity (list truncated).
      lost: () bool, a touching pair's history found no slot at the last build.
      builds: () int32, number of builds so far (for profiling).
    """

    partner: jax.Array
    history: jax.Array | None
    reference: jax.Array
    max_candidates: jax.Array
    max_cell: jax.Array
    overflow: jax.Array
    lost: jax.Array
    builds: jax.Array

    @property
    def capacity(self) -> int:
        return self.partner.shape[-1]


class Grid(NamedTuple):
    """Static cell grid of the neighbour search: ``nx`` x ``ny`` cells of ``capacity`` particles
    (``nx = 0`` means all pairs)."""

    nx: int
    ny: int
    capacity: int


def cutoff(radii, skin: float) -> float:
    return float(2.0 * np.max(radii) + skin)


def make_grid(side: float, radii, skin: float, cell_capacity: int) -> Grid:
    """Grid for a box of side ``side`` valid at any tilt in [-1/2, 1/2]."""
    rc = cutoff(radii, skin)
    if rc >= side / 3.0:
        raise InputError(
            f"box side L = {side:.6g} is too small for the contact cutoff 2 R_max + skin = {rc:.6g}: "
            f"minimum image in a cell tilted up to 1/2 needs L > 3 * cutoff = {3 * rc:.6g}; use more "
            f"particles or a smaller skin"
        )
    nx = int(math.floor(side / (1.5 * rc)))
    ny = int(math.floor(side / rc))
    if nx < 3 or ny < 3:
        return Grid(0, 0, 0)
    return Grid(nx, ny, int(cell_capacity))


def _cell_index(s, grid: Grid):
    ix = jnp.clip(jnp.floor(s[:, 0] * grid.nx).astype(jnp.int32), 0, grid.nx - 1)
    iy = jnp.clip(jnp.floor(s[:, 1] * grid.ny).astype(jnp.int32), 0, grid.ny - 1)
    return ix, iy


def _candidates(s, grid: Grid):
    """(N, M) candidate indices (N = none) and the largest cell occupancy."""
    n = s.shape[0]
    if grid.nx == 0:
        cand = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32), (n, n))
        return cand, jnp.int32(0)
    ix, iy = _cell_index(s, grid)
    ncell = grid.nx * grid.ny
    cid = ix * grid.ny + iy
    order = jnp.argsort(cid).astype(jnp.int32)
    scid = cid[order]
    start = jnp.searchsorted(scid, jnp.arange(ncell, dtype=cid.dtype)).astype(jnp.int32)
    rank = jnp.arange(n, dtype=jnp.int32) - start[scid]
    cells = jnp.full((ncell, grid.capacity), n, jnp.int32).at[scid, rank].set(order, mode="drop")
    max_cell = jnp.max(rank) + 1
    off = jnp.array([-1, 0, 1], jnp.int32)
    jx = jnp.mod(ix[:, None, None] + off[None, :, None], grid.nx)
    jy = jnp.mod(iy[:, None, None] + off[None, None, :], grid.ny)
    ncid = (jx * grid.ny + jy).reshape(n, 9)
    cand = cells[ncid].reshape(n, 9 * grid.capacity)
    return cand, max_cell.astype(jnp.int32)


def build(s, side, tilt, radii, skin: float, grid: Grid, old: ContactList) -> ContactList:
    """Rebuild the candidate list at fractional positions ``s`` (N, 2), carrying the history.

    The new list has the capacity of ``old`` (K = ``old.partner.shape[1]``).
    """
    n = s.shape[0]
    k = old.partner.shape[1]
    cand, max_cell = _candidates(s, grid)
    idx = jnp.arange(n, dtype=jnp.int32)[:, None]
    cj = jnp.minimum(cand, n - 1)
    dx, dy = min_image(s[:, None, :] - s[cj], side, tilt)
    reach = radii[:, None] + radii[cj] + skin
    ok = (cand < n) & (cand > idx) & (dx * dx + dy * dy < reach * reach)
    key = jnp.where(ok, cand, n)
    count = jnp.sum(ok, axis=1)
    key = jnp.sort(key, axis=1)
    m = key.shape[1]
    if m < k:
        key = jnp.concatenate([key, jnp.full((n, k - m), n, jnp.int32)], axis=1)
    partner = key[:, :k].astype(jnp.int32)
    max_candidates = jnp.max(count).astype(jnp.int32)
    overflow = max_candidates > k
    if grid.nx:
        overflow = overflow | (max_cell > grid.capacity)
    history = None
    lost = jnp.bool_(False)
    if old.history is not None:
        match = (partner[:, :, None] == old.partner[:, None, :]) & (partner[:, :, None] < n)
        history = jnp.sum(jnp.where(match[..., None], old.history[:, None, :, :], 0.0), axis=2)
        # a touching pair (non-zero history) still within reach must have found its slot; one
        # that moved out of reach (a large affine step) has broken and is dropped, as in LAMMPS
        oj = jnp.minimum(old.partner, n - 1)
        odx, ody = min_image(s[:, None, :] - s[oj], side, tilt)
        oreach = radii[:, None] + radii[oj] + skin
        held = jnp.any(old.history != 0.0, axis=-1) & (old.partner < n) & (odx * odx + ody * ody < oreach * oreach)
        found = jnp.any(match, axis=1)
        lost = jnp.any(held & ~found)
    return ContactList(partner, history, s, max_candidates, max_cell, overflow, lost, old.builds + 1)


def empty(n: int, capacity: int, frictional: bool) -> ContactList:
    """An empty list of K = ``capacity`` slots (every slot free, no history)."""
    partner = jnp.full((n, capacity), n, jnp.int32)
    history = jnp.zeros((n, capacity, 2), jnp.float64) if frictional else None
    return ContactList(
        partner,
        history,
        jnp.zeros((n, 2), jnp.float64),
        jnp.int32(0),
        jnp.int32(0),
        jnp.bool_(False),
        jnp.bool_(False),
        jnp.int32(0),
    )


def resize(contacts: ContactList, capacity: int) -> ContactList:
    """The same list with K = ``capacity`` slots (padding with empty slots; never truncates)."""
    k = contacts.partner.shape[-1]
    if capacity < k:
        raise InputError(f"capacity = {capacity}: cannot shrink a contact list of {k} slots")
    if capacity == k:
        return contacts
    pad = capacity - k
    n = contacts.partner.shape[-2]
    lead = contacts.partner.shape[:-1]
    partner = jnp.concatenate([contacts.partner, jnp.full(lead + (pad,), n, jnp.int32)], -1)
    history = contacts.history
    if history is not None:
        history = jnp.concatenate([history, jnp.zeros(lead + (pad, 2), history.dtype)], -2)
    return dataclasses.replace(contacts, partner=partner, history=history)


def needs_rebuild(s, side, tilt, contacts: ContactList, skin: float, lim=None):
    """Some particle moved more than skin/2 since the last build (same cell); ``lim``: the limit on
    the squared displacement instead of (skin / 2)^2 (:func:`skin_lim`, a list kept across affine steps)."""
    dx, dy = min_image(s - contacts.reference, side, tilt)
    return jnp.max(dx * dx + dy * dy) > ((0.5 * skin) ** 2 if lim is None else lim)


def skin_lim(skin, tilt, built, rmax):
    """The skin test's limit of a list built at tilt ``built`` (NaN: unknown) in the cell now at
    ``tilt``: the rule of :func:`jamjax.dem.kernel.skin_lim` (docstring there) in jax.numpy,
    ((skin - 2 rmax d) / (1 + d) / 2)^2 with d = |tilt - built|, or -1 (rebuild) when that skin is
    not positive; exactly (skin / 2)^2 at d = 0 (``tests/test_dem_kept_lists.py`` checks the two)."""
    d = jnp.abs(tilt - built)
    s = (skin - 2.0 * rmax * d) / (1.0 + d)
    return jnp.where(s > 0.0, (0.5 * s) * (0.5 * s), -1.0)


def pair_history(contacts: ContactList) -> dict[tuple[int, int], np.ndarray]:
    """Host-side view: ``{(i, j): xi}`` of every slot with non-zero history (one sample)."""
    p = np.asarray(contacts.partner)
    h = np.asarray(contacts.history)
    out = {}
    for i, k in zip(*np.nonzero(np.any(h != 0, axis=-1))):
        out[(int(i), int(p[i, k]))] = h[i, k].copy()
    return out
