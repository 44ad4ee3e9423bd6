"""FIRE energy minimisation (Bitzek et al., PRL 97, 170201, 2006) in a ``lax.while_loop``.

A jax-md style pair: ``init_fn, apply_fn = fire(force_fn, ...)``; ``apply_fn(state, max_iterations,
**kwargs)`` iterates until ``max_i |F_i| < f_tol``, until ``state.it`` reaches ``max_iterations``,
or until a trial step would move some particle more than ``skin / 2`` from the positions the
neighbour list was built at (``state.stale``). A stale trial step is not taken: the host rebuilds
the list at ``state.x`` and calls ``apply_fn`` again, so no step ever uses a truncated list.
``kwargs`` (neighbour index, box, radii) are passed through to ``force_fn``. vmap-safe.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jamjax import fire_constants as fc


class FireDefaults(NamedTuple):
    """FIRE's default settings (Bitzek et al. 2006; time in the minimiser's units, unit masses): the one
    place they are written. :func:`fire`, :class:`jamjax.minimize.fire_kernel.FireKernel` and
    :class:`jamjax.minimize.Minimizer` take their defaults from :data:`DEFAULTS`."""

    f_tol: float = 1e-12
    dt_start: float = 0.1
    dt_max: float = 0.4
    n_min: int = fc.N_MIN
    f_inc: float = fc.F_INC
    f_dec: float = fc.F_DEC
    alpha_start: float = fc.ALPHA_START
    f_alpha: float = fc.F_ALPHA
    max_step: float = 0.1


DEFAULTS = FireDefaults()


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FireState:
    """FIRE state of one configuration.

    Attributes:
      x: (N, 2) Cartesian positions (unwrapped). v: (N, 2) velocities. f: (N, 2) forces at x.
      dt, alpha: scalars. n_pos: int, steps since the power last went negative.
      it: int, iterations taken. x_ref: (N, 2) positions at the last neighbour build.
      stale: bool, the last trial step would have left the skin.
    """

    x: jax.Array
    v: jax.Array
    f: jax.Array
    dt: jax.Array
    alpha: jax.Array
    n_pos: jax.Array
    it: jax.Array
    x_ref: jax.Array
    stale: jax.Array

    def max_force(self):
        return jnp.sqrt(jnp.max(jnp.sum(self.f * self.f, -1)))


def fire(
    force_fn,
    f_tol: float = DEFAULTS.f_tol,
    skin: float = jnp.inf,
    dt_start: float = DEFAULTS.dt_start,
    dt_max: float = DEFAULTS.dt_max,
    n_min: int = DEFAULTS.n_min,
    f_inc: float = DEFAULTS.f_inc,
    f_dec: float = DEFAULTS.f_dec,
    alpha_start: float = DEFAULTS.alpha_start,
    f_alpha: float = DEFAULTS.f_alpha,
    max_step: float = DEFAULTS.max_step,
):
    """Build ``(init_fn, apply_fn, converged_fn)``. Unit masses; time in the minimiser's own units.

    ``max_step`` caps the largest displacement of one step (as LAMMPS' ``dmax``), so that a step
    from a fresh neighbour list never leaves the skin (it must be below ``skin / 2``).
    """
    half_skin_sq = (0.5 * skin) ** 2
    if not max_step < 0.5 * skin:
        raise ValueError(f"max_step = {max_step} must be below skin / 2 = {0.5 * skin}")

    def init_fn(x, **kwargs) -> FireState:
        x = jnp.asarray(x, jnp.float64)
        f = force_fn(x, **kwargs)
        z = jnp.zeros((), jnp.int32)
        return FireState(
            x,
            jnp.zeros_like(x),
            f,
            jnp.asarray(dt_start, jnp.float64),
            jnp.asarray(alpha_start, jnp.float64),
            z,
            z,
            x,
            jnp.array(False),
        )

    def step(st: FireState, **kwargs) -> FireState:
        dx = st.dt * st.v + 0.5 * st.dt**2 * st.f
        biggest = jnp.sqrt(jnp.max(jnp.sum(dx * dx, -1)))
        x_new = st.x + dx * jnp.minimum(1.0, max_step / jnp.maximum(biggest, 1e-300))
        moved = jnp.max(jnp.sum((x_new - st.x_ref) ** 2, -1))
        stale = moved > half_skin_sq
        f_new = force_fn(x_new, **kwargs)
        v = st.v + 0.5 * st.dt * (st.f + f_new)
        # FIRE mixing and time-step control
        power = jnp.sum(f_new * v)
        vnorm = jnp.sqrt(jnp.sum(v * v))
        fnorm = jnp.sqrt(jnp.sum(f_new * f_new))
        v_mix = (1.0 - st.alpha) * v + st.alpha * f_new * vnorm / jnp.where(fnorm > 0, fnorm, 1.0)
        up = (power > 0) & (st.n_pos > n_min)
        dt = jnp.where(power > 0, jnp.where(up, jnp.minimum(st.dt * f_inc, dt_max), st.dt), st.dt * f_dec)
        alpha = jnp.where(power > 0, jnp.where(up, st.alpha * f_alpha, st.alpha), alpha_start)
        n_pos = jnp.where(power > 0, st.n_pos + 1, 0)
        v = jnp.where(power > 0, v_mix, jnp.zeros_like(v))
        keep = lambda a, b: jnp.where(stale, a, b)  # noqa: E731  (a stale trial step is not taken)
        return FireState(
            keep(st.x, x_new),
            keep(st.v, v),
            keep(st.f, f_new),
            keep(st.dt, dt),
            keep(st.alpha, alpha),
            keep(st.n_pos, n_pos),
            keep(st.it, st.it + 1),
            st.x_ref,
            stale,
        )

    def converged(st: FireState):
        return jnp.max(jnp.sum(st.f * st.f, -1)) < f_tol * f_tol

    def apply_fn(st: FireState, max_iterations, **kwargs) -> FireState:
        def cond(s):
            return (~converged(s)) & (~s.stale) & (s.it < max_iterations)

        return jax.lax.while_loop(cond, lambda s: step(s, **kwargs), st)

    return init_fn, apply_fn, converged
