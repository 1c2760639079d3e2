"""The dense-slope benchmark: N snow balls packed on a sloped, bumpy 128 x 128 heightfield.

::

    python -m benchmarks.dense_slope --n 100000 --steps 20 --threads 2
    python -m benchmarks.dense_slope --n 100000 --settled      # also time the asleep deposit
    python -m benchmarks.dense_slope --n 100000 --settled --no-keep-sleeping   # ... forgetting its impulses
    python -m benchmarks.dense_slope --n 100000 --settled --disturb 1000   # ... then 1,000 sleepers woken at once

The scene (:func:`dense_slope_toml`, then :func:`pack`): a 128 x 128-node
``slope`` terrain (cell 1 m, 30 degrees, bumps of +-1 m), and N particles of
radius U(0.2, 0.5) m (drawn by an emitter) packed on it in a cubic lattice of
spacing 0.7 m, bottom layer on the surface. Neighbours overlap when r_i + r_j > 0.7 m (half of the pairs),
so each particle starts with about three contacts; the position projection
separates them without adding energy. With mu = 0.3 < tan 30 the packing
slides. Systems: gravity, drag (quadratic, Cd 0.47), integrate, broadphase,
narrowphase, terrain (``outside = "ignore"``, so N stays fixed).

What is reported (:func:`run_dense_slope`): ms per step per system (the
schedule's ``last_ms``) and in total, median of ``steps`` timed steps (>= 5)
after the packing has landed (:func:`settle`: 0.4 s of simulated time) and ``warmup`` more
untimed steps; numba compile (or cache load) time separately:
the first step minus the median step. ``--settled`` additionally times the
same N as a *settled deposit*: a gentle slope (10 degrees, mu 0.6, sleep on),
run until at least 99.5 % of the particles sleep, then timed the same way;
the ratio settled / in motion is the sleep system's payoff.

Parallel kernels are opt-in: ``--threads 2`` sets the scene's ``threads``.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from typing import Any

__all__ = ["SETTLE_S", "build_dense_slope", "dense_slope_toml", "main", "pack", "run_dense_slope", "run_settled",
           "settle"]

#: lattice spacing of the packing, m (r in [0.2, 0.5]: neighbours overlap when r_i + r_j > 0.7)
SPACING = 0.7
NODES = 128
CELL = 1.0  # m (the terrain needs radius <= cell)


def dense_slope_toml(n: int, threads: int = 1, *, angle: float = 30.0, friction: float = 0.3,
                     sleep: bool = False, keep_sleeping: bool = True, seed: int = 1) -> str:
    """The dense-slope scene with ``n`` particles as TOML text (before :func:`pack`); ``keep_sleeping``
    is the narrowphase's (its default: True)."""
    size = (NODES - 1) * CELL  # m, terrain extent in x and z
    sleep_table = "[systems.sleep]\n" if sleep else ""
    keep = f"keep_sleeping = {str(keep_sleeping).lower()}\n"
    return f"""
[scene]
name = "dense-slope"
seed = {seed}
dt = 0.008333333333333333
substeps = 1
threads = {threads}

[systems.emitter]
[systems.gravity]
[systems.drag]
cd = 0.47
air_density = 1.0
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
{keep}[systems.terrain]
outside = "ignore"
{sleep_table}
[[entities]]
name = "slope"
[entities.terrain]
function = "slope"
size = [{size}, {size}]
cell = {CELL}
angle = {angle}
bumpiness = 1.0
wavelength = 12.0

[[entities]]
name = "snow"
[entities.emitter]
count = {n}
box = {{ min = [{-0.4 * size}, 0.0, {-0.4 * size}], max = [{0.4 * size}, 40.0, {0.4 * size}] }}
on_terrain = true
radius = {{ uniform = [0.2, 0.5] }}
density = 400.0
restitution = 0.1
friction = {friction}
"""


#: simulated seconds the packing is stepped before anything is timed (:func:`settle`): it starts
#: up to 0.3 m above the ground (a small sphere in the lattice of the largest) and has landed by then
SETTLE_S = 0.4


def settle(scene) -> None:
    """Step the packed scene until :data:`SETTLE_S` of simulated time has passed since it was packed
    (untimed): by then 97 % of the bottom layer rests on the ground and the flow is under way, where
    timing from the packing measured a falling lattice at first, and a different share of that fall
    at each N (the steps a sample takes depend on how long one step is)."""
    left = round(SETTLE_S / scene.dt) - scene.steps
    if left > 0:
        scene.step(left)


def pack(scene) -> None:
    """Move the emitted particles into the dense packing: a cubic lattice of spacing 0.7 m on the slope.

    The emitter's own lattice refuses overlapping spheres, so the emitter only draws the particles
    (radii, masses from the scene's seeded RNG) and this places them: columns on a square grid in
    x-z centred on the terrain (at most 0.84 of its width), bottom layer at the height where the
    largest sphere rests on the surface (centre at s(x, z) + r_max / n_y: a smaller one starts
    r_max - r above it and falls onto it, :func:`settle`), layers 0.7 m apart.
    """
    import numpy as np

    from components.terrain import Terrain

    terrain = next(t for _, (t,) in scene.components(Terrain))
    block = scene.blocks()[0]
    n = block.count
    size = (NODES - 1) * CELL
    per_axis = min(int(0.84 * size / SPACING) + 1, math.ceil(math.sqrt(n)))
    k = np.arange(n)
    layer, rest = np.divmod(k, per_axis * per_axis)
    row, col = np.divmod(rest, per_axis)
    offset = 0.5 * (per_axis - 1) * SPACING
    x = col * SPACING - offset
    z = row * SPACING - offset
    s = terrain.height_at(x, z)
    ny = terrain.normal_at(x, z)[:, 1]
    y = s + 0.5 / ny + layer * SPACING
    block.position[:n] = np.stack([x, y, z], axis=1)
    block.prev_position[:n] = block.position[:n]
    block.velocity[:n] = 0.0


def build_dense_slope(n: int, threads: int = 1, **options: Any):
    """The dense-slope :class:`~engine.scene.Scene` with ``n`` particles, packed (:func:`pack`)."""
    from engine.scene import Scene

    scene = Scene.from_toml(dense_slope_toml(n, threads, **options), path="<dense-slope>")
    pack(scene)
    return scene


def _time_steps(scene, steps: int) -> dict[str, Any]:
    """Median ms per step in total and per system over ``steps`` single steps."""
    totals: list[float] = []
    per_system: dict[str, list[float]] = {e.name: [] for e in scene.schedule.fixed}
    for _ in range(steps):
        t0 = time.perf_counter()
        scene.step()
        totals.append((time.perf_counter() - t0) * 1e3)
        for e in scene.schedule.fixed:
            per_system[e.name].append(e.last_ms)
    return {
        "step_ms": statistics.median(totals),
        "step_ms_min": min(totals),
        "systems_ms": {k: statistics.median(v) for k, v in per_system.items()},
        "samples_ms": totals,
    }


def run_dense_slope(n: int, steps: int = 20, threads: int = 1, warmup: int = 3) -> dict[str, Any]:
    """Time the dense slope in motion: a dict of ms per step (median), per system, compile time."""
    steps = max(5, int(steps))
    t0 = time.perf_counter()
    scene = build_dense_slope(n, threads)
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    scene.step()
    first_ms = (time.perf_counter() - t0) * 1e3
    settle(scene)
    for _ in range(max(0, warmup - 1)):
        scene.step()
    out = _time_steps(scene, steps)
    pairs = scene.resources.get("pairs")
    out.update(
        n=scene.particle_count, threads=threads, steps=steps, build_s=build_s, first_step_ms=first_ms,
        compile_s=max(0.0, (first_ms - out["step_ms"]) * 1e-3),
        pairs=int(pairs.count) if pairs is not None else 0,
    )
    scene.close()
    return out


def run_settled(n: int, steps: int = 20, threads: int = 1, max_settle_steps: int = 3000,
                keep_sleeping: bool = True, disturb: int = 0) -> dict[str, Any]:
    """Time a settled (asleep) deposit of ``n`` particles: the dense slope at 10 degrees with mu 0.6 and
    sleep on, stepped until 99.5 % of it sleeps (at most ``max_settle_steps``). ``main`` compares it
    with :func:`run_dense_slope` (the same count in motion on the 30 degree slope, mu 0.3).
    ``keep_sleeping``: the narrowphase keeps the sleepers' impulses (its default; and a wake spreads).
    ``disturb`` > 0: then :func:`disturb_deposit` times that many sleepers woken at once (``disturbed``)."""
    scene = build_dense_slope(n, threads, angle=10.0, friction=0.6, sleep=True, keep_sleeping=keep_sleeping)
    settle_steps = 0
    asleep = 0.0
    t0 = time.perf_counter()
    while settle_steps < max_settle_steps:
        scene.step(20)
        settle_steps += 20
        snap = scene.snapshot()
        asleep = float(snap["asleep"].mean())
        if asleep >= 0.995:
            break
    settle_s = time.perf_counter() - t0
    out = _time_steps(scene, max(5, steps))
    out.update(n=scene.particle_count, threads=threads, settle_steps=settle_steps, settle_s=settle_s,
               asleep_fraction=asleep)
    if disturb > 0:
        out["disturbed"] = disturb_deposit(scene, disturb, max(5, steps))
    scene.close()
    return out


def disturb_deposit(scene, seeds: int, steps: int, seed: int = 7) -> dict[str, Any]:
    """Wake ``seeds`` sleepers of a settled deposit at once (chosen with a seeded generator), each
    sent down at 0.5 m/s, as snow running onto a deposit would: the wake spreads through the
    sleepers they touch (the narrowphase's ``wake_depth``) in the step of the wake, and the deposit
    is then partly awake. Returns that first step's ms (``wake_step_ms``: the spread and the solve
    of all it woke), the awake fraction after it, and ``steps`` more steps timed as usual (the
    partly awake deposit: ``step_ms``, ``systems_ms``), with the awake fraction after them."""
    import numpy as np

    rng = np.random.default_rng(seed)
    block = scene.blocks()[0]
    sleepers = np.flatnonzero(block.live("asleep"))
    chosen = rng.choice(sleepers, min(seeds, sleepers.shape[0]), replace=False)
    block.asleep[chosen], block.rest_time[chosen] = False, 0.0
    block.velocity[chosen] = [0.0, -0.5, 0.0]
    t0 = time.perf_counter()
    scene.step()
    wake_ms = (time.perf_counter() - t0) * 1e3
    woken = 1.0 - float(block.live("asleep").mean())
    out = _time_steps(scene, steps)
    out.pop("samples_ms")
    out.update(seeds=int(chosen.shape[0]), wake_step_ms=wake_ms, awake_after_wake=woken,
               awake_after=1.0 - float(block.live("asleep").mean()))
    return out


def _print(result: dict[str, Any], title: str) -> None:
    print(f"{title}: N = {result['n']:,}, threads = {result['threads']}")
    print(f"  median step  {result['step_ms']:9.2f} ms   (min {result['step_ms_min']:.2f} ms)")
    for name, ms in result["systems_ms"].items():
        print(f"    {name:<12} {ms:9.3f} ms")
    for key in ("first_step_ms", "compile_s", "pairs", "settle_steps", "asleep_fraction"):
        if key in result:
            print(f"  {key:<14} {result[key]:.4g}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.dense_slope", description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100_000, help="particles (10k, 100k, 1M, ...)")
    parser.add_argument("--steps", type=int, default=20, help="timed steps (median of them; at least 5)")
    parser.add_argument("--threads", type=int, default=1, help="threads for the parallel kernels")
    parser.add_argument("--settled", action="store_true", help="also time the settled, asleep deposit")
    parser.add_argument("--keep-sleeping", action=argparse.BooleanOptionalAction, default=None,
                        help="the settled deposit with the narrowphase's keep_sleeping on (its default) or off")
    parser.add_argument("--disturb", type=int, default=0, metavar="K",
                        help="then wake K sleepers of the settled deposit at once and time the wake and what follows")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    args = parser.parse_args(argv)
    if args.n < 1 or args.threads < 1:
        parser.error("--n and --threads must be >= 1")
    if (args.keep_sleeping is not None or args.disturb) and not args.settled:
        parser.error("--keep-sleeping / --no-keep-sleeping and --disturb are for the settled deposit: "
                     "give --settled too")
    if args.disturb < 0:
        parser.error("--disturb must be >= 0")
    results = {"motion": run_dense_slope(args.n, args.steps, args.threads)}
    if args.settled:
        results["settled"] = run_settled(args.n, args.steps, args.threads,
                                         keep_sleeping=args.keep_sleeping is not False, disturb=args.disturb)
        results["settled_over_motion"] = results["settled"]["step_ms"] / results["motion"]["step_ms"]
    if args.json:
        for r in results.values():
            if isinstance(r, dict):
                r.pop("samples_ms", None)
        json.dump(results, sys.stdout, indent=2)
        print()
        return 0
    _print(results["motion"], "dense slope in motion")
    if args.settled:
        _print(results["settled"], "settled deposit (asleep)")
        print(f"settled / in motion = {results['settled_over_motion']:.3f}")
        if "disturbed" in results["settled"]:
            d = results["settled"]["disturbed"]
            print(f"disturbed deposit: {d['seeds']:,} sleepers woken at once")
            print(f"  step of the wake {d['wake_step_ms']:9.2f} ms   (awake after it: {d['awake_after_wake']:.3f})")
            print(f"  median step      {d['step_ms']:9.2f} ms   (min {d['step_ms_min']:.2f} ms; awake after: "
                  f"{d['awake_after']:.3f})")
            for name, ms in d["systems_ms"].items():
                print(f"    {name:<12} {ms:9.3f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
