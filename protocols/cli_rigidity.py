"""``jamjax rigidity FILE``: pebble-game summary of one snapshot as JSON."""
import json
import sys
from pathlib import Path

FORMATS = ("auto", "jamjax", "lammps", "edgelist", "rigidlibrary")


def add_parser(subparsers):
    """Add the ``rigidity`` subcommand to an argparse ``subparsers`` object."""
    p = subparsers.add_parser(
        "rigidity", help="(k,l) pebble game and rigid clusters of one snapshot",
        description="Play the (k,l) pebble game on a contact network and print one JSON object.")
    p.add_argument("file", metavar="FILE", help="trajectory.h5, LAMMPS dump, edge list or "
                   "RigidLibrary Contact<snap>.dat")
    p.add_argument("--k", type=int, default=2, help="pebbles per node (2 frictionless, 3 frictional)")
    p.add_argument("--l", type=int, default=2, help="trivial motions (2 in the paper, 0 <= l < 2k)")
    p.add_argument("--n", type=int, default=None, help="number of nodes (edge lists, pair dumps)")
    p.add_argument("--format", choices=FORMATS, default="auto")
    p.add_argument("--json", action="store_true", help="print JSON (the only output format)")
    p.add_argument("--sample", type=int, default=0, help="sample of a jamjax trajectory")
    p.add_argument("--frame", type=int, default=-1, help="frame of a jamjax or LAMMPS file")
    p.add_argument("--contacts", default=None, help="LAMMPS pair/local dump of the contacts")
    p.add_argument("--mu", type=float, default=None, help="friction coefficient (mobilization)")
    p.add_argument("--rattlers", choices=("none", "frictionless", "frictional", "force_balanced"),
                   default="none", help="recursive rattler removal before the game")
    p.add_argument("--contact-tol", type=float, default=1e-11)
    return p


def _detect(path):
    name = Path(path).name
    if name.endswith((".h5", ".hdf5")):
        return "jamjax"
    if name.startswith("Contact") and name.endswith(".dat"):
        return "rigidlibrary"
    try:
        with open(path) as fh:
            head = fh.readline()
    except UnicodeDecodeError:
        return "jamjax"
    return "lammps" if head.startswith("ITEM:") else "edgelist"


def run(args):
    """Run the subcommand; print the JSON summary. Returns 0, or 2 on bad input."""
    import numpy as np
    import rigidity

    def fail(msg):
        print(f"jamjax rigidity: error: {msg}", file=sys.stderr)
        return 2

    path = args.file
    if not Path(path).exists():
        return fail(f"{path}: no such file")
    fmt = args.format if args.format != "auto" else _detect(path)
    try:
        if fmt == "jamjax":
            snap = rigidity.read_jamjax(path, sample=args.sample, frame=args.frame)
        elif fmt == "lammps":
            snap = rigidity.read_lammps(path, contacts=args.contacts, frame=args.frame, n=args.n)
        elif fmt == "edgelist":
            snap = rigidity.read_edgelist(path, n=args.n)
        else:
            snap = rigidity.read_rigidlibrary(path)
        if args.n is not None and fmt in ("rigidlibrary",):
            snap.n_particles = max(snap.n_particles, args.n)
        rule = None if args.rattlers == "none" else args.rattlers
        out = rigidity.analyse(snap, k=args.k, l=args.l, mu=args.mu, rattlers=rule,
                               contact_tol=args.contact_tol)
    except (ValueError, OSError) as exc:
        return fail(str(exc))
    out.pop("_objects", None)
    out["file"] = str(path)
    out["format"] = fmt
    print(json.dumps({k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                      for k, v in out.items()}))
    return 0
