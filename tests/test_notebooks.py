"""Notebooks run against a real (tiny) run directory, so they cannot rot silently."""
import json
import math
import pathlib
import re

import matplotlib

matplotlib.use("Agg")

from protocols import aqs, scene

NOTEBOOKS = pathlib.Path(__file__).resolve().parents[1] / "notebooks"


def test_aqs_small_notebook_runs_on_a_run_directory(tmp_path):
    sc = scene.load("frictionless-aqs-small", ["system.n=32", "system.samples=1", "prepare.anneal=false",
                                               "system.phi=0.86", "protocol.gamma_max=0.006",
                                               "prepare.search_dphi_min=1e-3", "outputs.plot=false"])
    aqs.run(sc, tmp_path, progress=False, log=lambda *a: None)
    nb = json.loads((NOTEBOOKS / "aqs_small.ipynb").read_text())
    code = "\n".join("".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "code")
    assert "pathlib.Path('../out/demo')" in code
    ns = {}
    exec(compile(code.replace("pathlib.Path('../out/demo')", f"pathlib.Path({str(tmp_path)!r})"), "nb", "exec"), ns)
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

    code = _notebook_code(name, FULL=False, RUN_DIR=None, OVERRIDES=overrides, OUT=str(tmp_path / "run"),
                          FIG_DIR=str(tmp_path / "figures"))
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
