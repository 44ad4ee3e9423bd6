"""Preparing frictionless packings: O'Hern jamming search, thermal annealing, decompression.

All functions act on batches: B samples of the same N disks, each with its own box side.
Positions are fractional (B, N, 2); changing the box side at fixed fractional coordinates is an
affine compression (phi ~ 1 / L^2).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jamjax import brownian
from jamjax.cell import box_matrix, to_cartesian, to_fractional
from jamjax.minimize import Minimizer
from jamjax.observables import batched_observables
from jamjax.packing import box_side


def relax(minimizer: Minimizer, s, sides, tilts):
    """Minimise fractional configurations; returns (s, energy_per_particle (B,), MinimizeResult)."""
    sides = jnp.asarray(sides, jnp.float64)
    tilts = jnp.asarray(tilts, jnp.float64)
    x = to_cartesian(s, sides[:, None], tilts[:, None])
    res = minimizer.minimize(x, sides, tilts)
    obs = batched_observables(res.x, minimizer.radii, box_matrix(sides, tilts), res.idx, 1e-11)
    s = to_fractional(res.x, sides[:, None], tilts[:, None])
    return s, np.asarray(obs["energy_per_particle"]), res


@dataclasses.dataclass(frozen=True)
class JammingResult:
    """phi_j (B,): jamming density of each sample (the jammed side of the last crossing);
    s (B, N, 2): the jammed configuration at phi_j; converged (B,): every minimisation converged;
    n_minimisations: per sample."""

    phi_j: np.ndarray
    s: np.ndarray
    converged: np.ndarray
    n_minimisations: np.ndarray


def jamming_search(
    minimizer: Minimizer,
    s,
    radii,
    phi_start: float,
    dphi: float = 1e-2,
    dphi_min: float = 1e-6,
    e_tol: float = 1e-16,
    max_rounds: int = 500,
) -> JammingResult:
    """O'Hern et al. (2003) search for the jamming density of each sample.

    From ``phi_start``: minimise; compress by dphi while unjammed (E/N <= e_tol), decompress while
    jammed; every crossing reverses the direction and halves dphi, until dphi < dphi_min.
    """
    s = jnp.asarray(s, jnp.float64)
    B = s.shape[0]
    radii = np.asarray(radii)
    phi = np.full(B, float(phi_start))
    step = np.full(B, float(dphi))
    prev_jammed = np.zeros(B, bool)
    first = True
    done = np.zeros(B, bool)
    conv_all = np.ones(B, bool)
    n_min = np.zeros(B, int)
    best_phi = np.full(B, np.nan)
    best_s = np.asarray(s).copy()
    tilts = np.zeros(B)
    for _ in range(max_rounds):
        sides = np.array([box_side(radii, p) for p in phi])
        s_new, e, res = relax(minimizer, s, sides, tilts)
        n_min += ~done
        conv_all &= res.converged | done
        jammed = e > e_tol
        s_np = np.asarray(s_new)
        for b in range(B):
            if done[b]:
                continue
            if jammed[b]:
                best_phi[b], best_s[b] = phi[b], s_np[b]
            if not first and jammed[b] != prev_jammed[b]:
                step[b] *= 0.5
                if step[b] < dphi_min:
                    done[b] = True
                    continue
            prev_jammed[b] = jammed[b]
            phi[b] += -step[b] if jammed[b] else step[b]
        first = False
        # samples that are done keep their last state (they are still minimised, cheaply)
        s = jnp.where(jnp.asarray(done)[:, None, None], s, s_new)
        if done.all():
            break
    return JammingResult(best_phi, best_s, conv_all, n_min)


def anneal_at(s, radii, phi: float, temperature: float, n_steps: int, seed: int, dt: float = 0.05, neighbors=None):
    """Brownian annealing of fractional configurations at packing fraction ``phi``."""
    s = jnp.asarray(s, jnp.float64)
    B = s.shape[0]
    side = box_side(radii, phi)
    sides = jnp.full(B, side)
    tilts = jnp.zeros(B)
    x = to_cartesian(s, side, 0.0)
    keys = jax.random.split(jax.random.PRNGKey(seed), B)
    x = brownian.anneal(x, sides, tilts, radii, keys, temperature, n_steps, dt, neighbors)
    return to_fractional(x, side, 0.0)


def fire_prepared(cfg) -> tuple[np.ndarray, float, np.ndarray, list[float]]:
    """The frictional protocols' start (``prepare.minimize``): random packings at ``system.phi``
    (seed + sample, Morton-ordered), each FIRE-minimised with the frictionless energy to
    ``prepare.f_tol`` on its own, with a fresh minimiser: sample b of a batch is then the one-sample
    run of seed + b to the bit, whatever the batch (a batched minimisation differs in the last
    digits), which an ensemble's one-sample tasks rely on. Returns (radii (N,), side, fractional
    positions (B, N, 2), energy per particle of each sample); a sample that does not converge
    within ``prepare.max_iterations`` is refused."""
    from jamjax.errors import InputError
    from jamjax.neighbors import NeighborManager
    from jamjax.packing import ordered, random_packing

    pr, sy = cfg["prepare"], cfg["system"]
    packs = [ordered(random_packing(sy["n"], sy["phi"], seed=sy["seed"] + b)) for b in range(sy["samples"])]
    radii, side = packs[0].radii, packs[0].side
    out = [
        relax(
            Minimizer(radii, pr["f_tol"], pr["max_iterations"], NeighborManager(radii)),
            jnp.asarray(p.positions)[None],
            np.full(1, side),
            np.zeros(1),
        )
        for p in packs
    ]
    bad = [b for b, (_, _, res) in enumerate(out) if not np.all(res.converged)]
    if bad:
        raise InputError(
            f"the FIRE preparation did not converge for samples {bad} "
            f"within prepare.max_iterations = {pr['max_iterations']}; raise it"
        )
    return radii, side, np.concatenate([np.asarray(x) for x, _, _ in out]), [float(e[0]) for _, e, _ in out]
