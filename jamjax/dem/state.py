"""The state of a DEM sample, its status bits and its diagnostics.

A state holds fractional positions in a sheared :class:`jamjax.cell.Cell`: a finite-rate shear
is a change of the cell (:func:`jamjax.cell.shear_cell`), never of the particles' fractional
coordinates. A batch is the same pytree with a leading (B,) on every leaf.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jamjax.cell import Cell, to_cartesian
from jamjax.dem import contacts as dc


class Status(enum.IntFlag):
    """Per-sample status bits (``DEMState.status``).

    OVERFLOW is transient: the host loop grows the capacities and redoes the chunk.
    LOST_CONTACT: a touching pair's history found no slot (only with an overflow; handled the
    same way). NONFINITE: positions, velocities or forces stopped being finite; sticky, the
    sample is reported as failed.
    """

    OK = 0
    OVERFLOW = 1
    LOST_CONTACT = 2
    NONFINITE = 4


_TEXT = {Status.OVERFLOW: "overflow", Status.LOST_CONTACT: "lost-contact", Status.NONFINITE: "nonfinite"}


def status_text(code: int) -> str:
    """``"ok"`` or the names of the set bits joined by ``+`` (e.g. ``"overflow+nonfinite"``)."""
    code = int(code)
    if code == 0:
        return "ok"
    return "+".join(name for bit, name in _TEXT.items() if code & bit)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DEMState:
    """One DEM sample (a batch has a leading (B,) on every field).

    Attributes:
      position: (N, 2) fractional coordinates in [0, 1)^2; Cartesian x = B(tilt) s.
      velocity: (N, 2) translational velocities (Cartesian).
      omega: (N,) angular velocities about z; None for frictionless models.
      force: (N, 2) total force of the last evaluation (contacts + viscous drag).
      torque: (N,) torque of the last evaluation; None for frictionless models.
      cell: the sheared cell (side L, tilt g in [-1/2, 1/2], accumulated strain), fields ().
      contacts: the candidate list and history (:class:`jamjax.dem.contacts.ContactList`).
      step: () int64 number of time steps taken.
      status: () int32 :class:`Status` bits.
    """

    position: jax.Array
    velocity: jax.Array
    omega: jax.Array | None
    force: jax.Array
    torque: jax.Array | None
    cell: Cell
    contacts: dc.ContactList
    step: jax.Array
    status: jax.Array

    @property
    def side(self) -> jax.Array:
        return self.cell.side

    @property
    def tilt(self) -> jax.Array:
        return self.cell.tilt

    @property
    def strain(self) -> jax.Array:
        return self.cell.strain

    def cartesian(self) -> jax.Array:
        """x = B s, (N, 2) (or (B, N, 2))."""
        return to_cartesian(self.position, self.cell.side[..., None], self.cell.tilt[..., None])


def stack(states: list[DEMState]) -> DEMState:
    """Stack single-sample states (equal N) into a batch (capacities padded to the largest)."""
    k = max(s.contacts.capacity for s in states)
    states = [dataclasses.replace(s, contacts=dc.resize(s.contacts, k)) for s in states]
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *states)


def unstack(states: DEMState) -> list[DEMState]:
    b = states.step.shape[0]
    return [jax.tree_util.tree_map(lambda a: a[i], states) for i in range(b)]


class Diagnostics(NamedTuple):
    """Per-sample diagnostics, each of shape () (or (B,)).

    kinetic_energy: sum m v^2 / 2. rotational_energy: sum I w^2 / 2. n_contacts: touching pairs.
    z: 2 n_contacts / N. max_force: max_i |F_i| (total force). elastic_energy: sum over pairs of
    kn delta^2 / 2 + kt |xi|^2 / 2.
    """

    kinetic_energy: jax.Array
    rotational_energy: jax.Array
    n_contacts: jax.Array
    z: jax.Array
    max_force: jax.Array
    elastic_energy: jax.Array
