"""DEM model parameters as one pytree, and the time step that goes with them.

:class:`DEMParams` is the only place the parameters and their defaults are written. It is a
pytree: the numbers are leaves, passed to the jitted functions as arguments (``jax.grad`` and
optax reach them; a new value does not recompile), ``frictional`` is static structure.
"""

from __future__ import annotations

import dataclasses
import math
import numbers

import jax
import jax.numpy as jnp
import numpy as np

from jamjax.errors import InputError
from jamjax.packing import masses


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DEMParams:
    """DEM parameters. Units: length = small diameter, mass from areal density 1.

    Attributes:
      kn, kt: normal and tangential stiffness (force / length).
      gn, gt: normal and tangential damping rates (1 / time; LAMMPS gamma_n, gamma_t; the
        dashpots are ``meff gn v_n`` and ``meff gt v_t``; paper gt = gn / 2).
      mu: Coulomb friction coefficient (mu = 0 is a valid frictional law: no tangential force).
      eta: global viscous drag on translations, F -= eta v (LAMMPS ``fix viscous``).
      dt: time step; 0 asks :func:`choose_dt` for the default ``t_c / 50`` (a built simulator
        holds the resolved value); refused above the dense-packing stability limit.
      skin: neighbour skin (candidates within R_i + R_j + skin).
      frictional: static. Carry rotations and tangential history; False is the frictionless
        DEM model (normal forces only, no history, no torques).
    """

    kn: float = 2.0
    kt: float = 2.0
    gn: float = 3.0
    gt: float = 1.5
    mu: float = 1.0
    eta: float = 3.0
    dt: float = 0.0
    skin: float = 0.3
    frictional: bool = dataclasses.field(default=True, metadata=dict(static=True))

    def checked(self) -> "DEMParams":
        """The same parameters as Python floats, refused with a clear message if impossible."""
        vals = {}
        for name in NUMBERS:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
                raise InputError(f"{name} = {v!r}: expected a finite number")
            v = float(v)
            if v < 0:
                raise InputError(f"{name} = {v}: must be >= 0")
            vals[name] = v
        if vals["kn"] <= 0:
            raise InputError(f"kn = {vals['kn']}: the normal stiffness must be > 0")
        if self.frictional and vals["kt"] <= 0:
            raise InputError(
                f"kt = {vals['kt']}: a frictional contact law needs kt > 0 (the history is rescaled by "
                f"1/kt); use frictional=False for a frictionless model"
            )
        if vals["skin"] <= 0:
            raise InputError(f"skin = {vals['skin']}: the neighbour skin must be > 0")
        return dataclasses.replace(self, **vals)

    def arrays(self) -> "DEMParams":
        """The numbers as float64 arrays (what the jitted functions receive)."""
        return dataclasses.replace(self, **{k: jnp.asarray(getattr(self, k), jnp.float64) for k in NUMBERS})

    def vector(self) -> np.ndarray:
        """The numbers as one float64 vector in the order of :data:`NUMBERS` (the numba kernels' ``prm``)."""
        return np.array([float(getattr(self, k)) for k in NUMBERS], np.float64)


# The numeric parameters in field order: the one definition of the parameter order (``checked``,
# ``arrays``, and the numba kernels' ``prm`` vector, whose index constants are generated from it).
NUMBERS = tuple(f.name for f in dataclasses.fields(DEMParams) if not f.metadata.get("static"))


def contact_time(kn: float, gn: float, meff: float) -> float:
    """Duration of a linear spring-dashpot contact, ``pi / sqrt(kn/meff - (gn/2)^2)``."""
    w2 = kn / meff - 0.25 * gn * gn
    if w2 <= 0:
        raise InputError(
            f"kn/meff - (gn/2)^2 = {w2:.6g} <= 0 (kn = {kn}, gn = {gn}, meff = {meff:.6g}): the contact "
            f"is overdamped and has no contact time; lower gn below {2 * math.sqrt(kn / meff):.6g} or set dt"
        )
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


# Most contacts a disk of the 1 : 1.4 mixture can have (a small disk among small ones, hexagonal).
Z_MAX = 6


def time_step_limits(radii, params: DEMParams) -> dict:
    """Default time step and stability limits for these radii and parameters.

    ``dt_limit_pair``: where one velocity-Verlet step of the stiffest isolated contact, the
    small-small pair, stops being stable: normal mode ``w^2 = kn/meff``, damping ``gn + eta/m``;
    tangential mode (sticking, with rotations) ``w^2 = 3 kt/meff``, damping ``3 gt + eta/m`` (the
    factor 3 is 1 + m R^2 / I for solid discs).

    ``dt_limit``: the limit for a dense packing, the one that is enforced. A disk with z contacts
    has modes up to z times stiffer (Gershgorin's bound on the mass-weighted stiffness matrix:
    w^2 <= z kn / meff for small disks), with up to z times the contact damping; with
    z = :data:`Z_MAX` the bound holds for any packing. Measured: a packing at phi = 0.9 at rest
    heats up at 0.8 dt_limit_pair and stays cold at 0.5 dt_limit_pair (docs/dem.md).

    ``dt_default``: ``t_c / 50``, or 0.9 ``dt_limit`` where that is smaller (very soft or
    strongly damped contacts). Returns ``{"dt_default", "dt_limit", "dt_limit_pair", "contact_time"}``.
    """
    p = params.checked()
    r = np.asarray(radii, np.float64)
    m_small = float(masses(r.min()))
    meff = 0.5 * m_small
    tc = contact_time(p.kn, p.gn, meff)
    drag = p.eta / m_small

    def limit(z):
        lim = _stable_limit(z * p.kn / meff, z * p.gn + drag)
        if p.frictional and p.mu > 0:
            lim = min(lim, _stable_limit(3.0 * z * p.kt / meff, 3.0 * z * p.gt + drag))
        return lim

    pair, dense = limit(1), limit(Z_MAX)
    return {"dt_default": min(tc / 50.0, 0.9 * dense), "dt_limit": dense, "dt_limit_pair": pair, "contact_time": tc}


def choose_dt(radii, params: DEMParams) -> float:
    """``params.dt`` checked against the dense-packing stability limit, or the default if 0."""
    lim = time_step_limits(radii, params)
    dt = float(params.dt)
    if dt == 0.0:
        return lim["dt_default"]
    if not (dt > 0 and math.isfinite(dt)):
        raise InputError(f"dt = {dt!r}: the time step must be positive (or 0 for the default)")
    if dt > lim["dt_limit"]:
        raise InputError(
            f"dt = {dt:.6g} is beyond the stability limit dt_max = {lim['dt_limit']:.6g} of a dense packing "
            f"({Z_MAX} small-small contacts on a disk; one isolated contact: {lim['dt_limit_pair']:.6g}; kn = "
            f"{params.kn}, kt = {params.kt}, gn = {params.gn}, eta = {params.eta}); use dt < {lim['dt_limit']:.6g} "
            f"(default {lim['dt_default']:.6g})"
        )
    return dt
