"""The batched DEM driver: :func:`simulator` builds the functions of one model, and the host
loops that run jitted chunks, grow the capacities on overflow and redo the chunk."""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jamjax.capacities import Capacities
from jamjax.cell import Cell, min_image
from jamjax.dem import contacts as dc
from jamjax.dem import integrate as ig
from jamjax.dem.engine import Engine, JaxEngine, NumbaEngine
from jamjax.dem.forces import slot_forces
from jamjax.dem.params import DEMParams, choose_dt, time_step_limits
from jamjax.dem.relax import FireParams, FireState
from jamjax.dem.relax import fire_start as _fire_start
from jamjax.dem.state import DEMState, Diagnostics, Status
from jamjax.engines import resolve_engine
from jamjax.errors import CapacityError, InputError

_TRANSIENT = int(Status.OVERFLOW | Status.LOST_CONTACT)


class Simulator(NamedTuple):
    """Functions of one DEM model (see :func:`simulator`).

    init(position, tilt=0., velocity=None, omega=None, strain=None) -> DEMState (one sample)
    setup(state) -> state            LAMMPS run-setup forces (no history increment, cap applied)
    step(state) -> state             one time step of one sample (jittable; rebuilds via cond)
    affine(states, dg) -> states     strain step + setup, batched, host side (handles overflow)
    shear(states, n_cycles, dg, n_steps) -> states   finite-rate shear: n_cycles x {affine dg, n_steps
                                     time steps} in one jitted call (handles overflow)
    run(states, n_steps, chunk=...) -> states   batched host loop (handles overflow)
    fire(states, fs, n_steps) -> (states, fs)   FIRE on the DEM dynamics (:mod:`jamjax.dem.relax`),
                                     batched (handles overflow); fire_start(batch) -> the FIRE state
                                     of a new relaxation; fire_params: its constants (dt_max = the
                                     dense-packing stability limit)
    diagnostics(state) -> Diagnostics           one sample (vmap for a batch)
    forces(state, update_history=False) -> state   pure force evaluation on the current list
    capacities: the :class:`jamjax.capacities.Capacities` (``K`` slots per particle, ``cell``
      grid-cell capacity, ``P`` occupied slots evaluated per step), as grown so far
    params: the checked parameters with the resolved dt (float leaves); particles: the
      per-particle constants (:class:`jamjax.dem.integrate.Particles`).
    engine: ``"jax"`` or ``"numba"``, what runs init / setup / affine / shear / run (``step``,
      ``forces`` and ``diagnostics`` are always the pure JAX functions); engine_reason: why
      (:func:`jamjax.engines.resolve_engine`).
    """

    init: Callable
    setup: Callable
    step: Callable
    affine: Callable
    shear: Callable
    run: Callable
    diagnostics: Callable
    params: DEMParams
    dt: float
    radii: np.ndarray
    forces: Callable
    capacities: Capacities
    particles: ig.Particles
    engine: str = "jax"
    engine_reason: str = ""
    fire: Callable = None
    fire_start: Callable = None
    fire_params: FireParams = None


def simulator(
    radii,
    side: float,
    params: DEMParams = DEMParams(),
    *,
    capacity: int | None = None,
    cell_capacity: int | None = None,
    pair_capacity: int | None = None,
    engine: str | None = None,
    threads: int | None = None,
) -> Simulator:
    """Build the DEM functions for disks of ``radii`` (N,) in a box of side ``side``.

    ``capacity`` (K slots per particle), ``cell_capacity`` and ``pair_capacity`` (P) start small
    and grow on demand; pass them to fix the initial allocation (a resumed run passes the ones it
    had). Compiled code is shared between simulators of the same N, capacities and structure
    (frictional or not): the parameters and dt are run-time values.

    ``engine`` picks what runs the time loop (init, setup, affine, shear, run): ``"jax"`` (the
    jitted pure functions, the reference) or ``"numba"`` (the hand-written CPU kernels of
    :mod:`jamjax.dem.kernel`, the same arithmetic to round-off, samples of a batch in parallel
    threads); ``None`` or ``"auto"``: :func:`jamjax.engines.resolve_engine` (``JAMJAX_DEM_ENGINE``
    if set, else numba on a CPU backend). ``threads`` (numba
    engine only): threads for the samples of a batch (default: numba's, ``NUMBA_NUM_THREADS``
    or the number of cores).
    """
    engine, engine_reason = resolve_engine(engine, kind="dem")  # chosen once: the engine object below
    if threads is not None and (int(threads) != threads or threads < 1):
        raise InputError(f"threads = {threads!r}: expected a positive integer")
    radii = np.asarray(radii, np.float64)
    if radii.ndim != 1 or radii.shape[0] < 2:
        raise InputError(f"radii shape {radii.shape}: expected (N,) with N >= 2")
    params = params.checked()
    params = dataclasses.replace(params, dt=choose_dt(radii, params))
    fr = params.frictional
    n = radii.shape[0]
    side = float(side)
    grid0 = dc.make_grid(side, radii, params.skin, 1)
    if grid0.nx:
        cell_area = (side / grid0.nx) * (side / grid0.ny)
        cell_capacity = cell_capacity or int(math.ceil(2.0 * cell_area / (math.pi * radii.min() ** 2))) + 2
    caps = Capacities(K=int(capacity or 8), cell=int(cell_capacity or 0), P=int(pair_capacity or 0))
    p_arr = params.arrays()
    q = ig.particles(radii)
    # the pure functions (step, diagnostics) are JAX's whatever the engine; the engine, chosen here
    # once, runs the batched calls (run, affine, shear, setup)
    jx = JaxEngine(p_arr, q, grid0, caps)
    eng: Engine = jx if engine == "jax" else NumbaEngine(params, radii, q.mass, grid0, threads)

    def fit_pairs(states: DEMState) -> None:
        """Size P (flat occupied slots) for these states: 1.25 x the largest count + 16, in 64s."""
        count = int(np.max(np.sum(np.asarray(states.contacts.partner) < n, axis=(-2, -1))))
        caps.fit("P", count, factor=1.25, add=16, multiple=64)

    def grow(states: DEMState, bad) -> None:
        caps.grow("K", int(np.max(np.asarray(states.contacts.max_candidates)[bad])), min_step=2, add=1)
        # the occupied-slot count may have peaked earlier in the chunk: grow P as well
        caps.grow("P", caps["P"], min_step=0, multiple=64)
        fit_pairs(jax.tree_util.tree_map(lambda a: a[bad], states))
        if grid0.nx:
            caps.grow("cell", int(np.max(np.asarray(states.contacts.max_cell)[bad])), add=1)

    def fit(states: DEMState) -> DEMState:
        fit_pairs(states)
        if states.contacts.capacity < caps["K"]:
            states = dataclasses.replace(states, contacts=dc.resize(states.contacts, caps["K"]))
        return states

    def guarded(fn, states: DEMState, *args) -> DEMState:
        """Run ``fn`` on a batch; on overflow grow the capacities and redo from ``states``."""
        for _ in range(12):
            states = fit(states)
            out = fn(states, *args)
            st = np.asarray(out.status)
            bad = ((st & _TRANSIENT) != 0) & ((st & int(Status.NONFINITE)) == 0)
            if not bad.any():
                return dataclasses.replace(out, status=jnp.asarray((st & ~_TRANSIENT).astype(np.int32)))
            grow(out, bad)
        raise CapacityError(
            f"contact capacities kept overflowing after 12 enlargements ({caps}): particles are piling up "
            f"(a state far from physical, e.g. a time step too large or overlaps too deep)"
        )

    def run(states: DEMState, n_steps: int, chunk: int = 1000) -> DEMState:
        """Advance a batch (leading B) by ``n_steps`` time steps in jitted chunks."""
        n_steps = int(n_steps)
        if n_steps < 0:
            raise InputError(f"n_steps = {n_steps}: must be >= 0")
        done = 0
        while done < n_steps:
            m = min(int(chunk), n_steps - done)
            states = guarded(eng.run, states, m)
            done += m
        return states

    def affine(states: DEMState, dg) -> DEMState:
        """Affine strain step ``dg`` of a batch (positions only), remap, rebuild, setup forces."""
        return guarded(eng.affine, states, dg)

    def shear(states: DEMState, n_cycles: int, dg, n_steps: int) -> DEMState:
        """``n_cycles`` x {affine step ``dg`` + setup forces, ``n_steps`` time steps} of a batch.

        The same as alternating :func:`affine` and :func:`run` (one jitted call instead of two
        host round trips per cycle); an overflow redoes the whole call with larger capacities. Both
        engines keep the neighbour list across the cycles while it holds every touching pair of the
        sheared cell (the same results, bit for bit on the numba engine, fewer rebuilds), so, as
        for :func:`run`, the input's list must be the one the engines left (a state whose positions or cell were
        replaced by hand needs :func:`setup` first)."""
        if int(n_cycles) < 0 or int(n_steps) < 0:
            raise InputError(f"n_cycles = {n_cycles}, n_steps = {n_steps}: must be >= 0")
        return guarded(eng.shear, states, int(n_cycles), dg, int(n_steps))

    fire_params = FireParams(dt_max=time_step_limits(radii, params)["dt_limit"])

    def fire(states: DEMState, fs: FireState, n_steps: int) -> tuple[DEMState, FireState]:
        """``n_steps`` FIRE iterations of a batch from FIRE state ``fs`` (:func:`fire_start` at
        the start of a relaxation); an overflow redoes the call from the same input."""
        if int(n_steps) < 0:
            raise InputError(f"n_steps = {n_steps}: must be >= 0")
        out = {}

        def call(st, f, m):
            new, out["fs"] = eng.fire(st, f, fire_params, m)
            return new

        states = guarded(call, states, fs, int(n_steps))
        return states, out["fs"]

    def fire_start(batch: int) -> FireState:
        return _fire_start(params.dt, fire_params, batch)

    def setup(state: DEMState) -> DEMState:
        """Setup forces (rebuilds the list first); one sample or a batch (leading B)."""
        batched = state.step.ndim == 1
        states = state if batched else jax.tree_util.tree_map(lambda a: a[None], state)
        out = guarded(eng.setup, states)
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
            position=jnp.where(s >= 1.0, 0.0, s),
            velocity=v,
            omega=w,
            force=jnp.zeros((n, 2)),
            torque=jnp.zeros(n) if fr else None,
            cell=Cell.square(side, tilt, strain),
            contacts=dc.empty(n, caps["K"], fr),
            step=jnp.int64(0),
            status=jnp.int32(0),
        )
        state = setup(state)
        if int(state.status) & int(Status.NONFINITE):
            raise InputError(
                "the initial state gives non-finite forces: non-finite positions, velocities or spins, or two "
                "particles at the same place (r = 0 has no contact normal); check the start or move them apart"
            )
        return state

    def step(state: DEMState) -> DEMState:
        """One time step of one sample (jitted; a rebuild through ``lax.cond``; no overflow
        handling: check ``state.status`` or use :func:`run`)."""
        return jx.fns().step(p_arr, q, state)

    def diagnostics(state: DEMState) -> Diagnostics:
        return jx.fns().diagnostics(p_arr, q, state)

    def forces(state: DEMState, update_history: bool = False) -> DEMState:
        """Forces and torques of one sample on its current candidate list (pure, differentiable
        where the force law is smooth; no rebuild, so the list must be current)."""
        return ig.forces(p_arr, q, state, update_history)

    return Simulator(
        init, setup, step, affine, shear, run, diagnostics, params, params.dt, radii, forces, caps, q, engine,
        engine_reason, fire, fire_start, fire_params,
    )  # fmt: skip


def _slot_table(p: DEMParams, q: ig.Particles, state: DEMState):
    """Per-slot setup forces of one sample (no history increment): touch, fx, fy, fn, ft, dx, dy (N, K)."""
    n = state.position.shape[0]
    pt = state.contacts.partner
    pj = jnp.minimum(pt, n - 1)
    s = state.position
    dx, dy = min_image(s[:, None, :] - s[pj], state.cell.side, state.cell.tilt)
    mi, mj = q.mass[:, None], q.mass_ext[pt]
    v = state.velocity
    ones = jnp.ones_like(dx)
    args = (
        dx,
        dy,
        pt < n,
        q.radius[:, None] * ones,
        q.radius_ext[pt],
        mi * mj / (mi + mj),
        v[:, None, 0] * ones,
        v[:, None, 1] * ones,
        v[pj][..., 0],
        v[pj][..., 1],
    )
    if p.frictional:
        out = slot_forces(p, *args, state.omega[:, None] * ones, state.omega[pj], state.contacts.history, p.dt, False)
    else:
        out = slot_forces(p, *args)
    touch = out.touch & (jnp.arange(n)[:, None] < pt)
    return touch, out.fx, out.fy, out.fn_mag, out.ft_mag, dx, dy


_slot_tables = jax.jit(jax.vmap(_slot_table, in_axes=(None, None, 0)))


def _slot_tables_numba(sim: Simulator, states: DEMState) -> list[np.ndarray]:
    """``_slot_tables`` by the numba kernel (the same arithmetic; no compile on first use)."""
    from jamjax.dem import kernel, kernel_host

    fr = bool(sim.params.frictional)
    prm = kernel_host.Model(sim.params, sim.radii, np.asarray(sim.particles.mass), 0, 0).prm
    pos = np.ascontiguousarray(states.position, np.float64)
    b, n = pos.shape[:2]
    partner = np.ascontiguousarray(states.contacts.partner, np.int32)
    out = np.empty(partner.shape + (6,))
    touch = np.empty(partner.shape, bool)
    kernel.slot_table(
        fr, pos, np.ascontiguousarray(states.velocity, np.float64),
        np.ascontiguousarray(states.omega, np.float64) if fr else np.zeros((b, 1)), partner,
        np.ascontiguousarray(states.contacts.history, np.float64) if fr else np.zeros((b, 1, 1, 2)),
        np.ascontiguousarray(states.cell.side, np.float64), np.ascontiguousarray(states.cell.tilt, np.float64),
        np.ascontiguousarray(sim.radii, np.float64), np.ascontiguousarray(sim.particles.mass, np.float64), prm, out,
        touch,
    )  # fmt: skip
    return [touch, *(out[..., c] for c in range(6))]


def contact_forces(sim: Simulator, state: DEMState) -> dict | list[dict]:
    """Host-side per-contact table: pairs i < j, f_n and f_t magnitudes, force, branch.

    Uses the stored history and the current velocities (no increment): the forces of a setup
    (one jitted evaluation for the whole batch). ``state`` is one sample (returns a dict) or a
    batch (returns one dict per sample). Each dict holds NumPy arrays ``i, j`` (M,) int, ``fn, ft``
    (M,) float, ``force`` (M, 2) the force on i from j and ``branch`` (M, 2) the minimum-image
    x_i - x_j. Which contacts are mobilized is the analysis' rule (``rigidity.mobilized``).
    """
    batched = state.step.ndim == 1
    states = state if batched else jax.tree_util.tree_map(lambda a: a[None], state)
    if sim.engine == "numba":
        tables = _slot_tables_numba(sim, states)
    else:
        tables = [np.asarray(a) for a in _slot_tables(sim.params.arrays(), sim.particles, states)]
    partner = np.asarray(states.contacts.partner)
    out = []
    for b in range(partner.shape[0]):
        touch, fx, fy, fn, ft, dx, dy = (a[b] for a in tables)
        i, k = np.nonzero(touch)
        fn, ft = fn[i, k], ft[i, k]
        out.append(
            {
                "i": i,
                "j": partner[b][i, k],
                "fn": fn,
                "ft": ft,
                "force": np.stack([fx[i, k], fy[i, k]], -1),
                "branch": np.stack([dx[i, k], dy[i, k]], -1),
            }
        )
    return out if batched else out[0]
