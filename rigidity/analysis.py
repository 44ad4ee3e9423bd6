"""One-call analysis of a snapshot: contacts, rattlers, pebble game, wrapping."""

import numpy as np

from ._checks import RigidityError
from .contacts import Contacts, force_carrying, mobilized
from .pebble import PebbleGame
from .percolation import Percolation
from .rattlers import Rattlers


def pebble_edges(pairs, k, mobilized=None):
    """Edges for the pebble game: one per contact for k = 2; for k = 3 two parallel edges per
    non-mobilized contact and one per mobilized contact. Returns (pairs, multiplicity (M,))."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if k == 3:
        mob = np.zeros(len(pairs), bool) if mobilized is None else np.asarray(mobilized, bool)
        return pairs, np.where(mob, 1, 2).astype(np.int64)
    return pairs, np.ones(len(pairs), dtype=np.int64)


def analyse(
    snap, k=2, l=2, mu=None, rattlers=None, contact_tol=1e-11, wrapping=None, delta_m=1e-12, force_threshold=0.0
):
    """Analyse a :class:`Snapshot`: returns a JSON-ready dict (the PebbleGame summary, plus
    ``n_contacts``, ``z``, and with ``rattlers`` (a rule name) ``n_rattlers``, ``z_nr``, ``n_m``,
    ``z_mu``, and, when the cell is known (``wrapping`` default: when a box and positions are
    there), ``n_wrapping`` and ``p_inf``) and the objects used, under the key ``"_objects"``.

    With contact forces in the snapshot, a contact is mobilized by :func:`rigidity.mobilized`
    (``mu``, ``delta_m``) and the contacts below ``force_threshold`` (:func:`rigidity.force_carrying`)
    are dropped (``n_weak`` counts them). Nodes are all particles (rattlers keep their node but
    lose their edges)."""
    n = snap.n_particles
    if snap.pairs is None:
        if snap.positions is None or snap.radii is None:
            raise RigidityError("snapshot has neither contacts nor positions and radii")
        c = Contacts(contact_tol=contact_tol).compute(snap.positions, snap.radii, snap.box)
        pairs, branch, mob = c.pairs, c.branch, c.mobilized
    else:
        pairs, branch = snap.pairs, snap.branch
        mob = snap.mobilized
        if mob is None and mu is not None and snap.f_n is not None and snap.f_t is not None:
            mob = mobilized(snap.f_n, snap.f_t, mu, delta_m)
    n_weak, multiplicity = 0, snap.multiplicity
    if snap.pairs is not None and snap.f_n is not None and force_threshold > 0:
        keep = force_carrying(snap.f_n, force_threshold)
        n_weak = int((~keep).sum())
        pairs = pairs[keep]
        branch = None if branch is None else np.asarray(branch)[keep]
        mob = None if mob is None else np.asarray(mob)[keep]
        multiplicity = None if multiplicity is None else np.asarray(multiplicity)[keep]
    res = {"n_contacts": int(len(pairs)), "n_weak": n_weak, "z": 2 * len(pairs) / n if n else float("nan")}
    objects = {}
    keep = np.ones(len(pairs), dtype=bool)
    if rattlers is not None:
        r = Rattlers(rattlers, mu=mu).compute(pairs, n, branch=branch, mobilized=mob)
        keep = r.active
        res.update(n_rattlers=int(r.rattler.sum()), z_nr=r.z_nr, n_m=r.n_m, z_mu=r.z_mu)
        objects["rattlers"] = r
    e, mult = pebble_edges(pairs[keep], k, None if mob is None else np.asarray(mob)[keep])
    if multiplicity is not None:
        mult = np.asarray(multiplicity)[keep]
    g = PebbleGame(k, l).compute(e, n, mult)
    objects["pebble"] = g
    summary = g.summary()
    summary.update(res)
    if wrapping is None:
        wrapping = snap.box is not None and branch is not None
    if wrapping:
        if snap.box is None or branch is None:
            raise RigidityError("the wrapping test needs the cell and branch vectors")
        pc = Percolation().compute(
            e,
            np.asarray(branch)[keep],
            snap.box,
            g.clusters,
            n,
            edge_cluster=None if l <= k else g.edge_cluster[: len(e)],
        )
        summary.update(n_wrapping=int(pc.wraps.sum()), p_inf=float(pc.p_inf))
        objects["percolation"] = pc
    summary["_objects"] = objects
    return summary
