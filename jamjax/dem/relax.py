"""FIRE on the DEM dynamics: relaxation to mechanical equilibrium over translations and rotations.

Each FIRE iteration is one DEM time step (:func:`jamjax.dem.integrate.step`: half kick, drift,
rebuild when needed, forces with the tangential springs integrated along the path exactly as in
a time step, viscous drag, half kick) at the sample's current FIRE time step, followed by the
FIRE update of Bitzek et al., PRL 97, 170201 (2006) on the generalised velocity
``V = (v_1, R_1 w_1, ..., v_N, R_N w_N)`` and force ``F = (F_1, T_1 / R_1, ...)`` (both in force
and velocity units, so translations and rotations mix on an equal footing):

- power ``P = F . V = sum_i F_i . v_i + T_i w_i``;
- ``P > 0``: ``V <- (1 - alpha) V + alpha |V| F / |F|``; after ``n_min`` such iterations in a
  row, ``dt <- min(f_inc dt, dt_max)`` and ``alpha <- f_alpha alpha``;
- ``P <= 0``: ``V <- 0``, ``dt <- f_dec dt``, ``alpha <- alpha_start``.

``dt_max`` is the DEM's dense-packing stability limit (:func:`jamjax.dem.params.time_step_limits`,
``dt_limit``): the adapted step never leaves the range where the time step is stable. No peer
code minimises with torques and tangential history (LAMMPS' minimisers ignore both).

:class:`FireParams` is the one definition of the FIRE constants; the numba engine
(:mod:`jamjax.dem.relax_kernel`) receives them as :meth:`FireParams.vector`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jamjax import fire_constants as fc
from jamjax.dem import contacts as dc
from jamjax.dem import integrate as ig
from jamjax.dem.params import DEMParams
from jamjax.dem.state import DEMState


@dataclasses.dataclass(frozen=True)
class FireParams:
    """FIRE constants (:mod:`jamjax.fire_constants`, Bitzek et al. 2006). ``dt_max`` in time units;
    ``drag``: the factor on the global viscous drag ``eta`` during FIRE (0: FIRE's mixing is the
    damping; the contact dashpots stay)."""

    dt_max: float
    n_min: int = fc.N_MIN
    f_inc: float = fc.F_INC
    f_dec: float = fc.F_DEC
    alpha_start: float = fc.ALPHA_START
    f_alpha: float = fc.F_ALPHA
    drag: float = 0.0

    FIELDS = ("dt_max", "n_min", "f_inc", "f_dec", "alpha_start", "f_alpha", "drag")

    def vector(self) -> np.ndarray:
        """The constants as a float64 vector in :data:`FIELDS` order (the numba kernel's input)."""
        return np.array([float(getattr(self, k)) for k in self.FIELDS])


class FireState(NamedTuple):
    """Per-sample FIRE state: time step ``dt``, mixing ``alpha``, iterations ``n_pos`` since the
    last uphill step; each (B,) for a batch."""

    dt: jax.Array
    alpha: jax.Array
    n_pos: jax.Array


def fire_start(dt0, fp: FireParams, batch: int) -> FireState:
    """The state at the start of a relaxation: ``dt = dt0`` (the DEM time step), ``alpha_start``."""
    return FireState(
        jnp.full(batch, float(dt0), jnp.float64),
        jnp.full(batch, fp.alpha_start, jnp.float64),
        jnp.zeros(batch, jnp.int64),
    )


def fire_update(fp: FireParams, q: ig.Particles, state: DEMState, fs: FireState):
    """The FIRE velocity mixing and step adaptation after one time step (one sample)."""
    fr = state.omega is not None
    v, f = state.velocity, state.force
    power = jnp.sum(f * v)
    vsq = jnp.sum(v * v)
    fsq = jnp.sum(f * f)
    if fr:
        r = q.radius
        power = power + jnp.sum(state.torque * state.omega)
        vsq = vsq + jnp.sum((r * state.omega) ** 2)
        fsq = fsq + jnp.sum((state.torque / r) ** 2)
    a = fs.alpha
    scale = jnp.where(fsq > 0, a * jnp.sqrt(vsq) / jnp.sqrt(jnp.where(fsq > 0, fsq, 1.0)), 0.0)
    up = power > 0
    v = jnp.where(up, (1.0 - a) * v + scale * f, 0.0)
    w = jnp.where(up, (1.0 - a) * state.omega + scale * state.torque / (q.radius * q.radius), 0.0) if fr else None
    n_pos = jnp.where(up, fs.n_pos + 1, 0)
    grow = up & (n_pos > fp.n_min)
    dt = jnp.where(up, jnp.where(grow, jnp.minimum(fs.dt * fp.f_inc, fp.dt_max), fs.dt), fs.dt * fp.f_dec)
    alpha = jnp.where(up, jnp.where(grow, a * fp.f_alpha, a), fp.alpha_start)
    return dataclasses.replace(state, velocity=v, omega=w), FireState(dt, alpha, n_pos)


def fire_step(p: DEMParams, fp: FireParams, q: ig.Particles, grid: dc.Grid, state: DEMState, fs: FireState):
    """One FIRE iteration of one sample: a DEM time step at ``fs.dt``, then :func:`fire_update`."""
    state = ig.step(dataclasses.replace(p, dt=fs.dt, eta=p.eta * fp.drag), q, grid, state)
    return fire_update(fp, q, state, fs)


def fire_chunk(p: DEMParams, fp: FireParams, q: ig.Particles, grid: dc.Grid, states: DEMState, fs: FireState, n):
    """``n`` FIRE iterations of every sample of a batch (samples one after the other, so that
    each keeps its own rebuild decisions); returns ``(states, fs)``. Not jitted."""

    def one(x, f):
        x, f = jax.lax.fori_loop(0, n, lambda _, c: fire_step(p, fp, q, grid, *c), (x, f))
        return ig.finite(x), f

    return jax.lax.map(lambda a: one(*a), (states, fs))


@functools.lru_cache(maxsize=None)
def compiled_fire(grid: dc.Grid, fp: FireParams):
    """:func:`fire_chunk` jitted for one grid and one set of FIRE constants:
    ``(p, q, states, fs, n) -> (states, fs)``."""
    return jax.jit(lambda p, q, states, fs, n: fire_chunk(p, fp, q, grid, states, fs, n))
