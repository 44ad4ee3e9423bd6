"""Each bundled scene's default of each key the harness measures (:data:`MEASURED_KEYS`), with the
table row that justifies it: :data:`RECOMMENDED`, read from ``recommended.json`` (data, next to
this module). ``benchmarks/bench_tradeoff.py`` renders it into docs/speed-accuracy.md;
tests/test_tradeoff.py fails when a scene drifts from it."""

from __future__ import annotations

import dataclasses
import json
import pathlib


# -- the bundled scenes' defaults and the rows that back them --------------------------------------
@dataclasses.dataclass(frozen=True)
class Default:
    """One default of a bundled scene and the table row that justifies it.

    ``key`` is ``section.key`` as :func:`protocols.framework.scene.load` resolves it; ``value`` the scene's
    value (tests/test_tradeoff.py fails when the scene drifts from it); ``knob``/``row`` the table
    and its row (None where no knob measures the key); ``basis``: ``tables`` (the tables recommend
    this value), ``paper`` (the paper's value; the row says what it costs), ``model`` (set by the
    physics, not a trade-off), ``output`` (output cadence only: no effect on the measured series),
    ``not measured``.
    """

    scene: str
    key: str
    value: object
    knob: str | None
    row: str | None
    basis: str
    why: str


BASES = ("tables", "paper", "model", "output", "not measured")

# the scene keys the harness measures, per protocol kind (each bundled scene has a Default for each)
MEASURED_KEYS = {
    "aqs": [
        "mechanics.f_tol",
        "mechanics.contact_tol",
        "mechanics.minimizer",
        "mechanics.neighbor",
        "protocol.dg",
        "system.samples",
        "outputs.rigidity",
        "outputs.save_every",
        "mechanics.engine",
        "mechanics.fire_dt_max",
    ],
    "finite-rate": [
        "mechanics.dt",
        "protocol.dg",
        "outputs.save_every",
        "system.samples",
        "mechanics.frictional",
        "mechanics.engine",
    ],
    "quasi-static": [
        "mechanics.dt",
        "protocol.dg",
        "protocol.ke_tol",
        "protocol.max_relax_steps",
        "protocol.check_every",
        "outputs.save_every",
        "system.samples",
        "mechanics.frictional",
        "mechanics.engine",
    ],
    "dem-run": ["mechanics.dt", "outputs.save_every", "system.samples", "mechanics.frictional", "mechanics.engine"],
}


DATA = pathlib.Path(__file__).with_name("recommended.json")


def load(path: pathlib.Path = DATA) -> list[Default]:
    """The :class:`Default` rows of a JSON list of objects (the fields of :class:`Default`)."""
    return [Default(**row) for row in json.loads(path.read_text())]


RECOMMENDED: list[Default] = load()
