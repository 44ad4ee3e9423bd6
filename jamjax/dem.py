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
from jamjax.dem_forces import ContactLaw, slot_forces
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
    lo, hi = 0.0, 4.0 / math.sqrt(w2) + 4.0 / max(c, 1e-300)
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


def simulator(radii, side: float, params: DEMParams = DEMParams(), *, capacity: int | None = None,
              cell_capacity: int | None = None) -> Simulator:
    """Build the DEM functions for disks of ``radii`` (N,) in a box of side ``side``.

    ``capacity`` (K slots per particle) and ``cell_capacity`` start small and grow on demand;
    pass them to fix the initial allocation.
    """
    radii = np.asarray(radii, np.float64)
    if radii.ndim != 1 or radii.shape[0] < 2:
        raise InputError(f"radii shape {radii.shape}: expected (N,) with N >= 2")
    if not params.skin > 0:
        raise InputError(f"skin = {params.skin}: the neighbour skin must be > 0")
    law = params.law
    dt = choose_dt(radii, params)
    n = radii.shape[0]
    skin = float(params.skin)
    side = float(side)
    rc = dc.cutoff(radii, skin)
    grid0 = dc.make_grid(side, radii, skin, 1)
    if grid0.nx:
        cell_area = (side / grid0.nx) * (side / grid0.ny)
        cell_capacity = cell_capacity or int(math.ceil(2.0 * cell_area / (math.pi * radii.min() ** 2))) + 2
    capacity = capacity or 8
    caps = {"K": int(capacity), "cell": int(cell_capacity or 0)}

    rad = jnp.asarray(radii)
    mass = jnp.asarray(masses(radii))
    inertia = jnp.asarray(moments_of_inertia(radii))
    dtf = 0.5 * dt
    dtfm = dtf / mass  # LAMMPS nve/sphere: v += (dtf / m) f
    dtirot = (dtf / 0.5) / (rad * rad * mass)  # omega += dtf / (0.5 r^2 m) torque (disc inertia)
    rad_ext = jnp.concatenate([rad, jnp.zeros(1)])
    mass_ext = jnp.concatenate([mass, jnp.ones(1)])
    eta = float(params.eta)

    def grid():
        return dc.Grid(grid0.nx, grid0.ny, caps["cell"]) if grid0.nx else grid0

    def _forces(state: DEMState, update: bool) -> DEMState:
        c = state.contacts
        p = c.partner
        valid = p < n
        pj = jnp.minimum(p, n - 1)
        s = state.position
        dx, dy = dc.min_image_dr(s[:, None, :] - s[pj], state.side, state.tilt)
        radi = rad[:, None]
        radj = rad_ext[p]
        mi = mass[:, None]
        mj = mass_ext[p]
        meff = mi * mj / (mi + mj)
        v = state.velocity
        vj = v[pj]
        if law.frictional:
            w = state.omega
            out = slot_forces(law, dx, dy, valid, radi, radj, meff, v[:, None, 0], v[:, None, 1],
                              vj[..., 0], vj[..., 1], w[:, None], w[pj], c.history, dt, update)
        else:
            out = slot_forces(law, dx, dy, valid, radi, radj, meff, v[:, None, 0], v[:, None, 1],
                              vj[..., 0], vj[..., 1])
        f = jnp.stack([jnp.sum(out.fx, 1), jnp.sum(out.fy, 1)], -1)
        if eta:
            f = f - eta * v
        torque = jnp.sum(out.torque, 1) if law.frictional else None
        contacts = dataclasses.replace(c, history=out.history) if law.frictional else c
        return dataclasses.replace(state, force=f, torque=torque, contacts=contacts)

    def _kick(state: DEMState) -> DEMState:
        v = state.velocity + dtfm[:, None] * state.force
        w = state.omega + dtirot * state.torque if law.frictional else None
        return dataclasses.replace(state, velocity=v, omega=w)

    def _drift(state: DEMState) -> DEMState:
        dxv = dt * state.velocity
        L, g = state.side, state.tilt
        dsy = dxv[:, 1] / L
        dsx = dxv[:, 0] / L - g * dsy
        s = jnp.mod(state.position + jnp.stack([dsx, dsy], -1), 1.0)
        s = jnp.where(s >= 1.0, 0.0, s)
        return dataclasses.replace(state, position=s)

    def _rebuild(state: DEMState, g: dc.Grid) -> DEMState:
        c = dc.build(state.position, state.side, state.tilt, rad, skin, g, state.contacts)
        bits = jnp.where(c.overflow, OVERFLOW, 0) | jnp.where(c.lost, LOST_CONTACT, 0)
        return dataclasses.replace(state, contacts=c, status=state.status | bits.astype(jnp.int32))

    def _need(state: DEMState):
        return dc.needs_rebuild(state.position, state.side, state.tilt, state.contacts, skin)

    def _finite(state: DEMState) -> DEMState:
        ok = jnp.all(jnp.isfinite(state.position)) & jnp.all(jnp.isfinite(state.velocity)) \
            & jnp.all(jnp.isfinite(state.force))
        if law.frictional:
            ok = ok & jnp.all(jnp.isfinite(state.omega))
        return dataclasses.replace(state, status=state.status | jnp.where(ok, 0, NONFINITE).astype(jnp.int32))

    def _finish_step(state: DEMState) -> DEMState:
        state = _kick(_forces(state, True))
        return dataclasses.replace(state, step=state.step + 1)

    def step(state: DEMState) -> DEMState:
        """One time step of one sample (rebuild through ``lax.cond``)."""
        g = grid()
        state = _drift(_kick(state))
        state = jax.lax.cond(_need(state), lambda st: _rebuild(st, g), lambda st: st, state)
        return _finish_step(state)

    @functools.lru_cache(maxsize=None)
    def _chunk_fn(k_cap: int, cell_cap: int):
        g = dc.Grid(grid0.nx, grid0.ny, cell_cap) if grid0.nx else grid0
        v_rebuild = jax.vmap(lambda st: _rebuild(st, g))
        v_need = jax.vmap(_need)
        v_start = jax.vmap(lambda st: _drift(_kick(st)))
        v_finish = jax.vmap(_finish_step)

        def body(_, st):
            st = v_start(st)
            st = jax.lax.cond(jnp.any(v_need(st)), v_rebuild, lambda x: x, st)
            return v_finish(st)

        @jax.jit
        def chunk(states, n_steps):
            states = jax.lax.fori_loop(0, n_steps, body, states)
            return jax.vmap(_finite)(states)

        @jax.jit
        def affine(states, dg):
            def one(st):
                tilt = st.tilt + dg
                s, tilt = remap_fractional(st.position, tilt)
                st = dataclasses.replace(st, position=s, tilt=tilt, strain=st.strain + dg)
                st = _rebuild(st, g)
                return _finite(_forces(st, False))
            return jax.vmap(one)(states)

        @jax.jit
        def setup_b(states):
            return jax.vmap(lambda st: _finite(_forces(_rebuild(st, g), False)))(states)

        return chunk, affine, setup_b

    def _grow(states: DEMState, bad) -> None:
        need_k = int(np.max(np.asarray(states.contacts.max_candidates)[bad]))
        caps["K"] = max(caps["K"] + 2, int(math.ceil(1.25 * need_k)) + 1)
        if grid0.nx:
            need_c = int(np.max(np.asarray(states.contacts.max_cell)[bad]))
            caps["cell"] = max(caps["cell"] + 1, int(math.ceil(1.25 * need_c)) + 1)

    def _fit(states: DEMState) -> DEMState:
        if states.contacts.capacity < caps["K"]:
            states = dataclasses.replace(states, contacts=dc.resize(states.contacts, caps["K"]))
        return states

    def _guarded(fn, states: DEMState, *args) -> DEMState:
        """Run ``fn`` on a batch; on overflow grow the capacities and redo from ``states``."""
        for _ in range(64):
            states = _fit(states)
            out = fn(_chunk_fn(caps["K"], caps["cell"]), states, *args)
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
            m = min(chunk, n_steps - done)
            states = _guarded(lambda fns, st, m_: fns[0](st, m_), states, m)
            done += m
        return states

    def affine(states: DEMState, dg) -> DEMState:
        """Affine strain step ``dg`` of a batch (positions only), remap, rebuild, setup forces."""
        return _guarded(lambda fns, st, d: fns[1](st, d), states, jnp.asarray(dg, jnp.float64))

    def setup(state: DEMState) -> DEMState:
        """Setup forces (rebuilds the list first); one sample or a batch (leading B)."""
        batched = state.step.ndim == 1
        states = state if batched else jax.tree_util.tree_map(lambda a: a[None], state)
        out = _guarded(lambda fns, st: fns[2](st), states)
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
        if law.frictional:
            w = jnp.zeros(n) if omega is None else jnp.asarray(omega, jnp.float64)
            if w.shape != (n,):
                raise InputError(f"omega shape {w.shape}: expected ({n},)")
        state = DEMState(
            position=jnp.mod(s, 1.0), velocity=v, omega=w, force=jnp.zeros((n, 2)),
            torque=jnp.zeros(n) if law.frictional else None, side=jnp.float64(side),
            tilt=jnp.float64(tilt), strain=jnp.float64(tilt if strain is None else strain),
            contacts=dc.empty(n, caps["K"], law.frictional), step=jnp.int64(0), status=jnp.int32(0))
        return setup(state)

    def diagnostics(state: DEMState) -> Diagnostics:
        c = state.contacts
        p = c.partner
        pj = jnp.minimum(p, n - 1)
        s = state.position
        dx, dy = dc.min_image_dr(s[:, None, :] - s[pj], state.side, state.tilt)
        radsum = rad[:, None] + rad_ext[p]
        rsq = dx * dx + dy * dy
        touch = (p < n) & (rsq < radsum * radsum)
        delta = jnp.where(touch, radsum - jnp.sqrt(jnp.where(touch, rsq, 1.0)), 0.0)
        n_c = jnp.sum(touch) // 2
        ke = 0.5 * jnp.sum(mass[:, None] * state.velocity ** 2)
        elastic = 0.25 * params.kn * jnp.sum(delta ** 2)
        if law.frictional:
            rot = 0.5 * jnp.sum(inertia * state.omega ** 2)
            elastic = elastic + 0.25 * params.kt * jnp.sum(c.history ** 2)
        else:
            rot = jnp.zeros(())
        fmax = jnp.sqrt(jnp.max(jnp.sum(state.force ** 2, -1)))
        return Diagnostics(ke, rot, n_c, 2.0 * n_c / n, fmax, elastic)

    jax_diag = jax.jit(diagnostics)
    return Simulator(init, setup, jax.jit(step), affine, run, jax_diag, params, dt, radii)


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
