"""Sizes of the fixed-shape buffers of a neighbour system, grown on overflow, never shrunk.

JAX needs static shapes, so a candidate list has fixed capacities (slots per particle, particles
per grid cell, pairs in a flat list). When a build or a chunk reports that one of them was too
small, the host grows it with :meth:`Capacities.grow` and redoes the work: a run never continues
on a truncated list. The DEM contact list (``K``, ``cell``, ``P``) and the frictionless half list
(``P``) share this object; a checkpoint stores :meth:`Capacities.as_dict` so that a resumed run
gets the same shapes (and the same compiled code) back.
"""

from __future__ import annotations

import math


class Capacities:
    """Named buffer sizes (ints) with one growth rule.

    ``Capacities(K=8, cell=12, P=0)``; ``caps["K"]``; ``caps.grow("K", need)``. ``growths``
    counts every enlargement (for profiling and the run summary).
    """

    def __init__(self, **sizes: int):
        self._sizes = {k: int(v) for k, v in sizes.items()}
        self.growths = 0

    def __getitem__(self, name: str) -> int:
        return self._sizes[name]

    def __contains__(self, name: str) -> bool:
        return name in self._sizes

    def size_for(self, need: float, *, factor: float = 1.25, add: float = 0.0, multiple: int = 1) -> int:
        """``ceil((factor * need + add) / multiple) * multiple``: room for ``need`` plus head room."""
        return int(math.ceil((factor * need + add) / multiple)) * multiple

    def fit(self, name: str, need: float, **rule) -> bool:
        """Grow ``name`` to :meth:`size_for` ``need`` if ``need`` exceeds it; True if it grew."""
        if need <= self._sizes[name]:
            return False
        self._sizes[name] = self.size_for(need, **rule)
        self.growths += 1
        return True

    def grow(self, name: str, need: float, *, min_step: int = 1, **rule) -> int:
        """After an overflow: at least ``min_step`` more, and room for ``need``. Returns the size."""
        self._sizes[name] = max(self._sizes[name] + min_step, self.size_for(need, **rule))
        self.growths += 1
        return self._sizes[name]

    def as_dict(self) -> dict[str, int]:
        return dict(self._sizes)

    def __repr__(self) -> str:
        return "Capacities(" + ", ".join(f"{k}={v}" for k, v in self._sizes.items()) + ")"
