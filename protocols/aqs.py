"""``aqs``: frictionless disks prepared near jamming and sheared by athermal quasistatic shear.

Preparation (``[prepare]``), per sample, batched: random positions (seed + sample) or a LAMMPS
data file; optional Brownian annealing at ``anneal_phi``/``anneal_temperature``; the O'Hern
jamming search for phi_j; decompression to the target ``system.phi`` and minimisation. A sample
whose phi_j is below the target starts jammed (reported in summary.json, not an error).

Shear: step 0 is the prepared state; every later step is an affine strain step ``dg`` followed by
FIRE to ``max|F| < f_tol``. The run stops at ``gamma_max`` or, if ``stop_after_jammed > 0``, once
every sample has been jammed (E/N > e_tol) without a break for that much strain. Outputs: ``steps.csv`` (one row
per sample and step), ``trajectory.h5`` (every ``save_every`` steps and the last), ``summary.json``,
and ``checkpoint.npz`` every ``checkpoint_every`` steps, from which ``resume=True`` continues with
bit-for-bit the same rows and frames.
"""

from __future__ import annotations

import pathlib

import jax.numpy as jnp
import numpy as np

import rigidity
from jamjax import lammps_io
from jamjax.cell import Cell, box_matrix, shear_cell, to_cartesian, to_fractional
from jamjax.engines import neighbor_builder, resolve_engine
from jamjax.errors import InputError, check_threads
from jamjax.minimize import Minimizer, MinimizeResult, shear_paths
from jamjax.neighbors import NeighborManager
from jamjax.observables import batched_observables
from jamjax.packing import Packing, bidisperse_radii, box_side, random_packing
from protocols import prepare, runner
from protocols.rigidity_steps import contact_rigidity
from protocols.runner import Protocol
from protocols.schema import Field

_pos = dict(lo=0.0, lo_open=True)
_frac = dict(lo=0.0, hi=1.0, lo_open=True, hi_open=True)
# FIRE's largest time step: measured in docs/speed-accuracy.md (knob fire_dt_max) and in
# benchmarks/bench_aqs_lammps.py; at 0.9 FIRE took ~10x the iterations of 0.8 and one step did not converge in 2e6
FIRE_DT_MAX = 0.6
FIRE_DT_LIMIT = 0.85


def _check_fire_dt_max(value, name):
    if value > FIRE_DT_LIMIT:
        raise InputError(
            f"{name} = {value!r}: FIRE's velocity Verlet turns unstable on these contacts near "
            f"2 / sqrt(lambda_max) ~ 0.92 (at 0.9 FIRE took ~10x the iterations and one step did not converge in 2e6); use {name} <= {FIRE_DT_LIMIT}"
        )


SCHEMA = {
    "system": {
        "n": Field(int, 128, lo=2, doc="number of disks, 50:50 small (d = 1) and large"),
        "ratio": Field(float, 1.4, **_pos, doc="diameter ratio large / small"),
        "phi": Field(float, 0.845, **_frac, doc="packing fraction of the sheared state"),
        "samples": Field(int, 4, lo=1, doc="independent samples, run as one vmapped batch"),
        "seed": Field(int, 0, lo=0, doc="sample b starts from random positions with seed + b"),
    },
    "initial": {
        "lammps_data": Field(str, "", doc="start every sample from this LAMMPS data file (skips preparation)"),
    },
    "prepare": {
        "anneal": Field(bool, True, doc="Brownian annealing before the jamming search"),
        "anneal_phi": Field(float, 0.90, **_frac, doc="packing fraction of the annealing run"),
        "anneal_temperature": Field(float, 1e-3, lo=0.0, doc="temperature (units of eps)"),
        "anneal_steps": Field(int, 100_000, lo=0, doc="Brownian steps"),
        "anneal_dt": Field(float, 0.1, lo=0.0, hi=0.2, lo_open=True, doc="Brownian time step (stable below ~0.17)"),
        "search_phi_start": Field(float, 0.80, **_frac, doc="start of the O'Hern search"),
        "search_dphi": Field(float, 1e-2, **_pos, doc="initial compression step"),
        "search_dphi_min": Field(float, 1e-6, **_pos, doc="stop when the step falls below this"),
    },
    "mechanics": {
        "f_tol": Field(float, 1e-12, tolerance=True, doc="FIRE stops at max_i |F_i| < f_tol"),
        "max_iterations": Field(int, 200_000, lo=1, doc="FIRE iteration cap per minimisation"),
        "contact_tol": Field(float, 1e-11, tolerance=True, doc="overlap above which a pair is a contact"),
        "e_tol": Field(float, 1e-16, lo=0.0, lo_open=True, doc="jammed if E/N > e_tol"),
        "neighbor": Field(str, "auto", choices=("auto", "all-pairs", "cell-list"), doc="pair search"),
        "skin": Field(float, 0.4, **_pos, doc="neighbour-list skin (cell-list mode)"),
        "minimizer": Field(str, "fire", choices=("fire", "lbfgs"), doc="FIRE or optax L-BFGS (jamjax.minimize.lbfgs)"),
        "engine": Field(
            str,
            "auto",
            choices=("auto", "jax", "numba"),
            doc="FIRE engine: jax (jamjax.minimize.fire, jitted) or numba (jamjax.minimize.fire_kernel, CPU, same iterations at a "
            "lower cost per iteration, docs/benchmarks-aqs.md); auto = numba on a CPU (jamjax.engines)",
        ),
        "threads": Field(
            int,
            0,
            lo=0,
            doc="numba FIRE engine: host threads running the samples' strain paths (0 = every core numba "
            "uses; no effect on the jax engine or L-BFGS; no effect on any result)",
        ),
        "fire_variant": Field(
            str, "fire", choices=("fire", "fire2"), doc="fire (Bitzek 2006) or fire2 (FIRE 2.0; engine = numba only)"
        ),
        "fire_dt_max": Field(
            float,
            FIRE_DT_MAX,
            lo=0.0,
            lo_open=True,
            check=_check_fire_dt_max,
            doc="FIRE's largest time step (unit masses): 0.6 takes fewer iterations than LAMMPS's 0.4 "
            "(timestep 0.1 x tmax 4) for the same minima (docs/speed-accuracy.md, knob fire_dt_max); velocity "
            "Verlet on these contacts is unstable above 2 / sqrt(lambda_max) ~ 0.92",
        ),
    },
    "protocol": {
        "dg": Field(float, 1e-3, **_pos, doc="strain step"),
        "gamma_max": Field(float, 0.5, **_pos, doc="largest strain"),
        "stop_after_jammed": Field(
            float, 0.0, lo=0.0, doc="stop once all samples are jammed for this strain (0: run to gamma_max)"
        ),
    },
    "outputs": {
        "save_every": Field(int, 10, lo=1, doc="steps between trajectory frames"),
        "checkpoint_every": Field(int, 20, lo=1, doc="steps between checkpoints"),
        "plot": Field(bool, True, doc="write pressure_vs_strain.png"),
        "moduli": Field(
            bool,
            False,
            doc="shear and bulk moduli of every step by automatic differentiation "
            "(affine part plus the non-affine Hessian correction): steps.csv columns "
            "shear_modulus, bulk_modulus",
        ),
        "rigidity": Field(
            bool,
            True,
            doc="(2,2) pebble game of every step: rigid-cluster columns in steps.csv and "
            "cluster labels in trajectory.h5",
        ),
    },
}

COLUMNS = [
    "sample",
    "step",
    "strain",
    "tilt",
    "phi",
    "energy_per_particle",
    "pressure",
    "shear_stress",
    "z",
    "z_nr",
    "n_contacts",
    "n_rattlers",
    "max_force",
    "iterations",
    "converged",
    "jammed",
]
# the (2,2) rigidity of every step (outputs.rigidity), after the engine's columns
MODULI_COLUMNS = ["shear_modulus", "bulk_modulus"]
RIGIDITY_COLUMNS = ["largest_cluster", "largest_cluster_fraction", "largest_cluster_fraction_nr", "n_clusters", "p_inf"]


def _check(cfg):
    p, m = cfg["protocol"], cfg["mechanics"]
    if p["dg"] > 0.05:
        raise InputError(f"protocol.dg = {p['dg']}: a strain step above 0.05 is not quasistatic; use dg <= 0.05")
    pr = cfg["prepare"]
    if pr["search_dphi_min"] > pr["search_dphi"]:
        raise InputError(
            f"prepare.search_dphi_min = {pr['search_dphi_min']:g} is above prepare.search_dphi = "
            f"{pr['search_dphi']:g}: the search would stop before its first halving; lower search_dphi_min"
        )
    if m["neighbor"] != "all-pairs" and not m["skin"] > 0.2:
        raise InputError(
            f"mechanics.skin = {m['skin']:g}: FIRE moves a particle by at most 0.1 per step, which must "
            "stay below half the skin; use mechanics.skin > 0.2 (default 0.4)"
        )
    if (
        m["fire_variant"] != "fire"
        and resolve_engine(m["engine"], kind="minimize", minimizer=m["minimizer"])[0] != "numba"
    ):
        raise InputError(
            f"mechanics.fire_variant = {m['fire_variant']!r} needs mechanics.minimizer = 'fire' and "
            f"mechanics.engine = 'numba' (got {m['minimizer']!r}, {m['engine']!r})"
        )
    if m["contact_tol"] < 10 * m["f_tol"]:
        raise InputError(
            f"mechanics.contact_tol = {m['contact_tol']:g} is within 10x of mechanics.f_tol = {m['f_tol']:g}: "
            "residual overlaps of unjammed states (~f_tol) would count as contacts; raise contact_tol or lower f_tol"
        )


def _check_box(cfg, radii) -> None:
    """Refuse systems whose box is too small for the minimum image of their contacts.

    The minimum image is exact for separations below L / (2 sqrt(1 + g^2)) (0.447 L at |g| = 1/2);
    the largest contact distance is the large diameter. The densest state the run visits is the
    annealing density or the jamming search's compressions (below 0.9)."""
    sy, pr = cfg["system"], cfg["prepare"]
    if cfg["initial"]["lammps_data"]:
        return
    phi = max(sy["phi"], pr["anneal_phi"] if pr["anneal"] else 0.0, 0.9)
    side = box_side(radii, phi)
    d = 2.0 * float(np.max(radii))
    need = d * 2.0 * np.sqrt(1.25)
    if side < need:
        n_min = int(np.ceil(sy["n"] * (need / side) ** 2))
        raise InputError(
            f"system.n = {sy['n']}: the box side L = {side:.3g} at phi = {phi:g} is too small for the "
            f"contact distance {d:g} (minimum image in a cell tilted to 1/2 needs L > {need:.3g}); "
            f"use system.n >= {n_min}"
        )


def _prepared(cfg, scene_dir: pathlib.Path, minimizer: Minimizer, radii, log):
    """Fractional positions (B, N, 2), side, and per-sample preparation info."""
    sy, pr = cfg["system"], cfg["prepare"]
    B = sy["samples"]
    phi = sy["phi"]
    info = {}
    if cfg["initial"]["lammps_data"]:
        path = scene_dir / cfg["initial"]["lammps_data"]
        if not path.exists():
            raise InputError(f"initial.lammps_data = {str(path)!r} does not exist")
        data = lammps_io.read_data(path)
        if data.packing.n != radii.shape[0] or not np.allclose(data.packing.radii, radii):
            raise InputError(
                f"{path}: its {data.packing.n} radii differ from system.n/system.ratio; "
                "set system.n and system.ratio to match the file"
            )
        s = np.broadcast_to(data.packing.positions, (B,) + data.packing.positions.shape).copy()
        info["start"] = f"lammps_data {path}"
        return jnp.asarray(s), data.packing.side, data.packing.tilt, info
    s0 = jnp.stack(
        [
            random_packing(sy["n"], pr["search_phi_start"], seed=sy["seed"] + b, ratio=sy["ratio"]).positions
            for b in range(B)
        ]
    )
    if pr["anneal"] and pr["anneal_steps"] > 0:
        log(
            f"annealing {B} samples: {pr['anneal_steps']} Brownian steps at phi = {pr['anneal_phi']}, T = {pr['anneal_temperature']}"
        )
        s0 = prepare.anneal_at(
            s0,
            radii,
            pr["anneal_phi"],
            pr["anneal_temperature"],
            pr["anneal_steps"],
            seed=sy["seed"],
            dt=pr["anneal_dt"],
            neighbors=minimizer.neighbors,
        )
    log("O'Hern jamming search")
    jr = prepare.jamming_search(
        minimizer,
        s0,
        radii,
        pr["search_phi_start"],
        pr["search_dphi"],
        pr["search_dphi_min"],
        cfg["mechanics"]["e_tol"],
    )
    info.update(
        phi_j=jr.phi_j.tolist(),
        search_converged=jr.converged.tolist(),
        starts_jammed=(jr.phi_j <= phi).tolist(),
        start="random" + (" + anneal" if pr["anneal"] else ""),
    )
    log(f"phi_j per sample: {np.array2string(jr.phi_j, precision=5)}; decompressing to phi = {phi}")
    return jnp.asarray(jr.s), box_side(radii, phi), 0.0, info


def _plot(out_dir: pathlib.Path, table_path: pathlib.Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from protocols.outputs import read_steps

    d = read_steps(table_path)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    for b in np.unique(d["sample"]):
        k = d["sample"] == b
        axes[0].plot(d["strain"][k], d["pressure"][k], label=f"sample {int(b)}")
        axes[1].plot(d["strain"][k], d["z_nr"][k])
    axes[0].set(xlabel="strain $\\gamma$", ylabel="pressure $P$", yscale="symlog", title="AQS, frictionless")
    axes[0].set_yscale("symlog", linthresh=1e-7)
    axes[1].axhline(4.0, color="k", lw=0.8, ls="--")
    axes[1].set(xlabel="strain $\\gamma$", ylabel="$Z_{NR}$")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    path = out_dir / "pressure_vs_strain.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


class AQS(Protocol):
    """The ``aqs`` protocol on the runner: one unit is one strain step (affine dg + FIRE)."""

    kind = "aqs"
    columns = COLUMNS
    # mechanics.threads changes no bit (and older checkpoints do not have it)
    extendable = Protocol.extendable | {"protocol.gamma_max", "protocol.stop_after_jammed", "mechanics.threads"}

    def __init__(self, scene, log=print):
        super().__init__(scene, log)
        _check(self.cfg)
        sy, me, pc = self.cfg["system"], self.cfg["mechanics"], self.cfg["protocol"]
        self.radii = bidisperse_radii(sy["n"], sy["ratio"])
        self.B = sy["samples"]
        _check_box(self.cfg, self.radii)
        engine, self.engine_reason = resolve_engine(me["engine"], kind="minimize", minimizer=me["minimizer"])
        self.neighbors = NeighborManager(
            self.radii, skin=me["skin"], mode=me["neighbor"], builder=neighbor_builder(engine)
        )
        self.minimizer = Minimizer(
            self.radii,
            me["f_tol"],
            me["max_iterations"],
            self.neighbors,
            method=me["minimizer"],
            engine=engine,
            variant=me["fire_variant"],
            dt_max=me["fire_dt_max"],
        )
        self.n_steps = int(np.floor(pc["gamma_max"] / pc["dg"] + 1e-9))
        self.n_failed = np.zeros(self.B, int)
        self.rigidity = self.cfg["outputs"]["rigidity"]
        self.moduli = self.cfg["outputs"]["moduli"]
        self.columns = COLUMNS + (RIGIDITY_COLUMNS if self.rigidity else []) + (MODULI_COLUMNS if self.moduli else [])
        self.moduli_unconverged = np.zeros(self.B, int)
        # numba FIRE (the minimiser's engine is jax for L-BFGS): the samples' strain paths run ahead
        # on their own threads up to the next checkpoint
        self.pipelined = self.minimizer.engine == "numba"
        if self.pipelined and me["threads"]:
            check_threads("mechanics.threads", me["threads"])
        self._ahead = []

    @property
    def total(self):
        return self.n_steps

    @property
    def done(self) -> bool:
        stop = self.cfg["protocol"]["stop_after_jammed"]
        return self.step >= self.n_steps or (stop > 0 and bool(np.all(self.strain - self.jam_strain >= stop - 1e-12)))

    def start(self, out_dir):
        self.log(f"FIRE engine: {self.minimizer.engine} ({self.engine_reason})")
        self.s, self.side, tilt0, self.info = _prepared(
            self.cfg, self.scene.directory, self.minimizer, self.radii, self.log
        )
        self.tilt = np.full(self.B, float(tilt0))
        self.strain = self.tilt.copy()
        self.jam_strain = np.full(self.B, np.nan)  # strain since which the sample has been jammed without a break
        self.first_jam = np.full(self.B, np.nan)
        self.step = 0
        self._relax()

    def advance(self):
        self.step += 1
        dg = self.cfg["protocol"]["dg"]
        if self.pipelined:
            if not self._ahead:
                self._ahead = self._segment(dg)
            k, p = self._ahead.pop(0)
            self.tilt, self.strain = p.tilt[k].copy(), p.strain[k].copy()
            sides, tilts = jnp.full(self.B, self.side), jnp.asarray(self.tilt)
            x = p.x[k]
            idx = self.neighbors.build(x, sides, tilts)
            self._relax(MinimizeResult(jnp.asarray(x), idx, p.max_force[k], p.iterations[k], p.converged[k]), p.s[k])
            return
        cell = Cell(jnp.full(self.B, self.side), jnp.asarray(self.tilt), jnp.asarray(self.strain))
        cell, self.s = shear_cell(cell, self.s, dg)
        self.tilt, self.strain = np.asarray(cell.tilt), np.asarray(cell.strain)
        self._relax()

    def _segment(self, dg):
        """The steps from this one to the next checkpoint (or the end), each sample on its own
        host loop (:func:`jamjax.minimize.paths.shear_paths`); the same bits as step by step."""
        every = self.cfg["outputs"]["checkpoint_every"]
        steps = min(every - (self.step - 1) % every, self.n_steps - self.step + 1)
        threads = self.cfg["mechanics"]["threads"] or None
        p = shear_paths(
            self.minimizer, self.s, self.side, self.tilt, self.strain, dg, max(steps, 1), threads, self.stop_requested
        )
        return [(k, p) for k in range(len(p.tilt))]  # fewer after a Ctrl-C: the runner checkpoints there

    def _relax(self, res=None, s=None):
        """Observables and rows of the relaxed state: ``res`` (and its fractional positions ``s``)
        from a path, or a FIRE minimisation of the batch at the current s here."""
        me, B = self.cfg["mechanics"], self.B
        sides, tilts = jnp.full(B, self.side), jnp.asarray(self.tilt)
        if res is None:
            res = self.minimizer.minimize(to_cartesian(self.s, sides[:, None], tilts[:, None]), sides, tilts)
            s = to_fractional(res.x, sides[:, None], tilts[:, None])
        obs = batched_observables(res.x, self.minimizer.radii, box_matrix(sides, tilts), res.idx, me["contact_tol"])
        obs = {k: np.asarray(v) for k, v in obs.items()}
        self.s = jnp.asarray(s)
        jammed = obs["energy_per_particle"] > me["e_tol"]
        self.first_jam = np.where(np.isnan(self.first_jam) & jammed, self.strain, self.first_jam)
        self.jam_strain = np.where(jammed, np.where(np.isnan(self.jam_strain), self.strain, self.jam_strain), np.nan)
        self.n_failed += ~res.converged
        phi = float(np.sum(np.pi * self.radii**2) / self.side**2)
        self._rows = [
            dict(
                sample=b,
                step=self.step,
                strain=self.strain[b],
                tilt=self.tilt[b],
                phi=phi,
                energy_per_particle=obs["energy_per_particle"][b],
                pressure=obs["pressure"][b],
                shear_stress=obs["shear_stress"][b],
                z=obs["z"][b],
                z_nr=obs["z_nr"][b],
                n_contacts=int(obs["n_contacts"][b]),
                n_rattlers=int(obs["n_rattlers"][b]),
                max_force=res.max_force[b],
                iterations=int(res.iterations[b]),
                converged=bool(res.converged[b]),
                jammed=bool(jammed[b]),
            )
            for b in range(B)
        ]
        if self.moduli:
            from jamjax.elasticity import moduli

            m = moduli(
                res.x,
                self.radii,
                sides,
                tilts,
                jammed=jammed,
                pairs=res.idx,
                contact_tol=me["contact_tol"],
                e_tol=me["e_tol"],
            )
            self.moduli_unconverged += ~np.asarray(m["converged"], bool)
            for b, row in enumerate(self._rows):
                row.update(shear_modulus=float(m["shear_modulus"][b]), bulk_modulus=float(m["bulk_modulus"][b]))
        if self.rigidity:
            self._labels = []
            x = np.asarray(res.x)
            for b, row in enumerate(self._rows):
                box = np.asarray(box_matrix(self.side, self.tilt[b]))
                c = rigidity.Contacts(contact_tol=me["contact_tol"]).compute(x[b], self.radii, box)
                cols, labels = contact_rigidity(len(self.radii), box, c.pairs, c.branch, rule="frictionless", k=2, l=2)
                row.update({k: cols[k] for k in RIGIDITY_COLUMNS})
                self._labels.append(labels)

    def rows(self):
        return self._rows

    def trajectory(self):
        extra = {"cluster_label": ((len(self.radii),), "i4")} if self.rigidity else {}
        return dict(radii=self.radii, sides=np.full(self.B, self.side), extra=extra)

    def frame(self):
        sides, tilts = jnp.full(self.B, self.side), jnp.asarray(self.tilt)
        out = dict(
            strain=self.strain,
            tilt=self.tilt,
            positions=np.asarray(to_cartesian(self.s, sides[:, None], tilts[:, None])),
        )
        if self.rigidity:
            out["cluster_label"] = np.stack(self._labels)
        return out

    def checkpoint(self):
        nbr = {f"nbr_{k}": v for k, v in self.neighbors.state_dict().items()}
        return (
            dict(side=self.side, info=self.info),
            dict(
                s=np.asarray(self.s),
                tilt=self.tilt,
                strain=self.strain,
                jam_strain=self.jam_strain,
                first_jam=self.first_jam,
                **nbr,
            ),
        )

    def restore(self, meta, arr, out_dir):
        self.log(f"FIRE engine: {self.minimizer.engine} ({self.engine_reason})")
        self.s, self.tilt, self.strain = jnp.asarray(arr["s"]), arr["tilt"], arr["strain"]
        self.side, self.info = float(meta["side"]), meta["info"]
        self.jam_strain, self.first_jam = arr["jam_strain"], arr["first_jam"]
        self.neighbors.load_state_dict({k[4:]: v for k, v in arr.items() if k.startswith("nbr_")})
        self._ahead = []

    def summary(self):
        sy = self.cfg["system"]
        nan_none = lambda a: [None if np.isnan(v) else float(v) for v in a]  # noqa: E731
        return dict(
            samples=self.B,
            n=int(self.radii.shape[0]),
            phi=sy["phi"],
            final_strain=self.strain.tolist(),
            first_jamming_strain=nan_none(self.first_jam),
            jammed_since_strain=nan_none(self.jam_strain),
            unconverged_minimisations_this_session=self.n_failed.tolist(),
            engine=self.minimizer.engine,
            engine_reason=self.engine_reason,
            neighbor_mode=self.neighbors.mode,
            neighbor_builds=self.neighbors.stats.builds,
            neighbor_reallocations=self.neighbors.stats.reallocations,
            **self.info,
        )

    def problems(self):
        out = [
            (
                b,
                f"{n} minimisation(s) did not reach max|F| < {self.cfg['mechanics']['f_tol']:g} within "
                f"{self.cfg['mechanics']['max_iterations']} iterations (raise mechanics.max_iterations)",
                True,
            )
            for b, n in enumerate(self.n_failed)
            if n
        ]
        out += [
            (b, f"{n} moduli solve(s) (conjugate gradients) did not converge", False)
            for b, n in enumerate(self.moduli_unconverged)
            if n
        ]
        stop = self.cfg["protocol"]["stop_after_jammed"]
        if stop > 0:
            for b in range(self.B):
                if not self.strain[b] - self.jam_strain[b] >= stop - 1e-12:
                    first = (
                        "never jammed"
                        if np.isnan(self.first_jam[b])
                        else f"first jammed at strain {self.first_jam[b]:.4g} but not jammed for the last {stop:g}"
                    )
                    out.append(
                        (
                            b,
                            f"{first} at protocol.gamma_max = {self.cfg['protocol']['gamma_max']:g}: the stop "
                            "rule (every sample jammed for stop_after_jammed at once) was not met",
                            False,
                        )
                    )
        return out

    def finish(self, out_dir):
        """The figure, and the last state of every sample as ``final_sample<b>.data`` (LAMMPS)."""
        paths = []
        for b in range(self.B):
            pk = Packing(self.radii, self.side, np.asarray(self.s[b]), float(self.tilt[b]), float(self.strain[b]))
            paths.append(str(out_dir / f"final_sample{b}.data"))
            lammps_io.write_data(paths[-1], pk)
        out = {"final_data": paths}
        if self.cfg["outputs"]["plot"]:
            out["figure"] = str(_plot(out_dir, out_dir / "steps.csv"))
        return out


PROTOCOL = AQS


def run(scene, out_dir, *, resume: bool = False, overwrite: bool = False, progress: bool = True, log=print) -> dict:
    """Run an ``aqs`` scene into ``out_dir``; returns the summary dict (also in summary.json)."""
    return runner.run(AQS(scene, log), out_dir, resume=resume, overwrite=overwrite, progress=progress)
