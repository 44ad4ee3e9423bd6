"""Minimisation of frictionless soft-disk packings: FIRE (jax or numba), L-BFGS, AQS strain paths.

Build a minimiser once, use it many times::

    mz = minimize.Minimizer(radii, f_tol=1e-12, engine="numba")
    res = mz.minimize(x, sides, tilts)            # a batch (B, N, 2) -> MinimizeResult
    paths = minimize.shear_paths(mz, s, side, tilts, strains, dg, steps)   # AQS, each sample on its own

Modules: :mod:`~jamjax.minimize.result` (MinimizeResult), :mod:`~jamjax.minimize.minimizer`
(Minimizer: settings, engine, backend chosen once), :mod:`~jamjax.minimize.backends` (JaxFire,
NumbaFire, Lbfgs: the host loops), :mod:`~jamjax.minimize.fire` (FIRE in a ``lax.while_loop``,
``DEFAULTS``), :mod:`~jamjax.minimize.fire_kernel`, :mod:`~jamjax.minimize._fire_numba` and
:mod:`~jamjax.minimize._fire_forces` (the numba FIRE engine and its forces), :mod:`~jamjax.minimize.lbfgs` (optax L-BFGS), :mod:`~jamjax.minimize.paths` (AQS
paths of a batch, each sample on its own host loop).
"""

from jamjax.minimize.fire import DEFAULTS, FireDefaults, FireState
from jamjax.minimize.minimizer import Minimizer
from jamjax.minimize.paths import Paths, shear_paths
from jamjax.minimize.result import MinimizeResult

__all__ = ["DEFAULTS", "FireDefaults", "FireState", "MinimizeResult", "Minimizer", "Paths", "shear_paths"]
