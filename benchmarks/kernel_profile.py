"""Where the collision time goes: wall time per numba kernel of the broadphase and narrowphase.

    python -m benchmarks.kernel_profile [--n 100000] [--threads 1] [--steps 10]

Wraps every compiled function of :mod:`systems.broadphase` and
:mod:`systems.narrowphase` that the systems call from Python with a timer,
runs the dense-slope scene (:mod:`benchmarks.dense_slope`) for a few warm-up
steps and then ``--steps`` timed ones, and prints ms per step for each kernel,
largest first. The wrappers add about a microsecond per call.
"""

from __future__ import annotations

import argparse
import collections
import time
from collections.abc import Callable
from types import ModuleType
from typing import Any


def _wrap(module: ModuleType, name: str, totals: dict[str, float]) -> None:
    kernel: Callable[..., Any] = getattr(module, name)
    label = f"{module.__name__.rsplit('.', 1)[-1]}.{name}"

    def timed(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        out = kernel(*args, **kwargs)
        totals[label] += time.perf_counter() - t0
        return out

    setattr(module, name, timed)


def profile(n: int, threads: int, steps: int) -> tuple[float, dict[str, float]]:
    """(ms per step, ms per step per kernel)."""
    import systems.broadphase as broadphase
    import systems.narrowphase as narrowphase
    from benchmarks.dense_slope import build_dense_slope, settle

    totals: dict[str, float] = collections.defaultdict(float)
    scene = build_dense_slope(n, threads)
    try:
        scene.step(1)  # compile (or load) every kernel before wrapping: compiled callers keep the real ones
        settle(scene)  # (the packing lands first, as the scaling benchmark times it)
        for module in (broadphase, narrowphase):
            for name in dir(module):
                if hasattr(getattr(module, name), "py_func"):  # a numba dispatcher
                    _wrap(module, name, totals)
        scene.step(2)
        totals.clear()
        t0 = time.perf_counter()
        scene.step(steps)
        step_ms = (time.perf_counter() - t0) / steps * 1e3
    finally:
        scene.close()
    return step_ms, {k: v / steps * 1e3 for k, v in totals.items()}


def main(argv: list[str] | None = None) -> int:
    from benchmarks.args import StudyParser, int_at_least, one_line
    from engine.errors import LawineError

    prog = "python -m benchmarks.kernel_profile"
    p = StudyParser(prog=prog, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int_at_least(1), default=100_000, help="particles (default 100000)")
    p.add_argument("--threads", type=int_at_least(1), default=1, help="numba threads (default 1)")
    p.add_argument("--steps", type=int_at_least(1), default=10, help="timed steps (default 10)")
    a = p.parse_args(argv)
    try:
        step_ms, kernels = profile(a.n, a.threads, a.steps)
    except (LawineError, ValueError) as err:  # a scene the engine refuses; more threads than numba has
        return one_line(prog, err)
    print(f"dense slope, N = {a.n:,}, threads = {a.threads}: {step_ms:.1f} ms per step (mean of {a.steps})")
    for name, ms in sorted(kernels.items(), key=lambda kv: -kv[1]):
        print(f"  {name:36s} {ms:8.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
