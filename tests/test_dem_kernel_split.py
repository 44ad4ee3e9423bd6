"""One sample's time steps split over the threads (jamjax/dem/kernel_split.py) against the serial
numba kernel (kernel_step.run_steps, itself tested against the JAX reference in test_dem_kernel.py):
the same bits for every number of parts, with rebuilds, sticking and sliding contacts, a tilted
cell and shear."""

import jax
import numba
import numpy as np
import pytest

import jamjax  # noqa: F401
from jamjax import dem, packing
from jamjax.dem import engine, kernel_host, kernel_split
from jamjax.dem.kernel_step import run_steps

N = 600


@pytest.fixture(scope="module")
def start():
    p = packing.random_packing(N, 0.84, seed=5)
    pre = dem.simulator(p.radii, p.side, dem.DEMParams(frictional=False))
    s = np.asarray(pre.run(dem.stack([pre.init(p.positions)]), 300).position[0])
    return p, s


def _state(p, s, frictional):
    sim = dem.simulator(p.radii, p.side, dem.DEMParams(mu=0.5, frictional=frictional), engine="numba")
    rng = np.random.default_rng(7)
    kw = dict(omega=0.5 * rng.normal(size=N)) if frictional else {}
    return sim, dem.stack([sim.init(s, tilt=0.1, velocity=0.3 * rng.normal(size=(N, 2)), **kw)])


def _model(sim, st, monkeypatch):
    """The engine's :class:`kernel_host.Model` (what its time loop passes to the kernels)."""
    models = []
    with monkeypatch.context() as m:
        m.setattr(kernel_host, "_steps", lambda model, a, n: models.append(model))
        sim.run(st, 1)
    return models[0]


def _args(model, a, n_steps):
    return (
        n_steps, model.frictional, a["pos"], a["vel"], a["omega"], a["force"], a["torque"], a["ref"], a["partner"],
        a["hist"], a["side"], a["tilt"], model.radius, model.mass, model.prm, model.grid, a["meta"], a["status"],
        a["done"], a["built"],
    )  # fmt: skip


@pytest.mark.parametrize("frictional", [True, False])
def test_every_number_of_parts_gives_the_bits_of_the_serial_kernel(start, frictional, monkeypatch):
    sim, st = _state(*start, frictional)
    model = _model(sim, st, monkeypatch)
    ref = kernel_host.to_arrays(model, st)
    run_steps(*_args(model, ref, 300))
    assert ref["meta"][0, 4] - int(np.asarray(st.contacts.builds)[0]) >= 3, "the run must hold rebuilds"
    if frictional:
        h = np.abs(ref["hist"]).max(-1)
        assert (h > 0).sum() > 100  # contacts with tangential history
    for nt in (1, 2, 3):
        a = kernel_host.to_arrays(model, st)
        kernel_split.run_steps_split(0, nt, *_args(model, a, 300))
        for k in ref:
            np.testing.assert_array_equal(a[k], ref[k], err_msg=f"{k}, {nt} parts")


def test_a_sample_large_enough_to_prefetch_splits_with_the_bits_of_the_serial_kernel(start, monkeypatch):
    """From FAR_MIN_N particles on both kernels prefetch the second ends (the split pass reads only):
    the relaxed start tiled 15 x 15 (135,000 disks), 40 steps with a rebuild, the same bits in 1,
    2 and 3 parts as the serial kernel."""
    from jamjax.dem import kernel_law

    p, s = start
    t = 15
    tile = np.stack(np.meshgrid(np.arange(t), np.arange(t), indexing="ij"), -1).reshape(-1, 1, 2)
    big_s = ((s[None] + tile) / t).reshape(-1, 2)
    radii = np.tile(np.asarray(p.radii), t * t)
    assert kernel_law.prefetches(radii.size)
    sim = dem.simulator(radii, t * p.side, dem.DEMParams(mu=0.5), engine="numba")
    rng = np.random.default_rng(3)
    st = dem.stack(
        [sim.init(big_s, velocity=0.3 * rng.normal(size=big_s.shape), omega=0.5 * rng.normal(size=radii.size))]
    )
    model = _model(sim, st, monkeypatch)
    ref = kernel_host.to_arrays(model, st)
    run_steps(*_args(model, ref, 40))
    assert ref["meta"][0, 4] > int(np.asarray(st.contacts.builds)[0]), "the run must hold a rebuild"
    assert (np.abs(ref["hist"]).max(-1) > 0).sum() > 10_000
    for nt in (1, 2, 3):
        a = kernel_host.to_arrays(model, st)
        kernel_split.run_steps_split(0, nt, *_args(model, a, 40))
        for k in ref:
            np.testing.assert_array_equal(a[k], ref[k], err_msg=f"{k}, {nt} parts")


def test_the_engine_splits_a_sample_smaller_than_the_thread_count_with_the_same_bits(start, monkeypatch):
    if numba.get_num_threads() < 2:
        pytest.skip("one numba thread: nothing to split over")
    sim, st = _state(*start, True)
    threads = numba.get_num_threads()
    assert engine.split_parts(1, N, threads) == 1  # N = 600: parts of 2048 or more, so the serial kernel
    serial = sim.shear(sim.run(st, 100), 3, 1e-3, 40)
    calls = []
    split = kernel_split.run_steps_split
    monkeypatch.setattr(engine, "SPLIT_PART_MIN", 100)
    monkeypatch.setattr(kernel_split, "run_steps_split", lambda *a: calls.append(a[1]) or split(*a))
    assert engine.split_parts(1, N, threads) == min(threads, 6) and engine.split_parts(threads, N, threads) == 1
    two = sim.shear(sim.run(st, 100), 3, 1e-3, 40)
    assert calls and set(calls) == {min(threads, 6)}
    for x, y in zip(jax.tree_util.tree_leaves(two), jax.tree_util.tree_leaves(serial)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_a_rebuild_that_overflows_stops_the_split_sample_where_the_serial_kernel_stops(start, monkeypatch):
    # the candidate slots cut to the current list's widest row: a later rebuild overflows; both
    # kernels must stop at the same step with the same status, counters and (mid-step) arrays
    sim, st = _state(*start, True)
    model = _model(sim, st, monkeypatch)
    base = kernel_host.to_arrays(model, st)
    k = int((base["partner"][0] < N).sum(-1).max())
    base["partner"] = np.ascontiguousarray(base["partner"][:, :, :k])
    base["hist"] = np.ascontiguousarray(base["hist"][:, :, :k])
    base["vel"] *= 4.0  # fast: the neighbourhoods change
    runs = []
    for split in (False, True):
        a = {key: v.copy() for key, v in base.items()}
        if split:
            kernel_split.run_steps_split(0, 2, *_args(model, a, 400))
        else:
            run_steps(*_args(model, a, 400))
        runs.append(a)
    assert runs[0]["status"][0] & int(dem.OVERFLOW) and runs[0]["done"][0] < 400
    for key in base:
        np.testing.assert_array_equal(runs[1][key], runs[0][key], err_msg=key)


@pytest.mark.parametrize("frictional", [True, False])
def test_shear_cycles_split_over_parts_give_the_bits_of_the_serial_cycles(start, frictional, monkeypatch):
    """kernel_split.split_cycles (affine step, setup forces split as the steps are, time steps) for
    1, 2, 3 parts against kernel_cycles.run_cycles (itself the host loop's bits,
    test_dem_kept_lists.py): every array, through a remap and rebuilds, bit for bit."""
    from jamjax.dem import kernel_cycles

    sim, st = _state(*start, frictional)
    model = _model(sim, st, monkeypatch)
    base = kernel_host.to_arrays(model, st)
    base["tilt"][:] = 0.49
    arrays = lambda a: (  # noqa: E731
        model.frictional, a["pos"], a["vel"], a["omega"], a["force"], a["torque"], a["ref"], a["partner"], a["hist"],
        a["side"], a["tilt"], a["strain"], model.radius, model.mass, model.prm, model.grid, a["meta"], a["status"],
        a["done"], a["built"],
    )  # fmt: skip
    ref = {k: v.copy() for k, v in base.items()}
    kernel_cycles.run_cycles(40, 1e-3, 5, *arrays(ref))
    assert ref["tilt"][0] < 0 and ref["meta"][0, 4] - base["meta"][0, 4] >= 2  # a remap, rebuilds
    for nt in (1, 2, 3):
        a = {k: v.copy() for k, v in base.items()}
        kernel_split.split_cycles(0, nt, 40, 1e-3, 5, True, *arrays(a))
        for k in ref:
            assert a[k].tobytes() == ref[k].tobytes(), f"{k}, {nt} parts"


def test_the_engine_splits_the_shear_cycles_of_a_sample_smaller_than_the_thread_count(start, monkeypatch):
    if numba.get_num_threads() < 2:
        pytest.skip("one numba thread: nothing to split over")
    sim, st = _state(*start, True)
    serial = sim.shear(st, 30, 1e-3, 3)
    calls = []
    split = kernel_split.split_cycles
    monkeypatch.setattr(engine, "SPLIT_PART_MIN", 100)
    monkeypatch.setattr(kernel_split, "split_cycles", lambda *a: calls.append(a[1]) or split(*a))
    two = sim.shear(st, 30, 1e-3, 3)
    assert calls and set(calls) == {min(numba.get_num_threads(), 6)}
    for x, y in zip(jax.tree_util.tree_leaves(two), jax.tree_util.tree_leaves(serial)):
        assert np.asarray(x).tobytes() == np.asarray(y).tobytes()
