"""One DEM time step, pure and jittable (LAMMPS ``fix nve/sphere disc`` + ``fix viscous``).

Half kick of v and w, drift, (rebuild of the candidate list when a particle moved more than
skin/2), forces with the half-step velocities (history increment and projection, Coulomb cap),
viscous drag, second half kick. :func:`setup` recomputes the forces at the current state without
the history increment but with the Coulomb cap, as LAMMPS does at the start of every ``run``
(and after each affine step).

Every function takes the parameters ``p`` (:class:`DEMParams` with array leaves) and the
particle constants ``q`` (:class:`Particles`) as arguments, so one compilation serves every
parameter value.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jamjax.cell import displace, min_image, shear_cell
from jamjax.dem import contacts as dc
from jamjax.dem.forces import slot_forces
from jamjax.dem.params import DEMParams
from jamjax.dem.state import DEMState, Diagnostics, Status
from jamjax.packing import masses, moments_of_inertia


class Particles(NamedTuple):
    """Per-particle constants (float64): radius, mass, inertia (N,); radius_ext, mass_ext (N + 1,)
    with a 0 radius and unit mass for the empty-slot index N."""

    radius: jax.Array
    mass: jax.Array
    radius_ext: jax.Array
    mass_ext: jax.Array
    inertia: jax.Array


def particles(radii) -> Particles:
    r = np.asarray(radii, np.float64)
    m = masses(r)
    f64 = lambda x: jnp.asarray(x, jnp.float64)  # noqa: E731
    return Particles(f64(r), f64(m), f64(np.append(r, 0.0)), f64(np.append(m, 1.0)), f64(moments_of_inertia(r)))


class Pairs(NamedTuple):
    """The occupied slots of one sample as a flat list of P pairs, fixed between two rebuilds:
    flat slot ``sel`` (``N K`` = padding, from :func:`select_slots`), row particle ``i`` and
    partner ``pf`` (``N`` = empty). A batch has a leading (B,)."""

    sel: jax.Array  # (P,)
    i: jax.Array  # (P,)
    pf: jax.Array  # (P,)


def select_slots(partner, n_pairs: int):
    """Flat indices (P,) of the occupied slots of ``partner`` (N, K) in row order, padded with
    ``N K``, and whether more than ``n_pairs`` = P slots are occupied (the list does not fit)."""
    n, k = partner.shape
    occupied = partner.reshape(n * k) < n
    sel = jnp.nonzero(occupied, size=n_pairs, fill_value=n * k)[0].astype(jnp.int32)
    return sel, jnp.sum(occupied) > n_pairs


def pair_list(partner, sel) -> Pairs:
    n, k = partner.shape
    pflat = partner.reshape(n * k)
    pf = jnp.concatenate([pflat, jnp.full((1,), n, pflat.dtype)])[sel]
    return Pairs(sel, jnp.minimum(sel // k, n - 1), pf)


def gather_history(history, pairs: Pairs):
    """The (P, 2) history of the pairs from the (N, K, 2) slots."""
    h = history.reshape(-1, 2)
    return jnp.concatenate([h, jnp.zeros((1, 2), h.dtype)])[pairs.sel]


def scatter_history(hist, pairs: Pairs, shape):
    """The (N, K, 2) slot history from the (P, 2) history of the pairs (zero in other slots)."""
    n, k = shape
    return jnp.zeros((n * k, 2), hist.dtype).at[pairs.sel].set(hist, mode="drop").reshape(n, k, 2)


PAIR_BLOCK = 4096  # pairs evaluated per block: a block's ~30 intermediate arrays stay in the L2 cache


def pair_forces(p: DEMParams, q: Particles, state: DEMState, i, pf, hist, update: bool, block: int | None = None):
    """Forces (N, 2), torques (N,) and new history (P, 2) of one sample from the flat list of
    pairs (i, pf) (P,) (``pf = N``: empty) with history ``hist`` (P, 2): the force on i is
    summed and the reaction on j scattered.

    Long lists are evaluated in blocks of ``block`` pairs (default :data:`PAIR_BLOCK`), one
    after the other, accumulating into the same force arrays: XLA:CPU materialises every
    intermediate of the force law over the whole list, which leaves the cache at large N."""
    fr = p.frictional
    n = state.position.shape[0]
    np_ = i.shape[0]
    block = block or PAIR_BLOCK
    f = jnp.zeros((n, 2))
    torque = jnp.zeros(n) if fr else None
    hists = []
    for a in range(0, np_, block):
        if a:  # block b starts when b - 1 is done
            f, torque = jax.lax.optimization_barrier((f, torque))
        f, torque, h = _block_forces(
            p, q, state, i[a : a + block], pf[a : a + block], hist[a : a + block] if fr else None, update, f, torque
        )
        hists.append(h)
    f = f - p.eta * state.velocity
    hist = (hists[0] if len(hists) == 1 else jnp.concatenate(hists)) if fr else None
    return f, torque, hist


def _block_forces(p, q, state, i, pf, hist, update, f, torque):
    fr = p.frictional
    n = state.position.shape[0]
    valid = pf < n
    pj = jnp.minimum(pf, n - 1)
    s = state.position
    dx, dy = min_image(s[i] - s[pj], state.cell.side, state.cell.tilt)
    mi = q.mass[i]
    mj = q.mass_ext[pf]
    meff = mi * mj / (mi + mj)
    v = state.velocity
    args = (dx, dy, valid, q.radius[i], q.radius_ext[pf], meff, v[i, 0], v[i, 1], v[pj, 0], v[pj, 1])
    if fr:
        w = state.omega
        out = slot_forces(p, *args, w[i], w[pj], hist, p.dt, update)
    else:
        out = slot_forces(p, *args)
    fij = jnp.stack([out.fx, out.fy], -1)
    # i is sorted (row order); empty slots (pf = N) drop, padding slots add exact zeros to N - 1
    f = f.at[i].add(fij, indices_are_sorted=True).at[pf].add(-fij, mode="drop")
    if fr:
        torque = torque.at[i].add(out.torque, indices_are_sorted=True).at[pf].add(out.torque_j, mode="drop")
    return f, torque, out.history


def forces(p: DEMParams, q: Particles, state: DEMState, update: bool, sel=None) -> DEMState:
    """Forces on the occupied slots ``sel`` (from :func:`select_slots`; None: every slot).

    The slots are evaluated as one flat list of pairs, the force on i summed and the reaction on
    j scattered, and the new history written back into the (N, K) slots (empty slots hold zero
    history)."""
    fr = p.frictional
    cl = state.contacts
    n, k = cl.partner.shape
    if sel is None:
        pf = cl.partner.reshape(n * k)
        i = jnp.repeat(jnp.arange(n, dtype=jnp.int32), k)
        hist = cl.history.reshape(n * k, 2) if fr else None
    else:
        pairs = pair_list(cl.partner, sel)
        i, pf = pairs.i, pairs.pf
        hist = gather_history(cl.history, pairs) if fr else None
    f, torque, hist = pair_forces(p, q, state, i, pf, hist, update)
    contacts = cl
    if fr:
        history = hist.reshape(n, k, 2) if sel is None else scatter_history(hist, pairs, (n, k))
        contacts = dataclasses.replace(cl, history=history)
    return dataclasses.replace(state, force=f, torque=torque, contacts=contacts)


def kick(p: DEMParams, q: Particles, state: DEMState) -> DEMState:
    """Half kick: v += dt/(2m) F, w += dt/(2I) tau (LAMMPS nve/sphere, disc inertia m r^2 / 2)."""
    v = state.velocity + ((0.5 * p.dt) / q.mass)[:, None] * state.force
    w = state.omega + (p.dt / (q.radius * q.radius * q.mass)) * state.torque if p.frictional else None
    return dataclasses.replace(state, velocity=v, omega=w)


def drift(p: DEMParams, state: DEMState) -> DEMState:
    return dataclasses.replace(
        state, position=displace(state.position, p.dt * state.velocity, state.cell.side, state.cell.tilt)
    )


def rebuild(p: DEMParams, q: Particles, grid: dc.Grid, state: DEMState) -> DEMState:
    cl = dc.build(state.position, state.cell.side, state.cell.tilt, q.radius, p.skin, grid, state.contacts)
    bits = jnp.where(cl.overflow, int(Status.OVERFLOW), 0) | jnp.where(cl.lost, int(Status.LOST_CONTACT), 0)
    return dataclasses.replace(state, contacts=cl, status=state.status | bits.astype(jnp.int32))


def need_rebuild(p: DEMParams, state: DEMState, lim=None):
    return dc.needs_rebuild(state.position, state.cell.side, state.cell.tilt, state.contacts, p.skin, lim)


def finite(state: DEMState) -> DEMState:
    ok = (
        jnp.all(jnp.isfinite(state.position))
        & jnp.all(jnp.isfinite(state.velocity))
        & jnp.all(jnp.isfinite(state.force))
    )
    if state.omega is not None:
        ok = ok & jnp.all(jnp.isfinite(state.omega))
    bit = jnp.where(ok, 0, int(Status.NONFINITE)).astype(jnp.int32)
    return dataclasses.replace(state, status=state.status | bit)


def setup(p: DEMParams, q: Particles, grid: dc.Grid, state: DEMState) -> DEMState:
    """Rebuild, then LAMMPS run-setup forces (no history increment; the Coulomb cap applies)."""
    return finite(forces(p, q, rebuild(p, q, grid, state), False))


def affine(p: DEMParams, q: Particles, grid: dc.Grid, state: DEMState, dg) -> DEMState:
    """Affine strain step ``dg`` (positions only: a change of the cell at fixed fractional
    coordinates, remapped past |tilt| = 1/2), then :func:`setup`."""
    cell, s = shear_cell(state.cell, state.position, dg)
    return setup(p, q, grid, dataclasses.replace(state, position=s, cell=cell))


def step(p: DEMParams, q: Particles, grid: dc.Grid, state: DEMState) -> DEMState:
    """One time step of one sample (a rebuild through ``lax.cond``; overflow only flagged)."""
    state = drift(p, kick(p, q, state))
    state = jax.lax.cond(need_rebuild(p, state), lambda st: rebuild(p, q, grid, st), lambda st: st, state)
    state = kick(p, q, forces(p, q, state, True))
    return dataclasses.replace(state, step=state.step + 1)


def diagnostics(p: DEMParams, q: Particles, state: DEMState) -> Diagnostics:
    cl = state.contacts
    n = state.position.shape[0]
    pt = cl.partner
    pj = jnp.minimum(pt, n - 1)
    s = state.position
    dx, dy = min_image(s[:, None, :] - s[pj], state.cell.side, state.cell.tilt)
    radsum = q.radius[:, None] + q.radius_ext[pt]
    rsq = dx * dx + dy * dy
    touch = (pt < n) & (rsq < radsum * radsum)
    delta = jnp.where(touch, radsum - jnp.sqrt(jnp.where(touch, rsq, 1.0)), 0.0)
    n_c = jnp.sum(touch)
    ke = 0.5 * jnp.sum(q.mass[:, None] * state.velocity**2)
    elastic = 0.5 * p.kn * jnp.sum(delta**2)
    if p.frictional:
        rot = 0.5 * jnp.sum(q.inertia * state.omega**2)
        elastic = elastic + 0.5 * p.kt * jnp.sum(cl.history**2)
    else:
        rot = jnp.zeros(())
    fmax = jnp.sqrt(jnp.max(jnp.sum(state.force**2, -1)))
    return Diagnostics(ke, rot, n_c, 2.0 * n_c / n, fmax, elastic)
