"""``jamjax analyze DIR``: the sub-command (its arguments and exit codes); the analysis is
:mod:`protocols.analysis.analyze`."""

from __future__ import annotations

import sys

from protocols.analysis import analyze


def add_parser(subparsers):
    """Add the ``analyze`` subcommand to an argparse ``subparsers`` object."""
    p = subparsers.add_parser(
        "analyze",
        help="fit the rigidity transition of a run directory and draw the paper's figures",
        description="Fit N_largest/N against Z_mu (Z_NR for AQS), W(rate), the "
        "cluster-size distributions and jumps; write DIR/analysis.json and PNG figures.",
    )
    p.add_argument(
        "dir", metavar="DIR", help="run directory (steps.csv, summary.json) or multi-rate directory (index.json)"
    )
    p.add_argument("--s-min", type=int, default=2, help="smallest cluster size in the power-law fit")
    p.add_argument(
        "--n-boot",
        type=int,
        default=200,
        help="bootstrap resamplings over samples "
        f"(used from {analyze.MIN_BOOT_SAMPLES} samples on; 0: sandwich errors, independent points)",
    )
    p.add_argument(
        "--half-width",
        type=float,
        default=None,
        help="half-width of the 'across' window in units of x (default 2 W, or 0.05 around a jump)",
    )
    p.add_argument(
        "--w-fit-rates",
        default=None,
        help="comma-separated nominal rates whose W enter the power law (default: the run's analysis.w_fit_rates; "
        "'all': every rate)",
    )
    p.add_argument("--no-figures", action="store_true", help="write analysis.json only")
    return p


def main(args) -> int:
    """Run the subcommand; print where the results are. Returns 0, or 2 on bad input."""
    try:
        rates = getattr(args, "w_fit_rates", None)
        if rates is not None:
            rates = [] if rates.strip() == "all" else [float(v) for v in rates.split(",") if v.strip()]
        out = analyze.analyze(
            args.dir,
            s_min=args.s_min,
            n_boot=args.n_boot,
            half_width=args.half_width,
            figures=not args.no_figures,
            w_fit_rates=rates,
        )
    except (ValueError, OSError) as e:
        print(f"jamjax analyze: error: {e}", file=sys.stderr)
        return 2
    print(f"analysis: {out['analysis']}")
    if out.get("figures"):
        print("figures: " + ", ".join(out["figures"].values()))
    return 0
