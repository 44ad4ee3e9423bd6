"""Gradients through a DEM rollout (``jamjax.dem.rollout``) against central finite differences.

The samples are perturbed square lattices of nearly equal disks pressed together (every nearest
pair overlaps by about 0.04 diameters), so a short run after a small strain step keeps every
contact: the regime where the rollout is smooth. One jitted gradient and one jitted forward
rollout (same N and capacity) serve every test, so each compiles once.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jamjax  # noqa: F401
from jamjax import dem
from jamjax.cell import Cell
from jamjax.dem import contacts as dc
from jamjax.dem import integrate as ig
from jamjax.dem import rollout as ro
from jamjax.errors import InputError

N_SIDE, K, N_STEPS, DG = 5, 8, 30, 2e-3
NAMES = ("kn", "gn", "eta", "mu", "position", "velocity")
RTOL = 1e-5


def lattice(spacing=0.96, seed=0, params=dem.DEMParams(), velocity=1e-3, omega=0.0):
    """(p, q, state): N_SIDE^2 disks of radius 0.5 (+- 0.5 %) on a jittered square lattice of
    ``spacing``, random velocities of size ``velocity``, spins
    ``omega``; an empty contact list (the rollout builds it)."""
    rng = np.random.default_rng(seed)
    n = N_SIDE * N_SIDE
    radii = 0.5 + 0.0025 * rng.standard_normal(n)
    i, j = np.meshgrid(np.arange(N_SIDE), np.arange(N_SIDE), indexing="ij")
    x = np.stack([i.ravel() + 0.5, j.ravel() + 0.5], -1) * spacing + 0.002 * rng.standard_normal((n, 2))
    side = N_SIDE * spacing
    s = np.mod(x / side, 1.0)
    p = params.checked()
    p = dataclasses.replace(p, dt=dem.choose_dt(radii, p)).arrays()
    fr = p.frictional
    st = dem.DEMState(
        jnp.asarray(s),
        jnp.asarray(velocity * rng.standard_normal((n, 2))),
        jnp.full(n, omega) if fr else None,
        jnp.zeros((n, 2)),
        jnp.zeros(n) if fr else None,
        Cell.square(side),
        dc.empty(n, K, fr),
        jnp.int64(0),
        jnp.int32(0),
    )
    return p, ig.particles(radii), st


@pytest.fixture(scope="module")
def fns():
    obs = ro.stress_after(N_STEPS, DG, "shear_stress")
    grad = jax.jit(ro.gradient(obs, NAMES))
    run = jax.jit(lambda p, q, st: ro.rollout(p, q, st, N_STEPS, DG))
    tau = jax.jit(lambda p, q, st: ro.stress(p, q, st)[1])
    return grad, run, lambda p, q, st: float(tau(p, q, run(p, q, st)[0]))


def central(f, x, h):
    return (f(x + h) - f(x - h)) / (2.0 * h)


def check_params(fns, p, q, st, names, hs):
    grad, _, value = fns
    _, events, g = grad(p, q, st)
    for name, h in zip(names, hs):
        v = getattr(p, name)
        fd = central(lambda x: value(dataclasses.replace(p, **{name: x}), q, st), v, h)
        np.testing.assert_allclose(float(g[name]), fd, rtol=RTOL, err_msg=name)
    return events, g


@pytest.fixture(scope="module")
def sticking():
    """mu = 1 and tiny velocities: every contact sticks for the whole run."""
    return lattice(params=dem.DEMParams(mu=1.0))


@pytest.fixture(scope="module")
def spinning():
    """Every disk spins at omega = 2 with mu = 0.1: every contact slides from the setup (no history
    yet: the sliding branch with zero tangential force, as LAMMPS) to the end of the run."""
    return lattice(params=dem.DEMParams(mu=0.1), omega=2.0)


def test_sticking_run_is_smooth_and_kn_gn_eta_match_finite_differences(fns, sticking):
    p, q, st = sticking
    events, g = check_params(fns, p, q, st, ("kn", "gn", "eta"), (1e-5, 1e-5, 1e-5))
    assert bool(events.smooth) and int(events.sliding) == 0 and int(events.formed) == 0
    assert float(events.min_gap) > 1e-2 and float(events.min_slip) > 0.5  # far from every switch
    assert all(abs(float(g[k])) > 1e-8 for k in ("kn", "gn", "eta"))


def test_mu_gradient_is_exactly_zero_while_every_contact_sticks(fns, sticking):
    # mu enters the force law only through the Coulomb test |F_t| > mu F_n and the sliding
    # branch; while every contact sticks no evaluation takes that branch, so d/dmu is exactly 0
    p, q, st = sticking
    _, events, g = fns[0](p, q, st)
    assert int(events.sliding) == 0
    assert float(g["mu"]) == 0.0


def test_mu_gradient_matches_finite_differences_while_contacts_slide(fns, spinning):
    p, q, st = spinning
    events, g = check_params(fns, p, q, st, ("mu", "kn", "gn"), (1e-6, 1e-5, 1e-5))
    assert bool(events.smooth), events
    n_touch = int(events.sliding) // (N_STEPS + 1)
    assert n_touch >= 2 * N_SIDE * N_SIDE - 2  # about 2 contacts per disk, all sliding, every evaluation
    assert abs(float(g["mu"])) > 1e-4


@pytest.mark.parametrize("regime", ["sticking", "spinning"])
def test_initial_state_gradients_match_finite_differences(fns, regime, request):
    p, q, st = request.getfixturevalue(regime)
    grad, _, value = fns
    _, events, g = grad(p, q, st)
    assert bool(events.smooth)
    for name, h in (("velocity", 1e-4), ("position", 1e-5)):  # fractional positions, L ~ 5
        arr = getattr(st, name)
        for idx in ((7, 0), (12, 1)):
            fd = central(lambda x: value(p, q, dataclasses.replace(st, **{name: arr.at[idx].set(x)})), arr[idx], h)
            np.testing.assert_allclose(float(g[name][idx]), fd, rtol=RTOL, err_msg=f"{name}{idx}")


def test_event_counter_sees_a_contact_form(fns):
    # neighbours 1.03 apart (candidates within the skin, not touching); disk 0 flies up to disk 1
    p, q, st = lattice(spacing=1.03, params=dem.DEMParams(mu=1.0), velocity=0.0)
    st = dataclasses.replace(st, velocity=st.velocity.at[0, 1].set(0.3))
    _, events = fns[1](p, q, st)
    assert int(events.formed) >= 1 and not bool(events.smooth)
    assert not bool(events.stale) and not bool(events.overflow)


def test_stress_is_the_contact_virial_of_the_simulator_table(fns, sticking):
    p, q, st = sticking
    st, _ = fns[1](p, q, st)
    side = float(st.cell.side)
    sim = dem.simulator(np.asarray(q.radius), side, dem.DEMParams(mu=1.0, dt=float(p.dt)))
    table = dem.contact_forces(sim, st)
    w = np.einsum("ma,mb->ab", table["branch"], table["force"])
    pressure, tau = ro.stress(p, q, st)
    np.testing.assert_allclose(float(pressure), np.trace(w) / (2 * side**2), rtol=1e-12)
    np.testing.assert_allclose(float(tau), -w[1, 0] / side**2, rtol=1e-12)
    assert float(pressure) > 0


@pytest.mark.slow
def test_rollout_equals_the_simulator_shear_when_no_rebuild_is_due(sticking):
    p, q, st = sticking
    side = float(st.cell.side)
    sim = dem.simulator(np.asarray(q.radius), side, dem.DEMParams(mu=1.0, dt=float(p.dt)), capacity=K)
    start = sim.init(st.position, velocity=st.velocity, omega=st.omega)
    ours, events = jax.jit(lambda p, q, st: ro.rollout(p, q, st, N_STEPS, DG))(p, q, start)
    theirs = dem.unstack(sim.shear(dem.stack([start]), 1, DG, N_STEPS))[0]
    assert not bool(events.stale)
    for name in ("position", "velocity", "omega", "force", "torque"):
        np.testing.assert_allclose(getattr(ours, name), getattr(theirs, name), rtol=0, atol=1e-14, err_msg=name)


def test_gradient_refuses_unknown_names_and_components():
    with pytest.raises(InputError, match="kappa"):
        ro.gradient(lambda p, q, s: (0.0, None), ["kappa"])
    with pytest.raises(InputError, match="'energy'"):
        ro.stress_after(10, 0.0, "energy")
    with pytest.raises(InputError, match="n_steps = -1"):
        ro.rollout(*lattice(), -1)


def test_new_parameter_values_reuse_the_compiled_gradient(fns, sticking, spinning):
    # what optax relies on: parameters and state are arguments, so new values (another kn, mu, state)
    # find the one compilation, as long as they are float64 arrays (a bare Python float is weakly
    # typed: another signature, one more trace)
    grad = fns[0]
    p, q, st = sticking
    grad(p, q, st)
    grad(dataclasses.replace(p, kn=jnp.asarray(3.0, jnp.float64), mu=jnp.asarray(0.5, jnp.float64)), q, st)
    grad(*spinning)
    assert grad._cache_size() == 1
