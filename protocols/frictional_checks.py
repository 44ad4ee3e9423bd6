"""The rules across keys of a ``finite-rate`` or ``quasi-static`` scene, checked before anything runs.

The schema (:mod:`protocols.frictional_schema`) checks each key alone; :func:`check_scene` the
rules that need several (a ``gamma_max`` above the start's strain by at least one ``dg``, the DEM
time step, at least one DEM step per cycle at every rate, ``check_every <= max_relax_steps``,
``delta_m < mu``, ``l < 2 k``); :func:`check_rates` a rate list as a
whole (every rate, duplicates, folder names that would collide, ``analysis.w_fit_rates`` among
the rates). Nothing is prepared: the time step comes from the radii (a LAMMPS data file is read
for them, a random start has the bidisperse radii) as :func:`jamjax.dem.simulator` chooses it.
Every refusal is one :class:`~jamjax.errors.InputError` naming the key (docs/bad-input.md).
"""

from __future__ import annotations

import math

import numpy as np

from jamjax.errors import InputError
from protocols.framework.series import RATE_RTOL, rate_dir


def _start(scene) -> tuple[np.ndarray, float]:
    """(radii, start strain) of the scene's first state, without preparing it."""
    cfg = scene.config
    f = scene.data_file()
    if f is not None:
        from jamjax import lammps_io

        pk = lammps_io.read_data(f).packing
        return np.asarray(pk.radii, np.float64), float(pk.strain)
    from jamjax.packing import bidisperse_radii

    return bidisperse_radii(min(cfg["system"]["n"], 64)), 0.0


def time_step(scene, radii=None) -> float:
    """The DEM time step the run will use (``mechanics.dt`` checked, or the default)."""
    from jamjax.dem.params import choose_dt
    from protocols import dem_run

    radii = _start(scene)[0] if radii is None else radii
    return choose_dt(radii, dem_run.dem_params(scene.config).checked())


def _steps_per_cycle(scene, rate: float, dt: float) -> int:
    dg = scene.config["protocol"]["dg"]
    n = dg / (rate * dt)
    if round(n) < 1:
        raise InputError(
            f"{scene.name('protocol', 'shear_rate')} = {rate:g}: dg / (gdot dt) = {n:.3g} DEM steps per cycle "
            f"(dt = {dt:.4g}); need >= 1: lower the rate below {dg / dt:.3g} or raise protocol.dg"
        )
    return int(round(n))


def check_scene(scene, rates=None) -> None:
    """Refuse a frictional scene whose keys are inconsistent; ``rates``: the rates to check (default:
    the scene's ``protocol.shear_rate``, a number or a list)."""
    cfg = scene.config
    pc, an, me, oc = cfg["protocol"], cfg["analysis"], cfg["mechanics"], cfg["outputs"]
    if oc["checkpoint_every"] % oc["save_every"]:
        raise InputError(
            f"outputs.checkpoint_every = {oc['checkpoint_every']} is not a multiple of "
            f"outputs.save_every = {oc['save_every']}; choose checkpoint_every = k * save_every"
        )
    radii, start = _start(scene)
    gmax, dg = pc["gamma_max"], pc["dg"]
    if gmax <= start + 1e-12:
        raise InputError(
            f"{scene.name('protocol', 'gamma_max')} = {gmax:g} is at or below the start's strain {start:g} "
            "(gamma_max is the total strain, the start's included): raise it"
        )
    if math.floor((gmax - start) / dg + 1e-9) < 1:
        raise InputError(
            f"{scene.name('protocol', 'gamma_max')} = {gmax:g}: less than one strain step protocol.dg = {dg:g} "
            f"above the start's strain {start:g}; raise gamma_max or lower dg"
        )
    dt = time_step(scene, radii)
    if scene.kind == "finite-rate":
        rates = pc["shear_rate"] if rates is None else rates
        for r in rates if isinstance(rates, list) else [rates]:
            _steps_per_cycle(scene, float(r), dt)
    else:
        if pc["check_every"] > pc["max_relax_steps"]:
            raise InputError(
                f"protocol.check_every = {pc['check_every']} > protocol.max_relax_steps = {pc['max_relax_steps']}: "
                "the criteria would never be checked before the cap; lower check_every or raise max_relax_steps"
            )
        if an["w_fit_rates"]:
            raise InputError(
                f"analysis.w_fit_rates = {an['w_fit_rates']!r}: a quasi-static run has no shear rates; remove it"
            )
    frictional, mu = me["frictional"], me["mu"]
    if frictional and mu > 0 and an["delta_m"] >= mu:
        raise InputError(
            f"analysis.delta_m = {an['delta_m']:g} >= {scene.name('mechanics', 'mu')} = {mu:g}: every contact would "
            "count as mobilized (|f_t|/|f_n| > mu - delta_m); give delta_m well below mu"
        )
    k = 3 if frictional else 2
    if an["l"] >= 2 * k:
        raise InputError(
            f"analysis.l = {an['l']}: the ({k}, l) pebble game of a "
            f"{'frictional' if frictional else 'frictionless'} run needs 0 <= l < {2 * k}"
        )


def check_rates(scene, rates: list[float]) -> None:
    """A rate list as a whole, before its first rate starts: every rate (:func:`check_scene`), no
    rate twice, no two rates in one folder, ``analysis.w_fit_rates`` among the rates."""
    name = scene.name("protocol", "shear_rate")
    dirs: dict[str, float] = {}
    for r in rates:
        same = [q for q in dirs.values() if math.isclose(q, r, rel_tol=RATE_RTOL)]
        if same:
            raise InputError(f"{name} = {rates!r}: the rate {r:g} is listed twice; give each rate once")
        d = rate_dir(r)
        if d in dirs:
            raise InputError(
                f"{name} = {rates!r}: the rates {dirs[d]!r} and {r!r} would both be written to {d}/; "
                "give rates that differ in their first 6 digits"
            )
        dirs[d] = r
    check_scene(scene, rates)
    for w in scene.config["analysis"]["w_fit_rates"]:
        if not any(math.isclose(w, r, rel_tol=RATE_RTOL) for r in rates):
            raise InputError(
                f"analysis.w_fit_rates = {scene.config['analysis']['w_fit_rates']!r}: {w:g} is not one of the "
                f"run's rates {name} = {rates!r}"
            )
