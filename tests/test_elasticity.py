"""Elastic moduli by AD: finite strain differences, dense pseudo-inverse, an analytic lattice."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jamjax
from jamjax import elasticity, soft_disks
from jamjax.cell import box_matrix
from jamjax.minimize import Minimizer

N = 48


@pytest.fixture(scope="module")
def packings():
    """Four minimised packings of the same disks (f_tol 1e-13): jammed, jammed, unjammed, and
    jammed close to phi_J with two rattlers. Every test calls ``moduli`` on all four (one compile)."""
    ps = [jamjax.random_packing(N, phi, seed=seed) for phi, seed in [(0.87, 11), (0.92, 12), (0.6, 13), (0.85, 12)]]
    x = jnp.stack([jnp.asarray(p.cartesian()) for p in ps])
    sides = np.array([p.side for p in ps])
    m = Minimizer(ps[0].radii, f_tol=1e-13)
    r = m.minimize(x, sides, np.zeros(4))
    assert r.converged.all()
    x = np.asarray(r.x)
    return x, ps[0].radii, sides, m, elasticity.moduli(x, ps[0].radii, sides, np.zeros(4))


def _stress(m, x, sides, tilts):
    """(P, tau) (B,) after re-minimising x in the given cells."""
    r = m.minimize(jnp.asarray(x), sides, tilts)
    assert r.converged.all()
    radii = jnp.asarray(m.radii)
    st = [soft_disks.stress_terms(r.x[b], radii, box_matrix(sides[b], tilts[b]), None) for b in range(len(sides))]
    return np.array([float(s[0]) for s in st]), np.array([float(s[1]) for s in st])


def test_moduli_match_finite_strain_differences(packings):
    """+-h simple shear and +-h dilation, each re-minimised with FIRE to f_tol = 1e-13."""
    x, radii, sides, m, out = packings
    jam = [0, 1, 3]
    x, sides = x[jam], sides[jam]
    out = {k: v[jam] for k, v in out.items()}
    assert out["converged"].all()
    h, z = 1e-5, np.zeros(3)
    shear = np.zeros_like(x)
    shear[..., 0] = x[..., 1]
    _, tau = _stress(
        m, np.concatenate([x + h * shear, x - h * shear]), np.tile(sides, 2), np.concatenate([z + h, z - h])
    )
    p, _ = _stress(
        m, np.concatenate([x * (1 + h), x * (1 - h)]), np.concatenate([sides * (1 + h), sides * (1 - h)]), np.zeros(6)
    )
    g_fd = (tau[:3] - tau[3:]) / (2 * h)
    k_fd = -(p[:3] - p[3:]) / ((1 + h) ** 2 - (1 - h) ** 2)  # -V dP/dV
    assert np.all(out["shear_modulus"] > 1e-3) and np.all(out["bulk_modulus"] > 0.05)
    # the non-affine correction matters: the Born (affine) values are far off
    assert np.all(np.abs(out["born_shear"] / g_fd - 1) > 0.5)
    np.testing.assert_allclose(out["shear_modulus"], g_fd, rtol=1e-6)
    np.testing.assert_allclose(out["bulk_modulus"], k_fd, rtol=1e-6)


def test_stress_and_pressure_agree_with_the_virial(packings):
    x, radii, sides, _, out = packings
    for b in range(4):
        p, tau, _ = soft_disks.stress_terms(jnp.asarray(x[b]), jnp.asarray(radii), box_matrix(sides[b], 0.0), None)
        np.testing.assert_allclose([out["pressure"][b], out["shear_stress"][b]], [p, tau], rtol=1e-10, atol=1e-17)


def test_unjammed_is_exactly_zero_and_jammed_positive(packings):
    x, radii, sides, _, out = packings
    e = [
        float(soft_disks.energy(jnp.asarray(x[b]), jnp.asarray(radii), box_matrix(sides[b], 0.0), None)) / N
        for b in range(4)
    ]
    assert e[2] <= 1e-16 < min(e[0], e[1], e[3])
    assert out["shear_modulus"][2] == 0.0 and out["bulk_modulus"][2] == 0.0
    assert np.all(out["shear_modulus"][[0, 1, 3]] > 0) and np.all(out["bulk_modulus"][[0, 1, 3]] > 0)
    # the caller's jammed flag wins: a jammed sample declared unjammed gets 0 exactly
    forced = elasticity.moduli(x, radii, sides, np.zeros(4), jammed=[False, True, False, True])
    assert forced["shear_modulus"][0] == 0.0 and forced["bulk_modulus"][0] == 0.0
    np.testing.assert_allclose(forced["shear_modulus"][1], out["shear_modulus"][1], rtol=1e-12)


def test_cg_agrees_with_a_dense_pseudo_inverse(packings):
    """Brute force: dense Hessian (AD of the analytic forces), Xi and U_ee by finite
    differences of the analytic forces and virial (no minimisation), pinv over non-rattlers."""
    x, radii, sides, _, out = packings
    b = 3
    out = {k: v[b] for k, v in out.items()}
    xb, rj = jnp.asarray(x[b]), jnp.asarray(radii)
    box = box_matrix(sides[b], 0.0)
    c = soft_disks.contacts(xb, rj, box, None, 1e-11)
    active, _ = soft_disks.remove_rattlers(c, None, N)
    active = np.asarray(active)
    assert out["n_rattlers"] == (~active).sum() > 0  # the projection is exercised
    keep = np.asarray(c) & active[:, None] & active[None, :]
    i, j = np.nonzero(np.triu(keep, 1))
    cp = jnp.asarray(np.stack([i, j]))
    hess = -jax.jacfwd(lambda y: soft_disks.forces(y, rj, box, cp))(xb).reshape(2 * N, 2 * N)
    dof = np.repeat(active, 2)
    h_nr = np.asarray(hess)[np.ix_(dof, dof)]
    vol = sides[b] ** 2
    d = 1e-5

    def strained(e, mode):
        f = np.eye(2) + e * (np.array([[0.0, 1.0], [0.0, 0.0]]) if mode == 0 else np.eye(2))
        return jnp.asarray(x[b] @ f.T), jnp.asarray(f @ np.asarray(box))

    mod = []
    for mode in (0, 1):
        (xp, bp), (xm, bm) = strained(d, mode), strained(-d, mode)
        xi = -(soft_disks.forces(xp, rj, bp, cp) - soft_disks.forces(xm, rj, bm, cp)) / (2 * d)
        w_p = np.asarray(soft_disks.stress_terms(xp, rj, bp, cp)[2])
        w_m = np.asarray(soft_disks.stress_terms(xm, rj, bm, cp)[2])
        w0 = np.asarray(soft_disks.stress_terms(xb, rj, box, cp)[2])
        # dU/de = -W_xy (shear) or -tr W / (1 + e) (dilation), W(e) the virial sum r (x) f
        du = (lambda w, e: -w[0, 1]) if mode == 0 else (lambda w, e: -np.trace(w) / (1 + e))
        u_ee = (du(w_p, d) - du(w_m, -d)) / (2 * d)
        xi_nr = np.asarray(xi).reshape(-1)[dof]
        relaxed = u_ee - xi_nr @ np.linalg.pinv(h_nr, rcond=1e-10, hermitian=True) @ xi_nr
        mod.append(relaxed / vol if mode == 0 else (relaxed - du(w0, 0.0)) / (4 * vol))
    np.testing.assert_allclose([out["shear_modulus"], out["bulk_modulus"]], mod, rtol=1e-6)


def test_square_lattice_with_second_neighbours_matches_the_analytic_moduli():
    """Equal disks (R = 1/2) on a square lattice of spacing a, overlapping first and second
    neighbours: every site is a centre of inversion, so Xi = 0 and the moduli are the affine sums
    over the four bonds per site, phi'' (dx dy / r)^2 + phi' (dy^2 / r - dx^2 dy^2 / r^3)
    (shear) and phi'' r^2, phi' r (dilation), for phi(r) = (1/2)(1 - r)^2."""
    a, n_side = 0.68, 6
    i, j = np.meshgrid(np.arange(n_side), np.arange(n_side), indexing="ij")
    x = a * np.stack([i.ravel(), j.ravel()], -1) + 0.1
    n = len(x)
    radii = np.full(n, 0.5)
    side = n_side * a
    out = elasticity.moduli(x, radii, side, 0.0)
    dphi = lambda r: -(1.0 - r)
    d2phi = lambda r: 1.0
    g_site, uee_site, ue_site = 0.0, 0.0, 0.0
    for dx, dy in [(a, 0.0), (0.0, a), (a, a), (-a, a)]:
        r = np.hypot(dx, dy)
        g_site += d2phi(r) * (dx * dy / r) ** 2 + dphi(r) * (dy**2 / r - dx**2 * dy**2 / r**3)
        uee_site += d2phi(r) * r**2
        ue_site += dphi(r) * r
    vol = side**2
    assert out["n_rattlers"] == 0 and out["converged"]
    np.testing.assert_allclose(out["shear_modulus"], n * g_site / vol, rtol=1e-10)
    np.testing.assert_allclose(out["bulk_modulus"], n * (uee_site - ue_site) / (4 * vol), rtol=1e-10)
    np.testing.assert_allclose(out["pressure"], -n * ue_site / (2 * vol), rtol=1e-10)


def test_wrong_shapes_are_refused_with_the_shapes():
    with pytest.raises(jamjax.InputError, match=r"radii has shape \(3,\); expected \(4,\)"):
        elasticity.moduli(np.zeros((1, 4, 2)), np.ones(3), [5.0], [0.0])
    with pytest.raises(jamjax.InputError, match=r"x has shape \(4, 3\)"):
        elasticity.moduli(np.zeros((4, 3)), np.ones(4), 5.0, 0.0)
