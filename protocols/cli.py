"""Command line: ``jamjax run SCENE --out DIR [--set section.key=value ...] [--resume | --overwrite]``,
``jamjax demo``, ``jamjax scenes``, ``jamjax rigidity FILE ...``, ``jamjax analyze DIR``.

Every failure ends here as one line on stderr (what, which value, what to do) and an exit status:
2 for bad input, 1 for a run in which a sample failed, 130 for an interrupt; ``--debug`` shows the
traceback as well.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

DEMO_SCENE = "frictionless-aqs-small"
# the demo shears both runs to strain 0.2 to stay within minutes. AQS without the scene's stop rule:
# at N = 128 the samples first jam at strain 0.07-0.15 and unjam again (a small system jams
# intermittently), so "every sample jammed for 0.04 at once" is not met by 0.2 and each sample
# would warn. The frictional part is frictional-rate-small at half the size, saved every 10 cycles
DEMO_AQS = ["protocol.gamma_max=0.2", "protocol.stop_after_jammed=0"]
DEMO_FRICTIONAL = (
    "frictional-rate-small",
    [
        "system.n=128",
        "system.samples=2",
        "protocol.gamma_max=0.2",
        "outputs.save_every=10",
        "outputs.checkpoint_every=500",
    ],
)


def _version() -> str:
    import importlib.metadata as md

    try:
        return md.version("jamjax")
    except md.PackageNotFoundError:
        return "unknown"


def _parser() -> argparse.ArgumentParser:
    from protocols.commands import analyze as cli_analyze
    from protocols.commands import rigidity as cli_rigidity
    from protocols.framework import registry

    p = argparse.ArgumentParser(prog="jamjax", description="Shear jamming and rigidity of sheared disks")
    p.add_argument("--version", action="version", version=f"jamjax {_version()}")
    p.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser(
        "run",
        help="run a scene (a TOML file or a bundled scene name)",
        description="Run a scene. Protocols ([protocol] kind): " + registry.describe(),
    )
    r.add_argument("scene", help="path to a scene .toml or a bundled scene name (see `jamjax scenes`)")
    r.add_argument("--out", help="output directory (required unless --dry-run)")
    r.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one scene value (TOML syntax); repeatable",
    )
    g = r.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint.npz")
    g.add_argument("--overwrite", action="store_true", help="replace a run already in DIR")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument(
        "--dry-run",
        action="store_true",
        help="print the resolved scene, the estimated time and peak memory (docs/cost-model.md); prepare and write nothing",
    )
    r.add_argument(
        "--force", action="store_true", help="run even if the estimated peak memory exceeds what is available"
    )
    r.add_argument(
        "--scheduler",
        metavar="local|tcp://HOST:PORT",
        help="run a finite-rate scene as Dask tasks (rate, sample, strain segment): a LocalCluster in this run, "
        "or the scheduler at the address (docs/scaling.md)",
    )
    r.add_argument("--workers", type=int, help="--scheduler local: worker processes (default: cores / threads)")
    r.add_argument("--threads-per-worker", type=int, help="--scheduler local: threads per worker (default 1)")
    r.add_argument(
        "--segment",
        type=int,
        metavar="CYCLES",
        help="--scheduler: cycles per task, a multiple of outputs.save_every (default 10 x outputs.checkpoint_every)",
    )
    d = sub.add_parser(
        "demo",
        help=f"run the bundled {DEMO_SCENE} scene and a small frictional finite-rate run at "
        "two rates, with their rigidity analysis and figures, and say where they are",
    )
    d.add_argument("--out", default="out/demo")
    d.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    sub.add_parser("scenes", help="list the bundled scenes")
    k = sub.add_parser("keys", help="every scene key of a protocol with its default, range and meaning")
    k.add_argument("kind", choices=list(registry.KINDS), help="the protocol ([protocol] kind)")
    cli_rigidity.add_parser(sub)
    cli_analyze.add_parser(sub)
    from protocols import tradeoff

    tradeoff.add_parser(sub)
    return p


def _run_scene(name, out, overrides, resume, progress, overwrite=False, dry_run=False, force=False) -> dict:
    import jamjax  # noqa: F401  (float64 on)
    from jamjax.errors import InputError
    from protocols.framework import cost, registry, runner
    from protocols.framework import scene as scene_mod
    from protocols.framework.folder import check_folder

    sc = scene_mod.load(name, overrides)
    module = registry.module(sc.kind)
    split = module.rate_scenes(sc) if hasattr(module, "rate_scenes") else None
    if dry_run:  # the cost model only: nothing is prepared, compiled or written
        ests = cost.dry_run(sc)
        if max((e.peak_bytes for e in ests), default=0) <= cost.available_bytes()[0]:
            for _, one in split or [(None, sc)]:
                registry.protocol(one.kind)(one)  # the rules across keys (cheap: nothing is prepared)
        return {"dry_run": True}
    if not out:
        raise InputError("jamjax run: --out DIR is required (or ask for --dry-run)")
    check_folder(pathlib.Path(out))
    cost.check_memory(sc, force)  # before a protocol allocates anything
    if split is None:
        protocol = registry.protocol(sc.kind)(sc)
        return runner.run(
            protocol, pathlib.Path(out), resume=resume, overwrite=overwrite, progress=progress, force=force
        )
    return runner.run_series(
        split,
        pathlib.Path(out),
        registry.protocol(sc.kind),
        resume=resume,
        overwrite=overwrite,
        progress=progress,
        force=force,
    )


def _commands(args) -> int:
    if args.command == "scenes":
        from protocols.framework.scene import bundled_scenes, load

        for name in bundled_scenes():
            print(f"{name:30s} {load(name).config['scene']['description']}")
        return 0
    if args.command == "rigidity":
        from protocols.commands import rigidity as cli_rigidity

        return cli_rigidity.run(args)
    if args.command == "keys":
        return _keys(args.kind)
    if args.command == "bench":
        from protocols import tradeoff

        return tradeoff.main(args)
    if args.command == "run":
        from protocols.ensemble import ensemble

        summary = (
            ensemble.run_cli(args)
            if ensemble.wanted(args)
            else _run_scene(
                args.scene,
                args.out,
                args.set,
                args.resume,
                not args.no_progress,
                args.overwrite,
                args.dry_run,
                args.force,
            )
        )
        if summary.get("dry_run"):
            return 0
    else:
        return _demo(args)
    out = pathlib.Path(args.out)
    if "runs" in summary:  # a rate series: the files are under rate_*/ (runner.run_series)
        print(f"results: {out / 'index.json'} (the rates), {out / 'summary.json'}; per rate:")
        for r in summary["runs"]:
            sub = out / r["dir"]
            print(f"  {sub / 'steps.csv'}, {sub / 'trajectory.h5'}, {sub / 'summary.json'}")
    else:
        print(
            f"results: {out / 'steps.csv'} (one row per sample and step), {out / 'trajectory.h5'}, "
            f"{out / 'summary.json'}"
        )
    if summary.get("figure"):
        print(f"figure:  {summary['figure']}")
    figs = summary.get("figures")
    if figs:
        print("figures: " + ", ".join(map(str, figs.values() if isinstance(figs, dict) else figs)))
    if summary.get("failed_samples"):
        print(
            f"jamjax: run finished with failed samples {summary['failed_samples']}: see the lines above and "
            f"{out / 'summary.json'} (problems)",
            file=sys.stderr,
        )
        return 1
    return 0


def _keys(kind: str) -> int:
    from protocols.framework import registry
    from protocols.framework.schema import COMMON, merge_schema

    for sec, fields in merge_schema(COMMON, registry.schema(kind)).items():
        for key, f in fields.items():
            rng = []
            if f.lo is not None:
                rng.append(f"{'>' if f.lo_open else '>='} {f.lo:g}")
            if f.hi is not None:
                rng.append(f"{'<' if f.hi_open else '<='} {f.hi:g}")
            if f.choices:
                rng.append("one of " + ", ".join(map(str, f.choices)))
            default = "required" if f.required else repr(f.default)
            name = "number or list" if f.type is object else f.type.__name__
            print(f"{sec + '.' + key:32s} {name:14s} default {default:12s} {' and '.join(rng):24s} {f.doc}")
    return 0


def _demo(args) -> int:
    """Frictionless AQS (out/aqs) and frictional finite rate at two rates (out/frictional)."""
    from protocols import rigidity_steps

    out = pathlib.Path(args.out)
    aqs = _run_scene(DEMO_SCENE, out / "aqs", DEMO_AQS + list(args.set), False, True, overwrite=True)
    rows = rigidity_steps.rows_from_steps(out / "aqs" / "steps.csv")  # the run analysed every step
    figs = rigidity_steps.plot_rigidity(rows, out / "aqs" / "trajectory.h5", out / "aqs")
    name, overrides = DEMO_FRICTIONAL
    fr = _run_scene(name, out / "frictional", overrides, False, True, overwrite=True)
    print(
        f"frictionless AQS: {out / 'aqs'}: steps.csv (with (2,2) rigid clusters of every step), trajectory.h5, "
        f"summary.json; figures {aqs.get('figure')}, " + ", ".join(map(str, figs))
    )
    fr_figs = fr.get("figures") or {}
    print(
        f"frictional finite rate (gdot = 1e-3, 1e-4): {out / 'frictional'}: index.json, rate_*/steps.csv, "
        f"analysis.json; figures " + ", ".join(map(str, fr_figs.values() if isinstance(fr_figs, dict) else fr_figs))
    )
    failed = (aqs.get("failed_samples") or []) + (fr.get("failed_samples") or [])
    if failed:
        print(f"jamjax: demo finished with failed samples {failed}: see summary.json", file=sys.stderr)
        return 1
    return 0


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "analyze":  # NumPy/SciPy only: no jamjax (JAX) import
        from protocols.commands import analyze as cli_analyze
        from protocols.framework import run_folders

        problem = run_folders.analyze_problem(args)  # before anything is read or written
        if problem:
            print(f"jamjax analyze: error: {problem}", file=sys.stderr)
            return 2
        return cli_analyze.main(args)
    from jamjax.errors import JamjaxError

    try:
        return _commands(args)
    except KeyboardInterrupt:
        print(
            "\njamjax: interrupted; a run that had started wrote a checkpoint: continue it with the same "
            "command and --resume",
            file=sys.stderr,
        )
        return 130
    except (JamjaxError, ValueError, OSError) as e:
        if args.debug:
            raise
        print(f"jamjax: error: {e}", file=sys.stderr)
        return 2
    except Exception as e:  # the last line of defence: one line, never a traceback without --debug
        if args.debug:
            raise
        print(
            f"jamjax: internal error: {type(e).__name__}: {e} (rerun with --debug for the traceback and report it)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
