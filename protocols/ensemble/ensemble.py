"""``jamjax run SCENE --out DIR --scheduler local | tcp://HOST:PORT``: a finite-rate or quasi-static
frictional scene as an ensemble of tasks on Dask (``distributed``), the driver side (:data:`KINDS`;
an ``aqs`` scene is refused, :data:`WHY_NOT`).

The work splits into tasks of (rate, sample, strain segment) (:mod:`protocols.ensemble.tasks`; a
quasi-static scene has no rate: one entry, ``rate`` None): sample ``s`` of a rate is its own
one-sample run (``system.seed + s``), a segment is ``--segment`` cycles (strain steps: an affine
step and its relaxation, for quasi-static; a multiple of ``outputs.save_every``; default 10
checkpoint intervals), and a sample's segments run in order, each resuming from the checkpoint
where the previous one ended. The driver

- plans the tasks (``DIR/tasks/plan.json``: the scene and the segment length; a ``--resume`` with a
  different scene is refused, naming the keys, as the runner does);
- takes the run folder's lock (:func:`protocols.framework.folder.run_lock`: a second driver is refused);
- starts a ``LocalCluster`` (``--workers`` processes of ``--threads-per-worker`` threads; default
  one single-threaded worker per core) or connects to the scheduler at ``tcp://HOST:PORT``;
- skips every task whose result file is complete (checksum verified; ``run.log`` names each one and
  counts them), redoes one whose file is missing, partial or damaged, and submits the others with
  Dask ``retries`` (a task that raised) on top of the scheduler's resubmission of the tasks of a
  worker that died (``distributed.scheduler.allowed-failures``): a retried task resumes from its
  sample's last checkpoint;
- logs one ``run.log`` line per task (worker, start, end, retries) and shows one progress line
  (:mod:`protocols.ensemble.ensemble_progress`);
- gathers the results into the usual run folder (:mod:`protocols.ensemble.gather`).

Without ``--scheduler`` nothing here runs: the scene runs in one process as a batch
(:func:`protocols.framework.runner.run`). The rows of the ensemble are those of one-sample runs, bit for bit,
whatever the scheduler, the number of workers or the segment length (docs/scaling.md says why a
batch of several samples differs from them in the last digits).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import pathlib
import shutil
import time

from jamjax.errors import InputError
from protocols.ensemble import gather as gather_mod
from protocols.ensemble import tasks as tk
from protocols.ensemble.ensemble_progress import Progress, task_line
from protocols.framework.folder import RunLog, created_folder, run_lock

PLAN_FORMAT = "jamjax-ensemble-1"
RETRIES = 3  # Dask retries of a task that raised (a worker that died is resubmitted by the scheduler)
ALLOWED_FAILURES = 5  # workers a task may see die under it (the LocalCluster's scheduler)
CONNECT_TIMEOUT = "10s"
OUTPUTS = ("steps.csv", "trajectory.h5", "summary.json", "checkpoint.npz", "index.json")


@dataclasses.dataclass(frozen=True)
class Scheduler:
    """``address`` ``"local"`` or ``tcp://HOST:PORT``; ``workers``, ``threads``: the LocalCluster's."""

    address: str
    workers: int | None = None
    threads: int | None = None

    def describe(self) -> str:
        if self.address != "local":
            return self.address
        return f"local ({self.workers} workers x {self.threads} threads)"


def cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def parse_scheduler(address: str, workers: int | None, threads: int | None) -> Scheduler:
    """Check ``--scheduler``, ``--workers``, ``--threads-per-worker`` (one-line InputError)."""
    for flag, v in (("--workers", workers), ("--threads-per-worker", threads)):
        if v is not None and v < 1:
            raise InputError(f"{flag} {v}: need at least 1")
    if address == "local":
        t = threads or 1
        w = workers or max(1, cores() // t)
        return Scheduler("local", w, t)
    if not address.startswith("tcp://") or ":" not in address[len("tcp://") :]:
        raise InputError(f"--scheduler {address!r}: expected 'local' or tcp://HOST:PORT (a running Dask scheduler)")
    if workers is not None or threads is not None:
        raise InputError(
            f"--workers and --threads-per-worker set up a LocalCluster; the cluster at {address} has its own workers: "
            "drop them or use --scheduler local"
        )
    return Scheduler(address)


@contextlib.contextmanager
def client_for(spec: Scheduler):
    """A ``distributed.Client`` of the LocalCluster it starts or of the scheduler at the address."""
    import dask
    from distributed import Client, LocalCluster

    if spec.address == "local":
        env = {"NUMBA_NUM_THREADS": str(spec.threads), "OMP_NUM_THREADS": str(spec.threads)}
        with dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_FAILURES}):
            cluster = LocalCluster(
                n_workers=spec.workers,
                threads_per_worker=spec.threads,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.CRITICAL,
                env=env,
            )
            try:
                with Client(cluster) as client:
                    yield client
            finally:
                cluster.close()
        return
    try:
        client = Client(spec.address, timeout=CONNECT_TIMEOUT)
    except (OSError, TimeoutError) as e:
        raise InputError(
            f"--scheduler {spec.address}: no Dask scheduler answers there ({type(e).__name__}: {e}); start one "
            "(`dask scheduler`, or dask-jobqueue: docs/scaling.md) or use --scheduler local"
        ) from None
    with client:
        yield client


KINDS = ("finite-rate", "quasi-static")  # the protocols whose sample s is the one-sample run of seed + s
WHY_NOT = {
    "aqs": "an aqs batch draws its annealing noise for the whole batch and stops every sample together at "
    "protocol.stop_after_jammed, so its samples are not one-sample runs"
}


def plan(scene, segment: int | None) -> tuple[list, int]:
    """``([(rate_index, rate, rate scene, [Task])], segment)`` of a finite-rate scene (one entry per
    rate) or of a quasi-static one (one entry, ``rate`` None)."""
    from protocols import frictional_shear as fs

    if scene.kind not in KINDS:
        why = f" ({WHY_NOT[scene.kind]})" if scene.kind in WHY_NOT else ""
        raise InputError(
            f"--scheduler is supported for {' and '.join(KINDS)} scenes; protocol.kind = {scene.kind!r} runs in one "
            f"process{why}: drop --scheduler"
        )
    split = fs.rate_scenes(scene)  # None for one rate or a quasi-static scene (their rules checked)
    if split is None:
        rate = float(scene.config["protocol"]["shear_rate"]) if scene.kind == "finite-rate" else None
        split = [(rate, scene)]
    oc = scene.config["outputs"]
    se = oc["save_every"]
    segment = 10 * oc["checkpoint_every"] if segment is None else segment
    if segment < 1 or segment % se:
        raise InputError(
            f"--segment {segment}: a segment must be a positive multiple of outputs.save_every = {se} cycles"
        )
    out = []
    for i, (rate, one) in enumerate(split):
        fs.FrictionalShear(one)  # the rules across keys (nothing is prepared)
        n = fs.n_cycles(one.config, _start_strain(one))
        bounds = [(a, min(a + segment, n)) for a in range(0, n, segment)] or [(0, 0)]
        tasks = [
            tk.Task(i, rate, s, a, b, final=b == bounds[-1][1])
            for s in range(one.config["system"]["samples"])
            for a, b in bounds
        ]
        out.append((i, rate, one, tasks))
    return out, segment


def _start_strain(scene) -> float:
    f = scene.data_file()
    if f is None:
        return 0.0
    from jamjax import lammps_io

    return float(lammps_io.read_data(f).packing.strain)


def _check_plan(root: pathlib.Path, scene, segment: int, given: int | None, resume: bool) -> int:
    """Write the plan, or on ``resume`` check it against the one the folder holds (and use its segment)."""
    import json

    from protocols.framework.outputs import write_summary
    from protocols.framework.runner import _config_diff
    from protocols.frictional_shear import FrictionalShear

    path = root / "plan.json"
    if resume:
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise InputError(f"--resume: {path} cannot be read ({type(e).__name__}); start again with --overwrite")
        diff = _config_diff(old["config"], scene.config, FrictionalShear.extendable)
        if diff:
            raise InputError(
                f"{path}: the ensemble was started with a different scene: {'; '.join(diff)}. Resume with the scene "
                "(and --set values) it was started with, or start again with --overwrite"
            )
        if given is not None and given != old["segment"]:
            raise InputError(
                f"--segment {given}: the ensemble in {root.parent} was started with --segment {old['segment']}"
            )
        return int(old["segment"])
    root.mkdir(parents=True, exist_ok=True)
    write_summary(path, dict(format=PLAN_FORMAT, config=scene.config, segment=segment))
    return segment


def run_ensemble(
    scene,
    out_dir,
    spec: Scheduler,
    *,
    segment=None,
    resume=False,
    overwrite=False,
    progress=True,
    force=False,
    log=print,
) -> dict:
    """Run a finite-rate or quasi-static scene as Dask tasks into ``out_dir`` (see the module docstring)."""
    from protocols.framework import cost

    out_dir = pathlib.Path(out_dir)
    root = out_dir / "tasks"
    rates, seg = plan(scene, segment)
    cost.check_memory(scene, force)
    t_start = time.time()
    with created_folder(out_dir), run_lock(out_dir):
        held = [f for f in OUTPUTS if (out_dir / f).exists()] + ["tasks/"] * root.exists()
        if resume and not (root / "plan.json").exists():
            raise InputError(f"--resume: {out_dir} holds no ensemble (tasks/plan.json); run without --resume to start")
        if not resume and held and not overwrite:
            raise InputError(
                f"{out_dir} already holds a run ({', '.join(held)}); use --resume to continue it, --overwrite to "
                "replace it, or another --out"
            )
        if resume:
            seg = _check_plan(root, scene, seg, segment, True)
            rates, _ = plan(scene, seg)
        with client_for(spec) as client:
            if overwrite and not resume:
                shutil.rmtree(root, ignore_errors=True)
                for f in [*OUTPUTS, "run.log"]:
                    (out_dir / f).unlink(missing_ok=True)
                _check_plan(root, scene, seg, segment, False)
            elif not resume:
                _check_plan(root, scene, seg, segment, False)
            log = RunLog(log, out_dir / "run.log")
            log.commit()
            return _drive(client, scene, rates, seg, root, out_dir, spec, resume, progress, force, log, t_start)


def _drive(client, scene, rates, seg, root, out_dir, spec, resume, progress, force, log, t_start) -> dict:
    from distributed import wait

    session = f"{int(t_start)}-{os.getpid()}"
    all_tasks = [t for _, _, _, ts in rates for t in ts]
    log(
        f"ensemble: {scene.kind} scene {scene.config['scene']['name']!r} into {out_dir}{' (resumed)' if resume else ''}"
        f": {_what(rates)}, {len(all_tasks)} tasks of up to {seg} cycles, scheduler {spec.describe()}"
    )
    info = {
        i: (rate, _start_strain(one), one.config["protocol"]["dg"], one.config["system"]["samples"])
        for i, rate, one, _ in rates
    }
    bar = Progress(all_tasks, info, show=progress)
    futures, skipped, redone = {}, 0, 0
    for i, rate, one, ts in rates:
        prev = {}
        for t in sorted(ts, key=lambda t: (t.sample, t.first)):
            why = tk.check_result(tk.result_path(root, t), t)
            if why is None:
                log(f"task {t.label()}: finished before (result verified), skipped")
                bar.skip(t)
                skipped += 1
                continue
            if why != "missing":
                log(f"task {t.label()}: result file {why}; redone")
                redone += 1
            fut = client.submit(
                tk.run_task,
                t,
                one,
                str(root),
                session,
                prev.get(t.sample),
                force,
                key=f"jamjax-{session}-{t.key}",
                retries=RETRIES,
                priority=-t.first,
            )
            futures[fut.key] = (t, fut)
            prev[t.sample] = fut
    log(f"ensemble: {skipped} finished tasks skipped, {redone} damaged ones redone, {len(futures)} to run")
    failed = []
    pending = {fut for _, fut in futures.values()}
    try:
        while pending:
            try:
                done, pending = wait(pending, timeout=1.0, return_when="FIRST_COMPLETED")
            except TimeoutError:
                done = set()
            for fut in done:
                t, _ = futures[fut.key]
                if fut.status == "finished":
                    meta = fut.result()
                    why = tk.check_result(tk.result_path(root, t), t)
                    if why is not None:
                        failed.append(f"task {t.label()}: its result file is {why} after the task")
                        continue
                    log(task_line(t, meta, session))
                    bar.finish(t)
                else:
                    exc = fut.exception()
                    failed.append(f"task {t.label()}: {type(exc).__name__}: {exc}")
                    log(f"task {t.label()}: FAILED: {type(exc).__name__}: {exc}")
            mine = {k for keys in client.processing().values() for k in keys}  # on a worker: queued or running
            slots = sum(client.nthreads().values())
            bar.update(running=min(slots, sum(1 for k in mine if k in futures)))
    finally:
        bar.close()
    if failed:
        log(f"ensemble: {len(failed)} tasks failed; the finished ones are kept: rerun with --resume to redo the rest")
        return dict(
            protocol=scene.kind,
            failed_samples=sorted({f.split(":")[0] for f in failed}),
            problems=failed,
            tasks_failed=len(failed),
        )
    summary = gather_mod.gather(
        [(i, rate, one, ts) for i, rate, one, ts in rates],
        root,
        out_dir,
        len(rates) > 1 or _is_list(scene),
        spec.describe(),
        t_start,
    )
    summary["ensemble_tasks"] = dict(total=len(all_tasks), skipped=skipped, redone=redone, ran=len(futures))
    log(f"ensemble: gathered {len(all_tasks)} task results into {out_dir}")
    return summary


def _what(rates) -> str:
    if rates[0][1] is None:
        return f"{rates[0][2].config['system']['samples']} samples (quasi-static)"
    return f"{len(rates)} rate(s)"


def _is_list(scene) -> bool:
    return isinstance(scene.config["protocol"].get("shear_rate"), list)


def wanted(args) -> bool:
    """The ``jamjax run`` arguments ask for an ensemble (one of its flags is set)."""
    return any(getattr(args, k, None) is not None for k in ("scheduler", "workers", "threads_per_worker", "segment"))


def run_cli(args) -> dict:
    """``jamjax run`` with ``--scheduler`` (cli.py's dispatch)."""
    import jamjax  # noqa: F401  (float64 on)
    from protocols.framework import scene as scene_mod
    from protocols.framework.folder import check_folder

    if args.scheduler is None:
        raise InputError("--workers, --threads-per-worker and --segment need --scheduler local (or tcp://HOST:PORT)")
    spec = parse_scheduler(args.scheduler, args.workers, args.threads_per_worker)
    sc = scene_mod.load(args.scene, args.set)
    if args.dry_run:
        from protocols import cli

        plan(sc, args.segment)
        return cli._run_scene(args.scene, None, args.set, False, False, dry_run=True)
    if not args.out:
        raise InputError("jamjax run: --out DIR is required (or ask for --dry-run)")
    check_folder(pathlib.Path(args.out))
    return run_ensemble(
        sc,
        args.out,
        spec,
        segment=args.segment,
        resume=args.resume,
        overwrite=args.overwrite,
        progress=not args.no_progress,
        force=args.force,
    )
