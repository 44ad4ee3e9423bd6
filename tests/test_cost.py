"""The cost model (protocols.framework.cost): dry runs that prepare and write nothing and give time and peak
memory for every protocol; the memory refusal before anything is allocated."""

import os
import subprocess
import sys

import pytest

from jamjax.errors import InputError
from protocols.cli import main
from protocols.framework import cost, runner
from protocols.framework import scene as scene_mod
from protocols.frictional_shear import FrictionalShear

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture
def nothing_runs(monkeypatch, tmp_path):
    """A dry run must not prepare (start), time the kernels (estimate) or write anything."""

    def refuse(*a, **k):
        raise AssertionError("a dry run prepared or timed something")

    monkeypatch.setattr(runner.Protocol, "start", refuse)
    monkeypatch.setattr(FrictionalShear, "start", refuse)
    monkeypatch.setattr(FrictionalShear, "estimate", refuse)
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.parametrize("name", scene_mod.bundled_scenes())
def test_a_dry_run_gives_time_and_memory_for_every_bundled_scene(name, nothing_runs, capsys):
    assert main(["run", name, "--dry-run"]) == 0
    out = capsys.readouterr().out
    lines = [line for line in out.splitlines() if line.startswith("estimated cost:")]
    sc = scene_mod.load(name)
    rates = sc.config["protocol"].get("shear_rate")
    if isinstance(rates, list):  # one line per rate and a total
        assert len(lines) == len(rates) + 1 and lines[-1].startswith("estimated cost: total")
        for r, line in zip(rates, lines):
            assert line.startswith(f"estimated cost: rate {r:g}") and "peak memory" in line
    else:
        assert len(lines) == 1 and "peak memory" in lines[0] and " s" in lines[0]
    assert "basis:" in out and "available" in out and "no estimate" not in out
    assert list(nothing_runs.iterdir()) == []  # nothing written


def test_the_model_counts_the_work_of_each_protocol():
    rate = scene_mod.load("frictional-rate-small", ["protocol.shear_rate=1e-4"])
    slow = scene_mod.load("frictional-rate-small", ["protocol.shear_rate=1e-5"])
    # ten times the DEM steps per cycle: each cycle its steps and the setup's force pass, the same
    # host calls (one per saved chunk of 50 cycles)
    dyn = [
        dict(cost.estimate(s).parts)[k]
        for s, k in ((rate, "10000 cycles x 27 DEM steps"), (slow, "10000 cycles x 268 DEM steps"))
    ]
    steps = [d - 200 * cost.CYCLE_S for d in dyn]  # then 200 end-of-call rebuilds of REBUILD_STEPS steps each
    r = 200 * cost.REBUILD_STEPS / 10000
    assert steps[1] / steps[0] == pytest.approx((269 + r) / (28 + r)) and dyn[1] > dyn[0]
    qs = cost.estimate(
        scene_mod.load("frictional-quasistatic-small", ["protocol.relax=damped", "protocol.max_relax_steps=20000"])
    )
    assert any("~2e+04 DEM steps" in what for what, _ in qs.parts)  # min(typical 1e5, the cap 2e4)
    assert any("not known in advance" in b for b in qs.basis)
    big = cost.estimate(scene_mod.load("dem-run-small", ["system.n=25600"]))
    small = cost.estimate(scene_mod.load("dem-run-small"))
    base = cost.BASE_BYTES["dem-run"]
    assert big.peak_bytes - base == pytest.approx(100 * (small.peak_bytes - base))
    aqs = cost.estimate(scene_mod.load("frictionless-aqs-small"))
    assert [w.split()[-1] for w, _ in aqs.parts] == ["start-up", "steps", "minimisations", "steps", "figures"]


def test_threads_are_the_samples_up_to_the_cores(monkeypatch):
    monkeypatch.setattr(cost, "cores", lambda: 2)
    one = scene_mod.load("dem-run-small", ["system.samples=1"])
    four = scene_mod.load("dem-run-small", ["system.samples=4"])
    assert cost._threads(one.config) == 1 and cost._threads(four.config) == 2
    assert cost._rounds(four.config) == 2
    # a sample alone with particles enough for two parts of SPLIT_PART_MIN runs over both threads
    assert cost._dem_rounds(four.config, 16384) == 2 and cost._dem_rounds(one.config, 2000) == 1
    assert cost._dem_rounds(one.config, 16384) == 1 / (2 * cost.SPLIT_EFFICIENCY)
    big = cost.estimate(scene_mod.load("dem-run-small", ["system.samples=1", "system.n=16384"]))
    assert "each split over 2 threads" in big.basis[0]


def test_memory_refusal_names_the_estimate_and_what_is_available(monkeypatch, tmp_path):
    monkeypatch.setattr(cost, "available_bytes", lambda: (int(1e9), "MemAvailable in /proc/meminfo"))
    sc = scene_mod.load("dem-run-small", ["system.n=1000000"])
    with pytest.raises(
        InputError,
        match=r"system\.n = 1000000 x system\.samples = 3: estimated peak memory 8\.4 GB, 1 GB available .*--force",
    ):
        cost.check_memory(sc)
    assert cost.check_memory(sc, force=True).peak_bytes > 1e9
    from protocols.dem_run import DEMRun

    with pytest.raises(InputError, match="estimated peak memory"):
        runner.run(DEMRun(sc), tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_available_memory_is_read_from_proc_meminfo():
    avail, source = cost.available_bytes()
    assert avail > 0 and ("MemAvailable" in source or "sysconf" in source)


def test_a_huge_n_is_refused_before_anything_is_allocated(tmp_path):
    """`jamjax run dem-run-small --set system.n=100000000`: exit 2, one line, no folder."""
    out = tmp_path / "huge"
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "protocols.cli",
            "run",
            "dem-run-small",
            "--set",
            "system.n=100000000",
            "--out",
            str(out),
        ],
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": ROOT},
        capture_output=True,
        text=True,
        timeout=120,
    )
    err = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(err) == 1, p.stderr
    assert "estimated peak memory" in err[0] and "available" in err[0] and "--force" in err[0]
    assert not out.exists() and list(tmp_path.iterdir()) == []
