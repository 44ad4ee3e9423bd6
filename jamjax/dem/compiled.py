"""The jitted batched DEM functions for one static structure (grid and pair-list size).

:func:`compiled` returns a :class:`Compiled` named tuple; it is cached, so every simulator of
the same N, capacities and structure shares one compilation (parameters, particle constants and
dt are run-time arguments).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jamjax.cell import shear_cell
from jamjax.dem import contacts as dc
from jamjax.dem import integrate as ig
from jamjax.dem.state import DEMState, Status

UNROLL = 16  # largest group of samples whose force evaluation is unrolled in the chunk


class Compiled(NamedTuple):
    """Jitted functions of (params, particles, ...): ``chunk(p, q, states, n_steps)``,
    ``cycles(p, q, states, n_cycles, dg, n_steps)`` (finite-rate shear: n_cycles times an affine
    step dg and n_steps time steps), ``affine(p, q, states, dg)``, ``setup(p, q, states)``
    (batched); ``step(p, q, state)``, ``diagnostics(p, q, state)`` (one sample)."""

    chunk: Callable
    cycles: Callable
    affine: Callable
    setup: Callable
    step: Callable
    diagnostics: Callable


def _select(n_pairs: int, state: DEMState):
    """(state with OVERFLOW set if the occupied slots exceed P, flat occupied-slot indices)."""
    sel, over = ig.select_slots(state.contacts.partner, n_pairs)
    status = state.status | jnp.where(over, int(Status.OVERFLOW), 0).astype(jnp.int32)
    return dataclasses.replace(state, status=status), sel


def _each(f, *xs):
    return jax.lax.map(lambda a: f(*a), xs)


def _each_unrolled(f, *xs):
    """``f`` on every sample, one after the other, unrolled in groups of up to UNROLL."""
    b = jax.tree_util.tree_leaves(xs)[0].shape[0]
    if b > UNROLL:
        g = UNROLL
        while b % g:
            g -= 1
        grouped = jax.tree_util.tree_map(lambda a: a.reshape((b // g, g) + a.shape[1:]), xs)
        out = jax.lax.map(lambda a: _each_unrolled(f, *a), grouped)
        return jax.tree_util.tree_map(lambda a: a.reshape((b,) + a.shape[2:]), out)
    outs = []
    for k in range(b):
        x = jax.tree_util.tree_map(lambda a: a[k], xs)
        if outs:  # one sample after the other: sample k starts when k - 1 is done
            x, outs[-1] = jax.lax.optimization_barrier((x, outs[-1]))
        outs.append(f(*x))
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *outs)


def _chunk_fn(grid: dc.Grid, n_pairs: int):
    """The batched chunk of time steps (not jitted).

    ``n_pairs`` (P) is the length of the flat list of occupied slots the time steps evaluate;
    it is recomputed at every rebuild (and at the start of a chunk) and carried in the loop.

    The samples of a batch are evaluated one after the other, so that the working set of one
    sample's pair list stays in the cache (one flat list over the batch, or a vmap, does not).
    The forces are unrolled over the samples, chained by optimization barriers (a lax.map body
    runs slower on XLA:CPU than the same code unrolled; docs/performance.md, "Measured
    choices"), in lax.map groups of up to UNROLL samples; rebuilds go through
    lax.map. Between two rebuilds the history lives only in the pair layout (B, P, 2), carried
    in the loop; the (B, N, K, 2) slot history is rebuilt from it at a rebuild (which needs it)
    and at the end of the chunk, so a time step touches no (B, N, K) array.
    """

    def open_pairs(p, st):
        """(states without slot history, pair lists, pair history) after a (re)build."""

        def one(x):
            x, sel = _select(n_pairs, x)
            pairs = ig.pair_list(x.contacts.partner, sel)
            hist = ig.gather_history(x.contacts.history, pairs) if p.frictional else None
            return x, pairs, hist

        st, pairs, hist = _each(one, st)
        if p.frictional:
            st = dataclasses.replace(st, contacts=dataclasses.replace(st.contacts, history=None))
        return st, pairs, hist

    def close_pairs(p, st, pairs, hist):
        if not p.frictional:
            return st
        history = _each(lambda pr, h, x: ig.scatter_history(h, pr, x.shape), pairs, hist, st.contacts.partner)
        return dataclasses.replace(st, contacts=dataclasses.replace(st.contacts, history=history))

    def rebuild(p, q, a):
        return open_pairs(p, _each(lambda x: ig.rebuild(p, q, grid, x), close_pairs(p, *a)))

    def body(p, q, carry, rmax=None):
        st, pairs, hist, built = carry
        st = jax.vmap(lambda x: ig.drift(p, ig.kick(p, q, x)))(st)
        if rmax is None:  # the plain rule: every list was built in its current cell
            need = jnp.any(jax.vmap(lambda x: ig.need_rebuild(p, x))(st))
        else:
            need, built = kept_test(p, st, built, rmax)
        st, pairs, hist = jax.lax.cond(need, lambda a: rebuild(p, q, a), lambda a: a, (st, pairs, hist))
        # only what the forces read is sliced per sample
        slim = dataclasses.replace(st, force=None, torque=None, contacts=None, step=None, status=None)
        f, torque, hist = _each_unrolled(
            lambda x, pr, h: ig.pair_forces(p, q, x, pr.i, pr.pf, h, True), slim, pairs, hist
        )
        st = jax.vmap(lambda x: ig.kick(p, q, x))(dataclasses.replace(st, force=f, torque=torque))
        return dataclasses.replace(st, step=st.step + 1), pairs, hist, built

    def run_chunk(p, q, states, n_steps, built=None, rmax=None):
        """``n_steps`` time steps; with ``built`` (B,), the tilts of the lists' builds, and ``rmax``,
        the skin test of lists kept across affine steps (:func:`kept_test`); returns the states, or
        (the states, built)."""
        carry = (*open_pairs(p, states), states.cell.tilt if built is None else built)
        carry = jax.lax.fori_loop(0, n_steps, lambda _, a: body(p, q, a, rmax), carry)
        out = jax.vmap(ig.finite)(close_pairs(p, *carry[:3]))
        return out if built is None else (out, carry[3])

    return run_chunk


def kept_test(p, states: DEMState, built, rmax):
    """(whether the batch needs a rebuild, the build tilts after it): some sample's list, built at
    tilt ``built`` (B,), fails the skin test of its sheared cell (:func:`jamjax.dem.contacts.skin_lim`);
    the batch is rebuilt together, so then every build tilt becomes the current one."""
    lim = jax.vmap(lambda x, b: dc.skin_lim(p.skin, x.cell.tilt, b, rmax))(states, built)
    need = jnp.any(jax.vmap(lambda x, m: ig.need_rebuild(p, x, m))(states, lim))
    return need, jnp.where(need, states.cell.tilt, built)


def _cycles_fn(grid: dc.Grid, n_pairs: int):
    """Finite-rate shear in one call: ``n_cycles`` times {affine step ``dg`` with setup forces (as
    LAMMPS ``change_box ... remap`` then ``run``), then ``n_steps`` time steps}.

    The neighbour lists are kept across the affine steps while they hold every touching pair of the
    sheared cell (the rule of :func:`jamjax.dem.kernel.skin_lim`, as the numba engine): the batch is
    rebuilt at a cycle's setup or a time step only when some sample's list fails that test, and,
    at the end of the call, where a list was built at another tilt, so that every returned state
    passes the plain skin test in its own cell. A remapped sample counts as built nowhere. A rebuild
    changes no touching pair (the slots are sorted), so this is a rebuild every cycle, bit for bit
    while a sample's N K slots fit one block of :data:`jamjax.dem.integrate.PAIR_BLOCK`; beyond,
    the blocked sums (the setup's over the slots, the steps' over the occupied pairs) follow the
    pairs' places, which the stale pairs of a kept list shift, and agree to round-off."""
    run_chunk = _chunk_fn(grid, n_pairs)

    def rebuild_all(p, q, st):
        return _each(lambda x: ig.rebuild(p, q, grid, x), st)

    def cycles(p, q, states, n_cycles, dg, n_steps):
        rmax = jnp.max(q.radius)

        def one(_, carry):
            st, built = carry
            cell, s = shear_cell(st.cell, st.position, dg)
            built = jnp.where(cell.tilt != st.cell.tilt + dg, jnp.nan, built)  # remapped: built nowhere
            st = dataclasses.replace(st, position=s, cell=cell)
            need, built = kept_test(p, st, built, rmax)
            st = jax.lax.cond(need, lambda a: rebuild_all(p, q, a), lambda a: a, st)
            st = jax.vmap(lambda x: ig.finite(ig.forces(p, q, x, False)))(st)  # the setup forces
            return run_chunk(p, q, st, n_steps, built, rmax)

        st, built = jax.lax.fori_loop(0, n_cycles, one, (states, states.cell.tilt))
        stale = jnp.any(built != st.cell.tilt)  # NaN compares unequal: rebuilt
        return jax.lax.cond(stale, lambda a: rebuild_all(p, q, a), lambda a: a, st)

    return cycles


@functools.lru_cache(maxsize=None)
def compiled(grid: dc.Grid, n_pairs: int) -> Compiled:
    """Jitted batched functions for one static structure (shared by all simulators)."""
    return Compiled(
        chunk=jax.jit(_chunk_fn(grid, n_pairs)),
        cycles=jax.jit(_cycles_fn(grid, n_pairs)),
        affine=jax.jit(lambda p, q, states, dg: jax.vmap(lambda st: ig.affine(p, q, grid, st, dg))(states)),
        setup=jax.jit(lambda p, q, states: jax.vmap(lambda st: ig.setup(p, q, grid, st))(states)),
        step=jax.jit(lambda p, q, st: ig.step(p, q, grid, st)),
        diagnostics=jax.jit(ig.diagnostics),
    )


@functools.lru_cache(maxsize=None)
def sharded_chunk(grid: dc.Grid, n_pairs: int, n_devices: int) -> Callable:
    """The chunk with the batch split over ``n_devices`` local devices (e.g. CPU devices from
    ``XLA_FLAGS=--xla_force_host_platform_device_count=D``): each device runs its samples
    independently (its own rebuild decisions; no communication inside the chunk)."""
    from jax.sharding import Mesh
    from jax.sharding import PartitionSpec as P

    mesh = Mesh(np.array(jax.local_devices()[:n_devices]), ("batch",))
    return jax.jit(
        jax.shard_map(
            _chunk_fn(grid, n_pairs),
            mesh=mesh,
            in_specs=(P(), P(), P("batch"), P()),
            out_specs=P("batch"),
            check_vma=False,
        )
    )
