"""The host side of the numba DEM engine: a batch of :class:`~jamjax.dem.state.DEMState` to the NumPy
arrays of the kernels of :mod:`jamjax.dem.kernel` and back, and the batched calls of
:class:`jamjax.dem.engine.NumbaEngine` (``run``, ``setup_states``, ``affine``, ``shear``).

This module imports numba (through :mod:`jamjax.dem.kernel`); import it only when the numba engine
is asked for.
"""

from __future__ import annotations

import numpy as np

from jamjax.dem import engine, kernel_cycles, kernel_split
from jamjax.dem.kernel import LOST_CONTACT, OVERFLOW, _check_compiled_constants, rebuild_sheared, setup
from jamjax.dem.kernel_step import run_steps


class Model:
    """What the kernels need of one simulator: parameters, particle constants, grid."""

    def __init__(self, params, radius, mass, nx: int, ny: int):
        self.frictional = bool(params.frictional)
        _check_compiled_constants()
        self.prm = params.vector()
        self.radius = np.ascontiguousarray(radius, np.float64)
        self.mass = np.ascontiguousarray(mass, np.float64)
        self.grid = np.array([nx, ny], np.int64)


def to_arrays(model: Model, states) -> dict:
    """Writable NumPy copies of a batch (the input states are left untouched)."""
    fr = model.frictional
    b = states.position.shape[0]
    c = states.contacts
    cp = lambda x, dt=np.float64: np.array(x, dtype=dt, order="C", copy=True)  # noqa: E731
    meta = np.stack(
        [np.asarray(x).astype(np.int64) for x in (c.max_candidates, c.max_cell, c.overflow, c.lost, c.builds)], -1
    )
    return dict(
        pos=cp(states.position),
        vel=cp(states.velocity),
        omega=cp(states.omega) if fr else np.zeros((b, 1)),
        force=cp(states.force),
        torque=cp(states.torque) if fr else np.zeros((b, 1)),
        ref=cp(c.reference),
        partner=cp(c.partner, np.int32),
        hist=cp(c.history) if fr else np.zeros((b, 1, 1, 2)),
        side=cp(states.cell.side),
        tilt=cp(states.cell.tilt),
        strain=cp(states.cell.strain),
        meta=np.ascontiguousarray(meta),
        status=cp(states.status, np.int32),
        done=np.zeros(b, np.int64),
        # the tilt of each list's build: a state's list passes the plain skin test in its own cell
        built=cp(states.cell.tilt),
    )


def from_arrays(model: Model, states, a: dict):
    """The batch ``states`` with the kernels' results ``a``."""
    import dataclasses

    import jax.numpy as jnp

    from jamjax.cell import Cell

    fr = model.frictional
    m = a["meta"]
    c = dataclasses.replace(
        states.contacts,
        partner=jnp.asarray(a["partner"]),
        history=jnp.asarray(a["hist"]) if fr else None,
        reference=jnp.asarray(a["ref"]),
        max_candidates=jnp.asarray(m[:, 0].astype(np.int32)),
        max_cell=jnp.asarray(m[:, 1].astype(np.int32)),
        overflow=jnp.asarray(m[:, 2] != 0),
        lost=jnp.asarray(m[:, 3] != 0),
        builds=jnp.asarray(m[:, 4].astype(np.int32)),
    )
    return dataclasses.replace(
        states,
        position=jnp.asarray(a["pos"]),
        velocity=jnp.asarray(a["vel"]),
        omega=jnp.asarray(a["omega"]) if fr else None,
        force=jnp.asarray(a["force"]),
        torque=jnp.asarray(a["torque"]) if fr else None,
        cell=Cell(jnp.asarray(a["side"]), jnp.asarray(a["tilt"]), jnp.asarray(a["strain"])),
        contacts=c,
        step=jnp.asarray(np.asarray(states.step) + a["done"]),
        status=jnp.asarray(a["status"]),
    )


def _parts(a: dict) -> int:
    """Threads each sample runs over (:func:`jamjax.dem.engine.split_parts`)."""
    import numba

    return engine.split_parts(a["pos"].shape[0], a["pos"].shape[1], numba.get_num_threads())


def _steps(model: Model, a: dict, n_steps: int) -> None:
    args = (
        int(n_steps), model.frictional, a["pos"], a["vel"], a["omega"], a["force"], a["torque"], a["ref"],
        a["partner"], a["hist"], a["side"], a["tilt"], model.radius, model.mass, model.prm, model.grid, a["meta"],
        a["status"], a["done"], a["built"],
    )  # fmt: skip
    parts = _parts(a)
    if parts > 1:  # fewer samples than threads: one sample after the other, each over `parts` threads
        for b in range(a["pos"].shape[0]):
            kernel_split.run_steps_split(b, parts, *args)
    else:
        run_steps(*args)


def _setup(model: Model, a: dict, keep: bool = False) -> None:
    """The run-setup forces; a rebuild first, or (``keep``) only where the list built at
    ``a["built"]`` no longer holds every touching pair (:func:`jamjax.dem.kernel.skin_lim`)."""
    if not keep:
        a["built"][:] = np.nan
    setup(
        model.frictional, a["pos"], a["vel"], a["omega"], a["force"], a["torque"], a["ref"], a["partner"], a["hist"],
        a["side"], a["tilt"], model.radius, model.mass, model.prm, model.grid, a["meta"], a["status"], a["built"],
    )  # fmt: skip


def _affine(a: dict, dg: float) -> None:
    """cell.shear_cell on the arrays: tilt and strain += dg at fixed s, remapped past 1/2 (a
    remapped sample's list counts as built nowhere: its positions moved against the reference)."""
    tilt = a["tilt"] + dg
    shift = np.round(tilt)
    a["tilt"] = tilt - shift
    a["pos"][..., 0] = np.mod(a["pos"][..., 0] + shift[:, None] * a["pos"][..., 1], 1.0)
    a["strain"] = a["strain"] + dg
    a["built"][shift != 0] = np.nan


def _transient(a: dict) -> bool:
    return bool(np.any(a["status"] & (OVERFLOW | LOST_CONTACT)))


def run(model: Model, states, n_steps: int):
    """``n_steps`` time steps of a batch (the chunk of the JAX path)."""
    a = to_arrays(model, states)
    _steps(model, a, n_steps)
    return from_arrays(model, states, a)


def setup_states(model: Model, states):
    """Rebuild + setup forces of a batch (``integrate.setup``)."""
    a = to_arrays(model, states)
    _setup(model, a)
    return from_arrays(model, states, a)


def affine(model: Model, states, dg: float):
    """Affine step + rebuild + setup forces of a batch (``integrate.affine``)."""
    a = to_arrays(model, states)
    _affine(a, float(dg))
    _setup(model, a)
    return from_arrays(model, states, a)


def _cycles(model: Model, a: dict, n_cycles: int, dg: float, n_steps: int) -> None:
    """The shear cycles in one kernel call: the samples on parallel threads, or (fewer samples than
    threads) one after the other, each split over :func:`_parts` threads."""
    arrays = (
        model.frictional, a["pos"], a["vel"], a["omega"], a["force"], a["torque"], a["ref"], a["partner"], a["hist"],
        a["side"], a["tilt"], a["strain"], model.radius, model.mass, model.prm, model.grid, a["meta"], a["status"],
        a["done"], a["built"],
    )  # fmt: skip
    parts = _parts(a)
    if parts == 1:
        kernel_cycles.run_cycles(int(n_cycles), float(dg), int(n_steps), *arrays)
        return
    for b in range(a["pos"].shape[0]):
        kernel_split.split_cycles(b, parts, int(n_cycles), float(dg), int(n_steps), True, *arrays)


def _shear_loop(model: Model, a: dict, n_cycles: int, dg: float, n_steps: int, keep: bool) -> None:
    """The cycles as a host loop (the affine step in NumPy, then the setup and time-step kernels):
    with ``keep``, the reference :func:`_cycles` is tested against bit for bit; without, LAMMPS's
    schedule of a rebuild every cycle (``shear(keep=False)``, for tests and benchmarks)."""
    for _ in range(int(n_cycles)):
        _affine(a, float(dg))
        _setup(model, a, keep)
        if _transient(a):
            break
        _steps(model, a, n_steps)
        if _transient(a):
            break
    rebuild_sheared(
        model.frictional, a["pos"], a["ref"], a["partner"], a["hist"], a["side"], a["tilt"], model.radius, model.prm,
        model.grid, a["meta"], a["status"], a["built"],
    )  # fmt: skip


def shear(model: Model, states, n_cycles: int, dg: float, n_steps: int, keep: bool = True):
    """``n_cycles`` x {affine step dg + setup, ``n_steps`` time steps}; stops at the first
    overflow (the driver redoes the call with larger capacities).

    Each cycle's setup keeps the list while it holds every touching pair of the sheared cell
    (``keep``; False: a rebuild every cycle, LAMMPS's run setup after change_box): a rebuild
    changes no result bit, so both give the same bits (tests/test_dem_kept_lists.py). A list still
    built at another tilt at the end is rebuilt, so that the state returned passes the plain skin
    test in its cell, as every state does. With ``keep`` the cycles run in one kernel call
    (:func:`jamjax.dem.kernel_cycles.run_cycles`, :func:`jamjax.dem.kernel_split.split_cycles`),
    the same bits as the host loop ``_shear_loop``."""
    a = to_arrays(model, states)
    if keep:
        _cycles(model, a, n_cycles, dg, n_steps)
    else:
        _shear_loop(model, a, n_cycles, dg, n_steps, keep)
    return from_arrays(model, states, a)
