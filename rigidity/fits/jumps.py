"""Per sample, the largest rise of y between consecutive saved steps."""

from __future__ import annotations

import dataclasses

import numpy as np

from ._records import FitError, _Record, _vector


@dataclasses.dataclass(frozen=True)
class Jump(_Record):
    """The largest rise of y between consecutive saved steps of one sample.

    sample; step: the first step after the rise; jump: y there minus y at the step before;
    x_before, x_after: the control variable at both steps; y_before, y_after;
    discontinuous: jump >= the detector's threshold.
    """

    sample: int
    step: int
    jump: float
    x_before: float
    x_after: float
    y_before: float
    y_after: float
    discontinuous: bool


def detect_jumps(sample, step, x, y, threshold=0.5) -> list[Jump]:
    """Per sample, the largest one-step rise of y (e.g. N_largest/N) along the saved steps.

    sample, step, x, y: (n,) rows in any order; each sample needs at least 2 steps. A rise of at
    least ``threshold`` is flagged discontinuous (default 0.5: half of the system joins the
    largest cluster within one saved step). Returns one Jump per sample, in sample order.
    """
    smp = _vector("sample", sample)
    stp = _vector("step", step, len(smp))
    x = _vector("x", x, len(smp))
    y = _vector("y", y, len(smp))
    out = []
    for b in np.unique(smp):
        i = np.flatnonzero(smp == b)
        i = i[np.argsort(stp[i], kind="stable")]
        if len(i) < 2:
            raise FitError(f"sample {int(b)} has {len(i)} analysed step; a jump needs at least 2")
        dy = np.diff(y[i])
        k = int(np.argmax(dy))
        a, c = i[k], i[k + 1]
        out.append(
            Jump(
                int(b),
                int(stp[c]),
                float(dy[k]),
                float(x[a]),
                float(x[c]),
                float(y[a]),
                float(y[c]),
                bool(dy[k] >= threshold),
            )
        )
    return out
