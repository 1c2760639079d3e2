"""Sleep: resting particles fall asleep, cost no work, and wake when disturbed.

Independent answers: the rest timer is a sum of substeps (asleep exactly when
it reaches ``time``), a sleeping particle's state does not change at all, and
the broadphase's pair list shrinks to the pairs with an awake member (compared
with brute force).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from components.particles import VANISHED_CAP, ParticleBlock
from engine.errors import SceneError
from systems.broadphase import brute_force_pairs
from systems.sleep import wake_near_vanished

GROUND = """
[scene]
dt = 0.01
[systems.gravity]
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
[systems.terrain]
[systems.sleep]
speed = 0.05
time = {time}
[[entities]]
name = "ground"
[entities.terrain]
function = "flat"
size = [10.0, 10.0]
cell = 0.5
[[entities]]
name = "balls"
[entities.particles]
position = {position}
velocity = {velocity}
radius = 0.2
restitution = 0.0
friction = 0.5
"""


def _ground_scene(make_scene, position, velocity=None, time=0.5):
    velocity = velocity or [[0.0, 0.0, 0.0]]
    return make_scene(GROUND.format(position=position, velocity=velocity, time=time))


def test_resting_particle_falls_asleep_after_the_rest_time(make_scene):
    scene = _ground_scene(make_scene, [[0.0, 0.2, 0.0]], time=0.5)
    b = scene.blocks()[0]
    scene.step(49)  # 0.49 s at rest: not yet
    assert not b.asleep[0] and b.rest_time[0] == pytest.approx(0.49, abs=1e-9)
    scene.step(1)
    assert b.asleep[0]
    x = b.position[:1].copy()
    scene.step(100)
    np.testing.assert_array_equal(b.position[:1], x)  # a sleeper does not move
    np.testing.assert_array_equal(b.velocity[:1], 0.0)


@pytest.mark.parametrize("time", [0.0, 0.01])
def test_a_rest_window_of_one_substep_does_not_stop_a_ball_at_its_apex(make_scene, time):
    """A ball thrown up at 0.98 m/s passes under the sleep speed (0.05 m/s) for a substep or two at its
    apex; with ``time`` of a substep or less that window must not end in sleep (its velocity changes by
    g dt per substep there): the ball falls (landing after (v0 + sqrt(v0^2 + 2 g (y0 - r))) / g = 0.51 s)
    and rests on the ground within 2 s."""
    scene = _ground_scene(make_scene, [[0.0, 1.0, 0.0]], velocity=[[0.0, 0.98, 0.0]], time=time)
    scene.step(200)
    b = scene.blocks()[0]
    assert b.position[0, 1] == pytest.approx(0.2, abs=1e-6), "it came down to rest on the ground"


def test_moving_particle_stays_awake(make_scene):
    scene = _ground_scene(make_scene, [[0.0, 1.0, 0.0]], velocity=[[1.0, 0.0, 0.0]])
    scene.step(40)
    assert not scene.blocks()[0].asleep[0]


def test_a_hit_wakes_the_sleeper(make_scene):
    # a sleeping ball on the ground, and a ball sliding into it (3 m/s, about 2.5 m/s at contact)
    scene = _ground_scene(make_scene, [[0.0, 0.2, 0.0], [-0.7, 0.2, 0.0]],
                          velocity=[[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]], time=0.05)
    b = scene.blocks()[0]
    scene.step(6)
    assert b.asleep[0] and not b.asleep[1]
    scene.step(40)
    assert b.position[0, 0] > 0.05  # it was woken and pushed along


def test_sleeper_whose_support_moves_away_wakes_and_falls(make_scene):
    # a sleeping ball resting on a sleeping ball; the lower one is then kicked sideways
    scene = _ground_scene(make_scene, [[0.0, 0.2, 0.0], [0.0, 0.6, 0.0]], time=0.1)
    b = scene.blocks()[0]
    scene.step(30)
    assert b.asleep[:2].all()
    top = b.position[1, 1]
    b.asleep[0] = False
    b.velocity[0] = [3.0, 0.0, 0.0]
    scene.step(1)
    assert not b.asleep[1]  # woken by its support moving faster than wake_speed
    scene.step(60)
    assert b.position[1, 1] < top - 0.15  # and it fell down


def test_sleeper_whose_support_is_killed_wakes_and_falls(make_scene):
    # two sleeping balls stacked on the ground; the lower one is removed (as a sink or a merge would)
    scene = _ground_scene(make_scene, [[0.0, 0.2, 0.0], [0.0, 0.6, 0.0], [3.0, 0.6, 0.0]], time=0.1)
    b = scene.blocks()[0]
    scene.step(30)
    b.asleep[2] = True  # a sleeper far from the kill (floating, held only by sleep)
    assert b.asleep[:3].all()
    top = b.position[1, 1]
    b.kill(np.array([True, False, False]))
    scene.step(1)
    assert not b.asleep[0] and b.asleep[1]  # the top ball (now row 0) woke; the far one sleeps on
    assert scene.schedule.by_name["sleep"].system.woken_by_kills == 1
    scene.step(30)
    # it falls freely onto the ground: its centre ends at its radius above it
    assert b.position[0, 1] == pytest.approx(0.2, abs=0.01) and b.position[0, 1] < top - 0.3


def test_a_particle_whose_support_is_killed_as_its_rest_window_ends_does_not_fall_asleep(make_scene):
    # the support vanishes after the contacts were solved (here inside the terrain system, as its
    # outside = "kill" would), in the very substep the particle on it would fall asleep
    scene = _ground_scene(make_scene, [[0.0, 0.2, 0.0], [0.0, 0.6, 0.0]], time=0.1)
    b = scene.blocks()[0]
    terrain = scene.schedule.by_name["terrain"].system
    while b.rest_time[1] + scene.dt < 0.1:  # until the top ball's window ends next substep (as update_sleep adds)
        scene.step(1)
    assert not b.asleep[:2].any()
    solve = terrain.process

    def process_then_kill(dt):
        solve(dt)
        b.kill(np.array([True, False]), "sink")

    terrain.process = process_then_kill
    scene.step(1)
    terrain.process = solve
    assert b.count == 1 and not b.asleep[0]  # its rest window started again instead of ending
    scene.step(60)
    assert b.position[0, 1] == pytest.approx(0.2, abs=0.01)  # and it fell onto the ground


def _brute_force_near(x, r, w, dead, margin):
    """Movable particles within r + r_k + margin of a killed particle k."""
    if dead.shape[0] == 0:
        return np.zeros(x.shape[0], dtype=bool)
    d = np.linalg.norm(x[:, None, :] - dead[None, :, :3], axis=2)
    near = (d < r[:, None] + dead[None, :, 3] + margin).any(axis=1)
    return (w > 0.0) & near


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(1, 300), k=st.integers(0, 40),
       spread=st.sampled_from([0.5, 3.0, 1e4]), margin=st.sampled_from([0.0, 0.05, 1.0]))
def test_wake_near_vanished_equals_brute_force(seed, n, k, spread, margin):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-spread, spread, (n, 3))
    r = rng.uniform(0.01, 0.5, n)
    w = np.where(rng.random(n) < 0.1, 0.0, 1.0)  # some immovable: they never wake
    asleep = rng.random(n) < 0.7
    dead = np.concatenate([rng.uniform(-spread, spread, (k, 3)), rng.uniform(0.01, 0.5, (k, 1))], axis=1)
    if k:
        dead[: k // 2, :3] = x[rng.integers(0, n, k // 2), :3] + rng.normal(0.0, 0.3, (k // 2, 3))  # near some
    near = _brute_force_near(x, r, w, dead, margin)
    rest = np.where(rng.random(n) < 0.2, 0.0, 1.0)  # awake ones with and without a running rest timer
    before, rest_before = asleep.copy(), rest.copy()
    woken = wake_near_vanished(x, r, w, asleep, rest, dead, margin)
    assert woken == int((before & near).sum())  # sleepers near a kill wake
    np.testing.assert_array_equal(asleep, before & ~near)
    np.testing.assert_array_equal(rest, np.where(near, 0.0, rest_before))  # and every rest timer near one restarts


def test_wake_near_vanished_skips_non_finite_positions():
    x = np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]])
    dead = np.array([[0.3, 0.0, 0.0, 0.1], [np.inf, 0.0, 0.0, 0.1]])
    asleep = np.array([True, True])
    assert wake_near_vanished(x, np.full(2, 0.25), np.ones(2), asleep, np.zeros(2), dead, 0.0) == 1
    assert asleep.tolist() == [False, True]


def test_block_remembers_its_kills_until_taken():
    b = ParticleBlock(8)
    b.spawn(position=np.arange(15.0).reshape(5, 3), radius=np.array([0.1, 0.2, 0.3, 0.4, 0.5]))
    b.kill(np.array([False, True, False, True, False]))
    b.kill(np.array([True, False, False]))
    rows, overflow = b.take_vanished()
    assert not overflow
    np.testing.assert_array_equal(rows, [[3, 4, 5, 0.2], [9, 10, 11, 0.4], [0, 1, 2, 0.1]])
    assert b.take_vanished()[0].shape == (0, 4)  # taken: forgotten


def test_block_that_killed_too_many_reports_overflow():
    b = ParticleBlock(VANISHED_CAP + 1)
    b.spawn(position=np.zeros((VANISHED_CAP + 1, 3)))
    b.kill(np.ones(VANISHED_CAP + 1, dtype=bool))
    rows, overflow = b.take_vanished()
    assert overflow and rows.shape == (0, 4)
    assert b.take_vanished()[1] is False


def test_sleeping_pairs_leave_the_pair_list(make_scene):
    rng = np.random.default_rng(0)
    pos = rng.uniform([-2, 0.2, -2], [2, 0.2, 2], (60, 3)).round(3)
    scene = _ground_scene(make_scene, pos.tolist())
    b = scene.blocks()[0]
    b.asleep[:40] = True
    scene.schedule.set_enabled("sleep", False)
    scene.schedule.set_enabled("narrowphase", False)
    scene.schedule.set_enabled("terrain", False)
    scene.step()
    got = scene.resources["pairs"].as_array()
    got = got[np.lexsort((got[:, 1], got[:, 0]))]
    # the broadphase's default margin is 0.005 m; sleeper-awake pairs get its wake_margin (0.05 m) on top
    want = brute_force_pairs(b.live("position"), b.live("radius"), b.live("asleep"), margin=0.005, wake_margin=0.05)
    np.testing.assert_array_equal(got, want)
    b.asleep[:] = True
    scene.step()
    assert scene.resources["pairs"].count == 0


def test_bad_sleep_parameters_are_rejected(make_scene):
    with pytest.raises(SceneError) as err:
        make_scene(GROUND.format(position=[[0.0, 0.2, 0.0]], velocity=[[0.0, 0.0, 0.0]], time=-1.0))
    assert "systems.sleep.time" in str(err.value)


def test_a_ball_resting_on_a_sleeper_leaves_it_asleep(make_scene):
    """The awake top ball of a stack presses on its sleeping support every substep (gravity's kick
    g h, which the contact takes off again): that is no motion against it, so the support sleeps
    on, holds the top ball still, and the top ball falls asleep again."""
    scene = _ground_scene(make_scene, [[0.0, 0.2, 0.0], [0.0, 0.6, 0.0]], time=0.1)
    b = scene.blocks()[0]
    scene.step(30)
    assert b.asleep[:2].all()
    top = b.position[1].copy()
    b.asleep[1], b.rest_time[1] = False, 0.0
    for _ in range(30):
        scene.step()
        assert b.asleep[0]
    assert b.asleep[1]
    np.testing.assert_allclose(b.position[1], top, atol=1e-6)


@pytest.mark.parametrize("speed", [0.3, 0.1])
def test_a_support_sliding_away_slowly_wakes_what_rests_on_it(make_scene, speed):
    """A frictionless sleeping stack; the bottom ball slides away at a walking pace or slower: the
    top one wakes while they still touch and falls to the ground (it must not float asleep)."""
    text = GROUND.format(position=[[0.0, 0.2, 0.0], [0.0, 0.6, 0.0]], velocity=[[0.0, 0.0, 0.0]], time=0.1)
    scene = make_scene(text.replace("friction = 0.5", "friction = 0.0"))
    b = scene.blocks()[0]
    scene.step(30)
    assert b.asleep[:2].all()
    b.asleep[0], b.rest_time[0] = False, 0.0
    b.velocity[0] = [speed, 0.0, 0.0]
    scene.step(1)
    assert not b.asleep[1]
    scene.step(round(0.45 / speed / 0.01))  # the support is well out from under it by then
    assert b.position[1, 1] == pytest.approx(0.2, abs=0.01)  # on the ground


def _ball_on_incline(make_scene, angle_deg, mu, radius, cell, velocity=(0.0, 0.0, 0.0)):
    """One ball resting on an incline (falling towards +x), sleep on; returns the scene."""
    return make_scene(f"""
[systems.gravity]
[systems.integrate]
[systems.terrain]
[systems.sleep]
[[entities]]
name = "slope"
terrain = {{ function = "incline", angle = {angle_deg}, size = [40.0, 10.0], cell = {cell} }}
[[entities]]
name = "ball"
[entities.emitter]
count = 1
on_terrain = true
box = {{ min = [0.0, 0.0, 0.0], max = [0.0, 0.0, 0.0] }}
radius = {radius}
friction = {mu}
restitution = 0.0
velocity = [{velocity[0]!r}, {velocity[1]!r}, {velocity[2]!r}]
""")


def test_a_particle_creeping_off_a_slope_is_not_put_to_sleep(make_scene):
    """10 degrees, mu = 0.17: a = g (sin t - mu cos t) = 0.061 m/s^2 stays below the sleep speed for
    almost a second, yet the particle is sliding, not resting: it must cover s = a t^2 / 2."""
    import math

    angle, mu = math.radians(10.0), 0.17
    s = _ball_on_incline(make_scene, 10.0, mu, 0.1, 0.5)
    x0 = s.snapshot()["position"][0].copy()
    s.step(1200)  # 10 s
    moved = float(np.linalg.norm(s.snapshot()["position"][0] - x0))
    a = 9.81 * (math.sin(angle) - mu * math.cos(angle))
    assert moved == pytest.approx(0.5 * a * 10.0**2, rel=1e-3)
    assert not s.snapshot()["asleep"][0]


def test_a_particle_turning_round_on_a_slope_is_not_put_to_sleep(make_scene):
    """Sent up a 2 degree slope at 0.5 m/s with mu = 0.03, it stops after v0 / a_up and slides back
    down at a_down = g (sin t - mu cos t) = 0.048 m/s^2 (above the 0.02 m/s^2 of ``acceleration``):
    its speed passes through 0 and stays below the sleep speed for about a second, yet it is
    turning round, not at rest. Closed form of where it is along the slope after 10 s."""
    import math

    angle, mu, v0, g, t = math.radians(2.0), 0.03, 0.5, 9.81, 10.0
    s = _ball_on_incline(make_scene, 2.0, mu, 0.2, 1.0, (-v0 * math.cos(angle), v0 * math.sin(angle), 0.0))
    x0 = s.snapshot()["position"][0].copy()
    s.step(round(t / s.dt))
    a_up = g * (math.sin(angle) + mu * math.cos(angle))
    a_down = g * (math.sin(angle) - mu * math.cos(angle))
    t_up = v0 / a_up
    downhill = -v0**2 / (2.0 * a_up) + 0.5 * a_down * (t - t_up) ** 2  # m along the slope, downhill +
    moved = (s.snapshot()["position"][0] - x0) @ np.array([math.cos(angle), -math.sin(angle), 0.0])
    # the turn falls inside a substep, which friction ends at rest (it never reverses the slide):
    # the descent may start up to one substep late, a_down dt (t - t_up) metres short
    assert moved == pytest.approx(downhill, abs=a_down * s.dt * (t - t_up))
    assert not s.snapshot()["asleep"][0]


@pytest.mark.parametrize("push", [0.4, 0.15])
def test_a_slow_push_moves_a_sleeper_and_keeps_momentum(make_scene, push):
    """A frictionless slider at walking pace or slower (0.15 m/s: less than 2 g h, gravity's pull over
    two substeps) runs into a sleeping ball of equal mass with e = 0: momentum is conserved, so they
    carry on together at half the speed (not a wall that stops it)."""
    from components.particles import ParticleBlock

    s = make_scene("""
[systems.gravity]
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
[systems.terrain]
[systems.sleep]
[[entities]]
name = "ground"
terrain = { function = "flat", size = [10.0, 4.0], cell = 0.5 }
[[entities]]
name = "b"
particles = { position = [[0.0, 0.1, 0.0], [-1.0, 0.1, 0.0]], radius = 0.1, restitution = 0.0, friction = 0.0 }
""")
    b = s.component("b", ParticleBlock)
    s.step(90)
    assert b.asleep[:2].all()
    b.asleep[1], b.rest_time[1] = False, 0.0
    b.velocity[1] = [push, 0.0, 0.0]
    p0 = float(b.mass[:2] @ b.velocity[:2, 0])
    s.step(round(0.8 / push / s.dt) + 30)  # contact after 0.8 m
    assert float(b.mass[:2] @ b.velocity[:2, 0]) == pytest.approx(p0, rel=1e-9)
    np.testing.assert_allclose(b.velocity[:2, 0], [push / 2, push / 2], rtol=1e-6)


@pytest.mark.parametrize("switch", ["sleep", "terrain"])
def test_switching_a_physics_system_off_wakes_the_sleepers(make_scene, switch):
    """A ball asleep on the ground: switching sleep off sets it under simulation again, and switching
    the terrain off lets it fall freely (y = y0 - g t^2 / 2, the closed form, once it is awake)."""
    scene = _ground_scene(make_scene, [[0.0, 0.2, 0.0]], time=0.1)
    b = scene.blocks()[0]
    scene.step(20)
    assert b.asleep[0]
    scene.schedule.set_enabled(switch, False)
    assert not b.asleep[0] and b.rest_time[0] == 0.0
    if switch == "terrain":
        scene.step(10)
        assert b.position[0, 1] == pytest.approx(0.2 - 0.5 * 9.81 * 0.1**2, rel=1e-9)


@pytest.mark.parametrize("switch", ["guard", "emitter"])
def test_switching_a_system_that_decides_no_rest_leaves_the_sleepers_asleep(make_scene, switch):
    scene = make_scene(GROUND.format(position=[[0.0, 0.2, 0.0]], velocity=[[0.0, 0.0, 0.0]], time=0.1)
                       + "\n[systems.guard]\n[systems.emitter]\n")
    b = scene.component("balls", ParticleBlock)
    scene.step(20)
    assert b.asleep[0]
    scene.schedule.set_enabled(switch, False)
    assert b.asleep[0]


@pytest.mark.parametrize("time", [0.0, 0.02])
def test_the_shortest_rest_window_keeps_the_acceleration_threshold(make_scene, time):
    """A push of 0.03 m/s^2 (above the 0.02 m/s^2 threshold) from rest: over a window of two substeps
    the velocity changes by 0.03 h, against an allowance of 0.02 h (the window since its first substep
    ended), so it stays awake, as with a long window."""
    scene = make_scene(f"""
[scene]
dt = 0.01
gravity = [0.03, 0.0, 0.0]
[systems.gravity]
[systems.integrate]
[systems.sleep]
speed = 0.05
time = {time}
[[entities]]
name = "b"
particles = {{ position = [[0.0, 0.0, 0.0]] }}
""")
    scene.step(10)
    assert not scene.blocks()[0].asleep[0]


@pytest.mark.parametrize("change", ["heights", "position", "friction"])
def test_a_changed_terrain_wakes_the_sleepers(make_scene, change):
    """A ball asleep on flat ground at y = 0 (centre 0.2). The ground is lowered by 1 m, or moved
    100 m away, or made frictionless: the sleep system sees the change at its next substep and wakes
    the ball. Lowered, the ball then falls freely (y = 0.2 - g t^2 / 2, the closed form) and comes to
    rest on the new ground (centre at -0.8)."""
    from components.terrain import Terrain

    scene = _ground_scene(make_scene, [[0.0, 0.2, 0.0]], time=0.1)
    b = scene.blocks()[0]
    scene.step(20)
    assert b.asleep[0]
    ground = scene.component("ground", Terrain)
    if change == "heights":
        ground.heights = ground.heights - 1.0
    elif change == "position":
        ground.x0 += 100.0
    else:
        ground.friction = 0.0
    scene.step(1)  # (held for the substep in which the ground changed)
    assert not b.asleep[0] and b.position[0, 1] == 0.2
    if change != "heights":
        return
    scene.step(10)
    assert b.position[0, 1] == pytest.approx(0.2 - 0.5 * 9.81 * 0.1**2, rel=1e-9)
    scene.step(100)
    assert b.position[0, 1] == pytest.approx(-0.8, abs=1e-6)


def test_unchanged_terrain_leaves_the_sleepers_asleep(make_scene):
    scene = _ground_scene(make_scene, [[0.0, 0.2, 0.0]], time=0.1)
    b = scene.blocks()[0]
    scene.step(20)
    assert b.asleep[0]
    scene.step(50)
    assert b.asleep[0]


def test_the_shipped_pile_woken_after_it_slept_stays_put_unlike_a_cold_start():
    """scenes/pile.toml settles and sleeps; switched awake (sleep off), its contacts start from the
    impulses they fell asleep with, so over the next second no ball moves by 1 mm. Started cold
    (the same sleeping pile with its impulse table forgotten), it sags: a third of the balls move
    more than 1 mm."""
    from engine.scene import Scene

    moved = {}
    for start in ("kept", "cold"):
        scene = Scene.load(Path(__file__).resolve().parents[2] / "scenes" / "pile.toml")
        try:
            for _ in range(20):
                scene.step(60)
                if scene.snapshot()["asleep"].all():
                    break
            assert scene.snapshot()["asleep"].all()
            x0 = scene.snapshot()["position"].copy()
            if start == "cold":
                next(e.system for e in scene.schedule.fixed if e.name == "narrowphase")._scratch.forget()
            scene.schedule.set_enabled("sleep", False)
            scene.step(round(1.0 / scene.dt))
            moved[start] = np.linalg.norm(scene.snapshot()["position"] - x0, axis=1)
        finally:
            scene.close()
    assert moved["kept"].max() < 1e-3
    assert (moved["cold"] > 1e-3).sum() > 0.3 * moved["cold"].shape[0] and np.median(moved["cold"]) > 1e-3


@pytest.mark.parametrize("where", ["system", "scene"])
def test_a_change_of_gravity_wakes_the_sleepers_and_they_slide_by_the_closed_form(make_scene, where):
    """A ball asleep on flat ground (mu = 0.5). Gravity is tilted by 40 degrees (tan 40 = 0.84 > mu),
    set on the gravity system or as the scene's gravity while the scene runs: the sleep system sees
    the change at its next substep and wakes the ball, which then slides along x as on a 40-degree
    incline, s = g (sin a - mu cos a) t^2 / 2 (the closed form). Asleep, it would stay put."""
    scene = _ground_scene(make_scene, [[0.0, 0.2, 0.0]], time=0.1)
    b = scene.blocks()[0]
    scene.step(20)
    assert b.asleep[0]
    a = math.radians(40.0)
    tilted = 9.81 * np.array([math.sin(a), -math.cos(a), 0.0])
    if where == "system":
        gravity = next(e.system for e in scene.systems() if e.name == "gravity")
        gravity.acceleration = tilted
    else:
        scene.gravity = tilted
    scene.step(1)  # (held for the substep in which gravity changed)
    assert not b.asleep[0] and b.position[0, 0] == 0.0
    steps = 50
    scene.step(steps)
    t = steps * 0.01
    expected = 0.5 * 9.81 * (math.sin(a) - 0.5 * math.cos(a)) * t**2
    assert b.position[0, 0] == pytest.approx(expected, rel=1e-6)
    assert b.position[0, 1] == pytest.approx(0.2, abs=1e-9)


def test_an_unchanged_gravity_set_again_leaves_the_sleepers_asleep(make_scene):
    """Assigning the same gravity (a new array of the same values) is no change."""
    scene = _ground_scene(make_scene, [[0.0, 0.2, 0.0]], time=0.1)
    b = scene.blocks()[0]
    scene.step(20)
    assert b.asleep[0]
    scene.gravity = np.array(scene.gravity)
    scene.step(20)
    assert b.asleep[0]


@pytest.mark.parametrize("lead", [1, 5, 12])
def test_gravity_tilted_late_in_a_rest_window_does_not_end_in_sleep(make_scene, lead):
    """An awake ball resting on flat ground (mu = 0.5), its rest window (0.5 s) ending ``lead`` substeps
    from now, when gravity is tilted by 27 degrees (tan 27 = 0.51 > mu: it slides at
    g (sin a - mu cos a) = 0.083 m/s^2, little more than the sleep test's 0.02 m/s^2). Its window
    restarts at the change, so the slide is not mistaken for rest: awake, it slides from the change on
    by s = a t^2 / 2 (the closed form). (Without the restart the window ended within a few substeps,
    the velocity changed too little to tell, and it slept for good.)"""
    scene = _ground_scene(make_scene, [[0.0, 0.2, 0.0]], time=0.5)
    b = scene.blocks()[0]
    while b.rest_time[0] + lead * 0.01 < 0.5 - 1e-9:
        scene.step(1)
    assert not b.asleep[0] and b.rest_time[0] > 0.0
    a = math.radians(27.0)
    scene.gravity = 9.81 * np.array([math.sin(a), -math.cos(a), 0.0])
    scene.step(100)
    assert not b.asleep[0]
    slide = 9.81 * (math.sin(a) - 0.5 * math.cos(a))
    assert b.position[0, 0] == pytest.approx(0.5 * slide * (100 * 0.01) ** 2, rel=1e-6)


FRICTIONLESS = """
[scene]
dt = 0.01
[systems.gravity]
[systems.drag]
linear = {linear}
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
[systems.terrain]
[systems.sleep]
time = 0.1
[[entities]]
name = "ground"
[entities.terrain]
function = "flat"
size = [100.0, 100.0]
cell = 0.5
[[entities]]
name = "balls"
[entities.particles]
position = [[0.0, 0.2, 0.0]]
radius = 0.2
mass = 2.0
restitution = 0.0
friction = 0.0
"""


def test_a_new_wind_wakes_the_sleepers_and_the_air_carries_them_by_the_closed_form(make_scene):
    """A ball asleep on frictionless flat ground under linear drag (c1 = 1 N s/m, m = 2 kg: k = 0.5/s).
    A wind of 2 m/s along x is set on the drag system while the scene runs: the sleep system sees the
    new parameter value and wakes the ball, which the air then carries along x as
    x = w (t - (1 - exp(-k t)) / k) (the closed form of dv/dt = k (w - v) from rest)."""
    scene = make_scene(FRICTIONLESS.format(linear=1.0))
    b = scene.blocks()[0]
    scene.step(20)
    assert b.asleep[0]
    drag = next(e.system for e in scene.systems() if e.name == "drag")
    drag.wind = np.array([2.0, 0.0, 0.0])
    scene.step(1)  # (held for the substep it is seen in)
    assert not b.asleep[0] and b.position[0, 0] == 0.0
    scene.step(100)
    k, t = 0.5, 1.0
    assert b.position[0, 0] == pytest.approx(2.0 * (t - (1.0 - math.exp(-k * t)) / k), rel=1e-9)


def test_a_plugin_saying_its_forces_changed_wakes_the_sleepers_and_other_settings_do_not(make_scene):
    """``scene.physics_changed()`` (a plugin's own force field given new values) wakes every movable
    sleeper at the next substep; a new value for a setting outside the physics stages (the sleep
    system's own ``speed``) does not, nor does setting an attribute that is no declared parameter."""
    scene = make_scene(FRICTIONLESS.format(linear=0.0))
    b = scene.blocks()[0]
    scene.step(20)
    assert b.asleep[0]
    sleep = next(e.system for e in scene.systems() if e.name == "sleep")
    drag = next(e.system for e in scene.systems() if e.name == "drag")
    sleep.speed = 0.04
    drag.note = "not a parameter"
    scene.step(5)
    assert b.asleep[0]
    scene.physics_changed()
    scene.step(1)
    assert not b.asleep[0]
