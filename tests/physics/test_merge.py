"""Merging conserves mass, momentum and volume, and lands at the centre of mass.

Independent answers: the totals before the merge (sum m, sum m v, sum r^3) and
the closed forms r = (r1^3 + r2^3)^(1/3), x = (m1 x1 + m2 x2)/(m1 + m2).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

MERGE_SCENE = """
[scene]
gravity = [0.0, 0.0, 0.0]
[systems.merge]
speed = {speed}
{extra}
[[entities]]
name = "a"
[entities.particles]
position = {pa}
velocity = {va}
radius = {ra}
mass = {ma}
{more}
"""


def _scene(make_scene, pa, va, ra, ma, speed=0.5, extra="", more=""):
    return make_scene(MERGE_SCENE.format(pa=pa, va=va, ra=ra, ma=ma, speed=speed, extra=extra, more=more))


def test_two_slow_touching_particles_become_one(make_scene):
    scene = _scene(make_scene, [[0.0, 0.0, 0.0], [0.25, 0.0, 0.0]], [[0.1, 0.0, 0.0], [0.0, 0.2, 0.0]],
                   [0.15, 0.12], [2.0, 1.0])
    ids = scene.snapshot()["id"]
    scene.step()
    b = scene.blocks()[0]
    assert b.count == 1 and b.killed == {"merged": 1}
    assert b.id[0] == ids[0]  # the heavier one survives, with its id
    assert b.mass[0] == 3.0 and b.inv_mass[0] == pytest.approx(1 / 3.0, rel=1e-15)
    np.testing.assert_allclose(b.velocity[0], [0.2 / 3, 0.2 / 3, 0.0], rtol=1e-15)
    np.testing.assert_allclose(b.position[0], [0.25 / 3, 0.0, 0.0], rtol=1e-15)
    assert b.radius[0] == pytest.approx((0.15**3 + 0.12**3) ** (1 / 3), rel=1e-15)


def test_merged_coefficients_are_mass_weighted_means(make_scene):
    scene = _scene(make_scene, [[0.0, 0.0, 0.0], [0.25, 0.0, 0.0]], [[0.0, 0.0, 0.0]], [0.15, 0.12], [2.0, 1.0],
                   more="restitution = [0.2, 0.5]\nfriction = [0.3, 0.9]\ndrag = [1.0, 4.0]")
    scene.step()
    b = scene.blocks()[0]
    assert b.count == 1
    # (m1 c1 + m2 c2) / (m1 + m2) with m = (2, 1)
    assert b.restitution[0] == pytest.approx((2 * 0.2 + 0.5) / 3, rel=1e-15)
    assert b.friction[0] == pytest.approx((2 * 0.3 + 0.9) / 3, rel=1e-15)
    assert b.drag[0] == pytest.approx((2 * 1.0 + 4.0) / 3, rel=1e-15)


def test_fast_or_separated_particles_do_not_merge(make_scene):
    scene = _scene(make_scene, [[0.0, 0.0, 0.0], [0.25, 0.0, 0.0], [5.0, 0.0, 0.0], [5.35, 0.0, 0.0]],
                   [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
                   0.15, 1.0)
    scene.step()
    assert scene.blocks()[0].count == 4


def test_max_radius_stops_growth(make_scene):
    scene = _scene(make_scene, [[0.0, 0.0, 0.0], [0.25, 0.0, 0.0]], [[0.0, 0.0, 0.0]], 0.15, 1.0,
                   extra="max_radius = 0.18")
    scene.step()
    assert scene.blocks()[0].count == 2


def test_max_radius_set_while_the_scene_runs_acts_in_the_next_substep(make_scene):
    """Two r = 0.15 spheres would merge into r = 0.189; a max_radius of 0.18 given to the running
    system stops it, as one given in the file does."""
    scene = _scene(make_scene, [[0.0, 0.0, 0.0], [0.25, 0.0, 0.0]], [[0.0, 0.0, 0.0]], 0.15, 1.0)
    merge = next(e.system for e in scene.schedule.fixed if e.name == "merge")
    merge.max_radius = 0.18
    scene.step()
    assert scene.blocks()[0].count == 2 and merge.limit == 0.18
    merge.max_radius = float("inf")
    scene.step()
    assert scene.blocks()[0].count == 1


def test_merge_across_blocks(make_scene):
    text = MERGE_SCENE.format(pa=[[0.0, 0.0, 0.0]], va=[[1.0, 0.0, 0.0]], ra=0.1, ma=1.0, speed=2.0, extra="",
                              more="") + """
[[entities]]
name = "b"
[entities.particles]
position = [[0.15, 0.0, 0.0], [3.0, 0.0, 0.0]]
radius = 0.1
mass = 4.0
"""
    scene = make_scene(text)
    scene.step()
    a, b = scene.blocks()
    assert (a.count, b.count) == (0, 2)  # the 4 kg particle of block b absorbed block a's
    assert b.mass[0] == 5.0
    np.testing.assert_allclose(b.velocity[0], [0.2, 0.0, 0.0], rtol=1e-15)
    assert a.killed == {"merged": 1}


@settings(max_examples=25, deadline=None)
@given(n=st.integers(2, 60), seed=st.integers(0, 2**31))
def test_random_clusters_conserve_mass_momentum_and_volume(n, seed):
    from engine import Scene

    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 1.2, (n, 3))
    v = rng.normal(0, 0.3, (n, 3))
    r = rng.uniform(0.1, 0.3, n)
    m = rng.uniform(0.1, 10.0, n)
    text = MERGE_SCENE.format(pa=x.tolist(), va=v.tolist(), ra=r.tolist(), ma=m.tolist(), speed=0.6, extra="",
                              more="")
    with Scene.from_toml(text) as scene:
        scene.step(3)
        b = scene.blocks()[0]
        _check_totals(b, x, v, r, m)


def test_a_dense_cluster_merges_down():
    from engine import Scene

    rng = np.random.default_rng(0)
    n = 80
    x = rng.uniform(0, 1.0, (n, 3))
    v = rng.normal(0, 0.1, (n, 3))
    r = np.full(n, 0.2)
    m = rng.uniform(0.1, 10.0, n)
    text = MERGE_SCENE.format(pa=x.tolist(), va=v.tolist(), ra=r.tolist(), ma=m.tolist(), speed=1.0, extra="",
                              more="")
    with Scene.from_toml(text) as scene:
        scene.step(1)
        b = scene.blocks()[0]
        assert b.count <= n // 2 + 5  # nearly every particle found a partner in one substep
        scene.step(10)
        assert b.count < 10
        _check_totals(b, x, v, r, m)


def _check_totals(b, x, v, r, m):
    n = x.shape[0]
    k = b.count
    assert b.killed.get("merged", 0) == n - k
    assert b.mass[:k].sum() == pytest.approx(m.sum(), rel=1e-13)
    np.testing.assert_allclose(b.mass[:k] @ b.velocity[:k], m @ v, rtol=0, atol=1e-12 * np.abs(m[:, None] * v).sum())
    assert (b.radius[:k] ** 3).sum() == pytest.approx((r**3).sum(), rel=1e-12)
    # the centre of mass did not move (no integration here)
    np.testing.assert_allclose(b.mass[:k] @ b.position[:k] / m.sum(), m @ x / m.sum(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.inv_mass[:k], 1.0 / b.mass[:k], rtol=1e-15)
    assert len(set(b.id[:k].tolist())) == k


def test_immovable_particles_never_merge(make_scene):
    scene = _scene(make_scene, [[0.0, 0.0, 0.0], [0.25, 0.0, 0.0]], [[0.0, 0.0, 0.0]], 0.15, 1.0)
    scene.blocks()[0].inv_mass[0] = 0.0
    scene.step()
    assert scene.blocks()[0].count == 2


def test_merges_never_grow_a_particle_past_the_terrain_cell(make_scene):
    """The terrain contact needs radius <= cell: merge must respect it even with max_radius unset."""
    rows = ", ".join(f"[{0.2 * (i % 10) - 1.0:.1f}, 0.12, {0.2 * (i // 10) - 1.0:.1f}]" for i in range(100))
    s = make_scene(f"""
[systems.gravity]
[systems.integrate]
[systems.merge]
speed = 3.0
[systems.broadphase]
[systems.narrowphase]
[systems.terrain]
[[entities]]
name = "ground"
terrain = {{ function = "flat", size = [4.0, 4.0], cell = 0.25 }}
[[entities]]
name = "snow"
particles = {{ position = [{rows}], radius = 0.1, restitution = 0.0 }}
""")
    s.step(120)
    snap = s.snapshot()
    assert snap["radius"].max() <= 0.25
    assert s.blocks()[0].killed.get("merged", 0) > 0  # merging did happen


def test_a_merge_on_the_ground_lifts_the_merged_sphere_by_its_growth(make_scene):
    """Two equal spheres side by side on flat ground (centres at height r) merge into one of radius
    2^(1/3) r at their centre of mass, which the terrain lifts onto the ground: potential energy rises
    by exactly m g (2^(1/3) - 1) r, no more (no kinetic energy is made), as the docstring says."""
    import math

    r, density, g = 0.1, 400.0, 9.81
    s = make_scene(f"""
[scene]
dt = 0.01
[systems.gravity]
[systems.integrate]
[systems.merge]
speed = 0.3
[systems.broadphase]
[systems.narrowphase]
[systems.terrain]
[[entities]]
name = "ground"
terrain = {{ function = "flat", size = [10.0, 10.0], cell = 0.5 }}
[[entities]]
name = "pair"
particles = {{ position = [[0.0, {r}, 0.0], [0.199, {r}, 0.0]], radius = {r}, density = {density}, restitution = 0.0 }}
""")
    k0, u0 = s.energy()
    s.step(20)
    snap = s.snapshot()
    assert snap["id"].shape == (1,)
    m = 2 * density * 4 / 3 * math.pi * r**3
    k, u = s.energy()
    assert snap["position"][0, 1] == pytest.approx(2 ** (1 / 3) * r, abs=1e-3)  # resting on the ground
    assert k == pytest.approx(0.0, abs=1e-9)
    assert (k + u) - (k0 + u0) == pytest.approx(m * g * (2 ** (1 / 3) - 1) * r, rel=2e-2)


def _meeting(make_scene, closing, gap=0.01, speed=0.5):
    """Two flakes in the air (no gravity) approaching head-on at ``closing`` m/s, ``gap`` m apart, with the
    contacts on (broadphase and narrowphase: a slow approach is held a hair short of touching)."""
    return make_scene(f"""
[scene]
dt = 0.01
gravity = [0.0, 0.0, 0.0]
[systems.integrate]
[systems.merge]
speed = {speed}
[systems.broadphase]
[systems.narrowphase]
[[entities]]
name = "f"
[entities.particles]
position = [[0.0, 5.0, 0.0], [{0.2 + gap}, 5.0, 0.0]]
velocity = [[{closing / 2}, 0.0, 0.0], [{-closing / 2}, 0.0, 0.0]]
radius = 0.1
mass = 1.0
restitution = 0.0
""")


@pytest.mark.parametrize("closing", [0.05, 0.2, 0.45])
def test_flakes_meeting_slower_than_the_threshold_merge_with_the_contacts_on(make_scene, closing):
    """Below the narrowphase's restitution threshold a speculative contact stops the approach just short
    of touching; the flakes still met, slower than ``speed``, so they become one, at rest (momentum 0)."""
    s = _meeting(make_scene, closing)
    s.step(int(0.01 / closing / 0.01) + 20)
    b = s.blocks()[0]
    assert b.count == 1 and b.killed == {"merged": 1}
    np.testing.assert_allclose(b.velocity[0], 0.0, atol=1e-15)
    assert b.mass[0] == 2.0 and b.radius[0] == pytest.approx(2 ** (1 / 3) * 0.1, rel=1e-15)


def test_flakes_parting_within_the_margin_do_not_merge(make_scene):
    """A pair a millimetre apart (inside the broadphase's 5 mm margin) moving apart slowly did not meet."""
    s = _meeting(make_scene, -0.1, gap=0.001)
    s.step(10)
    assert s.blocks()[0].count == 2


def test_a_merge_wakes_the_sleepers_its_survivor_held_up(make_scene):
    """A (1 kg) on the ground, B (1.1 kg) on A, C asleep on B. B absorbs A and moves to their centre of
    mass, 0.15 m under C: C, held up by B before, must wake and fall onto it (not hang where B used to
    be), and, meeting it at rest, merge too: one sphere of radius 3^(1/3) r resting on the ground."""
    r = 0.1
    s = make_scene(f"""
[scene]
dt = 0.01
[systems.gravity]
[systems.integrate]
[systems.merge]
speed = 0.3
[systems.broadphase]
[systems.narrowphase]
[systems.terrain]
[systems.sleep]
[[entities]]
name = "ground"
terrain = {{ function = "flat", size = [10.0, 10.0], cell = 0.5 }}
[[entities]]
name = "stack"
[entities.particles]
position = [[0.0, 0.0999, 0.0], [0.0, 0.2998, 0.0], [0.0, 0.4997, 0.0]]
radius = {r}
mass = [1.0, 1.1, 1.0]
restitution = 0.0
""")
    b = s.blocks()[0]
    b.asleep[2] = True  # C asleep from the start (an awake stack would merge before it slept)
    s.step(300)
    assert b.count == 1 and b.killed == {"merged": 2}, "C came down onto the merged sphere"
    assert b.radius[0] == pytest.approx(3 ** (1 / 3) * r, rel=1e-12)
    assert b.position[0, 1] == pytest.approx(3 ** (1 / 3) * r, abs=1e-3)  # on the ground
    assert b.mass[0] == pytest.approx(3.1, rel=1e-15)


def test_flakes_side_by_side_or_in_a_lattice_do_not_touch_and_do_not_merge(make_scene):
    """A 4 x 4 x 4 lattice at the default spacing (2.04 r: gaps of 0.04 r, inside the broadphase's margin)
    falling freely: nothing approaches anything, so nothing touches and nothing merges."""
    s = make_scene("""
[scene]
dt = 0.01
[systems.emitter]
[systems.gravity]
[systems.integrate]
[systems.merge]
[systems.broadphase]
[systems.narrowphase]
[[entities]]
name = "e"
emitter = { count = 64, layout = "lattice", radius = 0.1, box = { min = [0.0, 50.0, 0.0], max = [1.0, 51.0, 1.0] } }
""")
    s.step(10)
    assert s.blocks()[0].count == 64


def _choose_by_hand(pi, pj, x, v, m, w, r, speed, max_radius, h):
    """The merge rule written out one pair at a time, from the docs: in pair order, a pair of two
    movable particles that neither an earlier merge used, closing slower than ``speed``, overlapping or
    closing its gap within h, whose merged volume stays within max_radius, merges; the heavier survives
    (the first on a tie)."""
    used, out = set(), []
    for i, j in zip(pi.tolist(), pj.tolist(), strict=True):
        if i in used or j in used or w[i] == 0.0 or w[j] == 0.0:
            continue
        u = v[j] - v[i]
        if float(u @ u) >= speed * speed:
            continue
        d = x[j] - x[i]
        dist = float(np.sqrt(d @ d))
        if dist >= r[i] + r[j]:
            closing = -float(u @ d) / dist
            if not closing * h * (1.0 + 1e-9) + 1e-12 >= dist - (r[i] + r[j]):
                continue
        if r[i] ** 3 + r[j] ** 3 > max_radius**3:
            continue
        used |= {i, j}
        out.append((j, i) if m[j] > m[i] else (i, j))
    return out


@pytest.mark.parametrize("seed", range(6))
def test_the_merge_choice_kernel_matches_the_rule_written_out_pair_by_pair(seed):
    """choose_merges against a pure-Python statement of its rule, on random clouds with shared particles,
    immovable ones, fast pairs, gaps that close and gaps that do not, and a radius cap."""
    from systems.merge import choose_merges

    rng = np.random.default_rng(seed)
    n = 60
    x = rng.uniform(0.0, 1.5, (n, 3))
    v = rng.normal(0.0, 0.4, (n, 3))
    r = rng.uniform(0.05, 0.25, n)
    m = rng.uniform(0.5, 2.0, n)
    m[rng.random(n) < 0.1] = 1.0  # ties
    w = np.where(rng.random(n) < 0.15, 0.0, 1.0 / m)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)
             if np.linalg.norm(x[j] - x[i]) < r[i] + r[j] + 0.05]
    pairs = [pairs[k] for k in rng.permutation(len(pairs))]
    pi = np.array([p[0] for p in pairs], dtype=np.int32)
    pj = np.array([p[1] for p in pairs], dtype=np.int32)
    speed, max_radius, h = 0.5, 0.3, 1 / 60
    used = np.zeros(n, dtype=np.bool_)
    survivor = np.zeros(len(pairs), dtype=np.int64)
    absorbed = np.zeros(len(pairs), dtype=np.int64)
    k = choose_merges(pi, pj, x, v, m, w, r, speed, max_radius, used, survivor, absorbed, h)
    want = _choose_by_hand(pi, pj, x, v, m, w, r, speed, max_radius, h)
    assert list(zip(survivor[:k].tolist(), absorbed[:k].tolist(), strict=True)) == want
    assert len(want) >= 3 and not used.any()  # (the scratch flags are left clean)
