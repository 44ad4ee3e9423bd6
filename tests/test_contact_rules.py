"""The analysis' contact rules (one definition each: ``rigidity.mobilized``, ``rigidity.force_carrying``)
on hand-built contacts, and the saved contact forces of a frictional run: signed, complete enough to
give back, from trajectory.h5 alone, the run's stress, net forces and torques."""

import argparse
import json

import h5py
import numpy as np
import pytest

import jamjax  # noqa: F401
import rigidity
from protocols import frictional_shear as fs
from protocols.commands import rigidity as cli_rigidity
from protocols.framework import runner, scene
from protocols.framework.outputs import read_steps
from protocols.rigidity_steps import contact_rigidity


def test_mobilized_at_both_tolerances():
    # |f_t| / |f_n| = 0.97 for mu = 1: sliding within delta_m = 0.05, sticking at delta_m = 1e-12
    fn, ft = np.array([2.0, 2.0, 1.0, 0.0]), np.array([1.94, -2.0 * (1 - 1e-13), 0.5, 0.0])
    assert rigidity.mobilized(fn, ft, 1.0).tolist() == [False, True, False, True]
    assert rigidity.mobilized(fn, ft, 1.0, delta_m=0.05).tolist() == [True, True, False, True]
    # the sign of either force does not matter
    assert rigidity.mobilized(-fn, -ft, 1.0, delta_m=0.05).tolist() == [True, True, False, True]
    c = rigidity.Contacts(mu=1.0, delta_m=0.05).compute(
        np.zeros((5, 2)), np.full(5, 0.5), None, [[0, 1], [1, 2], [2, 3], [3, 4]], fn, ft
    )
    assert c.mobilized.tolist() == [True, True, False, True]


def test_force_threshold_on_a_hand_built_network():
    # a triangle 0-1-2 carrying force; particle 3 touches 1 with a force and 2 with f_n = 1e-14 (a
    # touching pair with no force): with the threshold it keeps one contact and is a rattler
    box = np.diag([10.0, 10.0])
    pairs = np.array([[0, 1], [1, 2], [0, 2], [1, 3], [2, 3]])
    branch = np.array([[1.0, 0.0], [-0.5, 0.9], [0.5, 0.9], [0.5, 0.9], [0.0, 1.0]])
    fn = np.array([1.0, 1.0, 1.0, 1.0, 1e-14])
    ft = np.zeros(5)
    assert rigidity.force_carrying(fn, 1e-6).tolist() == [True, True, True, True, False]
    assert rigidity.force_carrying(fn, 0.0).all()
    kept, _ = contact_rigidity(
        4, box, pairs, branch, f_n=fn, f_t=ft, mu=1.0, rule="frictional", k=3, l=2, force_threshold=1e-6
    )
    geometric, _ = contact_rigidity(4, box, pairs, branch, f_n=fn, f_t=ft, mu=1.0, rule="frictional", k=3, l=2)
    assert kept["n_contacts"] == 4 and kept["n_weak_contacts"] == 1 and kept["n_rattlers"] == 1
    assert geometric["n_contacts"] == 5 and geometric["n_weak_contacts"] == 0 and geometric["n_rattlers"] == 0
    assert kept["z"] == pytest.approx(2.0) and kept["z_nr"] == pytest.approx(2.0)
    assert geometric["z_nr"] == pytest.approx(2.5)
    # the same rule in rigidity.analyse and in rigidity.Contacts
    snap = rigidity.Snapshot(4, pairs=pairs, branch=branch, f_n=fn, f_t=ft, box=box)
    a = rigidity.analyse(snap, k=3, l=2, mu=1.0, rattlers="frictional", force_threshold=1e-6)
    assert a["n_contacts"] == 4 and a["n_weak"] == 1 and a["n_rattlers"] == 1
    c = rigidity.Contacts(mu=1.0, force_threshold=1e-6).compute(
        np.zeros((4, 2)), np.full(4, 0.5), box, pairs, fn, ft, branch
    )
    assert c.n_contacts == 4 and c.n_weak == 1 and c.kept.tolist() == [True, True, True, True, False]


RATE = """
[system]
n = 64
phi = 0.84
samples = 2
[protocol]
kind = "finite-rate"
dg = 1e-3
gamma_max = 0.01
shear_rate = 2e-3
[analysis]
delta_m = 0.05
[outputs]
save_every = 2
checkpoint_every = 4
plot = false
"""


@pytest.fixture(scope="module")
def rate_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("rate")
    proto = fs.FrictionalShear(scene.loads(RATE), log=lambda *a: None)
    runner.run(proto, out, progress=False)
    return out, proto


def test_jamjax_rigidity_reproduces_steps_with_the_runs_delta_m(rate_run, capsys):
    out, _ = rate_run
    d = read_steps(out / "steps.csv")
    parser = argparse.ArgumentParser()
    cli_rigidity.add_parser(parser.add_subparsers(dest="cmd"))
    checked = 0
    with h5py.File(out / "trajectory.h5") as h:
        n_frames = h["saved_steps"].shape[0]
    for sample in (0, 1):
        for frame in range(n_frames):
            argv = ["rigidity", str(out / "trajectory.h5"), "--sample", str(sample), "--frame", str(frame)]
            assert cli_rigidity.run(parser.parse_args(argv)) == 0
            got = json.loads(capsys.readouterr().out)
            assert got["settings"]["delta_m"] == 0.05
            row = (d["sample"] == sample) & (d["step"] == got["step"])
            assert got["z_mu"] == pytest.approx(d["z_mu"][row][0], abs=1e-12)
            assert got["largest_cluster"] == d["largest_cluster"][row][0]
            checked += d["n_mobilized"][row][0]
    # the run's tolerance matters here: the frames hold contacts mobilized at 0.05 but not at 1e-12
    assert checked > 0


def test_saved_contact_forces_give_the_stress_net_forces_and_torques(rate_run):
    out, proto = rate_run
    d = read_steps(out / "steps.csv")
    with h5py.File(out / "trajectory.h5") as h:
        radii = h["radii"][:]
        frames = range(h["saved_steps"].shape[0])
        last = frames[-1]
        for b in (0, 1):
            for f in frames:
                c = {k: h[f"contacts/{b}/{f}/{k}"][:] for k in ("pairs", "f_n", "f_t", "branch")}
                i, j = c["pairs"].reshape(-1, 2).T
                br = c["branch"]  # x_i - x_j
                nrm = br / np.linalg.norm(br, axis=1)[:, None]
                t = np.stack([-nrm[:, 1], nrm[:, 0]], 1)
                force = c["f_n"][:, None] * nrm + c["f_t"][:, None] * t  # on i from j
                side = float(h["side"][b])
                area = side * side
                row = (d["sample"] == b) & (d["step"] == h["saved_steps"][f])
                assert np.sum(br * force) / (2 * area) == pytest.approx(d["pressure"][row][0], rel=1e-10)
                assert -np.sum(br[:, 1] * force[:, 0]) / area == pytest.approx(d["shear_stress"][row][0], rel=1e-10)
                net = np.zeros((len(radii), 2))
                np.add.at(net, i, force)
                np.add.at(net, j, -force)
                torque = np.zeros(len(radii))
                np.add.at(torque, i, -radii[i] * c["f_t"])
                np.add.at(torque, j, -radii[j] * c["f_t"])
                carrying = rigidity.force_carrying(c["f_n"], 1e-6)
                r = rigidity.Rattlers("frictional").compute(c["pairs"].reshape(-1, 2)[carrying], len(radii))
                netm = np.linalg.norm(net[~r.rattler], axis=1)
                assert netm.mean() == pytest.approx(d["mean_net_force"][row][0], rel=1e-9, abs=1e-15)
                assert netm.max() == pytest.approx(d["max_net_force"][row][0], rel=1e-9, abs=1e-15)
                if f == last:
                    # the engine's own setup forces and torques of the last state, sample b
                    setup = proto.sim.setup(proto.states)
                    v = h["velocities"][b, f]
                    eta = proto.params.eta
                    scale = np.abs(np.asarray(setup.force[b])).max()
                    np.testing.assert_allclose(net - eta * v, np.asarray(setup.force[b]), rtol=0, atol=1e-12 * scale)
                    tscale = np.abs(np.asarray(setup.torque[b])).max()
                    assert tscale > 0
                    np.testing.assert_allclose(torque, np.asarray(setup.torque[b]), rtol=0, atol=1e-12 * tscale)
