"""How many contact sweeps a step needs: solver error against run time on the dense slope.

::

    python -m benchmarks.solver_iterations                    # N = 100k, iterations 1..16
    python -m benchmarks.solver_iterations --n 20000 --iterations 2,4,6 --reference 100

The narrowphase resolves contacts by Gauss-Seidel sweeps (``iterations`` velocity
sweeps, default 6, then ``position_iterations`` position sweeps); each sweep
costs about the same, so the sweep count is the solver's main price. This study
puts a number on what fewer or more sweeps buy, against an independent answer:
the same step solved to convergence.

Method. The dense slope (:mod:`benchmarks.dense_slope`) runs ``--settle`` steps with
the default solver, so the warm start and the contacts are those of a flowing
packing. From that state (rebuilt identically for every run: same seed, serial
kernels, so the state is the same bits) one more step is taken with ``k``
velocity sweeps, and once with ``--reference`` sweeps (the converged answer).
The broadphase's row re-sort is off, so the rows of all runs compare one to one.
Reported per ``k``:

* ``velocity error``: ``|v_k - v_ref| / |v_ref - v_0|`` over all particles
  (2-norms; ``v_0``: the velocities before the step), the share of the step's
  velocity change that ``k`` sweeps get wrong;
* ``overlap``: mean and largest ``r_i + r_j - |x_j - x_i|`` over the touching
  pairs after the step, m (the position sweeps run as configured);
* ``narrowphase ms`` and ``step ms``: medians over ``--steps`` further steps at ``k``;
* ``overlap later``: the mean overlap after those further steps (m): what ``k`` sweeps
  per step leave behind once their velocity errors have moved the particles.

Gauss-Seidel converges slowly through a deep packing (the error of a load passed
down a column falls by a fixed factor per sweep), so the velocity error falls
steadily but not fast; the warm start is what makes few sweeps usable.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from typing import Any

import numpy as np

__all__ = ["main", "one_step", "study"]


def _narrowphase(scene):
    return next(e for e in scene.schedule.fixed if e.name == "narrowphase")


def _overlaps(scene) -> np.ndarray:
    """r_i + r_j - |x_j - x_i| (m) of the pairs the broadphase found this step, where positive."""
    pairs = scene.resources["pairs"]
    cs = scene.resources["collision"]
    i, j = pairs.i[: pairs.count], pairs.j[: pairs.count]
    d = np.linalg.norm(cs.position[j] - cs.position[i], axis=1)
    gap = cs.radius[i] + cs.radius[j] - d
    return gap[gap > 0.0]


def one_step(n: int, settle: int, iterations: int, timed_steps: int = 0) -> dict[str, Any]:
    """Settle ``n`` particles with the default solver, then step once with ``iterations`` sweeps.

    Returns the velocities before and after that step, the overlaps after it and, with
    ``timed_steps``, the median narrowphase and step times (ms) of that many further steps.
    """
    from benchmarks.dense_slope import build_dense_slope

    scene = build_dense_slope(n, 1)
    try:
        # rows stay put (no re-sort), so the velocities before and after the step compare row by row
        next(e for e in scene.schedule.fixed if e.name == "broadphase").system.sort_every = 0
        scene.step(settle)
        block = scene.blocks()[0]
        v0 = block.live("velocity").copy()
        entry = _narrowphase(scene)
        entry.system.iterations = int(iterations)
        scene.step(1)
        out: dict[str, Any] = {
            "iterations": int(iterations), "v0": v0, "v": block.live("velocity").copy(), "overlap": _overlaps(scene),
        }
        if timed_steps:
            steps, narrow = [], []
            for _ in range(timed_steps):
                t0 = time.perf_counter()
                scene.step(1)
                steps.append((time.perf_counter() - t0) * 1e3)
                narrow.append(entry.last_ms)
            out["step_ms"] = statistics.median(steps)
            out["narrowphase_ms"] = statistics.median(narrow)
            out["overlap_later"] = _overlaps(scene)
    finally:
        scene.close()
    return out


def study(n: int, iterations: list[int], reference: int, settle: int = 20, steps: int = 10) -> list[dict[str, Any]]:
    """One row per sweep count (see the module docstring), the reference last."""
    ref = one_step(n, settle, reference, steps)
    change = float(np.linalg.norm(ref["v"] - ref["v0"]))
    rows = []
    for k in [*iterations, reference]:
        r = ref if k == reference else one_step(n, settle, k, steps)
        if not np.array_equal(r["v0"], ref["v0"]):
            raise RuntimeError("the settled states differ between runs: the study needs a deterministic scene")
        err = float(np.linalg.norm(r["v"] - ref["v"])) / change if change > 0.0 else 0.0
        rows.append({
            "iterations": k, "velocity_error": err,
            "overlap_mean_m": float(r["overlap"].mean()) if r["overlap"].size else 0.0,
            "overlap_max_m": float(r["overlap"].max()) if r["overlap"].size else 0.0,
            "narrowphase_ms": r.get("narrowphase_ms", float("nan")), "step_ms": r.get("step_ms", float("nan")),
            "overlap_later_mean_m": float(later.mean()) if (later := r.get("overlap_later", np.zeros(0))).size else 0.0,
        })
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.solver_iterations", description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=100_000, help="particles (default 100000)")
    p.add_argument("--iterations", default="1,2,3,4,6,8,12,16", help="velocity sweep counts, comma-separated")
    p.add_argument("--reference", type=int, default=200, help="sweeps of the converged answer (default 200)")
    p.add_argument("--settle", type=int, default=20, help="steps with the default solver first (default 20)")
    p.add_argument("--steps", type=int, default=10, help="timed steps per sweep count (default 10)")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    a = p.parse_args(argv)
    try:
        ks = sorted({int(s) for s in a.iterations.split(",") if s.strip()})
    except ValueError:
        p.error(f"--iterations: not a comma-separated list of integers: {a.iterations!r}")
    if a.n < 2 or a.reference < 1 or a.settle < 0 or a.steps < 1 or any(k < 1 or k >= a.reference for k in ks):
        p.error("need --n >= 2, --settle >= 0, --steps >= 1 and 1 <= iterations < --reference")
    rows = study(a.n, ks, a.reference, a.settle, a.steps)
    if a.json:
        json.dump(rows, sys.stdout, indent=2)
        print()
        return 0
    print(f"dense slope, N = {a.n:,}: one step after {a.settle} settling steps, against {a.reference} sweeps")
    print(f"{'sweeps':>6} {'velocity error':>15} {'mean overlap, m':>16} {'max overlap, m':>15} "
          f"{'narrowphase ms':>15} {'step ms':>8} {'overlap later, m':>17}")
    for r in rows:
        print(f"{r['iterations']:>6} {r['velocity_error']:>15.3g} {r['overlap_mean_m']:>16.3g} "
              f"{r['overlap_max_m']:>15.3g} {r['narrowphase_ms']:>15.2f} {r['step_ms']:>8.2f} "
              f"{r['overlap_later_mean_m']:>17.3g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
