"""What the order of the particle rows costs: the dense slope with its rows in three orders.

::

    python -m benchmarks.row_order --n 100000          # also --n 10000, 1000000, --threads 2

The contact kernels read particles by index, so particles that touch should sit
close in memory. The dense slope is packed layer by layer, row by row, which is
already a spatial order; a long run shuffles particles, and a scrambled order is
what the broadphase's re-sort (``sort_every``, :mod:`systems.broadphase`) exists
to undo. Timed, per order, after the same warm-up, as median ms per step (and
the narrowphase's and broadphase's share):

* ``packed``: the rows as the packing made them, re-sort off;
* ``scrambled``: the rows in a random permutation (fixed seed), re-sort off;
* ``scrambled, re-sorted``: the same permutation with the re-sort on (the default
  ``sort_every``; it sorts on the first substep).

The particles and the physics are the same in all three (only the order in
which Gauss-Seidel visits contacts differs), so the difference is memory order.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

__all__ = ["main", "time_order"]

ORDERS = ("packed", "scrambled", "scrambled, re-sorted")


def time_order(n: int, order: str, threads: int = 1, steps: int = 10, warmup: int = 3) -> dict[str, float]:
    """Median ms per step, in total and for the broadphase and narrowphase, with the rows in ``order``."""
    from benchmarks.dense_slope import build_dense_slope

    scene = build_dense_slope(n, threads)
    try:
        broadphase = next(e for e in scene.schedule.fixed if e.name == "broadphase")
        narrowphase = next(e for e in scene.schedule.fixed if e.name == "narrowphase")
        if order != "scrambled, re-sorted":
            broadphase.system.sort_every = 0
        if order != "packed":
            block = scene.blocks()[0]
            block.reorder(np.random.default_rng(7).permutation(block.count))
        scene.step(warmup)
        total, broad, narrow = [], [], []
        for _ in range(max(5, steps)):
            t0 = time.perf_counter()
            scene.step(1)
            total.append((time.perf_counter() - t0) * 1e3)
            broad.append(broadphase.last_ms)
            narrow.append(narrowphase.last_ms)
    finally:
        scene.close()
    return {"step_ms": statistics.median(total), "broadphase_ms": statistics.median(broad),
            "narrowphase_ms": statistics.median(narrow)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.row_order", description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=100_000, help="particles (default 100000)")
    p.add_argument("--threads", type=int, default=1, help="threads for the parallel kernels (default 1)")
    p.add_argument("--steps", type=int, default=10, help="timed steps per order, at least 5 (default 10)")
    a = p.parse_args(argv)
    if a.n < 2 or a.threads < 1:
        p.error("need --n >= 2 and --threads >= 1")
    print(f"dense slope, N = {a.n:,}, threads = {a.threads}: median ms per step")
    print(f"{'rows':<22} {'step':>8} {'broadphase':>11} {'narrowphase':>12} {'vs packed':>10}")
    first = None
    for order in ORDERS:
        r = time_order(a.n, order, a.threads, a.steps)
        first = first or r["step_ms"]
        print(f"{order:<22} {r['step_ms']:>8.2f} {r['broadphase_ms']:>11.2f} {r['narrowphase_ms']:>12.2f} "
              f"{r['step_ms'] / first:>9.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
