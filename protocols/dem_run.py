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

import jax
import numpy as np

from jamjax import dem, lammps_io, packing
from jamjax.errors import InputError
from protocols.framework import runner
from protocols.framework.runner import Protocol
from protocols.framework.schema import Field

DT_DEFAULT = 0.0373  # t_c / 50 of the paper's parameters


SCHEMA = {
    "system": {
        "n": Field(int, 256, lo=2, doc="number of disks (ignored with lammps_data)"),
        "phi": Field(float, 0.81, lo=0.0, hi=1.0, lo_open=True, hi_open=True, doc="packing fraction"),
        "samples": Field(int, 1, lo=1, doc="independent samples run as one batch"),
        "seed": Field(int, 0, lo=0, doc="seed of sample 0 (sample s uses seed + s)"),
        "relax_steps": Field(int, 200, lo=0, doc="frictionless DEM steps relaxing random positions"),
    },
    "initial": {
        "lammps_data": Field(str, "", doc="LAMMPS data file (atom_style sphere), relative to the scene"),
    },
    "mechanics": {
        "kn": Field(float, 2.0, lo=0.0, lo_open=True, doc="normal stiffness"),
        "kt": Field(float, 2.0, lo=0.0, doc="tangential stiffness"),
        "gn": Field(float, 3.0, lo=0.0, doc="normal damping rate"),
        "gt": Field(float, 1.5, lo=0.0, doc="tangential damping rate (LAMMPS NULL = gn/2)"),
        "mu": Field(float, 1.0, lo=0.0, doc="Coulomb friction coefficient"),
        "eta": Field(float, 3.0, lo=0.0, doc="global viscous drag F -= eta v"),
        "dt": Field(float, 0.0, lo=0.0, doc="time step; 0 = t_c / 50"),
        "skin": Field(float, 0.3, lo=0.0, lo_open=True, doc="neighbour skin"),
        "frictional": Field(bool, True, doc="carry rotations and tangential history"),
        "engine": Field(
            str,
            "auto",
            choices=("auto", "numba", "jax"),
            doc="what runs the time loop: numba kernels (CPU) or the jitted JAX step; auto = numba on a CPU",
        ),
        "threads": Field(
            int,
            0,
            lo=0,
            doc="numba engine: threads for the samples of a batch, or for each sample split over them when the batch is smaller (0 = every core)",
        ),
    },
    "protocol": {
        "steps": Field(int, 1000, lo=0, doc="time steps to run"),
    },
    "outputs": {
        "save_every": Field(int, 100, lo=1, doc="time steps between saved frames (and steps.csv rows)"),
        "checkpoint_every": Field(int, 1000, lo=1, doc="time steps between checkpoints (a multiple of save_every)"),
        "dumps": Field(bool, True, doc="write LAMMPS text dumps, one file per sample"),
    },
}

COLUMNS = ["sample", "step", "time", "kinetic_energy", "rotational_energy", "n_contacts", "z", "max_force", "status"]


def dem_params(cfg) -> dem.DEMParams:
    """The DEM parameters of a scene's ``[mechanics]`` (the setup every DEM protocol shares)."""
    d = cfg["mechanics"]
    return dem.DEMParams(
        kn=d["kn"],
        kt=d["kt"],
        gn=d["gn"],
        gt=d["gt"],
        mu=d["mu"],
        eta=d["eta"],
        dt=d["dt"],
        frictional=d["frictional"],
        skin=d["skin"],
    )


def engine_options(cfg) -> dict:
    """``engine`` and ``threads`` arguments of :func:`jamjax.dem.simulator` from ``[mechanics]``."""
    me = cfg["mechanics"]
    return dict(engine=me["engine"], threads=me["threads"] or None)


def initial_states(scene, params: dem.DEMParams, capacity=None, cell_capacity=None, pair_capacity=None):
    """(simulator, batched initial state) of the scene."""
    cfg = scene.config
    eng = engine_options(cfg)
    samples = cfg["system"]["samples"]
    f = scene.data_file()
    if f is not None:
        d = lammps_io.read_data(f)
        pk = d.packing
        sim = dem.simulator(
            pk.radii,
            pk.side,
            params,
            capacity=capacity,
            cell_capacity=cell_capacity,
            pair_capacity=pair_capacity,
            **eng,
        )
        st = sim.init(
            pk.positions,
            tilt=pk.tilt,
            velocity=d.velocities,
            strain=pk.strain,
            omega=d.omega if params.frictional else None,
        )
        return sim, dem.stack([st] * samples)
    n, phi, seed = cfg["system"]["n"], cfg["system"]["phi"], cfg["system"]["seed"]
    packs = [packing.ordered(packing.random_packing(n, phi, seed=seed + s)) for s in range(samples)]
    radii, side = packs[0].radii, packs[0].side
    sim = dem.simulator(
        radii, side, params, capacity=capacity, cell_capacity=cell_capacity, pair_capacity=pair_capacity, **eng
    )
    relax_steps = cfg["system"]["relax_steps"]
    positions = np.stack([p.positions for p in packs])
    if relax_steps:
        soft = dem.simulator(radii, side, dataclasses.replace(params, frictional=False), **eng)
        relaxed = soft.run(dem.stack([soft.init(s) for s in positions]), relax_steps)
        positions = np.asarray(relaxed.position)
    return sim, dem.stack([sim.init(s) for s in positions])


def _rows(sim, states, step):
    diag = [sim.diagnostics(s) for s in dem.unstack(states)]
    st = np.asarray(states.status)
    return [
        {
            "sample": b,
            "step": step,
            "time": step * sim.dt,
            "kinetic_energy": float(d.kinetic_energy),
            "rotational_energy": float(d.rotational_energy),
            "n_contacts": int(d.n_contacts),
            "z": float(d.z),
            "max_force": float(d.max_force),
            "status": int(st[b]),
        }
        for b, d in enumerate(diag)
    ]


def checkpoint_states(states) -> dict:
    """The arrays of a batched DEM state for a checkpoint (leaf order of the pytree)."""
    return {f"leaf{i}": np.asarray(a) for i, a in enumerate(jax.tree_util.tree_leaves(states))}


def restore_states(template, arrays: dict):
    """A batched DEM state like ``template`` with the leaves of :func:`checkpoint_states`."""
    leaves, treedef = jax.tree_util.tree_flatten(template)
    return jax.tree_util.tree_unflatten(treedef, [jax.numpy.asarray(arrays[f"leaf{i}"]) for i in range(len(leaves))])


def write_final_data(out_dir, radii, states) -> list[str]:
    """The last state of every sample as a LAMMPS data file ``final_sample<b>.data`` (positions in
    the tilted cell, velocities and spins): a start for LAMMPS or for another jamjax scene."""
    paths = []
    v = np.asarray(states.velocity)
    w = np.zeros(v.shape[:2]) if states.omega is None else np.asarray(states.omega)
    for b in range(v.shape[0]):
        pk = packing.Packing(
            radii, float(states.side[b]), np.asarray(states.position[b]), float(states.tilt[b]), float(states.strain[b])
        )
        path = pathlib.Path(out_dir) / f"final_sample{b}.data"
        lammps_io.write_data(path, pk, v[b], w[b])
        paths.append(str(path))
    return paths


class DEMRun(Protocol):
    """The ``dem-run`` protocol on the runner: one unit is ``outputs.save_every`` time steps."""

    kind = "dem-run"
    columns = COLUMNS
    extendable = Protocol.extendable | {"protocol.steps"}

    def __init__(self, scene, log=print):
        super().__init__(scene, log)
        oc = self.cfg["outputs"]
        if oc["checkpoint_every"] % oc["save_every"]:
            raise InputError(
                f"{scene.name('outputs', 'checkpoint_every')} = {oc['checkpoint_every']} is not a multiple of "
                f"{scene.name('outputs', 'save_every')} = {oc['save_every']}; choose checkpoint_every = k * save_every"
            )
        self.params = dem_params(self.cfg)
        self.steps = self.cfg["protocol"]["steps"]
        self.dumps = oc["dumps"]

    @property
    def total(self):
        return self.steps

    @property
    def done(self):
        return self.step >= self.steps

    def _dump(self, b):
        return self.out_dir / f"dump_sample{b}.lammpstrj"

    def start(self, out_dir):
        self.out_dir = out_dir
        self.sim, self.states = initial_states(self.scene, self.params)
        self.log(f"engine: {self.sim.engine} ({self.sim.engine_reason})")
        if self.dumps:
            for b in range(self.states.step.shape[0]):
                self._dump(b).write_text("")

    def advance(self):
        m = min(self.cfg["outputs"]["save_every"], self.steps - self.step)
        self.states = self.sim.run(self.states, m)
        self.step += m

    def rows(self):
        return _rows(self.sim, self.states, self.step)

    def trajectory(self):
        n = self.sim.radii.shape[0]
        return dict(
            radii=self.sim.radii, sides=np.asarray(self.states.side), extra={"velocities": (n, 2), "omega": (n,)}
        )

    def frame(self):
        states, sim = self.states, self.sim
        pos = np.asarray(states.cartesian())
        v = np.asarray(states.velocity)
        w = np.zeros(v.shape[:2]) if states.omega is None else np.asarray(states.omega)
        if self.dumps:
            f = np.asarray(states.force)
            for b in range(pos.shape[0]):
                pk = packing.Packing(
                    sim.radii,
                    float(states.side[b]),
                    np.asarray(states.position[b]),
                    float(states.tilt[b]),
                    float(states.strain[b]),
                )
                lammps_io.write_dump(self._dump(b), self.step, pk, v[b], w[b], f[b])
        return dict(
            strain=np.asarray(states.strain), tilt=np.asarray(states.tilt), positions=pos, velocities=v, omega=w
        )

    def checkpoint(self):
        sizes = [self._dump(b).stat().st_size for b in range(self.states.step.shape[0])] if self.dumps else []
        return dict(capacities=self.sim.capacities.as_dict(), dump_sizes=sizes), checkpoint_states(self.states)

    def restore(self, meta, arrays, out_dir):
        self.out_dir = out_dir
        caps = meta["capacities"]
        self.sim, template = initial_states(
            self.scene,
            self.params,
            capacity=caps["K"],
            cell_capacity=caps["cell"] or None,
            pair_capacity=caps["P"] or None,
        )
        self.log(f"engine: {self.sim.engine} ({self.sim.engine_reason})")
        self.states = restore_states(template, arrays)
        for b, size in enumerate(meta["dump_sizes"]):
            with open(self._dump(b), "r+") as fh:
                fh.truncate(size)

    def summary(self):
        status = [dem.status_text(s) for s in np.asarray(self.states.status)]
        return {
            "steps": self.step,
            "samples": int(self.states.step.shape[0]),
            "n": int(self.sim.radii.shape[0]),
            "dt": self.sim.dt,
            "engine": self.sim.engine,
            "engine_reason": self.sim.engine_reason,
            "time": self.step * self.sim.dt,
            "status": status,
            "all_ok": all(s == "ok" for s in status),
            "contact_capacity": int(self.states.contacts.capacity),
            "params": dataclasses.asdict(self.params),
        }

    def finish(self, out_dir):
        return {"final_data": write_final_data(out_dir, self.sim.radii, self.states)}

    def problems(self):
        return [
            (b, f"state {dem.status_text(s)} (positions, velocities or forces not finite) at step <= {self.step}", True)
            for b, s in enumerate(np.asarray(self.states.status))
            if s
        ]


PROTOCOL = DEMRun


def run(
    scene, out_dir: pathlib.Path, *, resume: bool = False, overwrite: bool = False, progress: bool = True, log=print
) -> dict:
    """Run a ``dem-run`` scene into ``out_dir``; returns the summary dict."""
    return runner.run(DEMRun(scene, log), out_dir, resume=resume, overwrite=overwrite, progress=progress)
