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
from protocols import prepare
from protocols.aqs_schema import (  # noqa: F401  (SCHEMA: the registry reads it here)
    COLUMNS,
    MODULI_COLUMNS,
    RIGIDITY_COLUMNS,
    SCHEMA,
    _check,
    _check_box,
)
from protocols.framework import runner
from protocols.framework.runner import Protocol
from protocols.rigidity_steps import contact_rigidity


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
    for b in np.flatnonzero(jr.phi_j <= phi):
        log(f"note: sample {b} starts jammed (phi_j = {jr.phi_j[b]:.5f} <= phi = {phi}; summary.json starts_jammed)")
    return jnp.asarray(jr.s), box_side(radii, phi), 0.0, info


def _plot(out_dir: pathlib.Path, table_path: pathlib.Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    from protocols.framework.outputs import read_steps

    d = read_steps(table_path)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    for b in np.unique(d["sample"]):
        k = d["sample"] == b
        axes[0].plot(d["strain"][k], d["pressure"][k], label=f"sample {int(b)}")
        axes[1].plot(d["strain"][k], d["z_nr"][k])
    # units: energy eps (the harmonic repulsion), length d (the small diameter): a 2D stress in eps / d^2
    axes[0].set(
        xlabel="strain $\\gamma$", ylabel="pressure $P$ ($\\epsilon/d^2$)", yscale="symlog", title="AQS, frictionless"
    )
    axes[0].set_yscale("symlog", linthresh=1e-7)
    axes[1].axhline(4.0, color="k", lw=0.8, ls="--", label="isostatic $Z_{NR}$ = 4")
    axes[1].set(xlabel="strain $\\gamma$", ylabel="$Z_{NR}$ (contacts per non-rattler)", title="coordination")
    axes[0].legend(fontsize=7)
    axes[1].legend(fontsize=7, loc="center right")
    for ax in axes:
        ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(6))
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
        cell = Cell(np.full(self.B, self.side), np.asarray(self.tilt), np.asarray(self.strain))
        cell, self.s = shear_cell(cell, np.asarray(self.s), dg, xp=np)  # the arithmetic of the paths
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
        if res is None:  # the cell arithmetic in NumPy, as the paths (jamjax.minimize.paths)
            side_b, tilt_b = np.full((B, 1), self.side), np.asarray(self.tilt)[:, None]
            res = self.minimizer.minimize(to_cartesian(np.asarray(self.s), side_b, tilt_b, xp=np), sides, tilts)
            s = to_fractional(res.x, side_b, tilt_b, xp=np)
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
