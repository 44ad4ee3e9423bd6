"""The numba FIRE engine (jamjax.minimize.fire_kernel) against the JAX FIRE of jamjax.minimize.fire."""

import jax.numpy as jnp
import numpy as np
import pytest

import jamjax
from jamjax import soft_disks
from jamjax.cell import box_matrix
from jamjax.errors import CoincidentError, InputError
from jamjax.minimize import Minimizer, fire_kernel
from jamjax.neighbors import NeighborManager


def _batch(phis, n=64, seed=0, tilts=None):
    ps = [jamjax.random_packing(n, phi, seed=seed + b) for b, phi in enumerate(phis)]
    x = jnp.stack([jnp.asarray(p.cartesian()) for p in ps])
    tilts = jnp.zeros(len(phis)) if tilts is None else jnp.asarray(tilts)
    return ps[0].radii, x, jnp.array([p.side for p in ps]), tilts


def _energies(r, radii, sides, tilts):
    return np.array(
        [
            float(
                soft_disks.energy(
                    r.x[b], jnp.asarray(radii), box_matrix(sides[b], tilts[b]), None if r.idx is None else r.idx[b]
                )
            )
            for b in range(r.x.shape[0])
        ]
    )


def test_forces_match_soft_disks_on_a_half_list():
    radii, x, sides, tilts = _batch([0.9, 0.9], tilts=[0.0, 0.37])
    nm = NeighborManager(radii, mode="cell-list")
    idx = nm.build(x, sides, tilts)
    boxes = box_matrix(sides, tilts)
    fk = fire_kernel.forces(np.asarray(x), np.asarray(idx), np.asarray(boxes), np.asarray(radii))
    for b in range(2):
        fj = np.asarray(soft_disks.forces(x[b], jnp.asarray(radii), boxes[b], idx[b]))
        assert np.abs(fj).max() > 0.1
        np.testing.assert_allclose(fk[b], fj, rtol=0, atol=1e-14)


def test_forces_with_the_fused_half_kick_are_the_forces_then_the_kick_bit_for_bit():
    # forces_kick kicks each particle once its force is complete, inside the blocked force loop;
    # it must give the bits of the forces followed by a separate kick pass, over several blocks
    from jamjax.minimize import _fire_forces as ff

    radii, x, sides, tilts = _batch([0.9], n=512, tilts=[0.21])
    rng = np.random.default_rng(3)
    x = np.asarray(x[0]) + 0.05 * rng.normal(size=(512, 2))
    side, tilt = sides[0].item(), tilts[0].item()
    lists = {
        b: np.asarray(NeighborManager(radii, mode="cell-list", builder=b).build(x[None], sides, tilts))[0]
        for b in ("jax", "numba")
    }
    pairs = lists["numba"]
    nv, q, s2, ab, im = ff.pair_table(x, pairs, np.asarray(radii), side, tilt)
    assert nv > 3 * ff.BP and im.shape == (nv,)
    assert all(ff.sorted_half_list(p, int((p[0] < 512).sum())) for p in lists.values())  # both builders
    assert not ff.sorted_half_list(pairs[::-1], nv) and not ff.sorted_half_list(pairs[:, ::-1][:, -nv:], nv)
    v, f = rng.normal(size=(2, 512, 2))
    out, vt, sums = np.empty((512, 2)), np.empty((512, 2)), np.empty(4)
    assert ff.forces_kick(x, ab, nv, q, s2, im, side, tilt, 1.0, out, v, f, 0.05, vt, sums) == 0
    ref, vt_ref, sums_ref = np.empty((512, 2)), np.empty((512, 2)), np.zeros(4)
    assert ff.forces_one(x, ab, nv, q, s2, im, True, side, tilt, 1.0, ref) == 0
    ff.kick_range(0, 512, v, f, ref, 0.05, vt_ref, sums_ref)
    assert np.abs(ref).max() > 0.1 and np.array_equal(out, ref)
    assert np.array_equal(vt, vt_ref) and np.array_equal(sums, sums_ref)
    assert np.array_equal(vt_ref, v + 0.05 * (f + ref))
    np.testing.assert_allclose(sums_ref[:3], [np.sum(ref * vt_ref), np.sum(vt_ref**2), np.sum(ref**2)], rtol=1e-12)
    assert sums_ref[3] == np.max(ref[:, 0] * ref[:, 0] + ref[:, 1] * ref[:, 1])  # a maximum is exact


@pytest.mark.parametrize("cells", [3, 40_000])
def test_fixed_images_of_unwrapped_positions_are_the_minimum_images(cells):
    # each particle moved by whole cells (random integers up to ``cells``): the skin-bounded path
    # keeps each pair's image as two int16 counts, and beyond IMAGE_MAX cells falls back to the minimum
    # image per evaluation; either way the forces are those of the wrapped positions
    from jamjax.minimize import _fire_forces

    radii, x, sides, tilts = _batch([0.9], tilts=[0.37])
    nm = NeighborManager(radii, mode="cell-list")
    idx = np.asarray(nm.build(x, sides, tilts))
    boxes = np.asarray(box_matrix(sides, tilts))
    k = np.random.default_rng(1).integers(-cells, cells + 1, (1, x.shape[1], 2))
    far = np.asarray(x) + np.einsum("bij,bnj->bni", boxes, k)
    ref = np.asarray(soft_disks.forces(x[0], jnp.asarray(radii), jnp.asarray(boxes[0]), jnp.asarray(idx[0])))
    assert np.abs(ref).max() > 0.1
    nv, _, _, _, im = _fire_forces.pair_table(far[0], idx[0], np.asarray(radii), sides[0].item(), tilts[0].item())
    assert im.shape == ((nv,) if cells < _fire_forces.IMAGE_MAX else (0,))
    assert cells < _fire_forces.IMAGE_MAX or np.abs(k).max() > _fire_forces.IMAGE_MAX
    fk = fire_kernel.forces(far, idx, boxes, np.asarray(radii), fixed_images=True)
    # the moved positions keep fewer bits: ~3e-15 at 3 cells of side ~8, ~6e-11 at 40,000
    np.testing.assert_allclose(fk[0], ref, rtol=0, atol=1e-12 if cells < 10 else 1e-9)


@pytest.mark.parametrize("k", [(1, -1), (32767, -32767), (-32767, 32767), (32768, 0), (0, -32768)])
def test_pair_images_at_the_int16_bound_are_kept_or_fall_back(k):
    # a pair whose second disk sits k = (kx, ky) cells away: up to IMAGE_MAX = 32767 its image is kept
    # (packed as two int16 halves, read back as -k), one cell more gives the empty table of the
    # minimum-image fallback; either way the force is that of the unshifted pair
    from jamjax.minimize import _fire_forces as ff

    side, tilt = 10.0, 0.2
    radii = np.array([0.5, 0.7])
    box = np.array([[side, tilt * side], [0.0, side]])
    x = np.array([[1.0, 1.0], [1.5, 1.3]])
    far = x.copy()
    far[1] += box @ np.array(k, float)
    pairs = np.array([[0, 2], [1, 2]], np.int32)  # the pair (0, 1), then the padding N = 2
    nv, q, s2, ab, im = ff.pair_table(far, pairs, radii, side, tilt)
    assert nv == 1 and ff._ends(ab[0]) == (0, 1)
    kept = max(abs(k[0]), abs(k[1])) <= ff.IMAGE_MAX
    assert im.shape == ((1,) if kept else (0,))
    assert not kept or ff._image(im[0]) == (-k[0], -k[1])
    out, ref = np.empty((2, 2)), np.empty((2, 2))
    assert ff.forces_one(far, ab, nv, q, s2, im, True, side, tilt, 1.0, out) == 0
    t0 = ff.pair_table(x, pairs, radii, side, tilt)
    assert ff.forces_one(x, t0[3], 1, t0[1], t0[2], t0[4], True, side, tilt, 1.0, ref) == 0
    assert ref[0, 0] < -0.1 and np.array_equal(ref[1], -ref[0])  # disk 0 pushed away from disk 1
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-9)  # positions ~3e5 keep ~6e-11


@pytest.mark.parametrize("fixed_images", [True, False])
def test_two_touching_disks_at_one_position_are_named_instead_of_giving_nan(fixed_images):
    # the blocked loop (skin-bounded lists) counts them in its vectorised law, the minimum-image loop
    # tests each touching pair: both return 1 + the pair's index and never raise inside the kernel
    from jamjax.minimize import _fire_forces

    x = np.array([[3.0, 1.0], [1.0, 1.0], [1.0, 1.0]])
    radii = np.array([0.5, 0.7, 0.5])
    box = np.array([[10.0, 0.0], [0.0, 10.0]])
    pairs = fire_kernel.all_pairs(3, 1)  # (0, 1), (0, 2), (1, 2)
    out = np.empty_like(x)
    apart = x + [[0.0, 0.0], [0.3, 0.0], [0.0, 0.0]]
    assert _fire_forces.forces_one_sample(apart, pairs[0], box, radii, 1.0, fixed_images, out) == 0
    assert np.abs(out).max() > 0.1 and np.isfinite(out).all()
    assert _fire_forces.forces_one_sample(x, pairs[0], box, radii, 1.0, fixed_images, out) == 3
    # in a batch, the bad sample second: numba's parallel loop used to lose an exception raised there
    # and return that sample's forces as zeros
    xb = np.stack([apart, x])
    with pytest.raises(CoincidentError, match="sample 1: particles 1 and 2 touch at one position"):
        fire_kernel.forces(xb, np.concatenate([pairs, pairs]), np.stack([box, box]), radii, fixed_images=fixed_images)
    assert issubclass(CoincidentError, ZeroDivisionError)  # what this engine raised for it before


@pytest.mark.parametrize("variant", ["fire", "fire2"])
@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("listed", ["all-pairs", "skin"])
def test_particles_meeting_during_fire_are_named_and_the_other_samples_are_unharmed(variant, threads, listed):
    # equal forces and zero velocities move two coincident disks together: the first trial step's
    # forces find them; the kernel stops that sample with its code, the host names the pair. On a
    # skin-bounded list the Bitzek kernel kicks particles inside the force loop: the pair sits in a
    # later block, after particles already kicked, and the state must still be the one before
    import numba

    n, i, j = (64, 3, 7) if listed == "all-pairs" else (512, 403, 410)
    radii, x, sides, tilts = _batch([0.9, 0.9], n=n)
    x = np.array(x)
    boxes = np.asarray(box_matrix(sides, tilts))
    moved = x.copy()
    moved[1, j] = moved[1, i]
    if listed == "all-pairs":
        k = fire_kernel.FireKernel(1e-12, variant=variant)
        pairs = fire_kernel.all_pairs(n, 2)
    else:
        k = fire_kernel.FireKernel(1e-12, skin=0.4, variant=variant)
        pairs = np.asarray(NeighborManager(radii, mode="cell-list", builder="numba").build(moved, sides, tilts))
        at = np.flatnonzero((pairs[1, 0] == i) & (pairs[1, 1] == j))
        assert at.size == 1 and at[0] >= 2 * 256  # blocks of particles kicked before the pair's
    st = k.init(x, pairs, boxes, radii)
    st.x[1], st.x_ref[1] = moved[1], moved[1]
    st.f[1, j] = st.f[1, i]
    st.v[1] = np.random.default_rng(0).normal(0.0, 1e-3, (n, 2))
    st.v[1, j] = st.v[1, i]
    before = [a[1].copy() for a in (st.x, st.v, st.f)]
    good = k.init(x[:1], pairs[:1], boxes[:1], radii)
    k.apply(good, 50, pairs[:1], boxes[:1], radii)
    old = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        with pytest.raises(
            CoincidentError, match=f"sample 1: particles {i} and {j} touch at one position after 0 FIRE"
        ):
            k.apply(st, 50, pairs, boxes, radii)
    finally:
        numba.set_num_threads(old)
    np.testing.assert_array_equal(st.x[0], good.x[0])  # the other sample ran its 50 iterations
    if variant == "fire":  # the failed trial step is not taken: positions, velocities, forces as before
        for a, b in zip((st.x, st.v, st.f), before):
            np.testing.assert_array_equal(a[1], b)
    one = k.init(x, pairs, boxes, radii)
    one.x[1], one.x_ref[1] = moved[1], moved[1]
    one.f[1, j], one.v[1] = one.f[1, i], 0.0
    with pytest.raises(CoincidentError, match=f"sample 1: particles {i} and {j}"):
        k.apply_one(one, 1, 50, pairs[1], boxes[1], radii)


@pytest.mark.parametrize("engine", ["jax", "numba"])
@pytest.mark.parametrize("mode", ["all-pairs", "cell-list"])
def test_the_minimizer_refuses_coincident_and_non_finite_positions_in_one_line(engine, mode):
    # before: coincident disks gave the jax engine NaN and the numba engine's parallel batch a lost
    # error (zero forces, "converged"); a NaN position gave the jax cell list a converged NaN sample
    radii, x, sides, tilts = _batch([0.9, 0.9], n=300)
    m = Minimizer(radii, 1e-12, 200, NeighborManager(radii, mode=mode), engine=engine)
    dup = np.array(x)
    dup[1, 9] = dup[1, 5]
    with pytest.raises(CoincidentError, match="sample 1: particles 5 and 9"):
        m.minimize(dup, sides, tilts)
    with pytest.raises(CoincidentError, match="sample 0: particles 5 and 9"):
        m.minimize_one(dup[1], float(sides[1]), float(tilts[1]))
    nan = np.array(x)
    nan[1, 4, 0] = np.nan
    with pytest.raises(InputError, match=r"x\[1, 4\] = \[nan, "):
        m.minimize(nan, sides, tilts)
    with pytest.raises(InputError, match=r"sides\[0\] = -1.0: must be a positive finite number"):
        m.minimize(x, -np.asarray(sides) / np.asarray(sides), tilts)
    with pytest.raises(InputError, match=r"positions of shape \(2, 300, 3\)"):
        m.minimize(np.zeros((2, 300, 3)), sides, tilts)
    r = m.minimize(x, sides, tilts)  # and the valid batch still runs
    assert np.isfinite(np.asarray(r.x)).all() and np.isfinite(r.max_force).all()


def test_same_iterations_as_jax_fire_to_roundoff():
    # all-pairs: no rebuilds; 300 iterations of two different samples (one in a tilted cell)
    radii, x, sides, tilts = _batch([0.88, 0.9], tilts=[0.0, 0.2])
    out = {
        e: Minimizer(radii, 1e-12, 300, NeighborManager(radii, mode="all-pairs"), engine=e).minimize(x, sides, tilts)
        for e in ("jax", "numba")
    }
    assert out["jax"].iterations.tolist() == out["numba"].iterations.tolist() == [300, 300]
    moved = np.abs(np.asarray(out["jax"].x) - np.asarray(x)).max()
    assert moved > 0.1  # the packings really relaxed a lot in those 300 iterations
    np.testing.assert_allclose(np.asarray(out["numba"].x), np.asarray(out["jax"].x), rtol=0, atol=1e-12)
    np.testing.assert_allclose(out["numba"].max_force, out["jax"].max_force, rtol=1e-9)


def test_same_minimum_as_jax_fire_with_rebuilds():
    radii, x, sides, tilts = _batch([0.88, 0.9], tilts=[0.0, 0.1])
    out, builds = {}, {}
    nm = NeighborManager(radii, mode="cell-list")
    for e in ("jax", "numba"):
        b0 = nm.stats.builds
        out[e] = Minimizer(radii, 1e-12, 100_000, nm, engine=e).minimize(x, sides, tilts)
        builds[e] = nm.stats.builds - b0
    assert out["numba"].converged.all() and out["jax"].converged.all()
    assert np.all(out["numba"].max_force < 1e-12)
    assert builds["numba"] > 5  # the trial steps left the skin many times: stale steps were handled
    # iteration counts agree closely (round-off grows over ~1000 iterations), the minimum exactly
    np.testing.assert_allclose(out["numba"].iterations, out["jax"].iterations, rtol=0.05)
    e_j, e_n = _energies(out["jax"], radii, sides, tilts), _energies(out["numba"], radii, sides, tilts)
    assert np.all(e_j > 1e-4)
    np.testing.assert_allclose(e_n, e_j, rtol=1e-11)
    np.testing.assert_allclose(np.asarray(out["numba"].x), np.asarray(out["jax"].x), rtol=0, atol=1e-8)


def test_a_stale_trial_step_is_not_taken():
    radii, x, sides, tilts = _batch([0.9, 0.88])
    nm = NeighborManager(radii, mode="cell-list")
    mz = Minimizer(radii, 1e-12, 1000, nm)
    idx = nm.build(x, sides, tilts)
    boxes = box_matrix(sides, tilts)
    st = mz.backend.apply(mz.backend.init(x, idx, boxes), 1000, idx, boxes)
    k = fire_kernel.FireKernel(1e-12, skin=nm.skin)
    args = (np.asarray(idx), np.asarray(boxes), np.asarray(radii))
    ks = k.apply(k.init(np.asarray(x), *args), 1000, *args)
    assert np.asarray(st.stale).all() and ks.stale.all()
    assert ks.it.tolist() == np.asarray(st.it).tolist() and ks.it.max() < 1000
    np.testing.assert_allclose(ks.x, np.asarray(st.x), rtol=0, atol=1e-13)
    np.testing.assert_allclose(ks.v, np.asarray(st.v), rtol=0, atol=1e-13)
    # the positions kept are inside the skin; no further call moves a stale sample
    assert np.max(np.sum((ks.x - ks.x_ref) ** 2, -1)) <= (0.5 * nm.skin) ** 2
    before = ks.x.copy()
    ks = k.apply(ks, 1000, *args)
    assert np.array_equal(ks.x, before)


def test_calls_of_odd_and_even_lengths_give_the_bits_of_one_call():
    # the kernel's positions and forces trade places with scratch arrays at each iteration: after an
    # odd number of them the result is copied back; a missed or doubled copy changes these bits
    radii, x, sides, tilts = _batch([0.9, 0.88], tilts=[0.0, 0.1])
    nm = NeighborManager(radii, mode="cell-list")
    x = Minimizer(radii, 1e-3, 100_000, nm, engine="numba").minimize(x, sides, tilts).x  # moves stay in the skin
    idx = nm.build(x, sides, tilts)
    args = (np.asarray(idx), np.asarray(box_matrix(sides, tilts)), np.asarray(radii))
    k = fire_kernel.FireKernel(1e-14, skin=nm.skin)
    one = k.apply(k.init(np.asarray(x), *args), 40, *args)
    assert one.it.tolist() == [40, 40] and not one.stale.any()
    st = k.init(np.asarray(x), *args)
    for cap in (1, 2, 5, 6, 13, 40):  # 1, 1, 3, 1, 7 and 27 iterations a call
        st = k.apply(st, cap, *args)
        assert st.it.tolist() == [cap, cap]
    assert np.abs(st.x - np.asarray(x)).max() > 1e-4  # the samples moved
    for a in ("x", "v", "f", "dt", "alpha", "n_pos"):
        assert np.array_equal(getattr(st, a), getattr(one, a)), a


def test_iteration_cap_per_sample_and_batch_independence():
    radii, x, sides, tilts = _batch([0.5, 0.9])
    r = Minimizer(radii, 1e-12, 300, engine="numba").minimize(x, sides, tilts)
    assert r.converged.tolist() == [True, False]
    assert r.iterations[1] == 300 and r.iterations[0] < 300
    # each sample runs on its own: alone it gives the same bits
    alone = Minimizer(radii, 1e-12, 300, engine="numba").minimize(x[1:], sides[1:], tilts[1:])
    assert alone.iterations[0] == 300
    assert np.array_equal(np.asarray(alone.x[0]), np.asarray(r.x[1]))


def test_fire2_reaches_the_same_minimum_after_a_small_strain_step():
    radii, x, sides, tilts = _batch([0.9])
    nm = NeighborManager(radii, mode="cell-list")  # one manager for all three (compiled once)
    relaxed = Minimizer(radii, 1e-12, 100_000, nm, engine="numba").minimize(x, sides, tilts)
    s = jnp.einsum("ij,bnj->bni", jnp.linalg.inv(box_matrix(sides[0], 0.0)), relaxed.x)
    tilts = tilts + 1e-4
    xs = jnp.einsum("bij,bnj->bni", box_matrix(sides, tilts), s)
    out = {
        v: Minimizer(
            radii, 1e-12, 100_000, NeighborManager(radii, mode="cell-list"), engine="numba", variant=v
        ).minimize(xs, sides, tilts)
        for v in ("fire", "fire2")
    }
    assert all(o.converged.all() for o in out.values())
    e = {v: _energies(o, radii, sides, tilts) for v, o in out.items()}
    e0 = _energies(relaxed, radii, sides, tilts * 0)
    assert abs(e["fire"][0] - e0[0]) > 1e-8  # the step did change the minimum
    np.testing.assert_allclose(e["fire2"], e["fire"], rtol=1e-11)


def test_engine_and_variant_are_checked():
    radii = jamjax.bidisperse_radii(8)
    with pytest.raises(jamjax.InputError, match="engine"):
        Minimizer(radii, engine="cuda")
    with pytest.raises(jamjax.InputError, match="numba"):
        Minimizer(radii, variant="fire2")


def test_a_larger_dt_max_reaches_the_same_minimum_in_fewer_iterations():
    # the AQS scenes' mechanics.fire_dt_max = 0.6 against LAMMPS's 0.4, after an elastic strain step
    radii, x, sides, tilts = _batch([0.9], n=128)
    nm = NeighborManager(radii, mode="cell-list")
    relaxed = Minimizer(radii, 1e-12, 100_000, nm, engine="numba").minimize(x, sides, tilts)
    s = jnp.einsum("ij,bnj->bni", jnp.linalg.inv(box_matrix(sides[0], 0.0)), relaxed.x)
    tilts = tilts + 1e-4
    xs = jnp.einsum("bij,bnj->bni", box_matrix(sides, tilts), s)
    out = {
        (e, dt): Minimizer(radii, 1e-12, 100_000, nm, engine=e, dt_max=dt).minimize(xs, sides, tilts)
        for e in ("jax", "numba")
        for dt in (0.4, 0.6)
    }
    assert all(o.converged.all() for o in out.values())
    e = {k: _energies(o, radii, sides, tilts) for k, o in out.items()}
    assert abs(e["numba", 0.4][0] - _energies(relaxed, radii, sides, tilts * 0)[0]) > 1e-8
    for k in out:
        np.testing.assert_allclose(e[k], e["numba", 0.4], rtol=1e-11)
    # the two engines take the same iterations at 0.6, and 0.6 takes fewer than 0.4
    assert out["jax", 0.6].iterations.tolist() == out["numba", 0.6].iterations.tolist()
    assert out["numba", 0.6].iterations[0] < out["numba", 0.4].iterations[0]


@pytest.mark.parametrize("dt_max", [0.0, -0.4, float("nan")])
def test_dt_max_is_checked(dt_max):
    with pytest.raises(jamjax.InputError, match="dt_max"):
        Minimizer(jamjax.bidisperse_radii(8), dt_max=dt_max)


def test_a_batch_on_threads_rebuilds_per_sample_and_gives_each_sample_its_own_bits():
    import numba

    radii, x, sides, tilts = _batch([0.88, 0.9, 0.86], n=128, tilts=[0.0, 0.1, 0.3])
    nm = NeighborManager(radii, mode="cell-list")
    mz = Minimizer(radii, 1e-12, 100_000, nm, engine="numba")
    b0 = nm.stats.builds
    threaded = mz.minimize(x, sides, tilts)  # one host loop per sample (2 threads here)
    assert nm.stats.builds - b0 > 3 * 5  # every sample left its skin several times
    alone = [mz.minimize(x[b : b + 1], sides[b : b + 1], tilts[b : b + 1]) for b in range(3)]
    old = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        together = mz.minimize(x, sides, tilts)  # one thread: the whole batch per kernel call
    finally:
        numba.set_num_threads(old)
    assert threaded.converged.all()
    for b in range(3):
        assert np.array_equal(np.asarray(threaded.x[b]), np.asarray(alone[b].x[0]))
        assert np.array_equal(np.asarray(together.x[b]), np.asarray(alone[b].x[0]))
        assert threaded.iterations[b] == alone[b].iterations[0] == together.iterations[b]
    # the returned list is valid at the result: the forces on it are the converged ones
    f = fire_kernel.forces(
        np.asarray(threaded.x), np.asarray(threaded.idx), np.asarray(box_matrix(sides, tilts)), np.asarray(radii)
    )
    assert np.sqrt(np.max(np.sum(f * f, -1))) < 1e-12
