"""The documented limits of the contact physics, measured: how much each one costs, in numbers.

::

    python -m benchmarks.limits            # every case (a few seconds once compiled)
    python -m benchmarks.limits --quick    # shorter runs, for trying the command

docs/physics.md states where the contact model falls short of the physics; this study is where
the figures it quotes come from. Each case is a small scene with an independent expectation it
misses, and the study prints by how much:

* ``impacts``: three frictionless spheres in one substep, a heavy one hitting a light one that
  overlaps a third moving away at 30 degrees (no gravity). Newton's law per contact, solved
  together, creates kinetic energy; an exact sequence of two-body collisions would keep it for
  e = 1. Printed: K after / K before - 1, for e = 1 (every approach an impact; with the default 6
  sweeps and with 100: the gain is the solved targets', not the sweeps' error) and for e = 0.9
  with the narrowphase's defaults.
* ``edge``: a frictionless, inelastic ball of r = 0.5 m sliding at 3 m/s, and at 1 m/s, over a
  plateau's edge into a 60 degree face (terrain collision only, 0.5 m cells). Expected: its energy
  never rises. Printed: the largest rise of energy per unit mass above the start, J/kg (the slow
  ball rolls round the edge, pushed out along the line from the edge to its centre each substep
  without its velocity changing).
* ``cone``: the same ball climbing a cone 1.2 m high (slope 0.8), 0.3 m off its axis, for r = 0.5,
  0.25 and 0.1 m. Expected: no rise. Printed: the largest rise above the lowest energy so far,
  J/kg (a sphere crossing onto a triangle a substep late is pushed out along the tilted line to
  the edge it overlaps, without its velocity changing).
* ``heavy``: a ball 1e4 times heavier than the one under it, which rests on the ground, three
  light ones on top (r = 0.2 m, default solver). Expected: at rest. Printed: the largest speed the
  heavy ball reports and how far it moved, m (the projection holds it while the sweeps cannot
  take its velocity).
* ``bowl``: 100 balls of r = 0.45 m, e = 1, frictionless, in a closed bowl of random bumps (std
  0.3 m on 0.5 m cells), terrain only. Expected: no ball above its starting energy. Printed: the
  largest rise, m of height (energy per unit mass / g).
* ``cell``: one ball of r = 5 m among 3,000 of r = 0.05 m, against the 3,000 alone, a resting cloud:
  the broadphase's one cell size follows the largest radius. Printed: the ratio of the two step
  times (median of timed steps, measured alternately).
* ``slide-drag``: a light ball (v_t near 2 m/s) sliding down a 30 degree incline with quadratic
  drag, friction 0 and 0.5, dt 1/120 and 0.1 s. Expected: its speed tends to the terminal sliding
  speed of m g (sin t - mu cos t) = c2 v_t^2. Printed: v / v_t - 1 after 14 s (drag sees the
  velocity before the contact's friction takes its part off).
* ``rebound``: a ball dropped 1 m onto one of its own mass resting on the ground, e = 0.5 and 0.9,
  the default solver. Expected: it rebounds to e^2 times the drop, as off the ground. Printed: the
  first rebound's height / (e^2 h0) - 1 (Gauss-Seidel's sweeps through the ground row).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from typing import Any

import numpy as np

__all__ = ["main", "run"]

G = -9.81  # m/s^2


def _scene(text: str) -> Any:
    from engine.scene import Scene
    from engine.scenefile import parse_scene

    return Scene(parse_scene(text, "limits.toml"))


def impacts(e: float, threshold: float | None, iterations: int = 6) -> float:
    """K after / K before - 1 of the three-sphere impact (module docstring), ``iterations`` sweeps."""
    m_a, m_b, m_c, gap_ab, angle, v_a, v_c = 2.0344, 0.74256, 9.3468, 0.00936, 0.51818, 8.8684, 2.8288
    gap_bc = -0.0109837  # m (negative: b and c overlap)
    if threshold is not None:  # (the overlap of the e = 1 case, every approach an impact)
        gap_bc = -0.01472
    x_b = np.array([0.4 + gap_ab, 0.0, 0.0])
    d = np.array([math.cos(angle), math.sin(angle), 0.0])
    x_c = (x_b + (0.4 + gap_bc) * d).tolist()
    vc = (v_c * d).tolist()
    rule = f"iterations = {iterations}\n" + ("" if threshold is None else f"restitution_threshold = {threshold}\n")
    s = _scene(f"""
[scene]
dt = 0.004
gravity = [0.0, 0.0, 0.0]
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
{rule}[[entities]]
name = "a"
[entities.particles]
position = [[0.0, 0.0, 0.0], [{float(x_b[0])!r}, 0.0, 0.0], [{x_c[0]!r}, {x_c[1]!r}, 0.0]]
velocity = [[{v_a}, 0.0, 0.0], [0.0, 0.0, 0.0], [{vc[0]!r}, {vc[1]!r}, 0.0]]
radius = 0.2
mass = [{m_a}, {m_b}, {m_c}]
restitution = {e}
friction = 0.0
""")
    k0 = s.energy()[0]
    s.step(60)
    gain = s.energy()[0] / k0 - 1.0
    s.close()
    return float(gain)


def _glide(heights: np.ndarray, x: list[float], v: list[float], r: float, h: float, seconds: float) -> np.ndarray:
    """Energy per unit mass of one ball, terrain collision only, after each substep (J/kg)."""
    from components.terrain import Terrain
    from systems.terrain import collide_terrain

    t = Terrain(heights, cell=0.5)
    clearance = t.clearance()
    xs, vs = np.array([x], dtype=np.float64), np.array([v], dtype=np.float64)
    energy = []
    for _ in range(round(seconds / h)):
        vs[0, 1] += G * h  # (exact free flight over the substep)
        xs[0] += vs[0] * h - np.array([0.0, 0.5 * G * h * h, 0.0])
        collide_terrain(xs, vs, np.array([r]), np.zeros(1), np.zeros(1), np.zeros(1, bool), t.heights, clearance,
                        t.x0, t.z0, t.cell, 1.0, 1.0, 0.0, G, 0.0, h, 0.01, True)
        energy.append(0.5 * float((vs[0] ** 2).sum()) - G * float(xs[0, 1]))
    return np.array(energy)


def edge(speed: float = 3.0) -> float:
    xs = np.arange(81) * 0.5
    heights = np.tile(np.where(xs <= 10.0, 0.0, -(xs - 10.0) * math.tan(math.radians(60.0))), (9, 1))
    e = _glide(heights, [7.0, 0.5, 2.0], [speed, 0.0, 0.0], 0.5, 1 / 120, 2.0 * 3.0 / speed)
    start = 0.5 * speed * speed - G * 0.5
    return float(max(e.max() - start, 0.0))


def cone(r: float, h: float = 1 / 120) -> float:
    from components.terrain import surface_at

    xs, zs = np.arange(81) * 0.5, np.arange(21) * 0.5
    X, Z = np.meshgrid(xs, zs)
    heights = np.maximum(0.0, 1.2 - np.hypot(X - 12.0, Z - 5.0) * 0.8)
    _, s, _, ny, _ = surface_at(heights, 0.0, 0.0, 0.5, 6.0, 5.3)
    e = _glide(heights, [6.0, s + r / ny + 1e-6, 5.3], [6.0, 0.0, 0.0], r, h, 3.0)
    return float((e - np.minimum.accumulate(e)).max())


def _on_flat_ground(particles: str, size: float, dt: float | None = None) -> Any:
    """Particles (the ``[entities.particles]`` table's lines) on flat ground of ``size`` m, 0.5 m cells,
    with gravity, integration, sphere contacts and terrain collision (the scene's dt, or ``dt``)."""
    return _scene(f"""
[scene]
{"" if dt is None else f"dt = {dt!r}"}
[systems.gravity]
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
[systems.terrain]
[[entities]]
name = "g"
terrain = {{ function = "flat", size = [{size}, {size}], cell = 0.5 }}
[[entities]]
name = "s"
[entities.particles]
{particles}
""")


def heavy(seconds: float) -> tuple[float, float]:
    s = _on_flat_ground("""
position = [[0.0, 0.2, 0.0], [0.0, 0.6, 0.0], [0.0, 1.0, 0.0], [0.0, 1.4, 0.0], [0.0, 1.8, 0.0]]
radius = 0.2
mass = [1.0, 1e4, 1.0, 1.0, 1.0]
restitution = 0.2
friction = 0.5""", 20.0)
    block = s.blocks()[0]
    speed = moved = 0.0
    for _ in range(round(seconds / s.dt)):
        s.step(1)
        speed = max(speed, float(np.linalg.norm(block.velocity[1])))
        moved = max(moved, abs(float(block.position[1, 1]) - 0.6))
    s.close()
    return speed, moved


def bowl(seconds: float) -> float:
    rng = np.random.default_rng(0)
    x = (np.arange(41) - 20) * 0.5
    X, Z = np.meshgrid(x, x)
    heights = 0.08 * (X**2 + Z**2) + 0.3 * rng.standard_normal((41, 41))
    from components.terrain import Terrain
    from systems.terrain import collide_terrain

    t = Terrain(heights, cell=0.5, x0=-10.0, z0=-10.0)
    n, r, h = 100, 0.45, 1 / 120
    xs = np.column_stack([rng.uniform(-6, 6, n), np.zeros(n), rng.uniform(-6, 6, n)])
    xs[:, 1] = t.height_at(xs[:, 0], xs[:, 2]) + r / t.normal_at(xs[:, 0], xs[:, 2])[:, 1] + rng.uniform(0.5, 3.0, n)
    vs = rng.uniform(-3.0, 3.0, (n, 3))
    energy0 = 0.5 * (vs**2).sum(axis=1) - G * xs[:, 1]
    clearance, rise = t.clearance(), 0.0
    for _ in range(round(seconds / h)):
        vs[:, 1] += G * h
        xs += vs * h - np.array([0.0, 0.5 * G * h * h, 0.0])
        collide_terrain(xs, vs, np.full(n, r), np.ones(n), np.zeros(n), np.zeros(n, bool), t.heights, clearance,
                        t.x0, t.z0, t.cell, 1.0, 1.0, 0.0, G, 0.0, h, 0.01, True)
        rise = max(rise, float((0.5 * (vs**2).sum(axis=1) - G * xs[:, 1] - energy0).max()))
    return rise / -G


def cell(steps: int) -> float:
    rng = np.random.default_rng(1)
    small = rng.uniform(-6.0, 6.0, (3000, 3)).tolist()

    def cloud(big: bool) -> Any:
        positions = small + ([[20.0, 0.0, 0.0]] if big else [])
        radii = [0.05] * 3000 + ([5.0] if big else [])
        return _scene(f"""
[scene]
gravity = [0.0, 0.0, 0.0]
[systems.broadphase]
[systems.narrowphase]
[[entities]]
name = "c"
[entities.particles]
position = {positions}
radius = {radii}
""")

    scenes = {False: cloud(False), True: cloud(True)}
    times: dict[bool, list[float]] = {False: [], True: []}
    for s in scenes.values():
        s.step(2)
    for _ in range(steps):
        for big, s in scenes.items():
            t0 = time.perf_counter()
            s.step(1)
            times[big].append(time.perf_counter() - t0)
    for s in scenes.values():
        s.close()
    return statistics.median(times[True]) / statistics.median(times[False])


def slide_drag(mu: float, dt: float, seconds: float) -> float:
    """A light ball (r = 0.1 m, density 300, drag factor 20, Cd 0.47 in air of 1.2 kg/m^3) sliding down
    a 30 degree incline with friction mu: its speed after ``seconds`` against the terminal sliding
    speed m g (sin t - mu cos t) = c2 v_t^2. Returns v / v_t - 1."""
    t = math.radians(30.0)
    r, x0 = 0.1, -95.0
    p = [x0 + r * math.sin(t), -math.tan(t) * x0 + r * math.cos(t)]
    ball = f"radius = {r}, friction = {mu}, restitution = 0.0, density = 300.0, drag = 20.0"
    s = _scene(f"""
[scene]
dt = {dt!r}
[systems.gravity]
[systems.drag]
cd = 0.47
[systems.integrate]
[systems.terrain]
[[entities]]
name = "ground"
terrain = {{ function = "incline", angle = 30.0, size = [200.0, 4.0], cell = 1.0 }}
[[entities]]
name = "p"
particles = {{ position = [[{p[0]!r}, {p[1]!r}, 0.0]], {ball} }}
""")
    from components.particles import ParticleBlock

    b = s.component("p", ParticleBlock)
    s.step(round(seconds / dt))
    v, m = float(np.linalg.norm(b.velocity[0])), float(b.mass[0])
    s.close()
    c2 = 20.0 * 0.5 * 1.2 * 0.47 * math.pi * r * r  # kg/m
    return v / math.sqrt(m * -G * (math.sin(t) - mu * math.cos(t)) / c2) - 1.0


def rebound(e: float, dt: float) -> float:
    """A ball (r = 0.2 m) dropped 1 m onto a ball of its own mass resting on flat ground, the default
    solver: the first rebound's height above the touch against e^2 times the drop (the resting ball
    on the immovable ground should send it back as the ground itself would). Returns h1 / (e^2 h0) - 1."""
    r, h0 = 0.2, 1.0
    s = _on_flat_ground(f"position = [[0.0, {r}, 0.0], [0.0, {3 * r + h0}, 0.0]]\nradius = {r}\nrestitution = {e}",
                        4.0, dt)
    b = s.blocks()[0]
    top = math.nan
    prev = 0.0
    for _ in range(round(3.0 / dt)):
        s.step(1)
        vy = float(b.velocity[1, 1])
        if prev <= 0.0 < vy:  # leaving: the height its speed carries it to, above the point of touch
            top = float(b.position[1, 1]) - 3 * r + vy * vy / (2 * -G)
            break
        prev = vy
    s.close()
    return top / (e * e * h0) - 1.0


def run(quick: bool = False) -> dict[str, Any]:
    speed, moved = heavy(2.0 if quick else 20.0)
    return {
        "impacts_gain_e1": impacts(1.0, 0.0),
        "impacts_gain_e1_100_sweeps": impacts(1.0, 0.0, 100),
        "impacts_gain_e09_defaults": impacts(0.9, None),
        "edge_rise_j_per_kg": edge(),
        "edge_slow_rise_j_per_kg": edge(1.0),
        "cone_rise_j_per_kg": {str(r): cone(r) for r in (0.5, 0.25, 0.1)},
        "heavy_speed_m_s": speed,
        "heavy_moved_m": moved,
        "bowl_rise_m": bowl(3.0 if quick else 30.0),
        "cell_step_ratio": cell(5 if quick else 30),
        "slide_drag_speed_error": {f"mu={mu} dt={dt:.4g}": slide_drag(mu, dt, 14.0)
                                   for mu in (0.0, 0.5) for dt in (1 / 120, 0.1)},
        "rebound_error": {f"e={e} dt={dt:.4g}": rebound(e, dt) for e in (0.5, 0.9) for dt in (1 / 120, 0.002)},
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.limits", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs (the heavy ball 2 s, the bowl 3 s)")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    args = parser.parse_args(argv)
    out = run(args.quick)
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    sweeps = out["impacts_gain_e1_100_sweeps"]
    print(f"impacts: K gain {out['impacts_gain_e1']:+.1%} with e = 1 ({sweeps:+.1%} with 100 sweeps), "
          f"{out['impacts_gain_e09_defaults']:+.1%} with e = 0.9 and the defaults")
    print(f"edge: largest energy rise {out['edge_rise_j_per_kg']:.3g} J/kg at 3 m/s, "
          f"{out['edge_slow_rise_j_per_kg']:.3g} J/kg at 1 m/s")
    print("cone: largest rise above the lowest energy so far "
          + ", ".join(f"{v:.3g} J/kg (r = {k} m)" for k, v in out["cone_rise_j_per_kg"].items()))
    print(f"heavy: a ball 1e4 times heavier reports up to {out['heavy_speed_m_s']:.3g} m/s, moving "
          f"{out['heavy_moved_m']:.3g} m")
    print(f"bowl: largest rise above a ball's starting energy {out['bowl_rise_m']:.3g} m")
    print(f"cell: one r = 5 m ball among 3,000 of 0.05 m makes the step {out['cell_step_ratio']:.3g} times as long")
    print("slide-drag: terminal sliding speed against m g (sin t - mu cos t) = c2 v_t^2: "
          + ", ".join(f"{v:+.2%} ({k})" for k, v in out["slide_drag_speed_error"].items()))
    print("rebound: first rebound off a ball resting on the ground against e^2 h0: "
          + ", ".join(f"{v:+.1%} ({k})" for k, v in out["rebound_error"].items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
