"""Ensemble throughput (issue 21): a shortened ``frictional-rate-ladder`` (default N = 128, 4 samples,
one rate gdot = 1e-4, strain 0 -> 0.02; ``--n``, ``--rate``, ``--strain`` lengthen it) run by ``jamjax run`` in one process (the
batch of 4 samples), by ``--scheduler local`` with 1 and 2 workers (one task per sample), and with
2 workers at shorter segments (the overhead of the task split: every segment restores its sample
from the checkpoint, which rebuilds the start state).

Every configuration runs as its own ``jamjax run`` process from a cold start (imports, cluster
start, compilation and gathering included: what a user waits for). Throughput is sample-strain per
hour: samples x strain / wall hours. The load average (other jobs share the machine) is recorded
before and after each run. Writes ``benchmarks/results/ensemble_<rate>.json``.
Scaling efficiency: the 2-worker throughput over twice the 1-worker one (one core each); the
2-worker run over the single process (whose batch already runs on every core) is given beside it.
Usage: ``python benchmarks/bench_ensemble.py [--quick] [--rate 1e-4] [--n 128] [--strain 0.02]``.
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
SAMPLES = 4


def sets(n: int, strain: float) -> list[str]:
    return [
        f"system.n={n}",
        f"system.samples={SAMPLES}",
        f"protocol.gamma_max={strain:g}",
        "outputs.plot=false",
        "analysis.w_fit_rates=[1e-4]",
    ]


def _run(out, extra, rate, n, strain):
    cmd = [sys.executable, "-m", "protocols.cli", "run", "frictional-rate-ladder", "--out", str(out), "--no-progress"]
    cmd += [a for s in sets(n, strain) + [f"protocol.shear_rate={rate:g}"] for a in ("--set", s)] + extra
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
        sample_strain_per_hour=SAMPLES * strain / (wall / 3600),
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
    ap.add_argument("--n", type=int, default=128, help="disks per sample (default 128)")
    ap.add_argument("--strain", type=float, default=0.02, help="strain of each sample (default 0.02)")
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
            r = _run(pathlib.Path(tmp) / f"run{k}", extra, args.rate, args.n, args.strain)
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
    one = next((r for r in rows if r["config"].startswith("LocalCluster, 1 worker")), None)
    out = dict(
        scene="frictional-rate-ladder --set "
        + " ".join(sets(args.n, args.strain) + [f"protocol.shear_rate={args.rate:g}"]),
        cores=os.cpu_count(),
        ensemble_rows_identical=same,
        ensemble_rows_equal_batch=ens[0]["steps_csv"] == rows[0]["steps_csv"],
        # scaling efficiency: 2 workers against twice 1 worker (one core each)
        efficiency_2_workers=two["sample_strain_per_hour"] / (2 * one["sample_strain_per_hour"]) if one else None,
        # against the single process, which already runs its batch on every core
        two_workers_over_one_process=two["sample_strain_per_hour"] / base,
        rows=[{k: v for k, v in r.items() if k != "steps_csv"} for r in rows],
    )
    print(f"ensemble rows identical across configs: {same}; equal to the batch: {out['ensemble_rows_equal_batch']}")
    if one:
        print(f"scaling efficiency, 2 workers against 2 x 1 worker: {out['efficiency_2_workers']:.2f}")
    print(f"2 workers against 1 process on every core: {out['two_workers_over_one_process']:.2f}")
    tag = f"{args.rate:g}" if (args.n, args.strain) == (128, 0.02) else f"{args.rate:g}_n{args.n}_strain{args.strain:g}"
    path = ROOT / "benchmarks" / "results" / f"ensemble_{tag}.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
