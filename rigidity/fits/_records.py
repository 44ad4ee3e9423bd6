"""What every fit shares: :class:`FitError` and the frozen records with ``to_dict()``."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .._checks import RigidityError


class FitError(RigidityError):
    """The data cannot constrain the fit; the message says why and what to do."""


def _vector(name, value, n=None):
    a = np.asarray(value, dtype=np.float64)
    if a.ndim != 1:
        raise FitError(f"{name} has shape {a.shape}; expected a 1-d array")
    if n is not None and a.shape[0] != n:
        raise FitError(f"{name} has {a.shape[0]} values; expected {n} (one per point)")
    if not np.all(np.isfinite(a)):
        raise FitError(f"{name} holds {int(np.sum(~np.isfinite(a)))} non-finite values; drop them first")
    return a


class _Record:
    def to_dict(self) -> dict:
        """JSON-ready dict (NaN becomes None, arrays become lists)."""

        def clean(v):
            if isinstance(v, np.ndarray):
                return [clean(u) for u in v.tolist()]
            if isinstance(v, (list, tuple)):
                return [clean(u) for u in v]
            if isinstance(v, (float, np.floating)):
                return None if not math.isfinite(v) else float(v)
            if isinstance(v, np.integer):
                return int(v)
            if isinstance(v, _Record):
                return v.to_dict()
            return v

        return {f.name: clean(getattr(self, f.name)) for f in dataclasses.fields(self)}
