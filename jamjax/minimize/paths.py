"""Athermal quasistatic shear paths of a batch, each sample on its own host loop.

Under AQS the samples of a batch never interact: the state of sample b after strain step k
depends only on its state after step k - 1. :func:`shear_paths` therefore runs ``steps``
strain steps (affine ``dg`` by :func:`jamjax.cell.shear_cell`, then FIRE to ``f_tol`` with
:meth:`jamjax.minimize.Minimizer.minimize_one`) of every sample without waiting for the other
samples between steps: a pool of ``threads`` takes the next step of whichever sample is free,
round robin, so the cores stay busy until the last step of the segment (a sample that needs
many FIRE iterations at one step no longer holds the others back). Each sample's path is a
function of its own start only: its bits do not depend on the thread count, the batch, or how a
run is cut into segments. The cell arithmetic runs in NumPy (``xp=numpy`` of :mod:`jamjax.cell`:
JAX's dispatch of its dozen small operations cost about 4 ms a step, some 4 % of a strain step
at N = 2000 and half of one at N = 256). (The list capacity P, shared by the batch, can end a
segment larger when samples overflow it in another order; the paths do not see P, but sums over a padded list
of another length, such as the protocol's observables, can then differ in the last bit.)
"""

from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import threading

import numpy as np

from jamjax.cell import Cell, shear_cell, to_cartesian, to_fractional


@dataclasses.dataclass(frozen=True)
class Paths:
    """Per step k (0 = the first step of the segment) and sample b: ``x`` (K, B, N, 2) relaxed
    Cartesian positions, ``s`` (K, B, N, 2) the fractional positions the path goes on from,
    ``tilt``, ``strain``, ``max_force``, ``iterations``, ``converged`` (K, B)."""

    x: np.ndarray
    s: np.ndarray
    tilt: np.ndarray
    strain: np.ndarray
    max_force: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray


def shear_paths(
    minimizer, s, side: float, tilt, strain, dg: float, steps: int, threads: int | None = None, stop=None
) -> Paths:
    """``steps`` AQS steps of each sample from fractional positions s (B, N, 2), tilts and strains (B,).

    ``threads``: host threads (default: the numba engine's thread count, at most B; the jax
    engine and L-BFGS run one sample at a time whatever is asked). ``stop``: a callable polled
    before each step; once it returns True no new step is started (every sample still does its
    first), and the paths are cut to the steps that every sample has done (at least one).
    """
    s = np.asarray(s, np.float64)
    b_n, n = s.shape[0], s.shape[1]
    threads_ok = minimizer.engine == "numba"  # numba FIRE (L-BFGS runs on the jax engine)
    if threads is None:
        threads = 1
        if threads_ok:
            import numba

            threads = numba.get_num_threads()
    # only the numba FIRE engine is thread-safe (its builds run under the minimiser's lock)
    threads = max(1, min(int(threads), b_n)) if threads_ok else 1
    out = Paths(
        np.empty((steps, b_n, n, 2)),
        np.empty((steps, b_n, n, 2)),
        np.empty((steps, b_n)),
        np.empty((steps, b_n)),
        np.empty((steps, b_n)),
        np.empty((steps, b_n), np.int64),
        np.empty((steps, b_n), bool),
    )
    cur = [(s[b], float(np.asarray(tilt)[b]), float(np.asarray(strain)[b])) for b in range(b_n)]
    done = np.zeros(b_n, np.int64)
    queue = collections.deque(range(b_n))
    lock = threading.Lock()
    failed = threading.Event()

    def step(b):
        sb, tb, gb = cur[b]
        cell, sb = shear_cell(Cell(side, tb, gb), sb, dg, xp=np)
        tb, gb = float(cell.tilt), float(cell.strain)
        res = minimizer.minimize_one(to_cartesian(sb, side, tb, xp=np), side, tb)
        k = done[b]
        out.x[k, b] = np.asarray(res.x)[0]
        out.s[k, b] = to_fractional(out.x[k, b], side, tb, xp=np)
        out.tilt[k, b], out.strain[k, b] = tb, gb
        out.max_force[k, b], out.iterations[k, b], out.converged[k, b] = (
            res.max_force[0],
            res.iterations[0],
            res.converged[0],
        )
        cur[b] = (out.s[k, b], tb, gb)
        done[b] = k + 1

    def worker():
        while not failed.is_set():
            with lock:
                if not queue or (stop is not None and done[queue[0]] > 0 and stop()):
                    return
                b = queue.popleft()
            try:
                step(b)
            except BaseException:
                failed.set()
                raise
            if done[b] < steps:
                with lock:
                    queue.append(b)

    if steps > 0:
        if threads == 1:
            worker()
        else:
            with concurrent.futures.ThreadPoolExecutor(threads) as pool:
                try:
                    for fut in [pool.submit(worker) for _ in range(threads)]:
                        fut.result()
                except BaseException:  # Ctrl-C while waiting: the workers stop after their current step
                    failed.set()
                    raise
    k = int(done.min()) if b_n else steps
    if k < steps:
        out = Paths(*(getattr(out, f.name)[:k] for f in dataclasses.fields(Paths)))
    return out
