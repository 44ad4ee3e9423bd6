"""How the analysis' force threshold changes the contact network, measured on saved frames.

For every frame of the given run folders (their ``trajectory.h5`` contact lists), the
distribution of ``|f_n| / <|f_n|>`` and, for each threshold, the contacts left out and the
change of Z_mu and of the rattler count against no threshold, with the run's own rattler rule,
mu and delta_m. Writes ``benchmarks/results/force_threshold.json``.

    python benchmarks/bench_force_threshold.py RUN_DIR [RUN_DIR ...]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import tomllib

import h5py
import numpy as np

import rigidity

THRESHOLDS = (0.0, 1e-12, 1e-9, 1e-6, 1e-4, 1e-3, 1e-2)
RESULTS = pathlib.Path(__file__).parent / "results"


def measure(run: pathlib.Path) -> dict:
    path = run / "trajectory.h5"
    with h5py.File(path, "r") as h:
        sc = tomllib.loads(h.attrs["scene"])
        s_n, f_n = h["strain"].shape
    kind = sc["protocol"]["kind"]
    an, mu = sc.get("analysis", {}), float(sc.get("mechanics", {}).get("mu", 1.0))
    rule = an.get("rattlers", "auto")
    rule = {"auto": "frictional" if kind == "finite-rate" else "force_balanced"}.get(rule, rule)
    ratios, rows = [], {t: dict(left_out=0, frames_changed=0, dz_mu=[], drattlers=[]) for t in THRESHOLDS}
    contacts = 0
    for b in range(s_n):
        for f in range(f_n):
            snap = rigidity.read_jamjax(path, sample=b, frame=f)
            if snap.pairs is None or len(snap.pairs) == 0:
                continue
            fn = np.abs(snap.f_n)
            contacts += len(fn)
            ratios.append(fn / fn.mean())
            base = None
            for t in THRESHOLDS:
                a = rigidity.analyse(
                    snap, 3, 2, mu=mu, rattlers=rule, delta_m=float(an.get("delta_m", 1e-12)), force_threshold=t
                )
                if base is None:
                    base = a
                r = rows[t]
                r["left_out"] += a["n_weak"]
                r["frames_changed"] += int(a["n_weak"] > 0)
                r["dz_mu"].append(a["z_mu"] - base["z_mu"])
                r["drattlers"].append(a["n_rattlers"] - base["n_rattlers"])
    ratio = np.concatenate(ratios) if ratios else np.zeros(0)
    table = {
        f"{t:g}": dict(
            contacts_left_out=r["left_out"],
            frames_changed=r["frames_changed"],
            max_abs_dz_mu=float(np.nanmax(np.abs(r["dz_mu"]))) if np.isfinite(r["dz_mu"]).any() else 0.0,
            frames_with_other_z_mu=int(np.sum(np.abs(np.nan_to_num(r["dz_mu"])) > 0)),
            max_extra_rattlers=int(np.max(r["drattlers"])) if r["drattlers"] else 0,
        )
        for t, r in rows.items()
    }
    quant = {f"{q:g}": float(np.quantile(ratio, q)) for q in (1e-5, 1e-4, 1e-3, 1e-2)} if ratio.size else {}
    below = {f"{t:g}": int((ratio <= t).sum()) for t in (1e-14, 1e-12, 1e-9, 1e-6, 1e-4, 1e-3)}
    return dict(
        run=str(run),
        kind=kind,
        frames=s_n * f_n,
        contacts=contacts,
        ratio_quantiles=quant,
        contacts_at_or_below=below,
        thresholds=table,
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--out", default=str(RESULTS / "force_threshold.json"))
    args = ap.parse_args()
    res = [measure(pathlib.Path(r)) for r in args.runs]
    for r in res:
        print(json.dumps(r, indent=1))
    pathlib.Path(args.out).write_text(json.dumps(res, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
