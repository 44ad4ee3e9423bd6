"""Each sample's AQS path on its own host loop (jamjax.minimize.paths) and the numba half lists under it."""

import os
import signal

import jax.numpy as jnp
import numpy as np
import pytest

import jamjax
from jamjax.cell import Cell, shear_cell, to_cartesian, to_fractional
from jamjax.minimize import Minimizer, shear_paths
from jamjax.neighbors import NeighborManager
from protocols import aqs
from protocols.framework.outputs import StepsTable
from tests.test_aqs import _run


def _brute_force_pairs(x, radii, side, tilt, skin):
    """Every pair i < j whose minimum-image distance is below R_i + R_j + skin (O(N^2), NumPy)."""
    sy = x[:, 1] / side
    s = np.stack([x[:, 0] / side - tilt * sy, sy], -1)
    ds = s[:, None, :] - s[None, :, :]
    ds -= np.rint(ds)
    dx, dy = side * (ds[..., 0] + tilt * ds[..., 1]), side * ds[..., 1]
    reach = radii[:, None] + radii[None, :] + skin
    i, j = np.nonzero(np.triu(dx * dx + dy * dy < reach * reach, 1))
    return set(zip(i.tolist(), j.tolist()))


@pytest.mark.parametrize("tilt", [0.0, 0.31, -0.5, 0.5])
def test_numba_half_lists_hold_every_pair_within_reach_sorted_and_padded(tilt):
    p = jamjax.random_packing(600, 0.86, seed=3)
    x = np.asarray(p.cartesian())
    x = np.asarray(to_cartesian(to_fractional(x, p.side, 0.0), p.side, tilt))
    ref = _brute_force_pairs(x, np.asarray(p.radii), p.side, tilt, 0.4)
    # multiplier 0.3: the first capacity is too small, the list must grow (never be cut)
    for mult in (1.25, 0.3):
        nm = NeighborManager(p.radii, mode="cell-list", builder="numba", capacity_multiplier=mult)
        half = nm.build(x[None], [p.side], [tilt])[0]
        n_real = int(np.sum(half[0] < p.n))
        got = list(zip(half[0, :n_real].tolist(), half[1, :n_real].tolist()))
        assert set(got) == ref and len(got) == len(ref)
        assert got == sorted(got)  # by i, then j: the order the FIRE kernel's pair loop expects
        assert np.all(half[:, n_real:] == p.n)
        if mult < 1:
            assert nm.stats.pair_growths >= 1
    # the jax-md builder keeps the same pairs
    jx = np.asarray(NeighborManager(p.radii, mode="cell-list").build(x[None], [p.side], [tilt]))[0]
    assert {(int(a), int(b)) for a, b in jx.T if a < p.n} == ref


def _start(n, phis, seed=0):
    ps = [jamjax.random_packing(n, phi, seed=seed + b) for b, phi in enumerate(phis)]
    mz = Minimizer(ps[0].radii, 1e-12, 200_000, engine="numba", dt_max=0.6)
    sides = np.full(len(ps), ps[0].side)
    res = mz.minimize(jnp.stack([jnp.asarray(p.cartesian()) for p in ps]), sides, np.zeros(len(ps)))
    return mz, ps[0].side, np.asarray(to_fractional(res.x, ps[0].side, 0.0))


def test_shear_paths_give_the_bits_of_the_step_by_step_batch_on_any_thread_count():
    mz, side, s0 = _start(300, [0.86, 0.87, 0.88])
    assert mz.neighbors.mode == "cell-list" and mz.neighbors.builder == "numba"
    B, steps, dg = 3, 5, 2e-3
    g = np.zeros(B)
    p2 = shear_paths(mz, s0, side, g, g, dg, steps, threads=2)
    p1 = shear_paths(mz, s0, side, g, g, dg, steps, threads=1)
    alone = shear_paths(mz, s0[2:], side, g[2:], g[2:], dg, steps)
    assert p2.converged.all() and np.all(p2.max_force < 1e-12)
    assert np.all(p2.iterations > 10)
    for f in ("x", "s", "tilt", "strain", "iterations", "max_force"):
        assert np.array_equal(getattr(p2, f), getattr(p1, f)), f
        assert np.array_equal(getattr(p2, f)[:, 2], getattr(alone, f)[:, 0]), f
    # the protocol's former loop: affine step of the whole batch, one batched minimisation per step
    # (the cell arithmetic in NumPy, as the paths and the protocol's step-by-step loop)
    s, tilt = np.asarray(s0), np.zeros(B)
    for k in range(steps):
        cell, s = shear_cell(Cell(np.full(B, side), tilt, tilt), s, dg, xp=np)
        tilt = cell.tilt
        r = mz.minimize(to_cartesian(s, side, tilt[:, None], xp=np), np.full(B, side), tilt)
        s = to_fractional(r.x, side, tilt[:, None], xp=np)
        assert np.array_equal(np.asarray(r.x), p2.x[k])
        assert r.iterations.tolist() == p2.iterations[k].tolist()
    np.testing.assert_allclose(p2.strain[-1], steps * dg, rtol=1e-12)


def test_minimize_one_is_the_batch_of_one():
    mz, side, s0 = _start(300, [0.87])
    x = to_cartesian(s0[0], side, 1e-3)
    one = mz.minimize_one(x, side, 1e-3)
    batch = mz.minimize(x[None], np.array([side]), np.array([1e-3]))
    assert np.array_equal(np.asarray(one.x), np.asarray(batch.x))
    assert one.iterations.tolist() == batch.iterations.tolist() and one.converged.all()
    assert np.array_equal(np.asarray(x), np.asarray(to_cartesian(s0[0], side, 1e-3)))  # the input is not moved


def test_an_interrupt_inside_a_segment_resumes_bit_for_bit(tmp_path, monkeypatch):
    # checkpoint_every = 4: the paths run ahead to step 4, then 8; Ctrl-C after step 6 checkpoints there
    full, cut = tmp_path / "full", tmp_path / "cut"
    _run(full)
    orig = StepsTable.append
    rows = {"n": 0}

    def ctrl_c_after_step_6(self, r):
        rows["n"] += 1
        if rows["n"] == 7:  # step 0 is the first append
            os.kill(os.getpid(), signal.SIGINT)
        return orig(self, r)

    monkeypatch.setattr(StepsTable, "append", ctrl_c_after_step_6)
    with pytest.raises(KeyboardInterrupt):
        _run(cut)
    monkeypatch.setattr(StepsTable, "append", orig)
    segments = []
    orig_segment = aqs.AQS._segment

    def record(self, dg):
        segments.append(self.step)
        return orig_segment(self, dg)

    monkeypatch.setattr(aqs.AQS, "_segment", record)
    _run(cut, resume=True)
    assert segments[0] == 7  # the resumed run did start inside a segment
    assert (cut / "steps.csv").read_bytes() == (full / "steps.csv").read_bytes()


def test_threads_above_the_machine_are_refused(tmp_path):
    import numba

    with pytest.raises(jamjax.InputError, match="mechanics.threads"):
        _run(tmp_path, [f"mechanics.threads={numba.config.NUMBA_NUM_THREADS + 1}"])


def test_an_error_in_one_path_stops_the_others_and_is_raised():
    mz, side, s0 = _start(64, [0.86, 0.87, 0.88, 0.89])
    calls = {"n": 0}
    orig = mz.minimize_one

    def failing(x, side, tilt):
        calls["n"] += 1
        if calls["n"] == 3:
            raise jamjax.InputError("boom")
        return orig(x, side, tilt)

    mz.minimize_one = failing
    g = np.zeros(4)
    with pytest.raises(jamjax.InputError, match="boom"):
        shear_paths(mz, s0, side, g, g, 1e-3, 10, threads=2)
    # the other thread finishes the step it is in (at most one more if it was just taking it) and takes
    # no new one: far from the 40 queued
    assert calls["n"] <= 6


def test_stop_cuts_the_paths_to_the_steps_every_sample_has_done():
    mz, side, s0 = _start(64, [0.86, 0.87, 0.88])
    g = np.zeros(3)
    full = shear_paths(mz, s0, side, g, g, 1e-3, 6, threads=1)
    calls = {"n": 0}
    orig = mz.minimize_one

    def counting(*a):
        calls["n"] += 1
        return orig(*a)

    mz.minimize_one = counting
    # asked to stop after 4 steps: sample 0 has done 2, samples 1 and 2 one each
    cut = shear_paths(mz, s0, side, g, g, 1e-3, 6, threads=1, stop=lambda: calls["n"] >= 4)
    assert calls["n"] == 4 and len(cut.tilt) == 1
    assert np.array_equal(cut.x, full.x[:1]) and np.array_equal(cut.iterations, full.iterations[:1])
    # a stop asked before anything ran still gives every sample its first step
    first = shear_paths(mz, s0, side, g, g, 1e-3, 6, threads=2, stop=lambda: True)
    assert len(first.tilt) == 1 and np.array_equal(first.x, full.x[:1])


def test_ctrl_c_during_a_segment_stops_inside_it_and_resumes_bit_for_bit(tmp_path, monkeypatch):
    # checkpoint_every = 4: the second segment runs steps 5-8; Ctrl-C arrives during step 6 of sample 0
    full, cut = tmp_path / "full", tmp_path / "cut"
    _run(full)
    orig = Minimizer.minimize_one
    calls = {"n": 0}

    def ctrl_c_on_call_11(self, *a):
        calls["n"] += 1
        if calls["n"] == 11:
            os.kill(os.getpid(), signal.SIGINT)
        return orig(self, *a)

    monkeypatch.setattr(Minimizer, "minimize_one", ctrl_c_on_call_11)
    with pytest.raises(KeyboardInterrupt):
        _run(cut)
    monkeypatch.setattr(Minimizer, "minimize_one", orig)
    from protocols.framework.outputs import read_steps

    last = max(read_steps(cut / "steps.csv")["step"])
    assert 5 <= last <= 6  # not run on to the segment's end at step 8
    _run(cut, resume=True)
    assert (cut / "steps.csv").read_bytes() == (full / "steps.csv").read_bytes()
