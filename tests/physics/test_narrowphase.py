"""Sphere-sphere contacts obey the collision laws.

Independent answers: conservation of momentum, the closed-form outcome of a
head-on collision of two spheres with restitution e,

    u_n' = -e u_n,    dK = (1 - e^2)/2 * m1 m2/(m1 + m2) * u_n^2,

the velocity swap of equal masses at e = 1, and the fact that a frictionless
contact impulse acts along the normal only.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from components.particles import ParticleBlock
from engine.errors import SceneError
from systems.broadphase import CollisionSet, Grid, Pairs
from systems.narrowphase import solve_contacts


def _block(x, v, m, r, e=0.5, mu=0.0, inv_mass=None):
    n = len(x)
    b = ParticleBlock(n)
    cols = dict(position=np.asarray(x, float), velocity=np.asarray(v, float), mass=np.asarray(m, float),
                radius=np.broadcast_to(np.asarray(r, float), (n,)).copy(),
                restitution=np.full(n, e), friction=np.full(n, mu))
    if inv_mass is not None:
        cols["inv_mass"] = np.asarray(inv_mass, float)
    b.spawn(**cols)
    return b


def _solve(b, **kw):
    cs = CollisionSet()
    cs.gather([b])
    i, j = Grid().find(cs.position, cs.radius, cs.asleep)
    kw.setdefault("restitution_threshold", 0.0)
    return solve_contacts(cs, Pairs(i.copy(), j.copy()), **kw)


def _unit(a, b):
    d = np.array([np.cos(a) * np.cos(b), np.sin(b), np.sin(a) * np.cos(b)])
    return d / np.linalg.norm(d)


masses = st.floats(0.01, 100.0)
angles = st.floats(-np.pi, np.pi)


@settings(max_examples=60, deadline=None)
@given(m1=masses, m2=masses, e=st.floats(0.0, 1.0), speed=st.floats(0.1, 20.0), a=angles, b=angles,
       mu=st.sampled_from([0.0, 0.5]), r1=st.floats(0.02, 2.0), r2=st.floats(0.02, 2.0))
def test_head_on_collision_law(m1, m2, e, speed, a, b, mu, r1, r2):
    n = _unit(a, b)
    x = np.array([np.zeros(3), n * 0.99 * (r1 + r2)])
    v = np.array([n * speed * m2 / (m1 + m2), -n * speed * m1 / (m1 + m2)]) + np.array([1.0, -2.0, 0.5])
    blk = _block(x, v, [m1, m2], [r1, r2], e=e, mu=mu)
    p0 = m1 * v[0] + m2 * v[1]
    k0 = 0.5 * (m1 * v[0] @ v[0] + m2 * v[1] @ v[1])
    assert _solve(blk) == 1
    v1, v2 = blk.live("velocity")
    p1 = m1 * v1 + m2 * v2
    np.testing.assert_allclose(p1, p0, rtol=0, atol=1e-12 * (abs(m1 * v[0]) + abs(m2 * v[1])).max())
    # u_n' = -e u_n  (u_n = -speed before)
    assert (v2 - v1) @ n == pytest.approx(e * speed, rel=1e-9, abs=1e-12 * speed)
    k1 = 0.5 * (m1 * v1 @ v1 + m2 * v2 @ v2)
    dk = (1 - e * e) / 2 * m1 * m2 / (m1 + m2) * speed**2
    assert k0 - k1 == pytest.approx(dk, rel=1e-8, abs=1e-12 * k0)


def test_equal_masses_swap_at_e_equal_one():
    blk = _block([[0, 0, 0], [0.39, 0, 0]], [[2.0, 0, 0], [-0.5, 0, 0]], [1.0, 1.0], 0.2, e=1.0)
    _solve(blk)
    np.testing.assert_array_equal(blk.live("velocity"), [[-0.5, 0, 0], [2.0, 0, 0]])
    rng = np.random.default_rng(1)
    for _ in range(20):
        m = rng.uniform(0.1, 50)
        n = _unit(*rng.uniform(-3, 3, 2))
        va, vb = n * rng.uniform(1, 5), -n * rng.uniform(1, 5)
        blk = _block([np.zeros(3), 0.39 * n], [va, vb], [m, m], 0.2, e=1.0)
        _solve(blk)
        np.testing.assert_allclose(blk.live("velocity"), [vb, va], rtol=0, atol=1e-14 * 10)


@settings(max_examples=40, deadline=None)
@given(m1=masses, m2=masses, e=st.floats(0.0, 1.0), a=angles, b=angles, seed=st.integers(0, 2**31))
def test_frictionless_oblique_collision_changes_only_the_normal_component(m1, m2, e, a, b, seed):
    rng = np.random.default_rng(seed)
    n = _unit(a, b)
    v = rng.uniform(-5, 5, (2, 3))
    v[0] += n * 6.0  # make sure they approach
    blk = _block([np.zeros(3), 0.59 * n], v, [m1, m2], 0.3, e=e, mu=0.0)
    _solve(blk)
    w = blk.live("velocity")
    tangential = lambda u: u - np.outer(u @ n, n)  # noqa: E731
    np.testing.assert_allclose(tangential(w), tangential(v), rtol=0, atol=1e-12 * 20)


def test_friction_is_bounded_by_the_coulomb_cone_and_can_stop_sliding():
    n = np.array([0.0, 1.0, 0.0])
    # weak friction: the tangential impulse is exactly mu times the normal impulse (sliding)
    blk = _block([[0, 0, 0], [0, 0.39, 0]], [[0, 0, 0], [3.0, -1.0, 0]], [1.0, 2.0], 0.2, e=0.0, mu=0.1)
    _solve(blk)
    v1, v2 = blk.live("velocity")
    jn = 1.0 * (v1 @ n) * -1  # impulse on particle 1 along -n, kg m/s
    jt = abs(1.0 * v1[0])
    assert jn > 0 and jt == pytest.approx(0.1 * jn, rel=1e-12)
    # strong friction: the contact stops the sliding (u_t = 0), never reverses it
    blk = _block([[0, 0, 0], [0, 0.39, 0]], [[0, 0, 0], [0.3, -2.0, 0]], [1.0, 2.0], 0.2, e=0.0, mu=2.0)
    _solve(blk)
    v1, v2 = blk.live("velocity")
    assert v2[0] - v1[0] == pytest.approx(0.0, abs=1e-12)
    assert v2[0] > 0


def test_immovable_particle_reflects_and_stays():
    blk = _block([[0, 0, 0], [0, 0.39, 0]], [[0, 0, 0], [0, -4.0, 0]], [1.0, 1.0], 0.2, e=0.5,
                 inv_mass=[0.0, 1.0])
    _solve(blk)
    np.testing.assert_array_equal(blk.live("velocity")[0], 0.0)
    np.testing.assert_allclose(blk.live("velocity")[1], [0, 2.0, 0], atol=1e-15)
    p = blk.live("position")
    np.testing.assert_array_equal(p[0], 0.0)  # position projection does not move it either
    assert p[1, 1] > 0.39


def test_an_immovable_particle_given_a_velocity_is_still_a_fixed_obstacle():
    # spawned with a velocity (mass inf, or inv_mass 0): it has none, so a ball at rest against it
    # (e = 1) stays at rest instead of being launched at 2 v by an obstacle that never moves
    for extra in (dict(inv_mass=[1.0, 0.0]), {}):
        masses = [1.0, np.inf] if not extra else [1.0, 1.0]
        blk = _block([[0, 0, 0], [0.395, 0, 0]], [[0, 0, 0], [-2.0, 0, 0]], masses, 0.2, e=1.0, **extra)
        np.testing.assert_array_equal(blk.live("velocity"), 0.0)
        _solve(blk)
        np.testing.assert_array_equal(blk.live("velocity"), 0.0)


def test_a_particle_made_immovable_while_moving_stops():
    from engine.scene import Scene

    scene = Scene.from_toml("""
[scene]
dt = 0.01
[systems.integrate]
[[entities]]
name = "p"
[entities.particles]
position = [[0.0, 0.0, 0.0]]
velocity = [[3.0, 0.0, 0.0]]
radius = 0.1
""", path="<immovable>")
    block = scene.blocks()[0]
    scene.step(1)
    assert block.live("position")[0, 0] == pytest.approx(0.03)
    block.inv_mass[0] = 0.0  # frozen by a plugin or a script: a fixed obstacle from now on
    scene.step(2)
    np.testing.assert_array_equal(block.live("velocity")[0], 0.0)
    assert block.live("position")[0, 0] == pytest.approx(0.03)
    scene.close()


def test_position_projection_adds_no_velocity_and_keeps_the_centre_of_mass():
    from systems.broadphase import brute_force_pairs

    rng = np.random.default_rng(0)
    x = rng.uniform(0, 3.0, (60, 3))
    m = rng.uniform(0.5, 3.0, 60)
    blk = _block(x, np.zeros((60, 3)), m, 0.25, e=0.5, mu=0.3)
    pairs = brute_force_pairs(x, blk.live("radius"))

    def depth(p):
        return 0.5 - np.linalg.norm(p[pairs[:, 1]] - p[pairs[:, 0]], axis=1)

    before = depth(x).max()
    com0 = m @ x / m.sum()
    _solve(blk, iterations=4, position_iterations=30, beta=0.8, slop=0.001)
    np.testing.assert_array_equal(blk.live("velocity"), 0.0)  # not one bit of velocity
    np.testing.assert_allclose(m @ blk.live("position") / m.sum(), com0, rtol=0, atol=1e-13)
    assert before > 0.1 and depth(blk.live("position")).max() < 0.01  # the overlaps are (nearly) gone


def test_slow_contacts_do_not_bounce():
    blk = _block([[0, 0, 0], [0.39, 0, 0]], [[0.2, 0, 0], [0, 0, 0]], [1.0, 1.0], 0.2, e=1.0)
    _solve(blk, restitution_threshold=0.5)
    v1, v2 = blk.live("velocity")
    assert v2[0] - v1[0] == pytest.approx(0.0, abs=1e-15)  # perfectly inelastic below the threshold
    blk = _block([[0, 0, 0], [0.39, 0, 0]], [[0.8, 0, 0], [0, 0, 0]], [1.0, 1.0], 0.2, e=1.0)
    _solve(blk, restitution_threshold=0.5)
    np.testing.assert_allclose(blk.live("velocity"), [[0, 0, 0], [0.8, 0, 0]], atol=1e-15)


@pytest.mark.parametrize("seed", range(3))
def test_many_body_momentum_is_conserved(seed):
    rng = np.random.default_rng(seed)
    n = 300
    x = rng.uniform(0, 3, (n, 3))
    v = rng.normal(0, 2, (n, 3))
    m = rng.uniform(0.1, 10, n)
    blk = _block(x, v, m, rng.uniform(0.1, 0.3, n), e=0.3, mu=0.4)
    blk.restitution[:n] = rng.uniform(0, 1, n)
    blk.friction[:n] = rng.uniform(0, 1, n)
    p0 = m @ v
    assert _solve(blk, iterations=10) > 100
    p1 = m @ blk.live("velocity")
    scale = np.abs(m[:, None] * v).sum(axis=0)
    np.testing.assert_allclose(p1, p0, rtol=0, atol=1e-12 * scale.max())


def _scene_text(extra: str = "", velocity: str = "[[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]", threads: int = 1) -> str:
    return f"""
[scene]
dt = 0.01
gravity = [0.0, 0.0, 0.0]
threads = {threads}
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
{extra}
[[entities]]
name = "balls"
[entities.particles]
position = [[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]]
velocity = {velocity}
radius = 0.2
"""


@pytest.mark.parametrize(
    "extra, key",
    [
        ("iterations = -1", "systems.narrowphase.iterations"),
        ("restitution_threshold = -0.1", "systems.narrowphase.restitution_threshold"),
        ("position_fraction = 1.5", "systems.narrowphase.position_fraction"),
        ("slop = -1.0", "systems.narrowphase.slop"),
        ("wake_speed = 0.0", "systems.narrowphase.wake_speed"),
    ],
)
def test_bad_parameters_are_rejected_with_their_key(make_scene, extra, key):
    with pytest.raises(SceneError) as err:
        make_scene(_scene_text(extra))
    assert key in str(err.value)


def test_substep_too_long_for_the_initial_speeds_is_reported(make_scene):
    with pytest.raises(SceneError) as err:
        make_scene(_scene_text(velocity="[[30.0, 0.0, 0.0], [0.0, 0.0, 0.0]]"))
    assert "scene.dt" in str(err.value) and "balls" in str(err.value)


def test_scene_collision_is_deterministic_across_runs_and_threads(make_scene):
    text = """
[scene]
dt = 0.005
seed = 3
threads = {threads}
[systems.gravity]
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
[[entities]]
name = "floor"
[entities.particles]
position = {floor}
radius = 0.3
mass = 1e15
[[entities]]
name = "rain"
[entities.particles]
position = {rain}
radius = 0.15
"""
    rng = np.random.default_rng(0)
    floor = [[float(a), 0.0, float(b)] for a in np.arange(-2, 2.01, 0.5) for b in np.arange(-2, 2.01, 0.5)]
    rain = rng.uniform([-1.5, 0.5, -1.5], [1.5, 3.0, 1.5], (150, 3)).round(3).tolist()
    hashes = []
    for k, threads in enumerate((1, 1, 2)):
        s = make_scene(text.format(threads=threads, floor=floor, rain=rain), name=f"s{k}.toml")
        # static floor: immovable and asleep (not integrated, never woken)
        s.blocks()[0].inv_mass[:] = 0.0
        s.blocks()[0].asleep[:] = True
        s.step(60)
        hashes.append(s.state_hash())
    assert hashes[0] == hashes[1] == hashes[2]


def test_billiards_scene_follows_the_collision_laws():
    from tests_support import SCENES

    from engine import Scene

    with Scene.load(SCENES / "billiards.toml") as scene:
        blocks = {b.name: b for b in scene.blocks()}
        p0 = scene.momentum()
        k_oblique0 = 0.5 * 0.17 * 2.0**2
        scene.step(400)  # 2 s: every pair has collided and separated
        v = {name: b.live("velocity") for name, b in blocks.items()}
        snap = scene.snapshot()
        assert np.isfinite(snap["position"]).all()
        np.testing.assert_allclose(scene.momentum(), p0, rtol=0, atol=1e-12)
        # head on, 1 kg at 2 m/s onto 3 kg, e = 0.6: v1' = (m1 - e m2) v/(m1+m2), v2' = (1 + e) m1 v/(m1+m2)
        np.testing.assert_allclose(v["head_on"][:, 0], [(1 - 0.6 * 3) * 2 / 4, 1.6 * 2 / 4], rtol=1e-12)
        # equal masses, e = 1: exchange
        np.testing.assert_allclose(v["cradle"], [[0, 0, 0], [2.0, 0, 0]], atol=1e-12)
        # oblique, elastic, frictionless: kinetic energy kept, target leaves along the contact normal
        vo = v["oblique"]
        assert 0.5 * 0.17 * (vo**2).sum() == pytest.approx(k_oblique0, rel=1e-12)
        assert vo[1, 1] > 0 and vo[0, 1] < 0 and vo[0] @ vo[1] == pytest.approx(0.0, abs=1e-12)


def test_narrowphase_without_broadphase_is_a_scene_error(make_scene):
    with pytest.raises(SceneError) as err:
        make_scene(_scene_text().replace("[systems.broadphase]\n", ""))
    assert "systems.narrowphase" in str(err.value) and "broadphase" in str(err.value)


def test_switching_the_broadphase_off_stops_contacts(make_scene):
    scene = make_scene(_scene_text(velocity="[[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]"))
    scene.schedule.set_enabled("broadphase", False)
    scene.step(30)  # they pass through each other: no stale pairs are used
    x = scene.snapshot()["position"][:, 0]
    assert x[0] > x[1]


def test_switching_the_broadphase_off_for_a_substep_keeps_the_warm_start(make_scene):
    """A settled column of ten balls; the broadphase off for one substep (the balls above the bottom
    one fall freely for it) and on again. The contacts resume from the impulses they had, so the
    column catches itself and sags less than half of what it sags when they start cold (the
    warm start forgotten, as switching the broadphase once did: 10 mm against 2.4 mm)."""
    from tests_support import scene_toml

    systems = {"gravity": {}, "integrate": {}, "broadphase": {}, "narrowphase": {}, "terrain": {}}
    balls = [[0.0, 0.1 + 0.2 * k, 0.0] for k in range(10)]
    ground = 'name = "ground"\nterrain = { function = "flat", size = [4.0, 4.0], cell = 0.5 }'
    s = make_scene(scene_toml(systems, ground,
                              f'name = "b"\nparticles = {{ position = {balls}, radius = 0.1, restitution = 0.0, '
                              'friction = 0.5 }', dt=1.0 / 120.0), name="column.toml")
    s.step(600)
    y0 = s.snapshot()["position"][:, 1].copy()
    sags = []
    for forget in (False, True):
        if forget:  # (the same toggle with the warm start forgotten: the reference)
            s.reset()
            s.step(600)
        narrow = s.schedule.by_name["narrowphase"].system
        s.schedule.set_enabled("broadphase", False)
        s.step(1)
        s.schedule.set_enabled("broadphase", True)
        if forget:
            narrow._scratch.forget()
        else:
            assert narrow._scratch.prev_n == 10  # (the table of the last substep solved is still there)
        worst = 0.0
        for _ in range(120):
            s.step(1)
            worst = max(worst, float(np.abs(s.snapshot()["position"][:, 1] - y0).max()))
        sags.append(worst)
    assert sags[0] < 0.5 * sags[1]


def test_impact_first_seen_as_a_speculative_contact_still_bounces(make_scene):
    # the gap after the first integration is 1 mm, inside the broadphase margin (5 mm), and the
    # 3 m/s approach closes it within the substep: the e-law must hold exactly, not a dead stop
    text = _scene_text(velocity="[[1.5, 0.0, 0.0], [-1.5, 0.0, 0.0]]").replace("dt = 0.01", "dt = 0.001")
    text = text.replace("[[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]]", "[[0.0, 0.0, 0.0], [0.404, 0.0, 0.0]]")
    text = text.replace("radius = 0.2", "radius = 0.2\nrestitution = 0.7\nmass = [1.0, 2.0]")
    scene = make_scene(text)
    scene.step(1)
    assert scene.resources["pairs"].count == 1
    scene.step(40)
    v = scene.snapshot()["velocity"][:, 0]
    # exact: v1' = v1 - (1+e) m2/(m1+m2) (v1 - v2), v2' = v2 + (1+e) m1/(m1+m2) (v1 - v2)
    np.testing.assert_allclose(v, [1.5 - 1.7 * 2 / 3 * 3.0, -1.5 + 1.7 / 3 * 3.0], rtol=1e-12)


INCLINE = """
[scene]
dt = 0.005
[systems.gravity]
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
[systems.terrain]
[[entities]]
name = "plane"
[entities.terrain]
function = "incline"
angle = {angle}
size = [40.0, 10.0]
cell = 0.5
[[entities]]
name = "pair"
[entities.particles]
position = {position}
radius = 0.2
friction = 0.3
restitution = 0.0
"""


def _resting_pair_on_incline(angle_deg):
    # two touching balls side by side across the slope (along z), resting on the plane y = -tan(t) x
    t = np.radians(angle_deg)
    n = np.array([np.sin(t), np.cos(t), 0.0])
    centre = 0.2 * n
    return [(centre + np.array([0, 0, -0.2])).tolist(), (centre + np.array([0, 0, 0.2 - 1e-4])).tolist()]


@pytest.mark.parametrize("angle, slides", [(30.0, True), (10.0, False)])
def test_ground_rows_keep_the_incline_law(make_scene, angle, slides):
    # Coulomb on a plane: a = g (sin t - mu cos t) down-slope when tan t > mu, else no motion at all.
    # The pair touches, so its ground contacts are solved by the narrowphase's ground rows.
    scene = make_scene(INCLINE.format(angle=angle, position=_resting_pair_on_incline(angle)))
    x0 = scene.snapshot()["position"].copy()
    scene.step(200)  # 1 s
    assert scene.resources["pairs"].count == 1
    snap = scene.snapshot()
    t = np.radians(angle)
    if slides:
        a = 9.81 * (np.sin(t) - 0.3 * np.cos(t))
        down = np.array([np.cos(t), -np.sin(t), 0.0])
        np.testing.assert_allclose(snap["velocity"] @ down, [a * 1.0, a * 1.0], rtol=1e-9)
        np.testing.assert_allclose(np.abs(snap["velocity"] @ np.array([np.sin(t), np.cos(t), 0.0])), 0.0,
                                   atol=1e-9)
    else:
        np.testing.assert_allclose(snap["position"], x0, rtol=0, atol=1e-9)
        np.testing.assert_allclose(snap["velocity"], 0.0, atol=1e-9)


def test_collisions_between_blocks_write_back_to_both(make_scene):
    scene = make_scene("""
[scene]
dt = 0.005
gravity = [0.0, 0.0, 0.0]
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
restitution_threshold = 0.0
[[entities]]
name = "left"
[entities.particles]
position = [[0.0, 0.0, 0.0]]
velocity = [[2.0, 0.0, 0.0]]
radius = 0.1
mass = 1.0
restitution = 0.6
friction = 0.0
[[entities]]
name = "right"
[entities.particles]
position = [[1.0, 0.0, 0.0]]
radius = 0.1
mass = 3.0
restitution = 0.6
friction = 0.0
""")
    p0 = scene.momentum()
    scene.step(200)
    left, right = scene.blocks()
    assert scene.resources["collision"].copied
    np.testing.assert_allclose(scene.momentum(), p0, rtol=0, atol=1e-14)
    np.testing.assert_allclose([left.velocity[0, 0], right.velocity[0, 0]], [-0.4, 0.8], rtol=1e-12)


BOUNCE_ON_ANVIL = """
[scene]
dt = 0.008333333333333333
[systems.gravity]
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
[[entities]]
name = "anvil"
particles = {{ position = [[0.0, 0.0, 0.0]], radius = 0.5, mass = 1.0, restitution = {e}, friction = 0.0 }}
[[entities]]
name = "ball"
particles = {{ position = [[0.0, 2.0, 0.0]], radius = 0.1, mass = 1.0, restitution = {e}, friction = 0.0 }}
"""


@pytest.mark.parametrize("e", [1.0, 0.8, 0.5])
@pytest.mark.parametrize("dt", [1 / 120, 0.01, 0.002])
def test_bouncing_on_a_sphere_follows_the_restitution_law_and_never_gains_energy(make_scene, e, dt):
    """A ball dropped on an immovable sphere: the apexes above the contact follow h_n = e^(2n) h_0.

    The contact point is at y = 0.6 (anvil radius 0.5 + ball radius 0.1), the drop h_0 = 1.4 m.
    The rebound is reconstructed from the moment of touch, so ballistic flight between impacts
    follows the law to within the sampling of the apex (the highest sampled position lies at most
    g dt^2 / 8 below the true apex), never above it.
    """
    from components.particles import ParticleBlock

    s = make_scene(BOUNCE_ON_ANVIL.format(e=e).replace("dt = 0.008333333333333333", f"dt = {dt!r}"))
    anvil, ball = s.component("anvil", ParticleBlock), s.component("ball", ParticleBlock)
    anvil.inv_mass[0], anvil.mass[0] = 0.0, np.inf
    e0 = 0.5 * float(ball.velocity[0] @ ball.velocity[0]) + 9.81 * ball.position[0, 1]
    peaks, rising, e_max, last_y = [], False, e0, 0.0
    for _ in range(round(10.0 / dt)):
        s.step()
        y, vy = ball.position[0, 1], ball.velocity[0, 1]
        e_max = max(e_max, 0.5 * float(ball.velocity[0] @ ball.velocity[0]) + 9.81 * y)
        if rising and vy <= 0:
            peaks.append(max(y, last_y) - 0.6)  # the higher of the two samples around the apex
        rising, last_y = vy > 0, y
        if len(peaks) == 5:
            break
    assert e_max <= e0 * (1 + 1e-9)  # never above the energy it started with
    # the first five bounces, those of them that hit faster than the restitution threshold (0.5 m/s)
    law = [1.4 * e ** (2 * k) for k in range(1, 6) if math.sqrt(2 * 9.81 * 1.4) * e ** (k - 1) > 0.5]
    assert len(peaks) == len(law)
    for k, (got, want) in enumerate(zip(peaks, law, strict=True)):
        assert got <= want * (1 + 1e-9), (k, peaks, law)  # never higher than the law allows
        assert got == pytest.approx(want, rel=0.005, abs=9.81 * dt * dt / 8), (k, peaks, law)


def test_substep_check_covers_particles_an_emitter_releases_later(make_scene):
    from engine import SceneError

    with pytest.raises(SceneError, match=r"scene\.dt: emitter 'shot' releases particles moving 0\.3 m per substep"):
        make_scene("""
[scene]
dt = 0.01
[systems.emitter]
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
[[entities]]
name = "shot"
[entities.emitter]
count = 5
rate = 100.0
radius = 0.05
velocity = [30.0, 0.0, 0.0]
box = { min = [0.0, 0.0, 0.0], max = [1.0, 1.0, 1.0] }
""")


@pytest.mark.parametrize("speed", ["1e300", "1.7e308"])
def test_substep_check_says_an_absurd_speed_without_numpy_warnings(make_scene, speed):
    """|v| of 1e300 m/s (which would overflow v . v) is refused where it is given, with no RuntimeWarning."""
    import warnings

    from engine import SceneError

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(SceneError, match=r"entities\[0\]\.particles\.velocity\[0\]: expected a row of 3 "
                                             r"finite numbers >= -100000 and <= 100000"):
            make_scene(f"""
[scene]
dt = 0.01
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
[[entities]]
name = "p"
particles = {{ position = [[0.0, 0.0, 0.0]], velocity = [[{speed}, {speed}, 0.0]] }}
""")


def test_a_contact_that_does_not_act_passes_no_nan_on():
    # a pair a hair apart (inside the broadphase margin, but not speculative without a substep):
    # the contact row is inactive, so the NaN velocity of one must not reach the other (the guard
    # then blames the one particle that went bad, not its neighbours)
    b = _block([[0.0, 0.0, 0.0], [0.401, 0.0, 0.0]], [[np.nan, 0.0, 0.0], [0.3, -0.2, 0.1]], [1.0, 2.0], 0.2)
    cs = CollisionSet()
    cs.gather([b])
    i, j = Grid().find(cs.position, cs.radius, cs.asleep, margin=0.005)
    assert i.shape[0] == 1
    solve_contacts(cs, Pairs(i.copy(), j.copy(), margin=0.005), h=0.0)
    np.testing.assert_array_equal(b.live("velocity")[1], [0.3, -0.2, 0.1])
    np.testing.assert_array_equal(b.live("position")[1], [0.401, 0.0, 0.0])


SLOW_BOUNCE = """
[scene]
dt = 0.008333333333333333
[systems.gravity]
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
[systems.terrain]
[[entities]]
name = "ground"
[entities.terrain]
function = "flat"
size = [6.0, 6.0]
cell = 0.5
[[entities]]
name = "ball"
particles = {{ position = [[1.0, 0.21, 1.0]], radius = 0.2, restitution = 0.8, friction = 0.0 }}
{stack}
"""
STACK_ELSEWHERE = """
[[entities]]
name = "stack"
particles = { position = [[-2.0, 0.2, -2.0], [-2.0, 0.6, -2.0]], radius = 0.2 }
"""


@pytest.mark.parametrize("stack", ["", STACK_ELSEWHERE])
def test_a_slow_bounce_on_the_ground_does_not_depend_on_contacts_elsewhere(make_scene, stack):
    """A ball dropped 1 cm (0.44 m/s at touch, below the narrowphase's restitution threshold but a
    bounce for the terrain system) rebounds to e^2 h_0 whether or not a resting stack elsewhere
    gives the narrowphase contacts (and so ground rows) to solve."""
    from components.particles import ParticleBlock

    s = make_scene(SLOW_BOUNCE.format(stack=stack))
    ball = s.component("ball", ParticleBlock)
    peak, rising, last_y, bounced = None, False, 0.0, False
    for _ in range(60):
        s.step()
        y, vy = ball.position[0, 1] - 0.2, ball.velocity[0, 1]
        bounced = bounced or vy > 0
        if rising and vy <= 0:
            peak = max(y, last_y)
            break
        rising, last_y = vy > 0, y
    assert bounced and peak is not None
    dt = 1 / 120
    assert peak == pytest.approx(0.8**2 * 0.01, rel=0.005, abs=9.81 * dt * dt / 8)
    assert peak <= 0.8**2 * 0.01 * (1 + 1e-9)


def test_a_slow_arrival_ends_at_its_support_not_short_of_it(make_scene):
    """Without gravity, a ball at 0.4 m/s (below the restitution threshold: no bounce, e = 0) heads for
    an immovable sphere 1 cm away: ballistically it touches at t = 25 ms. It must end touching it,
    at rest, within a substep or two of that, its gap never growing on the way (a speculative
    contact shapes the arrival; it must not pull the ball back half a substep's travel each time)."""
    from components.particles import ParticleBlock

    s = make_scene("""
[scene]
dt = 0.01
gravity = [0.0, 0.0, 0.0]
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
[[entities]]
name = "wall"
particles = { position = [[0.0, 0.0, 0.0]], radius = 0.2 }
[[entities]]
name = "ball"
particles = { position = [[-0.41, 0.0, 0.0]], velocity = [[0.4, 0.0, 0.0]], radius = 0.2, restitution = 0.0 }
""")
    wall, ball = s.component("wall", ParticleBlock), s.component("ball", ParticleBlock)
    wall.inv_mass[0], wall.mass[0] = 0.0, np.inf
    gaps = []
    for _ in range(6):
        s.step()
        gaps.append(-ball.position[0, 0] - 0.4)
    assert all(b <= a for a, b in itertools.pairwise(gaps)), gaps
    assert abs(gaps[3]) < 1e-12 and abs(ball.velocity[0, 0]) < 1e-12, gaps  # touching, at rest, by 40 ms
    assert min(gaps) > -0.002  # never deeper than the slop


def test_a_bounce_on_a_sleeper_it_wakes_follows_the_restitution_law(make_scene):
    """A ball dropped 1.4 m onto a sleeping boulder (10^9 times heavier, resting on the ground): the hit
    wakes the boulder, which did not fall during that substep, so the rebound is reconstructed with
    gravity pulling the ball alone, and the apex is e^2 h_0, not above it."""
    from components.particles import ParticleBlock

    e, dt = 0.8, 1 / 120
    s = make_scene(f"""
[scene]
dt = {dt!r}
[systems.gravity]
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
[systems.terrain]
[[entities]]
name = "ground"
terrain = {{ function = "flat", size = [6.0, 6.0], cell = 0.5 }}
[[entities]]
name = "boulder"
particles = {{ position = [[0.0, 0.5, 0.0]], radius = 0.5, mass = 1e9, restitution = {e}, friction = 0.0 }}
[[entities]]
name = "ball"
particles = {{ position = [[0.0, 2.0, 0.0]], radius = 0.1, mass = 1.0, restitution = {e}, friction = 0.0 }}
""")
    boulder, ball = s.component("boulder", ParticleBlock), s.component("ball", ParticleBlock)
    boulder.asleep[0] = True
    peak, rising, last_y, woke = None, False, 0.0, False
    for _ in range(400):
        s.step()
        woke = woke or not boulder.asleep[0]
        y, vy = ball.position[0, 1] - 1.1, ball.velocity[0, 1]  # above the contact point (1.0 + 0.1)
        if rising and vy <= 0:
            peak = max(y, last_y)
            break
        rising, last_y = vy > 0, y
    assert woke and peak is not None
    law = 0.9 * e**2  # dropped from 0.9 m above the contact point
    assert peak <= law * (1 + 1e-6)
    assert peak == pytest.approx(law, rel=0.005, abs=9.81 * dt * dt / 8)


@pytest.mark.parametrize("pair_elsewhere", [False, True])
def test_with_the_terrain_system_off_a_ball_falls_through_the_ground_whatever_touches_elsewhere(make_scene,
                                                                                                pair_elsewhere):
    """A ball resting on flat ground, the terrain system then switched off: nothing collides with the
    terrain, so it falls freely, y(t) = y0 - g t^2 / 2 (exact integration), alone or with a touching
    pair 7 m away (which once gave the ball a ground row in the narrowphase: it stayed up with the
    pair and fell without it)."""
    from tests_support import scene_toml

    others = ", [5.0, 0.2, 5.0], [5.399, 0.2, 5.0]" if pair_elsewhere else ""
    systems = {"gravity": {}, "integrate": {}, "broadphase": {}, "narrowphase": {}, "terrain": {}}
    ground = 'name = "ground"\nterrain = { function = "flat", size = [16.0, 16.0], cell = 0.5 }'
    s = make_scene(scene_toml(systems, ground,
                              f'name = "ball"\nparticles = {{ position = [[0.0, 0.2, 0.0]{others}], radius = 0.2 }}',
                              dt=1.0 / 120.0), name=f"fall_{pair_elsewhere}.toml")
    ball = s.component("ball", ParticleBlock)
    s.step(60)
    assert abs(ball.position[0, 1] - 0.2) < 1e-3 and abs(ball.velocity[0, 1]) < 1e-6  # resting
    ball.velocity[0] = 0.0
    y0 = ball.position[0, 1]
    s.schedule.set_enabled("terrain", False)
    s.step(60)
    t = 60 * s.dt
    assert ball.position[0, 1] == pytest.approx(y0 - 9.81 * t * t / 2, rel=1e-9)


def test_most_radii_per_substep_matches_numpy_and_skips_the_immovable():
    from systems.narrowphase import most_radii_per_substep

    rng = np.random.default_rng(5)
    v = rng.normal(0.0, 3.0, (500, 3))
    r = rng.uniform(0.05, 0.5, 500)
    w = np.where(rng.random(500) < 0.2, 0.0, 1.0)
    h = 0.01
    expected = float(np.max(np.linalg.norm(v, axis=1)[w > 0] * h / r[w > 0]))
    assert most_radii_per_substep(v, r, w, h) == pytest.approx(expected, rel=1e-14)
    assert most_radii_per_substep(v, r, np.zeros(500), h) == 0.0


def test_ground_and_wake_depth_set_while_the_scene_runs_act_in_the_next_substep(make_scene):
    """``ground`` and ``keep_sleeping``/``wake_depth`` given to the running narrowphase act from its
    next substep: the ground rows stop with ground = false, and keep_sleeping = false beside an
    explicit wake_depth is refused then, as in the file (naming the key)."""
    from engine.errors import SceneError

    s = make_scene("""
[scene]
dt = 0.008333333333333333
[systems.gravity]
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
wake_depth = 2
[systems.terrain]
[[entities]]
name = "ground"
terrain = { function = "flat", size = [4.0, 4.0], cell = 0.5 }
[[entities]]
name = "balls"
particles = { position = [[0.0, 0.1, 0.0], [0.0, 0.3, 0.0]], radius = 0.1 }
""")
    nps = next(e.system for e in s.schedule.fixed if e.name == "narrowphase")
    s.step(2)
    assert len(nps.terrains) == 1
    nps.ground = False
    s.step(1)
    assert nps.terrains == []
    nps.keep_sleeping = False
    with pytest.raises(SceneError, match=r"systems\.narrowphase\.wake_depth"):
        s.step(1)


def test_gravity_that_carries_a_resting_particle_deep_into_its_support_is_warned_of():
    """|g| = 1e5 m/s^2 at dt 0.01 s: each substep's flight carries a resting ball 1/2 |g| h^2 = 5 m into
    the one under it (|g| h^2 with symplectic Euler), against balls of 0.1 m: the stack hangs where it
    started (validate said nothing, the speeds at the start being 0). Warned of past a quarter of the
    smallest radius; at 9.81 m/s^2 the same scene has no warning (0.49 mm per substep); nor has it with
    the narrowphase switched off, nor from an emitter whose particles collide with nothing."""
    from engine.scene import Scene

    text = ("[scene]\ndt = 0.01\ngravity = [0.0, {g}, 0.0]\n[systems.gravity]\n[systems.integrate]\n{scheme}"
            "[systems.broadphase]\n[systems.narrowphase]\n{off}[[entities]]\nname = 'p'\n"
            "particles = {{ position = [[0.0, 0.5, 0.0], [0.0, 0.704, 0.0]], radius = 0.1 }}\n{dust}")
    for scheme, depth in (("", "5"), ("scheme = 'symplectic-euler'\n", "10")):
        with Scene.from_toml(text.format(g=-1e5, scheme=scheme, off="", dust="")) as scene:
            (warning,) = scene.warnings
            assert warning.key == "scene.dt"
            assert warning.message.startswith(f"gravity carries a particle resting on another {depth} m into it in "
                                              "each substep of 0.01 s, more than a quarter of the smallest "
                                              "radius 0.1 m")
    # a quarter of the radius: 1/2 |g| h^2 = 0.025 m at |g| = 500 (none), 0.0255 at 510 (warned)
    with Scene.from_toml(text.format(g=-500.0, scheme="", off="", dust="")) as scene:
        assert scene.warnings == []
    with Scene.from_toml(text.format(g=-510.0, scheme="", off="", dust="")) as scene:
        assert len(scene.warnings) == 1
    dust = ("[[entities]]\nname = 'dust'\n[entities.emitter]\nbox = { min = [2.0, 1.0, 0.0], max = [3.0, 2.0, 1.0] }\n"
            "count = 5\nrate = 10.0\nradius = 0.0001\ncollide = false\n")
    for g, off, extra in ((-9.81, "", ""), (-1e5, "enabled = false\n", ""), (-9.81, "", dust)):
        with Scene.from_toml(text.format(g=g, scheme="", off=off, dust=extra).replace(
                "[systems.gravity]", "[systems.emitter]\n[systems.gravity]")) as scene:
            assert scene.warnings == [], (g, off, extra)


def _sink_scene(make_scene, tables: str, ground: bool) -> object:
    terrain = ('[[entities]]\nname = "ground"\nterrain = { function = "flat", size = [4.0, 4.0], cell = 0.5 }\n'
               if ground else "")
    return make_scene(f"""
[systems.gravity]
[systems.integrate]
[systems.broadphase]
[systems.sink]
system = "probes:SinkBetween"
at_step = 20
target = 1
[systems.narrowphase]
{"[systems.terrain]" if ground else ""}
{terrain}{tables}""")


def test_a_kill_between_the_broadphase_and_the_narrowphase_leaves_a_resting_row_in_place(make_scene):
    """A sink listed between the two kills a particle of a resting row in two blocks: the broadphase's
    pairs and copied rows are then of other rows. Solved and written back as they were, each survivor
    after it in its block took its predecessor's state (a jump of a spacing). Every survivor stays
    where it rested, with its own id."""
    rows = [[-0.8 + 0.4 * k, 0.2, 0.0] for k in range(5)]
    s = _sink_scene(make_scene, f"[[entities]]\nname = 'a'\nparticles = {{ position = {rows[:3]}, radius = 0.2 }}\n"
                                f"[[entities]]\nname = 'b'\nparticles = {{ position = {rows[3:]}, radius = 0.2 }}\n",
                    ground=True)
    names = [e.name for e in s.schedule.fixed]
    assert names.index("broadphase") < names.index("sink") < names.index("narrowphase")
    s.step(20)
    before = {int(i): p.copy() for i, p in zip(s.snapshot()["id"], s.snapshot()["position"], strict=True)}
    s.step(5)
    after = {int(i): p for i, p in zip(s.snapshot()["id"], s.snapshot()["position"], strict=True)}
    assert sorted(after) == [0, 2, 3, 4]
    for i, p in after.items():
        np.testing.assert_allclose(p, before[i], atol=1e-6, err_msg=f"particle {i}")


def test_a_kill_between_the_broadphase_and_the_narrowphase_leaves_a_falling_column_in_free_fall(make_scene):
    """One block, a column of touching balls falling together (no force between them: each falls as
    y0 - g t^2 / 2). A sink between the two kills the second ball: the pairs then joined shifted rows
    and a stale copy past the count, and the balls above it were thrown about. Every survivor stays on
    its own free-fall path."""
    rows = [[0.0, 5.0 + 0.4 * k, 0.0] for k in range(6)]
    s = _sink_scene(make_scene, f"[[entities]]\nname = 'a'\nparticles = {{ position = {rows}, radius = 0.2 }}\n",
                    ground=False)
    s.step(25)
    snap = s.snapshot()
    assert sorted(int(i) for i in snap["id"]) == [0, 2, 3, 4, 5]
    for i, p in zip(snap["id"], snap["position"], strict=True):
        want = rows[int(i)][1] - 0.5 * 9.81 * s.time**2
        assert p[1] == pytest.approx(want, abs=1e-6), int(i)
