"""Which numba threading layer the parallel kernels should use: measured, side by side.

::

    python -m benchmarks.threading_layers [--n 100000] [--steps 10] [--no-contention]

numba picks its threading layer once per process, so every configuration runs
the dense slope (:mod:`benchmarks.dense_slope`, 2 threads) in a fresh
subprocess: numba's ``workqueue`` layer, OpenMP with active waiting (GNU's
default: threads spin at the end of a parallel loop), OpenMP with
``OMP_WAIT_POLICY=passive`` (they sleep; lawine's default, see
:mod:`engine.jit`), passive with ``GOMP_SPINCOUNT=10000`` (a short spin before
sleeping), and the serial kernels for reference. Each runs on an idle
machine and again while another process keeps one core busy (a Python busy
loop), the case where spinning threads wait for the one that is descheduled.
Printed: the median ms per step of each, and its ratio to the serial run of the
same round.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

#: (label, threads, environment) of each configuration
CONFIGS = (
    ("serial", 1, {}),
    ("workqueue", 2, {"NUMBA_THREADING_LAYER": "workqueue"}),
    ("omp active", 2, {"NUMBA_THREADING_LAYER": "omp", "OMP_WAIT_POLICY": "active"}),
    ("omp passive", 2, {"NUMBA_THREADING_LAYER": "omp", "OMP_WAIT_POLICY": "passive"}),
    ("omp spin 1e3", 2, {"NUMBA_THREADING_LAYER": "omp", "OMP_WAIT_POLICY": "passive", "GOMP_SPINCOUNT": "1000"}),
    ("omp spin 1e4", 2, {"NUMBA_THREADING_LAYER": "omp", "OMP_WAIT_POLICY": "passive", "GOMP_SPINCOUNT": "10000"}),
)


class RunFailed(Exception):
    """A configuration's dense-slope process failed; the message says which, and its last error line."""


def _run(n: int, steps: int, threads: int, env: dict[str, str], label: str = "") -> float:
    """Median ms per step of the dense slope in a fresh process with ``env`` added."""
    cmd = [sys.executable, "-m", "benchmarks.dense_slope", "--n", str(n), "--steps", str(steps),
           "--threads", str(threads), "--json"]
    out = subprocess.run(cmd, env={**os.environ, **env}, capture_output=True, text=True)
    try:
        if out.returncode == 0:
            return float(json.loads(out.stdout)["motion"]["step_ms"])
    except (ValueError, KeyError, TypeError):
        pass
    last = (out.stderr.strip().splitlines() or ["no error output"])[-1]
    raise RunFailed(f"the {label or 'dense slope'} run failed (exit {out.returncode}): {last}")


def measure(n: int, steps: int, contention: bool) -> dict[str, float]:
    """ms per step of every configuration, with or without a busy competitor process."""
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if contention else None
    try:
        return {label: _run(n, steps, threads, env, label) for label, threads, env in CONFIGS}
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()


def main(argv: list[str] | None = None) -> int:
    from benchmarks.args import StudyParser, int_at_least, one_line

    prog = "python -m benchmarks.threading_layers"
    p = StudyParser(prog=prog, description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int_at_least(1), default=100_000, help="particles (default 100000)")
    p.add_argument("--steps", type=int_at_least(1), default=10, help="timed steps per run (default 10)")
    p.add_argument("--no-contention", action="store_true", help="skip the round with one core kept busy")
    args = p.parse_args(argv)
    rounds = [("idle machine", False)] + ([] if args.no_contention else [("one core busy", True)])
    print(f"dense slope, N = {args.n:,}, median ms per step (ratio to serial in the same round)")
    for title, contention in rounds:
        try:
            ms = measure(args.n, args.steps, contention)
        except RunFailed as err:
            return one_line(prog, err)
        print(f"  {title}:")
        for label, value in ms.items():
            print(f"    {label:<12} {value:8.2f} ms   x{value / ms['serial']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
