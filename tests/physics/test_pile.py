"""Stacks and piles stay put once settled: no jitter, no creep.

Independent answer: a body at rest under gravity on a support must not move.
After a settling period the positions are compared over the following seconds
against a tight tolerance (far below a radius).
"""

from __future__ import annotations

import numpy as np
import pytest
from tests_support import SCENES

from components.particles import ParticleBlock
from engine.scene import Scene

STACK = """
[scene]
dt = 0.008333333333333333
[systems.gravity]
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
{terrain_system}
{floor}
[[entities]]
name = "stack"
[entities.particles]
position = {stack}
radius = 0.2
restitution = 0.3
friction = 0.5
"""

#: a flat 6 m x 6 m terrain entity
FLAT_TERRAIN = """
[[entities]]
name = "{name}"
[entities.terrain]
function = "flat"
size = [6.0, 6.0]
cell = 0.5
offset = {offset}
"""
FLAT_GROUND = FLAT_TERRAIN.format(name="ground", offset=[0.0, 0.0, 0.0])

FLOOR_PARTICLES = """
[[entities]]
name = "floor"
[entities.particles]
position = [[0.0, -0.2, 0.0]]
radius = 0.2
"""


@pytest.mark.parametrize("ground", ["terrain", "second terrain", "two terrains overlapping", "immovable particle"])
def test_ten_high_stack_stays_put(make_scene, ground):
    base = 0.2 if "terrain" in ground else 0.2 + 1e-9
    stack = [[0.0, base + 0.4 * k, 0.0] for k in range(10)]
    floor = {"terrain": FLAT_GROUND, "immovable particle": FLOOR_PARTICLES,
             # a terrain listed before the one the stack stands on: far away, or right under it as well
             "second terrain": FLAT_TERRAIN.format(name="other", offset=[40.0, -3.0, 0.0]) + FLAT_GROUND,
             "two terrains overlapping": FLAT_TERRAIN.format(name="other", offset=[1.0, 0.0, 0.0]) + FLAT_GROUND,
             }[ground]
    text = STACK.format(terrain_system="[systems.terrain]" if "terrain" in ground else "", floor=floor, stack=stack)
    scene = make_scene(text)
    if ground == "immovable particle":
        floor = scene.blocks()[0]
        # static scenery: immovable (inv_mass 0) and asleep (not integrated, never woken)
        floor.inv_mass[:1] = 0.0
        floor.asleep[:1] = True
    block = scene.blocks()[-1]
    scene.step(120)  # 1 s to settle into the contacts' slop
    settled = block.live("position").copy()
    # it compressed by less than the solver's slop per contact (2 mm), and stayed a vertical column
    assert abs(settled[-1, 1] - stack[-1][1]) < 10 * 0.0025
    np.testing.assert_array_equal(settled[:, [0, 2]], 0.0)
    scene.step(360)  # 3 more seconds
    np.testing.assert_allclose(block.live("position"), settled, rtol=0, atol=1e-6)
    assert np.abs(block.live("velocity")).max() < 1e-9


@pytest.mark.parametrize("iterations", [6, 30])
def test_a_heavy_top_on_a_stack_needs_more_sweeps_and_is_held_with_them(make_scene, iterations):
    # the documented limit (docs/physics.md, Limits): Gauss-Seidel converges slowly across a large
    # mass ratio. A top ball 100 times heavier than the nine under it: with the default 6 sweeps it
    # sinks into them and still rattles after 10 s; with 30 it comes to rest, every contact within
    # 1.5 times the slop (2 mm), a vertical column
    stack = [[0.0, 0.2 + 0.4 * k, 0.0] for k in range(10)]
    text = STACK.format(terrain_system="[systems.terrain]", floor=FLAT_GROUND, stack=stack)
    text = text.replace("[systems.narrowphase]", f"[systems.narrowphase]\niterations = {iterations}")
    text = text.replace("friction = 0.5", "friction = 0.5\nmass = " + str([1.0] * 9 + [100.0]))
    scene = make_scene(text)
    block = scene.blocks()[-1]
    scene.step(1200)  # 10 s
    p = block.live("position")
    penetration = 2 * 0.2 - np.diff(p[:, 1])  # of each ball into the one under it, m
    speed = np.abs(block.live("velocity")).max()
    if iterations == 6:
        assert speed > 1e-3 and penetration.max() > 3 * 0.002  # the limit: not held
        return
    assert speed < 1e-6
    assert penetration.max() < 1.5 * 0.002
    np.testing.assert_array_equal(p[:, [0, 2]], 0.0)


def _heap(make_scene, sleep: bool):
    text = (SCENES / "pile.toml").read_text()
    text = text.replace("count = 600", "count = 250")  # smaller for test speed
    if not sleep:
        text = text.replace("[systems.sleep]", "[systems.sleep]\nenabled = false")
    return make_scene(text, name="pile.toml")


def test_settled_pile_does_not_creep(make_scene):
    scene = _heap(make_scene, sleep=False)
    scene.step(400)  # ~3.3 s: the heap forms and settles
    p0 = scene.snapshot()["position"]
    assert p0[:, 1].max() > 1.0  # it is a heap, not a single layer
    scene.step(240)  # 2 more seconds
    p1 = scene.snapshot()["position"]
    np.testing.assert_allclose(p1, p0, rtol=0, atol=1e-5)
    kinetic, _ = scene.energy()
    assert kinetic < 1e-8


def test_pile_scene_runs_and_falls_asleep(make_scene):
    scene = _heap(make_scene, sleep=True)
    scene.step(5)
    assert np.isfinite(scene.snapshot()["position"]).all()
    scene.step(600)
    snap = scene.snapshot()
    assert np.isfinite(snap["position"]).all() and np.isfinite(snap["velocity"]).all()
    assert snap["asleep"].all()
    assert scene.particle_count == 250
    # asleep means still
    scene.step(60)
    np.testing.assert_array_equal(scene.snapshot()["position"], snap["position"])


def test_shipped_pile_scene_loads_and_steps():
    from engine import Scene

    with Scene.load(SCENES / "pile.toml") as scene:
        scene.step(3)
        snap = scene.snapshot()
        assert snap["position"].shape == (600, 3) and np.isfinite(snap["position"]).all()


def test_the_pile_runs_with_no_restitution_threshold():
    """restitution_threshold = 0 (every approach may bounce) is a valid setting: a ball drifting into
    one held by the ground from below must not divide by zero in the time-of-impact rebuild."""
    text = (SCENES / "pile.toml").read_text().replace("restitution_threshold = 0.5 ", "restitution_threshold = 0.0 ")
    assert "restitution_threshold = 0.0" in text
    s = Scene.from_toml(text.replace("count = 600", "count = 200"), path="pile-threshold-0.toml")
    s.step(400)
    assert np.isfinite(s.snapshot()["position"]).all()
    s.close()


@pytest.mark.parametrize("elsewhere", ["", "[[entities]]\nname = 'pair'\nparticles = { position = [[-2.0, 0.2, -2.0], "
                                           "[-2.0, 0.6, -2.0]], radius = 0.2 }\n"])
def test_a_ball_sliding_to_rest_on_the_ground_runs_out_v0_squared_over_2_mu_g(make_scene, elsewhere):
    """A ball at 3 m/s with mu = 0.5 on flat ground stops after v0^2 / (2 mu g) = 0.917 m, whether the
    narrowphase holds it by a ground row (another pair in the scene) or the terrain system alone."""
    mu, v0 = 0.5, 3.0
    s = make_scene(f"""
[scene]
dt = 0.008333333333333333
[systems.gravity]
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
[systems.terrain]
[[entities]]
name = "ground"
terrain = {{ function = "flat", size = [8.0, 8.0], cell = 0.5 }}
[[entities]]
name = "ball"
[entities.particles]
position = [[-1.0, 0.2, 1.0]]
velocity = [[{v0}, 0.0, 0.0]]
radius = 0.2
restitution = 0.0
friction = {mu}
{elsewhere}""")
    ball = s.component("ball", ParticleBlock)
    s.step(120)
    assert ball.position[0, 0] + 1.0 == pytest.approx(v0**2 / (2 * mu * 9.81), rel=2e-4)  # (first order in dt)
    assert ball.position[0, 1] == pytest.approx(0.2, abs=1e-9)  # it stays on the ground, not sunk
    np.testing.assert_array_equal(ball.velocity[0], 0.0)
