"""``dem-run``: plain frictional DEM for a number of steps, saving every ``save_every`` steps.

Starts from a LAMMPS data file (``[initial] lammps_data``, relative to the scene file; every
sample starts from it) or from random overlapped positions at ``phi`` (seed + sample index)
relaxed for ``system.relax_steps`` steps of frictionless DEM with the scene's damping and then
set at rest. Writes ``steps.csv``, ``trajectory.h5`` (with velocities and omega),
``dump_sample{S}.lammpstrj`` (LAMMPS text dumps, if ``outputs.dumps``); the ``status`` column of
steps.csv holds the status bits of :mod:`jamjax.dem` (0 = ok, 1 overflow, 2 lost contact, 4 non-finite), ``summary.json`` and a
checkpoint every ``checkpoint_every`` steps from which ``resume=True`` continues bit for bit.
"""
from __future__ import annotations

import dataclasses
import pathlib
import time

import jax
import numpy as np

from jamjax import dem, lammps_io, packing
from jamjax.errors import InputError
from protocols.outputs import StepsTable, TrajectoryFile, load_checkpoint, save_checkpoint, write_summary
from protocols.scene import Field

SCHEMA = {
    "system": {
        "n": Field(int, 256, lo=2, doc="number of disks (ignored with lammps_data)"),
        "phi": Field(float, 0.81, lo=0.0, hi=1.0, lo_open=True, hi_open=True, doc="packing fraction"),
        "samples": Field(int, 1, lo=1, doc="independent samples run as one batch"),
        "seed": Field(int, 0, doc="seed of sample 0 (sample s uses seed + s)"),
        "relax_steps": Field(int, 200, lo=0, doc="frictionless DEM steps relaxing random positions"),
    },
    "initial": {
        "lammps_data": Field(str, "", doc="LAMMPS data file (atom_style sphere), relative to the scene"),
    },
    "dem": {
        "kn": Field(float, 2.0, lo=0.0, lo_open=True, doc="normal stiffness"),
        "kt": Field(float, 2.0, lo=0.0, doc="tangential stiffness"),
        "gn": Field(float, 3.0, lo=0.0, doc="normal damping rate"),
        "gt": Field(float, 1.5, lo=0.0, doc="tangential damping rate (LAMMPS NULL = gn/2)"),
        "mu": Field(float, 1.0, lo=0.0, doc="Coulomb friction coefficient"),
        "eta": Field(float, 3.0, lo=0.0, doc="global viscous drag F -= eta v"),
        "dt": Field(float, 0.0, lo=0.0, doc="time step; 0 = t_c / 50"),
        "skin": Field(float, 0.3, lo=0.0, lo_open=True, doc="neighbour skin"),
        "frictional": Field(bool, True, doc="carry rotations and tangential history"),
    },
    "protocol": {
        "steps": Field(int, 1000, lo=0, doc="time steps to run"),
        "save_every": Field(int, 100, lo=1, doc="steps between saved frames"),
        "checkpoint_every": Field(int, 1000, lo=1, doc="steps between checkpoints (a multiple of save_every)"),
    },
    "outputs": {
        "dumps": Field(bool, True, doc="write LAMMPS text dumps, one file per sample"),
    },
}

COLUMNS = ["sample", "step", "time", "kinetic_energy", "rotational_energy", "n_contacts", "z",
           "max_force", "status"]


def _params(cfg) -> dem.DEMParams:
    d = cfg["dem"]
    return dem.DEMParams(kn=d["kn"], kt=d["kt"], gn=d["gn"], gt=d["gt"], mu=d["mu"], eta=d["eta"],
                         dt=d["dt"], frictional=d["frictional"], skin=d["skin"])


def initial_states(scene, params: dem.DEMParams, capacity=None, cell_capacity=None):
    """(simulator, batched initial state) of the scene."""
    cfg = scene.config
    samples = cfg["system"]["samples"]
    path = cfg["initial"]["lammps_data"]
    if path:
        f = pathlib.Path(path)
        f = f if f.is_absolute() else scene.directory / f
        if not f.exists():
            raise InputError(f"initial.lammps_data = {path!r}: file {str(f)!r} does not exist")
        d = lammps_io.read_data(f)
        pk = d.packing
        sim = dem.simulator(pk.radii, pk.side, params, capacity=capacity, cell_capacity=cell_capacity)
        st = sim.init(pk.positions, tilt=pk.tilt, velocity=d.velocities, strain=pk.strain,
                      omega=d.omega if params.frictional else None)
        return sim, dem.stack([st] * samples)
    n, phi, seed = cfg["system"]["n"], cfg["system"]["phi"], cfg["system"]["seed"]
    packs = [packing.random_packing(n, phi, seed=seed + s) for s in range(samples)]
    radii, side = packs[0].radii, packs[0].side
    sim = dem.simulator(radii, side, params, capacity=capacity, cell_capacity=cell_capacity)
    relax_steps = cfg["system"]["relax_steps"]
    positions = np.stack([p.positions for p in packs])
    if relax_steps:
        soft = dem.simulator(radii, side, dataclasses.replace(params, frictional=False))
        relaxed = soft.run(dem.stack([soft.init(s) for s in positions]), relax_steps)
        positions = np.asarray(relaxed.position)
    return sim, dem.stack([sim.init(s) for s in positions])


def _rows(sim, states, step):
    diag = [sim.diagnostics(s) for s in dem.unstack(states)]
    st = np.asarray(states.status)
    return [{"sample": b, "step": step, "time": step * sim.dt, "kinetic_energy": float(d.kinetic_energy),
             "rotational_energy": float(d.rotational_energy), "n_contacts": int(d.n_contacts), "z": float(d.z),
             "max_force": float(d.max_force), "status": int(st[b])} for b, d in enumerate(diag)]


def _save_frame(out_dir, sim, states, step, traj, dumps: bool):
    pos = np.asarray(states.cartesian())
    v = np.asarray(states.velocity)
    w = np.zeros(v.shape[:2]) if states.omega is None else np.asarray(states.omega)
    traj.append(step, np.asarray(states.strain), np.asarray(states.tilt), pos, velocities=v, omega=w)
    if dumps:
        f = np.asarray(states.force)
        for b in range(pos.shape[0]):
            pk = packing.Packing(sim.radii, float(states.side[b]), np.asarray(states.position[b]),
                                 float(states.tilt[b]), float(states.strain[b]))
            lammps_io.write_dump(out_dir / f"dump_sample{b}.lammpstrj", step, pk, v[b], w[b], f[b])


def run(scene, out_dir: pathlib.Path, *, resume: bool = False, progress: bool = True) -> dict:
    """Run a ``dem-run`` scene into ``out_dir``; returns the summary dict."""
    cfg = scene.config
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    pc = cfg["protocol"]
    steps, save_every, ck_every = pc["steps"], pc["save_every"], pc["checkpoint_every"]
    if ck_every % save_every:
        raise InputError(f"protocol.checkpoint_every = {ck_every} is not a multiple of protocol.save_every = "
                         f"{save_every}; choose checkpoint_every = k * save_every")
    dumps = cfg["outputs"]["dumps"]
    params = _params(cfg)
    ck_path = out_dir / "checkpoint.npz"
    t0 = time.time()
    if resume and ck_path.exists():
        meta, arrays = load_checkpoint(ck_path)
        sim, template = initial_states(scene, params, capacity=meta["capacity"], cell_capacity=meta["cell_capacity"] or None)
        leaves, treedef = jax.tree_util.tree_flatten(template)
        states = jax.tree_util.tree_unflatten(treedef, [jax.numpy.asarray(arrays[f"leaf{i}"]) for i in range(len(leaves))])
        step = int(meta["step"])
        table = StepsTable(out_dir / "steps.csv", COLUMNS, keep_rows=meta["rows"])
        traj = TrajectoryFile(out_dir / "trajectory.h5", sim.radii, np.asarray(states.side), scene.source,
                              extra={"velocities": (sim.radii.shape[0], 2), "omega": (sim.radii.shape[0],)},
                              keep_frames=meta["frames"])
        for b, size in enumerate(meta.get("dump_sizes", [])):
            with open(out_dir / f"dump_sample{b}.lammpstrj", "r+") as fh:
                fh.truncate(size)
    else:
        sim, states = initial_states(scene, params)
        step = 0
        n = sim.radii.shape[0]
        table = StepsTable(out_dir / "steps.csv", COLUMNS)
        traj = TrajectoryFile(out_dir / "trajectory.h5", sim.radii, np.asarray(states.side), scene.source,
                              extra={"velocities": (n, 2), "omega": (n,)})
        if dumps:
            for b in range(states.step.shape[0]):
                (out_dir / f"dump_sample{b}.lammpstrj").write_text("")
        table.append(_rows(sim, states, 0))
        _save_frame(out_dir, sim, states, 0, traj, dumps)

    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=steps, initial=step, desc="dem-run", unit="step")
    while step < steps:
        m = min(save_every, steps - step)
        states = sim.run(states, m)
        step += m
        table.append(_rows(sim, states, step))
        _save_frame(out_dir, sim, states, step, traj, dumps)
        if bar is not None:
            bar.update(m)
        if step % ck_every == 0 or step == steps:
            leaves = jax.tree_util.tree_leaves(states)
            sizes = [(out_dir / f"dump_sample{b}.lammpstrj").stat().st_size for b in range(states.step.shape[0])] if dumps else []
            save_checkpoint(ck_path, {"step": step, "rows": table.n_rows, "frames": traj.n_frames,
                                      "capacity": int(states.contacts.capacity),
                                      "cell_capacity": int(_cell_capacity(sim)), "dump_sizes": sizes},
                            **{f"leaf{i}": np.asarray(a) for i, a in enumerate(leaves)})
    if bar is not None:
        bar.close()
    status = [dem.status_text(s) for s in np.asarray(states.status)]
    summary = {
        "protocol": "dem-run", "steps": step, "samples": int(states.step.shape[0]), "n": int(sim.radii.shape[0]),
        "dt": sim.dt, "time": step * sim.dt, "status": status, "all_ok": all(s == "ok" for s in status),
        "wall_seconds_this_call": time.time() - t0, "contact_capacity": int(states.contacts.capacity),
        "params": dataclasses.asdict(params),
    }
    write_summary(out_dir / "summary.json", summary)
    return summary


def _cell_capacity(sim) -> int:
    return sim.capacities["cell"]
