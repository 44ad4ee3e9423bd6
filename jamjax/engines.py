"""Which engine runs: the one rule for ``"auto"``, its environment override, and the minimiser's swap.

Two engines run the same arithmetic: ``"jax"`` (the jitted pure functions, the reference, the only
path on an accelerator and for gradients) and ``"numba"`` (hand-written CPU kernels). Every place
that picks one (:func:`jamjax.dem.simulator`, :class:`jamjax.minimize.Minimizer`, the protocols'
``mechanics.engine``) calls :func:`resolve_engine`, which returns the engine and a sentence saying
why (logged by the protocols and recorded in summary.json).
"""

from __future__ import annotations

import os

from jamjax.errors import InputError

ENGINES = ("jax", "numba")
# what an engine runs: the DEM time loop, or a minimisation (FIRE; L-BFGS runs on jax only)
KINDS = ("dem", "minimize")
# the environment variable that overrides "auto", per kind
ENV = {"dem": "JAMJAX_DEM_ENGINE", "minimize": "JAMJAX_MINIMIZE_ENGINE"}
MINIMIZERS = ("fire", "lbfgs")


def _backend() -> str:
    import jax

    return jax.default_backend()


def resolve_engine(requested: str | None, *, kind: str, minimizer: str = "fire") -> tuple[str, str]:
    """``(engine, reason)``: the engine that runs ``kind`` (``"dem"`` or ``"minimize"``) for an
    ``engine = requested`` (``"jax"``, ``"numba"``, or ``"auto"`` / ``None``).

    ``"auto"``: the environment variable ``ENV[kind]`` (``JAMJAX_DEM_ENGINE``,
    ``JAMJAX_MINIMIZE_ENGINE``) if set, else ``"numba"`` where JAX runs on the CPU and ``"jax"`` on
    an accelerator (docs/performance.md). ``minimizer = "lbfgs"`` (``kind = "minimize"``) always
    runs on ``"jax"`` (optax L-BFGS has no numba engine), whatever was asked.
    """
    if kind not in KINDS:
        raise InputError(f"kind = {kind!r}: expected one of {', '.join(map(repr, KINDS))}")
    if minimizer not in MINIMIZERS:
        raise InputError(f"minimizer = {minimizer!r}: use 'fire' or 'lbfgs'")
    if requested not in (None, "auto") + ENGINES:
        raise InputError(f"engine = {requested!r}: expected one of {', '.join(map(repr, ('auto',) + ENGINES))}")
    if kind == "minimize" and minimizer == "lbfgs":
        return "jax", f"minimizer = 'lbfgs' runs on the jax engine (engine = {requested or 'auto'!r} not used)"
    if requested in ENGINES:
        return requested, f"engine = {requested!r} asked for"
    var = ENV[kind]
    env = os.environ.get(var, "")
    if env:
        if env not in ENGINES:
            raise InputError(f"{var} = {env!r}: expected one of {', '.join(map(repr, ENGINES))} (or unset)")
        return env, f"auto: {var} = {env!r}"
    backend = _backend()
    if backend == "cpu":
        return "numba", "auto: JAX runs on the CPU, so the numba kernels"
    return "jax", f"auto: JAX runs on {backend!r}, so the jitted JAX path"


def neighbor_builder(engine: str) -> str:
    """The neighbour-list builder of a resolved minimisation engine: the numba FIRE engine builds
    its half lists with the compiled cell search, the jax engine (FIRE or L-BFGS) with jax-md's."""
    return "numba" if engine == "numba" else "jax"
