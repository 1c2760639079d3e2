"""Terrain: the surface definition against brute force, and collision against the laws of motion.

Independent answers used here:
* the surface: barycentric interpolation on the mesh's own triangles, found by brute force;
* bounces: h_n = e^(2n) h_0 (ballistic flight between impacts, restitution e on the normal speed);
* sliding: a = g (sin t - mu cos t) along an incline, x = a t^2 / 2;
* sticking: tan t < mu means no motion at all;
* braking on flat ground: stop distance v0^2 / (2 mu g), velocity never reverses.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from components.particles import ParticleBlock
from components.terrain import Terrain
from engine import SceneError

G = 9.81
DT = 1.0 / 120.0


# -- the surface ------------------------------------------------------------------------------------
def _brute_surface(terrain: Terrain, x: float, z: float) -> tuple[float, np.ndarray]:
    """Height and normal from the mesh triangles: find the one containing (x, z) in projection."""
    v, _, tris = terrain.mesh()
    a, b, c = v[tris[:, 0]], v[tris[:, 1]], v[tris[:, 2]]
    det = (b[:, 0] - a[:, 0]) * (c[:, 2] - a[:, 2]) - (c[:, 0] - a[:, 0]) * (b[:, 2] - a[:, 2])
    l1 = ((x - a[:, 0]) * (c[:, 2] - a[:, 2]) - (c[:, 0] - a[:, 0]) * (z - a[:, 2])) / det
    l2 = ((b[:, 0] - a[:, 0]) * (z - a[:, 2]) - (x - a[:, 0]) * (b[:, 2] - a[:, 2])) / det
    l0 = 1 - l1 - l2
    hit = np.flatnonzero((l0 > 1e-9) & (l1 > 1e-9) & (l2 > 1e-9))
    assert hit.size == 1, "a point strictly inside a cell lies in exactly one triangle"
    k = hit[0]
    h = l0[k] * a[k, 1] + l1[k] * b[k, 1] + l2[k] * c[k, 1]
    n = np.cross(b[k] - a[k], c[k] - a[k])
    return h, n / np.linalg.norm(n)


def test_surface_is_the_drawn_triangles():
    rng = np.random.default_rng(4)
    t = Terrain(rng.uniform(-2, 3, (5, 7)), cell=0.7, x0=-1.0, z0=2.0)
    xs = rng.uniform(-1.0, -1.0 + 6 * 0.7, 200)
    zs = rng.uniform(2.0, 2.0 + 4 * 0.7, 200)
    h = t.height_at(xs, zs)
    n = t.normal_at(xs, zs)
    for k in range(xs.size):
        hb, nb = _brute_surface(t, xs[k], zs[k])
        assert h[k] == pytest.approx(hb, abs=1e-12)
        np.testing.assert_allclose(n[k], nb, atol=1e-12)


def test_mesh_layout_and_normals_point_up():
    t = Terrain(np.arange(12.0).reshape(3, 4) ** 1.5, cell=2.0)
    v, vn, tris = t.mesh()
    assert v.shape == (12, 3) and vn.shape == (12, 3)
    assert tris.shape == (2 * 3 * 2, 3)
    # vertex j*nx + i is node (i, j)
    np.testing.assert_allclose(v[1 * 4 + 2], [4.0, t.heights[1, 2], 2.0])
    assert (t.face_normals()[:, 1] > 0).all()
    assert (vn[:, 1] > 0).all()
    np.testing.assert_allclose(np.linalg.norm(vn, axis=1), 1.0)


def test_outside_extent_is_nan_and_edges_are_inside():
    t = Terrain(np.zeros((3, 3)), cell=1.0)
    assert np.isnan(t.height_at(-0.01, 1.0))
    assert np.isnan(t.height_at(1.0, 2.01))
    assert t.height_at(2.0, 2.0) == 0.0  # last grid line belongs to the last cell
    assert t.extent == (0.0, 2.0, 0.0, 2.0)


def test_incline_function_is_an_exact_plane(make_scene):
    s = make_scene("""
[[entities]]
name = "g"
terrain = { function = "incline", angle = 30.0, size = [10.0, 4.0], cell = 1.0, height = 1.0 }
""")
    t = s.component("g", Terrain)
    x = np.linspace(-4.9, 4.9, 37)
    z = np.linspace(-1.9, 1.9, 37)
    np.testing.assert_allclose(t.height_at(x, z), 1.0 - math.tan(math.radians(30)) * x, atol=1e-12)
    normal = [math.sin(math.radians(30)), math.cos(math.radians(30)), 0.0]
    np.testing.assert_allclose(t.normal_at(x, z), np.tile(normal, (37, 1)), atol=1e-12)


# -- collision --------------------------------------------------------------------------------------
def _scene(make_scene, terrain: str, particles: str, dt: float = DT, substeps: int = 1, terrain_system: str = ""):
    return make_scene(f"""
[scene]
dt = {dt}
substeps = {substeps}
[systems.gravity]
[systems.integrate]
[systems.terrain]
{terrain_system}
[[entities]]
name = "ground"
terrain = {{ {terrain} }}
[[entities]]
name = "p"
particles = {{ {particles} }}
""")


def _apexes(scene, block, r, n_bounces, max_steps=20000):
    """Apex height of the lowest point after each bounce: y - r + vy^2 / 2g on the first rising step."""
    apex = []
    prev = block.velocity[0, 1]
    for _ in range(max_steps):
        scene.step(1)
        vy = block.velocity[0, 1]
        if prev <= 0 < vy:
            apex.append(block.position[0, 1] - r + vy * vy / (2 * G))
            if len(apex) == n_bounces:
                break
        prev = vy
    return np.array(apex)


@pytest.mark.parametrize(("dt", "substeps", "e"), [(DT, 1, 0.8), (1 / 60, 1, 0.6), (1 / 60, 4, 0.9), (0.05, 1, 0.7),
                                              (0.05, 1, 1.0), (0.1, 1, 0.9)])
def test_bounce_heights_follow_e_squared(make_scene, dt, substeps, e):
    # (at dt = 0.05 and 0.1 the fall's chord is longer than half a cell, so the anti-tunnelling sweep
    # looks along it: it must not change an impact on the plane the particle ends in)
    s = _scene(make_scene, 'function = "flat", size = [4.0, 4.0], cell = 0.5',
               f"position = [[0.0, 3.1, 0.0]], radius = 0.1, restitution = {e}", dt, substeps)
    b = s.component("p", ParticleBlock)
    apex = _apexes(s, b, 0.1, 5)
    law = 3.0 * e ** (2 * np.arange(1, 6))
    assert apex.size == 5
    np.testing.assert_allclose(apex, law, rtol=5e-3)
    assert (apex <= law * (1 + 1e-9)).all(), "a bounce never rises higher than the law allows"


def test_terrain_restitution_multiplies(make_scene):
    s = _scene(make_scene, 'function = "flat", size = [4.0, 4.0], cell = 0.5, restitution = 0.5',
               "position = [[0.0, 2.1, 0.0]], radius = 0.1, restitution = 0.8")
    b = s.component("p", ParticleBlock)
    apex = _apexes(s, b, 0.1, 1)
    assert apex[0] == pytest.approx(2.0 * 0.4**2, rel=5e-3)


def _on_incline(make_scene, angle, mu, dt=DT, substeps=1, v0=0.0):
    t = math.radians(angle)
    n = np.array([math.sin(t), math.cos(t), 0.0])
    r = 0.1
    x0 = -20.0
    # at rest on the plane y = -tan(t) x: centre one radius along the normal
    p = [float(c) for c in np.array([x0, -math.tan(t) * x0, 0.0]) + r * n]
    down = np.array([math.cos(t), -math.sin(t), 0.0])
    vel = [float(c) for c in v0 * down]
    s = _scene(make_scene, f'function = "incline", angle = {angle}, size = [60.0, 4.0], cell = 1.0',
               f"position = [[{p[0]!r}, {p[1]!r}, 0.0]], velocity = [[{vel[0]!r}, {vel[1]!r}, 0.0]], "
               f"radius = {r}, friction = {mu}, restitution = 0.0", dt, substeps)
    return s, s.component("p", ParticleBlock), np.array(p), down


@pytest.mark.parametrize(("dt", "drag"), [(DT, "linear = 5.0"), (0.1, "linear = 5.0"), (0.1, "linear = 50.0"),
                                         (0.1, "cd = 0.47")])
def test_no_creep_with_air_drag(make_scene, dt, drag):
    """A particle resting on a slope flatter than its friction angle does not move with air drag on
    either: friction's share of the substep's motion is what the drag-damped flight moved it,
    h phi(kh) / G(kh) per unit of dv, not h / 2 (k = c/m = 1.2 and 11.9 1/s here)."""
    t = math.radians(30.0)
    n = np.array([math.sin(t), math.cos(t), 0.0])
    p = [float(c) for c in np.array([-20.0, 20.0 * math.tan(t), 0.0]) + 0.1 * n]
    s = make_scene(f"""
[scene]
dt = {dt}
[systems.gravity]
[systems.drag]
{drag}
[systems.integrate]
[systems.terrain]
[[entities]]
name = "ground"
terrain = {{ function = "incline", angle = 30.0, size = [60.0, 4.0], cell = 1.0 }}
[[entities]]
name = "p"
[entities.particles]
position = [[{p[0]!r}, {p[1]!r}, 0.0]]
radius = 0.1
friction = 0.8
restitution = 0.0
density = 1000.0
""")
    b = s.component("p", ParticleBlock)
    s.step(round(30.0 / dt))
    assert np.abs(b.position[0] - p).max() < 1e-9, "static friction holds it exactly"
    assert np.abs(b.velocity[0]).max() < 1e-9


@pytest.mark.parametrize(
    ("angle", "mu", "dt", "substeps"), [(30.0, 0.3, DT, 1), (45.0, 0.5, 1 / 30, 1), (20.0, 0.0, DT, 3)]
)
def test_sliding_block_accelerates_at_g_sin_minus_mu_cos(make_scene, angle, mu, dt, substeps):
    s, b, p0, down = _on_incline(make_scene, angle, mu, dt, substeps)
    t = math.radians(angle)
    a = G * (math.sin(t) - mu * math.cos(t))
    steps = round(2.0 / dt)
    s.step(steps)
    T = s.time
    travelled = (b.position[0] - p0) @ down
    assert travelled == pytest.approx(0.5 * a * T * T, rel=1e-9)
    np.testing.assert_allclose(b.velocity[0], a * T * down, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("drop", [0.0, 1e-3])
def test_a_fold_too_slight_to_see_slides_as_the_plane(make_scene, tmp_path, drop):
    # a 37 degree plane DEM of 2 m cells with one node lowered by a millimetre (a convex fold of 0.03
    # degrees along a cell's diagonal), a ball resting tangent to it 1.4 cm beside the diagonal: the
    # surface is within 1 mm of the plane, so it must slide as on the plane, s = a T^2 / 2 down the
    # fall line with a = g (sin t - mu cos t). Measured to its own triangle's edge alone, it sank 1.8 cm
    # into the neighbour's face, rode the diagonal 38 degrees off the fall line, at 60 % of the speed.
    from engine.dem import write_dem

    t, mu, cell, r = math.radians(37.0), 0.3, 2.0, 0.25
    heights = np.tile(20.0 - math.tan(t) * cell * np.arange(6), (6, 1))
    heights[2, 1] -= drop  # (node i = 1, j = 2: a corner of the cell (1, 1) the ball starts in)
    write_dem(tmp_path / "fold.asc", heights, cell)
    terrain = f'file = "{tmp_path / "fold.asc"}"'
    ground = _scene(make_scene, terrain, "position = [[0.0, 100.0, 0.0]]", terrain_system='outside = "ignore"')
    T = ground.component("ground", Terrain)
    x, z = float(T.x0 + 1.50 * cell), float(T.z0 + 1.49 * cell)
    y = float(T.height_at(x, z) + r / T.normal_at(x, z)[1])
    s = _scene(make_scene, terrain, f"position = [[{x!r}, {y!r}, {z!r}]], radius = {r}, friction = {mu}")
    b = s.component("p", ParticleBlock)
    p0 = b.position[0].copy()
    s.step(60)
    down = np.array([math.cos(t), -math.sin(t), 0.0])  # (heights fall towards +x)
    moved = b.position[0] - p0
    a = G * (math.sin(t) - mu * math.cos(t))
    assert moved @ down == pytest.approx(0.5 * a * s.time**2, abs=2e-3)
    assert abs(moved[2]) < 2e-3, "down the fall line"


@pytest.mark.parametrize(
    ("angle", "mu", "dt"), [(30.0, 0.6, DT), (20.0, 0.5, 1 / 60), (10.0, 0.2, 0.02), (30.0, 0.8, DT), (30.0, 0.8, 0.5)]
)
def test_no_creep_when_flatter_than_friction_angle(make_scene, angle, mu, dt):
    # (at dt = 0.5 a substep's gravity, g h^2 / 2 = 1.2 m, takes the centre far below the plane before
    # the contact: the sweep must leave a resting contact on its own plane alone)
    assert math.tan(math.radians(angle)) < mu
    s, b, p0, _ = _on_incline(make_scene, angle, mu, dt)
    s.step(round(10.0 / dt))
    assert s.time == pytest.approx(10.0)
    assert np.abs(b.position[0] - p0).max() < 1e-9, "static friction holds it exactly"
    assert np.abs(b.velocity[0]).max() < 1e-9


def test_friction_stops_but_never_reverses(make_scene):
    mu, v0 = 0.5, 2.0
    s = _scene(make_scene, 'function = "flat", size = [20.0, 4.0], cell = 1.0',
               f"position = [[0.0, 0.1, 0.0]], velocity = [[{v0}, 0.0, 0.0]], radius = 0.1, friction = {mu}")
    b = s.component("p", ParticleBlock)
    vx = []
    for _ in range(120):
        s.step(1)
        vx.append(b.velocity[0, 0])
    vx = np.array(vx)
    assert (vx >= 0).all() and (np.diff(vx) <= 0).all()
    assert vx[-1] == 0.0
    # v decreases by mu g per second until it stops: stop distance v0^2 / (2 mu g), and the substep it
    # stops in moves it u h / 2 for the speed u < mu g h it has left, where u^2 / (2 mu g) would do:
    # between 0 and mu g h^2 / 8 more
    over = b.position[0, 0] - v0**2 / (2 * mu * G)
    assert -1e-12 <= over <= mu * G * DT**2 / 8 + 1e-12
    assert vx[10] == pytest.approx(v0 - mu * G * 11 * DT, rel=1e-9)


def _at_time(scene, block, t_end):
    """Position and velocity of the block's particle 0 at time ``t_end`` (s), after its last bounce:
    stepped to the last step before, then flown on ballistically under g."""
    scene.step(int(t_end / scene.dt))
    x = block.position[0].copy()
    v = block.velocity[0].copy()
    left = t_end - scene.time
    return x + v * left + 0.5 * np.array([0.0, -G, 0.0]) * left**2, v + np.array([0.0, -G, 0.0]) * left


@pytest.mark.parametrize("dt", [1 / 480, DT, 1 / 30, 0.05, 0.1])
@pytest.mark.parametrize(("e", "mu"), [(0.5, 0.3), (0.8, 0.1)])
def test_a_bounce_with_friction_flies_on_from_the_touch_with_the_slowed_speed(make_scene, dt, e, mu):
    """A ball thrown sideways onto flat ground: Coulomb friction at the impact takes mu (1 + e) v_c off
    its sideways speed, and from the point of touch it flies on with what is left. Closed form of its
    place at the top of the second flight, at any dt (the touch falls between steps): the position as
    well as the velocity (the impact is reconstructed from the moment of touch, friction too)."""
    h0, r, vx0, x0 = 2.0, 0.1, 6.0, -30.0
    s = _scene(make_scene, 'function = "flat", size = [80.0, 4.0], cell = 1.0',
               f"position = [[{x0}, {h0 + r}, 0.0]], velocity = [[{vx0}, 0.0, 0.0]], radius = {r}, "
               f"friction = {mu}, restitution = {e}", dt)
    b = s.component("p", ParticleBlock)
    t_touch = math.sqrt(2 * h0 / G)
    vc = G * t_touch  # normal speed at the touch
    vx1 = vx0 - mu * (1 + e) * vc  # sliding throughout the impact (still > 0 here)
    t_top = t_touch + e * vc / G
    x, v = _at_time(s, b, t_top)
    want_x = x0 + vx0 * t_touch + vx1 * (t_top - t_touch)
    assert x[0] == pytest.approx(want_x, abs=1e-9)
    assert x[1] == pytest.approx(r + (e * vc) ** 2 / (2 * G), abs=1e-9)
    assert v[0] == pytest.approx(vx1, abs=1e-9)


@pytest.mark.parametrize("dt", [DT, 1 / 30, 0.1])
def test_an_impact_that_friction_sticks_on_an_incline_rebounds_along_the_normal(make_scene, dt):
    """A ball dropped onto a 20 degree incline with friction enough to stop its tangential velocity at
    the touch (tan 20 < mu (1 + e)): it leaves the point of touch at e v_c along the normal and has only
    gravity's pull since, wherever the touch fell between steps (friction acts on the velocity it had
    at the touch, not on the one it has a fraction of a step later)."""
    angle, e, mu, r, drop = 20.0, 0.5, 0.5, 0.1, 1.5
    t = math.radians(angle)
    n = np.array([math.sin(t), math.cos(t), 0.0])
    x0 = -5.0
    touch = np.array([x0, -math.tan(t) * x0 + r / math.cos(t), 0.0])  # centre at the touch: r from the plane
    s = _scene(make_scene, f'function = "incline", angle = {angle}, size = [40.0, 4.0], cell = 1.0',
               f"position = [[{x0}, {float(touch[1] + drop)!r}, 0.0]], radius = {r}, friction = {mu}, "
               f"restitution = {e}", dt)
    b = s.component("p", ParticleBlock)
    t_touch = math.sqrt(2 * drop / G)
    vc_n = G * t_touch * math.cos(t)  # normal speed at the touch; the tangential one, G t_touch sin t, stops
    after = 0.6 * 2 * e * vc_n / (G * math.cos(t))  # before the second touch
    x, v = _at_time(s, b, t_touch + after)
    g = np.array([0.0, -G, 0.0])
    np.testing.assert_allclose(x, touch + e * vc_n * n * after + 0.5 * g * after**2, rtol=0, atol=1e-9)
    np.testing.assert_allclose(v, e * vc_n * n + g * after, rtol=0, atol=1e-9)


@pytest.mark.parametrize("direction", [(0.0, -1.0, 0.0), (0.6, -0.8, 0.0), (-0.8, -0.6, 0.0)])
def test_no_tunnelling_at_100_m_s(make_scene, direction):
    vel = 100.0 * np.array(direction)
    s = _scene(make_scene, 'function = "incline", angle = 20.0, size = [40.0, 10.0], cell = 1.0',
               f"position = [[0.0, 3.0, 0.0]], velocity = [[{vel[0]}, {vel[1]}, 0.0]], radius = 0.1, "
               "restitution = 0.5, friction = 0.2", dt=1 / 60, terrain_system='outside = "ignore"')
    b = s.component("p", ParticleBlock)
    t = s.component("ground", Terrain)
    for _ in range(30):
        s.step(1)
        x = b.position[0]
        if t.inside(x[0], x[2]):
            gap = (x[1] - t.height_at(x[0], x[2])) * t.normal_at(x[0], x[2])[1] - 0.1
            assert gap > -1e-9, "never below the surface at the end of a step"
        assert np.isfinite(x).all()


@pytest.mark.parametrize("start", [-3.0, -2.9, -2.75, -2.6, -2.45])
def test_no_tunnelling_through_a_thin_ridge(make_scene, tmp_path, start):
    # a ridge 5 m high and one cell (0.5 m) either side of its crest, hit sideways at 100 m/s;
    # a step of 0.83 m is longer than the ridge is wide at the particle's height
    heights = np.zeros((5, 21))
    heights[:, 10] = 5.0
    from engine.dem import write_dem

    write_dem(tmp_path / "ridge.asc", heights, 0.5)
    s = _scene(make_scene, f'file = "{tmp_path / "ridge.asc"}"',
               f"position = [[{start}, 1.0, 0.0]], velocity = [[100.0, 0.0, 0.0]], radius = 0.05, restitution = 0.0",
               terrain_system='outside = "ignore"')
    b = s.component("p", ParticleBlock)
    crest = s.component("ground", Terrain).x0 + 10 * 0.5
    for _ in range(20):
        s.step(1)
        assert b.position[0, 0] < crest, "stopped on the near side of the ridge"


def test_no_tunnelling_through_a_thin_ridge_from_any_start_phase():
    # the same ridge, 2000 particles starting at every phase of a substep's travel (100 m/s, dt
    # 1/120): some end a substep a hair off the ridge's face, still driving into it at 100 m/s (not
    # resting on it: that dip is swept as going in); none may come out past the crest
    from systems.terrain import collide_terrain

    heights = np.zeros((5, 21))
    heights[:, 10] = 5.0
    terrain = Terrain(heights, 0.5, -5.0, -1.0)  # crest at x = 0
    g = np.array([0.0, -9.81, 0.0])
    h, r, n = 1.0 / 120.0, 0.05, 2000
    x = np.column_stack([-3.0 - np.linspace(0.0, 100.0 * h, n, endpoint=False), np.ones(n), np.zeros(n)])
    v = np.tile([100.0, 0.0, 0.0], (n, 1))
    crossed = np.zeros(n, bool)
    for _ in range(30):
        x += v * h + 0.5 * g * h * h  # free flight, exactly
        v += g * h
        collide_terrain(x, v, np.full(n, r), np.zeros(n), np.full(n, 0.3), np.zeros(n, bool), terrain.heights,
                        terrain.clearance(), terrain.x0, terrain.z0, terrain.cell, 1.0, 1.0, *g, h, 0.01, False)
        crossed |= x[:, 0] > 0.0
    assert not crossed.any(), f"{crossed.sum()} of {n} start phases came out past the crest"
    assert (x[:, 0] > -1.0).all()  # every one reached the ridge's foot (its face spans x in [-0.5, 0])


def _flat_list(rows) -> str:
    return "[" + ", ".join("[" + ", ".join(repr(float(c)) for c in row) + "]" for row in rows) + "]"


def _drag_scene(make_scene, terrain: str, position, velocity, dt: float, drag: str, particles: str):
    return make_scene(f"""
[scene]
dt = {dt}
[systems.gravity]
{"[systems.drag]" if drag else ""}
{drag}
[systems.integrate]
[systems.terrain]
outside = "ignore"
[[entities]]
name = "ground"
terrain = {{ {terrain} }}
[[entities]]
name = "p"
particles = {{ position = {_flat_list(position)}, velocity = {_flat_list(velocity)}, {particles} }}
""")


@pytest.mark.parametrize("drag", ["linear = 10.0", "linear = 30.0", "quadratic = 0.5", "quadratic = 2.0"])
def test_no_tunnelling_through_a_thin_ridge_with_drag_from_any_start_phase(make_scene, tmp_path, drag):
    """With air drag the substep's path is no parabola of g: the sweep rebuilds it from the flight
    integration recorded (flight_accel, flight_rate). 40 start phases over a substep's travel at
    100 m/s, dt 1/60, into the 5 m ridge: none comes out past its crest."""
    from engine.dem import write_dem

    heights = np.zeros((5, 21))
    heights[:, 10] = 5.0
    write_dem(tmp_path / "ridge.asc", heights, 0.5)
    dt, n = 1.0 / 60.0, 40
    x = np.column_stack([-0.6 - np.linspace(0.0, 100.0 * dt, n, endpoint=False), np.ones(n), np.zeros(n)])
    s = _drag_scene(make_scene, f'file = "{tmp_path / "ridge.asc"}"', x, np.tile([100.0, 0.0, 0.0], (n, 1)), dt,
                    drag, "radius = 0.05, restitution = 0.0, density = 1000.0")
    b = s.component("p", ParticleBlock)
    crest = s.component("ground", Terrain).x0 + 10 * 0.5
    for _ in range(3):
        s.step(1)
        crossed = b.position[:n, 0] >= crest
        assert not crossed.any(), f"{crossed.sum()} of {n} start phases came out past the crest"


@pytest.mark.parametrize("drag", ["", "linear = 10.0", "quadratic = 0.2"])
def test_a_plateau_side_met_with_drag_is_a_wall(make_scene, drag):
    """Balls flying at 50 m/s, 1 m above the ground, into the side of a plateau 2 m high, at every
    start phase of a substep's travel: the side is a wall (none is lifted onto the top), with drag
    as without."""
    dt, n = 1.0 / 60.0, 30
    x = np.column_stack([-0.05 - np.linspace(0.0, 50.0 * dt, n, endpoint=False), np.ones(n), np.zeros(n)])
    s = _drag_scene(make_scene, 'function = "flat", size = [20.0, 4.0], cell = 0.5, height = 2.0, '
                    'offset = [10.0, 0.0, 0.0]', x, np.tile([50.0, 0.0, 0.0], (n, 1)), dt, drag,
                    "radius = 0.05, restitution = 0.5, friction = 0.0, density = 1000.0")
    b = s.component("p", ParticleBlock)
    s.step(1)
    onto = b.position[:n, 1] > 1.5
    assert not onto.any(), f"{onto.sum()} of {n} lifted onto the plateau"


@pytest.mark.parametrize("dam_first", [False, True])
def test_no_tunnelling_through_the_ridge_of_an_overlapping_terrain_in_either_order(make_scene, tmp_path, dam_first):
    # a flat valley and a DEM laid over it, flush, with a 3 m ridge one node wide at x = 0; balls slide
    # along the valley at 100 m/s (six start phases of a substep's travel). Touching the valley every
    # substep, they were not swept against the dam when the valley came first, and went through it
    from engine.dem import write_dem

    heights = np.zeros((41, 81))
    heights[:, 40] = 3.0
    write_dem(tmp_path / "dam.asc", heights, 0.5)  # 40 m x 20 m, centred: the ridge at x = 0
    valley = '[[entities]]\nname = "valley"\nterrain = { function = "flat", size = [100.0, 20.0], cell = 0.5 }\n'
    dam = f'[[entities]]\nname = "dam"\nterrain = {{ file = "{tmp_path / "dam.asc"}" }}\n'
    starts = [[float(-30.0 - f), 0.2, float(z)] for f, z in zip(np.linspace(0.0, 100.0 * DT, 6, endpoint=False),
                                                                 np.linspace(-7.5, 7.5, 6))]
    s = make_scene(f"""
[scene]
dt = {DT}
[systems.gravity]
[systems.integrate]
[systems.terrain]
outside = "ignore"
{dam + valley if dam_first else valley + dam}
[[entities]]
name = "p"
[entities.particles]
position = {starts}
velocity = [[100.0, 0.0, 0.0]]
radius = 0.2
density = 500.0
restitution = 0.2
friction = 0.0
""")
    b = s.component("p", ParticleBlock)
    for _ in range(180):  # 1.5 s
        s.step(1)
        through = (b.live("position")[:, 0] > 0.75) & (b.live("position")[:, 1] < 3.0)
        assert not through.any(), f"{through.sum()} of 6 went through the ridge"


def test_an_immovable_particle_half_in_the_ground_stays_where_it_is(make_scene):
    # a fixed obstacle (inv_mass 0) may stand in the ground, as the start check allows; the terrain
    # threw it up onto the surface in the first substep
    s = _scene(make_scene, 'function = "flat", size = [8.0, 8.0], cell = 0.5',
               "position = [[0.0, 0.1, 0.0], [2.0, 0.5, 0.0], [3.0, 0.5, 0.0]], radius = 0.5")
    b = s.component("p", ParticleBlock)
    b.mass[:3], b.inv_mass[:3] = np.inf, 0.0  # boulders (a plugin's, or the API's: a scene makes no such thing)
    b.position[2, 0] = 9.0  # and one off the terrain's extent (outside = "kill")
    start = b.live("position").copy()
    s.step(5)
    assert b.count == 3  # the one off the terrain's extent is no particle to kill either
    np.testing.assert_array_equal(b.live("position"), start)
    np.testing.assert_array_equal(b.live("velocity"), 0.0)


@pytest.mark.parametrize("plateau_first", [True, False])
def test_a_side_wall_an_earlier_terrain_met_stands_for_the_terrains_after_it(make_scene, tmp_path, plateau_first):
    # a plateau (top at y = 8) over ground that kinks up under it; a ball flies into the plateau's side
    # low down. Listed first, the plateau's wall turned it back, and the ground, sweeping integration's
    # path on past the wall, resolved the ball beyond it, inside the plateau, which then lifted it onto
    # its top (energy from nowhere). The wall is final whatever the order.
    from engine.dem import write_dem

    xs = -10.0 + 0.5 * np.arange(61)
    write_dem(tmp_path / "b.asc", np.tile(np.where(xs < 1.0, 0.0, 0.5 * (xs - 1.0)), (21, 1)), 0.5, -10.25, -5.25)
    ground = f'[[entities]]\nname = "ground"\nterrain = {{ file = "{tmp_path / "b.asc"}", anchor = "file" }}\n'
    plateau = ('[[entities]]\nname = "plateau"\nterrain = { function = "flat", size = [10.0, 10.0], cell = 0.5, '
               'offset = [5.0, 8.0, 0.0] }\n')
    s = make_scene(f"""
[scene]
dt = {1 / 30}
[systems.gravity]
[systems.integrate]
[systems.terrain]
outside = "ignore"
{plateau + ground if plateau_first else ground + plateau}
[[entities]]
name = "p"
particles = {{ position = [[-0.5, 0.5, 0.3]], velocity = [[60.0, -30.0, 0.0]], radius = 0.1, restitution = 0.5 }}
""")
    b = s.component("p", ParticleBlock)
    energy = sum(s.energy())
    s.step(1)
    assert b.position[0, 0] < 0.0 and b.velocity[0, 0] < 0.0  # turned back at the wall (x = 0)
    for _ in range(5):
        s.step(1)
        assert b.position[0, 1] < 1.0  # never lifted onto the plateau
        assert sum(s.energy()) <= energy + 1e-9


@pytest.mark.parametrize("scheme", ["exact", "symplectic-euler", "euler"])
def test_two_overlapping_terrains_leave_no_centre_under_either_surface_in_either_order(scheme):
    # two bumpy terrains overlapping (one with a ridge), and a coarse flat one over a fine one; random
    # particles of every speed and direction after a free-flight substep: whichever order the terrains
    # are resolved in, no centre ends under a surface (a later terrain's contact replaced an earlier one
    # that happened first on the path, or one the coarse terrain resolved at its end point only)
    from systems.terrain import collide_terrains, edge_walls

    c = 0.5
    xs = np.arange(41) * c
    a = Terrain(0.4 * np.sin(xs[None, :] * 0.9) * np.cos(xs[:, None] * 0.7) - 0.1 * xs[None, :], cell=c)
    xb = np.arange(21) * c
    hb = 0.3 * np.cos(xb[None, :] * 1.3) * np.sin(xb[:, None] * 0.8) - 0.1 * (xb[None, :] + 5.0) + 0.2
    hb[:, 10] += 1.5  # a ridge
    b = Terrain(hb, cell=c, x0=5.0, z0=5.0)
    coarse = Terrain(np.zeros((6, 6)), cell=2.0, x0=5.0, z0=5.0)  # flat at y = 0, cell 2 m
    xf = np.arange(41) * 0.25
    fine = Terrain(-0.05 - 0.05 * np.abs(np.sin(3.0 * xf[None, :] + xf[:, None])), cell=0.25, x0=5.0, z0=5.0)
    g = np.array([0.0, -9.81, 0.0])
    for seed in range(4):
        rng = np.random.default_rng(seed)
        for pair, speed_scale in (((a, b), 1.0), ((coarse, fine), 2.5)):
            walls = {id(t): edge_walls(t, [o for o in pair if o is not t]) for t in pair}
            for h, speed in ((1 / 120, 40.0), (1 / 30, 20.0)):
                n = 2000
                r = rng.uniform(0.05, 0.2, n)
                x = np.column_stack([rng.uniform(5.5, 14.5, n), np.zeros(n), rng.uniform(5.5, 14.5, n)])
                top = np.fmax(*(t.height_at(x[:, 0], x[:, 2]) for t in pair))
                x[:, 1] = top + r + rng.uniform(0, 0.4, n)
                v = rng.normal(0.0, speed * speed_scale, (n, 3))
                e, mu = rng.uniform(0, 1, n), rng.uniform(0, 1, n)
                if scheme == "exact":  # free flight as each scheme integrates it
                    x, v = x + v * h + 0.5 * g * h * h, v + g * h
                elif scheme == "symplectic-euler":
                    v = v + g * h
                    x = x + v * h
                else:
                    x, v = x + v * h, v + g * h
                for order in (pair, pair[::-1]):
                    xo, vo = x.copy(), v.copy()
                    collide_terrains(xo, vo, r, e, mu, np.zeros(n, bool), order, [walls[id(t)] for t in order], g,
                                     h, 0.01, scheme == "exact", scheme == "euler")
                    for t in pair:
                        s = t.height_at(xo[:, 0], xo[:, 2])
                        under = np.isfinite(s) & (xo[:, 1] < s)
                        assert not under.any(), (seed, h, under.sum())


def test_fast_balls_hitting_a_ground_meet_what_lies_on_it_or_under_it_in_either_order():
    # a flat ground with a 2 m cell (a substep's chord under a metre is not swept: its contact is the end
    # point's) over a fine sawtooth DEM lying wholly under it, and the same ground with a 2 m ridge DEM
    # laid on it; fast balls graze or hit the ground. In either order of the two terrains, no centre
    # ends under the ground (the sawtooth's entry, later than the ground's impact, replaced it) and none
    # gets through the ridge (an impact timed by its sphere's touch blocked the ridge's entry)
    from systems.terrain import collide_terrains, edge_walls

    ground = Terrain(np.zeros((11, 11)), cell=2.0)
    saw = Terrain(np.tile(np.where(np.arange(41) % 2 == 0, -0.6, -0.05), (41, 1)), cell=0.25, x0=5.0, z0=5.0)
    hr = np.zeros((41, 41))
    hr[:, 20] = 2.0  # the crest at x = 10
    ridge = Terrain(hr, cell=0.25, x0=5.0, z0=5.0)
    g = np.array([0.0, -9.81, 0.0])
    h = 1.0 / 120.0
    rng = np.random.default_rng(1)
    for other in (saw, ridge):
        n = 3000
        speed = rng.uniform(40.0, 110.0, n)
        down = rng.uniform(0.5, 8.0, n)
        x = np.column_stack([rng.uniform(8.0, 9.6, n), 0.1 + down * h * rng.uniform(0.2, 1.0, n),
                             rng.uniform(6.0, 14.0, n)])
        v = np.column_stack([speed, -down, np.zeros(n)])
        x, v = x + v * h + 0.5 * g * h * h, v + g * h
        for order in ((ground, other), (other, ground)):
            walls = [edge_walls(t, [o for o in order if o is not t]) for t in order]
            results = []
            for parallel in (False, True):
                xo, vo = x.copy(), v.copy()
                collide_terrains(xo, vo, np.full(n, 0.1), np.full(n, 0.3), np.full(n, 0.3), np.zeros(n, bool),
                                 order, walls, g, h, 0.01, parallel=parallel)
                results.append(np.hstack([xo, vo]))
            np.testing.assert_array_equal(results[0], results[1])  # threads change no bit
            assert (xo[:, 1] >= 0.0).all(), int((xo[:, 1] < 0.0).sum())
            if other is ridge:
                through = xo[:, 0] > 10.0
                assert not through.any(), f"{through.sum()} of {n} went through the ridge"


def test_the_first_side_wall_on_the_path_stops_a_ball_in_any_order_of_the_terrains():
    # terraces: a valley floor (y = -2) under everything, a terrace (y = 0, x from 0) on it, and a plateau
    # (y = 1) whose side lies 0.25 m inside the terrace's; fast low balls cross the terrace's side and,
    # in the same substep, the plateau's. The terrace's wall, met first, turns them back (e = 1: no
    # energy gained) whatever the order: a wall listed first used to be final even when a later
    # terrain's wall came first on the path, and a later wall was applied after the first had
    # turned the ball (it was put back inside the terrace, and lifted onto it)
    from systems.terrain import collide_terrains, edge_walls

    floor = Terrain(np.full((41, 41), -2.0), cell=1.0, x0=-10.0, z0=-10.0)
    terrace = Terrain(np.zeros((41, 41)), cell=0.5)
    plateau = Terrain(np.full((33, 33), 1.0), cell=0.25, x0=0.25, z0=6.0)
    g = np.array([0.0, -9.81, 0.0])
    h = 1.0 / 120.0
    rng = np.random.default_rng(0)
    n = 200
    x = np.column_stack([rng.uniform(-0.2, -0.1, n), rng.uniform(-0.6, -0.2, n), rng.uniform(7, 13, n)])
    v = np.column_stack([rng.uniform(50, 80, n), rng.uniform(-2, 2, n), np.zeros(n)])
    x, v = x + v * h + 0.5 * g * h * h, v + g * h
    crossing = x[:, 0] > 0.30  # paths through both sides

    def energy(p, u):
        return 0.5 * (u**2).sum(1) - g[1] * p[:, 1]

    for order in ((plateau, terrace, floor), (terrace, plateau, floor), (floor, plateau, terrace)):
        walls = [15] * 3  # every edge a wall
        xo, vo = x.copy(), v.copy()
        collide_terrains(xo, vo, np.full(n, 0.05), np.ones(n), np.zeros(n), np.zeros(n, bool), order, walls, g, h,
                         0.01)
        assert crossing.sum() > 100
        assert (xo[crossing, 0] < 0.0).all() and (vo[crossing, 0] < 0.0).all()
        assert (energy(xo, vo) - energy(x, v) < 1e-9).all()
    assert edge_walls(terrace, [floor, plateau]) != 0  # (the terrace's low-x side is a wall anyway)


@pytest.mark.parametrize(("h", "fastest"), [(1.0 / 60.0, -30.0), (1.0 / 30.0, -80.0)])
def test_a_bounce_on_the_floor_then_a_terrace_side_in_one_substep_meets_the_side(h, fastest):
    # a floor and a terrace (2 m higher) laid on it; fast falling balls go into the floor and, later on
    # the same path, cross the terrace's side below its top. The floor's bounce is placed at the path's
    # end (its end-point contact stands for the first): it counted as happening at the floor entry,
    # earlier than the wall, so the wall was dropped and the balls were lifted 2 m onto the terrace
    from systems.terrain import collide_terrains, edge_walls

    floor = Terrain(np.zeros((41, 41)), cell=1.0, x0=-10.0, z0=-10.0)
    terrace = Terrain(np.full((21, 21), 2.0), cell=0.5, x0=10.0, z0=0.0)
    g = np.array([0.0, -9.81, 0.0])
    rng = np.random.default_rng(1)
    n = 400
    vx0, vy0 = rng.uniform(20, 60, n), rng.uniform(fastest, -5, n)
    tf = rng.uniform(0.1, 0.5, n) * h  # when the centre reaches y = 0
    x0 = np.column_stack([10 - vx0 * rng.uniform(0.6, 0.95, n) * h, -(vy0 * tf - 0.5 * 9.81 * tf**2),
                          rng.uniform(2, 8, n)])
    v0 = np.column_stack([vx0, vy0, np.zeros(n)])
    x, v = x0 + v0 * h + 0.5 * g * h * h, v0 + g * h

    def energy(p, u):
        return 0.5 * (u**2).sum(1) - g[1] * p[:, 1]

    # and with a third terrain under the floor (a DEM's base at y = -1): the wall, crossed after the
    # floor's bounce, acts on the bounced ball, not on the state before the bounce
    base = Terrain(np.full((41, 41), -1.0), cell=0.25, x0=5.0, z0=0.0)
    for order in ((floor, terrace), (terrace, floor), (floor, terrace, base), (floor, base, terrace),
                  (terrace, floor, base)):
        walls = [edge_walls(t, [o for o in order if o is not t]) for t in order]
        xo, vo = x.copy(), v.copy()
        collide_terrains(xo, vo, np.full(n, 0.1), np.ones(n), np.zeros(n), np.zeros(n, bool), order, walls, g, h,
                         0.01)
        assert (xo[:, 0] <= 10.0).all() and (vo[:, 0] < 0.0).all()  # turned back at the side, not on top
        assert (energy(xo, vo) - energy(x0, v0) < 1e-6).all()  # e = 1: nothing gained


def test_a_ridge_met_after_a_bounce_on_the_floor_it_rises_through_turns_the_ball_back():
    # a floor (cell 1 m: its bounce is the end point's contact standing for the first entry, so the ball
    # is placed at the path's end) and a DEM lying 1 m under it whose 2 m ridge crest at x = 22 rises
    # through it; fast balls fall onto the floor just before the ridge and their path, bounced or not,
    # crosses the crest low. The floor's bounce happened first, but it placed the ball past the ridge:
    # the ridge's entry, later on the path, must still be resolved (it was dropped, and the balls went
    # through)
    from systems.terrain import collide_terrains, edge_walls

    floor = Terrain(np.zeros((41, 41)), cell=1.0, x0=-10.0, z0=-10.0)
    hr = np.full((41, 41), -1.0)
    hr[:, 8] = 1.0  # the crest at x = 22
    ridge = Terrain(hr, cell=0.25, x0=20.0, z0=0.0)
    g = np.array([0.0, -9.81, 0.0])
    h = 1.0 / 30.0
    rng = np.random.default_rng(4)
    n = 2000
    vx0, vy0 = rng.uniform(30.0, 80.0, n), rng.uniform(-60.0, -10.0, n)
    x0 = np.column_stack([22.0 - vx0 * rng.uniform(0.5, 0.9, n) * h, rng.uniform(0.15, 0.6, n),
                          rng.uniform(2.0, 8.0, n)])
    v0 = np.column_stack([vx0, vy0, np.zeros(n)])
    x, v = x0 + v0 * h + 0.5 * g * h * h, v0 + g * h
    low = x[:, 0] > 22.3  # paths that end past the crest
    for order in ((floor, ridge), (ridge, floor)):
        walls = [edge_walls(t, [o for o in order if o is not t]) for t in order]
        xo, vo = x.copy(), v.copy()
        collide_terrains(xo, vo, np.full(n, 0.1), np.full(n, 0.5), np.zeros(n), np.zeros(n, bool), order, walls, g,
                         h, 0.01)
        through = low & (xo[:, 0] > 22.0) & (xo[:, 1] < 0.8)
        assert low.sum() > 300 and through.sum() <= 0.02 * low.sum(), (through.sum(), low.sum())


def test_a_ball_a_wall_sends_back_over_a_terrain_is_settled_out_of_it():
    # a 45 degree slope and a plateau whose low-x side is a wall where the slope meets it: balls sliding
    # down into the cliff are put back at x = 9.9 at the height they had, under the slope; with the
    # slope listed first, the settling pass left them there (over one extent now, two at the end)
    from systems.terrain import collide_terrains

    xs = np.arange(121) * 0.25
    slope = Terrain(np.tile(10.0 - xs, (81, 1)), cell=0.25, x0=0.0, z0=0.0)  # y = 10 - x
    plateau = Terrain(np.full((21, 21), 2.0), cell=0.25, x0=10.0, z0=7.5)
    g = np.array([0.0, -9.81, 0.0])
    h = 1.0 / 120.0
    rng = np.random.default_rng(2)
    n = 400
    speed = rng.uniform(10.0, 30.0, n)
    x0 = rng.uniform(9.0, 9.95, n)
    x = np.column_stack([x0, 10.0 - x0 + 0.1 * math.sqrt(2.0), rng.uniform(8.0, 12.0, n)])
    v = np.column_stack([speed / math.sqrt(2.0), -speed / math.sqrt(2.0), np.zeros(n)])
    x, v = x + v * h + 0.5 * g * h * h, v + g * h
    for order in ((slope, plateau), (plateau, slope)):
        xo, vo = x.copy(), v.copy()
        collide_terrains(xo, vo, np.full(n, 0.1), np.full(n, 0.5), np.full(n, 0.2), np.zeros(n, bool), order,
                         [15, 15], g, h, 0.01)
        for t in order:
            s = t.height_at(xo[:, 0], xo[:, 2])
            under = np.isfinite(s) & (xo[:, 1] < s)
            assert not under.any(), int(under.sum())


def test_particles_leaving_the_extent_are_killed_and_counted(make_scene):
    s = _scene(make_scene, 'function = "incline", angle = 40.0, size = [4.0, 4.0], cell = 0.5',
               "position = [[0.0, 0.2, 0.0], [-1.0, 1.0, 0.0], [0.0, 5.0, 1.95]], "
               "velocity = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 10.0]], radius = 0.1, friction = 0.1")
    b = s.component("p", ParticleBlock)
    s.step(1)
    assert b.count == 2 and b.killed == {"left terrain": 1}  # the one that flew over the edge
    s.step(240)
    assert b.count == 0 and b.killed["left terrain"] == 3
    assert s.particle_count == 0


@pytest.mark.parametrize(("particles", "outside", "said"), [
    ("position = [[0.0, -0.5, 0.0]]", "kill", "1 particles start with their centre below the surface of terrain"),
    ("position = [[9.0, 1.0, 0.0], [0.0, 1.0, 0.0]]", "kill", "1 particles start outside every terrain's extent"),
])
def test_particles_starting_in_the_ground_or_off_every_terrain_are_refused(make_scene, particles, outside, said):
    """Buried, the contact would throw a particle up onto the surface (energy from nowhere); off every
    terrain with outside = "kill", it would vanish in the first substep, unseen: both are scene errors."""
    with pytest.raises(SceneError, match=rf"entities\[1\]\.particles\.position: {said}"):
        _scene(make_scene, 'function = "flat", size = [4.0, 4.0], cell = 0.5', particles + ", radius = 0.1",
               terrain_system=f'outside = "{outside}"')


def test_an_emitter_listed_before_the_terrain_is_checked_for_buried_particles_too(make_scene):
    with pytest.raises(SceneError, match=r"entities\[0\]\.emitter: 10 particles start with their centre below"):
        make_scene("""
[systems.gravity]
[systems.integrate]
[systems.terrain]
[[entities]]
name = "e"
emitter = { count = 10, box = { min = [-1.0, -2.0, -1.0], max = [1.0, -1.0, 1.0] } }
[[entities]]
name = "g"
terrain = { function = "flat", size = [4.0, 4.0], cell = 0.5 }
""")


def test_particles_off_every_terrain_are_fine_with_outside_ignore(make_scene):
    s = _scene(make_scene, 'function = "flat", size = [4.0, 4.0], cell = 0.5',
               "position = [[9.0, 1.0, 0.0], [0.0, 1.0, 0.0]], radius = 0.1", terrain_system='outside = "ignore"')
    assert s.component("p", ParticleBlock).count == 2


def test_outside_ignore_keeps_particles_finite(make_scene):
    s = _scene(make_scene, 'function = "flat", size = [2.0, 2.0], cell = 0.5',
               "position = [[0.0, 0.1, 0.0]], velocity = [[3.0, 0.0, 0.0]], radius = 0.1, friction = 0.0",
               terrain_system='outside = "ignore"')
    b = s.component("p", ParticleBlock)
    s.step(120)
    assert b.count == 1 and b.killed == {}
    assert np.isfinite(b.position[:1]).all()
    # over the edge after 1/3 s, then in free fall
    assert b.position[0, 0] == pytest.approx(3.0 * s.time, rel=1e-9)
    assert b.position[0, 1] < -1.0


def test_radius_larger_than_cell_is_an_error_at_the_radius_key(make_scene):
    # (it was said at systems.terrain, which has no radius to fix)
    with pytest.raises(SceneError, match=r"entities\[1\]\.particles\.radius: radius 0\.8 m is larger than the "
                                         r"terrain cell 0\.5 m"):
        _scene(make_scene, 'function = "flat", size = [4.0, 4.0], cell = 0.5',
               "position = [[0.0, 2.0, 0.0]], radius = 0.8")
    # an emitter's largest radius counts before it releases anything
    with pytest.raises(SceneError, match=r"entities\[1\]\.emitter\.radius: radius 0\.7 m is larger"):
        make_scene("[systems.emitter]\n[systems.terrain]\n[[entities]]\nname = 'ground'\n"
                   "terrain = { function = 'flat', size = [4.0, 4.0], cell = 0.5 }\n[[entities]]\nname = 'snow'\n"
                   "[entities.emitter]\nbox = { min = [-1.0, 2.0, -1.0], max = [1.0, 3.0, 1.0] }\ncount = 3\n"
                   "rate = 10.0\nradius = 0.7\n")


def test_terrain_system_without_terrain_is_an_error(make_scene):
    with pytest.raises(SceneError, match=r"systems\.terrain: the scene has no terrain entity"):
        make_scene("[systems.terrain]\n[[entities]]\nname='p'\nparticles = { position = [[0.0, 1.0, 0.0]] }\n")


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ('function = "flat", restitution = 1.5', r"terrain.restitution: expected a number >= 0 and <= 1"),
        ('function = "flat", friction = -0.1', r"terrain.friction: expected a number >= 0"),
        ('function = "flat", file = "x.asc"', r"give exactly one of file and function"),
        ('angle = 10.0', r"give exactly one of file and function"),
        ('function = "flat", size = [1.0, 1.0], cell = 2.0', r"terrain.cell: cell 2 m is larger than the size"),
        ('function = "bowl"', r"terrain.function: expected one of 'flat', 'incline', 'slope'"),
        # a tiny cell: the node count is said in a few digits, not as a long integer
        ('function = "flat", size = [200.0, 20.0], cell = 1e-6',
         r"terrain.cell: cell 1e-06 m over the size \[200.0, 20.0\] m makes 2e\+08 x 2e\+07 nodes, more than"),
        ('function = "flat", size = [200.0, 20.0], cell = 1e-300', r"terrain.cell: expected a number >= 1e-06"),
        # heights beyond the bound a DEM's and an OBJ's have (1e9 m), from a function or an offset
        ('function = "incline", height = 1e9, angle = 45.0, size = [1e6, 1e5], cell = 1e4',
         r"terrain: the terrain's heights reach 1\.0005e\+09 m, beyond 1e\+09 m: not a terrain"),
        ('function = "flat", height = 9e8, offset = [0.0, 9e8, 0.0]',
         r"terrain.offset: the terrain's heights reach 1\.8e\+09 m"),
        # (past the bound without the offset: said at the terrain, not at a harmless offset)
        ('function = "incline", height = 1e9, angle = 45.0, size = [1e6, 1e5], cell = 1e4, offset = [0.0, 1.0, 0.0]',
         r"\.terrain: the terrain's heights reach 1\.0005e\+09 m"),
    ],
)
def test_bad_terrain_tables(make_scene, table, message):
    with pytest.raises(SceneError, match=message):
        make_scene(f"[[entities]]\nname = 'g'\nterrain = {{ {table} }}\n")


def test_a_broken_terrain_is_reported_once_not_again_by_the_emitters_on_it(make_scene):
    """An emitter on a terrain whose table failed says nothing more: the terrain's problem is the cause."""
    with pytest.raises(SceneError) as err:
        make_scene("[[entities]]\nname = 'g'\nterrain = { function = 'flat', file = 'x.asc' }\n"
                   "[[entities]]\nname = 'e'\nemitter = { count = 5, on_terrain = true, "
                   "box = { min = [0.0, 0.0, 0.0], max = [1.0, 1.0, 1.0] } }\n")
    assert len(err.value.problems) == 1
    assert "give exactly one of file and function" in str(err.value)


def test_bad_particle_coefficients(make_scene):
    with pytest.raises(SceneError) as err:
        make_scene("[[entities]]\nname = 'p'\n"
                   "particles = { position = [[0.0, 1.0, 0.0]], restitution = 1.2, friction = -1.0 }\n")
    text = str(err.value)
    assert "particles.restitution" in text and "particles.friction" in text


def test_slope_function_bumps_are_bounded_and_seeded(make_scene):
    s = make_scene("""
[[entities]]
name = "a"
terrain = { function = "slope", angle = 25.0, bumpiness = 0.4, wavelength = 6.0, seed = 3, size = [30.0, 30.0] }
[[entities]]
name = "b"
terrain = { function = "slope", angle = 25.0, bumpiness = 0.4, wavelength = 6.0, seed = 3, size = [30.0, 30.0] }
[[entities]]
name = "c"
terrain = { function = "slope", angle = 25.0, bumpiness = 0.4, wavelength = 6.0, seed = 4, size = [30.0, 30.0] }
""")
    a, b, c = (s.component(n, Terrain) for n in "abc")
    xs = a.x0 + a.cell * np.arange(a.nx)
    plane = -math.tan(math.radians(25.0)) * xs[None, :]
    bumps = a.heights - plane
    assert np.abs(bumps).max() <= 0.4 + 1e-12 and np.abs(bumps).max() > 0.1
    np.testing.assert_array_equal(a.heights, b.heights)
    assert not np.array_equal(a.heights, c.heights)


def _distance_to_triangle_under(t, p, at=None):
    """Distance from point p to the terrain triangle under it (two per cell, the diagonal from corner
    00 to 11), or under the point ``at`` (x, z), by minimising exactly on each edge and over the
    interior: brute force, no closest-point formula."""
    ax, az = (p[0], p[2]) if at is None else at
    i = min(int((ax - t.x0) / t.cell), t.nx - 2)
    j = min(int((az - t.z0) / t.cell), t.nz - 2)
    fu, fw = (ax - t.x0) / t.cell - i, (az - t.z0) / t.cell - j
    corner = {(a, b): np.array([t.x0 + (i + a) * t.cell, t.heights[j + b, i + a], t.z0 + (j + b) * t.cell])
              for a in (0, 1) for b in (0, 1)}
    a, b, c = (corner[0, 0], corner[0, 1], corner[1, 1]) if fw >= fu else (corner[0, 0], corner[1, 1], corner[1, 0])
    best = np.inf
    for q, r_ in ((a, b), (b, c), (c, a)):  # the edges: the nearest point of a segment, exactly
        d = r_ - q
        s_ = np.clip(np.dot(p - q, d) / np.dot(d, d), 0.0, 1.0)
        best = min(best, float(np.linalg.norm(p - (q + s_ * d))))
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n)
    foot = p - np.dot(p - a, n) * n  # inside the triangle: the plane distance
    m = np.array([b - a, c - a]).T
    uv = np.linalg.lstsq(m, foot - a, rcond=None)[0]
    if uv.min() >= 0.0 and uv.sum() <= 1.0:
        best = min(best, abs(float(np.dot(p - a, n))))
    return best


def test_a_sphere_rolling_over_a_convex_edge_is_not_lifted():
    """A frictionless, inelastic ball of r = 0.5 m sliding at 3 m/s along flat ground that falls away
    at 60 degrees: its energy must not rise (measured to the falling face's plane, the ball just past
    the edge read as 0.25 m inside it and was pushed up and forward, keeping 0.125 m of height, at
    any dt; a review). It leaves the edge and lands on the slope."""
    from systems.terrain import collide_terrain

    cell = 0.5
    xs = np.arange(81) * cell
    heights = np.tile(np.where(xs <= 10.0, 0.0, -(xs - 10.0) * math.tan(math.radians(60.0))), (9, 1))
    t = Terrain(heights, cell=cell)
    h, g = 1 / 120, -9.81
    x = np.array([[7.0, 0.5, 2.0]])
    v = np.array([[3.0, 0.0, 0.0]])
    energy0 = 0.5 * (v**2).sum() - g * x[0, 1]
    top = -np.inf
    for _ in range(240):
        v[0, 1] += g * h  # (exact free flight over the substep)
        x[0] += v[0] * h - np.array([0.0, 0.5 * g * h * h, 0.0])
        collide_terrain(x, v, np.array([0.5]), np.zeros(1), np.zeros(1), np.zeros(1, bool), t.heights, t.clearance(),
                        t.x0, t.z0, t.cell, 1.0, 1.0, 0.0, g, 0.0, h, 0.01, True)
        top = max(top, 0.5 * (v**2).sum() - g * x[0, 1] - energy0)
    assert top < 1e-9
    assert x[0, 0] > 12.0 and x[0, 1] < -1.0  # (over the edge and down the slope)


def test_the_support_plane_past_a_convex_edge_measures_the_distance_to_the_triangle():
    """support_at against brute force on random spheres over a bumpy heightfield: where it keeps the
    plane of the triangle under the centre, the gap is that plane's; where it does not (past a
    convex edge), the gap is the distance to the nearer of that triangle and the one under the foot
    (the centre moved onto the plane along its normal; brute force) minus r, but never deeper than
    the plane it replaced."""
    from components.terrain import support_at, surface_at

    rng = np.random.default_rng(8)
    xs = np.arange(21) * 0.5
    heights = 0.6 * np.sin(xs[None, :] * 1.7) * np.cos(xs[:, None] * 1.3)
    t = Terrain(heights, cell=0.5)
    replaced = 0
    for _ in range(4000):
        x, z, r = rng.uniform(0.3, 9.7), rng.uniform(0.3, 9.7), rng.uniform(0.05, 0.5)
        _, s, _, ny, _ = surface_at(t.heights, t.x0, t.z0, t.cell, x, z)
        y = s + rng.uniform(-0.5, 0.6)
        _, s2, nx2, ny2, nz2 = support_at(t.heights, t.x0, t.z0, t.cell, x, y, z, r)
        plane_gap, gap = (y - s) * ny - r, (y - s2) * ny2 - r
        if (s2, ny2) == (s, ny):
            continue
        replaced += 1
        assert plane_gap < 0.0 and gap >= plane_gap - 1e-12
        n = t.normal_at(x, z)
        foot = np.array([x, y, z]) - (y - s) * n[1] * n  # (the plane's distance is (y - s) n_y)
        own = _distance_to_triangle_under(t, np.array([x, y, z]))
        beyond = _distance_to_triangle_under(t, np.array([x, y, z]), (foot[0], foot[2]))
        assert gap == pytest.approx(own - r if own <= beyond else max(beyond - r, plane_gap), abs=1e-9)
        assert abs(nx2 * nx2 + ny2 * ny2 + nz2 * nz2 - 1.0) < 1e-12
    assert replaced > 100


def test_kernel_on_random_particles_over_bumpy_terrain():
    """Many random particles at once, checked against brute-force contact detection from Terrain.sample."""
    from systems.terrain import collide_terrain, collide_terrain_parallel

    rng = np.random.default_rng(11)
    xs = np.arange(41) * 0.5
    heights = 0.4 * np.sin(xs[None, :] * 0.9) * np.cos(xs[:, None] * 0.7) - 0.3 * xs[None, :]
    t = Terrain(heights, cell=0.5)
    n = 3000
    r = rng.uniform(0.05, 0.2, n)
    x = np.column_stack([rng.uniform(0.5, 19.5, n), np.zeros(n), rng.uniform(0.5, 19.5, n)])
    s0, n0 = t.sample(x[:, 0], x[:, 2])
    x[:, 1] = s0 + (r + rng.uniform(-0.15, 0.15, n)) / n0[:, 1]
    v = rng.normal(0.0, 3.0, (n, 3))
    before_x, before_v = x.copy(), v.copy()
    gap0 = (x[:, 1] - s0) * n0[:, 1] - r
    touching = gap0 < 0  # brute force: which spheres cut the triangle plane under them
    e = rng.uniform(0, 1, n)
    mu = rng.uniform(0, 1, n)
    args = (r, e, mu, np.zeros(n, bool), t.heights, t.clearance(), t.x0, t.z0, t.cell, 1.0, 1.0, 0.0, -9.81, 0.0,
            1 / 120, 0.01, True)
    xp, vp = x.copy(), v.copy()
    out = collide_terrain(x, v, *args)
    assert not out.any()
    collide_terrain_parallel(xp, vp, *args)
    np.testing.assert_array_equal(xp, x)  # the threaded kernel is bit-identical
    np.testing.assert_array_equal(vp, v)
    # untouched particles are bit-for-bit unchanged
    np.testing.assert_array_equal(x[~touching], before_x[~touching])
    np.testing.assert_array_equal(v[~touching], before_v[~touching])
    # every touched particle ends out of the triangle now under it: its centre at least r from the
    # triangle's nearest point (brute force over the triangle's corners; at a convex edge that is the
    # edge, not the triangle's plane, which stands above the ground past it)
    dist = np.array([_distance_to_triangle_under(t, p) for p in x])
    assert (dist - r)[touching].min() > -1e-9
    assert (x[:, 1] > t.sample(x[:, 0], x[:, 2])[0])[touching].all()  # (and above it: the distance is unsigned)
    # contacts never add kinetic energy (restitution <= 1, friction only removes speed)
    assert ((v**2).sum(axis=1) <= (before_v**2).sum(axis=1) * (1 + 1e-12) + 1e-12)[touching].all()


def test_two_terrains_side_by_side(make_scene):
    s = make_scene("""
[scene]
dt = 0.008333333333333333
[systems.gravity]
[systems.integrate]
[systems.terrain]
[[entities]]
name = "low"
terrain = { function = "flat", size = [4.0, 4.0], cell = 0.5 }
[[entities]]
name = "high"
terrain = { function = "flat", size = [4.0, 4.0], cell = 0.5, height = 1.0, offset = [10.0, 0.0, 0.0] }
[[entities]]
name = "p"
[entities.particles]
# the third flies off the low terrain into the gap between the two
position = [[0.0, 2.0, 0.0], [10.0, 2.0, 0.0], [1.9, 2.0, 0.0]]
velocity = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [5.0, 0.0, 0.0]]
radius = 0.1
restitution = 0.0
""")
    b = s.component("p", ParticleBlock)
    s.step(240)
    assert b.count == 2 and b.killed == {"left terrain": 1}
    np.testing.assert_allclose(b.position[:2, 1], [0.1, 1.1], atol=1e-9)


def _terrains_scene(make_scene, terrains, particle, dt=DT, scheme="exact", outside="ignore"):
    """Terrains (name, inline table), in that order, and one particle block "p" (an inline table's body)."""
    entities = "".join(f'[[entities]]\nname = "{n}"\nterrain = {{ {t} }}\n' for n, t in terrains)
    return make_scene(f"""
[scene]
dt = {dt!r}
[systems.gravity]
[systems.integrate]
scheme = "{scheme}"
[systems.terrain]
outside = "{outside}"
{entities}
[[entities]]
name = "p"
particles = {{ {particle} }}
""")


def _two_terrains(make_scene, low, high, particle, dt=DT, scheme="exact", outside="ignore"):
    """Terrains "low" and "high" (inline tables) and one particle block "p"."""
    return _terrains_scene(make_scene, [("low", low), ("high", high)], particle, dt, scheme, outside)


@pytest.mark.parametrize("outside", ["kill", "ignore"])
def test_a_terrain_entered_from_the_side_below_its_surface_is_a_wall(make_scene, outside):
    """A ball sliding on a low terrain towards a plateau 3 m higher (its extent starting where the
    low one ends) meets the plateau's side, a vertical wall: it comes back at e times its speed and
    never climbs onto the plateau (which would gain m g 3 m of energy)."""
    e, v0 = 0.5, 2.0
    s = _two_terrains(make_scene, 'function = "flat", size = [20.0, 4.0], cell = 0.5',
                      'function = "flat", size = [20.0, 4.0], cell = 0.5, offset = [20.0, 3.0, 0.0]',
                      f"position = [[8.0, 0.1, 0.0]], velocity = [[{v0}, 0.0, 0.0]], radius = 0.1, "
                      f"restitution = {e}, friction = 0.0", outside=outside)
    b = s.component("p", ParticleBlock)
    k0, u0 = s.energy()
    ys = []
    for _ in range(240):
        s.step(1)
        ys.append(b.position[0, 1])
    assert b.count == 1 and max(ys) == pytest.approx(0.1, abs=1e-9), "it stays on the low terrain"
    assert b.velocity[0, 0] == pytest.approx(-e * v0, rel=1e-12)
    assert b.position[0, 0] < 10.0 - 0.1 + 1e-9
    k, u = s.energy()
    assert (k + u) == pytest.approx(e * e * k0 + u0, rel=1e-9)  # the wall's restitution, nothing gained


@pytest.mark.parametrize("mu", [0.02, 1.0])
def test_a_side_wall_has_the_terrains_coulomb_friction(make_scene, mu):
    """A ball flying obliquely into a plateau's side: the wall's normal impulse per unit mass is
    (1 + e) v_n, and Coulomb friction takes mu times that off the speed along the wall, in its own
    direction, clamped at zero (mu = 1: it stops sliding along the wall, never turns back)."""
    e, vx0, vz0 = 0.5, 10.0, 1.0
    g = 9.81
    s = _two_terrains(make_scene, 'function = "flat", size = [20.0, 4.0], cell = 0.5',
                      'function = "flat", size = [20.0, 4.0], cell = 0.5, offset = [20.0, 3.0, 0.0]',
                      f"position = [[9.0, 1.5, 0.0]], velocity = [[{vx0}, 0.0, {vz0}]], radius = 0.1, "
                      f"restitution = {e}, friction = {mu}")
    b = s.component("p", ParticleBlock)
    steps = 0
    while b.velocity[0, 0] > 0.0 and steps < 60:
        s.step(1)
        steps += 1
    # free flight up to the end of the substep that met the wall: vy = -g t (exact integration)
    vy = -g * steps * DT
    jn = (1.0 + e) * vx0
    keep = max(0.0, 1.0 - mu * jn / math.hypot(vy, vz0))
    assert b.velocity[0, 0] == pytest.approx(-e * vx0, rel=1e-12)
    assert b.velocity[0, 1] == pytest.approx(keep * vy, rel=1e-9, abs=1e-12)
    assert b.velocity[0, 2] == pytest.approx(keep * vz0, rel=1e-9, abs=1e-12)
    assert b.velocity[0, 2] >= 0.0, "friction never reverses the sliding"


def _plateau_step(make_scene, step, x, v0, r=0.2, e=0.0, mu=0.0, vz=0.0):
    """Flat ground 20 m long, and a flat plateau ``step`` m higher from x = 10 m on (cell 0.5 m), with a
    ball of radius r at (x, r) sliding towards it at v0 (and vz along the edge)."""
    return _two_terrains(make_scene, 'function = "flat", size = [20.0, 4.0], cell = 0.5',
                         f'function = "flat", size = [4.0, 4.0], cell = 0.5, height = {step}, '
                         "offset = [12.0, 0.0, 0.0]",
                         f"position = [[{x}, {r}, 0.0]], velocity = [[{v0}, 0.0, {vz}]], radius = {r}, "
                         f"restitution = {e}, friction = {mu}")


@pytest.mark.parametrize(("step", "v0"), [(0.05, 2.0), (0.1, 4.0), (0.15, 8.0)])
def test_a_step_lower_than_the_centre_is_a_corner_the_ball_climbs_paying_for_it(make_scene, step, v0):
    """A ball (r = 0.2 m, e = 0, mu = 0) sliding at v0 into a plateau whose top is lower than its centre
    touches the edge's corner at angle phi above its equator, sin phi = (r - step) / r: the impact (e = 0)
    takes all of the velocity along the normal from the corner, leaving v0 sin phi along the tangent
    (sin phi, cos phi); getting over the corner, its centre rises r (1 - sin phi) more, so it goes on along
    the tangent at u = sqrt(v0^2 sin^2 phi - 2 g r (1 - sin phi)) and, landing on the top (e = 0), slides
    on at u sin phi (mu = 0). It used to be lifted onto the top at its full speed, gaining m g step."""
    r, g = 0.2, 9.81
    s = _plateau_step(make_scene, step, 8.0, v0, r)
    b = s.component("p", ParticleBlock)
    e0 = sum(s.energy())
    for _ in range(120):
        s.step(1)
        assert sum(s.energy()) <= e0 * (1 + 1e-12), "no energy is gained at the step"
    sin_phi = (r - step) / r
    assert b.position[0, 0] > 10.0 and b.position[0, 1] == pytest.approx(step + r, abs=1e-9), "it is on the top"
    # it leaves along the corner's tangent, (sin phi, cos phi), and lands on the top (e = 0, mu = 0)
    u = math.sqrt((v0 * sin_phi) ** 2 - 2 * g * r * (1 - sin_phi))
    assert b.velocity[0, 0] == pytest.approx(u * sin_phi, rel=1e-9)


@pytest.mark.parametrize(("step", "e", "mu"), [(0.05, 0.0, 0.0), (0.1, 0.5, 0.3), (0.2, 0.0, 0.0), (0.3, 0.5, 0.0),
                                             (0.39, 0.0, 0.3)])
def test_a_step_up_to_a_plateau_never_gains_energy(make_scene, step, e, mu):
    """Any step height from a quarter of the radius to nearly the diameter (the ball used to be lifted onto
    any step lower than 2 r at its full speed): total energy never rises, whatever e and mu."""
    r = 0.2
    for v0 in (0.5, 2.0, 6.0):
        s = _plateau_step(make_scene, step, 9.0, v0, r, e, mu, vz=0.3)
        e0 = sum(s.energy())
        for _ in range(180):
            s.step(1)
            assert sum(s.energy()) <= e0 + 1e-12 * abs(e0), (v0, s.time)


@pytest.mark.parametrize(("step", "v0"), [(0.1, 0.5), (0.1, 2.0), (0.15, 3.0)])
def test_a_ball_too_slow_to_climb_a_low_step_is_stopped_by_its_side(make_scene, step, v0):
    """After the corner's impact (e = 0) the ball keeps v0 sin phi (sin phi = (r - step) / r), and climbing
    over the corner asks for 2 g r (1 - sin phi) of its squared speed: here more than it has (step 0.1:
    v0^2 / 4 against 1.96 m^2/s^2; step 0.15: 9/16 against 2.94). It never gets onto the top, and comes
    to rest on the low ground at the edge (where its centre last crossed it: the corner is met as the
    centre crosses the edge's line, not where the sphere first touches it, documented)."""
    r, g = 0.2, 9.81
    sin_phi = (r - step) / r
    assert (v0 * sin_phi) ** 2 < 2 * g * r * (1 - sin_phi)
    s = _plateau_step(make_scene, step, 9.5, v0, r)
    b = s.component("p", ParticleBlock)
    e0 = sum(s.energy())
    for _ in range(480):
        s.step(1)
        assert b.position[0, 0] < 10.0 and sum(s.energy()) <= e0 * (1 + 1e-12)
    assert 10.0 - r < b.position[0, 0] < 10.0
    assert b.position[0, 1] == pytest.approx(r, abs=1e-6) and np.abs(b.velocity[0]).max() < 1e-6


@pytest.mark.parametrize(("step", "mu"), [(0.15, 0.0), (0.15, 0.1), (0.2, 0.1)])
def test_a_ball_resting_against_a_corner_on_a_slope_stays_there(make_scene, step, mu):
    """A ball released at rest on a 10 degree slope tile above a seam where the next (downhill) tile is
    lifted by a step it cannot climb rolls into the corner and rests there: no creep past it, no jumps
    back, no energy gained (each substep the low tile's resting contact pushed it a hair across the
    edge's line along the slope's normal, and the plateau then lifted it onto its top for nothing)."""
    r, angle = 0.2, 10.0
    tilt, c = math.tan(math.radians(angle)), math.cos(math.radians(angle))
    tiles = [("low", f'function = "slope", size = [20.0, 4.0], cell = 0.5, angle = {angle}, '
                     "offset = [-10.0, 0.0, 0.0]"),
             ("high", f'function = "slope", size = [20.0, 4.0], cell = 0.5, angle = {angle}, '
                      f"offset = [10.0, {step + tilt * -20.0!r}, 0.0]")]
    x = -0.5
    s = _terrains_scene(make_scene, tiles, f"position = [[{x}, {-tilt * (x + 10.0) + r / c!r}, 0.0]], "
                        f"velocity = [[0.0, 0.0, 0.0]], radius = {r}, restitution = 0.0, friction = {mu}")
    b = s.component("p", ParticleBlock)
    last = sum(s.energy())
    xs = []
    for _ in range(1200):  # 10 s
        s.step(1)
        now = sum(s.energy())
        assert now <= last + 1e-9 * abs(last), s.time
        last = now
        xs.append(b.position[0, 0])
    xs = np.array(xs)
    assert xs.max() < 0.0 and np.abs(np.diff(xs)).max() < 0.05, "never onto the top, no jumps"
    assert np.ptp(xs[600:]) < 1e-3 and np.abs(b.velocity[0]).max() < 0.01, "at rest against the corner"


@pytest.mark.parametrize(("angle", "step"), [(30.0, 0.02), (30.0, 0.05), (45.0, 0.02), (45.0, 0.05)])
@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_a_low_step_between_two_slope_tiles_gives_no_energy(make_scene, angle, step, direction):
    """Two tiles of one slope, the second lifted by a step smaller than r (1/cos t - 1): a ball sliding
    up or down the slope over the seam centres r / cos t over the lower tile, more than a radius over
    the edge's top, yet meets its corner (its path passes within r of it). It used to be lifted onto the
    higher tile for nothing, gaining up to m g step."""
    r = 0.2
    tilt = math.tan(math.radians(angle))
    # tile centres (each tile's height function is centred on it: y = y0 - tan t (x - centre)); the ball
    # starts on the lower tile, moving down the slope (+x) or up it (-x) towards the other
    low_x, high_x = (-10.0, 10.0) if direction > 0 else (10.0, -10.0)
    high_y = step + tilt * (low_x - high_x)  # (one slope, the high tile lifted by the step)
    tiles = [("low", f'function = "slope", size = [20.0, 4.0], cell = 0.5, angle = {angle}, '
                     f"offset = [{low_x}, 0.0, 0.0]"),
             ("high", f'function = "slope", size = [20.0, 4.0], cell = 0.5, angle = {angle}, '
                      f"offset = [{high_x}, {high_y!r}, 0.0]")]
    x = -3.0 if direction > 0 else 3.0
    y = -tilt * (x - low_x) + r / math.cos(math.radians(angle))
    speed = 6.0
    vx, vy = direction * speed * math.cos(math.radians(angle)), -direction * speed * math.sin(math.radians(angle))
    s = _terrains_scene(make_scene, tiles, f"position = [[{x}, {y}, 0.0]], velocity = [[{vx}, {vy}, 0.0]], "
                        f"radius = {r}, restitution = 0.0, friction = 0.0", DT, "exact", "ignore")
    e0 = sum(s.energy())
    for _ in range(120):
        s.step(1)
        assert sum(s.energy()) <= e0 + 1e-9 * abs(e0), s.time


def test_a_wall_at_the_edge_of_the_extent_stops_a_fast_particle_leaving_through_it(make_scene, tmp_path):
    """The last column of the DEM is a wall 5 m high; a ball at 100 m/s whose substep would end past
    the edge must meet the wall (the part of its path inside the extent is swept), not fly through."""
    from engine.dem import write_dem

    heights = np.zeros((5, 11))
    heights[:, 10] = 5.0
    write_dem(tmp_path / "wall.asc", heights, 1.0)
    s = _scene(make_scene, f'file = "{tmp_path / "wall.asc"}"',
               "position = [[3.8, 1.0, 0.0]], velocity = [[100.0, 0.0, 0.0]], radius = 0.1, restitution = 0.5",
               dt=1 / 60, terrain_system='outside = "ignore"')
    b = s.component("p", ParticleBlock)
    edge = s.component("ground", Terrain).x0 + 10 * 1.0
    assert 3.8 + 100.0 / 60 > edge  # the substep's end lies past the edge
    s.step(1)
    assert b.position[0, 0] < edge and b.velocity[0, 0] < 0.0, "it came back off the wall"


def test_a_plateau_flown_through_in_one_substep_is_a_wall_too(make_scene):
    # 160 m/s at dt = 0.05: the substep's path crosses the 2 m plateau from one side to the other;
    # its side is a wall (it used to be lifted onto the top, gaining m g 3 m, or to pass through)
    s = _two_terrains(make_scene, 'function = "flat", size = [60.0, 4.0], cell = 0.5',
                      'function = "flat", size = [2.0, 4.0], cell = 0.5, offset = [11.0, 3.0, 0.0]',
                      "position = [[5.0, 0.1, 0.0]], velocity = [[160.0, 0.0, 0.0]], radius = 0.1, "
                      "restitution = 0.5, friction = 0.0", dt=0.05)
    b = s.component("p", ParticleBlock)
    s.step(1)
    assert b.position[0, 0] <= 10.0 - 0.1 + 1e-9 and b.velocity[0, 0] == pytest.approx(-80.0, rel=1e-12)
    assert b.position[0, 1] < 1.0


@pytest.mark.parametrize(("dt", "r"), [(0.1, 0.02), (1 / 60, 0.001), (0.05, 0.01)])
def test_a_flush_seam_between_two_terrains_is_no_wall(make_scene, dt, r):
    # two flat terrains at the same height side by side; the path of a ball sliding across the seam
    # dips g h^2 / 2 (more than r) under it within a substep, yet it came over the top: it slides on
    v0 = 2.0
    for x0 in (float(x) for x in np.linspace(9.0, 9.0 + v0 * dt, 6)[:-1]):
        s = _two_terrains(make_scene, 'function = "flat", size = [20.0, 4.0], cell = 0.5',
                          'function = "flat", size = [20.0, 4.0], cell = 0.5, offset = [20.0, 0.0, 0.0]',
                          f"position = [[{x0!r}, {r!r}, 0.0]], velocity = [[{v0}, 0.0, 0.0]], radius = {r!r}, "
                          "restitution = 0.0, friction = 0.0", dt=dt)
        b = s.component("p", ParticleBlock)
        steps = round(1.0 / dt)
        s.step(steps)
        assert b.velocity[0, 0] == pytest.approx(v0, rel=1e-9)
        assert b.position[0, 0] == pytest.approx(x0 + v0 * steps * dt, rel=1e-9)


def test_no_tunnelling_through_a_ridge_between_two_flat_stretches(make_scene, tmp_path):
    # the path goes under the flat at x ~ 20 and would end under the flat again at x = 30, past a 3 m
    # ridge at x = 25: the first flat's contact is the one it met (the end point's plane is the same
    # plane, but the ridge rises above it in between)
    from engine.dem import write_dem

    heights = np.zeros((5, 41))
    heights[:, 25] = 3.0
    write_dem(tmp_path / "ridge.asc", heights, 1.0)
    s = _scene(make_scene, f'file = "{tmp_path / "ridge.asc"}", anchor = "file"',
               "position = [[10.0, 1.0, -2.0]], velocity = [[200.0, -19.51, 0.0]], radius = 0.1, restitution = 0.5",
               dt=0.1, terrain_system='outside = "ignore"')
    b = s.component("p", ParticleBlock)
    s.step(1)
    assert b.position[0, 0] < 24.5  # stopped on the near side of the ridge


@pytest.mark.parametrize("speed", [30.0, 100.0, 200.0])
def test_a_wall_at_the_edge_of_the_extent_stops_a_fast_particle_coming_in(make_scene, tmp_path, speed):
    # the west column of the DEM is a 5 m wall; a ball at y = 1 comes in from outside: whether its
    # substep would end at the wall, past it or across the low interior, it comes back off the wall
    from engine.dem import write_dem

    heights = np.zeros((5, 11))
    heights[:, 0] = 5.0
    write_dem(tmp_path / "wall.asc", heights, 1.0)
    s = _scene(make_scene, f'file = "{tmp_path / "wall.asc"}", anchor = "file"',
               f"position = [[-1.0, 1.0, -2.5]], velocity = [[{speed}, 0.0, 0.0]], radius = 0.1, "
               "restitution = 0.5", dt=1 / 60, terrain_system='outside = "ignore"')
    b = s.component("p", ParticleBlock)
    s.step(4)
    assert b.velocity[0, 0] < 0.0 and b.position[0, 0] <= 0.5


@pytest.mark.parametrize("decimals", [3, 12])
def test_a_planar_dem_at_a_long_substep_slides_as_the_closed_form(make_scene, tmp_path, decimals):
    # a 30 degree incline read from a DEM (its rounded heights tilt each triangle a little); a small
    # frictionless ball at dt = 0.1, whose path dips g h^2 / 2 = 0.05 m (> r) under the surface each
    # substep: it slides s = g sin(t) t^2 / 2 (the end point's contact stands for the one on the way)
    from engine.dem import write_dem

    angle, c = math.radians(30.0), 0.5
    x = np.arange(161) * c
    write_dem(tmp_path / "incline.asc", np.tile(-math.tan(angle) * x, (21, 1)), c, decimals=decimals)
    s = make_scene(f"""
[scene]
dt = 0.1
[systems.emitter]
[systems.gravity]
[systems.integrate]
[systems.terrain]
[[entities]]
name = "ground"
terrain = {{ file = "{tmp_path / "incline.asc"}", anchor = "file" }}
[[entities]]
name = "p"
[entities.emitter]
count = 1
on_terrain = true
box = {{ min = [10.0, 0.0, -5.0], max = [10.0, 0.0, -5.0] }}
radius = 0.02
restitution = 0.0
friction = 0.0
""")
    b = s.component("p", ParticleBlock)
    s.step(1)  # (resting on the surface, it starts to slide)
    x0, v0 = b.position[0].copy(), float(np.linalg.norm(b.velocity[0]))
    s.step(30)
    a = G * math.sin(angle)
    travelled = float(np.linalg.norm(b.position[0] - x0))
    assert travelled == pytest.approx(v0 * 3.0 + 0.5 * a * 3.0**2, rel=2e-3)


def test_a_deep_contact_in_a_v_shaped_valley_ends_above_the_surface(make_scene, tmp_path):
    # a steep V (walls at 69 degrees) hit at 40 m/s with dt = 0.2: the end point lies metres under the
    # far wall; pushed out along that face the centre would land under the near one
    from engine.dem import write_dem

    cell = 0.5
    xs = np.arange(31) * cell
    write_dem(tmp_path / "vee.asc", np.tile(np.abs(xs - 7.5) * 2.6, (31, 1)), cell)
    s = _scene(make_scene, f'file = "{tmp_path / "vee.asc"}", anchor = "file"',
               "position = [[7.55, 1.0, -7.0]], velocity = [[15.0, -40.0, 0.0]], radius = 0.1, restitution = 0.0, "
               "friction = 0.0", dt=0.2, terrain_system='outside = "ignore"')
    b = s.component("p", ParticleBlock)
    t = s.component("ground", Terrain)
    for _ in range(3):
        s.step(1)
        x = b.position[0]
        assert x[1] >= t.height_at(x[0], x[2]), "the centre ends above the surface"


@pytest.mark.parametrize(("shape", "dt"), [("pit", 1 / 30), ("pit", 1 / 120), ("trench", 1 / 30), ("diagonal", 1 / 30)])
def test_balls_in_a_steep_crease_never_end_under_the_surface(make_scene, tmp_path, shape, dt):
    # one node 4 m deep in flat ground of 0.5 m cells (a pit, faces at about 83 degrees), a row of them
    # (a trench), or the diagonal: pushed out along one steep face a ball lands under the opposite one,
    # and the re-projection pushes it back. Small balls dropped in at random must stay above the surface
    # at every step (they fell through it) and never gain energy, 1/2 v^2 + g y per unit mass (lifted
    # out of the crease while keeping their speed, they did)
    from engine.dem import write_dem

    heights = np.zeros((9, 9))
    if shape == "pit":
        heights[4, 4] = -4.0
    elif shape == "trench":
        heights[:, 4] = -4.0
    else:
        np.fill_diagonal(heights, -4.0)
    write_dem(tmp_path / "crease.asc", heights, 0.5)
    rng = np.random.default_rng(1)
    n = 60
    rows = lambda a: "[" + ", ".join("[" + ", ".join(repr(float(c)) for c in r) + "]" for r in a) + "]"  # noqa: E731
    flat = lambda a: "[" + ", ".join(repr(float(c)) for c in a) + "]"  # noqa: E731
    pos = np.column_stack([rng.uniform(-0.4, 0.4, n), rng.uniform(0.2, 1.0, n), rng.uniform(-0.4, 0.4, n)])
    s = _scene(make_scene, f'file = "{tmp_path / "crease.asc"}"',
               f"position = {rows(pos)}, velocity = {rows(rng.normal(0.0, 1.0, (n, 3)))}, "
               f"radius = {flat(rng.uniform(0.02, 0.1, n))}, restitution = {flat(rng.uniform(0.0, 1.0, n))}, "
               f"friction = {flat(rng.uniform(0.0, 1.0, n))}", dt=dt, terrain_system='outside = "ignore"')
    b = s.component("p", ParticleBlock)
    t = s.component("ground", Terrain)

    def energy():
        return 0.5 * (b.velocity[:n] ** 2).sum(axis=1) + G * b.position[:n, 1]

    start = energy()
    for _ in range(round(3.0 / dt)):
        s.step(1)
        x = b.position[:n]
        s_at = t.height_at(x[:, 0], x[:, 2])
        over = np.isfinite(s_at)
        assert (x[over, 1] >= s_at[over]).all(), "every centre ends the step above the surface"
        assert (energy() <= start + 1e-9 * (1.0 + np.abs(start))).all(), "no ball gains energy"


@pytest.mark.parametrize("dt", [1 / 120, 1 / 30, 0.1])
def test_a_frictionless_ball_slides_along_a_steep_trench_at_its_speed(make_scene, tmp_path, dt):
    # a one-node trench along z, 4 m deep on 0.5 m cells (faces y = 8 |x| - 4), a frictionless,
    # inelastic ball resting in it against both faces (centre r sqrt(1 + 8^2) above the crease) sent
    # along it at 3 m/s: nothing acts along z, so it keeps 3 m/s and travels 3 m in 1 s, never gaining
    # energy. (Taking its velocity off one face at a time, it gathered speed down into the V; the
    # lift out of it cost more than it had, and it was stopped: 1.2 m in 1 s at dt = 1/30.)
    from engine.dem import write_dem

    heights = np.zeros((41, 9))  # (rows along z, columns along x: the trench is column 4, x = 0)
    heights[:, 4] = -4.0
    write_dem(tmp_path / "trench.asc", heights, 0.5)
    r = 0.1
    y = -4.0 + r * math.sqrt(65.0) + 1e-6
    s = _scene(make_scene, f'file = "{tmp_path / "trench.asc"}"',
               f"position = [[0.0, {y!r}, -8.0]], velocity = [[0.0, 0.0, 3.0]], radius = {r}, restitution = 0.0, "
               "friction = 0.0", dt=dt)
    b = s.component("p", ParticleBlock)
    t = s.component("ground", Terrain)
    z0 = b.position[0, 2]
    start = 0.5 * 9.0 + G * y
    for _ in range(round(1.0 / dt)):
        s.step(1)
        x = b.position[0]
        assert x[1] >= t.height_at(x[0], x[2]), "the centre ends above the surface"
        assert 0.5 * b.velocity[0] @ b.velocity[0] + G * x[1] <= start + 1e-9, "no energy gained"
    assert b.velocity[0, 2] == pytest.approx(3.0, rel=1e-9)
    assert b.position[0, 2] - z0 == pytest.approx(3.0 * s.time, rel=1e-9)


def test_a_ball_set_down_deep_in_a_steep_trench_is_pushed_out_not_frozen(make_scene, tmp_path):
    # its centre above the surface but overlapping both faces of a one-node trench by most of its radius,
    # at rest: the lift out of the crease costs more than its speed, and the substep began just as deep,
    # so going back there froze it, inside, for good. It is lifted clear, and then it rests in the V.
    from engine.dem import write_dem

    heights = np.zeros((41, 9))
    heights[:, 4] = -4.0
    write_dem(tmp_path / "trench.asc", heights, 0.5)
    r = 0.1
    s = _scene(make_scene, f'file = "{tmp_path / "trench.asc"}"',
               f"position = [[0.02, -3.65, 0.0]], radius = {r}, restitution = 0.0, friction = 0.0", dt=1 / 30)
    b = s.component("p", ParticleBlock)
    s.step(1)
    face = 8.0 * abs(b.position[0, 0]) - 4.0  # (the faces y = 8 |x| - 4: the one under the centre)
    assert (b.position[0, 1] - face) / math.sqrt(65.0) >= r * (1.0 - 1e-9), "clear of the face under it"
    s.step(60)
    assert b.position[0, 1] > -3.65 + 0.3 and np.abs(b.velocity[0]).max() < 0.5


def _dykstra(v, normals, rounds=20000):
    """The projection of v onto the cone {w : w . n_k >= 0} by Dykstra's alternating projections (an
    independent reference: it converges to the nearest point of an intersection of convex sets)."""
    w = v.copy()
    fix = np.zeros((len(normals), 3))
    for _ in range(rounds):
        for k, n in enumerate(normals):
            y = w + fix[k]
            w = y - min(0.0, float(y @ n)) * n
            fix[k] = y - w
    return w


def test_a_wedged_velocity_is_projected_onto_the_cone_of_its_faces():
    from systems.terrain import _into_cone

    rng = np.random.default_rng(5)
    for _ in range(200):
        count = int(rng.integers(1, 5))
        normals = rng.normal(size=(count, 3))
        normals[:, 1] = np.abs(normals[:, 1]) + 0.05  # faces of a heightfield: n_y > 0
        normals /= np.linalg.norm(normals, axis=1)[:, None]
        v = rng.normal(0.0, 3.0, 3)
        got = np.array(_into_cone(float(v[0]), float(v[1]), float(v[2]), normals, count))
        np.testing.assert_allclose(got, _dykstra(v, normals), atol=1e-7)
        assert (normals @ got >= -1e-12).all() and got @ got <= v @ v * (1 + 1e-12)


@pytest.mark.parametrize("scheme", ["exact", "symplectic-euler"])
def test_a_cliff_up_from_a_flat_stretch_stops_a_small_fast_ball(make_scene, tmp_path, scheme):
    # flat ground, then a one-cell ramp up a 10 m cliff to a plateau parallel to the ground: a 1 cm ball
    # at 30 m/s and dt = 0.1 (its path dips under the ground every substep) must not end on the plateau
    from engine.dem import write_dem

    heights = np.zeros((5, 41))
    heights[:, 21:] = 10.0
    write_dem(tmp_path / "step.asc", heights, 1.0)
    for x0 in np.linspace(5.0, 8.0, 7):
        s = make_scene(f"""
[scene]
dt = 0.1
[systems.gravity]
[systems.integrate]
scheme = "{scheme}"
[systems.terrain]
outside = "ignore"
[[entities]]
name = "ground"
terrain = {{ file = "{tmp_path / "step.asc"}", anchor = "file" }}
[[entities]]
name = "p"
particles = {{ position = [[{float(x0)!r}, 0.01, -2.0]], velocity = [[30.0, 0.0, 0.0]], radius = 0.01 }}
""")
        k0, u0 = s.energy()
        s.step(10)
        k, u = s.energy()
        assert s.component("p", ParticleBlock).position[0, 1] < 5.0 and k + u <= (k0 + u0) * (1 + 1e-12)


@pytest.mark.parametrize("scheme", ["exact", "symplectic-euler", "euler"])
@pytest.mark.parametrize("dt", [0.1, 0.5])
def test_a_plateau_side_is_a_wall_whatever_the_scheme(make_scene, scheme, dt):
    # (explicit Euler moved with the substep's start velocity: its path begins lower than the chord at
    # the end velocity says; read as starting above the edge, the ball climbed the plateau)
    s = _two_terrains(make_scene, 'function = "flat", size = [200.0, 4.0], cell = 0.5, offset = [-90.0, 0.0, 0.0]',
                      'function = "flat", size = [200.0, 4.0], cell = 0.5, offset = [110.0, 2.0, 0.0]',
                      "position = [[8.0, 0.1, 0.0]], velocity = [[30.0, 0.0, 0.0]], radius = 0.1, restitution = 0.5",
                      dt=dt, scheme=scheme)
    b = s.component("p", ParticleBlock)
    for _ in range(round(4.0 / dt)):
        s.step(1)
        assert b.position[0, 1] < 1.0, "it never climbs onto the plateau"


def test_a_dive_into_a_side_from_above_its_edge_meets_the_wall(make_scene):
    # starting 1 cm above the plateau's top edge, 1 m outside it, diving at (20, -100) m/s: the path
    # crosses the side 5 m down, so it hits the side, not the top
    s = _two_terrains(make_scene, 'function = "flat", size = [20.0, 4.0], cell = 0.5, offset = [-12.0, 0.0, 0.0]',
                      'function = "flat", size = [20.0, 4.0], cell = 0.5, offset = [8.0, 10.0, 0.0]',
                      "position = [[-3.0, 10.01, 0.0]], velocity = [[20.0, -100.0, 0.0]], radius = 0.1, "
                      "restitution = 0.5", dt=0.1)
    b = s.component("p", ParticleBlock)
    s.step(1)
    assert b.position[0, 0] < -2.0 and b.velocity[0, 0] <= 0.0 and b.position[0, 1] < 10.0
    # the wall turned it back at ground level, where it meets the ground too: not left under it (the
    # ground's impact, mu times 150 m/s of normal impulse, also takes its 10 m/s along the ground)
    assert b.position[0, 1] >= 0.0


def _bounce_on(make_scene, terrains, position, velocity, dt, scheme="exact", friction=0.3):
    """One ball (r = 0.05, e = 0.5) over the given terrains (name, inline table); its position and
    velocity after each of 3 steps."""
    s = _terrains_scene(make_scene, terrains, f"position = [{position}], velocity = [{velocity}], radius = 0.05, "
                        f"restitution = 0.5, friction = {friction}", dt, scheme)
    b = s.component("p", ParticleBlock)
    out = []
    for _ in range(3):
        s.step(1)
        out.append(np.concatenate([b.position[0], b.velocity[0]]))
    return np.array(out)


def test_flat_ground_cut_into_two_flush_terrains_is_the_same_ground(make_scene):
    # a ball hits the ground 0.5 m before the seam, and its substep's path crosses the seam below the
    # ground: the first terrain listed (the one it ends over) must not read that as its side (it used
    # to: a wall, then a second from the other terrain, and the centre a metre under the ground)
    whole = ("whole", 'function = "flat", size = [20.0, 20.0], cell = 1.0, offset = [10.0, 0.0, 10.0]')
    left = ("left", 'function = "flat", size = [10.0, 20.0], cell = 1.0, offset = [5.0, 0.0, 10.0]')
    right = ("right", 'function = "flat", size = [10.0, 20.0], cell = 1.0, offset = [15.0, 0.0, 10.0]')
    args = ("[11.5, 1.0, 10.0]", "[-20.0, -20.0, 0.0]", 0.1)
    one = _bounce_on(make_scene, [whole], *args)
    np.testing.assert_allclose(_bounce_on(make_scene, [left, right], *args), one, rtol=1e-12, atol=1e-12)
    other_order = _bounce_on(make_scene, [right, left], *args)  # (met on the right one first: its own contact)
    assert (other_order[:, 1] > 0.0).all() and (other_order[:, 3] < 0.0).all()  # above ground, still going left


@pytest.mark.parametrize(("scheme", "dt", "position", "velocity"), [
    ("exact", 0.05, "[1.5, 0.06, -0.4]", "[-10.0, -10.0, 0.0]"),
    ("euler", 0.25, "[1.3643, 0.0, -0.4]", "[-2.0, -1.5, 0.0]"),
])
def test_dem_tiles_in_map_coordinates_meet_at_seams_not_walls(make_scene, tmp_path, scheme, dt, position, velocity):
    # flat ground at cell 0.1 as two DEM tiles sharing their seam nodes (x = 1.25, a bound the extent
    # and the inside test round a few ulps apart): the ball crosses the seam as over one DEM
    from engine.dem import write_dem

    write_dem(tmp_path / "sw.asc", np.zeros((8, 13)), 0.1, 0.0, 0.0)
    write_dem(tmp_path / "se.asc", np.zeros((8, 13)), 0.1, 1.2, 0.0)
    write_dem(tmp_path / "whole.asc", np.zeros((8, 25)), 0.1, 0.0, 0.0)

    def run(files):
        terrains = [(f, f'file = "{tmp_path / f}.asc", anchor = "file"') for f in files]
        return _bounce_on(make_scene, terrains, position, velocity, dt, scheme=scheme, friction=0.0)

    np.testing.assert_allclose(run(["sw", "se"]), run(["whole"]), rtol=1e-12, atol=1e-12)


def test_two_copies_of_one_terrain_act_as_one(make_scene):
    # the same ground listed twice acts as one: the second judges its sides on the path integration
    # made, not on one rebuilt from the state the first terrain left (a rebound)
    ground = 'function = "flat", size = [20.0, 20.0], cell = 1.0'
    args = ("[3.0, 2.0, 5.0]", "[2.0, -12.0, 4.0]", 0.5)
    one = _bounce_on(make_scene, [("a", ground)], *args)
    twice = _bounce_on(make_scene, [("a", ground), ("b", ground)], *args)
    np.testing.assert_allclose(twice, one, rtol=1e-12, atol=1e-12)


def test_a_one_cell_cliff_face_flown_into_between_samples_is_met(make_scene, tmp_path):
    # a 20 m cliff rising within one 1 m cell (x 10.5 to 11.5: the DEM's nodes are its cells' centres);
    # the path's samples (0.46 m apart) step from the air
    # straight onto the plateau's ground: the face it went in through is found between them, so the
    # ball comes back off it instead of being lifted 7 m onto the plateau at full speed
    from engine.dem import write_dem

    heights = np.zeros((21, 21))
    heights[:, 11:] = 20.0
    write_dem(tmp_path / "cliff.asc", heights, 1.0)
    for y0 in (12.0, 13.0, 15.0, 18.0):
        s = _scene(make_scene, f'file = "{tmp_path / "cliff.asc"}", anchor = "file"',
                   f"position = [[5.6, {y0}, -10.0]], velocity = [[30.0, 0.0, 0.0]], radius = 0.05, "
                   "restitution = 0.5", dt=0.2, terrain_system='outside = "ignore"')
        k0, u0 = s.energy()
        s.step(1)
        k, u = s.energy()
        assert k + u <= k0 + u0 and s.component("p", ParticleBlock).position[0, 1] < 20.0


def test_without_gravity_a_slow_elastic_ball_rebounds(make_scene):
    """No gravity system: the contact model must not assume g (a 0.1 m/s elastic hit comes back at 0.1 m/s)."""
    s = make_scene("""
[systems.integrate]
[systems.terrain]
[[entities]]
name = "ground"
terrain = { function = "flat", size = [4.0, 4.0], cell = 0.5 }
[[entities]]
name = "ball"
[entities.particles]
position = [[0.0, 0.15, 0.0]]
velocity = [[0.0, -0.1, 0.0]]
radius = 0.1
restitution = 1.0
friction = 0.0
""")
    s.step(120)  # 1 s: reaches the ground after 0.5 s, flies back up
    v = s.snapshot()["velocity"][0]
    assert v[1] == pytest.approx(0.1, rel=1e-9) and v[0] == v[2] == 0.0


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), steep=st.sampled_from([0.1, 1.0, 10.0]))
def test_clear_above_never_passes_over_a_particle_the_surface_touches(seed, steep):
    # clear_above lets the terrain kernels skip the surface lookup: it must only say "clear" where
    # surface_at's own gap (y - s) n_y - r is positive, and say it for most particles well above
    from components.terrain import clear_above, clearance_table, surface_at

    rng = np.random.default_rng(seed)
    heights = rng.normal(0.0, steep, (9, 7)) + 1e5 * (seed % 2)  # also far from the origin
    cell = 0.7
    table = clearance_table(heights, cell)
    n = 4000
    x = rng.uniform(-0.5, 6 * cell + 0.5, n)
    z = rng.uniform(-0.5, 8 * cell + 0.5, n)
    r = rng.uniform(0.0, 0.6, n)
    gaps = []
    for k in range(n):
        inside, s, _, ny, _ = surface_at(heights, 0.0, 0.0, cell, x[k], z[k])
        # heights near the touching one: a few ulps either side, and farther up
        y = s + r[k] / ny if inside else 0.0
        for y_k in (y, np.nextafter(y, np.inf), y * (1 + 1e-15) + 1e-15, y + rng.exponential(0.3 * steep)):
            clear = clear_above(table, heights, 0.0, 0.0, cell, x[k], y_k, z[k], r[k])
            if clear:
                assert inside and (y_k - s) * ny - r[k] > 0.0
            if inside:
                gaps.append((clear, (y_k - s) * ny - r[k]))
    far = [c for c, d in gaps if d > 1e-6 * (1.0 + abs(heights).max())]
    assert far and np.mean(far) > 0.5  # and it does pass over most particles clear of the ground


def test_clearance_table_bounds_every_cell_whatever_the_block_size():
    from components.terrain import clearance_table

    rng = np.random.default_rng(3)
    heights = rng.normal(0.0, 2.0, (40, 31)) + 2e4
    whole = clearance_table(heights, 0.5)
    np.testing.assert_array_equal(clearance_table(heights, 0.5, rows_per_block=7), whole)
    corners = np.stack([heights[:-1, :-1], heights[:-1, 1:], heights[1:, :-1], heights[1:, 1:]])
    assert (whole[..., 0].astype(np.float64) >= corners.max(axis=0)).all()  # float32, rounded up
    assert (whole[..., 1] >= 1.0).all()


def test_terrain_heights_are_read_only_and_a_new_array_makes_new_bounds():
    """The contact kernels skip particles by per-cell bounds made from the heights: a change in
    place would go unseen, so it is refused; a new array is taken (copied) and gets new bounds."""
    from components.terrain import Terrain

    source = np.zeros((4, 4))
    t = Terrain(source, cell=1.0)
    source[1, 1] = 9.0  # the caller's array is copied, not frozen nor shared
    assert t.heights[1, 1] == 0.0
    with pytest.raises(ValueError, match="read-only"):
        t.heights[1, 1] = 5.0
    flat = t.clearance().copy()
    raised = np.zeros((4, 4))
    raised[1:3, 1:3] = 2.0
    t.heights = raised
    assert not np.array_equal(t.clearance(), flat)
    # a ball resting 1 m above the old flat ground is inside the new bump: it must not be skipped
    from components.terrain import clear_above

    assert clear_above(flat, np.zeros((4, 4)), 0.0, 0.0, 1.0, 1.5, 1.5, 1.5, 0.25)
    assert not clear_above(t.clearance(), t.heights, 0.0, 0.0, 1.0, 1.5, 1.5, 1.5, 0.25)
    # two assignments with no lookup between (the first copy is freed, its id may come back)
    for _ in range(50):
        t.heights = np.zeros((4, 4))
        t.clearance()
        t.heights = np.zeros((4, 4))
        t.heights = raised
        assert not clear_above(t.clearance(), t.heights, 0.0, 0.0, 1.0, 1.5, 1.5, 1.5, 0.25)
    # a copy (pickle, copy.deepcopy) keeps the heights read-only
    import copy
    import pickle

    for other in (pickle.loads(pickle.dumps(t)), copy.deepcopy(t)):
        np.testing.assert_array_equal(other.heights, raised)
        assert not other.heights.flags.writeable


def test_a_particle_starting_off_the_terrain_and_flying_onto_it_is_accepted(make_scene):
    """0.1 m west of the extent at 50 m/s east: its first substep ends over the terrain, so outside =
    "kill" does not remove it, and the scene is valid."""
    s = _scene(make_scene, 'function = "flat", size = [10.0, 10.0], cell = 0.5',
               "position = [[-5.1, 1.0, 0.0]], velocity = [[50.0, 0.0, 0.0]], radius = 0.1", dt=0.01)
    s.step(5)
    b = s.component("p", ParticleBlock)
    assert b.count == 1 and b.killed == {}


def test_a_particle_flying_into_a_terrains_side_from_off_it_is_refused(make_scene):
    """As above, but the terrain stands 5 m high: the first substep crosses the edge below the surface,
    meets the side wall and, with outside = "kill", is removed as having started outside: refused."""
    with pytest.raises(SceneError, match=r"1 particles start outside every terrain's extent, and their first "):
        _scene(make_scene, 'function = "flat", size = [10.0, 10.0], cell = 0.5, height = 5.0',
               "position = [[-5.1, 1.0, 0.0]], velocity = [[50.0, 0.0, 0.0]], radius = 0.1", dt=0.01)
