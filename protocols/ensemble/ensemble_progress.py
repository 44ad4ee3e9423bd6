"""The ensemble's one progress display and its ``run.log`` lines per task.

The display (one line on stderr, redrawn at most once a second) shows the tasks done (skipped ones
included) and running, the strain reached at every rate (the smallest over its samples: all of a
rate's samples have reached it; one strain for a quasi-static scene), and the time left. The time
left assumes a task costs its number of cycles over the shear rate (the DEM steps it takes; for
quasi-static, its number of strain steps) and the work left goes at the pace of the work done in
this session; it reads ``?`` until a task has finished.
"""

from __future__ import annotations

import sys
import time


def _clock(t: float) -> str:
    return time.strftime("%H:%M:%S", time.localtime(t))


def _duration(s: float) -> str:
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


def task_line(task, meta: dict, session: str) -> str:
    """The ``run.log`` line of a finished task: worker, pid, start, end, retries, where it resumed."""
    retries = max(0, int(meta["attempts"]) - 1)
    how = f"resumed from cycle {meta['resumed_from']}" if meta["ran"] else "copied from the work folder"
    return (
        f"task {task.label()}: worker {meta['worker']} (pid {meta['pid']}), start {_clock(meta['start'])}, "
        f"end {_clock(meta['end'])} ({meta['end'] - meta['start']:.1f} s), retries {retries}, {how}"
    )


class Progress:
    """Counts of the ensemble's tasks and the line that shows them; ``rates``: {rate_index: (rate
    (None: quasi-static), start_strain, dg, samples)}; ``tasks``: every task of the plan."""

    def __init__(self, tasks, rates: dict, show: bool = True, stream=None):
        self.tasks = list(tasks)
        self.rates = rates
        self.show = show
        self.stream = stream or sys.stderr
        self.done: set = set()
        self.session_done: set = set()
        self.running = 0
        self.t0 = time.time()
        self._last = 0.0
        self._width = 0

    @staticmethod
    def cost(task) -> float:
        """DEM steps of a task up to a constant (cycles / rate; cycles for quasi-static, whose
        relaxations are taken to cost alike)."""
        return (task.last - task.first) / (task.rate or 1.0)

    def skip(self, task):
        self.done.add(task.key)

    def finish(self, task):
        self.done.add(task.key)
        self.session_done.add(task.key)

    def reached(self) -> dict:
        """{rate_index: the strain every sample of the rate has reached}."""
        out = {}
        for i, (_, start, dg, samples) in self.rates.items():
            cycles = []
            for s in range(samples):
                mine = sorted((t for t in self.tasks if t.rate_index == i and t.sample == s), key=lambda t: t.first)
                c = 0
                for t in mine:
                    if t.key not in self.done:
                        break
                    c = t.last
                cycles.append(c)
            out[i] = start + min(cycles, default=0) * dg
        return out

    def seconds_left(self) -> float | None:
        done = sum(self.cost(t) for t in self.tasks if t.key in self.session_done)
        left = sum(self.cost(t) for t in self.tasks if t.key not in self.done)
        if left == 0:
            return 0.0
        if done == 0:
            return None
        return (time.time() - self.t0) / done * left

    def line(self) -> str:
        reach = self.reached()
        strain = ", ".join(
            f"{'' if rate is None else f'{rate:g}: '}{reach[i]:.4g}/{end:.4g}"
            for i, (rate, _, _, _) in self.rates.items()
            for end in [max(t.last for t in self.tasks if t.rate_index == i) * self.rates[i][2] + self.rates[i][1]]
        )
        left = self.seconds_left()
        return (
            f"ensemble: {len(self.done)}/{len(self.tasks)} tasks done, {self.running} running; strain {strain}; "
            f"left {'?' if left is None else _duration(left)}"
        )

    def update(self, running: int | None = None, force: bool = False):
        if running is not None:
            self.running = running
        if not self.show or (not force and time.time() - self._last < 1.0):
            return
        self._last = time.time()
        text = self.line()
        pad = max(0, self._width - len(text))
        self._width = len(text)
        self.stream.write("\r" + text + " " * pad)
        self.stream.flush()

    def close(self):
        if self.show:
            self.update(force=True)
            self.stream.write("\n")
            self.stream.flush()
