"""Frictional DEM (physics.md section 5): state, time step, jitted batched integration.

Build a simulator once, use it many times (jax-md style)::

    sim = dem.simulator(radii, side, dem.DEMParams(mu=1.0))
    state = sim.init(s, tilt=0.0)                 # one sample; setup forces included
    states = dem.stack([sim.init(s_b) for s_b in positions])   # a batch (B leading)
    states = sim.run(states, 1000)                # host loop of jitted, vmapped chunks
    states = sim.affine(states, dg)               # strain step + LAMMPS-style setup forces

The integrator is LAMMPS ``fix nve/sphere disc`` with ``fix viscous eta``: half kick of v and w,
drift, (rebuild of the candidate list when a particle moved more than skin/2), forces with the
half-step velocities (history increment and projection, Coulomb cap), viscous drag, second half
kick. ``setup`` recomputes the forces at the current state without the history increment but
with the Coulomb cap, as LAMMPS does at the start of every ``run`` (and after each affine step).

Per-sample status bits (``DEMState.status``): :data:`OVERFLOW` (transient: the host loop grows
the capacities and redoes the chunk), :data:`LOST_CONTACT` (a touching pair's history found no
slot; only possible with an overflow, handled the same way), :data:`NONFINITE` (positions,
velocities or forces stopped being finite: sticky, the sample is reported as failed).
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jamjax import dem_contacts as dc
from jamjax.cell import remap_fractional
from jamjax.dem_forces import ContactLaw, LawValues, slot_forces
from jamjax.errors import InputError
from jamjax.packing import masses, moments_of_inertia

OK = 0
OVERFLOW = 1
LOST_CONTACT = 2
NONFINITE = 4
STATUS_NAMES = {OK: "ok", OVERFLOW: "overflow", LOST_CONTACT: "lost-contact", NONFINITE: "nonfinite"}


def status_text(code: int) -> str:
    code = int(code)
    if code == 0:
        return "ok"
    return "+".join(name for bit, name in STATUS_NAMES.items() if bit and code & bit)


@dataclasses.dataclass(frozen=True)
class DEMParams:
    """DEM parameters (static, hashable). Units: length = small diameter, mass = areal density 1.

    Attributes:
      kn, kt: normal and tangential stiffness.
      gn, gt: normal and tangential damping rates (LAMMPS gamma_n, gamma_t; paper gt = gn / 2).
      mu: Coulomb friction coefficient.
      eta: global viscous drag on translations, F -= eta v (LAMMPS ``fix viscous``).
      dt: time step; 0 picks ``t_c / 50`` from the small-small contact time.
      frictional: carry rotations and tangential history (False: normal forces only).
      skin: neighbour skin (candidates within R_i + R_j + skin).
    """

    kn: float = 2.0
    kt: float = 2.0
    gn: float = 3.0
    gt: float = 1.5
    mu: float = 1.0
    eta: float = 3.0
    dt: float = 0.0
    frictional: bool = True
    skin: float = 0.3

    @property
    def law(self) -> ContactLaw:
        return ContactLaw(self.kn, self.kt, self.gn, self.gt, self.mu, self.frictional)


def contact_time(kn: float, gn: float, meff: float) -> float:
    """Duration of a linear spring-dashpot contact, ``pi / sqrt(kn/meff - (gn/2)^2)``."""
    w2 = kn / meff - 0.25 * gn * gn
    if w2 <= 0:
        raise InputError(
            f"kn/meff - (gn/2)^2 = {w2:.6g} <= 0 (kn = {kn}, gn = {gn}, meff = {meff:.6g}): the contact "
            f"is overdamped and has no contact time; lower gn below {2 * math.sqrt(kn / meff):.6g} or set dt")
    return math.pi / math.sqrt(w2)


def _verlet_radius(dt: float, w2: float, c: float) -> float:
    """Spectral radius of one velocity-Verlet step (damping on half-step velocity) of
    ``x'' = -w2 x - c v``; the state is (x, v_n, v_{n-1/2})."""
    # a_n = -w2 x_n - c u_n where u_n is the half-step velocity the force saw.
    # u' = v + dt/2 a; x' = x + dt u'; a' = -w2 x' - c u'; v' = u' + dt/2 a'
    h = 0.5 * dt
    m = np.zeros((3, 3))
    for col in range(3):
        e = np.zeros(3)
        e[col] = 1.0
        x, v, u = e
        a = -w2 * x - c * u
        u1 = v + h * a
        x1 = x + dt * u1
        a1 = -w2 * x1 - c * u1
        v1 = u1 + h * a1
        m[:, col] = (x1, v1, u1)
    return float(np.max(np.abs(np.linalg.eigvals(m))))


def _stable_limit(w2: float, c: float) -> float:
    lo, hi = 0.0, 4.0 / math.sqrt(w2) + (4.0 / c if c > 0 else 0.0)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if _verlet_radius(mid, w2, c) <= 1.0 + 1e-12:
            lo = mid
        else:
            hi = mid
    return lo


def time_step_limits(radii, params: DEMParams) -> dict:
    """Default time step and stability limit for these radii and parameters.

    The limit is where one velocity-Verlet step of the stiffest isolated contact, the small-small
    pair, stops being stable: normal mode ``w^2 = kn/meff``, damping ``gn + eta/m``; tangential
    mode (sticking, with rotations) ``w^2 = 3 kt/meff``, damping ``3 gt + eta/m`` (the factor 3 is
    1 + m R^2 / I for solid discs). A particle with z contacts has modes up to about sqrt(z) times
    faster, so dense packings need dt well under the limit; the default is ``t_c / 50``.
    Returns ``{"dt_default", "dt_limit", "contact_time"}``.
    """
    r = np.asarray(radii, np.float64)
    m_small = float(masses(r.min()))
    meff = 0.5 * m_small
    tc = contact_time(params.kn, params.gn, meff)
    limit = _stable_limit(params.kn / meff, params.gn + params.eta / m_small)
    if params.frictional and params.mu > 0:
        limit = min(limit, _stable_limit(3.0 * params.kt / meff, 3.0 * params.gt + params.eta / m_small))
    return {"dt_default": tc / 50.0, "dt_limit": limit, "contact_time": tc}


def choose_dt(radii, params: DEMParams) -> float:
    """``params.dt`` checked against the stability limit, or the default ``t_c / 50`` if 0."""
    lim = time_step_limits(radii, params)
    dt = float(params.dt)
    if dt == 0.0:
        return lim["dt_default"]
    if not (dt > 0 and math.isfinite(dt)):
        raise InputError(f"dt = {dt!r}: the time step must be positive (or 0 for the default)")
    if dt > lim["dt_limit"]:
        raise InputError(
            f"dt = {dt:.6g} is beyond the stability limit dt_max = {lim['dt_limit']:.6g} of the stiffest "
            f"contact (small-small, kn = {params.kn}, kt = {params.kt}, gn = {params.gn}, eta = {params.eta}); "
            f"use dt < {lim['dt_limit']:.6g} (default t_c/50 = {lim['dt_default']:.6g})")
    return dt


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DEMState:
    """One DEM sample (a batch has a leading (B,) on every field).

    Attributes:
      position: (N, 2) fractional coordinates in [0, 1)^2; Cartesian x = B(tilt) s.
      velocity: (N, 2) translational velocities (Cartesian).
      omega: (N,) angular velocities about z; None for frictionless models.
      force: (N, 2) total force of the last evaluation (contacts + viscous drag).
      torque: (N,) torque of the last evaluation; None for frictionless models.
      side: () box side L.
      tilt: () cell tilt g in [-1/2, 1/2].
      strain: () accumulated affine strain.
      contacts: the candidate list and history (:class:`jamjax.dem_contacts.ContactList`).
      step: () int64 number of time steps taken.
      status: () int32 status bits (OK, OVERFLOW, LOST_CONTACT, NONFINITE).
    """

    position: jax.Array
    velocity: jax.Array
    omega: jax.Array | None
    force: jax.Array
    torque: jax.Array | None
    side: jax.Array
    tilt: jax.Array
    strain: jax.Array
    contacts: dc.ContactList
    step: jax.Array
    status: jax.Array

    def cartesian(self) -> jax.Array:
        s = self.position
        side = self.side[..., None]
        tilt = self.tilt[..., None]
        return jnp.stack([side * (s[..., 0] + tilt * s[..., 1]), side * s[..., 1]], -1)


def stack(states: list[DEMState]) -> DEMState:
    """Stack single-sample states (equal N and capacities) into a batch."""
    k = max(s.contacts.capacity for s in states)
    states = [dataclasses.replace(s, contacts=dc.resize(s.contacts, k)) for s in states]
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *states)


def unstack(states: DEMState) -> list[DEMState]:
    b = states.step.shape[0]
    return [jax.tree_util.tree_map(lambda a: a[i], states) for i in range(b)]


class Diagnostics(NamedTuple):
    """Per-sample diagnostics, each of shape () (or (B,)).

    kinetic_energy: sum m v^2 / 2. rotational_energy: sum I w^2 / 2. n_contacts: touching pairs.
    z: 2 n_contacts / N. max_force: max_i |F_i| (total force). elastic_energy: sum over pairs of
    kn delta^2 / 2 + kt |xi|^2 / 2.
    """

    kinetic_energy: jax.Array
    rotational_energy: jax.Array
    n_contacts: jax.Array
    z: jax.Array
    max_force: jax.Array
    elastic_energy: jax.Array


class Simulator(NamedTuple):
    """Pure functions of a DEM model (see the module docstring).

    init(position, tilt=0., velocity=None, omega=None, strain=None) -> DEMState (one sample)
    setup(state) -> state            LAMMPS run-setup forces (no history increment, cap applied)
    step(state) -> state             one time step of one sample (jittable; rebuilds via cond)
    affine(states, dg) -> states     strain step + setup, batched, host side (handles overflow)
    run(states, n_steps, chunk=...) -> states   batched host loop (handles overflow)
    diagnostics(state) -> Diagnostics           one sample (vmap for a batch)
    forces(state, update_history=False) -> state   pure force evaluation on the current list
    capacities() -> {"K": slots per particle, "cell": grid-cell capacity, "P": occupied slots
        evaluated per step} (as grown so far)
    """

    init: Callable
    setup: Callable
    step: Callable
    affine: Callable
    run: Callable
    diagnostics: Callable
    params: DEMParams
    dt: float
    radii: np.ndarray
    forces: Callable
    capacities: Callable


class _Consts(NamedTuple):
    """Per-simulator numbers, passed to the compiled functions as (traced) arguments so that every
    simulator with the same shapes and static structure shares one compilation."""

    rad: jax.Array       # (N,)
    mass: jax.Array      # (N,)
    rad_ext: jax.Array   # (N + 1,) radii with a 0 for the empty-slot index N
    mass_ext: jax.Array  # (N + 1,)
    inertia: jax.Array   # (N,)
    dtfm: jax.Array      # (N,) dt / (2 m)
    dtirot: jax.Array    # (N,) dt / (2 I)
    dt: jax.Array
    eta: jax.Array
    skin: jax.Array
    kn: jax.Array
    kt: jax.Array
    gn: jax.Array
    gt: jax.Array
    mu: jax.Array


def _law(c: _Consts, frictional: bool) -> LawValues:
    return LawValues(c.kn, c.kt, c.gn, c.gt, c.mu, frictional)


def select_slots(partner, n_pairs: int):
    """Flat indices (P,) of the occupied slots of ``partner`` (N, K) in row order, padded with
    ``N K``, and whether more than ``n_pairs`` = P slots are occupied (the list does not fit)."""
    n, k = partner.shape
    occupied = partner.reshape(n * k) < n
    sel = jnp.nonzero(occupied, size=n_pairs, fill_value=n * k)[0].astype(jnp.int32)
    return sel, jnp.sum(occupied) > n_pairs


class _Pairs(NamedTuple):
    """The occupied slots of one sample as a list of P pairs, fixed between two rebuilds: flat
    slot ``sel`` (``N K`` = padding, from :func:`select_slots`), row particle ``i`` and partner
    ``pf`` (``N`` = empty). A batch has a leading (B,)."""

    sel: jax.Array  # (P,)
    i: jax.Array    # (P,)
    pf: jax.Array   # (P,)


def _pair_list(partner, sel) -> _Pairs:
    n, k = partner.shape
    pflat = partner.reshape(n * k)
    pf = jnp.concatenate([pflat, jnp.full((1,), n, pflat.dtype)])[sel]
    return _Pairs(sel, jnp.minimum(sel // k, n - 1), pf)


def _gather_history(history, pairs: _Pairs):
    """The (P, 2) history of the pairs from the (N, K, 2) slots."""
    h = history.reshape(-1, 2)
    return jnp.concatenate([h, jnp.zeros((1, 2), h.dtype)])[pairs.sel]


def _scatter_history(hist, pairs: _Pairs, shape):
    """The (N, K, 2) slot history from the (P, 2) history of the pairs (zero in other slots)."""
    n, k = shape
    return jnp.zeros((n * k, 2), hist.dtype).at[pairs.sel].set(hist, mode="drop").reshape(n, k, 2)


def _pair_forces(c: _Consts, fr: bool, state: DEMState, i, pf, hist, update: bool):
    """Forces, torques (N,) and new history (P, 2) of one sample from the flat list of pairs
    (i, pf) (P,) (``pf = N``: empty) with history ``hist`` (P, 2): the force on i is summed and
    the reaction on j scattered."""
    n = state.position.shape[0]
    valid = pf < n
    pj = jnp.minimum(pf, n - 1)
    s = state.position
    dx, dy = dc.min_image_dr(s[i] - s[pj], state.side, state.tilt)
    radi = c.rad[i]
    radj = c.rad_ext[pf]
    mi = c.mass[i]
    mj = c.mass_ext[pf]
    meff = mi * mj / (mi + mj)
    v = state.velocity
    law = _law(c, fr)
    if fr:
        w = state.omega
        out = slot_forces(law, dx, dy, valid, radi, radj, meff, v[i, 0], v[i, 1], v[pj, 0], v[pj, 1],
                          w[i], w[pj], hist, c.dt, update)
    else:
        out = slot_forces(law, dx, dy, valid, radi, radj, meff, v[i, 0], v[i, 1], v[pj, 0], v[pj, 1])
    fij = jnp.stack([out.fx, out.fy], -1)
    # i is sorted (row order); empty slots (pf = N) drop, padding slots add exact zeros to N - 1
    f = jnp.zeros((n, 2)).at[i].add(fij, indices_are_sorted=True).at[pf].add(-fij, mode="drop")
    f = f - c.eta * v
    torque = None
    if fr:
        torque = jnp.zeros(n).at[i].add(out.torque, indices_are_sorted=True).at[pf].add(out.torque_j, mode="drop")
    return f, torque, out.history


def _forces(c: _Consts, fr: bool, state: DEMState, update: bool, sel=None) -> DEMState:
    """Forces on the occupied slots ``sel`` (from :func:`select_slots`; None: every slot).

    The slots are evaluated as one flat list of pairs (only the occupied ones when ``sel`` is
    given), the force on i summed and the reaction on j scattered, and the new history written
    back into the (N, K) slots (empty slots hold zero history)."""
    cl = state.contacts
    n, k = cl.partner.shape
    if sel is None:
        pf = cl.partner.reshape(n * k)
        i = jnp.repeat(jnp.arange(n, dtype=jnp.int32), k)
        hist = cl.history.reshape(n * k, 2) if fr else None
    else:
        pairs = _pair_list(cl.partner, sel)
        i, pf = pairs.i, pairs.pf
        hist = _gather_history(cl.history, pairs) if fr else None
    f, torque, hist = _pair_forces(c, fr, state, i, pf, hist, update)
    contacts = cl
    if fr:
        history = hist.reshape(n, k, 2) if sel is None else _scatter_history(hist, pairs, (n, k))
        contacts = dataclasses.replace(cl, history=history)
    return dataclasses.replace(state, force=f, torque=torque, contacts=contacts)


def _kick(c: _Consts, fr: bool, state: DEMState) -> DEMState:
    v = state.velocity + c.dtfm[:, None] * state.force
    w = state.omega + c.dtirot * state.torque if fr else None
    return dataclasses.replace(state, velocity=v, omega=w)


def _drift(c: _Consts, state: DEMState) -> DEMState:
    dxv = c.dt * state.velocity
    L, g = state.side, state.tilt
    dsy = dxv[:, 1] / L
    dsx = dxv[:, 0] / L - g * dsy
    s = jnp.mod(state.position + jnp.stack([dsx, dsy], -1), 1.0)
    s = jnp.where(s >= 1.0, 0.0, s)
    return dataclasses.replace(state, position=s)


def _rebuild(c: _Consts, grid: dc.Grid, state: DEMState) -> DEMState:
    cl = dc.build(state.position, state.side, state.tilt, c.rad, c.skin, grid, state.contacts)
    bits = jnp.where(cl.overflow, OVERFLOW, 0) | jnp.where(cl.lost, LOST_CONTACT, 0)
    return dataclasses.replace(state, contacts=cl, status=state.status | bits.astype(jnp.int32))


def _need(c: _Consts, state: DEMState):
    return dc.needs_rebuild(state.position, state.side, state.tilt, state.contacts, c.skin)


def _finite(fr: bool, state: DEMState) -> DEMState:
    ok = jnp.all(jnp.isfinite(state.position)) & jnp.all(jnp.isfinite(state.velocity)) \
        & jnp.all(jnp.isfinite(state.force))
    if fr:
        ok = ok & jnp.all(jnp.isfinite(state.omega))
    return dataclasses.replace(state, status=state.status | jnp.where(ok, 0, NONFINITE).astype(jnp.int32))


def _finish_step(c: _Consts, fr: bool, state: DEMState, sel=None) -> DEMState:
    state = _kick(c, fr, _forces(c, fr, state, True, sel))
    return dataclasses.replace(state, step=state.step + 1)


def _step(c: _Consts, fr: bool, grid: dc.Grid, state: DEMState) -> DEMState:
    state = _drift(c, _kick(c, fr, state))
    state = jax.lax.cond(_need(c, state), lambda st: _rebuild(c, grid, st), lambda st: st, state)
    return _finish_step(c, fr, state)


def _diagnostics(c: _Consts, fr: bool, state: DEMState) -> Diagnostics:
    cl = state.contacts
    n = state.position.shape[0]
    p = cl.partner
    pj = jnp.minimum(p, n - 1)
    s = state.position
    dx, dy = dc.min_image_dr(s[:, None, :] - s[pj], state.side, state.tilt)
    radsum = c.rad[:, None] + c.rad_ext[p]
    rsq = dx * dx + dy * dy
    touch = (p < n) & (rsq < radsum * radsum)
    delta = jnp.where(touch, radsum - jnp.sqrt(jnp.where(touch, rsq, 1.0)), 0.0)
    n_c = jnp.sum(touch)
    ke = 0.5 * jnp.sum(c.mass[:, None] * state.velocity ** 2)
    elastic = 0.5 * c.kn * jnp.sum(delta ** 2)
    if fr:
        rot = 0.5 * jnp.sum(c.inertia * state.omega ** 2)
        elastic = elastic + 0.5 * c.kt * jnp.sum(cl.history ** 2)
    else:
        rot = jnp.zeros(())
    fmax = jnp.sqrt(jnp.max(jnp.sum(state.force ** 2, -1)))
    return Diagnostics(ke, rot, n_c, 2.0 * n_c / n, fmax, elastic)


def _select(n_pairs: int, state: DEMState):
    """(state with OVERFLOW set if the occupied slots exceed P, flat occupied-slot indices)."""
    sel, over = select_slots(state.contacts.partner, n_pairs)
    status = state.status | jnp.where(over, OVERFLOW, 0).astype(jnp.int32)
    return dataclasses.replace(state, status=status), sel


UNROLL = 16  # largest group of samples whose force evaluation is unrolled in the chunk


@functools.lru_cache(maxsize=None)
def _compiled_chunk(fr: bool, grid: dc.Grid, n_pairs: int):
    """The jitted batched chunk of time steps for one static structure.

    ``n_pairs`` (P) is the length of the flat list of occupied slots the time steps evaluate;
    it is recomputed at every rebuild (and at the start of a chunk) and carried in the loop."""

    # The samples of a batch are evaluated one after the other, so that the working set of one
    # sample's pair list stays in the cache (one flat list over the batch, or a vmap, does not,
    # and cost 2x per particle at B = 4, N = 2000). The forces are unrolled over the samples,
    # chained by optimization barriers (a lax.map body runs ~1.6x slower on XLA:CPU than the
    # same code unrolled), in lax.map groups of up to UNROLL samples; rebuilds go through
    # lax.map. Between two rebuilds the history lives only in the pair layout (B, P, 2), carried
    # in the loop; the (B, N, K, 2) slot history is rebuilt from it at a rebuild (which needs it)
    # and at the end of the chunk, so a time step touches no (B, N, K) array.
    def each(f, *xs):
        return jax.lax.map(lambda a: f(*a), xs)

    def each_unrolled(f, *xs):
        b = jax.tree_util.tree_leaves(xs)[0].shape[0]
        if b > UNROLL:
            g = UNROLL
            while b % g:
                g -= 1
            grouped = jax.tree_util.tree_map(lambda a: a.reshape((b // g, g) + a.shape[1:]), xs)
            out = jax.lax.map(lambda a: each_unrolled(f, *a), grouped)
            return jax.tree_util.tree_map(lambda a: a.reshape((b,) + a.shape[2:]), out)
        outs = []
        for k in range(b):
            x = jax.tree_util.tree_map(lambda a: a[k], xs)
            if outs:  # one sample after the other: sample k starts when k - 1 is done
                x, outs[-1] = jax.lax.optimization_barrier((x, outs[-1]))
            outs.append(f(*x))
        return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *outs)

    def open_pairs(st):
        """(states without slot history, pair lists, pair history) after a (re)build."""
        def one(x):
            x, sel = _select(n_pairs, x)
            pairs = _pair_list(x.contacts.partner, sel)
            hist = _gather_history(x.contacts.history, pairs) if fr else None
            return x, pairs, hist
        st, pairs, hist = each(one, st)
        if fr:
            st = dataclasses.replace(st, contacts=dataclasses.replace(st.contacts, history=None))
        return st, pairs, hist

    def close_pairs(st, pairs, hist):
        if not fr:
            return st
        history = each(lambda p, h, x: _scatter_history(h, p, x.shape), pairs, hist, st.contacts.partner)
        return dataclasses.replace(st, contacts=dataclasses.replace(st.contacts, history=history))

    def rebuild(c, a):
        return open_pairs(each(lambda x: _rebuild(c, grid, x), close_pairs(*a)))

    def body(c, carry):
        st, pairs, hist = carry
        st = jax.vmap(lambda x: _drift(c, _kick(c, fr, x)))(st)
        need = jnp.any(jax.vmap(lambda x: _need(c, x))(st))
        st, pairs, hist = jax.lax.cond(need, lambda a: rebuild(c, a), lambda a: a, (st, pairs, hist))
        # only what the forces read is sliced per sample
        slim = dataclasses.replace(st, force=None, torque=None, contacts=None, strain=None, step=None, status=None)
        f, torque, hist = each_unrolled(lambda x, p, h: _pair_forces(c, fr, x, p.i, p.pf, h, True), slim, pairs, hist)
        st = jax.vmap(lambda x: _kick(c, fr, x))(dataclasses.replace(st, force=f, torque=torque))
        return dataclasses.replace(st, step=st.step + 1), pairs, hist

    def run_chunk(c, states, n_steps):
        carry = jax.lax.fori_loop(0, n_steps, lambda _, a: body(c, a), open_pairs(states))
        return jax.vmap(lambda x: _finite(fr, x))(close_pairs(*carry))

    return jax.jit(run_chunk), run_chunk


@functools.lru_cache(maxsize=None)
def _sharded_chunk(fr: bool, grid: dc.Grid, n_pairs: int, n_devices: int):
    """The chunk with the batch split over ``n_devices`` local devices (e.g. CPU devices from
    ``XLA_FLAGS=--xla_force_host_platform_device_count=D``): each device runs its samples
    independently (its own rebuild decisions; no communication inside the chunk)."""
    from jax.sharding import Mesh, PartitionSpec

    inner = _compiled_chunk(fr, grid, n_pairs)[1]
    mesh = Mesh(np.array(jax.local_devices()[:n_devices]), ("batch",))
    return jax.jit(jax.shard_map(inner, mesh=mesh, in_specs=(PartitionSpec(), PartitionSpec("batch"), PartitionSpec()),
                                 out_specs=PartitionSpec("batch"), check_vma=False))


@functools.lru_cache(maxsize=None)
def _compiled(fr: bool, grid: dc.Grid):
    """Jitted batched functions for one static structure (shared by all simulators)."""

    @jax.jit
    def affine(c, states, dg):
        def one(st):
            tilt = st.tilt + dg
            s, tilt = remap_fractional(st.position, tilt)
            st = dataclasses.replace(st, position=s, tilt=tilt, strain=st.strain + dg)
            st = _rebuild(c, grid, st)
            return _finite(fr, _forces(c, fr, st, False))
        return jax.vmap(one)(states)

    @jax.jit
    def setup(c, states):
        return jax.vmap(lambda st: _finite(fr, _forces(c, fr, _rebuild(c, grid, st), False)))(states)

    step = jax.jit(lambda c, st: _step(c, fr, grid, st))
    diagnostics = jax.jit(lambda c, st: _diagnostics(c, fr, st))
    return None, affine, setup, step, diagnostics


def simulator(radii, side: float, params: DEMParams = DEMParams(), *, capacity: int | None = None,
              cell_capacity: int | None = None) -> Simulator:
    """Build the DEM functions for disks of ``radii`` (N,) in a box of side ``side``.

    ``capacity`` (K slots per particle) and ``cell_capacity`` start small and grow on demand;
    pass them to fix the initial allocation. Compiled code is shared between simulators of the
    same N, capacities and structure (frictional or not): parameters and dt are run-time values.
    """
    radii = np.asarray(radii, np.float64)
    if radii.ndim != 1 or radii.shape[0] < 2:
        raise InputError(f"radii shape {radii.shape}: expected (N,) with N >= 2")
    if not params.skin > 0:
        raise InputError(f"skin = {params.skin}: the neighbour skin must be > 0")
    law = params.law
    fr = law.frictional
    dt = choose_dt(radii, params)
    n = radii.shape[0]
    skin = float(params.skin)
    side = float(side)
    grid0 = dc.make_grid(side, radii, skin, 1)
    if grid0.nx:
        cell_area = (side / grid0.nx) * (side / grid0.ny)
        cell_capacity = cell_capacity or int(math.ceil(2.0 * cell_area / (math.pi * radii.min() ** 2))) + 2
    caps = {"K": int(capacity or 8), "cell": int(cell_capacity or 0), "P": 0}

    mass = masses(radii)
    dtf = 0.5 * dt
    f64 = lambda x: jnp.asarray(x, jnp.float64)  # noqa: E731
    consts = _Consts(
        rad=f64(radii), mass=f64(mass), rad_ext=f64(np.append(radii, 0.0)), mass_ext=f64(np.append(mass, 1.0)),
        inertia=f64(moments_of_inertia(radii)),
        dtfm=f64(dtf / mass),  # LAMMPS nve/sphere: v += (dtf / m) f
        dtirot=f64((dtf / 0.5) / (radii * radii * mass)),  # omega += dtf / (0.5 r^2 m) torque (disc)
        dt=f64(dt), eta=f64(params.eta), skin=f64(skin), kn=f64(law.kn), kt=f64(law.kt), gn=f64(law.gn),
        gt=f64(law.gt), mu=f64(law.mu))

    def grid() -> dc.Grid:
        return dc.Grid(grid0.nx, grid0.ny, caps["cell"]) if grid0.nx else grid0

    def fns():
        return (_compiled_chunk(fr, grid(), caps["P"])[0],) + _compiled(fr, grid())[1:]

    def _chunk_fn(batch: int):
        d = jax.local_device_count()
        if d > 1 and batch >= d and batch % d == 0:
            return _sharded_chunk(fr, grid(), caps["P"], d)
        return fns()[0]

    def _fit_pairs(states: DEMState) -> None:
        """Size P (flat occupied slots) for these states: 1.25 x the largest count, rounded up."""
        count = int(np.max(np.sum(np.asarray(states.contacts.partner) < n, axis=(-2, -1))))
        if count > caps["P"]:
            caps["P"] = int(math.ceil((1.25 * count + 16) / 64.0)) * 64

    def _grow(states: DEMState, bad) -> None:
        need_k = int(np.max(np.asarray(states.contacts.max_candidates)[bad]))
        caps["K"] = max(caps["K"] + 2, int(math.ceil(1.25 * need_k)) + 1)
        # the occupied-slot count may have peaked earlier in the chunk: grow P as well
        caps["P"] = int(math.ceil(1.25 * caps["P"] / 64.0)) * 64
        _fit_pairs(jax.tree_util.tree_map(lambda a: a[bad], states))
        if grid0.nx:
            need_c = int(np.max(np.asarray(states.contacts.max_cell)[bad]))
            caps["cell"] = max(caps["cell"] + 1, int(math.ceil(1.25 * need_c)) + 1)

    def _fit(states: DEMState) -> DEMState:
        _fit_pairs(states)
        if states.contacts.capacity < caps["K"]:
            states = dataclasses.replace(states, contacts=dc.resize(states.contacts, caps["K"]))
        return states

    def _guarded(fn, states: DEMState, *args) -> DEMState:
        """Run ``fn`` on a batch; on overflow grow the capacities and redo from ``states``."""
        for _ in range(12):
            states = _fit(states)
            out = fn(fns(), states, *args)
            st = np.asarray(out.status)
            bad = ((st & (OVERFLOW | LOST_CONTACT)) != 0) & ((st & NONFINITE) == 0)
            if not bad.any():
                clear = jnp.asarray((st & ~(OVERFLOW | LOST_CONTACT)).astype(np.int32))
                return dataclasses.replace(out, status=clear)
            _grow(out, bad)
        raise RuntimeError(f"contact capacities kept overflowing (K = {caps['K']}, cell = {caps['cell']})")

    def run(states: DEMState, n_steps: int, chunk: int = 1000) -> DEMState:
        """Advance a batch (leading B) by ``n_steps`` time steps in jitted chunks."""
        n_steps = int(n_steps)
        if n_steps < 0:
            raise InputError(f"n_steps = {n_steps}: must be >= 0")
        done = 0
        while done < n_steps:
            m = min(int(chunk), n_steps - done)
            states = _guarded(lambda f, st, m_: _chunk_fn(st.step.shape[0])(consts, st, m_), states, jnp.int32(m))
            done += m
        return states

    def affine(states: DEMState, dg) -> DEMState:
        """Affine strain step ``dg`` of a batch (positions only), remap, rebuild, setup forces."""
        return _guarded(lambda f, st, d: f[1](consts, st, d), states, jnp.asarray(dg, jnp.float64))

    def setup(state: DEMState) -> DEMState:
        """Setup forces (rebuilds the list first); one sample or a batch (leading B)."""
        batched = state.step.ndim == 1
        states = state if batched else jax.tree_util.tree_map(lambda a: a[None], state)
        out = _guarded(lambda f, st: f[2](consts, st), states)
        return out if batched else jax.tree_util.tree_map(lambda a: a[0], out)

    def init(position, tilt=0.0, velocity=None, omega=None, strain=None) -> DEMState:
        s = jnp.asarray(position, jnp.float64)
        if s.shape != (n, 2):
            raise InputError(f"position shape {s.shape}: expected ({n}, 2) fractional coordinates")
        tilt = float(tilt)
        if abs(tilt) > 0.5 + 1e-12:
            raise InputError(f"tilt = {tilt}: remap the cell to |tilt| <= 1/2 first")
        v = jnp.zeros((n, 2)) if velocity is None else jnp.asarray(velocity, jnp.float64)
        if v.shape != (n, 2):
            raise InputError(f"velocity shape {v.shape}: expected ({n}, 2)")
        w = None
        if fr:
            w = jnp.zeros(n) if omega is None else jnp.asarray(omega, jnp.float64)
            if w.shape != (n,):
                raise InputError(f"omega shape {w.shape}: expected ({n},)")
        s = jnp.mod(s, 1.0)
        state = DEMState(
            position=jnp.where(s >= 1.0, 0.0, s), velocity=v, omega=w, force=jnp.zeros((n, 2)),
            torque=jnp.zeros(n) if fr else None, side=jnp.float64(side),
            tilt=jnp.float64(tilt), strain=jnp.float64(tilt if strain is None else strain),
            contacts=dc.empty(n, caps["K"], fr), step=jnp.int64(0), status=jnp.int32(0))
        return setup(state)

    def step(state: DEMState) -> DEMState:
        """One time step of one sample (jitted; a rebuild through ``lax.cond``; no overflow
        handling: check ``state.status`` or use :func:`run`)."""
        return fns()[3](consts, state)

    def diagnostics(state: DEMState) -> Diagnostics:
        return fns()[4](consts, state)

    def forces(state: DEMState, update_history: bool = False) -> DEMState:
        """Forces and torques of one sample on its current candidate list (pure, differentiable
        where the force law is smooth; no rebuild, so the list must be current)."""
        return _forces(consts, fr, state, update_history)

    return Simulator(init, setup, step, affine, run, diagnostics, params, dt, radii, forces, lambda: dict(caps))


def contact_forces(sim: Simulator, state: DEMState) -> dict:
    """Host-side per-contact table of one sample: pairs i < j, f_n and f_t magnitudes, mobilized.

    Uses the stored history and the current velocities (no increment): the forces of a setup.
    """
    law = sim.params.law
    radii = sim.radii
    n = radii.shape[0]
    c = state.contacts
    p = np.asarray(c.partner)
    s = np.asarray(state.position)
    pj = np.minimum(p, n - 1)
    ds = s[:, None, :] - s[pj]
    ds -= np.round(ds)
    L, g = float(state.side), float(state.tilt)
    dx = L * (ds[..., 0] + g * ds[..., 1])
    dy = L * ds[..., 1]
    m = masses(radii)
    mj = np.where(p < n, m[pj], 1.0)
    meff = m[:, None] * mj / (m[:, None] + mj)
    v = np.asarray(state.velocity)
    kw = {}
    if law.frictional:
        w = np.asarray(state.omega)
        kw = dict(wi=jnp.asarray(w[:, None] + 0 * dx), wj=jnp.asarray(w[pj]), history=c.history,
                  dt=sim.dt, update_history=False)
    out = slot_forces(law, jnp.asarray(dx), jnp.asarray(dy), jnp.asarray(p < n), jnp.asarray(radii[:, None] + 0 * dx),
                      jnp.asarray(np.where(p < n, radii[pj], 0.0)), jnp.asarray(meff),
                      jnp.asarray(v[:, None, 0] + 0 * dx), jnp.asarray(v[:, None, 1] + 0 * dx),
                      jnp.asarray(v[pj][..., 0]), jnp.asarray(v[pj][..., 1]), **kw)
    touch = np.asarray(out.touch) & (np.arange(n)[:, None] < p)
    i, k = np.nonzero(touch)
    fn = np.asarray(out.fn_mag)[i, k]
    ft = np.asarray(out.ft_mag)[i, k]
    return {"i": i, "j": p[i, k], "fn": fn, "ft": ft, "mobilized": ft > law.mu * fn * (1 - 1e-12)}
