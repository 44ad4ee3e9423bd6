"""FIRE minimisation: convergence in float64, per-sample status, tolerance refusal."""

import jax.numpy as jnp
import numpy as np
import pytest

import jamjax
from jamjax import soft_disks
from jamjax.cell import box_matrix
from jamjax.minimize import Minimizer


def _batch(phis, n=64, seed=0):
    ps = [jamjax.random_packing(n, phi, seed=seed + b) for b, phi in enumerate(phis)]
    x = jnp.stack([jnp.asarray(p.cartesian()) for p in ps])
    return ps, x, jnp.array([p.side for p in ps])


def test_fire_reaches_1e_12_in_float64():
    ps, x, sides = _batch([0.88, 0.88])
    r = Minimizer(ps[0].radii, f_tol=1e-12).minimize(x, sides, jnp.zeros(2))
    assert r.converged.all()
    assert np.all(r.max_force < 1e-12)
    # the reported max force is the true one at the returned positions
    for b in range(2):
        f = soft_disks.forces(r.x[b], jnp.asarray(ps[0].radii), box_matrix(float(sides[b]), 0.0), None)
        fmax = float(jnp.sqrt(jnp.max(jnp.sum(f * f, -1))))
        assert fmax < 1e-12
        # same quantity summed in another order: agrees to float64 roundoff of O(1e-2) pair forces
        np.testing.assert_allclose(fmax, r.max_force[b], rtol=0, atol=1e-15)
        assert float(soft_disks.energy(r.x[b], jnp.asarray(ps[0].radii), box_matrix(float(sides[b]), 0.0), None)) > 0


def test_one_sample_failing_does_not_stop_the_others():
    # sample 0 dilute (relaxes fast), sample 1 dense: with a small cap only sample 1 fails
    ps, x, sides = _batch([0.5, 0.9])
    r = Minimizer(ps[0].radii, f_tol=1e-12, max_iterations=300).minimize(x, sides, jnp.zeros(2))
    assert r.converged.tolist() == [True, False]
    assert r.iterations[1] == 300 and r.iterations[0] < 300
    alone = Minimizer(ps[0].radii, f_tol=1e-12, max_iterations=300).minimize(x[:1], sides[:1], jnp.zeros(1))
    # batch size changes XLA's vectorisation, so agreement is to roundoff, not bitwise
    assert alone.iterations[0] == r.iterations[0]
    np.testing.assert_allclose(np.asarray(alone.x[0]), np.asarray(r.x[0]), rtol=0, atol=1e-12)


@pytest.mark.parametrize("bad", [1e-17, 0.0, -1.0, float("nan")])
def test_unreachable_force_tolerance_is_refused(bad):
    with pytest.raises(jamjax.InputError, match="f_tol"):
        Minimizer(jamjax.bidisperse_radii(8), f_tol=bad)
