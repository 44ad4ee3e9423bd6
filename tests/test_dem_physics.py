"""Physics of the DEM engine against analytic results and conservation laws."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jamjax  # noqa: F401
from jamjax import dem, packing
from jamjax.cell import min_image
from jamjax.dem import contacts as dc
from jamjax.dem.forces import slot_forces
from jamjax.errors import InputError


def two_disks(radii, side, x1, x2, v1, v2, params):
    sim = dem.simulator(np.asarray(radii), side, params)
    s = np.array([x1, x2]) / side
    st = sim.init(s, velocity=np.array([v1, v2]))
    return sim, dem.stack([st])


def restitution(dt_frac):
    params0 = dem.DEMParams(gn=1.0, gt=0.5, mu=0.0, eta=0.0)
    radii = np.array([0.5, 0.7])
    m = packing.masses(radii)
    meff = m[0] * m[1] / (m[0] + m[1])
    wd = math.sqrt(params0.kn / meff - 0.25 * params0.gn**2)
    tc = math.pi / wd
    e_exact = math.exp(-0.5 * params0.gn * tc)
    import dataclasses

    params = dataclasses.replace(params0, dt=tc * dt_frac)
    side = 12.0
    sim, b = two_disks(radii, side, (5.0, 6.0), (6.3, 6.0), (0.25, 0.0), (-0.25, 0.0), params)
    b = sim.run(b, int(round((0.2 / 0.5 + 1.5 * tc) / params.dt)))
    v = np.asarray(b.velocity[0])
    e = -(v[0, 0] - v[1, 0]) / 0.5
    return e, e_exact


def test_head_on_restitution_matches_damped_oscillator():
    errs = []
    for frac in (1 / 50, 1 / 200, 1 / 800):
        e, e_exact = restitution(frac)
        errs.append(abs(e - e_exact) / e_exact)
    # the contact starts and ends between steps: the error falls with dt, to 0.13 % at t_c / 800
    assert errs[0] < 2e-2 and errs[2] < 2e-3
    assert errs[0] > errs[1] > errs[2]


def test_tangential_spring_sticks_below_and_slides_above_coulomb():
    law = dem.DEMParams(kn=2.0, kt=2.0, gn=3.0, gt=1.5, mu=0.5)
    dt, u = 0.01, 0.1  # i slides along +y over j at speed u, fixed overlap 0.1
    delta = 0.1
    dx, dy = jnp.array(1.0 - delta), jnp.array(0.0)
    meff = 0.25
    fc = law.mu * law.kn * delta
    xi = jnp.zeros(2)
    stuck = slid = 0
    for n in range(1, 200):
        out = slot_forces(
            law,
            dx,
            dy,
            jnp.array(True),
            jnp.array(0.5),
            jnp.array(0.5),
            jnp.array(meff),
            jnp.array(0.0),
            jnp.array(u),
            jnp.array(0.0),
            jnp.array(0.0),
            jnp.array(0.0),
            jnp.array(0.0),
            xi,
            dt,
            True,
        )
        xi = out.history
        ft = np.array([float(out.fx) - float(dx) * 0.0, float(out.fy)])
        ft[0] -= float(dx) * law.kn * delta / float(dx)  # remove the normal part
        trial = law.kt * n * u * dt + meff * law.gt * u
        if trial < fc:
            stuck += 1
            np.testing.assert_allclose(ft, [0.0, -trial], atol=1e-14)
            np.testing.assert_allclose(np.asarray(xi), [0.0, n * u * dt], atol=1e-14)
        else:
            slid += 1
            np.testing.assert_allclose(ft, [0.0, -fc], atol=1e-14)
            # history rescaled so that the spring plus dashpot sits exactly on the cone
            np.testing.assert_allclose(law.kt * float(xi[1]) + meff * law.gt * u, fc, atol=1e-14)
        # torque on i: -R_i (n x F_t) with n = +x
        np.testing.assert_allclose(float(out.torque), -0.5 * ft[1], atol=1e-14)
    assert stuck > 5 and slid > 5


def cluster(n=40, seed=0, side=30.0):
    """Overlapping disks in the middle of a large box (nothing crosses the boundary)."""
    rng = np.random.default_rng(seed)
    radii = packing.bidisperse_radii(n)
    k = int(math.ceil(math.sqrt(n)))
    g = np.stack(np.meshgrid(np.arange(k), np.arange(k)), -1).reshape(-1, 2)[:n] * 1.05
    x = g + side / 2 - k / 2 + 0.05 * rng.normal(size=(n, 2))
    return radii, x / side, 0.3 * rng.normal(size=(n, 2)), 0.5 * rng.normal(size=n)


def momenta(sim, b):
    st = dem.unstack(b)[0]
    m = packing.masses(sim.radii)
    v = np.asarray(st.velocity)
    x = np.asarray(st.cartesian())
    p = np.sum(m[:, None] * v, 0)
    ang = np.sum(m * (x[:, 0] * v[:, 1] - x[:, 1] * v[:, 0]))
    if st.omega is not None:
        ang += np.sum(packing.moments_of_inertia(sim.radii) * np.asarray(st.omega))
    return p, ang


@pytest.mark.parametrize("mu", [0.0, 0.5])
def test_momentum_conservation_without_drag(mu):
    radii, s, v, w = cluster()
    sim = dem.simulator(radii, 30.0, dem.DEMParams(mu=mu, eta=0.0))
    b = dem.stack([sim.init(s, velocity=v, omega=w)])
    p0, l0 = momenta(sim, b)
    b = sim.run(b, 300)  # short enough that no disk reaches the boundary
    p1, l1 = momenta(sim, b)
    np.testing.assert_allclose(p1, p0, atol=1e-12)
    if mu == 0.0:
        assert abs(l1 - l0) < 1e-11 * max(1.0, abs(l0))
    st = dem.unstack(sim.run(dem.stack([sim.init(s, velocity=v, omega=w)]), 10))[0]
    # LAMMPS gran/hooke/history applies torques with the radii, not the contact point: dL/dt is
    # exactly -sum_contacts delta (n x F_t). Check that identity on the forces of this state.
    x = np.asarray(st.cartesian())
    out = _slot_outputs(sim, st)
    n = len(radii)
    p = np.asarray(st.contacts.partner)
    pj = np.minimum(p, n - 1)
    real = p < n
    fx, fy = np.where(real, np.asarray(out.fx), 0.0), np.where(real, np.asarray(out.fy), 0.0)
    f = np.stack([fx.sum(1), fy.sum(1)], -1)
    np.add.at(f[:, 0], pj[real], -fx[real])
    np.add.at(f[:, 1], pj[real], -fy[real])
    tq_i, tq_j = np.asarray(out.torque), np.asarray(out.torque_j)
    rate = np.sum(x[:, 0] * f[:, 1] - x[:, 1] * f[:, 0]) + np.sum(np.where(real, tq_i + tq_j, 0.0))
    r = np.linalg.norm(x[:, None, :] - x[pj], axis=-1)
    touch = np.asarray(out.touch)
    nxft = -tq_i / radii[:, None]  # tau_i = -R_i (n x F_t)
    delta = np.where(touch, radii[:, None] + radii[pj] - r, 0.0)
    expected = np.sum(np.where(touch, -delta * nxft, 0.0))
    assert abs(rate - expected) < 1e-12 + 1e-9 * abs(expected)
    if mu > 0:
        assert abs(expected) > 1e-8  # the identity was not trivially 0 = 0


def _slot_outputs(sim, st):
    n = len(sim.radii)
    p = st.contacts.partner
    pj = jnp.minimum(p, n - 1)
    dx, dy = min_image(st.position[:, None, :] - st.position[pj], st.side, st.tilt)
    rad = jnp.asarray(sim.radii)
    m = jnp.asarray(packing.masses(sim.radii))
    meff = m[:, None] * m[pj] / (m[:, None] + m[pj])
    v, w = st.velocity, st.omega
    return slot_forces(
        sim.params,
        dx,
        dy,
        p < n,
        rad[:, None],
        rad[pj],
        meff,
        v[:, None, 0],
        v[:, None, 1],
        v[pj][..., 0],
        v[pj][..., 1],
        w[:, None],
        w[pj],
        st.contacts.history,
        sim.dt,
        False,
    )


def energy_error(dt_frac, frictional, phi=0.86, vscale=0.1):
    import dataclasses

    p = packing.random_packing(64, phi, seed=5)
    pre = dem.simulator(p.radii, p.side, dem.DEMParams(frictional=False))
    s0 = np.asarray(pre.run(dem.stack([pre.init(p.positions)]), 200).position[0])
    rng = np.random.default_rng(2)
    v0 = vscale * rng.normal(size=(64, 2))
    base = dem.DEMParams(gn=0.0, gt=0.0, eta=0.0, mu=1e6 if frictional else 0.0, frictional=frictional)
    tc = dem.time_step_limits(p.radii, base)["contact_time"]
    params = dataclasses.replace(base, dt=tc * dt_frac)
    sim = dem.simulator(p.radii, p.side, params)
    b = dem.stack([sim.init(s0, velocity=v0)])

    def energy(b):
        d = sim.diagnostics(dem.unstack(b)[0])
        return float(d.kinetic_energy + d.rotational_energy + d.elastic_energy)

    e0 = energy(b)
    worst = 0.0
    total = 5.0 * tc
    n_per = int(round(total / 10 / params.dt))
    for _ in range(10):
        b = sim.run(b, n_per)
        worst = max(worst, abs(energy(b) - e0))
    return worst / e0


def test_energy_drift_falls_at_second_order_frictionless():
    fr = np.array([1 / 25, 1 / 50, 1 / 100])
    err = np.array([energy_error(f, False) for f in fr])
    slope = np.polyfit(np.log(fr), np.log(err), 1)[0]
    assert 1.8 < slope < 2.3, (slope, err)


def lattice_energy_error(dt_frac):
    """Compressed square lattice (every disk overlaps its 4 neighbours by 0.05, no contact opens)
    with small random velocities and spins: frictional, sticking, undamped."""
    import dataclasses

    k = 8
    radii = np.full(k * k, 0.5)
    side = k * 0.95
    g = (np.stack(np.meshgrid(np.arange(k), np.arange(k)), -1).reshape(-1, 2) + 0.5) / k
    rng = np.random.default_rng(4)
    base = dem.DEMParams(gn=0.0, gt=0.0, eta=0.0, mu=1e6)
    tc = dem.time_step_limits(radii, base)["contact_time"]
    sim = dem.simulator(radii, side, dataclasses.replace(base, dt=tc * dt_frac))
    b = dem.stack([sim.init(g, velocity=0.01 * rng.normal(size=(k * k, 2)), omega=0.02 * rng.normal(size=k * k))])

    def energy(b):
        d = sim.diagnostics(dem.unstack(b)[0])
        return float(d.kinetic_energy + d.rotational_energy + d.elastic_energy), int(d.n_contacts)

    e0, nc0 = energy(b)
    worst = 0.0
    n_per = int(round(0.5 * tc / sim.dt))
    for _ in range(10):
        b = sim.run(b, n_per)
        e, nc = energy(b)
        assert nc == nc0 == 2 * k * k
        worst = max(worst, abs(e - e0))
    return worst / e0


def test_energy_drift_falls_with_dt_frictional_sticking():
    fr = np.array([1 / 25, 1 / 50, 1 / 100])
    err = np.array([lattice_energy_error(f) for f in fr])
    slope = np.polyfit(np.log(fr), np.log(err), 1)[0]
    assert 1.8 < slope < 2.3, (slope, err)


def dense_state(mu=1.0, n=128, seed=0, **kw):
    p = packing.random_packing(n, 0.84, seed=seed)
    pre = dem.simulator(p.radii, p.side, dem.DEMParams(frictional=False))
    s0 = np.asarray(pre.run(dem.stack([pre.init(p.positions)]), 200).position[0])
    rng = np.random.default_rng(seed)
    sim = dem.simulator(p.radii, p.side, dem.DEMParams(mu=mu, **kw))
    b = dem.stack([sim.init(s0, velocity=0.2 * rng.normal(size=(n, 2)), omega=0.3 * rng.normal(size=n))])
    return p, sim, b


def test_history_survives_rebuild_and_remap_unchanged():
    p, sim, b = dense_state(mu=1e6)
    b = sim.run(b, 200)
    st = dem.unstack(b)[0]
    before = dc.pair_history(st.contacts)
    assert len(before) > 50
    # a rebuild with a larger capacity and a fresh search
    bigger = dc.resize(st.contacts, st.contacts.capacity + 5)
    grid = dc.make_grid(p.side, p.radii, 0.3, 64)
    build = jax.jit(lambda s, c: dc.build(s, st.side, st.tilt, jnp.asarray(p.radii), 0.3, grid, c))
    rebuilt = build(st.position, bigger)
    assert not bool(rebuilt.overflow) and not bool(rebuilt.lost)
    after = dc.pair_history(rebuilt)
    assert after.keys() == before.keys()
    for key, xi in before.items():
        np.testing.assert_array_equal(after[key], xi)
    # affine steps up to tilt 1/2, then one across it: the cell is remapped (tilt -> tilt - 1);
    # the history of every pair that stays in contact (no cap at mu = 1e6) is unchanged
    for _ in range(5):
        b = sim.affine(b, 0.1)
    before = dc.pair_history(dem.unstack(b)[0].contacts)
    b2 = sim.affine(b, 0.1)
    st2 = dem.unstack(b2)[0]
    assert abs(float(st2.tilt) + 0.4) < 1e-12 and abs(float(st2.strain) - 0.6) < 1e-12
    after2 = dc.pair_history(st2.contacts)
    kept = set(after2) & set(before)
    assert len(kept) > 0.5 * len(before)
    for key in kept:
        np.testing.assert_array_equal(after2[key], before[key])


def dataclasses_replace(obj, **kw):
    import dataclasses

    return dataclasses.replace(obj, **kw)


def test_rebuild_frequency_does_not_change_the_trajectory():
    import dataclasses

    p, sim, b = dense_state(mu=0.5)
    st = dem.unstack(b)[0]
    sim2 = dem.simulator(p.radii, p.side, dataclasses.replace(sim.params, skin=0.05))
    b2 = dem.stack([sim2.init(st.position, velocity=st.velocity, omega=st.omega)])
    b = sim.run(b, 500)
    b2 = sim2.run(b2, 500)
    for a, c in ((b.position, b2.position), (b.velocity, b2.velocity), (b.omega, b2.omega)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(c), rtol=0, atol=1e-12)


def test_overflow_grows_capacity_and_redoes_the_chunk():
    p, sim, b = dense_state(mu=0.5)
    st = dem.unstack(b)[0]
    small = dem.simulator(p.radii, p.side, sim.params, capacity=2)
    bs = dem.stack([small.init(st.position, velocity=st.velocity, omega=st.omega)])
    assert bs.contacts.capacity > 2
    bs = small.run(bs, 300, chunk=100)
    b = sim.run(b, 300)
    assert int(bs.status[0]) == dem.OK
    np.testing.assert_allclose(np.asarray(bs.velocity), np.asarray(b.velocity), atol=1e-12)


def test_mu_zero_matches_the_frictionless_model():
    p, sim0, b = dense_state(mu=0.0)
    st = dem.unstack(b)[0]
    import dataclasses

    fl = dem.simulator(p.radii, p.side, dataclasses.replace(sim0.params, frictional=False))
    bf = dem.stack([fl.init(st.position, velocity=st.velocity)])
    assert bf.omega is None and bf.contacts.history is None
    np.testing.assert_allclose(np.asarray(bf.force), np.asarray(b.force), atol=1e-14)
    np.testing.assert_allclose(np.asarray(b.torque), 0.0, atol=1e-14)
    b = sim0.run(b, 300)
    bf = fl.run(bf, 300)
    np.testing.assert_allclose(np.asarray(bf.velocity), np.asarray(b.velocity), atol=1e-13)


def test_batch_equals_single_samples():
    p = packing.random_packing(96, 0.84, seed=1)
    sim = dem.simulator(p.radii, p.side, dem.DEMParams())
    rng = np.random.default_rng(0)
    states = [sim.init(rng.random((96, 2)), velocity=0.1 * rng.normal(size=(96, 2))) for _ in range(3)]
    batch = sim.run(dem.stack(states), 200)
    for i, st in enumerate(states):
        one = sim.run(dem.stack([st]), 200)
        np.testing.assert_allclose(np.asarray(batch.position[i]), np.asarray(one.position[0]), atol=1e-12)
        np.testing.assert_allclose(np.asarray(batch.omega[i]), np.asarray(one.omega[0]), atol=1e-11)
    assert batch.status.shape == (3,)


def test_default_dt_and_refusal_message():
    radii = packing.bidisperse_radii(64)
    lim = dem.time_step_limits(radii, dem.DEMParams())
    m = packing.masses(0.5)
    tc = math.pi / math.sqrt(2.0 / (m / 2) - 1.5**2)
    assert abs(lim["dt_default"] - tc / 50) < 1e-15
    assert abs(dem.choose_dt(radii, dem.DEMParams()) - tc / 50) < 1e-15
    bad = 1.01 * lim["dt_limit"]
    with pytest.raises(InputError, match=f"{lim['dt_limit']:.6g}") as e:
        dem.choose_dt(radii, dem.DEMParams(dt=bad))
    assert "dt =" in str(e.value)
    assert dem.choose_dt(radii, dem.DEMParams(dt=0.99 * lim["dt_limit"])) == 0.99 * lim["dt_limit"]
    # without damping the limit is velocity Verlet's 2 / omega of the small-small normal mode
    lim0 = dem.time_step_limits(radii, dem.DEMParams(gn=0.0, gt=0.0, eta=0.0, mu=0.0))
    assert abs(lim0["dt_limit_pair"] - 2.0 / math.sqrt(2.0 / (m / 2))) < 1e-9
    # a dense packing: modes up to Z_MAX times stiffer
    assert abs(lim0["dt_limit"] - 2.0 / math.sqrt(dem.Z_MAX * 2.0 / (m / 2))) < 1e-9
    # and with friction the sticking tangential mode (sqrt(3) faster) sets it
    lim1 = dem.time_step_limits(radii, dem.DEMParams(gn=0.0, gt=0.0, eta=0.0, mu=1.0))["dt_limit_pair"]
    assert abs(lim1 - 2.0 / math.sqrt(3 * 2.0 / (m / 2))) < 1e-9


def test_dense_limit_keeps_a_packing_at_rest_cold_where_the_pair_limit_heats_it():
    import dataclasses

    p = packing.random_packing(128, 0.90, seed=1)
    base = dem.DEMParams()
    pre = dem.simulator(p.radii, p.side, dataclasses.replace(base, frictional=False))
    s0 = np.asarray(pre.run(dem.stack([pre.init(p.positions)]), 2000).position[0])
    lim = dem.time_step_limits(p.radii, base)

    def kinetic(dt):
        sim = dem.simulator(p.radii, p.side, dataclasses.replace(base, dt=dt))
        b = sim.run(dem.stack([sim.init(s0)]), 1500)
        d = sim.diagnostics(dem.unstack(b)[0])
        return float(d.kinetic_energy + d.rotational_energy)

    assert kinetic(0.99 * lim["dt_limit"]) < 1e-6  # relaxes towards rest
    with pytest.raises(InputError, match="dense packing"):
        dem.choose_dt(p.radii, dataclasses.replace(base, dt=0.8 * lim["dt_limit_pair"]))
    # what the old (pair) limit allowed: the packing heats up
    import jamjax.dem.params as dp

    old = dp.Z_MAX
    try:
        dp.Z_MAX = 1
        assert kinetic(0.8 * lim["dt_limit_pair"]) > 1e-2
    finally:
        dp.Z_MAX = old


def test_very_soft_contacts_get_a_stable_default_time_step():
    # t_c / 50 = 39 for kn = 1e-6, far beyond the drag-limited stability limit
    params = dem.DEMParams(kn=1e-6, gn=0.0, gt=0.0)
    lim = dem.time_step_limits(packing.bidisperse_radii(64), params)
    assert lim["contact_time"] / 50 > lim["dt_limit"]
    assert dem.choose_dt(packing.bidisperse_radii(64), params) == 0.9 * lim["dt_limit"]


def test_forces_are_differentiable_in_positions():
    p, sim, b = dense_state(mu=1.0, n=64)
    st = dem.unstack(b)[0]

    def fx_sum(s):
        return jnp.sum(sim.forces(dataclasses_replace(st, position=s)).force[:, 0] ** 2)

    g = jax.jit(jax.grad(fx_sum))(st.position)
    assert bool(jnp.all(jnp.isfinite(g))) and float(jnp.max(jnp.abs(g))) > 0


def test_coincident_particles_and_exact_contact():
    radii = packing.bidisperse_radii(16)
    p = packing.random_packing(16, 0.3, seed=2)
    sim = dem.simulator(radii, p.side, dem.DEMParams())
    s = np.array(p.positions)
    s[1] = s[0]  # r = 0: no contact normal
    with pytest.raises(InputError, match="same place"):
        sim.init(s)
    s = np.array(p.positions)
    with pytest.raises(InputError, match="non-finite"):
        sim.init(np.where(np.arange(16)[:, None] == 3, np.nan, s))
    # exact contact r = R_i + R_j: no force, finite state
    s[1] = s[0] + np.array([(radii[0] + radii[1]) / p.side, 0.0])
    st = sim.init(s)
    assert int(st.status) == 0 and np.all(np.isfinite(np.asarray(st.force)))
    assert float(jnp.linalg.norm(st.force[0])) == 0.0


def test_a_new_parameter_value_does_not_recompile():
    from jamjax.dem.compiled import compiled

    p = packing.random_packing(64, 0.82, seed=3)
    sizes, finals = [], []
    for kn, mu in ((2.0, 1.0), (2.5, 0.3)):
        sim = dem.simulator(p.radii, p.side, dem.DEMParams(kn=kn, mu=mu), capacity=12, pair_capacity=256)
        finals.append(sim.run(dem.stack([sim.init(p.positions)]), 20, chunk=20))
        caps = sim.capacities.as_dict()
        chunk = compiled(dc.make_grid(p.side, p.radii, 0.3, caps["cell"]), caps["P"]).chunk
        sizes.append(chunk._cache_size())
    assert sizes[1] == sizes[0]  # the second parameter set reused the first one's trace
    assert not np.allclose(np.asarray(finals[0].position), np.asarray(finals[1].position))
