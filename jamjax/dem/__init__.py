"""Frictional DEM (same force law as LAMMPS ``gran/hooke/history``, ``fix nve/sphere disc`` and
``fix viscous``): parameters, state, force law, contacts, the compiled step and chunk, the
batched driver.

Build a simulator once, use it many times (jax-md style)::

    sim = dem.simulator(radii, side, dem.DEMParams(mu=1.0))
    state = sim.init(s, tilt=0.0)                 # one sample; setup forces included
    states = dem.stack([sim.init(s_b) for s_b in positions])   # a batch (B leading)
    states = sim.run(states, 1000)                # host loop of jitted, vmapped chunks
    states = sim.affine(states, dg)               # strain step + LAMMPS-style setup forces

Modules: :mod:`~jamjax.dem.params` (DEMParams, time step), :mod:`~jamjax.dem.state` (DEMState,
Status, Diagnostics), :mod:`~jamjax.dem.forces` (the contact force law),
:mod:`~jamjax.dem.contacts` (candidate list with tangential history), :mod:`~jamjax.dem.integrate`
(one time step), :mod:`~jamjax.dem.compiled` (jitted batched chunk), :mod:`~jamjax.dem.engine`
(the jax and numba engines of a simulator's batched calls), :mod:`~jamjax.dem.driver`
(simulator and host loops), :mod:`~jamjax.dem.rollout` (differentiable short runs on a fixed list:
``dem.rollout.rollout``, the module keeps the name; ``stress``, ``stress_after``, ``gradient``, ``Events``).
"""

from jamjax.dem.compiled import UNROLL, Compiled
from jamjax.dem.driver import CapacityError, Simulator, contact_forces, simulator
from jamjax.dem.integrate import Particles, select_slots
from jamjax.dem.params import Z_MAX, DEMParams, choose_dt, contact_time, time_step_limits
from jamjax.dem.rollout import Events, gradient, stress, stress_after
from jamjax.dem.state import DEMState, Diagnostics, Status, stack, status_text, unstack

OK, OVERFLOW, LOST_CONTACT, NONFINITE = Status.OK, Status.OVERFLOW, Status.LOST_CONTACT, Status.NONFINITE

__all__ = [
    "CapacityError",
    "Compiled",
    "DEMParams",
    "DEMState",
    "Diagnostics",
    "Events",
    "LOST_CONTACT",
    "NONFINITE",
    "OK",
    "OVERFLOW",
    "Particles",
    "Simulator",
    "Status",
    "UNROLL",
    "Z_MAX",
    "choose_dt",
    "contact_forces",
    "contact_time",
    "gradient",
    "select_slots",
    "simulator",
    "stack",
    "status_text",
    "stress",
    "stress_after",
    "time_step_limits",
    "unstack",
]
