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
import time

import jax.numpy as jnp
import numpy as np

from jamjax import lammps_io
from jamjax.cell import Cell, box_matrix, shear_cell, to_cartesian, to_fractional
from jamjax.errors import InputError
from jamjax.minimize import Minimizer
from jamjax.neighbors import NeighborManager
from jamjax.observables import batched_observables
from jamjax.packing import bidisperse_radii, box_side, random_packing
from protocols import prepare
from protocols.outputs import StepsTable, TrajectoryFile, load_checkpoint, save_checkpoint, versions, write_summary
from protocols.scene import Field

_pos = dict(lo=0.0, lo_open=True)
_frac = dict(lo=0.0, hi=1.0, lo_open=True, hi_open=True)

SCHEMA = {
    "system": {
        "n": Field(int, 128, lo=2, doc="number of disks, 50:50 small (d = 1) and large"),
        "ratio": Field(float, 1.4, **_pos, doc="diameter ratio large / small"),
        "phi": Field(float, 0.845, **_frac, doc="packing fraction of the sheared state"),
        "samples": Field(int, 4, lo=1, doc="independent samples, run as one vmapped batch"),
        "seed": Field(int, 0, doc="sample b starts from random positions with seed + b"),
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
    },
    "protocol": {
        "dg": Field(float, 1e-3, **_pos, doc="strain step"),
        "gamma_max": Field(float, 0.5, **_pos, doc="largest strain"),
        "stop_after_jammed": Field(float, 0.0, lo=0.0, doc="stop once all samples are jammed for this strain (0: run to gamma_max)"),
    },
    "outputs": {
        "save_every": Field(int, 10, lo=1, doc="steps between trajectory frames"),
        "checkpoint_every": Field(int, 20, lo=1, doc="steps between checkpoints"),
        "plot": Field(bool, True, doc="write pressure_vs_strain.png"),
    },
}

COLUMNS = ["sample", "step", "strain", "tilt", "phi", "energy_per_particle", "pressure", "shear_stress",
           "z", "z_nr", "n_contacts", "n_rattlers", "max_force", "iterations", "converged", "jammed"]


def _check(cfg):
    p, m = cfg["protocol"], cfg["mechanics"]
    if p["dg"] > 0.05:
        raise InputError(f"protocol.dg = {p['dg']}: a strain step above 0.05 is not quasistatic; use dg <= 0.05")
    if m["contact_tol"] < 10 * m["f_tol"]:
        raise InputError(
            f"mechanics.contact_tol = {m['contact_tol']:g} is within 10x of mechanics.f_tol = {m['f_tol']:g}: "
            "residual overlaps of unjammed states (~f_tol) would count as contacts; raise contact_tol or lower f_tol"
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
            raise InputError(f"{path}: its {data.packing.n} radii differ from system.n/system.ratio; "
                             "set system.n and system.ratio to match the file")
        s = np.broadcast_to(data.packing.positions, (B,) + data.packing.positions.shape).copy()
        info["start"] = f"lammps_data {path}"
        return jnp.asarray(s), data.packing.side, data.packing.tilt, info
    s0 = jnp.stack([random_packing(sy["n"], pr["search_phi_start"], seed=sy["seed"] + b, ratio=sy["ratio"]).positions
                    for b in range(B)])
    if pr["anneal"] and pr["anneal_steps"] > 0:
        log(f"annealing {B} samples: {pr['anneal_steps']} Brownian steps at phi = {pr['anneal_phi']}, T = {pr['anneal_temperature']}")
        s0 = prepare.anneal_at(s0, radii, pr["anneal_phi"], pr["anneal_temperature"], pr["anneal_steps"],
                               seed=sy["seed"], dt=pr["anneal_dt"], neighbors=minimizer.neighbors)
    log("O'Hern jamming search")
    jr = prepare.jamming_search(minimizer, s0, radii, pr["search_phi_start"], pr["search_dphi"],
                                pr["search_dphi_min"], cfg["mechanics"]["e_tol"])
    info.update(phi_j=jr.phi_j.tolist(), search_converged=jr.converged.tolist(),
                starts_jammed=(jr.phi_j <= phi).tolist(), start="random" + (" + anneal" if pr["anneal"] else ""))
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


def run(scene, out_dir, *, resume: bool = False, progress: bool = True, log=print) -> dict:
    """Run an ``aqs`` scene into ``out_dir``; returns the summary dict (also in summary.json)."""
    from tqdm import tqdm

    cfg = scene.config
    _check(cfg)
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sy, me, pc, oc = cfg["system"], cfg["mechanics"], cfg["protocol"], cfg["outputs"]
    radii = bidisperse_radii(sy["n"], sy["ratio"])
    B, N = sy["samples"], radii.shape[0]
    neighbors = NeighborManager(radii, skin=me["skin"], mode=me["neighbor"])
    minimizer = Minimizer(radii, me["f_tol"], me["max_iterations"], neighbors)
    n_steps = int(np.floor(pc["gamma_max"] / pc["dg"] + 1e-9))
    ck_path = out_dir / "checkpoint.npz"
    t_start = time.time()

    if resume and ck_path.exists():
        meta, arr = load_checkpoint(ck_path)
        if meta["scene"] != scene.to_toml():
            raise InputError(f"{ck_path}: written by a different scene; run without --resume or use that scene")
        s, tilt, strain = jnp.asarray(arr["s"]), arr["tilt"], arr["strain"]
        side = float(meta["side"])
        info, step0 = meta["info"], meta["step"] + 1
        jam_strain, first_jam = arr["jam_strain"], arr["first_jam"]
        neighbors.load_state_dict({k[4:]: v for k, v in arr.items() if k.startswith("nbr_")})
        table = StepsTable(out_dir / "steps.csv", COLUMNS, keep_rows=meta["rows"])
        traj = TrajectoryFile(out_dir / "trajectory.h5", radii, np.full(B, side), scene.source, keep_frames=meta["frames"])
        log(f"resuming at step {step0} from {ck_path}")
    else:
        s, side, tilt0, info = _prepared(cfg, scene.directory, minimizer, radii, log)
        tilt = np.full(B, float(tilt0))
        strain = tilt.copy()
        jam_strain = np.full(B, np.nan)  # strain since which the sample has been jammed without a break
        first_jam = np.full(B, np.nan)
        table = StepsTable(out_dir / "steps.csv", COLUMNS)
        traj = TrajectoryFile(out_dir / "trajectory.h5", radii, np.full(B, side), scene.source)
        step0 = 0

    sides = jnp.full(B, side)
    n_failed = np.zeros(B, int)
    last_step = step0 - 1
    bar = tqdm(total=n_steps + 1, initial=step0, disable=not progress, desc="AQS", unit="step")
    for step in range(step0, n_steps + 1):
        if step > 0:
            cell, s = shear_cell(Cell(sides, jnp.asarray(tilt), jnp.asarray(strain)), s, pc["dg"])
            tilt, strain = np.asarray(cell.tilt), np.asarray(cell.strain)
        tilts = jnp.asarray(tilt)
        x = to_cartesian(s, sides[:, None], tilts[:, None])
        res = minimizer.minimize(x, sides, tilts)
        obs = batched_observables(res.x, minimizer.radii, box_matrix(sides, tilts), res.idx, me["contact_tol"])
        obs = {k: np.asarray(v) for k, v in obs.items()}
        s = to_fractional(res.x, sides[:, None], tilts[:, None])
        jammed = obs["energy_per_particle"] > me["e_tol"]
        first_jam = np.where(np.isnan(first_jam) & jammed, strain, first_jam)
        jam_strain = np.where(jammed, np.where(np.isnan(jam_strain), strain, jam_strain), np.nan)
        n_failed += ~res.converged
        table.append(dict(sample=b, step=step, strain=strain[b], tilt=tilt[b], phi=float(np.sum(np.pi * radii**2) / side**2),
                          energy_per_particle=obs["energy_per_particle"][b], pressure=obs["pressure"][b],
                          shear_stress=obs["shear_stress"][b], z=obs["z"][b], z_nr=obs["z_nr"][b],
                          n_contacts=int(obs["n_contacts"][b]), n_rattlers=int(obs["n_rattlers"][b]),
                          max_force=res.max_force[b], iterations=int(res.iterations[b]),
                          converged=bool(res.converged[b]), jammed=bool(jammed[b])) for b in range(B))
        done = step == n_steps or (pc["stop_after_jammed"] > 0 and np.all(strain - jam_strain >= pc["stop_after_jammed"] - 1e-12))
        if step % oc["save_every"] == 0 or done:
            traj.append(step, strain, tilt, np.asarray(to_cartesian(s, sides[:, None], tilts[:, None])))
        if (step % oc["checkpoint_every"] == 0 and step > 0) or done:
            nbr = {f"nbr_{k}": v for k, v in neighbors.state_dict().items()}
            save_checkpoint(ck_path, dict(scene=scene.to_toml(), side=side, info=info, step=step, rows=table.n_rows,
                                          frames=traj.n_frames),
                            s=np.asarray(s), tilt=tilt, strain=strain, jam_strain=jam_strain, first_jam=first_jam, **nbr)
        bar.update(1)
        bar.set_postfix(strain=f"{strain[0]:.4f}", z_nr=f"{obs['z_nr'].mean():.3f}", jammed=int(jammed.sum()))
        last_step = step
        if done:
            break
    bar.close()

    summary = dict(scene=scene.config["scene"]["name"], protocol="aqs", samples=B, n=N, phi=sy["phi"],
                   last_step=last_step, final_strain=np.asarray(strain).tolist(),
                   first_jamming_strain=[None if np.isnan(v) else float(v) for v in first_jam],
                   jammed_since_strain=[None if np.isnan(v) else float(v) for v in jam_strain],
                   unconverged_minimisations_this_session=n_failed.tolist(), neighbor_mode=neighbors.mode,
                   neighbor_builds=neighbors.stats.builds, neighbor_reallocations=neighbors.stats.reallocations,
                   wall_seconds_this_session=time.time() - t_start, versions=versions(), **info)
    if oc["plot"]:
        summary["figure"] = str(_plot(out_dir, out_dir / "steps.csv"))
    write_summary(out_dir / "summary.json", summary)
    return summary
