"""Notebooks run against a real (tiny) run directory, so they cannot rot silently."""
import json
import pathlib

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
