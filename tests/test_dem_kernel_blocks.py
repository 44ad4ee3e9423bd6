"""The numba DEM engine's vectorised force law and fused time step against their scalar forms.

``kernel_law.law_block`` runs the pair law over a block of pairs as one loop that LLVM vectorises;
each lane must be the scalar law (:func:`jamjax.dem.kernel_law._law`) bit for bit, for touching,
separated, sticking, sliding and history-free pairs. ``kernel_step.run_steps`` fuses a time step
into one pass over the particles; it must equal the separate passes (kick, drift and skin test,
rebuild, forces, drag, kick) bit for bit, over steps that rebuild.
"""

from __future__ import annotations

import numpy as np
import pytest

from jamjax import dem, packing
from jamjax.dem import contacts as dc
from jamjax.dem import kernel_law as kl

N = kl.BLOCK + 203  # the fused step's blocks: one full, the last partial
PARAMS = dict(kn=2.0, kt=2.0, gn=3.0, gt=1.5, mu=0.5, eta=3.0)


def random_pairs(rng, m):
    """m pairs: a third separated, history from zero to well past the Coulomb cone."""
    radsum = rng.uniform(0.9, 1.2, m)
    r = radsum * rng.uniform(0.97, 1.02, m)  # some overlap, some apart
    ang = rng.uniform(0, 2 * np.pi, m)
    h = rng.normal(scale=rng.choice([0.0, 1e-3, 0.05, 0.5], m), size=(2, m))
    return dict(
        dx=r * np.cos(ang),
        dy=r * np.sin(ang),
        radsum=radsum,
        meff=rng.uniform(0.2, 0.6, m),
        vr=rng.normal(scale=0.05, size=(2, m)),
        wsum=rng.normal(scale=0.05, size=m),
        h=h,
    )


@pytest.mark.parametrize("frictional,update", [(True, True), (True, False), (False, True)])
def test_law_block_lanes_are_the_scalar_law_bit_for_bit(frictional, update):
    p = dem.DEMParams(frictional=frictional, dt=0.02, **PARAMS).vector()
    rng = np.random.default_rng(7)
    m = 203  # not a multiple of the vector width: the loop's remainder is covered too
    q = random_pairs(rng, m)
    pair, res = kl.work_buffers(8, 256)  # room for 2048 pairs
    pair[kl.DX, :m], pair[kl.DY, :m] = q["dx"], q["dy"]
    pair[kl.VR1, :m], pair[kl.VR2, :m] = q["vr"]
    pair[kl.WSUM, :m] = q["wsum"]
    h = q["h"].copy()  # law_block writes the new history here
    kl.law_block(0, m, pair, q["radsum"], q["meff"], h, res, p, frictional, update)
    touch = q["dx"] ** 2 + q["dy"] ** 2 < q["radsum"] ** 2
    assert 0.2 * m < touch.sum() < 0.9 * m
    slid = 0
    for k in range(m):
        rsq = q["dx"][k] ** 2 + q["dy"][k] ** 2
        fx, fy, tor3, fn, fs1, fs2, s1, s2 = kl._law(
            q["dx"][k], q["dy"][k], rsq, q["radsum"][k], q["meff"][k], q["vr"][0, k], q["vr"][1, k], q["wsum"][k],
            q["h"][0, k], q["h"][1, k], p, frictional, update,
        )  # fmt: skip
        want = (fx, fy, tor3, s1, s2) if touch[k] else (0.0,) * 5
        if frictional and touch[k]:
            slid += bool(np.hypot(fs1, fs2) >= PARAMS["mu"] * fn * (1 - 1e-12))
        got = [res[kl.FX, k], res[kl.FY, k], res[kl.TOR3, k], h[0, k], h[1, k]]
        n_out = 5 if frictional else 2
        np.testing.assert_array_equal(got[:n_out], want[:n_out])
    if frictional:
        assert 0 < slid < touch.sum(), "need sliding and sticking pairs"


@pytest.fixture(scope="module")
def state():
    pk = packing.random_packing(N, 0.84, seed=3)
    pre = dem.simulator(pk.radii, pk.side, dem.DEMParams(frictional=False), engine="numba")
    s = np.asarray(pre.run(dem.stack([pre.init(pk.positions)]), 300).position[0])
    sim = dem.simulator(pk.radii, pk.side, dem.DEMParams(**PARAMS), engine="numba")
    rng = np.random.default_rng(2)
    st = dem.stack([sim.init(s, tilt=0.1, velocity=0.3 * rng.normal(size=(N, 2)), omega=0.5 * rng.normal(size=N))])
    return sim, pk, st


def test_fused_time_step_is_the_separate_passes_bit_for_bit(state):
    from jamjax.dem import kernel as kn
    from jamjax.dem import kernel_host as kh
    from jamjax.dem import kernel_step as ks

    sim, pk, st = state
    grid = dc.make_grid(pk.side, pk.radii, sim.params.skin, 1)
    model = kh.Model(sim.params, pk.radii, np.asarray(sim.particles.mass), grid.nx, grid.ny)
    fused, sep = kh.to_arrays(model, st), kh.to_arrays(model, st)
    steps = 150
    ks.run_steps(
        steps, True, fused["pos"], fused["vel"], fused["omega"], fused["force"], fused["torque"], fused["ref"],
        fused["partner"], fused["hist"], fused["side"], fused["tilt"], model.radius, model.mass, model.prm, model.grid,
        fused["meta"], fused["status"], fused["done"], fused["built"],
    )  # fmt: skip
    a, prm, dt = sep, model.prm, float(model.prm[kn.DT])
    for _ in range(steps):
        kn._kick(a["vel"][0], a["omega"][0], a["force"][0], a["torque"][0], model.radius, model.mass, dt, True)
        if kn._drift_and_test(a["pos"][0], a["vel"][0], a["ref"][0], a["side"][0], a["tilt"][0], dt, prm[kn.SKIN]):
            assert not kn._sample_rebuild(
                0, a["pos"], a["ref"], a["partner"], a["hist"], a["side"], a["tilt"], model.radius, prm, model.grid,
                a["meta"], a["status"], True,
            )  # fmt: skip
        kn._forces(
            a["pos"][0], a["vel"][0], a["omega"][0], a["partner"][0], a["hist"][0], model.radius, model.mass,
            a["side"][0], a["tilt"][0], prm, True, True, a["force"][0], a["torque"][0],
        )  # fmt: skip
        kn._kick(a["vel"][0], a["omega"][0], a["force"][0], a["torque"][0], model.radius, model.mass, dt, True)
    assert fused["done"][0] == steps and fused["meta"][0, 4] - np.asarray(st.contacts.builds)[0] >= 2
    for k in ("pos", "vel", "omega", "force", "torque", "ref", "partner", "hist", "meta", "status"):
        np.testing.assert_array_equal(fused[k], sep[k], err_msg=k)


@pytest.mark.parametrize("case", ["every wrap case and a NaN", "far drifts, no NaN", "small drifts"])
def test_vectorised_close_of_a_block_is_the_scalar_passes_bit_for_bit(case):
    """``kernel_step._close_block`` (drag, two half kicks, drift with the wrap and the skin test, in
    a vectorised loop, with a scalar redo of the coordinates outside [-1, 2)) against the separate
    scalar passes, with drifts that land in each case of the wrap."""
    from jamjax.dem import kernel as kn
    from jamjax.dem import kernel_step as ks

    rng = np.random.default_rng(11)
    n, side, tilt, dt, eta, skin = 203, 20.0, 0.13, 0.01, 0.3, 0.5
    pos = rng.random((n, 2))
    ref = (pos + rng.normal(scale=0.002, size=(n, 2))) % 1.0
    vel = rng.normal(scale=0.5, size=(n, 2))
    force = rng.normal(size=(n, 2))
    torque, omega = rng.normal(size=n), rng.normal(size=n)
    radius, mass = rng.uniform(0.5, 0.7, n), rng.uniform(0.8, 1.2, n)
    if case != "small drifts":
        # x after the drift (vy = 0, no net force: dsx = dt vx / side): each range of the wrap, its
        # edges, x + 1 rounding up to 1, and (first case) a NaN
        lands = [0.5, 1.0, 1.5, 2.0 - 1e-16, 2.0, 3.7, -1e-18, -0.5, -1.0, -1.0 - 1e-16, -2.3, 1e3]
        if case.endswith("a NaN"):
            lands.append(np.nan)
        for k, x in enumerate(lands):
            i = 3 + 7 * k
            pos[i, 0] = 0.25
            vel[i] = ((x - 0.25) * side / dt, 0.0)
            force[i] = eta * vel[i]
    kick = ks._kick_factors(radius, mass, dt)
    lim = (0.5 * skin) ** 2

    want = [a.copy() for a in (pos, vel, omega, force, torque)]
    wp, wv, wo, wf, wt = want
    kn._drag(wf, wv, eta)
    kn._kick(wv, wo, wf, wt, radius, mass, dt, True)
    kn._kick(wv, wo, wf, wt, radius, mass, dt, True)
    kn._zero(wf, wt, True)
    rebuild = kn._drift_and_test(wp, wv, ref, side, tilt, dt, skin)

    got = [a.copy() for a in (pos, vel, omega, force, torque)]
    gp, gv, go, gf, gt = got
    flat = (gp.reshape(2 * n), gv.reshape(2 * n), gf.reshape(2 * n), ref.reshape(2 * n))
    big, nan = False, False
    for i0 in range(0, n, 64):
        big, nan = ks._close_block(i0, min(i0 + 64, n), flat, go, gt, kick, eta, dt, lim, side, tilt, True, big, nan)
    assert (big and not nan) == rebuild
    assert rebuild == (case == "far drifts, no NaN")
    assert nan == case.endswith("a NaN")
    for name, w, g in zip(("pos", "vel", "omega", "force", "torque"), want, got):
        np.testing.assert_array_equal(g, w, err_msg=name)
    assert np.all((gp[np.isfinite(gp)] >= 0) & (gp[np.isfinite(gp)] < 1))


@pytest.mark.parametrize("frictional", [True, False])
def test_prefetching_gather_is_the_plain_gather_bit_for_bit(frictional):
    """``gather_block`` with ``far`` (the prefetches of the second ends, taken from FAR_MIN_N
    particles on) gathers what it gathers without, and so does ``gather_pairs`` (the split pass's,
    reads prefetched only), over a whole pair list and over a block inside it; the prefetch index
    stays inside the block (a bounds-checked copy of the loop)."""
    import numba

    rng = np.random.default_rng(5)
    n, m = 500, 3 * kl.AHEAD + 17
    pi = np.sort(rng.integers(0, n - 1, m)).astype(np.uint32)
    pj = (pi + 1 + rng.integers(0, n - 1 - pi)).astype(np.uint32)
    pos, vel = rng.random((n, 2)), rng.normal(size=(n, 2))
    omega, radius = rng.normal(size=n), rng.uniform(0.5, 0.7, n)
    force, torque = rng.normal(size=(n, 2)), rng.normal(size=n)
    keep = force.copy(), torque.copy()
    checked = numba.njit(boundscheck=True)(kl._gather_loop.py_func)
    for p0, p1 in ((0, m), (17, m - 5)):
        out = {}
        for kind in ("plain", "far", "pairs"):
            pair, _ = kl.work_buffers(8, n)
            pair[:] = np.nan
            args = (p0, p1, pi[:p1], pj[:p1], pos, vel, omega, radius, 30.0, 0.13, frictional, pair)
            if kind == "pairs":
                kl.gather_pairs(*args, True)
                checked(*args, True, False, pos, omega)  # an index past pj[:p1] raises IndexError here
            else:
                kl.gather_block(*args, kind == "far", force, torque)
                checked(*args, kind == "far", kind == "far", force, torque)
            out[kind] = pair[:, : p1 - p0].copy()
        assert np.all(np.isfinite(out["plain"]))
        np.testing.assert_array_equal(out["far"], out["plain"])
        np.testing.assert_array_equal(out["pairs"], out["plain"])
    np.testing.assert_array_equal(force, keep[0])  # a prefetch for a write writes nothing
    np.testing.assert_array_equal(torque, keep[1])
