"""Notebooks run against a real (tiny) run directory, so they cannot rot silently."""

import json
import pathlib
import re

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

from protocols import aqs
from protocols.framework import scene

pytestmark = pytest.mark.notebook

NOTEBOOKS = pathlib.Path(__file__).resolve().parents[1] / "notebooks"


def test_aqs_small_notebook_runs_on_a_run_directory(tmp_path):
    sc = scene.load(
        "frictionless-aqs-small",
        [
            "system.n=32",
            "system.samples=1",
            "prepare.anneal=false",
            "system.phi=0.86",
            "protocol.gamma_max=0.006",
            "prepare.search_dphi_min=1e-3",
            "outputs.plot=false",
        ],
    )
    aqs.run(sc, tmp_path, progress=False, log=lambda *a: None)
    nb = json.loads((NOTEBOOKS / "aqs_small.ipynb").read_text())
    code = "\n".join("".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "code")
    assert "pathlib.Path('../out/demo/aqs')" in code
    ns = {}
    exec(compile(code.replace("pathlib.Path('../out/demo/aqs')", f"pathlib.Path({str(tmp_path)!r})"), "nb", "exec"), ns)
    assert len(ns["steps"]["step"]) == 4 and len(ns["rows"]) == 2  # steps 0..3; frames 0 and the last
    assert ns["z"].shape == ns["f"].shape
    assert ns["f"].max() > 0.5  # jammed at phi = 0.86: a spanning rigid cluster


def _notebook_code(name, **assign):
    """The code cells of ``notebooks/name``, with each top-level ``VAR = ...`` line of ``assign``
    replaced by ``VAR = repr(value)`` (the line must be there exactly once)."""
    nb = json.loads((NOTEBOOKS / name).read_text())
    assert nb["nbformat"] == 4 and all(not c.get("outputs") for c in nb["cells"] if c["cell_type"] == "code")
    code = "\n".join("".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "code")
    for var, value in assign.items():
        pat = re.compile(rf"^{var} = .*$", re.M)
        assert len(pat.findall(code)) == 1, f"{name}: no single line '{var} = ...'"
        code = pat.sub(lambda m: f"{var} = {value!r}", code)
    return code


def _exec_notebook(name, tmp_path, overrides):
    import matplotlib.pyplot as plt

    code = _notebook_code(
        name,
        FULL=False,
        RUN_DIR=None,
        OVERRIDES=overrides,
        OUT=str(tmp_path / "run"),
        FIG_DIR=str(tmp_path / "figures"),
    )
    ns = {}
    try:
        exec(compile(code, name, "exec"), ns)
    finally:
        plt.close("all")
    return ns


def _figures_written(ns, tmp_path, names):
    assert set(names) <= set(ns["FIGS"]), sorted(ns["FIGS"])
    for n in names:
        assert (tmp_path / "figures" / f"{n}.png").stat().st_size > 5000


RATE_TINY = [
    "system.n=64",
    "system.samples=2",
    "protocol.gamma_max=0.15",
    "protocol.shear_rate=[3e-3, 1.5e-3]",
    "outputs.save_every=30",
    "outputs.checkpoint_every=1500",
    "outputs.plot=false",
]


def test_analyze_and_the_rate_notebook_read_a_tiny_run(tmp_path):
    """A tiny two-rate run: `jamjax analyze` writes every figure it supports, and the notebook,
    pointed at the folder, shows the same figures without simulating or writing into it."""
    from protocols import cli
    from protocols import frictional_shear as fs
    from protocols.framework import runner

    sc = scene.load("frictional-rate-small", RATE_TINY)
    run_dir = tmp_path / "run"
    runner.run_series(fs.rate_scenes(sc), run_dir, fs.FrictionalShear, progress=False, log=lambda *a: None)
    assert cli.main(["analyze", str(run_dir), "--n-boot", "0"]) == 0
    top = json.loads((run_dir / "analysis.json").read_text())
    names = set(top["figures"])
    assert {"largest_cluster", "p_inf", "w_vs_rate", "z_c_vs_rate", "pressure_strain", "forces"} <= names
    assert "redundant_fraction" in names  # the frictional steps.csv has n_independent, n_redundant
    for path in top["figures"].values():
        assert pathlib.Path(path).stat().st_size > 5000
    for r in top["runs"]:
        assert (pathlib.Path(r["dir"]) / "analysis.json").exists() and r["n_points"] > 0
    before = {p: p.stat().st_mtime_ns for p in run_dir.rglob("*")}
    code = _notebook_code("shear_rate_scaling.ipynb", RUN_DIR=str(run_dir), N_BOOT=0, FIG_DIR=str(tmp_path / "figures"))
    ns = {}
    import matplotlib.pyplot as plt

    try:
        exec(compile(code, "shear_rate_scaling.ipynb", "exec"), ns)
    finally:
        plt.close("all")
    assert {p: p.stat().st_mtime_ns for p in run_dir.rglob("*")} == before  # read only
    assert set(ns["FIGS"]) == names
    for n in names:
        assert (tmp_path / "figures" / f"{n}.png").stat().st_size > 5000
    assert [p["shear_rate_nominal"] for p in ns["a"].series["per_rate"]] == [3e-3, 1.5e-3]


QS_TINY = [
    "system.n=32",
    "protocol.dg=5e-3",
    "protocol.gamma_max=0.03",
    "protocol.max_relax_steps=2000",
    "protocol.check_every=500",
    "outputs.checkpoint_every=50",
    "outputs.plot=false",
]


def test_quasistatic_jump_notebook_finds_the_jump_and_the_forces(tmp_path):
    ns = _exec_notebook("quasistatic_jump.ipynb", tmp_path, QS_TINY)
    steps = ns["steps"]
    assert len(steps["step"]) == 2 * 7  # 2 samples x (step 0 .. 6)
    assert set(ns["crit"].tolist()) <= {1, 2, 3, 5}  # every relaxation ended by a criterion (5: "free")
    jumps = ns["jumps"]
    assert [j.sample for j in jumps] == [0, 1]
    assert ns["disc"] and all(2.5 < j.x_after < 3.6 for j in ns["disc"])  # a rise > 0.5 at Z_mu ~ 3
    sheared = steps["step"] > 0
    assert np.all(steps["mean_contact_force"][sheared] > 0) and np.all(np.isfinite(steps["mean_net_force"]))
    _figures_written(ns, tmp_path, ["jump", "forces"])


# one sample whose preparation (jammed at phi_j just above 0.8302) starts unjammed and jams under
# shear; the O'Hern search lands on another packing with another FIRE dt_max, so it is pinned here
AQS_TINY = [
    "mechanics.fire_dt_max=0.4",
    "system.n=32",
    "system.samples=1",
    "system.phi=0.8302",
    "prepare.anneal=false",
    "prepare.search_phi_start=0.79",
    "prepare.search_dphi_min=1e-3",
    "protocol.gamma_max=0.1",
    "protocol.stop_after_jammed=0.004",
    "outputs.save_every=1",
    "outputs.checkpoint_every=50",
    "outputs.plot=false",
]


def test_frictionless_jump_notebook_removes_redundant_bonds_then_one_more(tmp_path):
    ns = _exec_notebook("frictionless_jump.ipynb", tmp_path, AQS_TINY)
    (j,) = ns["disc"]  # one sample, starting unjammed, jumps
    assert 3.8 < j.x_after < 4.2 and j.y_after > 0.5
    n_nr, iso, history = ns["n_nr"], ns["iso"], ns["history"]
    assert iso == 2 * (n_nr - 1)
    assert history[0][0] - iso == history[0][2] >= 1  # the bonds above isostatic are the redundant ones
    assert all(big == n_nr for _, big, _ in history)  # removing redundant bonds keeps the cluster whole
    assert history[-1][0] == iso and history[-1][2] == 0
    assert len(ns["after"]) == iso and ns["largest_after"].max() < n_nr  # one bond fewer: it falls apart
    _figures_written(ns, tmp_path, ["jump", "remove_one_bond"])
