"""Speed against accuracy: ``jamjax bench SCENE --knob NAME [--values v1,v2,...]``.

For one knob (a scene key, or a few keys that go together), the scene is shrunk to a bench size
(:data:`BENCH`: tens of seconds a run), run once at a tight reference setting and once per value,
each in a fresh interpreter (so that compile time counts and the peak RSS is the run's own), and
every run is compared with the reference:

- wall time of ``runner.run`` (compilation included; import of JAX excluded), peak RSS;
- error of the series that matter, interpolated onto the reference's strains: pressure and shear
  stress (max |x - x_ref| / max |x_ref| over the compared window), Z_NR, Z_mu and the largest-cluster fraction (max |x - x_ref|);
  all up to the reference's first plastic event (past it two runs part for good: avalanches are
  chaotic); past jamming, the mean shear stress (relative to the reference's largest);
- the jamming strain (AQS: first E/N > e_tol; frictional: first largest-cluster fraction > 1/2)
  and the first plastic event (first strain after jamming where the shear stress drops by more
  than 1 % of the reference's largest stress), as |gamma - gamma_ref|.

Knobs that change the strain step (``Knob.common``) compare the series only at the strains both
runs have. Every run of a knob starts from the same state (AQS: one prepared LAMMPS data file,
shared by all runs; frictional: the scene's own seeded, FIRE-prepared start, one per sample), so the
differences are the knob's. ``run_knob`` returns the rows; ``benchmarks/bench_tradeoff.py`` runs
every knob and writes ``docs/speed-accuracy.md``, whose last section renders :data:`RECOMMENDED`:
each bundled scene's default of each key the harness measures (:data:`MEASURED_KEYS`) with the
table row that justifies it (tests/test_tradeoff.py fails when a scene drifts from it).

Modules: :mod:`~protocols.tradeoff.knobs` (BENCH, KNOBS, overrides_for),
:mod:`~protocols.tradeoff.run` (one run in a child interpreter, run_knob),
:mod:`~protocols.tradeoff.compare` (errors against the reference), :mod:`~protocols.tradeoff.report`
(table, Pareto plot), :mod:`~protocols.tradeoff.recommended` (RECOMMENDED, read from the data file
``recommended.json``), :mod:`~protocols.tradeoff.cli` (``jamjax bench``). Importing the package
imports no JAX (``jamjax bench --help`` lists the knobs).
"""

from protocols.tradeoff.cli import add_parser, main
from protocols.tradeoff.compare import SERIES, compare
from protocols.tradeoff.knobs import (
    AQS_PREPARE,
    BENCH,
    DT_CYCLE,
    DT_RATE,
    KNOBS,
    Knob,
    _dt_limits,  # noqa: F401  (tests read the dt knob's limits)
    overrides_for,
)
from protocols.tradeoff.recommended import BASES, MEASURED_KEYS, RECOMMENDED, Default
from protocols.tradeoff.report import format_table, pareto_plot
from protocols.tradeoff.run import aqs_start, relaxed_share, run_knob, run_one, work_of

__all__ = [
    "AQS_PREPARE",
    "BASES",
    "BENCH",
    "DT_CYCLE",
    "DT_RATE",
    "Default",
    "KNOBS",
    "Knob",
    "MEASURED_KEYS",
    "RECOMMENDED",
    "SERIES",
    "add_parser",
    "aqs_start",
    "compare",
    "format_table",
    "main",
    "overrides_for",
    "pareto_plot",
    "relaxed_share",
    "run_knob",
    "run_one",
    "work_of",
]
