"""Errors with messages that name the offending value and what to do about it."""

import numpy as np

FLOAT64_EPS = float(np.finfo(np.float64).eps)
FLOAT32_EPS = float(np.finfo(np.float32).eps)


class JamjaxError(Exception):
    """Base class of every error jamjax raises on purpose."""


class InputError(JamjaxError, ValueError):
    """A user-supplied value is impossible or unreachable; the message names it."""


class CoincidentError(InputError, ZeroDivisionError):
    """Two touching particles at one position: their contact force has no direction. Also a
    ``ZeroDivisionError``, what the numba FIRE engine raised for it before."""

    @classmethod
    def of(cls, sample: int, i: int, j: int, detail: str = "") -> "CoincidentError":
        """The error naming sample ``sample``'s particles i and j; ``detail`` follows "one position"."""
        return cls(
            f"sample {sample}: particles {i} and {j} touch at one position{detail}, where their contact force "
            "has no direction; separate them (a packing with a repeated position?)"
        )


class NonFiniteError(JamjaxError, FloatingPointError):
    """A computation produced NaN or infinity from finite inputs; the message says where."""


class CapacityError(JamjaxError, RuntimeError):
    """A fixed-size buffer (neighbour or contact list) kept overflowing after repeated growth."""


def check_tolerance(name: str, value: float, scale: float = 1.0, factor: float = 10.0) -> float:
    """Refuse a tolerance below ``factor * eps(float64) * scale``.

    ``scale`` is the size of the quantity the tolerance is compared against (for forces on
    harmonic disks with eps = 1 and unit diameters, about 1). Returns ``float(value)``.
    """
    value = float(value)
    floor = factor * FLOAT64_EPS * scale
    if not np.isfinite(value) or value <= 0:
        raise InputError(f"{name} = {value!r}: a tolerance must be a positive finite number")
    if value < floor:
        raise InputError(
            f"{name} = {value:g} is below what float64 can resolve here (about {floor:.1e} for a "
            f"quantity of size {scale:g}); use {name} >= {floor:.1e}"
        )
    return value


def check_threads(name: str, value: int) -> int:
    """Refuse more numba threads than this machine runs (``NUMBA_NUM_THREADS``); returns ``value``."""
    import numba

    limit = numba.config.NUMBA_NUM_THREADS
    if value > limit:
        raise InputError(
            f"{name} = {value}: this machine runs at most {limit} numba threads (NUMBA_NUM_THREADS); "
            "use fewer (0 in a scene: every core)"
        )
    return value
