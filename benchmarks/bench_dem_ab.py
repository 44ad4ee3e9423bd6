"""The numba DEM engine before and after a change, each against LAMMPS, in one run.

Runs ``bench_dem.py``'s one-core worker (jamjax numba B = 1 and 4 at N = 2000, B = 1 at
N = 16384, settling and sheared, alternated with serial LAMMPS in one process pinned to one
core) and its whole-machine comparison (8 x N = 2000 on every core against one serial LAMMPS
process per core), once from a git worktree of ``--before`` (default: the commit before the
kernel work of docs/performance.md) and once from this tree, alternated (before, after, before,
after), so that both see the same machine within minutes. Each worker measures its own jamjax
against LAMMPS side by side; the before/after ratio compares the two workers' numba rows.
Writes ``benchmarks/results/dem_before_after.json``.
The machine is shared and noisy: each comparison runs ``--rounds`` times (default 3), one-core
rows keep their best, whole-machine ratios are given each and as their median.
Usage: ``python benchmarks/bench_dem_ab.py [--before REF] [--rounds R] [--out NAME] [--quick]`` (``--out``: the
results file's name under benchmarks/results/, default ``dem_before_after.json``).
"""

from __future__ import annotations

import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parent.parent
BEFORE = "dbb2bcb"  # main before the fused, vectorised numba DEM kernel


def worktree(ref: str) -> pathlib.Path:
    """A detached worktree of ``ref`` (made once, under the system's temporary folder)."""
    sha = subprocess.check_output(["git", "-C", str(ROOT), "rev-parse", "--short", ref], text=True).strip()
    path = pathlib.Path(tempfile.gettempdir()) / f"jamjax-bench-{sha}"
    if not (path / "benchmarks" / "bench_dem.py").exists():
        subprocess.check_call(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-f", str(path), sha])
    return path


def run(tree: pathlib.Path, args: list[str], cpus: set[int]) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    p = subprocess.run(
        [sys.executable, str(tree / "benchmarks" / "bench_dem.py"), *args],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tree,
        preexec_fn=lambda: os.sched_setaffinity(0, cpus),
        check=True,
    )
    return _last_json(p.stdout)


def _last_json(text: str) -> dict:
    """The last JSON object printed (the workers print one line; the driver an indented block)."""
    lines = text.strip().splitlines()
    if lines[-1].startswith("{"):
        return json.loads(lines[-1])
    start = max(i for i, line in enumerate(lines) if line == "{")
    return json.loads("\n".join(lines[start:]))


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo) and LLVM's name for it."""
    name = ""
    try:
        name = next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    import llvmlite.binding as ll

    return f"{name} ({ll.get_host_cpu_name()})"


def rows(core: dict) -> dict:
    """{(n, mode, row): particle-steps per CPU-second} of a one-core worker."""
    return {
        f"N={c['n']} {c['mode']} {k}": r["particle_steps_per_s_cpu"]
        for c in core["cases"]
        for k, r in c["rows"].items()
    }


def main():
    ref = sys.argv[sys.argv.index("--before") + 1] if "--before" in sys.argv else BEFORE
    quick = ["--quick"] if "--quick" in sys.argv else []
    rounds = int(sys.argv[sys.argv.index("--rounds") + 1]) if "--rounds" in sys.argv else 3
    trees = {"before": worktree(ref), "after": ROOT}
    cpus = sorted(os.sched_getaffinity(0))
    out_name = sys.argv[sys.argv.index("--out") + 1] if "--out" in sys.argv else "dem_before_after.json"
    out = {
        "before_ref": ref, "after_ref": "working tree", "cpu": cpu_model(), "cpus": cpus,
        "load_average_start": os.getloadavg(),
    }  # fmt: skip
    core = {k: [] for k in trees}
    machine = {k: [] for k in trees}
    for _ in range(1 if quick else rounds):
        for name, tree in trees.items():
            core[name].append(run(tree, ["--worker", "core", "--no-jax", *quick], {cpus[0]}))
            print(f"[one core] {name}: {rows(core[name][-1])}", file=sys.stderr, flush=True)
        for name, tree in trees.items():
            machine[name].append(
                run(tree, ["--machine-only", "--no-jax", "--no-write", *quick], set(cpus))["whole_machine"]
            )
            m = machine[name][-1]
            print(f"[machine] {name}: numba/LAMMPS {m['numba_over_lammps']:.2f}", file=sys.stderr, flush=True)
    table = []
    for key in rows(core["after"][0]):
        best = {k: max(rows(r)[key] for r in core[k]) for k in trees}
        table.append({"case": key, "before": best["before"], "after": best["after"]})
    for t in table:  # each numba row over the LAMMPS row of its own worker (best of the rounds)
        n_mode = " ".join(t["case"].split()[:2])
        for k in trees:
            lmp = max(rows(r)[f"{n_mode} lammps"] for r in core[k])
            t[f"{k}_over_lammps"] = t[k] / lmp
        t["after_over_before"] = t["after"] / t["before"]
    out.update({"one_core": core, "whole_machine": machine, "table": table, "load_average_end": os.getloadavg()})
    for t in table:
        print(
            f"{t['case']:28s} before {t['before']:.3g} after {t['after']:.3g} ({t['after_over_before']:.2f}x) "
            f"over LAMMPS {t['before_over_lammps']:.2f} -> {t['after_over_lammps']:.2f}"
        )
    for k in trees:
        w = sorted(m["numba_over_lammps"] for m in machine[k])
        c = sorted(m["numba_over_lammps_cpu"] for m in machine[k])
        # the median of an even count is the mean of the middle two (w[len // 2] was the upper one)
        out.setdefault("whole_machine_median", {})[k] = {"wall": statistics.median(w), "cpu": statistics.median(c)}
        print(f"whole machine {k}: numba / 2 LAMMPS, wall {w} (median {statistics.median(w):.2f}), cpu {c}")
    if not quick:
        (ROOT / "benchmarks" / "results" / out_name).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    if {"-h", "--help"} & set(sys.argv[1:]):  # the flags are read by hand: say what they are, run nothing
        print(__doc__)
        sys.exit(0)
    main()
