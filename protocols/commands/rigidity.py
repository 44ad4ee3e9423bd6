"""``jamjax rigidity FILE``: pebble-game summary of one snapshot: readable lines on a terminal (or with
``--text``), one JSON object with ``--json`` or when the output is piped (scripts read it)."""

import json
import sys
from pathlib import Path

FORMATS = ("auto", "jamjax", "lammps", "edgelist", "rigidlibrary")


def add_parser(subparsers):
    """Add the ``rigidity`` subcommand to an argparse ``subparsers`` object."""
    p = subparsers.add_parser(
        "rigidity",
        help="(k,l) pebble game and rigid clusters of one snapshot",
        description="Play the (k,l) pebble game on a contact network and print one JSON object.",
    )
    p.add_argument(
        "file",
        metavar="FILE",
        help="trajectory.h5 (or its run folder), LAMMPS dump, edge list or RigidLibrary Contact<snap>.dat",
    )
    p.add_argument(
        "--k",
        type=int,
        default=None,
        help="pebbles per node (2 frictionless, 3 frictional; default: the run's, else 2)",
    )
    p.add_argument(
        "--l", type=int, default=None, help="trivial motions (2 in the paper, 0 <= l < 2k; default: the run's, else 2)"
    )
    p.add_argument("--n", type=int, default=None, help="number of nodes (edge lists, pair dumps)")
    p.add_argument("--format", choices=FORMATS, default="auto")
    out = p.add_mutually_exclusive_group()
    out.add_argument("--json", action="store_true", help="print one JSON object (the default when piped)")
    out.add_argument("--text", action="store_true", help="print a readable summary (the default on a terminal)")
    p.add_argument("--sample", type=int, default=0, help="sample of a jamjax trajectory")
    p.add_argument("--frame", type=int, default=-1, help="frame of a jamjax or LAMMPS file")
    p.add_argument("--contacts", default=None, help="LAMMPS pair/local dump of the contacts")
    p.add_argument("--mu", type=float, default=None, help="friction coefficient (mobilization; default: the run's)")
    p.add_argument(
        "--rattlers",
        choices=("none", "frictionless", "frictional", "force_balanced"),
        default=None,
        help="recursive rattler removal before the game (default: the run's rule, else none)",
    )
    p.add_argument(
        "--contact-tol",
        type=float,
        default=None,
        help="overlap above which a pair is a contact (default: the run's, else 1e-11)",
    )
    p.add_argument(
        "--delta-m",
        type=float,
        default=None,
        help="mobilized if |f_t|/|f_n| > mu - delta_m (default: the run's, else 1e-12)",
    )
    p.add_argument(
        "--force-threshold",
        type=float,
        default=None,
        help="contacts with |f_n| <= this x mean |f_n| carry no force and are left out (default: the run's, else 0)",
    )
    p.add_argument(
        "--method",
        choices=("pebble", "matrix"),
        default="pebble",
        help="pebble game, or the rank of the rigidity matrix (SVD, needs branch vectors)",
    )
    p.add_argument(
        "--tol",
        type=float,
        default=None,
        help="--method matrix: singular values <= tol are zero (default: NumPy's rule)",
    )
    return p


def _matrix_summary(snap, args, rule):
    """Counts from the rigidity matrix (jamjax.rigidity_matrix, imported only here: JAX)."""
    import numpy as np

    import rigidity
    from jamjax.rigidity_matrix import RigidityMatrix

    n = snap.n_particles
    if snap.pairs is None:
        if snap.positions is None or snap.radii is None:
            raise ValueError("snapshot has neither contacts nor positions and radii")
        c = rigidity.Contacts(contact_tol=args.contact_tol).compute(snap.positions, snap.radii, snap.box)
        pairs, branch, mob = c.pairs, c.branch, c.mobilized
    else:
        pairs, branch, mob = snap.pairs, snap.branch, snap.mobilized
        if mob is None and args.mu is not None and snap.f_n is not None and snap.f_t is not None:
            mob = rigidity.mobilized(snap.f_n, snap.f_t, args.mu, args.delta_m)
        if snap.f_n is not None and args.force_threshold > 0:
            carry = rigidity.force_carrying(snap.f_n, args.force_threshold)
            pairs, mob = pairs[carry], None if mob is None else np.asarray(mob)[carry]
            branch = None if branch is None else np.asarray(branch)[carry]
    if branch is None:
        raise ValueError(
            "--method matrix needs branch vectors (positions and the cell); this "
            "file has contacts only: use --method pebble"
        )
    keep = np.ones(len(pairs), bool)
    if rule is not None:
        keep = rigidity.Rattlers(rule, mu=args.mu).compute(pairs, n, branch=branch, mobilized=mob).active
    sticking = None if (args.k == 2 or mob is None) else ~np.asarray(mob, bool)[keep]
    out = (
        RigidityMatrix(args.k, args.l, tol=args.tol)
        .compute(pairs[keep], np.asarray(branch)[keep], n, sticking=sticking, radii=snap.radii)
        .summary()
    )
    out.update(n_contacts=int(len(pairs)), z=2 * len(pairs) / n if n else float("nan"))
    return out


GENERIC = dict(k=2, l=2, mu=None, rattlers="none", contact_tol=1e-11, delta_m=1e-12, force_threshold=0.0)


def run_settings(path) -> dict:
    """The analysis settings a jamjax run used for its own rigidity columns, read from the resolved
    scene stored in its ``trajectory.h5``: k, l, mu, rattlers, contact_tol (``{}`` when the file
    has no scene), delta_m, force_threshold. Re-analysing a frame with them reproduces the run's
    steps.csv row."""
    import tomllib

    import h5py

    try:
        with h5py.File(path, "r", locking=False) as h:
            text = h.attrs.get("scene", None)
    except OSError:
        return {}
    if isinstance(text, bytes):
        text = text.decode()
    if not text:
        return {}
    try:
        sc = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return {}
    kind = sc.get("protocol", {}).get("kind")
    me, an = sc.get("mechanics", {}), sc.get("analysis", {})
    if kind == "aqs":
        return dict(
            k=2,
            l=2,
            mu=None,
            rattlers="frictionless",
            contact_tol=float(me.get("contact_tol", 1e-11)),
            delta_m=GENERIC["delta_m"],
            force_threshold=0.0,
        )
    if kind in ("finite-rate", "quasi-static"):
        frictional = bool(me.get("frictional", True))
        rule = an.get("rattlers", "auto")
        if rule == "auto":
            rule = "frictional" if kind == "finite-rate" else "force_balanced"
        return dict(
            k=3 if frictional else 2,
            l=int(an.get("l", 2)),
            mu=float(me.get("mu", 1.0)) if frictional else None,
            rattlers=rule,
            contact_tol=1e-11,
            delta_m=float(an.get("delta_m", 1e-12)),
            force_threshold=float(an.get("force_threshold", 0.0)),  # runs before the key had none
        )
    return {}


def _settings(args, fmt):
    """Fill the options the user left out: from the run for a jamjax trajectory, else GENERIC."""
    base = dict(GENERIC)
    source = "defaults"
    if fmt == "jamjax":
        found = run_settings(args.file)
        if found:
            base.update(found)
            source = "run"
    given = []
    for key in GENERIC:
        if getattr(args, key) is None:
            setattr(args, key, base[key])
        else:
            given.append(key)
    return source if not given else (f"{source}, " if source == "run" else "") + "given: " + ",".join(given)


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

    from protocols.framework import run_folders

    path = args.file
    if not Path(path).exists():
        return fail(f"{path}: no such file")
    if Path(path).is_dir() and (Path(path) / "trajectory.h5").exists():  # a run folder: its trajectory
        problem = run_folders.run_problem(path, "read")
        if problem:
            return fail(problem)
        path = args.file = str(Path(path) / "trajectory.h5")
    if Path(path).is_dir():
        return fail(f"{path} is a directory; give a file (a run's trajectory.h5, a LAMMPS dump, an edge list)")
    if Path(path).stat().st_size == 0:
        return fail(f"{path} is empty: there is no network to analyse")
    fmt = args.format if args.format != "auto" else _detect(path)
    if fmt == "jamjax":
        problem = run_folders.trajectory_problem(path, args.sample, args.frame)
        if problem:
            return fail(problem)
    source = _settings(args, fmt)
    if not (args.contact_tol > 0 and np.isfinite(args.contact_tol)):
        return fail(f"--contact-tol {args.contact_tol!r}: give a positive overlap (default 1e-11)")
    if args.mu is not None and not (args.mu >= 0 and np.isfinite(args.mu)):
        return fail(f"--mu {args.mu!r}: give a friction coefficient >= 0")
    if not (args.delta_m >= 0 and np.isfinite(args.delta_m)):
        return fail(f"--delta-m {args.delta_m!r}: give a tolerance >= 0 on |f_t|/|f_n| (default 1e-12)")
    if not (0 <= args.force_threshold < 1):
        return fail(f"--force-threshold {args.force_threshold!r}: give a fraction of the mean force in [0, 1)")
    if args.n is not None and args.n < 1:
        return fail(f"--n {args.n}: give the number of nodes, at least 1")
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
        if args.method == "matrix":
            out = _matrix_summary(snap, args, rule)
        else:
            out = rigidity.analyse(
                snap,
                k=args.k,
                l=args.l,
                mu=args.mu,
                rattlers=rule,
                contact_tol=args.contact_tol,
                delta_m=args.delta_m,
                force_threshold=args.force_threshold,
            )
    except UnicodeDecodeError:
        return fail(f"{path} is not a text file (not UTF-8); for a jamjax run give its trajectory.h5")
    except (ValueError, OSError) as exc:
        return fail(str(exc))
    if out.get("n_nodes", 1) == 0:
        return fail(f"{path}: no particles or contacts found; is it the right file and --format?")
    out.pop("_objects", None)
    out["file"] = str(path)
    out["format"] = fmt
    out["settings"] = dict(
        k=args.k,
        l=args.l,
        mu=args.mu,
        rattlers=args.rattlers,
        contact_tol=args.contact_tol,
        delta_m=args.delta_m,
        force_threshold=args.force_threshold,
        source=source,
    )
    if fmt == "jamjax":  # which configuration was analysed
        import h5py

        with h5py.File(path, "r", locking=False) as h:
            f = args.frame % h["saved_steps"].shape[0]
            out.update(
                sample=args.sample,
                frame=int(f),
                step=int(h["saved_steps"][f]),
                strain=float(h["strain"][args.sample, f]),
            )
    out = {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in out.items()}
    print(json.dumps(out) if args.json or not (args.text or sys.stdout.isatty()) else readable(out))
    return 0


def readable(out: dict) -> str:
    """A few lines a person reads: what was analysed, the counts, the clusters, the settings."""
    g = out.get
    where = str(g("file"))
    if g("sample") is not None:
        where += f", sample {g('sample')}, frame {g('frame')} (step {g('step')}, strain {g('strain'):.6g})"
    k, l = g("k", out["settings"]["k"]), g("l", out["settings"]["l"])
    z = g("z")
    lines = [
        where,
        f"  ({k},{l}) {'rigidity matrix' if g('method') == 'matrix' else 'pebble game'} on {g('n_nodes')} nodes, {g('n_edges')} contacts"
        + (f" (Z = {z:.4g})" if isinstance(z, (int, float)) else ""),
        f"  {g('n_independent')} independent, {g('n_redundant')} redundant, {g('n_free')} floppy modes",
    ]
    if g("n_rattlers") is not None:
        zs = ", ".join(f"{a} = {g(a):.4g}" for a in ("z_nr", "z_mu") if isinstance(g(a), (int, float)))
        lines.append(f"  {g('n_rattlers')} rattlers" + (f"; {zs}" if zs else ""))
    if g("n_clusters") is not None:
        big = g("largest_cluster")
        frac = f" ({big / g('n_nodes'):.3g} of the nodes)" if big is not None and g("n_nodes") else ""
        lines.append(f"  {g('n_clusters')} rigid clusters; the largest {big} nodes{frac}")
    st = out["settings"]
    lines.append("  settings (" + st["source"] + "): " + ", ".join(f"{a} = {st[a]}" for a in st if a != "source"))
    lines.append("  (--json for every number)")
    return "\n".join(lines)
