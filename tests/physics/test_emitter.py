"""Emitters: counts over time, placement, distributions, seeding and bad input.

Independent answers: floor(rate t) released by time t; brute-force pair distances for "no overlap";
a triangle's barycentric test for polygon placement; sample statistics against the distribution's
mean and spread (tolerances a few standard errors); m = rho 4/3 pi r^3.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from components.emitter import Emitter
from components.particles import Collider, ParticleBlock
from components.terrain import Terrain
from engine import SceneError

BOX = "box = { min = [0.0, 0.0, 0.0], max = [1.0, 1.0, 1.0] }"


def _emitter_scene(make_scene, table: str, extra: str = "", seed: int = 1, dt: float = 1 / 120):
    return make_scene(f"""
[scene]
seed = {seed}
dt = {dt}
[systems.emitter]
[systems.integrate]
{extra}
[[entities]]
name = "e"
emitter = {{ {table} }}
""")


def test_all_at_once_is_released_when_built(make_scene):
    s = _emitter_scene(make_scene, "count = 500, box = { min = [-1.0, 2.0, -3.0], max = [1.0, 4.0, 3.0] }, "
                                   "radius = 0.05, density = 200.0, restitution = 0.3, friction = 0.7")
    b = s.component("e", ParticleBlock)
    assert b.count == b.capacity == 500
    p = b.position[:500]
    assert (p >= [-1, 2, -3]).all() and (p <= [1, 4, 3]).all()
    np.testing.assert_allclose(b.mass[:500], 200.0 * 4 / 3 * math.pi * 0.05**3)
    assert (b.restitution[:500] == 0.3).all() and (b.friction[:500] == 0.7).all()
    assert s.component("e", Collider) is not None
    assert len(set(b.id[:500].tolist())) == 500


@pytest.mark.parametrize(("rate", "dt"), [(100.0, 1 / 120), (7.0, 0.01), (1000.0, 1 / 60), (10.0, 0.01)])
def test_rate_releases_floor_rate_times_t(make_scene, rate, dt):
    s = _emitter_scene(make_scene, f"count = 100000, rate = {rate}, {BOX}", dt=dt)
    b = s.component("e", ParticleBlock)
    assert b.count == 0
    steps_done = 0
    for steps in (1, 7, 2, 10, 50, 113):
        s.step(steps)
        steps_done += steps
        # floor(R t) with t = steps dt, in exact rational arithmetic (10/s at 0.01 s: one every 10 steps)
        from fractions import Fraction

        exact_dt = Fraction(dt).limit_denominator(10**6)  # the intended 1/120, 1/60, 1/100
        assert b.count == math.floor(Fraction(rate) * steps_done * exact_dt), (rate, dt, steps_done)


def test_a_rate_releases_nothing_a_substep_early_near_a_whole_number(make_scene):
    """1 per second at dt = 0.4999999998 s: t = 0.9999999996 s after two steps owes none (R t < 1), the
    third step owes one (an absolute tolerance of 1e-9 on R t released it a step early)."""
    s = _emitter_scene(make_scene, f"count = 10, rate = 1.0, {BOX}", dt=0.4999999998)
    b = s.component("e", ParticleBlock)
    s.step(2)
    assert b.count == 0
    s.step(1)
    assert b.count == 1


@pytest.mark.parametrize(("dt", "substeps"), [(0.1, 1), (0.05, 2), (0.03, 1), (0.01, 1), (1 / 120, 3)])
def test_a_stream_leads_the_exact_positions_by_at_most_one_substep(make_scene, dt, substeps):
    """10 per second from one point at v0 = (10, 0, 0), no gravity: particle n is due at t_n = n / 10 and
    released at the start of the substep it falls in, so at time t it is ahead of the closed form
    10 (t - t_n) by between 0 and one substep's travel, 10 h (the documented bound, components/emitter.py)."""
    s = make_scene(f"""
[scene]
dt = {dt!r}
substeps = {substeps}
gravity = [0.0, 0.0, 0.0]
[systems.emitter]
[systems.integrate]
[[entities]]
name = "e"
[entities.emitter]
count = 100
rate = 10.0
box = {{ min = [0.0, 100.0, 0.0], max = [0.0, 100.0, 0.0] }}
velocity = [10.0, 0.0, 0.0]
""")
    steps = round(1.0 / dt)
    s.step(steps)
    b = s.component("e", ParticleBlock)
    lead = b.position[: b.count, 0] - 10.0 * (steps * dt - np.arange(1, b.count + 1) / 10.0)
    h = dt / substeps
    assert b.count == math.floor(10 * steps * dt + 1e-9)
    assert (lead >= -1e-9).all() and (lead <= 10.0 * h + 1e-9).all(), lead


def test_rate_stops_at_count_and_system_goes_idle(make_scene):
    s = _emitter_scene(make_scene, "count = 10, rate = 100.0, box = { min = [0.0, 0.0, 0.0], max = [1.0, 1.0, 1.0] }")
    s.step(60)
    assert s.component("e", ParticleBlock).count == 10
    assert s.component("e", Emitter).pending == 0
    entry = s.schedule.by_name["emitter"]
    runs = entry.runs
    s.step(5)
    assert entry.runs == runs, "no pending particles: the schedule skips the emitter"


def test_lattice_has_no_overlap_and_stays_in_the_box(make_scene):
    s = _emitter_scene(make_scene, "count = 400, layout = 'lattice', radius = { uniform = [0.05, 0.1] }, "
                                   "box = { min = [0.0, 0.0, 0.0], max = [2.0, 1.0, 2.0] }")
    b = s.component("e", ParticleBlock)
    p, r = b.position[:400], b.radius[:400]
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
    np.fill_diagonal(d, np.inf)
    assert (d >= (r[:, None] + r[None, :]) - 1e-12).all(), "no two spheres overlap"
    assert (p >= 0).all() and (p <= [2, 1, 2]).all()
    # bottom layer first: layers are filled in order (heights never decrease along the rows), each
    # full (as many sites as the lowest one) before the next begins, and the lowest on the box floor
    assert p[:, 1].min() == 0.0
    assert (np.diff(p[:, 1]) >= 0.0).all()
    _, per_layer = np.unique(p[:, 1], return_counts=True)
    assert (per_layer[:-1] == per_layer[0]).all() and per_layer[-1] <= per_layer[0] and len(per_layer) > 1


def test_a_rate_without_the_emitter_system_is_an_error_naming_the_key(make_scene):
    with pytest.raises(SceneError, match=r"entities\[0\]\.emitter\.rate: releases 5 particles per second, but no "
                                         r"system of the scene releases them: add \[systems\.emitter\]"):
        make_scene("""
[systems.gravity]
[systems.integrate]
[[entities]]
name = "e"
emitter = { count = 10, rate = 5.0, box = { min = [0.0, 0.0, 0.0], max = [1.0, 1.0, 1.0] } }
""")


def test_lattice_on_terrain_rests_on_the_surface(make_scene):
    s = make_scene("""
[[entities]]
name = "g"
[entities.terrain]
function = "slope"
angle = 30.0
bumpiness = 0.05
wavelength = 4.0
size = [10.0, 10.0]
cell = 0.25
[[entities]]
name = "e"
[entities.emitter]
count = 300
layout = "lattice"
on_terrain = true
box = { min = [-2.0, 0.0, -2.0], max = [2.0, 0.5, 2.0] }
radius = 0.1
""")
    t = s.component("g", Terrain)
    b = s.component("e", ParticleBlock)
    p = b.position[:300]
    gap = (p[:, 1] - t.height_at(p[:, 0], p[:, 2])) * t.normal_at(p[:, 0], p[:, 2])[:, 1] - 0.1
    assert gap.min() == pytest.approx(0.0, abs=1e-12), "the bottom layer touches the triangle under it"
    assert (gap >= -1e-12).all()
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
    np.fill_diagonal(d, np.inf)
    assert d.min() >= 0.2 - 1e-12


def test_an_emitter_on_its_terrains_own_entity_rests_on_it(make_scene):
    """A terrain and an emitter on one entity: the emitter is built after the terrain and places its
    particles on it (it said the emitter needed a terrain listed before it, the one beside it unseen)."""
    s = make_scene("""
[[entities]]
name = "both"
[entities.emitter]
count = 20
on_terrain = true
box = { min = [-2.0, 0.0, -2.0], max = [2.0, 0.0, 2.0] }
radius = 0.1
[entities.terrain]
function = "incline"
angle = 20.0
size = [10.0, 10.0]
""")
    t = s.component("both", Terrain)
    p = s.component("both", ParticleBlock).position[:20]
    gap = (p[:, 1] - t.height_at(p[:, 0], p[:, 2])) * t.normal_at(p[:, 0], p[:, 2])[:, 1] - 0.1
    np.testing.assert_allclose(gap, 0.0, atol=1e-12)


@pytest.mark.parametrize("layout", ["lattice", "random"])
def test_on_terrain_every_bottom_sphere_touches_the_surface_whatever_its_radius(make_scene, layout):
    """Radii drawn from U(0.05, 0.15) on a 20-degree slope, heights y = [0, 0] (random) or the
    lattice's bottom layer: every one of those spheres touches the plane of the triangle under its
    centre (gap (y - s) n_y - r = 0, with its own r, not the distribution's bound), and none overlaps
    another in the lattice, whose upper layers keep the spacing."""
    region = "y = [0.0, 0.0]\npolygon = [[-2.0, -2.0], [2.0, -2.0], [2.0, 2.0], [-2.0, 2.0]]" if layout == "random" \
        else "box = { min = [-2.0, 0.0, -2.0], max = [2.0, 1.0, 2.0] }"
    s = make_scene(f"""
[[entities]]
name = "g"
[entities.terrain]
function = "slope"
angle = 20.0
size = [10.0, 10.0]
cell = 0.25
[[entities]]
name = "e"
[entities.emitter]
count = 400
layout = "{layout}"
on_terrain = true
{region}
radius = {{ uniform = [0.05, 0.15] }}
""")
    t = s.component("g", Terrain)
    b = s.component("e", ParticleBlock)
    p, r = b.position[:400], b.radius[:400]
    assert r.min() < 0.07 and r.max() > 0.13  # (radii spread over the range)
    gap = (p[:, 1] - t.height_at(p[:, 0], p[:, 2])) * t.normal_at(p[:, 0], p[:, 2])[:, 1] - r
    if layout == "random":
        np.testing.assert_allclose(gap, 0.0, atol=1e-12)
        return
    bottom = gap < 0.2  # (the layer above lies a spacing (0.306 m) higher)
    assert 0 < bottom.sum() < 400
    np.testing.assert_allclose(gap[bottom], 0.0, atol=1e-12)
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2) - (r[:, None] + r[None, :])
    np.fill_diagonal(d, np.inf)
    assert d.min() >= -1e-12


def test_polygon_region(make_scene):
    s = _emitter_scene(make_scene, "count = 2000, polygon = [[0.0, 0.0], [4.0, 0.0], [0.0, 2.0]], y = [1.0, 1.5]")
    p = s.component("e", ParticleBlock).position[:2000]
    x, z = p[:, 0], p[:, 2]
    # inside the triangle (0,0), (4,0), (0,2): x >= 0, z >= 0, x/4 + z/2 <= 1
    assert (x >= 0).all() and (z >= 0).all() and (x / 4 + z / 2 <= 1 + 1e-12).all()
    assert (p[:, 1] >= 1.0).all() and (p[:, 1] <= 1.5).all()
    # uniform over the area: the mean of a uniform triangle is its centroid (4/3, 2/3)
    assert x.mean() == pytest.approx(4 / 3, abs=0.05) and z.mean() == pytest.approx(2 / 3, abs=0.03)


@pytest.mark.parametrize(
    ("dist", "mean", "sd", "lo", "hi"),
    [
        ("{ uniform = [0.08, 0.12] }", 0.10, 0.04 / math.sqrt(12), 0.08, 0.12),
        ("{ normal = [0.1, 0.01] }", 0.10, 0.01, 0.06, 0.14),
        ("{ lognormal = [0.1, 0.2] }", 0.1 * math.exp(0.02), 0.1 * math.sqrt((math.exp(0.04) - 1) * math.exp(0.04)),
         0.1 * math.exp(-0.8), 0.1 * math.exp(0.8)),
    ],
)
def test_radius_distributions(make_scene, dist, mean, sd, lo, hi):
    n = 20000
    big = "box = { min = [0.0, 0.0, 0.0], max = [10.0, 10.0, 10.0] }"
    s = _emitter_scene(make_scene, f"count = {n}, {big}, radius = {dist}")
    r = s.component("e", ParticleBlock).radius[:n]
    assert r.mean() == pytest.approx(mean, abs=4 * sd / math.sqrt(n) + 1e-4 * mean)
    assert r.std() == pytest.approx(sd, rel=0.05)
    assert r.min() >= lo - 1e-12 and r.max() <= hi + 1e-12
    assert s.component("e", Emitter).max_radius <= hi + 1e-12


def test_mass_distribution_and_velocity(make_scene):
    s = _emitter_scene(make_scene, "count = 1000, box = { min = [0.0, 0.0, 0.0], max = [1.0, 1.0, 1.0] }, "
                                   "mass = { uniform = [1.0, 2.0] }, velocity = [1.0, 2.0, 3.0], velocity_jitter = 0.5")
    b = s.component("e", ParticleBlock)
    m, v = b.mass[:1000], b.velocity[:1000]
    assert (m >= 1).all() and (m <= 2).all()
    np.testing.assert_allclose(b.inv_mass[:1000], 1 / m)
    assert (np.abs(v - [1, 2, 3]) <= 0.5).all()
    np.testing.assert_allclose(v.mean(axis=0), [1, 2, 3], atol=0.05)


def test_friction_and_restitution_distributions(make_scene):
    n = 20000
    s = _emitter_scene(make_scene, f"count = {n}, {BOX}, friction = {{ uniform = [0.3, 0.6] }}, "
                                   "restitution = { normal = [0.5, 0.05] }, radius = 0.01")
    b = s.component("e", ParticleBlock)
    mu, e = b.friction[:n], b.restitution[:n]
    assert mu.min() >= 0.3 and mu.max() <= 0.6
    assert mu.mean() == pytest.approx(0.45, abs=4 * 0.3 / math.sqrt(12 * n))  # uniform: sd = (b - a)/sqrt(12)
    assert e.std() == pytest.approx(0.05, rel=0.05) and e.min() >= 0.3 and e.max() <= 0.7
    # a zero coefficient is a valid number (frictionless, perfectly inelastic)
    z = _emitter_scene(make_scene, f"count = 3, {BOX}, friction = 0.0, restitution = 0.0", seed=2)
    assert (z.component("e", ParticleBlock).friction[:3] == 0).all()
    assert (z.component("e", ParticleBlock).drag[:3] == 1.0).all()  # the default drag factor
    # so a coefficient's distribution may reach zero too (a radius's may not: see the bad tables)
    w = _emitter_scene(make_scene, f"count = {n}, {BOX}, friction = {{ uniform = [0.0, 0.5] }}, "
                                   "restitution = { normal = [0.2, 0.05] }, drag = { uniform = [0.0, 1.0] }, "
                                   "radius = 0.01", seed=3)
    wb = w.component("e", ParticleBlock)
    for column, hi in ((wb.friction[:n], 0.5), (wb.restitution[:n], 0.4), (wb.drag[:n], 1.0)):
        assert column.min() >= 0.0 and column.max() <= hi
        assert column.min() < 0.05 * hi  # the low end near zero is drawn


def test_drag_factor_distribution(make_scene):
    n = 20000
    s = _emitter_scene(make_scene, f"count = {n}, {BOX}, drag = {{ uniform = [1.0, 3.0] }}, radius = 0.01")
    f = s.component("e", ParticleBlock).drag[:n]
    assert f.min() >= 1.0 and f.max() <= 3.0
    assert f.mean() == pytest.approx(2.0, abs=4 * 2.0 / math.sqrt(12 * n))


def test_same_seed_same_particles(make_scene):
    table = "count = 50, box = { min = [0.0, 0.0, 0.0], max = [1.0, 1.0, 1.0] }, radius = { normal = [0.1, 0.01] }"
    a = _emitter_scene(make_scene, table, seed=5).component("e", ParticleBlock)
    b = make_scene(f"[scene]\nseed = 5\n[[entities]]\nname = 'e'\nemitter = {{ {table} }}\n", "b.toml").component(
        "e", ParticleBlock)
    c = make_scene(f"[scene]\nseed = 6\n[[entities]]\nname = 'e'\nemitter = {{ {table} }}\n", "c.toml").component(
        "e", ParticleBlock)
    np.testing.assert_array_equal(a.position[:50], b.position[:50])
    np.testing.assert_array_equal(a.radius[:50], b.radius[:50])
    assert not np.array_equal(a.position[:50], c.position[:50])


def test_emitter_fills_the_entitys_particle_block(make_scene):
    s = make_scene("""
[[entities]]
name = "e"
particles = { position = [[0.0, 0.0, 0.0]], capacity = 20 }
emitter = { count = 20, box = { min = [0.0, 1.0, 0.0], max = [1.0, 2.0, 1.0] } }
""")
    b = s.component("e", ParticleBlock)
    assert b.count == 21 and b.capacity == 21


def test_followers_are_stored(make_scene):
    s = _emitter_scene(make_scene, "count = 5, box = { min = [0.0, 0.0, 0.0], max = [1.0, 1.0, 1.0] }, "
                                   "radius = 0.02, followers = 8")
    e = s.component("e", Emitter)
    assert e.followers == 8 and e.follower_jitter == pytest.approx(0.06)
    lo, hi = e.box()
    assert (lo <= e.position.min(axis=0)).all() and (hi >= e.position.max(axis=0)).all()


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ("count = 1000, layout = 'lattice', radius = 0.1, box = { min = [0.0, 0.0, 0.0], max = [1.0, 1.0, 1.0] }",
         r"emitter\.count: the region holds only 125 lattice sites"),
        ("count = 5, radius = { normal = [0.1, 0.05] }, box = { min = [0.0, 0.0, 0.0], max = [1.0, 1.0, 1.0] }",
         r"emitter\.radius\.normal: .* must stay positive"),
        ("count = 5, radius = { uniform = [0.2, 0.1] }, box = { min = [0.0, 0.0, 0.0], max = [1.0, 1.0, 1.0] }",
         r"emitter\.radius\.uniform: expected \[lo, hi\]"),
        (f"count = 5, radius = {{ uniform = [0.0, 0.1] }}, {BOX}",
         r"emitter\.radius\.uniform: expected \[lo, hi\] with 0 < lo"),
        (f"count = 5, friction = {{ uniform = [-0.1, 0.1] }}, {BOX}",
         r"emitter\.friction\.uniform: expected \[lo, hi\] with 0 <= lo"),
        (f"count = 5, radius = -1.0, {BOX}", r"emitter\.radius: expected"),
        ("count = 5, on_terrain = true, box = { min = [0.0, 0.0, 0.0], max = [1.0, 1.0, 1.0] }",
         r"emitter\.on_terrain: needs a terrain: on this entity, or on one listed before it"),
        ("count = 5, mass = 1.0, density = 2.0, box = { min = [0.0, 0.0, 0.0], max = [1.0, 1.0, 1.0] }",
         r"emitter\.mass: give mass or density, not both"),
        ("count = 5, box = { min = [0.0, 0.0, 0.0], max = [-1.0, 1.0, 1.0] }", r"emitter\.box: max .* must be >= min"),
        ("count = 5", r"give exactly one region"),
        (f"count = 5, layout = 'lattice', spacing = 0.1, radius = 0.1, {BOX}",
         r"emitter\.spacing: lattice spacing 0\.1 m is less than the largest diameter"),
        ("count = 5, polygon = [[0.0, 0.0], [1.0, 1.0]]",
         r"emitter\.polygon: a polygon needs at least 3 distinct corners"),
        ("count = 5, restitution = 2.0, box = { min = [0.0, 0.0, 0.0], max = [1.0, 1.0, 1.0] }",
         r"emitter\.restitution: expected a number >= 0 and <= 1"),
        (f"count = 5, restitution = {{ uniform = [0.5, 1.2] }}, {BOX}", r"emitter\.restitution: values reach 1\.2"),
        (f"count = 5, friction = -0.1, {BOX}", r"emitter\.friction: expected a number >= 0"),
        (f"count = 5, drag = -2.0, {BOX}", r"emitter\.drag: expected a number >= 0"),
        (f"count = 5, mass = 1e-320, {BOX}", r"emitter\.mass: mass .* kg for 5 particle\(s\); expected a finite "
                                             r"mass of at least 1e-20 kg"),
        (f"count = 5, mass = {{ lognormal = [1.0, 200.0] }}, {BOX}",
         r"emitter\.mass\.lognormal: \[1\.0, 200\.0\]: its largest values .* are beyond the float range"),
        (f"count = 5, radius = {{ lognormal = [0.1, 300.0] }}, {BOX}", r"emitter\.radius\.lognormal: .* float range"),
        (f"count = 5, velocity_jitter = 1e308, {BOX}", r"emitter\.velocity_jitter: expected a number >= 0 and <= "),
        ("count = 5, polygon = [[0.0, 0.0], [1000.0, 1000.0], [1000.0, 1000.000001]]",
         r"emitter\.polygon: the polygon covers 5e-10 of its bounding box, less than 0\.0001: too thin"),
        # a bow-tie: its two lobes cancel in the shoelace sum, and its outline meets itself
        ("count = 5, polygon = [[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]",
         r"emitter\.polygon: its edges from corner 0 and from corner 2 .* cross or touch: give a simple polygon"),
        # unequal lobes (shoelace area > 0): refused the same way
        ("count = 5, polygon = [[0.0, 0.0], [3.0, 1.0], [3.0, 0.0], [0.0, 1.0]]",
         r"emitter\.polygon: its edges from corner 0 and from corner 2 .* cross or touch"),
        # the same bow-tie closed as GIS files write it: the corners named are the user's rows
        ("count = 5, polygon = [[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]",
         r"emitter\.polygon: its edges from corner 0 and from corner 2 .* cross or touch"),
        # a repeated corner inside the outline: still the user's rows (edge 3 -> 4 crosses 0 -> 1 at x = 1.5)
        ("count = 5, polygon = [[0.0, 0.0], [2.0, 0.0], [2.0, 0.0], [2.0, 1.0], [1.0, -1.0]]",
         r"emitter\.polygon: its edges from corner 0 and from corner 3 .* cross or touch"),
        # an outline touching itself at a corner (a figure of eight through (1, 1))
        ("count = 5, polygon = [[0.0, 0.0], [1.0, 1.0], [2.0, 0.0], [2.0, 2.0], [1.0, 1.0], [0.0, 2.0]]",
         r"emitter\.polygon: its edges from corner .* cross or touch"),
        ("count = 5, polygon = 7", r"emitter\.polygon: expected a list of \[x, z\] rows of 2 finite numbers"),
        # a spacing so small that the site count overflows a float: refused, not a crash
        ("count = 5, layout = 'lattice', radius = 1e-323, box = { min = [0.0, 0.0, 0.0], max = [1.0, 1.0, 1.0] }",
         r"emitter\.spacing: lattice spacing .* is far too small for the region"),
        ("count = 5, on_terrain = true, box = { min = [0.0, -1.0, 0.0], max = [1.0, -0.5, 1.0] }",
         r"emitter\.box: with on_terrain the heights are above the surface .* -1 m would bury particles"),
    ],
)
def test_bad_emitter_tables(make_scene, table, message):
    with pytest.raises(SceneError, match=message):
        make_scene(f"[[entities]]\nname = 'e'\nemitter = {{ {table} }}\n")


def test_on_terrain_outside_extent_is_an_error(make_scene):
    with pytest.raises(SceneError, match="particles lie outside the terrain's extent"):
        make_scene("""
[[entities]]
name = "g"
terrain = { function = "flat", size = [2.0, 2.0], cell = 0.5 }
[[entities]]
name = "e"
emitter = { count = 5, on_terrain = true, box = { min = [0.0, 0.0, 0.0], max = [5.0, 1.0, 1.0] } }
""")


@pytest.mark.parametrize("layout", ["tiles", "plateau"])
def test_on_terrain_rests_on_the_highest_terrain_under_each_particle(make_scene, layout):
    """Two terrains: side by side (y = 0 west of x = 0, y = 2 east), or a plateau (y = 1) inside a wider
    ground (y = 0). Particles on the terrain rest a radius above whichever surface is highest under
    them: y = s + r, nowhere inside the higher one."""
    flat = '{{ function = "flat", size = {}, cell = 0.5, offset = {} }}'
    first, second = {"tiles": (flat.format([10.0, 4.0], [-5.0, 0.0, 0.0]), flat.format([10.0, 4.0], [5.0, 2.0, 0.0])),
                     "plateau": (flat.format([10.0, 10.0], [0.0, 0.0, 0.0]),
                                 flat.format([2.0, 2.0], [0.0, 1.0, 0.0]))}[layout]
    s = make_scene(f"""
[[entities]]
name = "g"
terrain = {first}
[[entities]]
name = "h"
terrain = {second}
[[entities]]
name = "e"
emitter = {{ count = 400, on_terrain = true, radius = 0.1, box = {{ min = [-3.0, 0.0, -1.5], max = [3.0, 0.0, 1.5] }} }}
""")
    p = s.component("e", ParticleBlock).position[:400]
    if layout == "tiles":
        surface = np.where(p[:, 0] >= 0.0, 2.0, 0.0)  # (at x = 0 both cover it: the higher, 2)
    else:
        surface = np.where((np.abs(p[:, 0]) <= 1.0) & (np.abs(p[:, 2]) <= 1.0), 1.0, 0.0)
    np.testing.assert_allclose(p[:, 1], surface + 0.1, rtol=0, atol=1e-12)


def test_a_polygon_lattice_keeps_the_sites_on_its_edges(make_scene):
    # the unit square as a box and as a polygon: the same 3 x 3 sites at spacing 0.5 (edges included)
    box = _emitter_scene(make_scene, "count = 9, layout = 'lattice', spacing = 0.5, radius = 0.1, "
                                     "box = { min = [0.0, 0.0, 0.0], max = [1.0, 0.0, 1.0] }")
    poly = _emitter_scene(make_scene, "count = 9, layout = 'lattice', spacing = 0.5, radius = 0.1, "
                                      "polygon = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]")
    a = box.component("e", ParticleBlock).position[:9]
    b = poly.component("e", ParticleBlock).position[:9]
    expected = sorted((x, z) for x in (0.0, 0.5, 1.0) for z in (0.0, 0.5, 1.0))
    assert sorted(map(tuple, a[:, [0, 2]].tolist())) == expected
    assert sorted(map(tuple, b[:, [0, 2]].tolist())) == expected


def test_an_emitter_filling_a_particles_block_cannot_contradict_its_collide(make_scene):
    table = """
[[entities]]
name = "e"
particles = {{ position = [[5.0, 5.0, 5.0]], collide = true, capacity = 5 }}
emitter = {{ count = 5, box = {{ min = [0.0, 0.0, 0.0], max = [1.0, 1.0, 1.0] }}{extra} }}
"""
    with pytest.raises(SceneError, match=r"entities\[0\]\.emitter\.collide: collide = false, but the entity's "
                                         r"particles table"):
        make_scene(table.format(extra=", collide = false"))
    s = make_scene(table.format(extra=""))  # said once: the block collides
    assert s.component("e", Collider) is not None


def test_a_long_emission_stays_exactly_on_floor_rate_times_t():
    """120 per second at substeps of 1/480 s for 800 s (384,000 substeps): the old running sum of
    substeps drifted below floor(R t) from t = 776.8 s; the count must equal the exact rational
    floor(R k h) after every substep."""
    from fractions import Fraction

    rate, h, substeps = 120.0, 1.0 / 480.0, 384_000
    n = int(rate * substeps * h) + 1
    block = ParticleBlock(n, name="e")
    em = Emitter(block=block, position=np.zeros((n, 3)), velocity=np.zeros((n, 3)), radius=np.full(n, 0.1),
                 mass=np.ones(n), restitution=np.zeros(n), friction=np.zeros(n), rate=rate)
    exact_h = Fraction(1, 480)
    for k in range(1, substeps + 1):
        em.emit(h)
        if k % 997 == 0 or k > substeps - 2000:  # (checked along the way, and at every substep near the end)
            assert em.emitted == math.floor(120 * k * exact_h), k


BURIED = """
{systems}
[[entities]]
name = "ground"
terrain = {{ function = "flat", size = [10.0, 10.0], cell = 0.5 }}
[[entities]]
name = "high"
terrain = {{ function = "flat", size = [10.0, 10.0], cell = 0.5, offset = [20.0, 5.0, 0.0] }}
[[entities]]
name = "e"
emitter = {{ count = 5, box = {{ min = [{x}, -3.0, 0.0], max = [{x1}, -1.0, 1.0] }}{extra} }}
"""


@pytest.mark.parametrize(("x", "terrain"), [(0.0, "ground"), (20.0, "high")])
def test_an_emitter_box_below_a_terrain_surface_is_an_error(make_scene, x, terrain):
    with pytest.raises(SceneError, match=rf"entities\[2\]\.emitter\.box: 5 particles would start with their "
                                         rf"centre below the surface of terrain '{terrain}'"):
        make_scene(BURIED.format(systems="[systems.terrain]", x=x, x1=x + 1.0, extra=""))


@pytest.mark.parametrize(("systems", "extra"), [("[systems.gravity]", ""), ("[systems.terrain]", ", collide = false")])
def test_under_a_surface_is_allowed_where_nothing_collides_with_it(make_scene, systems, extra):
    # without a terrain system, or for a block that does not collide, the terrain pushes nothing out
    s = make_scene(BURIED.format(systems=systems, x=0.0, x1=1.0, extra=extra))
    assert s.component("e", ParticleBlock).count == 5


def test_a_thin_polygon_is_refused_whatever_the_count_and_seed(make_scene):
    """Coverage 5e-5 of its box (area 50 m^2 in a 1000 m square): refused for every count and seed
    (the rule is the area ratio, not how a run of draws went); a polygon covering 5e-4, five times the
    floor, is placed, all inside."""
    thin = "polygon = [[0.0, 0.0], [1000.0, 1000.0], [1000.0, 1000.1]]"
    for count in (5, 45, 50):
        for seed in (1, 2, 5, 7):
            with pytest.raises(SceneError, match="covers 5e-05 of its bounding box"):
                _emitter_scene(make_scene, f"count = {count}, {thin}", seed=seed)
    wider = [[0.0, 0.0], [1000.0, 1000.0], [1000.0, 1001.0]]  # area 500 m^2: 5e-4 of the box
    s = _emitter_scene(make_scene, f"count = 200, polygon = {wider}")
    p = s.component("e", ParticleBlock).position[:200]
    # inside the triangle: above the diagonal z = x, below z = x + x / 1000, x in [0, 1000]
    assert (p[:, 2] >= p[:, 0] - 1e-9).all() and (p[:, 2] <= 1.001 * p[:, 0] + 1e-9).all()


def test_a_closing_corner_repeated_as_gis_files_write_it_is_the_same_polygon(make_scene):
    square = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]
    a = _emitter_scene(make_scene, f"count = 50, polygon = {square}")
    b = _emitter_scene(make_scene, f"count = 50, polygon = {[*square, square[0]]}")
    np.testing.assert_array_equal(a.component("e", ParticleBlock).position[:50],
                                  b.component("e", ParticleBlock).position[:50])


def test_each_emitter_draws_from_its_own_stream(make_scene):
    """Changing emitter a (a distribution, its count) leaves emitter b's particles bit for bit as they
    were; another seed moves both."""
    def b_state(a_table: str, seed: int = 9) -> np.ndarray:
        s = make_scene(f"""
[scene]
seed = {seed}
[systems.emitter]
[[entities]]
name = "a"
emitter = {{ {a_table}, {BOX} }}
[[entities]]
name = "b"
[entities.emitter]
count = 20
radius = {{ uniform = [0.05, 0.1] }}
velocity_jitter = 0.5
box = {{ min = [2.0, 0.0, 0.0], max = [3.0, 1.0, 1.0] }}
""")
        blk = s.component("b", ParticleBlock)
        return np.concatenate([blk.position[:20].ravel(), blk.velocity[:20].ravel(), blk.radius[:20]])

    base = b_state("count = 30")
    for a_table in ("count = 30, restitution = { uniform = [0.1, 0.2] }",
                    "count = 30, friction = { uniform = [0.1, 0.9] }", "count = 30, velocity_jitter = 0.1",
                    "count = 30, radius = { uniform = [0.05, 0.1] }", "count = 31"):
        np.testing.assert_array_equal(b_state(a_table), base, err_msg=a_table)
    assert not np.array_equal(b_state("count = 30", seed=10), base)


def test_a_polygon_of_too_many_corners_is_refused(make_scene):
    from engine.emitter_table import MAX_POLYGON_CORNERS

    angles = np.linspace(0.0, 2 * math.pi, MAX_POLYGON_CORNERS + 1, endpoint=False)
    circle = np.round(np.stack([np.cos(angles), np.sin(angles)], axis=1), 12).tolist()
    with pytest.raises(SceneError, match=r"emitter\.polygon: 10,001 corners, more than the 10,000 a region may have"):
        _emitter_scene(make_scene, f"count = 5, polygon = {circle}")


def test_a_lattice_spacing_tiny_for_the_height_alone_is_not_called_too_many_sites_a_layer(make_scene):
    """A region 1e9 m tall and a spacing of 2e-300 m: the layer count overflows a float, but one layer
    holds a single site, so the lattice is made (at most count layers): the scene fails on the
    particles' mass (some 1e-900 kg: 0 in floats), not on the layer size."""
    with pytest.raises(SceneError) as err:
        _emitter_scene(make_scene, "count = 5, layout = 'lattice', radius = 1e-300, "
                                   "box = { min = [0.0, 0.0, 0.0], max = [0.0, 1e9, 0.0] }")
    assert "far too small" not in str(err.value)
    assert "emitter.density: density and radius give a mass of 0 kg" in str(err.value)


def test_the_emitter_streams_are_not_those_a_plugin_spawns_from_the_scene_generator():
    """numpy's Generator.spawn(k) hands out SeedSequence(seed, spawn_key=(i,)): the emitters' keys
    have a first word of their own, so a plugin spawning streams from scene.rng shares none."""
    from engine.emitter_table import emitter_rng

    theirs = [g.random(8) for g in np.random.default_rng(9).spawn(3)]
    for index in range(3):
        mine = emitter_rng(9, index).random(8)
        assert not any(np.array_equal(mine, other) for other in theirs)


@pytest.mark.parametrize(("jitter", "expected"), [("follower_jitter = 0.0", 0.0), ("follower_jitter = 0.5", 0.5),
                                                  ("", 3 * 0.02)])
def test_followers_scatter_as_the_emitter_says_zero_included(make_scene, jitter, expected):
    """The interpolate system draws an emitter's followers within its ``follower_jitter`` metres,
    an explicit 0 too (all on the flake), and 3 mean radii when the file leaves it out."""
    table = "count = 5, " + BOX + ", radius = 0.02, followers = 4" + (", " + jitter if jitter else "")
    s = _emitter_scene(make_scene, table, extra="[systems.interpolate]\njitter = 2.5")
    interp = next(e.system for e in s.schedule.entries if e.name == "interpolate")
    k, metres, radii = interp.block_followers(s.component("e", ParticleBlock))
    assert k == 4 and metres == pytest.approx(expected) and radii == 0.0


def test_an_emitter_made_in_code_without_a_scatter_uses_the_interpolate_systems(make_scene):
    s = _emitter_scene(make_scene, "count = 5, " + BOX + ", radius = 0.02, followers = 4",
                       extra="[systems.interpolate]\njitter = 2.5")
    s.component("e", Emitter).follower_jitter = None
    interp = next(e.system for e in s.schedule.entries if e.name == "interpolate")
    assert interp.block_followers(s.component("e", ParticleBlock)) == (4, 0.0, 2.5)


def test_a_buried_placed_particle_beside_an_emitter_is_said_at_its_own_table(make_scene):
    """A block with a particles table and an emitter: a placed particle under the ground is the
    particles table's position (it used to be blamed on the emitter, with the emitter's advice), and
    an emitted one under it the emitter's."""
    body = """
[systems.gravity]
[systems.integrate]
[systems.terrain]
[systems.emitter]
[[entities]]
name = "all"
particles = {{ position = [[0.0, {y}, 0.0]], capacity = 20 }}
emitter = {{ count = 10, box = {{ min = [0.0, {lo}, 0.0], max = [1.0, {hi}, 1.0] }}, rate = 100.0 }}
[[entities]]
name = "t"
terrain = {{ function = "flat" }}
"""
    with pytest.raises(SceneError) as err:
        make_scene(body.format(y=-5.0, lo=1.0, hi=2.0))
    (problem,) = err.value.problems
    assert problem.key == "entities[0].particles.position" and problem.message.startswith("1 particles start")
    assert "on_terrain" not in problem.message
    with pytest.raises(SceneError) as err:
        make_scene(body.format(y=1.0, lo=-3.0, hi=-1.0))
    (problem,) = err.value.problems
    assert problem.key == "entities[0].emitter" and problem.message.startswith("10 particles start")


@pytest.mark.parametrize("table", ["mass = { lognormal = [1e-19, 1.0] }", "density = { uniform = [1e-18, 1.0] }"])
def test_masses_an_emitter_may_draw_out_of_bounds_are_refused_whatever_the_seed(make_scene, table):
    """The bounds on mass (1e-20 .. 1e15 kg) are judged on the whole range the distributions can draw
    (a lognormal to 4 sigma: 1e-19 e^-4 = 1.8e-21 kg), so the scene is refused for every seed; it used to
    be refused only for the seeds whose draws fell below, and a larger count made it invalid."""
    for seed in range(6):
        with pytest.raises(SceneError) as err:
            make_scene(f"""
[scene]
seed = {seed}
[systems.gravity]
[systems.integrate]
[[entities]]
name = "snow"
emitter = {{ count = 10, box = {{ min = [0.0, 0.0, 0.0], max = [10.0, 10.0, 10.0] }}, radius = 0.1, {table} }}
""")
        (problem,) = err.value.problems
        assert problem.key == f"entities[0].emitter.{table.split()[0]}" and "whole range" in problem.message
