"""Contact networks of disks in a (tilted) periodic cell."""

import numpy as np
from numba import njit

from ._checks import Computed, NotComputedError, RigidityError, array
from ._checks import box as _box
from ._checks import edges as _edges


def minimum_image(dr, box):
    """Minimum-image vectors (M, 2) of separations ``dr`` (M, 2) in the cell ``box`` (2, 2);
    ``box=None`` leaves them as they are. Valid for |tilt| <= 1/2 and short separations."""
    if box is None:
        return dr
    s = np.linalg.solve(box, dr.T)
    s -= np.round(s)
    return (box @ s).T


@njit(cache=True)
def _cell_pairs(frac, nx, ny, cut_ok):
    """Candidate pairs i < j from a grid of nx x ny cells in fractional space (periodic)."""
    n = frac.shape[0]
    cx = np.minimum((frac[:, 0] * nx).astype(np.int64), nx - 1)
    cy = np.minimum((frac[:, 1] * ny).astype(np.int64), ny - 1)
    cell = cy * nx + cx
    order = np.argsort(cell)
    start = np.zeros(nx * ny + 1, dtype=np.int64)
    for i in range(n):
        start[cell[i] + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    cap = 64 * n + 16
    pi = np.empty(cap, dtype=np.int64)
    pj = np.empty(cap, dtype=np.int64)
    m = 0
    for a in range(n):
        i = order[a]
        x0, y0 = cx[i], cy[i]
        for dy in range(-1, 2):
            for dx in range(-1, 2):
                c = ((y0 + dy) % ny) * nx + (x0 + dx) % nx
                for b in range(start[c], start[c + 1]):
                    j = order[b]
                    if j <= i:
                        continue
                    if m == cap:
                        cap *= 2
                        pi2 = np.empty(cap, dtype=np.int64)
                        pj2 = np.empty(cap, dtype=np.int64)
                        pi2[:m] = pi[:m]
                        pj2[:m] = pj[:m]
                        pi, pj = pi2, pj2
                    pi[m] = i
                    pj[m] = j
                    m += 1
    return pi[:m], pj[:m]


def find_pairs(positions, box, r_cut):
    """Pairs (M, 2) i < j closer than ``r_cut`` (minimum image), with branch vectors (M, 2)
    from i to j. Cell list in fractional coordinates; brute force for small systems."""
    x = positions
    n = len(x)
    if box is not None:
        frac = np.linalg.solve(box, x.T).T
        frac -= np.floor(frac)
        lx, xy, ly = box[0, 0], box[0, 1], box[1, 1]
        nx = int(lx / (r_cut * (1.0 + abs(xy) / ly)))
        ny = int(ly / r_cut)
    else:
        lo = x.min(axis=0) if n else np.zeros(2)
        ext = (x.max(axis=0) - lo) if n else np.ones(2)
        ext = np.maximum(ext, r_cut) * (1 + 1e-9) + r_cut
        frac = (x - lo) / ext
        nx, ny = int(ext[0] / r_cut), int(ext[1] / r_cut)
    if nx >= 3 and ny >= 3 and n > 64:
        pi, pj = _cell_pairs(frac, nx, ny, True)
    else:
        pi, pj = np.triu_indices(n, 1)
    dr = minimum_image(x[pj] - x[pi], box)
    d2 = np.einsum("ij,ij->i", dr, dr)
    keep = d2 < r_cut * r_cut
    pairs = np.stack([pi[keep], pj[keep]], axis=1).astype(np.int64)
    o = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return pairs[o], dr[keep][o]


def mobilized(f_n, f_t, mu, delta_m=1e-12):
    """The one rule for a mobilized (sliding) contact: ``|f_t| / |f_n| > mu - delta_m``.

    ``f_n``, ``f_t`` (M,) normal and tangential forces (signs ignored), ``mu`` the friction
    coefficient, ``delta_m`` an absolute tolerance on the ratio (1e-12: the Coulomb cap, reached
    to round-off). A contact with ``f_n = 0`` counts as mobilized (it cannot resist sliding).
    Returns (M,) bool."""
    fn, ft = np.abs(np.asarray(f_n, np.float64)), np.abs(np.asarray(f_t, np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(fn > 0, ft / np.where(fn > 0, fn, 1.0), np.inf) > float(mu) - float(delta_m)


def force_carrying(f_n, threshold=0.0):
    """The one rule for a contact that carries force: ``|f_n| > threshold * mean(|f_n|)`` over the
    contacts given (a frame's). ``threshold = 0`` keeps every contact (geometric contacts).
    Returns (M,) bool."""
    fn = np.abs(np.asarray(f_n, np.float64))
    if threshold <= 0 or fn.size == 0:
        return np.ones(fn.shape, bool)
    return fn > float(threshold) * float(fn.mean())


class Contacts(Computed):
    """Contact network:
    ``Contacts(contact_tol=1e-11, mu=None, delta_m=1e-12, force_threshold=0.0).compute(...)``.

    ``compute(positions (N, 2), radii (N,), box (2, 2) or None, pairs=None, f_n=None, f_t=None)``.
    Without ``pairs``, contacts are the pairs with ``r_ij < R_i + R_j - contact_tol`` (minimum image
    in the tilted cell ``[[Lx, xy], [0, Ly]]``). With ``pairs`` (M, 2) given, they are taken as they
    are. With ``f_n``, ``f_t`` (M,) and ``mu``, a contact is mobilized by :func:`mobilized`
    (``|f_t| / |f_n| > mu - delta_m``); with ``f_n`` and ``force_threshold > 0``, the contacts that
    do not carry force (:func:`force_carrying`: ``|f_n| <= force_threshold * mean |f_n|``) are
    dropped.

    Results: pairs (M, 2) int, branch (M, 2) vectors i -> j (x_j - x_i, length units; the sign
    convention of the whole ``rigidity`` package), distance (M,), mobilized (M,) bool (all False
    without forces), z (N,) contacts per particle, n_particles, n_contacts, n_weak (contacts
    dropped by the force threshold), kept (M_given,) bool (which given pairs were kept).
    """

    def __init__(self, contact_tol=1e-11, mu=None, delta_m=1e-12, force_threshold=0.0):
        self.contact_tol = float(contact_tol)
        self.mu = None if mu is None else float(mu)
        self.delta_m = float(delta_m)
        self.force_threshold = float(force_threshold)
        if self.mu is not None and self.mu < 0:
            raise RigidityError(f"mu = {mu!r} must be >= 0")
        if not (self.delta_m >= 0 and np.isfinite(self.delta_m)):
            raise RigidityError(f"delta_m = {delta_m!r} must be a finite number >= 0")
        if not (0 <= self.force_threshold < 1):
            raise RigidityError(f"force_threshold = {force_threshold!r}: give a fraction of the mean force in [0, 1)")

    def compute(self, positions, radii, box=None, pairs=None, f_n=None, f_t=None, branch=None):
        x = array("positions", positions, (None, 2))
        n = len(x)
        r = array("radii", radii, (n,))
        b = _box(box)
        if pairs is None:
            r_cut = 2 * float(r.max()) if n else 1.0
            p, dr = find_pairs(x, b, r_cut)
            d = np.sqrt(np.einsum("ij,ij->i", dr, dr))
            keep = d < r[p[:, 0]] + r[p[:, 1]] - self.contact_tol
            p, dr = p[keep], dr[keep]
        else:
            p = _edges(pairs, n)
            if branch is None:
                dr = minimum_image(x[p[:, 1]] - x[p[:, 0]], b)
            else:
                dr = array("branch", branch, (len(p), 2))
        m = len(p)
        mob = np.zeros(m, dtype=bool)
        kept = np.ones(m, dtype=bool)
        if f_n is not None or f_t is not None:
            if f_n is None or (f_t is not None and self.mu is None) or (f_t is None and self.mu is not None):
                raise RigidityError("mobilization needs f_n, f_t and mu together")
            fn = array("f_n", f_n, (m,))
            kept = force_carrying(fn, self.force_threshold)
            if f_t is not None:
                mob = mobilized(fn, array("f_t", f_t, (m,)), self.mu, self.delta_m)
            p, dr, mob = p[kept], dr[kept], mob[kept]
            m = len(p)
        self.kept = kept
        self.n_weak = int((~kept).sum())
        self.pairs = p
        self.branch = dr
        self.distance = np.sqrt(np.einsum("ij,ij->i", dr, dr))
        self.mobilized = mob
        self.z = np.bincount(p.ravel(), minlength=n).astype(np.int64)
        self.n_particles = n
        self.n_contacts = m
        self._done = True
        return self

    def __getattr__(self, name):
        if name in ("pairs", "branch", "distance", "mobilized", "z", "n_particles", "n_contacts", "n_weak", "kept"):
            raise NotComputedError(f"Contacts: call compute first (before reading {name})")
        raise AttributeError(name)
