"""One quasi-static relaxation of a batch of DEM samples: damped DEM or FIRE, until mechanical
equilibrium, vanishing contact forces, the kinetic threshold or the step cap.

The criteria are checked every ``protocol.check_every`` steps, per sample (a relaxed sample is
frozen while the others go on), in this order:

- ``force``: ``sum_i |F_i| < force_tol`` and ``sum_i |T_i| < torque_tol`` (mechanical equilibrium
  of forces and torques; ``F_i`` is the total force of the last evaluation, contacts plus drag),
  and, with ``balance_tol > 0``, ``max_i |F_i| < balance_tol <|f_c|>`` (balance relative to the
  contact forces, which an absolute tolerance does not give a barely jammed state);
- ``free``: ``sum_c |f_c| < force_tol`` over the contacts (no contact forces left: an unjammed
  packing whose overlaps are gone);
- ``kinetic``: kinetic energy below ``ke_tol`` (after at least one check interval; off with 0);
- ``cap``: ``max_relax_steps`` DEM steps (a warning, counted in summary.json).

``relax = "damped"``: the DEM time steps of the finite-rate protocol (the paper's relaxation).
``relax = "fire"``: FIRE on the DEM dynamics (:mod:`jamjax.dem.relax`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jamjax import dem
from jamjax.dem import contacts as dc

# steps.csv relax_criterion: the index of the criterion that ended the last relaxation of the step
CRITERIA = ("start", "force", "kinetic", "cap", "nonfinite", "free")


def residuals(states, tables) -> dict:
    """(B,) arrays: ``sum_force`` = sum_i |F_i|, ``sum_torque`` = sum_i |T_i|, ``sum_contact`` =
    sum_c |f_c| and ``max_force_ratio`` = max_i |F_i| / <|f_c|> (0 without contacts), from the
    states and their contact tables (:func:`jamjax.dem.contact_forces`)."""
    f = np.linalg.norm(np.asarray(states.force), axis=-1)
    t = np.zeros(f.shape) if states.torque is None else np.abs(np.asarray(states.torque))
    fc = [np.linalg.norm(ct["force"], axis=1) for ct in tables]
    mean = np.array([c.mean() if c.size else 0.0 for c in fc])
    return dict(
        sum_force=f.sum(-1),
        sum_torque=t.sum(-1),
        sum_contact=np.array([c.sum() for c in fc]),
        max_force_ratio=np.where(mean > 0, f.max(-1) / np.where(mean > 0, mean, 1.0), 0.0),
    )


def _take(tree, idx):
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a)[idx], tree)


def _put(states, idx, new):
    """``states`` with samples ``idx`` replaced by ``new`` (contact slots brought to ``new``'s)."""
    if states.contacts.capacity != new.contacts.capacity:
        states = dataclasses.replace(states, contacts=dc.resize(states.contacts, new.contacts.capacity))
    return jax.tree_util.tree_map(lambda a, b: jnp.asarray(a).at[idx].set(b), states, new)


def relax_cycle(sim, states, frozen, pc: dict, kinetic):
    """Relax a batch after its affine step.

    Args:
      sim: the :class:`jamjax.dem.Simulator`; states: the batch after the affine step (setup forces);
      frozen (B,): samples left as they are (failed ones); pc: the scene's ``protocol`` table
      (relax, force_tol, torque_tol, balance_tol, ke_tol, max_relax_steps, check_every); kinetic(states,
      tables) -> (B,) the kinetic energy of the criterion.
    Returns ``(states, steps (B,), reasons (B,) of CRITERIA names)``.
    """
    b = int(np.asarray(states.step).shape[0])
    torque_tol = pc["torque_tol"] or pc["force_tol"]
    fire = pc["relax"] == "fire"
    fs = sim.fire_start(b) if fire else None
    steps = np.zeros(b, np.int64)
    reason = np.full(b, "", object)
    done = np.asarray(frozen, bool).copy()
    while True:
        tables = dem.contact_forces(sim, states)
        r = residuals(states, tables)
        open_ = ~done
        new_force = open_ & (r["sum_force"] < pc["force_tol"]) & (r["sum_torque"] < torque_tol)
        if pc.get("balance_tol", 0.0) > 0:
            new_force &= r["max_force_ratio"] < pc["balance_tol"]
        new_free = open_ & ~new_force & (r["sum_contact"] < pc["force_tol"])
        rest = open_ & ~new_force & ~new_free
        # right after the affine step the particles are at rest: the kinetic criterion only counts
        # once the relaxation has run
        new_ke = rest & (steps > 0) & (kinetic(states, tables) < pc["ke_tol"]) if pc["ke_tol"] > 0 else rest & False
        new_cap = rest & ~new_ke & (steps >= pc["max_relax_steps"])
        for mask, name in ((new_force, "force"), (new_free, "free"), (new_ke, "kinetic"), (new_cap, "cap")):
            reason[mask] = name
        done |= new_force | new_free | new_ke | new_cap
        if done.all():
            return states, steps, reason
        n = int(min(pc["check_every"], pc["max_relax_steps"] - steps[~done].min()))
        # only the samples still relaxing run (each sample's arithmetic is its own: the same bits)
        idx = np.flatnonzero(~done)
        sub = _take(states, idx)
        if fire:
            new, fs_new = sim.fire(sub, _take(fs, idx), n)
            fs = type(fs)(*(np.asarray(a).copy() for a in fs))
            for a, c in zip(fs, fs_new):
                a[idx] = np.asarray(c)
        else:
            new = sim.run(sub, n, chunk=n)
        states = _put(states, idx, new)
        steps[~done] += n
        nonfinite = (np.asarray(states.status) & int(dem.NONFINITE)) != 0
        reason[nonfinite & ~done] = "nonfinite"
        done |= nonfinite
