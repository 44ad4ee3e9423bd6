"""Differentiable short DEM runs: an affine strain step and n time steps on a fixed contact list.

:func:`rollout` is a pure function of (params, particles, state): ``jax.grad`` reaches every
number of :class:`DEMParams` (kn, kt, gn, gt, mu, eta, dt) and the float arrays of the initial
:class:`DEMState` (position, velocity, omega, the tangential history). It does what
``Simulator.shear(states, 1, dg, n_steps)`` does (affine step, LAMMPS-style setup forces, n time
steps; the simulator rebuilds its list where the sheared skin test asks), except that the
candidate list is built **once**, after the affine step, and never rebuilt: the run is a fixed
sequence of operations that ``lax.scan`` can differentiate in reverse mode. While no particle moves more than skin/2 the fixed list holds every pair that can
touch, and the result equals the simulator's to round-off.

Where the gradient is the derivative. The map from inputs to the final state is piecewise smooth:
each force evaluation takes one branch of each ``jnp.where`` of the force law (touching or not;
sticking or sliding; zero or non-zero history), and ``jax.grad`` returns the derivative of the
branches taken. It is the true derivative wherever no evaluation sits on a switch, and it agrees
with finite differences whose step does not push an evaluation across one. The switches are
contacts forming or breaking (r = R_i + R_j: the normal dashpot makes the force jump there, so a
contact forming one step earlier or later is a jump of the result, not a kink), stick/slide
switches (|F_t| = mu F_n), a remap of the cell (|tilt| crossing 1/2; the forces are continuous
there and d tilt/d dg = 1 on both sides) and a stale list (a pair missing from the fixed list
could have touched). :class:`Events` counts them along the run so a caller knows whether the
gradient it got is a derivative. What is returned on a branch: while every contact sticks, mu
enters only the sliding test, so d/dmu is exactly 0; on a sliding contact |F_t| = mu F_n (the
history rescaled onto the cone) and d/dmu is that branch's; a pair that does not touch contributes
exactly 0 to every gradient (also of its kn, gn); jnp.round in the minimum image and the remap
contributes 0.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp

from jamjax.cell import min_image, shear_cell
from jamjax.dem import contacts as dc
from jamjax.dem import integrate as ig
from jamjax.dem.forces import SlotForces, slot_forces
from jamjax.dem.params import NUMBERS, DEMParams
from jamjax.dem.state import DEMState, Status
from jamjax.errors import InputError

ALL_PAIRS = dc.Grid(0, 0, 0)
"""The grid of an all-pairs candidate search (the default; fine below a few hundred disks)."""

STATE_FIELDS = ("position", "velocity", "omega")


class Events(NamedTuple):
    """Non-smooth events met by one :func:`rollout`, each of shape () (add (B,) under vmap).

    Counts are over force evaluations (the setup after the affine step, then one per time step)
    and contact slots; the first is relative to the input state's geometry.

    formed, broken: int, a candidate pair started or stopped touching.
    slipped, stuck: int, a touching contact went from sticking to sliding, or back.
    sliding: int, (contact, evaluation) pairs on the sliding branch (d/dmu is non-zero only if > 0).
    remapped: bool, the affine step crossed |tilt| = 1/2 (harmless for the forces).
    stale: bool, a particle moved more than skin/2 from where the list was built: a pair missing
      from the fixed list may have touched, and the run is no longer the simulator's.
    overflow: bool, the one rebuild ran out of slots (``OVERFLOW`` or ``LOST_CONTACT``); the
      result is wrong: give the state a larger contact capacity.
    min_gap: float, the smallest |r - (R_i + R_j)| of a candidate pair over the run (length): how
      far the nearest contact came to forming or breaking.
    min_slip: float, the smallest |F_t trial - mu F_n| / (mu F_n) of a touching contact over the
      run (inf if none, or frictionless): how close a contact came to a stick/slide switch.
    """

    formed: jax.Array
    broken: jax.Array
    slipped: jax.Array
    stuck: jax.Array
    sliding: jax.Array
    remapped: jax.Array
    stale: jax.Array
    overflow: jax.Array
    min_gap: jax.Array
    min_slip: jax.Array

    @property
    def smooth(self) -> jax.Array:
        """() bool: no contact formed or broke, no stick/slide switch, no stale list, no overflow
        (the gradient is the derivative of the rollout; a remap is allowed)."""
        return (
            (self.formed == 0)
            & (self.broken == 0)
            & (self.slipped == 0)
            & (self.stuck == 0)
            & ~self.stale
            & ~self.overflow
        )


def _slots(p: DEMParams, q: ig.Particles, state: DEMState, update: bool) -> tuple[SlotForces, jax.Array, jax.Array]:
    """The force law on every slot of the list, flattened to (N K,): (SlotForces, dx, dy)."""
    cl = state.contacts
    n, k = cl.partner.shape
    pf = cl.partner.reshape(n * k)
    i = jnp.repeat(jnp.arange(n, dtype=jnp.int32), k)
    valid = pf < n
    pj = jnp.minimum(pf, n - 1)
    s = state.position
    dx, dy = min_image(s[i] - s[pj], state.cell.side, state.cell.tilt)
    mi, mj = q.mass[i], q.mass_ext[pf]
    v = state.velocity
    args = (dx, dy, valid, q.radius[i], q.radius_ext[pf], mi * mj / (mi + mj), v[i, 0], v[i, 1], v[pj, 0], v[pj, 1])
    if p.frictional:
        w = state.omega
        out = slot_forces(p, *args, w[i], w[pj], cl.history.reshape(n * k, 2), p.dt, update)
    else:
        out = slot_forces(p, *args)
    return out, dx, dy


class _Flags(NamedTuple):
    touch: jax.Array  # (N K,) bool
    slide: jax.Array  # (N K,) bool
    gap: jax.Array  # () smallest |r - R_i - R_j| over candidate slots
    slip: jax.Array  # () smallest |F_t trial - mu F_n| / (mu F_n) over touching slots


def _flags(p: DEMParams, q: ig.Particles, state: DEMState, update: bool) -> _Flags:
    """Which branch every slot takes in one force evaluation, and how far from the switches (no
    gradient flows). The trial tangential force comes from the same law with an infinite
    friction coefficient (1e300: nothing slides), so ``slide`` is the law's own test
    ``|F_t trial| > mu F_n``, including a contact without history (its force is then 0)."""
    p, state = jax.lax.stop_gradient((p, state))
    out, dx, dy = _slots(dataclasses.replace(p, mu=jnp.asarray(1e300)), q, state, update)
    n = state.position.shape[0]
    pf = state.contacts.partner.reshape(-1)
    valid = pf < n
    radsum = jnp.repeat(q.radius, state.contacts.capacity) + q.radius_ext[pf]
    gap = jnp.min(jnp.where(valid, jnp.abs(jnp.sqrt(dx * dx + dy * dy) - radsum), jnp.inf))
    if not p.frictional:
        return _Flags(out.touch, jnp.zeros_like(out.touch), gap, jnp.asarray(jnp.inf))
    cap = p.mu * out.fn_mag
    slide = out.touch & (out.ft_mag > cap)
    rel = jnp.abs(out.ft_mag - cap) / jnp.where(cap > 0, cap, 1.0)
    slip = jnp.min(jnp.where(out.touch & (cap > 0), rel, jnp.inf))
    return _Flags(out.touch, slide, gap, slip)


def _count(before: _Flags, after: _Flags) -> dict:
    both = before.touch & after.touch
    i32 = lambda b: jnp.sum(b).astype(jnp.int32)  # noqa: E731
    return dict(
        formed=i32(after.touch & ~before.touch),
        broken=i32(before.touch & ~after.touch),
        slipped=i32(both & after.slide & ~before.slide),
        stuck=i32(both & before.slide & ~after.slide),
        sliding=i32(after.slide),
    )


def _add(a: dict, b: dict) -> dict:
    return {k: a[k] + b[k] for k in a}


def rollout(
    p: DEMParams, q: ig.Particles, state: DEMState, n_steps: int, dg=0.0, grid: dc.Grid = ALL_PAIRS
) -> tuple[DEMState, Events]:
    """Affine strain step ``dg``, then ``n_steps`` time steps, on a contact list built once.

    The steps are those of ``Simulator.shear(states, 1, dg, n_steps)``: the cell tilt grows by
    ``dg`` at fixed fractional positions (remapped past 1/2), the candidate list is rebuilt (the
    history carried over), setup forces (no history increment, Coulomb cap), then velocity-Verlet
    steps. The list is never rebuilt after that, so the run is differentiable end to end
    (``lax.scan``, reverse mode; memory grows as n_steps states).

    Args:
      p: parameters with array leaves (``sim.params.arrays()``; or traced values).
      q: particle constants (``sim.particles``).
      state: one sample (no batch axis; ``jax.vmap`` for a batch) whose contact capacity K fits
        the candidates after the strain step (``Events.overflow`` says if not).
      n_steps: static int >= 0.
      dg: strain step (dimensionless; a number or a traced scalar).
      grid: the static candidate-search grid (:data:`ALL_PAIRS`, or ``contacts.make_grid``).
    Returns:
      ``(state, events)``: the final state (forces of the last step) and the :class:`Events`.
    """
    n_steps = int(n_steps)
    if n_steps < 0:
        raise InputError(f"n_steps = {n_steps}: must be >= 0")
    if state.position.ndim != 2:
        raise InputError(
            f"state.position shape {state.position.shape}: rollout takes one sample (N, 2); use jax.vmap for a batch"
        )
    cell, s = shear_cell(state.cell, state.position, dg)
    remapped = jnp.round(state.cell.tilt + dg) != 0
    st = ig.rebuild(p, q, grid, dataclasses.replace(state, position=s, cell=cell))
    overflow = (st.status & int(Status.OVERFLOW | Status.LOST_CONTACT)) != 0
    before = _flags(p, q, dataclasses.replace(state, contacts=st.contacts), False)
    flags = _flags(p, q, st, False)
    counts = _count(before, flags)
    gap = jnp.minimum(before.gap, flags.gap)
    slip = jnp.minimum(before.slip, flags.slip)
    st = ig.forces(p, q, st, False)

    def body(carry, _):
        st, prev, counts, gap, slip, stale = carry
        mid = ig.drift(p, ig.kick(p, q, st))
        now = _flags(p, q, mid, True)
        stale = stale | ig.need_rebuild(p, jax.lax.stop_gradient(mid))
        st = ig.kick(p, q, ig.forces(p, q, mid, True))
        st = dataclasses.replace(st, step=st.step + 1)
        margins = jnp.minimum(gap, now.gap), jnp.minimum(slip, now.slip)
        return (st, now, _add(counts, _count(prev, now)), *margins, stale), None

    carry = (st, flags, counts, gap, slip, jnp.bool_(False))
    (st, _, counts, gap, slip, stale), _ = jax.lax.scan(body, carry, None, length=n_steps)
    return ig.finite(st), Events(
        **counts, remapped=remapped, stale=stale, overflow=overflow, min_gap=gap, min_slip=slip
    )


def stress(p: DEMParams, q: ig.Particles, state: DEMState) -> tuple[jax.Array, jax.Array]:
    """Contact pressure and shear stress of one sample, differentiable: ``(P, tau)``, each ().

    W = sum over touching pairs of r_ij (x) f_ij (r_ij = x_i - x_j, f_ij the contact force on i,
    tangential part included), V = L^2: P = tr(W) / (2V), tau = -W_yx / V (> 0 when the sample
    resists the shear x += gamma y). The forces are those of a setup at this state (stored
    history, current velocities, no increment): what ``contact_forces`` tabulates.
    """
    out, dx, dy = _slots(p, q, state, False)
    area = state.cell.side * state.cell.side
    pressure = jnp.sum(dx * out.fx + dy * out.fy) / (2.0 * area)
    shear_stress = -jnp.sum(dy * out.fx) / area
    return pressure, shear_stress


def stress_after(n_steps: int, dg=0.0, component: str = "pressure", grid: dc.Grid = ALL_PAIRS) -> Callable:
    """An observable for :func:`gradient`: ``f(p, q, state) -> (value, events)``, the
    ``component`` (``"pressure"`` or ``"shear_stress"``) of :func:`stress` after
    :func:`rollout` ``(p, q, state, n_steps, dg)``."""
    if component not in ("pressure", "shear_stress"):
        raise InputError(f"component = {component!r}: expected 'pressure' or 'shear_stress'")
    which = 0 if component == "pressure" else 1

    def observable(p, q, state):
        final, events = rollout(p, q, state, n_steps, dg, grid)
        return stress(p, q, final)[which], events

    return observable


def gradient(observable: Callable, names: Sequence[str]) -> Callable:
    """``grad_fn(p, q, state) -> (value, aux, grads)`` for ``observable(p, q, state) -> (value, aux)``.

    ``names``: parameters of :class:`DEMParams` (``"kn"``, ``"mu"``, ``"gn"``, ``"gt"``,
    ``"eta"``, ...) and/or initial-state arrays (``"position"`` (N, 2), fractional: the gradient
    is d/ds, ``"velocity"`` (N, 2), ``"omega"`` (N,)). ``grads`` maps each name to the derivative
    of ``value`` (a scalar) with respect to it, the shape of that entry. ``grad_fn`` is pure; jit it
    once and call it with new values without recompiling. Check ``aux`` (:class:`Events` for
    :func:`stress_after`) before trusting a gradient: see the module docstring.
    """
    names = tuple(names)
    bad = [nm for nm in names if nm not in NUMBERS + STATE_FIELDS]
    if bad or not names:
        raise InputError(f"names = {list(names)!r}: expected one or more of {list(NUMBERS + STATE_FIELDS)}")

    def grad_fn(p: DEMParams, q: ig.Particles, state: DEMState):
        if "omega" in names and state.omega is None:
            raise InputError("names holds 'omega' but the state has none (a frictionless model): drop it")
        vals = {nm: jnp.asarray(getattr(p if nm in NUMBERS else state, nm), jnp.float64) for nm in names}

        def f(vals):
            pp = dataclasses.replace(p, **{k: v for k, v in vals.items() if k in NUMBERS})
            ss = dataclasses.replace(state, **{k: v for k, v in vals.items() if k in STATE_FIELDS})
            return observable(pp, q, ss)

        (value, aux), grads = jax.value_and_grad(f, has_aux=True)(vals)
        return value, aux, grads

    return grad_fn
