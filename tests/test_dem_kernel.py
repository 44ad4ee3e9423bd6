"""The numba engine (jamjax/dem/kernel.py) against the pure-JAX path, the reference.

Same starts in both engines (N = 256 at phi = 0.84 overlapping, random velocities and spins so
that contacts stick and slide, tilt 0.1 so that minimum image goes through the tilted cell):
time steps with rebuilds inside the chunk, setup, affine steps with a remap, finite-rate shear,
the rebuild itself, overflow and non-finite handling, and resume.
"""

import dataclasses

import numpy as np
import pytest

import jamjax  # noqa: F401
import rigidity
from jamjax import dem, packing
from jamjax.dem import contacts as dc

N = 256
PARAMS = dict(kn=2.0, kt=2.0, gn=3.0, gt=1.5, eta=3.0)
TOL = 1e-12


@pytest.fixture(scope="module")
def start():
    p = packing.random_packing(N, 0.84, seed=3)
    pre = dem.simulator(p.radii, p.side, dem.DEMParams(frictional=False))
    s = np.asarray(pre.run(dem.stack([pre.init(p.positions)]), 300).position[0])
    return p, s


def sims(p, frictional=True, **kw):
    params = dem.DEMParams(mu=1.0, frictional=frictional, **PARAMS)
    return (dem.simulator(p.radii, p.side, params, engine=e, **kw) for e in ("jax", "numba"))


def two_states(sim, s, speed=0.3, tilt=0.1):
    """Two samples with different velocities and spins."""
    out = []
    for seed in (1, 2):
        rng = np.random.default_rng(seed)
        kw = dict(omega=0.5 * rng.normal(size=N)) if sim.params.frictional else {}
        out.append(sim.init(s, tilt=tilt, velocity=speed * rng.normal(size=(N, 2)), **kw))
    return dem.stack(out)


def rel(a, b):
    """Largest difference over the largest value (0 where both are exactly equal)."""
    a, b = np.asarray(a), np.asarray(b)
    d = float(np.max(np.abs(a - b)))
    return d / float(np.max(np.abs(b))) if d else 0.0


def assert_agree(a, b, tol=TOL, same_list=True):
    """States ``a`` (numba) and ``b`` (jax) equal to round-off, the same pairs touching with the
    same history. ``same_list``: the candidate lists are identical too (the same rebuilds; a
    JAX batch rebuilds all its samples when one needs it, the numba engine each on its own)."""
    assert rel(a.force, b.force) < tol
    assert rel(a.velocity, b.velocity) < tol
    assert rel(a.position, b.position) < tol
    if b.omega is not None:
        assert rel(a.torque, b.torque) < tol
        assert rel(a.omega, b.omega) < tol
        for x, y in zip(dem.unstack(a), dem.unstack(b)):
            hx, hy = dc.pair_history(x.contacts), dc.pair_history(y.contacts)
            assert hx.keys() == hy.keys()
            if hy:
                assert rel(np.array([hx[k] for k in hy]), np.array(list(hy.values()))) < tol
    if same_list:
        np.testing.assert_array_equal(np.asarray(a.contacts.partner), np.asarray(b.contacts.partner))
        np.testing.assert_array_equal(np.asarray(a.contacts.builds), np.asarray(b.contacts.builds))
        if b.omega is not None:
            assert rel(a.contacts.history, b.contacts.history) < tol
    np.testing.assert_array_equal(np.asarray(a.step), np.asarray(b.step))
    np.testing.assert_array_equal(np.asarray(a.status), np.asarray(b.status))
    np.testing.assert_array_equal(np.asarray(a.tilt), np.asarray(b.tilt))


@pytest.mark.parametrize("frictional", [True, False])
def test_time_steps_with_rebuilds_agree_with_jax(start, frictional):
    p, s = start
    sj, sn = sims(p, frictional)
    assert sn.engine == "numba" and sj.engine == "jax"
    bj, bn = two_states(sj, s), two_states(sn, s)
    assert_agree(bn, bj, 1e-15)  # init = setup forces
    builds0 = np.asarray(bn.contacts.builds)
    bj, bn = sj.run(bj, 100), sn.run(bn, 100)
    assert_agree(bn, bj, same_list=False)
    assert np.all(np.asarray(bn.contacts.builds) - builds0 >= 2), "the chunk must hold rebuilds"
    # one sample alone: the same rebuilds, the same lists as the pure path
    for b in range(2):
        one = [dem.stack([dem.unstack(two_states(x, s))[b]]) for x in (sj, sn)]
        assert_agree(sn.run(one[1], 100), sj.run(one[0], 100))
    # the run moved the samples apart: the comparison is not of two equal samples
    assert rel(bn.position[0], bn.position[1]) > 1e-3
    if frictional:
        ct = dem.contact_forces(sj, dem.unstack(bn)[0])
        assert 0 < rigidity.mobilized(ct["fn"], ct["ft"], sj.params.mu).sum() < len(ct["i"]), (
            "need sliding and sticking contacts"
        )


def test_affine_with_remap_and_shear_agree_with_jax(start):
    p, s = start
    sj, sn = sims(p)
    bj, bn = two_states(sj, s, tilt=0.45), two_states(sn, s, tilt=0.45)
    aj, an = sj.affine(bj, 0.1), sn.affine(bn, 0.1)  # 0.55 -> -0.45: remapped
    assert abs(float(an.tilt[0]) + 0.45) < 1e-12
    assert_agree(an, aj, 1e-15)
    np.testing.assert_array_equal(np.asarray(an.position), np.asarray(aj.position))
    cj, cn = sj.shear(bj, 3, 0.05, 30), sn.shear(bn, 3, 0.05, 30)
    assert int(cn.step[0]) == int(bn.step[0]) + 90
    assert_agree(cn, cj, same_list=False)
    np.testing.assert_array_equal(np.asarray(cn.strain), np.asarray(cj.strain))


@pytest.mark.parametrize("k", [8, 3])
def test_rebuild_is_the_pure_build_bit_for_bit(start, k):
    from jamjax.dem import kernel, kernel_host

    p, s = start
    sj, _ = sims(p)
    st = dem.unstack(sj.run(two_states(sj, s), 60))[0]  # some history
    # move the particles and shear the cell so that the list changes
    rng = np.random.default_rng(5)
    pos = np.mod(np.asarray(st.position) + 0.01 * rng.normal(size=(N, 2)), 1.0)
    st = dataclasses.replace(st, position=pos, contacts=dc.resize(st.contacts, max(k, st.contacts.capacity)))
    if k < st.contacts.capacity:  # a truncated old list: the rebuild must overflow and lose contacts
        st = dataclasses.replace(
            st,
            contacts=dataclasses.replace(
                st.contacts, partner=st.contacts.partner[:, :k], history=st.contacts.history[:, :k]
            ),
        )
    grid = dc.make_grid(p.side, p.radii, sj.params.skin, 64)
    ref = dc.build(st.position, st.side, st.tilt, sj.particles.radius, sj.params.skin, grid, st.contacts)
    model = kernel_host.Model(sj.params, p.radii, np.asarray(sj.particles.mass), grid.nx, grid.ny)
    a = kernel_host.to_arrays(model, dem.stack([st]))
    # the rebuild of sample 0 alone, the one run_steps and setup call
    kernel._sample_rebuild(
        0, a["pos"], a["ref"], a["partner"], a["hist"], a["side"], a["tilt"], model.radius, model.prm, model.grid,
        a["meta"], a["status"], True,
    )  # fmt: skip
    np.testing.assert_array_equal(a["partner"][0], np.asarray(ref.partner))
    np.testing.assert_array_equal(a["hist"][0], np.asarray(ref.history))
    np.testing.assert_array_equal(a["ref"][0], np.asarray(ref.reference))
    meta = a["meta"][0]
    assert meta[0] == int(ref.max_candidates) and meta[1] == int(ref.max_cell)
    assert bool(meta[2]) == bool(ref.overflow) and bool(meta[3]) == bool(ref.lost)
    assert bool(ref.overflow) == (k == 3)
    if k == 3:
        assert bool(ref.lost) and a["status"][0] == int(dem.OVERFLOW | dem.LOST_CONTACT)
    assert np.any(a["hist"][0] != 0)


def test_a_rebuild_carries_history_from_old_rows_out_of_order(start):
    """The rebuild merges each row with its old one when the old row is ascending (the contract);
    an old row out of order (its slots shuffled, history with them) takes the slot-by-slot search
    and carries the same history: the bits of the pure build from the ordered list."""
    from jamjax.dem import kernel, kernel_host

    p, s = start
    sj, _ = sims(p)
    st = dem.unstack(sj.run(two_states(sj, s), 60))[0]
    rng = np.random.default_rng(7)
    st = dataclasses.replace(st, position=np.mod(np.asarray(st.position) + 0.01 * rng.normal(size=(N, 2)), 1.0))
    grid = dc.make_grid(p.side, p.radii, sj.params.skin, 64)
    ref = dc.build(st.position, st.side, st.tilt, sj.particles.radius, sj.params.skin, grid, st.contacts)
    model = kernel_host.Model(sj.params, p.radii, np.asarray(sj.particles.mass), grid.nx, grid.ny)
    a = kernel_host.to_arrays(model, dem.stack([st]))
    rows = np.flatnonzero((a["partner"][0] < N).sum(1) >= 2)[::2]  # every other row with two partners or more
    assert rows.size > 10 and np.any(a["hist"][0][rows] != 0)
    for i in rows:
        o = rng.permutation(a["partner"].shape[2])
        a["partner"][0, i], a["hist"][0, i] = a["partner"][0, i, o], a["hist"][0, i, o]
    assert not all(np.all(np.diff(a["partner"][0, i]) >= 0) for i in rows)
    lost = kernel._sample_rebuild(
        0, a["pos"], a["ref"], a["partner"], a["hist"], a["side"], a["tilt"], model.radius, model.prm, model.grid,
        a["meta"], a["status"], True,
    )  # fmt: skip
    assert not lost and not bool(ref.lost)
    np.testing.assert_array_equal(a["partner"][0], np.asarray(ref.partner))
    np.testing.assert_array_equal(a["hist"][0], np.asarray(ref.history))


def test_overflow_grows_the_capacity_and_agrees(start):
    p, s = start
    sj, _ = sims(p)
    _, small = sims(p, capacity=2)
    bj, bn = two_states(sj, s), two_states(small, s)
    assert small.capacities["K"] > 2
    bj, bn = sj.run(bj, 100), small.run(bn, 100, chunk=50)
    assert np.all(np.asarray(bn.status) == 0)
    assert rel(bn.velocity, bj.velocity) < TOL and rel(bn.omega, bj.omega) < TOL


def test_resume_is_bitwise_and_a_nonfinite_sample_is_flagged(start):
    p, s = start
    _, sn = sims(p)
    b = two_states(sn, s)
    whole = sn.run(b, 80)
    parts = sn.run(sn.run(b, 30, chunk=7), 50, chunk=1000)
    for x, y in zip(
        (whole.position, whole.velocity, whole.omega, whole.force, whole.contacts.history, whole.step),
        (parts.position, parts.velocity, parts.omega, parts.force, parts.contacts.history, parts.step),
    ):
        assert np.asarray(x).tobytes() == np.asarray(y).tobytes()
    v = np.asarray(b.velocity).copy()
    v[1, 7, 0] = np.nan
    bad = sn.run(dataclasses.replace(b, velocity=v), 20)
    assert int(bad.status[1]) & int(dem.NONFINITE) and int(bad.status[0]) == 0
    good = sn.run(dem.stack([dem.unstack(b)[0]]), 20)
    assert np.asarray(bad.position[0]).tobytes() == np.asarray(good.position[0]).tobytes()


def test_unknown_engine_is_refused(start):
    p, _ = start
    with pytest.raises(jamjax.errors.InputError, match="engine"):
        dem.simulator(p.radii, p.side, dem.DEMParams(), engine="fortran")


@pytest.mark.parametrize("frictional", [True, False])
def test_contact_table_of_the_numba_engine_equals_the_jax_one(start, frictional):
    """dem.contact_forces (the analysis of every saved step) by the numba kernel and by the jitted
    slot table, on the same sheared batch: the same contacts, forces to round-off."""
    p, s = start
    sj, sn = sims(p, frictional)
    b = sj.run(two_states(sj, s), 200)  # contacts stick and slide, history is set
    tj, tn = dem.contact_forces(sj, b), dem.contact_forces(sn, b)
    for cj, cn in zip(tj, tn):
        assert len(cj["i"]) > N  # a dense packing: many contacts
        np.testing.assert_array_equal(cn["i"], cj["i"])
        np.testing.assert_array_equal(cn["j"], cj["j"])
        np.testing.assert_array_equal(*(rigidity.mobilized(c["fn"], c["ft"], sj.params.mu) for c in (cn, cj)))
        for k in ("fn", "ft", "force", "branch"):
            assert rel(cn[k], cj[k]) < 1e-13, k
        if frictional:
            assert 0 < rigidity.mobilized(cj["fn"], cj["ft"], sj.params.mu).sum() and float(np.max(cj["ft"])) > 0


@pytest.mark.parametrize("frictional", [True, False])
def test_the_finiteness_check_finds_every_nan_and_infinity(frictional):
    """kernel._finite (a vectorised flag, no early exit) against np.isfinite: a NaN, +inf, -inf or
    the largest double in each array at each of several places; a frictionless run's spins unread."""
    from jamjax.dem import kernel

    rng = np.random.default_rng(0)
    n = 37
    arrays = [rng.normal(size=(n, 2)), rng.normal(size=(n, 2)), rng.normal(size=n), rng.normal(size=(n, 2))]
    assert kernel._finite(arrays[0], arrays[1], arrays[2], arrays[3], frictional)
    for which in range(4):
        for place in (0, 5, 2 * n - 1) if which != 2 else (0, 5, n - 1):  # x and y components
            for value in (np.nan, np.inf, -np.inf, np.finfo(np.float64).max):
                a = [x.copy() for x in arrays]
                a[which].reshape(-1)[place] = value
                want = all(np.all(np.isfinite(x)) for k, x in enumerate(a) if frictional or k != 2)
                assert kernel._finite(a[0], a[1], a[2], a[3], frictional) == want, (which, place, value)


@pytest.mark.slow  # about 11 minutes on a 2-core machine, the JAX engine at N = 131,072 most of it
def test_a_sample_large_enough_to_prefetch_agrees_with_jax():
    """From kernel_law.FAR_MIN_N particles on, the one-thread numba time step prefetches its pairs'
    second ends: a sample of that size in a tilted cell, with random velocities and spins, against
    the JAX engine over time steps with rebuilds. One thread, so that the sample is not split over
    threads (kernel_split's pair pass prefetches only its reads: this test covers the serial gather's
    prefetch, the scatter's write prefetches included). (The default run has the prefetching gather
    against the plain one bit for bit, test_dem_kernel_blocks.py.)"""
    import numba

    from jamjax.dem import kernel_law

    n = kernel_law.FAR_MIN_N
    p = packing.random_packing(n, 0.84, seed=4)
    pre = dem.simulator(p.radii, p.side, dem.DEMParams(frictional=False), engine="numba")
    s = np.asarray(pre.run(dem.stack([pre.init(p.positions)]), 100).position[0])
    rng = np.random.default_rng(3)
    v, w = 0.5 * rng.normal(size=(n, 2)), 0.5 * rng.normal(size=n)
    threads = numba.get_num_threads()
    try:
        sj, sn = sims(p, threads=1)
        bj, bn = (dem.stack([x.init(s, tilt=0.1, velocity=v, omega=w)]) for x in (sj, sn))
        builds0 = int(np.asarray(bn.contacts.builds)[0])
        bj, bn = sj.run(bj, 30), sn.run(bn, 30)
        assert numba.get_num_threads() == 1
    finally:
        numba.set_num_threads(threads)
    assert int(np.asarray(bn.contacts.builds)[0]) - builds0 >= 2, "the run must hold rebuilds"
    assert_agree(bn, bj)
