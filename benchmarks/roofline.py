"""The memory floor of the contact solve: the least time its sweeps can take on this machine.

::

    python -m benchmarks.roofline                       # N = 1M, 1 and 2 threads
    python -m benchmarks.roofline --n 100000 --threads 1

A contact sweep streams the per-contact rows of the narrowphase's array ``C``
(:mod:`systems.contact_sweeps`): a velocity sweep needs 12 of its float64 rows
per contact and writes 4, a position sweep needs 4, the warm start 9
(``VELOCITY_READS``, ``VELOCITY_WRITES``, ``POSITION_READS``, ``WARM_READS``;
a test checks each list against its kernel). With the default 6 velocity and 2
position sweeps that is

    bytes per step >= 8 m (6 (12 + 4) + 2 x 4 + 9) = 904 m          (m contacts)

counting neither the contact indices, nor the particles' velocities and
positions the sweeps gather and scatter, nor the preparation that writes C.
C itself is ``NCOL`` float64 rows per contact (the study prints the contacts
and the size of C). When C is far larger than the caches (at 1M particles),
every sweep must bring those bytes from memory, so

    solve time >= bytes per step / memory bandwidth.

What is printed, per thread count:

* ``stream GB/s``: the read bandwidth of one pass over a ``--mib`` float64 array
  (larger than any cache), summed by ``threads`` threads, median of 5;
* ``compute speed-up``: a loop of independent multiply-adds on ``threads``
  threads against one (no memory traffic at all): what the cores give when
  memory is not the limit;
* for the dense slope (:mod:`benchmarks.dense_slope`) at ``--n``: the contacts per
  step, the size of C (``c_mb``: NCOL x 8 bytes per contact), the bytes above,
  the floor (bytes / stream bandwidth) and the measured median time of the
  whole solve kernel (``solve_serial`` or ``solve_parallel``, all sweeps, timed
  as :mod:`benchmarks.kernel_profile` does), and the bandwidth it achieved
  (bytes / time).

It answers one question for the speed targets: how much of the step the
sweeps *must* take at a given N, whatever the code around them does.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from typing import Any

import numpy as np

from engine.jit import njit, prange, set_threads

__all__ = ["bytes_per_contact", "compute_speedup", "main", "solve_traffic", "stream_read_gbps"]


@njit(parallel=True)
def _sum_parts(a, parts, out):  # pragma: no cover - compiled
    for p in prange(parts):
        lo = p * a.shape[0] // parts
        hi = (p + 1) * a.shape[0] // parts
        s = 0.0
        for i in range(lo, hi):
            s += a[i]
        out[p] = s


@njit
def _chains(seed, steps):  # pragma: no cover - compiled
    """Four independent multiply-add chains: compute only, no memory."""
    s0 = s1 = s2 = s3 = seed
    for _ in range(steps):
        s0 = s0 * 1.0000001 + 0.9999999
        s1 = s1 * 0.9999999 + 1.0000001
        s2 = s2 * 1.0000001 + seed
        s3 = s3 * 0.9999999 + seed
    return s0 + s1 + s2 + s3


@njit(parallel=True)
def _chains_parts(parts, steps, out):  # pragma: no cover - compiled
    for p in prange(parts):
        out[p] = _chains(float(p), steps)


def _median_s(fn, repeats: int = 5) -> float:
    fn()  # warm-up (and compile)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def stream_read_gbps(threads: int, mib: int = 512) -> float:
    """GB/s of one read pass over ``mib`` MiB of float64, split over ``threads`` threads."""
    a = np.ones(mib * (1 << 20) // 8)
    out = np.zeros(threads)
    set_threads(threads)
    try:
        return a.nbytes / _median_s(lambda: _sum_parts(a, threads, out)) / 1e9
    finally:
        set_threads(1)


def compute_speedup(threads: int, steps: int = 50_000_000) -> float:
    """Time of ``threads`` multiply-add loops on one thread over their time on ``threads`` threads."""
    out = np.zeros(threads)
    set_threads(1)
    one = _median_s(lambda: _chains_parts(threads, steps, out), repeats=3)
    set_threads(threads)
    try:
        return one / _median_s(lambda: _chains_parts(threads, steps, out), repeats=3)
    finally:
        set_threads(1)


def bytes_per_contact(iterations: int, position_iterations: int, warm: bool = True) -> int:
    """Bytes of C a substep's sweeps must move per contact (module docstring)."""
    from systems.contact_sweeps import POSITION_READS, VELOCITY_READS, VELOCITY_WRITES, WARM_READS

    rows = iterations * (len(VELOCITY_READS) + len(VELOCITY_WRITES)) + position_iterations * len(POSITION_READS)
    return 8 * (rows + (len(WARM_READS) if warm else 0))


def solve_traffic(n: int, threads: int, steps: int = 5, warmup: int = 3) -> dict[str, Any]:
    """The dense slope at ``n``: contacts per step, the sweeps' bytes, and the solve kernel's median ms."""
    import systems.narrowphase as narrowphase
    from benchmarks.dense_slope import build_dense_slope, settle

    scene = build_dense_slope(n, threads)
    settle(scene)  # (the packing lands first, as the scaling benchmark times it)
    # with threads > 1 the narrowphase still solves serially below its parallel minimum of pairs:
    # both kernels are timed, and the row names the one that ran
    names = ("solve_serial", "solve_parallel")
    kernels = {name: getattr(narrowphase, name) for name in names}
    times: list[float] = []
    used: set[str] = set()

    def timed(name: str) -> Any:
        kernel = kernels[name]

        def run(*args: Any) -> Any:
            t0 = time.perf_counter()
            out = kernel(*args)
            times.append(time.perf_counter() - t0)
            used.add(name)
            return out

        return run

    try:
        scene.step(warmup)  # compile or load, and start the warm start
        entry = next(e for e in scene.schedule.fixed if e.name == "narrowphase")
        system = entry.system
        for name in names:
            setattr(narrowphase, name, timed(name))
        contacts = []
        for _ in range(steps):
            scene.step(1)
            contacts.append(system.contacts)
    finally:
        for name, kernel in kernels.items():
            setattr(narrowphase, name, kernel)
        scene.close()
    if not times:
        raise ValueError(f"the dense slope at N = {n} has no contacts to solve")
    from systems.contact_sweeps import NCOL

    m = int(statistics.median(contacts))
    per_contact = bytes_per_contact(system.iterations, system.position_iterations, system.warm_start > 0.0)
    solve_ms = statistics.median(times) * 1e3
    mb = m * per_contact / 1e6
    return {"n": n, "threads": threads, "kernel": "+".join(sorted(used)), "contacts": m,
            "c_mb": m * NCOL * 8 / 1e6, "bytes_per_contact": per_contact, "mb_per_step": mb,
            "solve_ms": solve_ms, "achieved_gbps": mb / solve_ms}


def study(n: int, thread_counts: list[int], mib: int = 512, steps: int = 5) -> list[dict[str, Any]]:
    import numba

    rows = []
    for threads in thread_counts:
        if threads > numba.config.NUMBA_NUM_THREADS:
            raise ValueError(f"{threads} threads asked for, numba has {numba.config.NUMBA_NUM_THREADS}")
        gbps = stream_read_gbps(threads, mib)
        row = solve_traffic(n, threads, steps)
        row.update(stream_gbps=gbps, floor_ms=row["mb_per_step"] / gbps,
                   compute_speedup=compute_speedup(threads) if threads > 1 else 1.0)
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.roofline", description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=1_000_000, help="particles of the dense slope (default 1000000)")
    p.add_argument("--threads", default="1,2", help="thread counts, comma-separated (default 1,2)")
    p.add_argument("--mib", type=int, default=512, help="MiB streamed for the bandwidth (default 512)")
    p.add_argument("--steps", type=int, default=5, help="timed steps (default 5)")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    a = p.parse_args(argv)
    try:
        counts = [int(s) for s in a.threads.split(",") if s.strip()]
    except ValueError:
        p.error(f"--threads: not a comma-separated list of integers: {a.threads!r}")
    if a.n < 1000 or a.mib < 1 or a.steps < 1 or not counts or min(counts) < 1:
        p.error("need --n >= 1000, --mib >= 1, --steps >= 1 and thread counts >= 1")
    try:
        rows = study(a.n, counts, a.mib, a.steps)
    except ValueError as err:
        p.error(str(err))
    if a.json:
        json.dump(rows, sys.stdout, indent=2)
        print()
        return 0
    r0 = rows[0]
    from systems.contact_sweeps import NCOL

    print(f"dense slope, N = {a.n:,}: {r0['contacts']:,} contacts; C is {NCOL} float64 rows x {r0['contacts']:,} "
          f"contacts = {r0['c_mb']:.1f} MB; the sweeps move {r0['bytes_per_contact']} bytes of C per contact per "
          f"step = {r0['mb_per_step']:.0f} MB")
    print(f"{'threads':>7} {'stream GB/s':>12} {'compute speed-up':>17} {'floor ms':>9} {'solve ms':>9} "
          f"{'achieved GB/s':>14}  kernel")
    for r in rows:
        print(f"{r['threads']:>7} {r['stream_gbps']:>12.1f} {r['compute_speedup']:>17.2f} {r['floor_ms']:>9.1f} "
              f"{r['solve_ms']:>9.1f} {r['achieved_gbps']:>14.1f}  {r['kernel']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
