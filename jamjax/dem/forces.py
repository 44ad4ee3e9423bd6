"""The frictional contact force law (physics.md section 5, LAMMPS ``gran/hooke/history``).

Linear spring-dashpot normal force, linear tangential spring on a history displacement ``xi``
with tangential dashpot, Coulomb cap and torques. The arithmetic follows LAMMPS'
``PairGranHookeHistory::compute`` operation by operation (2D: the z components vanish), so that
jamjax and LAMMPS agree to round-off.

Everything here is elementwise over contact *slots*: arrays of any shape (in jamjax, (N, K): K
candidate partners per particle, each pair held once). ``d = x_i - x_j`` is the minimum-image
separation; j gets the opposite force and the torque ``torque_j``. The parameters come from
:class:`jamjax.dem.DEMParams` (numbers or traced arrays).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from jamjax.dem.params import DEMParams


class SlotForces(NamedTuple):
    """Per-slot results, all of the slot array shape S.

    fx, fy: force on i from j (j gets -fx, -fy). torque, torque_j: torques on i and j (about z)
    (LAMMPS: tau_i = -R_i (n x F_t), tau_j = -R_j (n x F_t)). history: (S + (2,)) new xi, zero
    where not touching, or None (frictionless). touch: bool, in contact. fn_mag, ft_mag: normal
    and tangential force magnitudes (|ccel r|, |F_t|).
    """

    fx: jnp.ndarray
    fy: jnp.ndarray
    torque: jnp.ndarray | None
    torque_j: jnp.ndarray | None
    history: jnp.ndarray | None
    touch: jnp.ndarray
    fn_mag: jnp.ndarray
    ft_mag: jnp.ndarray


def _safe_norm(a, b):
    s = a * a + b * b
    pos = s > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, s, 1.0)), 0.0)


def slot_forces(
    law: DEMParams,
    dx,
    dy,
    valid,
    radi,
    radj,
    meff,
    vix,
    viy,
    vjx,
    vjy,
    wi=None,
    wj=None,
    history=None,
    dt=0.0,
    update_history: bool = True,
) -> SlotForces:
    """Contact forces on ``i`` from ``j`` for every slot.

    Args:
      law: the parameters (:class:`jamjax.dem.DEMParams`; kn, kt, gn, gt, mu and frictional are used).
      dx, dy: ``x_i - x_j`` (minimum image), shape S.
      valid: bool S, the slot holds a real partner.
      radi, radj, meff: radii and effective mass ``m_i m_j / (m_i + m_j)``, shape S.
      vix, viy, vjx, vjy: translational velocities of i and j, shape S.
      wi, wj: angular velocities (z) of i and j, shape S (frictional only).
      history: xi, shape S + (2,) (frictional only).
      dt: time step (for the history increment).
      update_history: ``True`` in a time step (xi += v_tr dt, then projected onto the tangent
        plane); ``False`` in a LAMMPS-style setup (no increment, no projection; the Coulomb cap
        still rescales xi).
    """
    radsum = radi + radj
    rsq = dx * dx + dy * dy
    touch = valid & (rsq < radsum * radsum)
    rsq_s = jnp.where(touch, rsq, 1.0)
    r = jnp.sqrt(rsq_s)
    rinv = 1.0 / r
    rsqinv = 1.0 / rsq_s
    vr1 = vix - vjx
    vr2 = viy - vjy
    vnnr = vr1 * dx + vr2 * dy
    damp = meff * law.gn * vnnr * rsqinv
    ccel = law.kn * (radsum - r) * rinv - damp
    ccel = jnp.where(touch, ccel, 0.0)
    fn_mag = jnp.abs(ccel * r)
    if not law.frictional:
        fx = dx * ccel
        fy = dy * ccel
        return SlotForces(fx, fy, None, None, None, touch, fn_mag, jnp.zeros_like(fn_mag))

    vn1 = dx * vnnr * rsqinv
    vn2 = dy * vnnr * rsqinv
    vt1 = vr1 - vn1
    vt2 = vr2 - vn2
    wr3 = (radi * wi + radj * wj) * rinv
    vtr1 = vt1 + dy * wr3
    vtr2 = vt2 - dx * wr3
    s1 = history[..., 0]
    s2 = history[..., 1]
    if update_history:
        s1 = s1 + vtr1 * dt
        s2 = s2 + vtr2 * dt
    shrmag_pos = (s1 * s1 + s2 * s2) > 0  # LAMMPS tests shrmag != 0 before the projection
    if update_history:
        rsht = (s1 * dx + s2 * dy) * rsqinv
        s1 = s1 - rsht * dx
        s2 = s2 - rsht * dy
    gtm = meff * law.gt
    fs1 = -(law.kt * s1 + gtm * vtr1)
    fs2 = -(law.kt * s2 + gtm * vtr2)
    fs = _safe_norm(fs1, fs2)
    fn = law.mu * fn_mag
    slide = fs > fn
    ratio = fn / jnp.where(slide, fs, 1.0)
    c1 = gtm * vtr1 / law.kt
    c2 = gtm * vtr2 / law.kt
    rescale = slide & shrmag_pos
    s1 = jnp.where(rescale, ratio * (s1 + c1) - c1, s1)
    s2 = jnp.where(rescale, ratio * (s2 + c2) - c2, s2)
    fs1 = jnp.where(slide, jnp.where(shrmag_pos, fs1 * ratio, 0.0), fs1)
    fs2 = jnp.where(slide, jnp.where(shrmag_pos, fs2 * ratio, 0.0), fs2)
    fs1 = jnp.where(touch, fs1, 0.0)
    fs2 = jnp.where(touch, fs2, 0.0)
    s1 = jnp.where(touch, s1, 0.0)
    s2 = jnp.where(touch, s2, 0.0)
    fx = dx * ccel + fs1
    fy = dy * ccel + fs2
    tor3 = rinv * (dx * fs2 - dy * fs1)
    torque = -(radi * tor3)
    torque_j = -(radj * tor3)
    ft_mag = _safe_norm(fs1, fs2)
    return SlotForces(fx, fy, torque, torque_j, jnp.stack([s1, s2], -1), touch, fn_mag, ft_mag)
