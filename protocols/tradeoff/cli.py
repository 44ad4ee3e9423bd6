"""``jamjax bench SCENE --knob NAME``: the subcommand's arguments and what it prints."""

from __future__ import annotations

import json
import pathlib

from protocols.tradeoff.knobs import KNOBS
from protocols.tradeoff.report import format_table
from protocols.tradeoff.run import run_knob


def main(args) -> int:
    values = args.values.split(",") if args.values else None
    res = run_knob(args.scene, args.knob, values, work=args.work)
    print(format_table(res))
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(res, indent=1, default=float) + "\n")
        print(f"saved {args.json}")
    return 0


def add_parser(sub) -> None:
    b = sub.add_parser(
        "bench", help="speed against accuracy of one knob on a bench-sized scene (reference run plus one run per value)"
    )
    b.add_argument("scene", help="a bundled scene name or .toml of the knob's protocol")
    b.add_argument(
        "--knob", required=True, choices=list(KNOBS), help="; ".join(f"{k}: {v.doc}" for k, v in KNOBS.items())
    )
    b.add_argument("--values", default="", help="comma-separated values (default: the knob's list)")
    b.add_argument("--work", default=None, help="folder for the runs (default: a temporary folder)")
    b.add_argument("--json", default="", help="also save the rows to this JSON file")
