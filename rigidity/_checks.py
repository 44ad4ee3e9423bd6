"""Input checks shared by the analysis objects; messages name the value received."""

import numpy as np


class RigidityError(ValueError):
    """Bad input to a rigidity analysis; the message names the offending value."""


class NotComputedError(RuntimeError):
    """A result was read before ``compute`` was called."""


def array(name, value, shape, dtype=np.float64):
    """Return ``value`` as an array of ``dtype`` with ``shape`` (None entries are free)."""
    a = np.asarray(value)
    if a.ndim != len(shape) or any(s is not None and s != t for s, t in zip(shape, a.shape)):
        want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
        raise RigidityError(f"{name} has shape {a.shape}; expected {want}")
    if np.issubdtype(np.dtype(dtype), np.integer):
        if a.size and not np.issubdtype(a.dtype, np.integer):
            if not np.all(np.asarray(a) == np.round(a)):
                raise RigidityError(f"{name} must hold integers; got dtype {a.dtype}")
        return np.ascontiguousarray(a, dtype=dtype)
    a = np.ascontiguousarray(a, dtype=dtype)
    if a.size and not np.all(np.isfinite(a)):
        raise RigidityError(f"{name} holds non-finite values")
    return a


def edges(value, n_nodes):
    """(E, 2) int64 edge array with ends in [0, n_nodes) and no self loops."""
    e = array("edges", np.reshape(value, (-1, 2)) if np.size(value) == 0 else value, (None, 2), np.int64)
    if e.size:
        lo, hi = int(e.min()), int(e.max())
        if lo < 0 or hi >= n_nodes:
            bad = lo if lo < 0 else hi
            raise RigidityError(f"edge end {bad} is outside [0, {n_nodes}) for n_nodes = {n_nodes}")
        loops = np.flatnonzero(e[:, 0] == e[:, 1])
        if loops.size:
            raise RigidityError(f"edge {loops[0]} is a self loop ({e[loops[0], 0]}, {e[loops[0], 1]})")
    return e


def box(value):
    """(2, 2) upper-triangular box matrix [[Lx, xy], [0, Ly]], or None for an open system."""
    if value is None:
        return None
    b = array("box", value, (2, 2))
    if b[1, 0] != 0 or b[0, 0] <= 0 or b[1, 1] <= 0:
        raise RigidityError(f"box must be [[Lx, xy], [0, Ly]] with Lx, Ly > 0; got {b.tolist()}")
    return b


def box_matrix(side, tilt=0.0):
    """Box matrix ``[[L, g L], [0, L]]`` of a square cell of side ``L`` and tilt ``g``."""
    side = float(side)
    return np.array([[side, float(tilt) * side], [0.0, side]])


class Computed:
    """Mixin: ``self._need()`` raises until ``compute`` has run."""

    _done = False

    def _need(self):
        if not self._done:
            raise NotComputedError(f"{type(self).__name__}: call compute first")
