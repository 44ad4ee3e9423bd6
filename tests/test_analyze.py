"""``jamjax analyze DIR`` on synthetic run directories built from known Z_c, W(rate), alpha, jumps."""

import json

import h5py
import numpy as np
import pytest
from scipy.special import zeta

from protocols import cli
from protocols.framework.outputs import StepsTable, read_steps
from rigidity import fits

FRICTIONAL = [
    "sample",
    "step",
    "strain",
    "z_nr",
    "z_mu",
    "n_mobilized",
    "n_rattlers",
    "largest_cluster",
    "largest_cluster_fraction",
    "largest_cluster_fraction_nr",
    "n_clusters",
    "p_inf",
    "pressure",
    "shear_stress",
    "mean_contact_force",
    "mean_net_force",
    "max_net_force",
]
AQS = [
    "sample",
    "step",
    "strain",
    "z_nr",
    "pressure",
    "shear_stress",
    "jammed",
    "largest_cluster",
    "largest_cluster_fraction",
    "n_clusters",
    "p_inf",
]
RIGIDITY = [
    "z_nr",
    "z_mu",
    "n_mobilized",
    "n_rattlers",
    "largest_cluster",
    "largest_cluster_fraction",
    "largest_cluster_fraction_nr",
    "n_clusters",
    "p_inf",
]
N = 1000
ALPHA, S_CAP = 2.5, 200


def power_law_sizes(rng, n, alpha=ALPHA, s_min=2, cap=S_CAP):
    """Exact discrete power law on [s_min, cap] (inverse transform of the truncated CDF)."""
    s = np.arange(s_min, cap + 1)
    p = s ** -float(alpha)
    return s[np.searchsorted(np.cumsum(p) / p.sum(), rng.random(n))]


def frame_labels(rng, y):
    """Labels (N,): a giant cluster of round(y N) particles where it exceeds the power-law cap
    (so windows below the transition hold power-law clusters only), the rest power-law clusters
    filling about half of the remaining particles, -1 elsewhere."""
    lab = np.full(N, -1, np.int32)
    big = int(round(y * N))
    start, c = 0, 0
    if big > S_CAP:
        lab[:big] = 0
        start, c = big, 1
    free = N - start
    for s in power_law_sizes(rng, free):
        if start + s > N - free // 2:
            break
        lab[start : start + s] = c
        start, c = start + s, c + 1
    return rng.permutation(lab)


def finite_rate_run(d, rng, z_c=2.99, w=0.05, rate=1e-3, n_samples=12, n_steps=40, labels=True, x_centre=None):
    """A finite-rate run: Z_mu rising with strain, y = Binomial(N, logistic)/N (unbiased, in [0, 1]),
    every 5th step not analysed (NaN), trajectory.h5 with cluster_label on every 2nd step."""
    d.mkdir(parents=True, exist_ok=True)
    table = StepsTable(d / "steps.csv", FRICTIONAL + ["shear_rate"])
    saved = np.arange(0, n_steps, 2)
    lab = np.full((n_samples, saved.size, N), -1, np.int32)
    for b in range(n_samples):
        rows = []
        xc = z_c if x_centre is None else x_centre
        x = np.linspace(xc - 0.6, xc + 0.6, n_steps) + rng.normal(0, 0.02, n_steps)
        for t in range(n_steps):
            y = rng.binomial(N, fits.logistic(x[t], z_c, w)) / N
            r = dict(
                sample=b,
                step=t,
                strain=1e-4 * t,
                z_nr=x[t] + 0.3,
                z_mu=x[t],
                n_mobilized=30,
                n_rattlers=50,
                largest_cluster=y * N,
                largest_cluster_fraction=y,
                largest_cluster_fraction_nr=y * N / (N - 50),
                n_clusters=10,
                p_inf=y if y > 0.5 else 0.0,
                pressure=1e-3 + 0.01 * t * 1e-4 + rng.normal(0, 1e-4),
                shear_stress=1e-4,
                mean_contact_force=1e-3,
                mean_net_force=1e-6,
                max_net_force=1e-5,
                shear_rate=rate,
            )
            if t % 5 == 4:
                r.update({c: float("nan") for c in RIGIDITY})
            elif labels and t % 2 == 0:
                lab[b, t // 2] = frame_labels(rng, y)
            rows.append(r)
        table.append(rows)
    (d / "summary.json").write_text(json.dumps({"protocol": "finite-rate", "shear_rate": rate}))
    with h5py.File(d / "trajectory.h5", "w") as h:
        h["saved_steps"] = saved
        if labels:
            h["cluster_label"] = lab
    return d


def jump_run(d, rng, protocol="aqs", n_samples=4, n_steps=40, jump_at=(10, 17, 25, 31)):
    """Each sample unjammed (x = 0, y = 0) until its jump step, then x ~ 4.05 (Z_NR) or 3.05
    (Z_mu), y ~ 0.97."""
    d.mkdir(parents=True, exist_ok=True)
    x_name, x_jam = ("z_nr", 4.05) if protocol == "aqs" else ("z_mu", 3.05)
    cols = AQS if protocol == "aqs" else FRICTIONAL
    table = StepsTable(d / "steps.csv", cols)
    for b in range(n_samples):
        rows = []
        for t in range(n_steps):
            jammed = t >= jump_at[b]
            x = x_jam + 0.002 * (t - jump_at[b]) if jammed else 0.0
            y = 0.97 + 0.01 * rng.random() if jammed else 0.0
            r = {c: 0.0 for c in cols}
            r.update(
                sample=b,
                step=t,
                strain=5e-4 * t,
                largest_cluster_fraction=y,
                p_inf=y,
                jammed=jammed,
                pressure=1e-3 * (t - jump_at[b]) if jammed else 0.0,
                z_nr=x + 1.0,
                z_mu=x,
            )
            r[x_name] = x
            rows.append(r)
        table.append(rows)
    (d / "summary.json").write_text(json.dumps({"protocol": protocol}))
    return d, x_jam


def run_cli(capsys, *argv):
    rc = cli.main(["analyze", *map(str, argv)])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_single_finite_rate_run_recovers_z_c_and_w(tmp_path, capsys):
    d = finite_rate_run(tmp_path / "run", np.random.default_rng(0))
    rc, out, err = run_cli(capsys, d)
    assert rc == 0, err
    a = json.loads((d / "analysis.json").read_text())
    assert str(d / "analysis.json") in out
    lg = a["logistic"]
    # bootstrap over 12 samples: (estimate - truth) / error is ~ t with 11 degrees of freedom,
    # beyond 4 in 0.2 % of data sets
    assert lg["method"] == "bootstrap" and lg["n_groups"] == 12
    assert abs(lg["z_c"] - 2.99) < 4 * lg["z_c_err"] and abs(lg["w"] - 0.05) < 4 * lg["w_err"]
    assert lg["z_c_err"] < 0.01 and lg["w_err"] < 0.01
    # NaN rows (every 5th step) dropped: 40 steps -> 32 points per sample
    assert a["n_rows"] == 12 * 40 and lg["n_points"] == a["n_points"] == 12 * 32
    assert a["x"] == "z_mu" and a["shear_rate"] == 1e-3
    for name in ("largest_cluster", "collapse", "cluster_sizes", "pressure_strain"):
        assert (d / f"{name}.png").stat().st_size > 1000 and a["figures"][name] == str(d / f"{name}.png")
    p = a["pressure"]
    assert p["n_rows"] == 480 and len(p["strain"]) == len(p["mean"]) == 20
    assert p["mean"][-1] > p["mean"][0]  # the synthetic pressure rises with strain


def test_cluster_size_exponent_below_the_transition(tmp_path, capsys):
    d = finite_rate_run(tmp_path / "run", np.random.default_rng(1))
    assert run_cli(capsys, d, "--no-figures")[0] == 0
    cs = json.loads((d / "analysis.json").read_text())["cluster_sizes"]
    assert cs["half_width"] == pytest.approx(2 * json.loads((d / "analysis.json").read_text())["logistic"]["w"])
    before = cs["before"]["exact"]
    assert before["n"] > 1000 and cs["before"]["n_frames"] > 20
    # truncation at s = 200 of an alpha = 2.5 law moves alpha by < 0.01; 3 standard errors ~ 0.07
    assert abs(before["alpha"] - ALPHA) < 3 * before["alpha_err"]
    # after the transition the giant cluster is in the pooled sizes: the histogram reaches s > 500
    assert cs["after"]["histogram"]["edges"][-1] > 500
    assert sum(cs[w]["n_frames"] for w in fits.WINDOWS) == 12 * 16  # frames kept: even, analysed steps


def test_multi_rate_directory_recovers_the_exponent_of_w(tmp_path, capsys):
    rng = np.random.default_rng(2)
    rates, beta, amp = [1e-4, 1e-3, 1e-2], 0.3, 0.5
    runs = []
    for r in rates:
        finite_rate_run(tmp_path / f"rate_{r:g}", rng, w=amp * r**beta, rate=r, labels=(r == 1e-3))
        runs.append({"shear_rate": r, "effective_rate": r, "dir": f"rate_{r:g}"})
    (tmp_path / "index.json").write_text(json.dumps({"protocol": "finite-rate", "runs": runs}))
    rc, out, err = run_cli(capsys, tmp_path)
    assert rc == 0, err
    a = json.loads((tmp_path / "analysis.json").read_text())
    for r, run in zip(rates, a["runs"]):
        lg = run["logistic"]
        assert abs(lg["z_c"] - 2.99) < 4 * lg["z_c_err"]
        assert abs(lg["w"] - amp * r**beta) < 4 * lg["w_err"]
        assert (tmp_path / f"rate_{r:g}" / "analysis.json").exists()
    wr = a["w_vs_rate"]
    assert wr["n_rates"] == 3 and abs(wr["beta"] - beta) < 3 * wr["beta_err"] and wr["beta_err"] < 0.1
    assert abs(a["z_c_weighted_mean"]["z_c"] - 2.99) < 3 * a["z_c_weighted_mean"]["z_c_err"]
    assert "cluster_label" in a["runs"][0]["cluster_sizes"]["skipped"]
    assert "alpha" in a["runs"][1]["cluster_sizes"]["before"]["exact"]
    for name in ("largest_cluster", "collapse", "w_vs_rate", "cluster_sizes", "pressure_strain"):
        assert (tmp_path / f"{name}.png").exists(), name


@pytest.mark.parametrize("protocol", ["aqs", "quasi-static"])
def test_jump_runs_report_the_jump_of_each_sample(tmp_path, capsys, protocol):
    d, x_jam = jump_run(tmp_path / "run", np.random.default_rng(3), protocol)
    rc, out, err = run_cli(capsys, d)
    assert rc == 0, err
    a = json.loads((d / "analysis.json").read_text())
    assert a["x"] == ("z_nr" if protocol == "aqs" else "z_mu")
    # the unjammed rows (x = 0: every particle a rattler) are left out: the jammed ones alone
    # cannot place a logistic, and the jumps locate the transition
    assert "error" in a["logistic"] and a["n_undefined_x"] > 0
    assert a["transition"]["method"] == "jumps" and a["transition"]["z_c"] == pytest.approx(x_jam)
    j = a["jumps"]
    assert [s["step"] for s in j["per_sample"]] == [10, 17, 25, 31]
    assert j["n_discontinuous"] == 4 and j["x_after_mean"] == pytest.approx(x_jam)
    assert j["jump_mean"] > 0.96 and j["x_before_mean"] == 0.0
    assert "trajectory.h5" in a["cluster_sizes"]["skipped"]
    assert (d / "largest_cluster_steps.png").exists()


def test_missing_steps_csv_is_a_one_line_error(tmp_path, capsys):
    rc, out, err = run_cli(capsys, tmp_path)
    assert rc == 2 and out == ""
    assert err.strip().count("\n") == 0 and "Traceback" not in err
    assert err.startswith("jamjax analyze: error:") and "no steps.csv" in err and str(tmp_path) in err


@pytest.mark.parametrize(
    "summary, columns, match",
    [
        ({"protocol": "shear"}, FRICTIONAL, "protocol = 'shear'"),
        ({"protocol": "finite-rate"}, AQS, "no column z_mu"),
        (None, FRICTIONAL, "no summary.json"),
    ],
)
def test_bad_run_directories_are_refused_clearly(tmp_path, capsys, summary, columns, match):
    StepsTable(tmp_path / "steps.csv", columns).append([{c: 1.0 for c in columns}])
    if summary is not None:
        (tmp_path / "summary.json").write_text(json.dumps(summary))
    rc, out, err = run_cli(capsys, tmp_path)
    assert rc == 2 and match in err and err.count("\n") == 1


def test_malformed_files_are_refused_with_the_file_named(tmp_path, capsys):
    (tmp_path / "steps.csv").write_text("sample,step\n0,abc\n")
    (tmp_path / "summary.json").write_text('{"protocol": "aqs"}')
    rc, out, err = run_cli(capsys, tmp_path)
    assert rc == 2 and "steps.csv: not a steps table" in err and err.count("\n") == 1
    (tmp_path / "summary.json").write_text("{protocol: aqs")
    rc, out, err = run_cli(capsys, tmp_path)
    assert rc == 2 and "summary.json: not JSON" in err and err.count("\n") == 1


def test_header_only_steps_table_gives_reasons_not_a_crash(tmp_path, capsys):
    StepsTable(tmp_path / "steps.csv", AQS)
    (tmp_path / "summary.json").write_text('{"protocol": "aqs"}')
    rc, out, err = run_cli(capsys, tmp_path)
    assert rc == 0, err
    a = json.loads((tmp_path / "analysis.json").read_text())
    assert "at least 3 points; got 0" in a["logistic"]["error"]
    assert a["jumps"]["n_discontinuous"] == 0 and "skipped" in a["pressure"]


def test_a_run_without_a_transition_says_so_in_analysis_json(tmp_path, capsys):
    d = finite_rate_run(tmp_path / "run", np.random.default_rng(4), z_c=5.0, x_centre=3.0)
    rc, out, err = run_cli(capsys, d, "--no-figures")
    assert rc == 0, err
    a = json.loads((d / "analysis.json").read_text())
    assert "all 384 y values equal 0" in a["logistic"]["error"]  # x never reaches Z_c
    assert "no transition located" in a["cluster_sizes"]["skipped"]


def test_power_law_sizes_helper_is_the_truncated_law():
    s = power_law_sizes(np.random.default_rng(5), 200000)
    p2 = 2**-ALPHA / np.sum(np.arange(2, S_CAP + 1) ** -ALPHA)
    assert s.min() == 2 and s.max() <= S_CAP
    assert abs(np.mean(s == 2) - p2) < 4 * np.sqrt(p2 * (1 - p2) / s.size)
    assert p2 == pytest.approx(2**-ALPHA / zeta(ALPHA, 2), rel=0.01)


def aqs_like_run(d, rng, n=256, n_samples=3):
    """AQS-like: unjammed rows (every particle a rattler, Z_NR written as 0, y = 0), one unrigid
    row just below the jump, then jammed rows from Z_NR ~ 4.0 (rising) whose largest cluster holds
    the non-rattlers only (y ~ 0.96, the plateau below 1)."""
    cols = AQS + ["n_rattlers"]
    d.mkdir(parents=True, exist_ok=True)
    table = StepsTable(d / "steps.csv", cols)
    for b in range(n_samples):
        jump, rows = 20 + 7 * b, []
        for t in range(60):
            r = {c: 0.0 for c in cols}
            r.update(sample=b, step=t, strain=5e-4 * t, n_rattlers=n)
            if t == jump - 1:
                r.update(z_nr=3.76, n_rattlers=200)
            elif t >= jump:
                r.update(
                    z_nr=3.99 + 0.02 * rng.random() + 0.003 * (t - jump),
                    n_rattlers=10,
                    largest_cluster_fraction=0.96 + 0.01 * rng.random(),
                )
            rows.append(r)
        table.append(rows)
    (d / "summary.json").write_text(json.dumps({"protocol": "aqs", "n": n}))
    return d


def test_aqs_transition_sits_at_the_jump_not_where_a_logistic_puts_it(tmp_path, capsys):
    d = aqs_like_run(tmp_path / "aqs", np.random.default_rng(7))
    assert run_cli(capsys, d, "--no-figures")[0] == 0
    a = json.loads((d / "analysis.json").read_text())
    tr = a["transition"]
    assert tr["method"] == "jumps" and abs(tr["z_c"] - 4.0) < 0.02
    assert a["n_undefined_x"] == 3 * 60 - a["n_points"]  # the all-rattler rows are not fitted
    # the cause of the old Z_c: a logistic (upper asymptote 1) through a plateau at 0.96 puts Z_c
    # about 3 W below the jammed points, whether or not the Z_NR = 0 rows are in
    c = read_steps(d / "steps.csv")
    assert fits.fit_logistic(c["z_nr"], c["largest_cluster_fraction"]).z_c < 3.95


def _scene_run(d, rng, rate, w, n_samples=6, extra_scene=None):
    finite_rate_run(d, rng, w=w, rate=rate, n_samples=n_samples, n_steps=30, labels=False)
    s = {"protocol": "finite-rate", "shear_rate": rate, "n": N}
    if extra_scene is not None:
        s["scene"] = extra_scene
    (d / "summary.json").write_text(json.dumps(s))


def test_w_fit_rates_selects_the_rates_of_the_power_law(tmp_path, capsys):
    rng = np.random.default_rng(8)
    rates, beta, amp = [1e-5, 1e-4, 1e-3, 1e-2], 0.3, 0.5
    scene = {"analysis": {"w_fit_rates": rates[:3]}}
    runs = []
    for r in rates:
        w = amp * r**beta if r < 1e-2 else 0.02  # the highest rate off the law
        _scene_run(tmp_path / f"rate_{r:g}", rng, r, w, extra_scene=scene)
        runs.append({"shear_rate": r, "effective_rate": r * 1.01, "dir": f"rate_{r:g}"})
    (tmp_path / "index.json").write_text(json.dumps({"protocol": "finite-rate", "runs": runs}))
    assert run_cli(capsys, tmp_path, "--n-boot", "60")[0] == 0
    a = json.loads((tmp_path / "analysis.json").read_text())
    sel = a["w_fit_rates"]
    assert sel["setting"] == rates[:3] and sel["used"] == rates[:3] and "scene" in sel["source"]
    wr = a["w_vs_rate"]
    assert wr["n_rates"] == 3 and wr["draw_line"] and abs(wr["beta"] - beta) < 3 * wr["beta_err"]
    assert [p["method"] for p in a["per_rate"]] == ["bootstrap"] * 4 and a["per_rate"][0]["n_boot"] == 60
    # the command line overrides the scene; two rates: a slope, no line on the figure
    assert run_cli(capsys, tmp_path, "--no-figures", "--n-boot", "0", "--w-fit-rates", "1e-5,1e-4")[0] == 0
    a = json.loads((tmp_path / "analysis.json").read_text())
    assert a["w_fit_rates"]["used"] == [1e-5, 1e-4] and a["w_fit_rates"]["source"] == "given"
    assert a["w_vs_rate"]["n_rates"] == 2 and not a["w_vs_rate"]["draw_line"]
    assert run_cli(capsys, tmp_path, "--no-figures", "--n-boot", "0", "--w-fit-rates", "all")[0] == 0
    assert json.loads((tmp_path / "analysis.json").read_text())["w_vs_rate"]["n_rates"] == 4


def test_bootstrap_over_samples_recovers_known_z_c_and_w(tmp_path):
    from protocols.analysis import analyze

    d = tmp_path / "run"
    finite_rate_run(d, np.random.default_rng(9), z_c=3.01, w=0.04, n_samples=10, labels=False)
    a = analyze.compute(d, n_boot=100)
    tr = a.results[0]["transition"]
    assert tr["method"] == "logistic" and tr["errors"] == "bootstrap" and tr["n_boot"] == 100
    assert abs(tr["z_c"] - 3.01) < 3 * tr["z_c_err"] and abs(tr["w"] - 0.04) < 3 * tr["w_err"]
    assert not (d / "analysis.json").exists()  # compute writes nothing


def _labels(fig):
    return [(ax.get_xlabel(), ax.get_ylabel()) for ax in fig.axes if ax.get_visible()]


def test_every_figure_has_labelled_axes_with_units(tmp_path):
    import matplotlib.pyplot as plt

    from protocols.analysis import analyze, analyze_figures

    rng = np.random.default_rng(10)
    runs = []
    for r in (1e-4, 1e-3, 1e-2):
        d = tmp_path / f"rate_{r:g}"
        finite_rate_run(d, rng, w=0.5 * r**0.3, rate=r, n_samples=6)
        c = read_steps(d / "steps.csv")
        table = StepsTable(d / "steps2.csv", list(c) + ["n_independent", "n_redundant"])
        table.append(
            [
                {**{k: c[k][i] for k in c}, "n_independent": 900.0, "n_redundant": 40.0 * c["z_mu"][i]}
                for i in range(len(c["step"]))
            ]
        )
        (d / "steps2.csv").replace(d / "steps.csv")
        runs.append({"shear_rate": r, "effective_rate": r, "dir": d.name})
    (tmp_path / "index.json").write_text(json.dumps({"protocol": "finite-rate", "runs": runs}))
    a = analyze.compute(tmp_path, n_boot=30)
    figs = analyze_figures.build(a.runs, a.results, a.series)
    expected = {"largest_cluster", "p_inf", "collapse", "w_vs_rate", "z_c_vs_rate", "cluster_sizes"}
    expected |= {"pressure_strain", "forces", "redundant_fraction"}
    assert set(figs) == expected
    for name, fig in figs.items():
        for xl, yl in _labels(fig):
            assert xl and "(" in xl, (name, xl)  # a unit or "(dimensionless)" in brackets
        assert _labels(fig)[0][1], name
    assert "k_n" in figs["pressure_strain"].axes[0].get_ylabel()
    assert "k_n d" in figs["forces"].axes[0].get_ylabel() and figs["forces"].axes[0].get_yscale() == "log"
    assert "1/\\tau" in figs["w_vs_rate"].axes[0].get_xlabel()
    # the reference lines are in the legends, and the three windows' bounds are numbers
    legend = [t.get_text() for t in figs["largest_cluster"].axes[0].get_legend().get_texts()]
    assert any("isostatic" in t and "= 3" in t for t in legend)
    cs = a.results[1]["cluster_sizes"]
    lo, hi = cs["across"]["range"]
    texts = [t.get_text() for ax in figs["cluster_sizes"].axes for t in ax.get_legend().get_texts()]
    assert any(f"{lo:.3f}" in t and f"{hi:.3f}" in t for t in texts)
    assert cs["before"]["range"] == [None, lo] and cs["after"]["range"] == [hi, None]
    plt.close("all")


def test_two_rates_draw_no_line_and_say_so(tmp_path):
    from protocols.analysis import analyze, analyze_figures

    rng = np.random.default_rng(11)
    runs = []
    for r in (1e-4, 1e-3):
        finite_rate_run(tmp_path / f"rate_{r:g}", rng, w=0.5 * r**0.3, rate=r, n_samples=4, labels=False)
        runs.append({"shear_rate": r, "effective_rate": r, "dir": f"rate_{r:g}"})
    (tmp_path / "index.json").write_text(json.dumps({"protocol": "finite-rate", "runs": runs}))
    a = analyze.compute(tmp_path, n_boot=0)
    fig = analyze_figures.w_vs_rate(a.runs, a.series)
    ax = fig.axes[0]
    assert len(ax.get_lines()) == 0 or all(len(line.get_xdata()) <= 2 for line in ax.get_lines())
    assert any("no line" in t.get_text() for t in ax.texts)
    assert "skipped" in a.results[0]["redundant_fraction"]  # a run without n_independent, n_redundant
