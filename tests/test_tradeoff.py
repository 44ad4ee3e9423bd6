"""The speed-accuracy harness: knob overrides, error measures, the CLI entry (nothing is timed)."""

import math

import numpy as np
import pytest

from jamjax.errors import InputError
from protocols import tradeoff
from protocols.framework import scene


def _steps(strain, sigma, jammed, p=None):
    n = len(strain)
    return {
        "sample": [0] * n,
        "strain": list(strain),
        "shear_stress": list(sigma),
        "jammed": list(jammed),
        "pressure": list(p if p is not None else sigma),
        "z_nr": [4.0] * n,
        "largest_cluster_fraction": [1.0] * n,
    }


def test_identical_runs_have_zero_error():
    g = np.arange(10) * 0.01
    sig = [0, 0, 0, 1, 2, 3, 1, 2, 3, 4]
    st = _steps(g, sig, [0, 0, 0, 1, 1, 1, 1, 1, 1, 1])
    e = tradeoff.compare({"steps": st}, {"steps": st}, "aqs")
    assert e["err_jamming_strain"] == 0 and e["err_first_plastic"] == 0
    assert e["ref_jamming_strain"] == pytest.approx(0.03) and e["ref_first_plastic"] == pytest.approx(0.06)
    assert all(v == 0 for k, v in e.items() if k.startswith("err_"))


def test_errors_measure_the_shifts_and_stop_at_the_first_plastic_event():
    g = np.arange(10) * 0.01
    ref = _steps(g, [0, 0, 0, 1, 2, 3, 1, 2, 3, 4], [0, 0, 0, 1, 1, 1, 1, 1, 1, 1])
    # jams one step later, stress 10 % low before the drop, wildly different after it
    run = _steps(g, [0, 0, 0, 0, 1.8, 2.7, 2.9, 0.5, 9, 9], [0, 0, 0, 0, 1, 1, 1, 1, 1, 1])
    e = tradeoff.compare({"steps": run}, {"steps": ref}, "aqs")
    assert e["err_jamming_strain"] == pytest.approx(0.01)
    assert e["err_first_plastic"] == pytest.approx(0.01)
    # compared only before the reference's first plastic event at 0.06, relative to the largest
    # reference value there (3): |0 - 1| / 3 at 0.03
    assert e["err_shear_stress"] == pytest.approx(1 / 3)
    never = _steps(g, [0] * 10, [0] * 10)
    e = tradeoff.compare({"steps": never}, {"steps": ref}, "aqs")
    assert e["err_jamming_strain"] == math.inf


def test_knob_overrides_are_valid_scene_keys():
    for knob, kb in tradeoff.KNOBS.items():
        name = {
            "aqs": "frictionless-aqs-small",
            "finite-rate": "frictional-rate-small",
            "quasi-static": "frictional-quasistatic-small",
        }[kb.kind]
        for v in [kb.reference] + kb.values:
            sc = scene.load(name, tradeoff.BENCH[kb.kind] + tradeoff.overrides_for(knob, v))
            assert sc.kind == kb.kind
    ov = tradeoff.overrides_for("f_tol", "1e-6")
    assert "mechanics.contact_tol=1e-05" in ov  # contact_tol >= 10 f_tol
    # dt: a whole number of steps per cycle at the bench rate
    ov = dict(o.split("=") for o in tradeoff.overrides_for("dt", "0.05"))
    n = float(ov["protocol.dg"]) / (1e-3 * float(ov["mechanics.dt"]))
    assert abs(n - round(n)) < 1e-9


def test_bench_refuses_a_knob_of_another_protocol():
    with pytest.raises(InputError, match="applies to finite-rate"):
        tradeoff.run_knob("frictionless-aqs-small", "dt")
    with pytest.raises(InputError, match="one of"):
        tradeoff.run_knob("frictionless-aqs-small", "nope")


def test_cli_has_the_bench_subcommand(capsys):
    from protocols import cli

    with pytest.raises(SystemExit):
        cli.main(["bench", "--help"])
    assert "--knob" in capsys.readouterr().out
    assert cli.main(["bench", "frictionless-aqs-small", "--knob", "dt"]) == 2


def _scene_value(sc, key):
    sec, k = key.split(".")
    return sc[sec][k]


def test_bundled_scene_defaults_match_the_recommendations_table():
    """docs/speed-accuracy.md "Recommended defaults per bundled scene" is tradeoff.RECOMMENDED:
    a scene whose default drifts from the value stated there (or a key the harness measures left
    without a line) fails here, so the doc cannot go stale silently."""
    import json
    import pathlib

    results = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "results"
    seen = set()
    for d in tradeoff.RECOMMENDED:
        assert d.scene in scene.bundled_scenes(), d
        assert d.basis in tradeoff.BASES, d
        got = _scene_value(scene.load(d.scene), d.key)
        if isinstance(d.value, float) and not isinstance(got, bool):
            assert got == pytest.approx(d.value, rel=1e-12), f"{d.scene} {d.key} = {got!r}, the table says {d.value!r}"
        else:
            assert got == d.value, f"{d.scene} {d.key} = {got!r}, the table says {d.value!r}"
        assert (d.scene, d.key) not in seen, f"two lines for {d.scene} {d.key}"
        seen.add((d.scene, d.key))
        if d.knob is None:
            assert d.row is None and d.basis in ("output", "not measured", "model", "paper"), d
            continue
        kb = tradeoff.KNOBS[d.knob]
        assert d.row in [kb.reference] + kb.values, f"{d.knob} has no row {d.row!r}"
        saved = results / f"tradeoff_{d.knob}.json"
        assert saved.exists(), f"{saved} missing: run benchmarks/bench_tradeoff.py --knobs {d.knob}"
        assert d.row in [r["value"] for r in json.loads(saved.read_text())["rows"]], (d.knob, d.row)
    for name in scene.bundled_scenes():
        kind = scene.load(name).kind
        missing = [k for k in tradeoff.MEASURED_KEYS[kind] if (name, k) not in seen]
        assert not missing, f"{name}: no recommendation line for {missing}"


def test_dt_rows_differ_in_dt_alone_and_include_the_default():
    """Every dt row shears with the same dg and rate (dt = T / n), and the row 0.02 is the scenes'
    default t_c / 50 exactly, so the row of the default is judged on dt alone."""
    kb = tradeoff.KNOBS["dt"]
    ovs = [dict(o.split("=") for o in tradeoff.overrides_for("dt", v)) for v in [kb.reference] + kb.values]
    assert len({o["protocol.dg"] for o in ovs}) == 1
    for o in ovs:
        n = float(o["protocol.dg"]) / (tradeoff.DT_RATE * float(o["mechanics.dt"]))
        assert abs(n - round(n)) < 1e-9
    lim = tradeoff._dt_limits()
    dt_default = float(dict(o.split("=") for o in tradeoff.overrides_for("dt", "0.02"))["mechanics.dt"])
    assert dt_default == pytest.approx(lim["dt_default"], rel=1e-12)
    dt_lim = float(dict(o.split("=") for o in tradeoff.overrides_for("dt", "limit"))["mechanics.dt"])
    assert 0.9 * lim["dt_limit"] < dt_lim < 0.99 * lim["dt_limit"]


def test_common_strain_comparison_ignores_interpolation_across_a_jump():
    fine = np.arange(11) * 0.001
    coarse = fine[::2]
    z = lambda g: np.where(g >= 0.001 - 1e-12, 4.0, 0.0)  # noqa: E731  (jams at the first fine step)
    ref = _steps(fine, fine, (z(fine) > 0).astype(int))
    ref["z_nr"] = list(z(fine))
    run = _steps(coarse, coarse, (z(coarse) > 0).astype(int))
    run["z_nr"] = list(z(coarse))
    interp = tradeoff.compare({"steps": run}, {"steps": ref}, "aqs")
    common = tradeoff.compare({"steps": run}, {"steps": ref}, "aqs", common=True)
    assert interp["err_z_nr"] == pytest.approx(2.0)  # the coarse run interpolated at 0.001
    assert common["err_z_nr"] == 0.0 and common["err_shear_stress"] == 0.0
