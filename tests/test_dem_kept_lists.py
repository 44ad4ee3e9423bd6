"""Finite-rate shear cycles that keep the neighbour list across affine steps (numba:
jamjax/dem/kernel_host.py ``shear``; JAX: jamjax/dem/compiled.py ``_cycles_fn``; the skin rule
``kernel.skin_lim``): the same bits as a rebuild every cycle, far fewer rebuilds, and a list that
holds every touching pair at every cycle, checked by brute force; the plain Verlet rule, which
ignores the affine change of separations, misses touching pairs in the same case."""

import dataclasses

import numpy as np
import pytest

import jamjax  # noqa: F401
from jamjax import dem, packing
from jamjax.dem import contacts as dc
from jamjax.dem import kernel, kernel_host
from jamjax.dem.integrate import PAIR_BLOCK
from tests.test_dem_kernel_split import _model

N = 300


@pytest.fixture(scope="module")
def start():
    p = packing.random_packing(N, 0.84, seed=11)
    pre = dem.simulator(p.radii, p.side, dem.DEMParams(frictional=False))
    s = np.asarray(pre.run(dem.stack([pre.init(p.positions)]), 300).position[0])
    return p, s


def _batch(p, s, frictional, tilt):
    sim = dem.simulator(p.radii, p.side, dem.DEMParams(mu=0.5, frictional=frictional), engine="numba")
    out = []
    for seed in (1, 2):
        rng = np.random.default_rng(seed)
        kw = dict(omega=0.3 * rng.normal(size=N)) if frictional else {}
        out.append(sim.init(s, tilt=tilt, velocity=0.05 * rng.normal(size=(N, 2)), **kw))
    return sim, dem.stack(out)


def touching_pairs(pos, side, tilt, radius):
    """All pairs i < j closer than R_i + R_j, by brute force over every pair (minimum image in
    fractional coordinates, as the engines take it)."""
    d = pos[:, None, :] - pos[None, :, :]
    d -= np.rint(d)
    dx = side * (d[..., 0] + tilt * d[..., 1])
    dy = side * d[..., 1]
    r = radius[:, None] + radius[None, :]
    i, j = np.nonzero(np.triu(dx * dx + dy * dy < r * r, 1))
    return set(zip(i.tolist(), j.tolist()))


def listed(partner):
    n = partner.shape[0]
    return {(i, int(j)) for i in range(n) for j in partner[i] if j < n}


def _assert_kept_is_every(st, kept, every, frictional, skin, cycles, most_kept_builds):
    """``kept`` (lists kept) and ``every`` (a rebuild every cycle), both sheared from ``st`` across a
    remap: every array of the state and the history by pair bit for bit; at least a rebuild a cycle
    against at most ``most_kept_builds``; the kept state passes the plain skin test in its own cell
    (what every call assumes)."""
    assert float(kept.cell.tilt[0]) < 0, "the run must cross a remap"
    names = ["position", "velocity", "force", "step", "status", "cell.tilt", "cell.strain"]
    names += ["omega", "torque"] if frictional else []
    for name in names:
        x, y = kept, every
        for part in name.split("."):
            x, y = getattr(x, part), getattr(y, part)
        assert np.asarray(x).tobytes() == np.asarray(y).tobytes(), name
    for x, y in zip(dem.unstack(kept), dem.unstack(every)) if frictional else ():
        hx, hy = dc.pair_history(x.contacts), dc.pair_history(y.contacts)
        assert hx.keys() == hy.keys() and len(hy) > 100
        assert all(np.asarray(hx[k]).tobytes() == np.asarray(hy[k]).tobytes() for k in hy)
    b0 = np.asarray(st.contacts.builds)
    built_kept, built_every = np.asarray(kept.contacts.builds) - b0, np.asarray(every.contacts.builds) - b0
    assert np.all(built_every >= cycles) and np.all(built_kept <= most_kept_builds), (built_kept, built_every)
    for x in dem.unstack(kept):
        pos, ref = np.asarray(x.position), np.asarray(x.contacts.reference)
        assert kernel._list_holds(pos, ref, float(x.cell.side), float(x.cell.tilt), (0.5 * skin) ** 2)


@pytest.mark.parametrize("frictional", [True, False])
def test_kept_lists_give_the_bits_of_a_rebuild_every_cycle(start, frictional, monkeypatch):
    """Through 120 cycles of 3 steps with a remap on the way (tilt 0.4 -> past 0.5): every array
    of the state bit for bit, with about a tenth of the rebuilds."""
    p, s = start
    sim, st = _batch(p, s, frictional, tilt=0.4)
    model = _model(sim, st, monkeypatch)
    dg = 1e-3
    kept = kernel_host.shear(model, st, 120, dg, 3, keep=True)
    every = kernel_host.shear(model, st, 120, dg, 3, keep=False)
    _assert_kept_is_every(st, kept, every, frictional, sim.params.skin, 120, 12)


def _cycle_by_cycle(model, st, n_cycles, dg, n_steps, plain):
    """The host's shear loop, cycle by cycle, with the list checked against the brute-force
    touching pairs after each setup and each cycle. ``plain``: the skin test of an unsheared cell
    (a list counted as built at the current tilt), the rule that ignores the affine change.
    Returns (touching pairs missing from the list, summed over the checks; rebuilds)."""
    a = kernel_host.to_arrays(model, st)
    missing = 0
    builds0 = a["meta"][:, 4].copy()
    for _ in range(n_cycles):
        kernel_host._affine(a, dg)
        if plain:
            a["built"][:] = a["tilt"]
        kernel_host._setup(model, a, keep=True)
        for check in range(2):
            for b in range(a["pos"].shape[0]):
                touch = touching_pairs(a["pos"][b], a["side"][b], a["tilt"][b], model.radius)
                missing += len(touch - listed(a["partner"][b]))
            if check == 0:
                if plain:
                    a["built"][:] = a["tilt"]
                kernel_host._steps(model, a, n_steps)
        assert not np.any(a["status"])
    return missing, a["meta"][:, 4] - builds0


def test_the_sheared_skin_rule_never_misses_a_touching_pair_and_the_plain_rule_does(start, monkeypatch):
    """Large affine steps (dg = 0.01, 30 cycles of 2 steps, slow particles): the affine change of
    separations exceeds the skin long before any particle moves skin/2. The sheared rule keeps
    every touching pair listed and rebuilds when the shear has used the skin; the plain Verlet rule never rebuilds
    and lets touching pairs fall out of the list."""
    p, s = start
    sim, st = _batch(p, s, True, tilt=0.0)
    model = _model(sim, st, monkeypatch)
    missing, builds = _cycle_by_cycle(model, st, 30, 0.01, 2, plain=False)
    assert missing == 0
    assert np.all(builds >= 1) and np.all(builds < 30), builds
    missing_plain, builds_plain = _cycle_by_cycle(model, st, 30, 0.01, 2, plain=True)
    assert missing_plain > 0 and np.all(builds_plain == 0), (missing_plain, builds_plain)


def test_the_skin_limit_is_the_verlet_rule_unsheared_and_rebuilds_past_its_budget():
    skin, rmax = 0.3, 0.7
    assert kernel.skin_lim(skin, 0.25, 0.25, rmax) == (0.5 * skin) * (0.5 * skin)
    d = 0.02
    s = (skin - 2 * rmax * d) / (1 + d)
    assert kernel.skin_lim(skin, 0.1 + d, 0.1, rmax) == pytest.approx((0.5 * s) ** 2, rel=1e-12)
    assert kernel.skin_lim(skin, 0.1 - d, 0.1, rmax) == pytest.approx((0.5 * s) ** 2, rel=1e-12)
    assert kernel.skin_lim(skin, skin / (2 * rmax), 0.0, rmax) == -1.0  # the shear used the whole skin
    assert kernel.skin_lim(skin, 0.1, np.nan, rmax) == -1.0  # built nowhere: rebuild


def test_the_engine_shear_call_keeps_lists_and_agrees_with_the_jax_reference(start):
    """sim.shear on both engines from one start: both keep their lists by the same rule (one
    sample: the same rebuilds), and the states agree to round-off."""
    p, s = start
    out = {}
    for engine in ("jax", "numba"):
        sim = dem.simulator(p.radii, p.side, dem.DEMParams(mu=0.5), engine=engine)
        rng = np.random.default_rng(3)
        st = dem.stack([sim.init(s, tilt=0.1, velocity=0.05 * rng.normal(size=(N, 2)), omega=0.3 * rng.normal(size=N))])
        b0 = int(st.contacts.builds[0])
        sh = sim.shear(st, 40, 1e-3, 5)
        out[engine] = sh, int(sh.contacts.builds[0]) - b0
    (j, bj), (n, bn) = out["jax"], out["numba"]
    for x, y in ((n.position, j.position), (n.velocity, j.velocity), (n.omega, j.omega), (n.force, j.force)):
        x, y = np.asarray(x), np.asarray(y)
        assert np.max(np.abs(x - y)) <= 1e-12 * np.max(np.abs(y))
    assert bj == bn and 1 <= bn <= 8, (bj, bn)


def test_the_jax_skin_limit_is_the_numba_rule():
    skin, rmax = 0.3, 0.7
    tilts = [0.25, 0.27, 0.1, -0.3, 0.5, 0.0, 0.21]
    builts = [0.25, 0.25, 0.12, -0.29, np.nan, 0.3, 0.0]
    for t, b in zip(tilts, builts):
        assert float(dc.skin_lim(skin, t, b, rmax)) == kernel.skin_lim(skin, t, b, rmax), (t, b)


@pytest.mark.parametrize("frictional", [True, False])
def test_the_jax_cycles_keep_lists_with_the_bits_of_a_rebuild_every_cycle(start, frictional):
    """The JAX engine's shear call (lists kept across the affine steps) against its own affine
    step and run alternated (a rebuild at every setup): 60 cycles of 3 steps across a remap, a
    batch of two, every array and the history bit for bit, with a tenth of the rebuilds; the
    state handed back passes the plain skin test in its own cell. (Bit for bit because the N K
    slots fit one block of ``integrate.PAIR_BLOCK``: over several blocks JAX's sums follow the
    pairs' places in the list, which a kept list's stale pairs shift, and agree to round-off.)"""
    p, s = start
    sim = dem.simulator(p.radii, p.side, dem.DEMParams(mu=0.5, frictional=frictional), engine="jax")
    out = []
    for seed in (1, 2):
        rng = np.random.default_rng(seed)
        kw = dict(omega=0.3 * rng.normal(size=N)) if frictional else {}
        out.append(sim.init(s, tilt=0.46, velocity=0.05 * rng.normal(size=(N, 2)), **kw))
    st = dem.stack(out)
    kept = sim.shear(st, 60, 1e-3, 3)
    every = st
    for _ in range(60):
        every = sim.run(sim.affine(every, 1e-3), 3)
    assert N * kept.contacts.partner.shape[-1] <= PAIR_BLOCK
    _assert_kept_is_every(st, kept, every, frictional, sim.params.skin, 60, 8)


@pytest.mark.parametrize("frictional", [True, False])
def test_the_cycles_in_one_kernel_call_are_the_host_loop_bit_for_bit(start, frictional, monkeypatch):
    """kernel_cycles.run_cycles against the host loop (affine step in NumPy, then the setup and
    time-step kernels per cycle) with the same kept-list rule: every array, the lists, rebuild
    counters and references included, bit for bit; through a remap, 1 and 4 steps per cycle, and a
    sample whose state is not finite (flagged in both, the other sample unharmed)."""
    p, s = start
    sim, st = _batch(p, s, frictional, tilt=0.45)
    model = _model(sim, st, monkeypatch)
    for n_steps, bad in ((1, False), (4, True)):
        a0 = kernel_host.to_arrays(model, st)
        if bad:
            a0["vel"][1, 17, 0] = np.nan
        fused = {k: v.copy() for k, v in a0.items()}
        loop = {k: v.copy() for k, v in a0.items()}
        kernel_host._cycles(model, fused, 90, 1e-3, n_steps)
        kernel_host._shear_loop(model, loop, 90, 1e-3, n_steps, keep=True)
        assert fused["tilt"][0] < 0 and fused["meta"][0, 4] - a0["meta"][0, 4] >= 1  # a remap, a rebuild
        for k in fused:
            assert fused[k].tobytes() == loop[k].tobytes(), k  # signed zeros and NaN bits included
        assert bool(fused["status"][1] & int(dem.NONFINITE)) == bad and fused["status"][0] == 0


def test_a_rebuild_that_overflows_in_the_cycles_stops_there_and_the_driver_redoes_the_call(start, monkeypatch):
    """The candidate slots cut to the widest row of the start: a rebuild inside the cycles
    overflows. In one kernel call the sample stops where the host loop stops it (every array bit
    for bit); through sim.shear the driver grows K and redoes the call, and the result is that of
    a simulator with room from the start."""
    p, s = start
    sim, st = _batch(p, s, True, tilt=0.2)
    st = dem.stack([dem.unstack(st)[0]])
    fast = dem.stack([dataclasses.replace(dem.unstack(st)[0], velocity=30.0 * np.asarray(st.velocity[0]))])
    model = _model(sim, fast, monkeypatch)
    base = kernel_host.to_arrays(model, fast)
    k = int((base["partner"][0] < N).sum(-1).max())
    base["partner"] = np.ascontiguousarray(base["partner"][:, :, :k])
    base["hist"] = np.ascontiguousarray(base["hist"][:, :, :k])
    fused = {key: v.copy() for key, v in base.items()}
    loop = {key: v.copy() for key, v in base.items()}
    kernel_host._cycles(model, fused, 100, 1e-3, 4)
    kernel_host._shear_loop(model, loop, 100, 1e-3, 4, keep=True)
    assert fused["status"][0] & int(dem.OVERFLOW) and fused["done"][0] < 400
    for key in base:
        assert fused[key].tobytes() == loop[key].tobytes(), key
    # through the driver: a simulator whose K is the start's widest row, against one with room
    tight = dem.simulator(p.radii, p.side, sim.params, engine="numba", capacity=k)
    start_tight = dem.stack(
        [tight.init(s, tilt=0.2, velocity=np.asarray(fast.velocity[0]), omega=np.asarray(fast.omega[0]))]
    )
    k0 = tight.capacities["K"]
    a, b = tight.shear(start_tight, 100, 1e-3, 4), sim.shear(fast, 100, 1e-3, 4)
    assert tight.capacities["K"] > k0 and int(a.status[0]) == 0 == int(b.status[0])
    for name in ("position", "velocity", "omega", "force", "torque", "step"):
        assert np.asarray(getattr(a, name)).tobytes() == np.asarray(getattr(b, name)).tobytes(), name
    ha, hb = dc.pair_history(dem.unstack(a)[0].contacts), dc.pair_history(dem.unstack(b)[0].contacts)
    assert ha.keys() == hb.keys() and all(np.array_equal(ha[q], hb[q]) for q in hb)
