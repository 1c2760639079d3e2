"""What the ECS and the schedule cost by themselves, with the block design.

    python -m benchmarks.engine_overhead [--particles 1000000] [--blocks 64] [--systems 10]

Builds a scene of ``--blocks`` particle blocks holding ``--particles`` in all
and ``--systems`` no-op systems that each query ``(Transform, Velocity)`` and
touch every matched block (one Python call per block, no per-particle work).
The median time of a full fixed step is the engine's overhead per step: esper's
cached query, the run conditions, the timing and the per-block dispatch. It
also reports how long loading a scene file takes (parse, validate, build).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from components import Transform, Velocity
from engine.system import System


class NoOp(System):
    """Touches each matched block and does nothing else."""

    name = "noop"
    stage = "forces"
    query = (Transform, Velocity)

    def process(self, dt: float) -> None:
        for _, (tr, _vel) in self.matches():
            tr.block.count  # noqa: B018  (the per-block dispatch is what we time)


def build_scene(particles: int, blocks: int, systems: int):
    from engine import Scene

    lines = ["[scene]", "dt = 0.01"]
    for i in range(systems):
        lines += [f"[systems.noop{i}]", 'system = "benchmarks.engine_overhead:NoOp"']
    for b in range(blocks):
        lines += ["[[entities]]", f'name = "block{b}"', "[entities.particles]", "position = [[0.0, 0.0, 0.0]]",
                  f"capacity = {particles // blocks}"]
    scene = Scene.from_toml("\n".join(lines), "overhead.toml")
    per = particles // blocks
    for block in scene.blocks():
        block.kill(np.ones(block.count, dtype=bool))
        block.spawn(position=np.random.default_rng(0).random((per, 3)))
    return scene


def measure(particles: int, blocks: int, systems: int, steps: int = 200) -> dict[str, float]:
    scene = build_scene(particles, blocks, systems)
    scene.step(10)  # warm-up
    samples = []
    for _ in range(steps):
        t0 = time.perf_counter()
        scene.step(1)
        samples.append((time.perf_counter() - t0) * 1e3)
    scene.close()
    median = statistics.median(samples)
    return {"particles": particles, "blocks": blocks, "systems": systems, "median_ms_per_step": median,
            "per_system_block_us": median * 1e3 / (systems * blocks)}


def measure_load(path: str, repeats: int = 5) -> float:
    from engine import Scene

    Scene.load(path).close()  # warm imports and numba's cache
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        Scene.load(path).close()
        samples.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(samples)


def main(argv: list[str] | None = None) -> int:
    from benchmarks.args import StudyParser, int_at_least, one_line
    from engine.errors import LawineError

    prog = "python -m benchmarks.engine_overhead"
    p = StudyParser(prog=prog, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--particles", type=int_at_least(1), default=1_000_000, help="particles in all (default 1000000)")
    p.add_argument("--blocks", type=int_at_least(1), default=64, help="particle blocks (default 64)")
    p.add_argument("--systems", type=int_at_least(1), default=10, help="no-op systems (default 10)")
    p.add_argument("--scene", default="scenes/freefall.toml", help="scene file whose load time is measured")
    a = p.parse_args(argv)
    if a.blocks > a.particles:
        return one_line(prog, f"--blocks {a.blocks}: more blocks than --particles {a.particles}")
    try:
        r = measure(a.particles, a.blocks, a.systems)
        load_ms = measure_load(a.scene)
    except LawineError as err:  # (a scene file the engine refuses, one that is not there)
        return one_line(prog, err)
    print(f"no-op schedule: {a.systems} systems x {a.blocks} blocks, {a.particles:,} particles: "
          f"{r['median_ms_per_step']:.3f} ms per step (median of 200), "
          f"{r['per_system_block_us']:.2f} us per system per block")
    print(f"scene load ({a.scene}): {load_ms:.1f} ms (median of 5, imports warm)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
