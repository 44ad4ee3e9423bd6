"""A protocol with trivial physics (a deterministic recurrence per sample) to test the runner alone.

``python tests/fake_protocol.py OUT STEPS [--resume] [--sleep S]`` runs it the way the CLI runs a
scene (exit 130 on an interrupt), for the signal tests.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from protocols.framework import runner
from protocols.framework.scene import Scene
from protocols.framework.schema import COMMON, Field, merge_schema, validate

SCHEMA = {
    "system": {"samples": Field(int, 2, lo=1), "seed": Field(int, 0, lo=0)},
    "protocol": {
        "kind": Field(str, "fake"),
        "steps": Field(int, 10, lo=0),
        "sleep": Field(float, 0.0, lo=0.0),
        "fail_sample": Field(int, -1, lo=-1),
    },
}


def scene(**values) -> Scene:
    raw = {"protocol": {"kind": "fake"}, "outputs": {"save_every": 2, "checkpoint_every": 4}}
    for key, v in values.items():
        sec, k = key.split("__")
        raw.setdefault(sec, {})[k] = v
    return Scene(validate(raw, merge_schema(COMMON, SCHEMA)), "", None)


class Fake(runner.Protocol):
    kind = "fake"
    columns = ["sample", "step", "x"]
    extendable = runner.Protocol.extendable | {"protocol.steps"}

    def start(self, out_dir):
        b = self.cfg["system"]["samples"]
        self.x = np.arange(b, dtype=float) + self.cfg["system"]["seed"]

    def advance(self):
        time.sleep(self.cfg["protocol"]["sleep"])
        self.step += 1
        self.x = 1.1 * self.x + np.sin(self.step)

    @property
    def done(self):
        return self.step >= self.cfg["protocol"]["steps"]

    @property
    def total(self):
        return self.cfg["protocol"]["steps"]

    def rows(self):
        return [dict(sample=b, step=self.step, x=v) for b, v in enumerate(self.x)]

    def trajectory(self):
        return dict(radii=np.ones(2), sides=np.ones(len(self.x)))

    def frame(self):
        pos = np.stack([self.x, -self.x], -1)[:, None, :].repeat(2, axis=1)
        return dict(strain=self.x, tilt=0 * self.x, positions=pos)

    def checkpoint(self):
        return {"note": "fake"}, {"x": self.x}

    def restore(self, meta, arrays, out_dir):
        self.x = arrays["x"]

    def problems(self):
        b = self.cfg["protocol"]["fail_sample"]
        return [(b, f"made to fail at step {self.step}", True)] if b >= 0 else []


PROTOCOL = Fake  # for protocols.framework.registry (the CLI tests register it as kind "fake")


if __name__ == "__main__":
    out, steps = sys.argv[1], int(sys.argv[2])
    sleep = float(sys.argv[sys.argv.index("--sleep") + 1]) if "--sleep" in sys.argv else 0.0
    try:
        runner.run(
            Fake(scene(protocol__steps=steps, protocol__sleep=sleep), log=print),
            out,
            resume="--resume" in sys.argv,
            progress=False,
        )
    except KeyboardInterrupt:
        sys.exit(130)
