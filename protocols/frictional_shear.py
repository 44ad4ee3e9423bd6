"""Frictional shear jamming: the ``finite-rate`` and ``quasi-static`` protocols.

Both start from the states of a ``dem-run`` scene (a LAMMPS data file, or random positions at
``system.phi`` relaxed by frictionless DEM and set at rest), batched over samples, and repeat
shear cycles; ``step`` counts cycles, and one unit of the runner is ``outputs.save_every`` cycles,
after which every sample is analysed (contacts, rattlers, the (3,2) pebble game, percolation):

- ``finite-rate``: a cycle is an affine step ``dg`` (positions only, then setup forces, as LAMMPS
  ``change_box all xy delta ... remap`` followed by ``run``) and ``round(dg / (gdot dt))`` DEM
  steps; the effective rate ``dg / (n dt)`` is recorded. A list of rates runs one batch per rate
  (see :func:`rate_scenes`).
- ``quasi-static``: a cycle is an affine step ``dg`` and a relaxation (:mod:`protocols.relaxation`:
  damped DEM or FIRE, ``protocol.relax``) until forces and torques balance, the contact forces
  vanish, the kinetic energy (translational, plus rotational of the disks in contact: a free
  disk's spin is never damped) < ``ke_tol``, or ``max_relax_steps``; which criterion ended each
  relaxation and after how many steps is recorded (``relax_steps``, ``relax_criterion``: 0 start,
  1 force, 2 kinetic energy, 3 step cap, 4 non-finite, 5 free; see :data:`CRITERIA`), with the
  residuals ``sum_force``, ``sum_torque`` and ``max_force_ratio`` of the saved state.

A sample whose state turns non-finite is reported with its cycle and frozen; the others go on.
"""

from __future__ import annotations

import copy
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from jamjax import dem
from jamjax.dem import contacts as dc
from jamjax.errors import InputError
from protocols import dem_run, frictional_checks, relaxation
from protocols.framework import runner
from protocols.framework.runner import Protocol
from protocols.frictional_schema import BASE_COLUMNS, COMMON_SCHEMA, SCHEMAS, schema_for  # noqa: F401  (re-exported)
from protocols.rigidity_steps import contact_rigidity

CRITERIA = relaxation.CRITERIA  # steps.csv relax_criterion: the criterion that ended the step's relaxation


def rate_scenes(scene):
    """For a finite-rate scene with a list of rates: ``[(rate, scene with that one rate)]``; else None.
    ``protocol.rate_samples`` (if given) sets each rate's ``system.samples``. The scene's rules across
    keys, and a rate list as a whole, are checked first (:mod:`protocols.frictional_checks`)."""
    pc = scene.config["protocol"]
    rates = pc.get("shear_rate")
    if scene.kind != "finite-rate" or not isinstance(rates, list):
        if scene.kind == "finite-rate" and pc.get("rate_samples"):
            raise InputError(
                f"{scene.name('protocol', 'rate_samples')} = {pc['rate_samples']!r} needs a list of rates in "
                f"{scene.name('protocol', 'shear_rate')}; set system.samples for a single rate"
            )
        frictional_checks.check_scene(scene)
        return None
    counts = pc.get("rate_samples") or []
    if counts and len(counts) != len(rates):
        raise InputError(
            f"{scene.name('protocol', 'rate_samples')} has {len(counts)} entries for {len(rates)} shear rates; give one "
            "sample count per rate (or [] for system.samples at every rate)"
        )
    frictional_checks.check_rates(scene, [float(r) for r in rates])
    out = []
    for k, r in enumerate(rates):
        cfg = copy.deepcopy(scene.config)
        cfg["protocol"]["shear_rate"] = float(r)
        cfg["protocol"]["rate_samples"] = []
        if counts:
            cfg["system"]["samples"] = int(counts[k])
        out.append((float(r), type(scene)(cfg, scene.source, scene.path, scene.overrides)))
    return out


def n_cycles(cfg, start_strain: float) -> int:
    """Shear cycles of a run that starts at ``start_strain``: the last strain is at most
    ``protocol.gamma_max`` (total strain, the start's included)."""
    pc = cfg["protocol"]
    return int(np.floor((pc["gamma_max"] - start_strain) / pc["dg"] + 1e-9))


def signed_contact_forces(ct: dict) -> dict:
    """Signed normal and tangential forces of a contact table (:func:`jamjax.dem.contact_forces`):
    ``f_n = F . n`` and ``f_t = F . t`` with ``F`` the force on i from j, ``n = (x_i - x_j) / r``
    and ``t = rot90(n) = (-n_y, n_x)``, so ``F = f_n n + f_t t`` (``f_n > 0``: repulsion), the
    torques ``tau_i = -R_i f_t`` and ``tau_j = -R_j f_t``. Their magnitudes are the engine's
    ``fn`` and ``ft`` to the bit (mobilization from the file is the run's)."""
    br, f = np.asarray(ct["branch"]), np.asarray(ct["force"])
    r = np.linalg.norm(br, axis=1) if len(br) else np.zeros(0)
    nx, ny = (br[:, 0] / r, br[:, 1] / r) if len(br) else (r, r)
    return dict(
        f_n=np.copysign(ct["fn"], f[:, 0] * nx + f[:, 1] * ny),
        f_t=np.copysign(ct["ft"], f[:, 1] * nx - f[:, 0] * ny),
    )


def _freeze(mask, old, new):
    """``new`` where ``mask`` (B,) is False, ``old`` where True (capacities brought to ``new``'s)."""
    if old.contacts.capacity != new.contacts.capacity:
        old = dataclasses.replace(old, contacts=dc.resize(old.contacts, new.contacts.capacity))
    m = jnp.asarray(mask)
    return jax.tree_util.tree_map(lambda a, b: jnp.where(m.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), old, new)


class FrictionalShear(Protocol):
    """``finite-rate`` and ``quasi-static`` shear of frictional disks (see the module docstring)."""

    # the numba engine gives every sample its own thread: the thread count changes no result bit
    extendable = Protocol.extendable | {"protocol.gamma_max", "mechanics.threads"}

    def __init__(self, scene, log=print):
        super().__init__(scene, log)
        self.kind = scene.kind
        pc, oc = self.cfg["protocol"], self.cfg["outputs"]
        if oc["checkpoint_every"] % oc["save_every"]:
            raise InputError(
                f"outputs.checkpoint_every = {oc['checkpoint_every']} is not a multiple of "
                f"outputs.save_every = {oc['save_every']}; choose checkpoint_every = k * save_every"
            )
        if isinstance(pc.get("shear_rate"), list):
            raise InputError("protocol.shear_rate is a list: run it through `jamjax run` (one run per rate)")
        self.params = dem_run.dem_params(self.cfg)
        self.dg = pc["dg"]
        rule = self.cfg["analysis"]["rattlers"]
        self.rule = {"auto": "frictional" if self.kind == "finite-rate" else "force_balanced"}.get(rule, rule)
        self.columns = BASE_COLUMNS + (
            ["shear_rate"]
            if self.kind == "finite-rate"
            else ["relax_steps", "relax_criterion", "sum_force", "sum_torque", "max_force_ratio"]
        )
        self.relax_counts = {c: 0 for c in CRITERIA[1:]}
        self.timing = {"dynamics_s": 0.0, "analysis_s": 0.0}

    # -- state ---------------------------------------------------------------------------------
    def _initial(self, **capacities):
        pr = self.cfg["prepare"]
        if self.cfg["initial"]["lammps_data"] or not pr["minimize"]:
            return dem_run.initial_states(self.scene, self.params, **capacities)
        from protocols.prepare import fire_prepared

        radii, side, s, self.prepared_energy = fire_prepared(self.cfg)
        sim = dem.simulator(
            radii,
            side,
            self.params,
            capacity=capacities.get("capacity"),
            cell_capacity=capacities.get("cell_capacity"),
            pair_capacity=capacities.get("pair_capacity"),
            **dem_run.engine_options(self.cfg),
        )
        return sim, dem.stack([sim.init(x) for x in np.asarray(s)])

    def start(self, out_dir):
        self.sim, self.states = self._initial()
        self._setup(float(np.asarray(self.states.strain)[0]))
        b = self.states.step.shape[0]
        self.failed_at = np.full(b, -1)
        self.relax = np.zeros(b, np.int64), np.full(b, "", object)
        self._analyse()

    def _setup(self, start_strain: float):
        self.B = int(self.states.step.shape[0])
        self.start_strain = start_strain
        self.n_cycles = n_cycles(self.cfg, start_strain)
        if self.kind == "finite-rate":
            gdot = float(self.cfg["protocol"]["shear_rate"])
            self.steps_per_cycle = int(round(self.dg / (gdot * self.sim.dt)))
            if self.steps_per_cycle < 1:
                raise InputError(
                    f"protocol.shear_rate = {gdot:g}: dg / (gdot dt) = {self.dg / (gdot * self.sim.dt):.3g} DEM steps "
                    f"per cycle (dt = {self.sim.dt:.4g}); need >= 1: lower the rate below {self.dg / self.sim.dt:.3g} "
                    "or raise protocol.dg"
                )
            self.effective_rate = self.dg / (self.steps_per_cycle * self.sim.dt)

    @property
    def total(self):
        return self.n_cycles

    def estimate(self):
        """Time one call of the real kernel: finite rate, ``outputs.save_every`` cycles (a run's call,
        with its rebuild at the end), fewer when that is more than about 300 DEM steps (at least 2);
        quasi-static, one check interval."""
        n, b = self.sim.radii.shape[0], self.B
        if self.kind == "finite-rate":
            m = min(self.cfg["outputs"]["save_every"], max(2, -(-300 // self.steps_per_cycle)))
            call = lambda: self.sim.shear(self.states, m, self.dg, self.steps_per_cycle)  # noqa: E731
            per_call = m * self.steps_per_cycle
            steps = self.n_cycles * self.steps_per_cycle
        else:
            k = self.cfg["protocol"]["check_every"]
            call = lambda: self.sim.run(self.states, k, chunk=k)  # noqa: E731
            per_call, steps = k, None
        call().step.block_until_ready()  # compile
        t0 = time.perf_counter()
        call().step.block_until_ready()
        rate = per_call * n * b / (time.perf_counter() - t0)  # particle-steps per second
        if steps is None:
            text = (
                f"{self.n_cycles} strain steps, each relaxed for an unknown number of DEM steps; "
                f"{rate:.3g} particle-steps/s here, i.e. {1e4 * n * b / rate / 3600:.3g} h per 1e4 DEM steps "
                f"of the batch (max {self.cfg['protocol']['max_relax_steps']} per strain step)"
            )
            return dict(steps=None, particle_steps=None, seconds=None, particle_steps_per_second=rate, text=text)
        seconds = steps * n * b / rate
        text = (
            f"{self.n_cycles} cycles x {self.steps_per_cycle} DEM steps = {steps:.3g} steps, "
            f"{steps * n * b:.3g} particle-steps at {rate:.3g}/s here: {seconds / 3600:.3g} h "
            f"(analysis not included)"
        )
        return dict(
            steps=steps, particle_steps=steps * n * b, seconds=seconds, particle_steps_per_second=rate, text=text
        )

    @property
    def done(self):
        return self.step >= self.n_cycles or bool(np.all(self.failed_at >= 0))

    def advance(self):
        t0 = time.perf_counter()
        m = min(self.cfg["outputs"]["save_every"], self.n_cycles - self.step)
        if self.kind == "finite-rate":
            old = self.states
            self.states = self.sim.shear(self.states, m, self.dg, self.steps_per_cycle)
            self.states = _freeze(self.failed_at >= 0, old, self.states)
        else:
            for _ in range(m):
                self._relax_cycle()
        self.step += m
        bad = (np.asarray(self.states.status) & int(dem.NONFINITE)) != 0
        self.failed_at = np.where(bad & (self.failed_at < 0), self.step, self.failed_at)
        self.timing["dynamics_s"] += time.perf_counter() - t0
        self._analyse()

    def _relax_cycle(self):
        frozen = self.failed_at >= 0
        states = _freeze(frozen, self.states, self.sim.affine(self.states, self.dg))
        self.states, steps, reason = relaxation.relax_cycle(
            self.sim, states, frozen, self.cfg["protocol"], self._kinetic
        )
        self.relax = steps, reason
        for r in reason[~frozen]:
            self.relax_counts[r] += 1

    def _kinetic(self, states, tables=None) -> np.ndarray:
        """(B,) kinetic energy of the relaxation criterion: translational, plus rotational of the
        particles that touch another one. A disk out of contact keeps its spin for ever (the drag
        acts on translations only, as LAMMPS ``fix viscous``) without exerting any force: its spin
        would keep the total above any tolerance. ``tables``: the states' contact tables
        (:func:`jamjax.dem.contact_forces`), if already computed."""
        q = self.sim.particles
        m = np.asarray(q.mass)
        v = np.asarray(states.velocity)
        ke = 0.5 * np.sum(m * np.sum(v * v, -1), -1)
        if states.omega is not None:
            w = np.asarray(states.omega)
            touching = np.zeros(w.shape, bool)
            for b, ct in enumerate(tables or dem.contact_forces(self.sim, states)):
                touching[b, ct["i"]] = touching[b, ct["j"]] = True
            ke = ke + 0.5 * np.sum(np.where(touching, np.asarray(q.inertia) * w * w, 0.0), -1)
        return ke

    def _analyse(self):
        t0 = time.perf_counter()
        st = self.states
        n = self.sim.radii.shape[0]
        mu = self.params.mu
        self._rows, self._labels, self._contacts = [], [], []
        tables = dem.contact_forces(self.sim, st)  # one evaluation for the criterion KE and the rows
        ke = self._kinetic(st, tables)
        res = relaxation.residuals(st, tables) if self.kind == "quasi-static" else None
        side, tilt, strain = np.asarray(st.side), np.asarray(st.tilt), np.asarray(st.strain)
        steps, status = np.asarray(st.step), np.asarray(st.status)
        for b, ct in enumerate(tables):
            pairs = np.stack([ct["i"], ct["j"]], -1)
            L, g = float(side[b]), float(tilt[b])
            box = np.array([[L, g * L], [0.0, L]])
            cols, labels = contact_rigidity(
                n,
                box,
                pairs,
                -ct["branch"],  # the DEM's x_i - x_j; rigidity's branch is x_j - x_i
                ct["force"],
                ct["fn"],
                ct["ft"],
                mu=mu,
                rule=self.rule,
                k=3 if self.params.frictional else 2,
                l=self.cfg["analysis"]["l"],
                delta_m=self.cfg["analysis"]["delta_m"],
                force_threshold=self.cfg["analysis"]["force_threshold"],
            )
            row = dict(
                sample=b,
                step=self.step,
                strain=float(strain[b]),
                tilt=g,
                time=int(steps[b]) * self.sim.dt,
                kinetic_energy=float(ke[b]),
                status=int(status[b]),
                **cols,
            )
            if self.kind == "finite-rate":
                row["shear_rate"] = self.effective_rate
            else:
                row["relax_steps"] = int(self.relax[0][b])
                row["relax_criterion"] = CRITERIA.index(self.relax[1][b] or "start")
                row.update({k: float(res[k][b]) for k in ("sum_force", "sum_torque", "max_force_ratio")})
            self._rows.append(row)
            self._labels.append(labels)
            self._contacts.append(dict(pairs=pairs, branch=ct["branch"], **signed_contact_forces(ct)))
        self.timing["analysis_s"] += time.perf_counter() - t0

    # -- outputs -------------------------------------------------------------------------------
    def rows(self):
        return self._rows

    def trajectory(self):
        n = self.sim.radii.shape[0]
        return dict(
            radii=self.sim.radii,
            sides=np.asarray(self.states.side),
            extra={"velocities": (n, 2), "omega": (n,), "cluster_label": ((n,), "i4")},
        )

    def frame(self):
        st = self.states
        v = np.asarray(st.velocity)
        w = np.zeros(v.shape[:2]) if st.omega is None else np.asarray(st.omega)
        return dict(
            strain=np.asarray(st.strain),
            tilt=np.asarray(st.tilt),
            positions=np.asarray(st.cartesian()),
            velocities=v,
            omega=w,
            cluster_label=np.stack(self._labels),
            contacts=self._contacts,
        )

    def checkpoint(self):
        meta = dict(
            capacities=self.sim.capacities.as_dict(),
            failed_at=self.failed_at.tolist(),
            start_strain=self.start_strain,
            relax_steps=self.relax[0].tolist(),
            relax_reason=list(self.relax[1]),
            relax_counts=self.relax_counts,
        )
        return meta, dem_run.checkpoint_states(self.states)

    def restore(self, meta, arrays, out_dir):
        caps = meta["capacities"]
        self.sim, template = self._initial(
            capacity=caps["K"], cell_capacity=caps["cell"] or None, pair_capacity=caps["P"] or None
        )
        self.states = dem_run.restore_states(template, arrays)
        self._setup(float(meta["start_strain"]))
        self.failed_at = np.asarray(meta["failed_at"])
        self.relax = np.asarray(meta["relax_steps"], np.int64), np.asarray(meta["relax_reason"], object)
        self.relax_counts = {c: 0 for c in CRITERIA[1:]} | meta.get("relax_counts", {})
        self._analyse()

    def summary(self):
        status = [dem.status_text(s) for s in np.asarray(self.states.status)]
        out = dict(
            samples=self.B,
            n=int(self.sim.radii.shape[0]),
            dt=self.sim.dt,
            engine=self.sim.engine,
            mu=self.params.mu,
            cycles=self.step,
            final_strain=np.asarray(self.states.strain).tolist(),
            status=status,
            rattler_rule=self.rule,
            timing=self.timing,
            analysis_share=self.timing["analysis_s"] / max(1e-12, sum(self.timing.values())),
        )
        if self.kind == "quasi-static":
            out.update(relax=self.cfg["protocol"]["relax"], relaxations=dict(self.relax_counts))
        if self.kind == "finite-rate":
            out.update(
                shear_rate=self.effective_rate,
                nominal_shear_rate=float(self.cfg["protocol"]["shear_rate"]),
                steps_per_cycle=self.steps_per_cycle,
            )
        return out

    def problems(self):
        out = [
            (
                b,
                f"state became non-finite by cycle {c} (strain {self.start_strain + c * self.dg:.4g}); the sample "
                "was stopped (lower mechanics.dt)",
                True,
            )
            for b, c in enumerate(self.failed_at)
            if c >= 0
        ]
        if self.kind == "quasi-static":
            out += [
                (
                    b,
                    f"the last relaxation hit protocol.max_relax_steps = {self.cfg['protocol']['max_relax_steps']}",
                    False,
                )
                for b, r in enumerate(self.relax[1])
                if r == "cap"
            ]
        return out

    def finish(self, out_dir):
        out = {"final_data": dem_run.write_final_data(out_dir, self.sim.radii, self.states)}
        if not self.cfg["outputs"]["plot"]:
            return out
        from protocols.analysis import analyze

        try:
            res = analyze.analyze(out_dir, n_boot=50)
        except Exception as e:  # the run's data are written; a failed fit must not fail the run
            return {**out, "analysis_error": f"{type(e).__name__}: {e}"}
        return {**out, "analysis": str(out_dir / "analysis.json"), "figures": res.get("figures", [])}


def protocol_for(kind: str):
    return FrictionalShear


def run(scene, out_dir, *, resume=False, overwrite=False, progress=True, log=print) -> dict:
    """Run a finite-rate or quasi-static scene into ``out_dir`` (a list of rates: see :func:`rate_scenes`)."""
    return runner.run(FrictionalShear(scene, log), out_dir, resume=resume, overwrite=overwrite, progress=progress)
