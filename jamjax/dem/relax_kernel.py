"""FIRE on the DEM dynamics as a numba kernel: :mod:`jamjax.dem.relax` pair by pair.

Each iteration is the time step of :func:`jamjax.dem.kernel.run_steps` at the sample's own FIRE
time step (the same kick, drift, skin test, rebuild and force law, the history increment with
that step), then the FIRE update of :func:`jamjax.dem.relax.fire_update`. Samples run in
parallel threads. This module imports numba; import it only when the numba engine is used.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from jamjax.dem import kernel as kn
from jamjax.dem import kernel_host as kh
from jamjax.dem import kernel_law as kl
from jamjax.dem.relax import FireParams

# indices into FireParams.vector()
DT_MAX, N_MIN, F_INC, F_DEC, ALPHA_START, F_ALPHA, DRAG = (
    FireParams.FIELDS.index(k) for k in ("dt_max", "n_min", "f_inc", "f_dec", "alpha_start", "f_alpha", "drag")
)


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def _fire_update(vel, omega, force, torque, radius, dt, alpha, n_pos, fprm, frictional):
    """The FIRE mixing of one sample in place; returns the new (dt, alpha, n_pos)."""
    n = vel.shape[0]
    power = 0.0
    vsq = 0.0
    fsq = 0.0
    for i in range(n):
        power += force[i, 0] * vel[i, 0] + force[i, 1] * vel[i, 1]
        vsq += vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1]
        fsq += force[i, 0] * force[i, 0] + force[i, 1] * force[i, 1]
    if frictional:
        for i in range(n):
            r = radius[i]
            power += torque[i] * omega[i]
            vsq += (r * omega[i]) ** 2
            fsq += (torque[i] / r) ** 2
    if power > 0.0:
        scale = alpha * math.sqrt(vsq) / math.sqrt(fsq) if fsq > 0.0 else 0.0
        for i in range(n):
            vel[i, 0] = (1.0 - alpha) * vel[i, 0] + scale * force[i, 0]
            vel[i, 1] = (1.0 - alpha) * vel[i, 1] + scale * force[i, 1]
        if frictional:
            for i in range(n):
                omega[i] = (1.0 - alpha) * omega[i] + scale * torque[i] / (radius[i] * radius[i])
        n_pos += 1
        if n_pos > fprm[N_MIN]:
            dt = min(dt * fprm[F_INC], fprm[DT_MAX])
            alpha = alpha * fprm[F_ALPHA]
        return dt, alpha, n_pos
    for i in range(n):
        vel[i, 0] = 0.0
        vel[i, 1] = 0.0
    if frictional:
        for i in range(n):
            omega[i] = 0.0
    return dt * fprm[F_DEC], fprm[ALPHA_START], 0


@nb.njit(cache=True, fastmath=False, error_model="numpy", parallel=True)
def fire_steps(
    n_steps, frictional, pos, vel, omega, force, torque, ref, partner, hist, side, tilt, radius, mass, prm, grid, meta,
    status, done, fdt, falpha, fnpos, fprm,
):  # fmt: skip
    """``n_steps`` FIRE iterations of every sample, in place (arrays as in
    :func:`jamjax.dem.kernel.run_steps`; ``fdt``, ``falpha`` (B,) float64 and ``fnpos`` (B,)
    int64 the FIRE state; ``fprm`` the :meth:`FireParams.vector`). A sample stops at a rebuild
    that overflows or loses a contact (done < n_steps), as in ``run_steps``."""
    for b in nb.prange(pos.shape[0]):
        p = prm.copy()
        p[kn.ETA] = prm[kn.ETA] * fprm[DRAG]
        dt = fdt[b]
        alpha = falpha[b]
        n_pos = fnpos[b]
        pairs = kl.pairs_of(partner[b], hist[b], radius, mass, frictional)
        work = kl.work_buffers(partner.shape[2], partner.shape[1])
        stopped = False
        for s in range(n_steps):
            p[kn.DT] = dt
            kn._kick(vel[b], omega[b], force[b], torque[b], radius, mass, dt, frictional)
            if kn._drift_and_test(pos[b], vel[b], ref[b], side[b], tilt[b], dt, p[kn.SKIN]):
                kl.history_to_slots(pairs, hist[b], frictional)
                if kn._sample_rebuild(
                    b, pos, ref, partner, hist, side, tilt, radius, p, grid, meta, status, frictional
                ):
                    stopped = True
                    break
                pairs = kl.pairs_of(partner[b], hist[b], radius, mass, frictional)
            kn._pair_forces(
                pairs, work, pos[b], vel[b], omega[b], radius, side[b], tilt[b], p, frictional, True, force[b],
                torque[b],
            )  # fmt: skip
            kn._kick(vel[b], omega[b], force[b], torque[b], radius, mass, dt, frictional)
            done[b] += 1
            dt, alpha, n_pos = _fire_update(
                vel[b], omega[b], force[b], torque[b], radius, dt, alpha, n_pos, fprm, frictional
            )
        if not stopped:
            kl.history_to_slots(pairs, hist[b], frictional)
        fdt[b] = dt
        falpha[b] = alpha
        fnpos[b] = n_pos
        if not stopped and not kn._finite(pos[b], vel[b], omega[b], force[b], frictional):
            status[b] |= kn.NONFINITE


def fire(model, states, fs, fp: FireParams, n_steps: int):
    """``n_steps`` FIRE iterations of a batch: ``(states, fs)`` (``fs`` a
    :class:`jamjax.dem.relax.FireState`; the inputs are left untouched)."""
    import jax.numpy as jnp

    from jamjax.dem.relax import FireState

    a = kh.to_arrays(model, states)
    fdt = np.array(fs.dt, np.float64, copy=True)
    falpha = np.array(fs.alpha, np.float64, copy=True)
    fnpos = np.array(fs.n_pos, np.int64, copy=True)
    fire_steps(
        int(n_steps), model.frictional, a["pos"], a["vel"], a["omega"], a["force"], a["torque"], a["ref"],
        a["partner"], a["hist"], a["side"], a["tilt"], model.radius, model.mass, model.prm, model.grid, a["meta"],
        a["status"], a["done"], fdt, falpha, fnpos, fp.vector(),
    )  # fmt: skip
    return kh.from_arrays(model, states, a), FireState(jnp.asarray(fdt), jnp.asarray(falpha), jnp.asarray(fnpos))
