"""The calibration notebook: optax recovers kn from a pressure target, and its step compiles once."""

import json
import pathlib

import jax.numpy as jnp
import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

NOTEBOOK = pathlib.Path(__file__).resolve().parents[1] / "notebooks" / "calibration.ipynb"


@pytest.mark.slow
def test_calibration_notebook_recovers_kn_and_its_step_compiles_once():
    nb = json.loads(NOTEBOOK.read_text())
    code = "\n".join("".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "code")
    ns = {}
    exec(compile(code, "calibration.ipynb", "exec"), ns)
    # the default: 25 frictionless disks, kn from 0.8 to the truth 2.0 in 8 L-BFGS steps
    assert ns["history"][0][2] > 0.1
    assert float(ns["final_loss"]) < 1e-20
    assert abs(ns["kn_fit"] / ns["KN_TRUE"] - 1) < 1e-8
    assert bool(ns["final_events"].smooth)
    # optax style: the loop traced the step once; two more steps with new values do not retrace
    step, traces = ns["step"], ns["traces"]
    assert traces == 1
    log_kn, opt_state, _ = step(jnp.asarray(np.log(3.0)), ns["opt_state"])
    step(log_kn, opt_state)
    assert ns["traces"] == 1 and step._cache_size() == 1
