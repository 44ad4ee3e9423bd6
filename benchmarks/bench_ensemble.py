"""Ensemble throughput (issue 21): a shortened ``frictional-rate-ladder`` (N = 128, 4 samples, one
rate gdot = 1e-4, strain 0 -> 0.02, i.e. 200 cycles) run by ``jamjax run`` in one process (the
batch of 4 samples), by ``--scheduler local`` with 1 and 2 workers (one task per sample), and with
2 workers at shorter segments (the overhead of the task split: every segment restores its sample
from the checkpoint, which rebuilds the start state).

Every configuration runs as its own ``jamjax run`` process from a cold start (imports, cluster
start, compilation and gathering included: what a user waits for). Throughput is sample-strain per
hour: samples x strain / wall hours. The load average (other jobs share the machine) is recorded
before and after each run. Writes ``benchmarks/results/ensemble_<rate>.json``.
Usage: ``python benchmarks/bench_ensemble.py [--quick] [--rate 1e-4]``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
SETS = [
    "system.n=128",
    "system.samples=4",
    "protocol.gamma_max=0.02",
    "outputs.plot=false",
    "analysis.w_fit_rates=[1e-4]",
]
SAMPLES, STRAIN, CYCLES = 4, 0.02, 200


def _run(out, extra, rate):
    cmd = [sys.executable, "-m", "protocols.cli", "run", "frictional-rate-ladder", "--out", str(out), "--no-progress"]
    cmd += [a for s in SETS + [f"protocol.shear_rate={rate:g}"] for a in ("--set", s)] + extra
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONWARNINGS="ignore")
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode:
        raise SystemExit(p.stderr[-2000:])
    summary = json.loads((out / "summary.json").read_text())
    ens = summary.get("ensemble", {})
    return dict(
        wall_s=wall,
        sample_strain_per_hour=SAMPLES * STRAIN / (wall / 3600),
        task_seconds=ens.get("task_seconds"),
        tasks=ens.get("tasks"),
        load_before=load0,
        load_after=os.getloadavg()[0],
        steps_csv=(out / "steps.csv").read_text(),
    )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="only 1 process and 2 workers")
    ap.add_argument("--rate", type=float, default=1e-4, help="the shear rate (default 1e-4)")
    args = ap.parse_args()
    configs = [("1 process (batch of 4)", [])]
    configs += (
        []
        if args.quick
        else [("LocalCluster, 1 worker, segment 200", ["--scheduler", "local", "--workers", "1", "--segment", "200"])]
    )
    configs += [
        ("LocalCluster, 2 workers, segment 200", ["--scheduler", "local", "--workers", "2", "--segment", "200"])
    ]
    if not args.quick:
        for seg in (100, 50, 20):
            configs.append(
                (
                    f"LocalCluster, 2 workers, segment {seg}",
                    ["--scheduler", "local", "--workers", "2", "--segment", str(seg)],
                )
            )
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, (name, extra) in enumerate(configs):
            r = _run(pathlib.Path(tmp) / f"run{k}", extra, args.rate)
            r["config"] = name
            rows.append(r)
            print(
                f"{name:40s} wall {r['wall_s']:7.1f} s  {r['sample_strain_per_hour']:6.3f} sample-strain/h  "
                f"tasks {r['tasks']}  task-s {r['task_seconds'] or 0:7.1f}  load {r['load_before']:.1f}->{r['load_after']:.1f}",
                flush=True,
            )
    ens = [r for r in rows if r["tasks"]]
    same = len({r["steps_csv"] for r in ens}) == 1
    base = rows[0]["sample_strain_per_hour"]
    two = next(r for r in rows if r["config"].startswith("LocalCluster, 2 workers, segment 200"))
    out = dict(
        scene="frictional-rate-ladder --set " + " ".join(SETS + [f"protocol.shear_rate={args.rate:g}"]),
        cores=os.cpu_count(),
        ensemble_rows_identical=same,
        ensemble_rows_equal_batch=ens[0]["steps_csv"] == rows[0]["steps_csv"],
        efficiency_2_workers=two["sample_strain_per_hour"] / (2 * base),
        rows=[{k: v for k, v in r.items() if k != "steps_csv"} for r in rows],
    )
    print(f"ensemble rows identical across configs: {same}; equal to the batch: {out['ensemble_rows_equal_batch']}")
    print(f"scaling efficiency, 2 workers against 1 process: {out['efficiency_2_workers']:.2f}")
    path = ROOT / "benchmarks" / "results" / f"ensemble_{args.rate:g}.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
