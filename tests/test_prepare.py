"""Jamming search and annealing."""

import jax.numpy as jnp
import numpy as np

import jamjax
from jamjax.minimize import Minimizer
from jamjax.packing import box_side
from protocols.prepare import anneal_at, jamming_search, relax


def test_jamming_search_brackets_the_jamming_density():
    radii = jamjax.bidisperse_radii(32)
    s0 = jnp.stack([jamjax.random_packing(32, 0.8, seed=40 + b).positions for b in range(2)])
    m = Minimizer(radii, 1e-12)
    r = jamming_search(m, s0, radii, 0.80, dphi=1e-2, dphi_min=1e-5)
    assert r.converged.all()
    assert np.all((r.phi_j > 0.78) & (r.phi_j < 0.90))
    # the returned state is jammed at phi_j and the same state is unjammed 2e-5 below it
    for phi_shift, jammed in ((0.0, True), (-2e-5, False)):
        sides = np.array([box_side(radii, p + phi_shift) for p in r.phi_j])
        _, e, _ = relax(m, jnp.asarray(r.s), sides, np.zeros(2))
        assert np.all((e > 1e-16) == jammed), (phi_shift, e)


def test_annealing_raises_phi_j_above_the_quench_value():
    """Statistical test, fixed seeds: 8 paired samples of N = 64.

    Brownian annealing at phi = 0.90, T = 1e-3, 4e4 steps of dt = 0.1. Margins: the mean phi_j
    rises by more than 0.002 (measured: +0.0070, from 0.8360 to 0.8431), at least 6 of the 8
    samples rise (7 measured), and Welch's t of the two means exceeds 1.9 (one-sided p < 0.05 for
    about 10 degrees of freedom; measured 2.28).
    """
    n, B = 64, 8
    radii = jamjax.bidisperse_radii(n)
    s0 = jnp.stack([jamjax.random_packing(n, 0.8, seed=100 + b).positions for b in range(B)])
    m = Minimizer(radii, 1e-12, 100_000)
    quench = jamming_search(m, s0, radii, 0.80)
    s_ann = anneal_at(s0, radii, 0.90, 1e-3, 40_000, seed=0, dt=0.1)
    annealed = jamming_search(m, s_ann, radii, 0.80)
    assert quench.converged.all() and annealed.converged.all()
    gain = annealed.phi_j - quench.phi_j
    assert gain.mean() > 0.002, (quench.phi_j, annealed.phi_j)
    assert np.sum(gain > 0) >= 6, gain
    welch_t = gain.mean() / np.sqrt(quench.phi_j.var(ddof=1) / B + annealed.phi_j.var(ddof=1) / B)
    assert welch_t > 1.9, welch_t
