"""Recursive rattler removal and the contact numbers Z, Z_NR, n_m, Z_mu."""

import numpy as np

from ._checks import Computed, NotComputedError, RigidityError, array
from ._checks import edges as _edges

RULES = ("frictionless", "frictional", "force_balanced")


class Rattlers(Computed):
    """Recursive rattler removal: ``Rattlers(rule="frictionless", mu=None).compute(...)``.

    Rules: ``"frictionless"`` removes particles with fewer than 3 contacts; ``"frictional"``
    (finite rate) fewer than 2; ``"force_balanced"`` fewer than 2, and also particles with exactly
    2 contacts at an angle theta (between the two contact directions, seen from the centre) with
    ``mu < tan(pi/2 - theta/2)``. Removal repeats until nothing changes.

    ``compute(pairs (M, 2), n_particles, branch=None (M, 2), mobilized=None (M,))``, or
    ``compute(contacts)`` with a computed :class:`Contacts`. ``branch`` is needed by
    ``force_balanced``.

    Results: rattler (N,) bool, n_nr, active (M,) bool (contacts between non-rattlers),
    z = 2 M / N, z_nr = 2 M_NR / N_NR, n_m = mobilized M_NR / N_NR, z_mu = z_nr - n_m
    (NaN where N_NR = 0).
    """

    def __init__(self, rule="frictionless", mu=None):
        if rule not in RULES:
            raise RigidityError(f"rule = {rule!r}; expected one of {RULES}")
        if rule == "force_balanced" and mu is None:
            raise RigidityError("rule 'force_balanced' needs mu")
        self.rule = rule
        self.mu = None if mu is None else float(mu)

    def compute(self, pairs, n_particles=None, branch=None, mobilized=None):
        if hasattr(pairs, "pairs") and n_particles is None:
            c = pairs
            pairs, n_particles, branch, mobilized = c.pairs, c.n_particles, c.branch, c.mobilized
        if n_particles is None:
            raise RigidityError("n_particles is required with a pairs array")
        n = int(n_particles)
        p = _edges(pairs, n)
        m = len(p)
        mob = np.zeros(m, bool) if mobilized is None else array("mobilized", mobilized, (m,), bool)
        if self.rule == "force_balanced":
            if branch is None:
                raise RigidityError("rule 'force_balanced' needs the branch vectors (M, 2)")
            br = array("branch", branch, (m, 2))
        zmin = 3 if self.rule == "frictionless" else 2
        active = np.ones(m, dtype=bool)
        rattler = np.zeros(n, dtype=bool)
        theta_max = np.pi - 2 * np.arctan(self.mu) if self.rule == "force_balanced" else None
        while True:
            z = np.bincount(p[active].ravel(), minlength=n)
            new = (z < zmin) & ~rattler
            if self.rule == "force_balanced":
                two = np.flatnonzero((z == 2) & ~rattler)
                if two.size:
                    new[two[self._pinched(p, br, active, two, theta_max)]] = True
            if not new.any():
                break
            rattler |= new
            active &= ~(rattler[p[:, 0]] | rattler[p[:, 1]])
        n_nr = int(n - rattler.sum())
        m_nr = int(active.sum())
        self.rattler = rattler
        self.active = active
        self.n_nr = n_nr
        self.z = 2 * m / n if n else np.nan
        self.z_nr = 2 * m_nr / n_nr if n_nr else np.nan
        self.n_m = int(mob[active].sum()) / n_nr if n_nr else np.nan
        self.z_mu = self.z_nr - self.n_m
        self._done = True
        return self

    @staticmethod
    def _pinched(p, br, active, two, theta_max):
        """For particles ``two`` with two active contacts: True where the angle between the
        contact directions is below ``theta_max = pi - 2 atan(mu)`` (cannot carry force)."""
        idx = np.flatnonzero(active)
        ends = np.concatenate([p[idx, 0], p[idx, 1]])
        vec = np.concatenate([br[idx], -br[idx]])  # direction from the particle to its contact
        sel = np.isin(ends, two)
        ends, vec = ends[sel], vec[sel]
        o = np.argsort(ends, kind="stable")
        ends, vec = ends[o], vec[o]
        a, b = vec[0::2], vec[1::2]
        cos = np.einsum("ij,ij->i", a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
        theta = np.arccos(np.clip(cos, -1, 1))
        pinched = theta < theta_max
        # map back to the order of `two`
        return pinched[np.searchsorted(ends[0::2], two)]

    def __getattr__(self, name):
        if name in ("rattler", "active", "n_nr", "z", "z_nr", "n_m", "z_mu"):
            raise NotComputedError(f"Rattlers: call compute first (before reading {name})")
        raise AttributeError(name)
