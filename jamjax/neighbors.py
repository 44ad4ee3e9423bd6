"""Dense candidate lists for batches of configurations in tilted periodic cells.

Two modes, chosen per scene (``auto`` picks by N, see :data:`ALL_PAIRS_BELOW`):

* all-pairs: the constant index of every other particle; never stale, never rebuilt;
* cell-list: jax-md's ``partition.neighbor_list`` (dense format, fractional coordinates,
  cutoff = 2 R_max + skin, always rebuilt when asked: staleness is tracked by the minimiser),
  compacted into a half list of pairs (2, P), each pair once, padded with N. The pair loop then
  touches each pair once instead of twice and skips the dense list's padding.
  ``builder = "numba"`` (the numba FIRE engine's lists) builds the same half lists (pairs within
  R_i + R_j + skin, sorted by i then j) with a compiled cell search (:mod:`jamjax._cells_numba`).
  What each choice buys is measured in docs/performance.md ("Measured choices").

After every (vmapped, jitted) rebuild the host checks jax-md's overflow and cell-size flags and
the pair count against the half-list capacity P; on any of them it reallocates with a larger
capacity (and cells sized for the current, possibly more tilted box) and rebuilds again. A list
is never handed out truncated.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jamjax.capacities import Capacities
from jamjax.cell import box_matrix
from jamjax.errors import CapacityError, InputError

# where the two cost the same (benchmarks/bench_neighbors.py; the figures: docs/performance.md, "Measured choices")
ALL_PAIRS_BELOW = 256


@dataclasses.dataclass
class NeighborStats:
    """Counts since construction: builds, reallocations (all causes) and their causes."""

    builds: int = 0
    reallocations: int = 0
    overflows: int = 0  # jax-md buffer overflow (neighbour or cell list)
    cell_resizes: int = 0  # jax-md cell_size_too_small: the box became smaller or more tilted
    pair_growths: int = 0  # the half list held fewer slots than pairs


class NeighborManager:
    """Owns the candidate list of a batch of B configurations of the same N disks.

    Args:
      radii: (N,) radii (the same for every sample).
      skin: extra distance beyond the largest contact distance 2 R_max.
      mode: ``"auto"``, ``"all-pairs"`` or ``"cell-list"``.
      capacity_multiplier: jax-md's head room on the measured occupancy; doubled on overflow.
      builder: ``"jax"`` (jax-md, jitted; default) or ``"numba"`` (compiled cell search on the
        host, NumPy lists; what the numba FIRE engine uses).
    """

    def __init__(
        self, radii, skin: float = 0.4, mode: str = "auto", capacity_multiplier: float = 1.25, builder: str = "jax"
    ):
        radii = np.asarray(radii, np.float64)
        self.n = radii.shape[0]
        if mode not in ("auto", "all-pairs", "cell-list"):
            raise InputError(f"neighbor mode {mode!r}: choose 'auto', 'all-pairs' or 'cell-list'")
        if mode == "auto":
            mode = "all-pairs" if self.n < ALL_PAIRS_BELOW else "cell-list"
        if not capacity_multiplier > 0:
            raise InputError(
                f"capacity_multiplier = {capacity_multiplier}: must be positive (1.25 is jax-md's default)"
            )
        if skin <= 0:
            raise InputError(f"skin = {skin}: the neighbour skin must be positive")
        if builder not in ("jax", "numba"):
            raise InputError(f"neighbor builder {builder!r}: choose 'jax' or 'numba'")
        self.mode = mode
        self.builder = builder
        self.skin = float(skin) if mode == "cell-list" else float("inf")
        self.r_cut = 2.0 * float(radii.max()) + float(skin)
        self._radii = jnp.asarray(radii)
        self.capacity_multiplier = float(capacity_multiplier)
        self.stats = NeighborStats()
        self._template = None
        self._fns = None
        self._update = None
        self._alloc = None  # (fractional positions, side) the template was allocated at
        self.capacities = Capacities(P=0)  # P: pairs of the half list; grown on overflow
        self._compact = None

    # -- cell-list internals -------------------------------------------------------------------
    def _allocate(self, s: np.ndarray, sides: np.ndarray):
        b = int(np.argmin(sides))
        self._allocate_at(np.asarray(s[b]), float(sides[b]))

    @property
    def pair_capacity(self) -> int:
        return self.capacities["P"]

    def _allocate_at(self, s_b: np.ndarray, side: float, count: bool = True):
        from jax_md import partition, space

        self._alloc = (np.array(s_b), float(side))
        box_alloc = box_matrix(side, 0.5)  # cells sized for the most tilted cell
        disp, _ = space.periodic_general(box_alloc, fractional_coordinates=True)
        side_min = side / np.sqrt(1.25)
        if side_min < 3.0 * self.r_cut:
            raise InputError(
                f"box side {side:.4g} is too small for a cell list with cutoff {self.r_cut:.4g}; "
                "use neighbor = 'all-pairs' for this scene"
            )
        self._fns = partition.neighbor_list(
            disp,
            box_alloc,
            self.r_cut,
            dr_threshold=0.0,
            capacity_multiplier=self.capacity_multiplier,
            fractional_coordinates=True,
            format=partition.Dense,
        )
        self._template = self._fns.allocate(jnp.asarray(s_b), box=box_alloc)
        fns, template = self._fns, self._template
        self._update = jax.jit(jax.vmap(lambda si, bi: fns.update(si, template, box=bi)))
        self.stats.reallocations += count

    def _compactor(self, capacity: int):
        n, radii, skin = self.n, self._radii, self.skin

        def compact(idx, s, box):
            i = jnp.broadcast_to(jnp.arange(n, dtype=idx.dtype)[:, None], idx.shape)
            # keep pairs within their own contact distance R_i + R_j plus the skin: a pair left
            # out cannot come into contact before some particle moves skin/2 (then we rebuild)
            j = jnp.minimum(idx, n - 1)
            ds = s[:, None, :] - s[j]
            ds = ds - jnp.round(ds)
            dr = jnp.einsum("ab,nmb->nma", box, ds)
            reach = radii[:, None] + radii[j] + skin
            keep = (idx < n) & (idx > i) & (jnp.sum(dr * dr, -1) < reach * reach)
            sel = jnp.nonzero(keep.ravel(), size=capacity, fill_value=idx.size)[0]
            pad = jnp.array([n], idx.dtype)
            half = jnp.stack([jnp.concatenate([i.ravel(), pad])[sel], jnp.concatenate([idx.ravel(), pad])[sel]])
            return half, jnp.sum(keep)

        return jax.jit(jax.vmap(compact))

    def state_dict(self) -> dict:
        """What a checkpoint needs to rebuild the same lists (same capacity, same cells) on resume."""
        d = {"capacity_multiplier": np.array(self.capacity_multiplier), "pair_capacity": np.array(self.pair_capacity)}
        if self._alloc is not None:
            d["alloc_positions"], d["alloc_side"] = self._alloc[0], np.array(self._alloc[1])
        return d

    def load_state_dict(self, d: dict):
        self.capacity_multiplier = float(d["capacity_multiplier"])
        self.capacities = Capacities(P=int(d["pair_capacity"]))
        self._compact = self._compactor(self.pair_capacity) if self.pair_capacity else None
        if self.mode == "cell-list" and "alloc_positions" in d:  # the same cells, not a new allocation
            self._allocate_at(np.asarray(d["alloc_positions"]), float(d["alloc_side"]), count=False)

    def build(self, x, sides, tilts) -> jax.Array | None:
        """Half pair lists (B, 2, P), or None in all-pairs mode, for Cartesian positions ``x``
        (B, N, 2) in the cells (sides (B,), tilts (B,))."""
        self.stats.builds += 1
        if self.mode == "all-pairs":
            return None
        if self.builder == "numba":
            return self._build_numba(x, sides, tilts)
        boxes = box_matrix(jnp.asarray(sides), jnp.asarray(tilts))
        s = jnp.mod(jnp.einsum("bij,bnj->bni", jnp.linalg.inv(boxes), x), 1.0)
        sides_np = np.asarray(sides, np.float64)
        if self._template is None:
            self._allocate(np.asarray(s), sides_np)
        for _ in range(20):
            nbrs = self._update(s, boxes)
            overflow = bool(jnp.any(nbrs.did_buffer_overflow))
            too_small = bool(jnp.any(nbrs.cell_size_too_small))
            if not (overflow or too_small):
                if self._compact is None:  # first build: size the half list from the real count
                    self._compact = self._compactor(int(nbrs.idx.shape[1] * nbrs.idx.shape[2]))
                    _, count = self._compact(nbrs.idx, s, boxes)
                    self.capacities = Capacities(P=int(int(jnp.max(count)) * self.capacity_multiplier) + 16)
                    self._compact = self._compactor(self.pair_capacity)
                half, count = self._compact(nbrs.idx, s, boxes)
                n_pairs = int(jnp.max(count))
                if n_pairs <= self.pair_capacity:
                    return half
                # more pairs than the half list holds: grow it (never truncate) and compact again
                self.capacities.grow("P", n_pairs, min_step=self.pair_capacity, add=16)
                self.stats.reallocations += 1
                self.stats.pair_growths += 1
                self._compact = self._compactor(self.pair_capacity)
                continue
            self.stats.overflows += overflow
            self.stats.cell_resizes += too_small
            if overflow:
                self.capacity_multiplier *= 2.0
            self._allocate(np.asarray(s), sides_np)
        raise CapacityError(
            f"neighbour list still overflowing after 20 reallocations ({self.capacities}, "
            f"capacity multiplier {self.capacity_multiplier:g}): the configuration is probably not physical"
        )

    def _build_numba(self, x, sides, tilts) -> np.ndarray:
        from jamjax import _cells_numba

        x = np.ascontiguousarray(x, np.float64)
        b = x.shape[0]
        sides = np.ascontiguousarray(np.broadcast_to(np.asarray(sides, np.float64), (b,)))
        tilts = np.ascontiguousarray(np.broadcast_to(np.asarray(tilts, np.float64), (b,)))
        side = float(sides.min())
        if side / np.sqrt(1.25) < 3.0 * self.r_cut:  # the jax builder's limit, kept for the same scenes
            raise InputError(
                f"box side {side:.4g} is too small for a cell list with cutoff {self.r_cut:.4g}; "
                "use neighbor = 'all-pairs' for this scene"
            )
        grid = np.array([_cells_numba.grid_shape(s, self.r_cut) for s in sides], np.int64).reshape(b, 2)
        radii = np.asarray(self._radii, np.float64)

        def half(cap):
            pairs = np.empty((b, 2, cap), np.int32)
            counts = _cells_numba.half_lists(x, sides, tilts, radii, self.skin, grid[:, 0], grid[:, 1], pairs)
            return pairs, int(counts.max(initial=0))

        if self.pair_capacity == 0:  # first build: size the half list from the real count, as the jax builder
            _, n_pairs = half(0)
            self.capacities = Capacities(P=int(n_pairs * self.capacity_multiplier) + 16)
        for _ in range(20):
            pairs, n_pairs = half(self.pair_capacity)
            if n_pairs <= self.pair_capacity:
                return pairs
            # more pairs than the half list holds: grow it (never truncate) and build again
            self.capacities.grow("P", n_pairs, min_step=self.pair_capacity, add=16)
            self.stats.reallocations += 1
            self.stats.pair_growths += 1
        raise CapacityError(f"half list still too short after 20 growths ({self.capacities})")
