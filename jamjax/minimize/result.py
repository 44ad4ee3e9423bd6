"""What every minimisation returns: :class:`MinimizeResult` (FIRE on either engine, L-BFGS)."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np


@dataclasses.dataclass(frozen=True)
class MinimizeResult:
    """x: (B, N, 2) relaxed positions; idx: the candidate pairs valid at x ((B, 2, P) half lists,
    or None for all pairs);
    max_force, iterations, converged: (B,) per sample."""

    x: jax.Array
    idx: jax.Array
    max_force: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
