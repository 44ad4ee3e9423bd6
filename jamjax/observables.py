"""Per-configuration observables of frictionless packings (jitted, vmapped over samples)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jamjax import soft_disks


def frictionless_observables(x, radii, box, pairs, contact_tol: float = 1e-11):
    """Observables of one relaxed configuration.

    Returns a dict of scalars: energy_per_particle, pressure, shear_stress (see
    :func:`soft_disks.stress_terms`), max_force, n_contacts (pairs overlapping by more than
    ``contact_tol``), z = 2 N_c / N, z_nr = 2 N_c,NR / N_NR over non-rattlers (0 when all are
    rattlers), n_rattlers (fewer than 3 contacts, removed recursively).
    """
    n = x.shape[0]
    e = soft_disks.energy(x, radii, box, pairs)
    p, tau, _ = soft_disks.stress_terms(x, radii, box, pairs)
    f = soft_disks.forces(x, radii, box, pairs)
    c = soft_disks.contacts(x, radii, box, pairs, contact_tol)
    n_c = soft_disks.count_contacts(c, pairs)
    nr, counts = soft_disks.remove_rattlers(c, pairs, n, 3)
    n_nr = jnp.sum(nr)
    z_nr = jnp.where(n_nr > 0, jnp.sum(counts) / jnp.maximum(n_nr, 1), 0.0)
    return dict(
        energy_per_particle=e / n,
        pressure=p,
        shear_stress=tau,
        max_force=jnp.sqrt(jnp.max(jnp.sum(f * f, -1))),
        n_contacts=n_c,
        z=2.0 * n_c / n,
        z_nr=z_nr,
        n_rattlers=n - n_nr,
    )


batched_observables = jax.jit(jax.vmap(frictionless_observables, in_axes=(0, None, 0, 0, None)))
