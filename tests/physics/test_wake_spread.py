"""A wake spreads through touching sleepers within its substep (systems/wake_spread.py).

Independent answers: momentum is conserved when a ball hits a row of sleepers (a sleeper left
immovable behind the woken one would take momentum out of the system), the same scene with
nobody asleep gives the same velocities, the woken layers are counted along a row, and the
kernel's woken set and pairs equal a brute-force breadth-first search over every pair.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tests_support import scene_toml

from components.particles import ParticleBlock
from engine.errors import SceneError
from systems.wake_spread import spread_wake

PILE = Path(__file__).resolve().parents[2] / "scenes" / "pile.toml"

def _row_toml(threads: int, depth: int | None, sleep: bool, position: list, e: float) -> str:
    """No gravity, no ground: the row and the ball, the narrowphase keeping the sleepers' impulses
    with ``wake_depth`` = ``depth`` (None: the narrowphase's defaults)."""
    narrowphase = {} if depth is None else {"keep_sleeping": True, "wake_depth": depth}
    systems = {"integrate": {}, "broadphase": {}, "narrowphase": narrowphase}
    if sleep:
        systems["sleep"] = {}
    return scene_toml(systems, f'name = "b"\nparticles = {{ position = {position}, radius = 0.1, restitution = {e}, '
                      'friction = 0.0 }', dt=0.01, threads=threads)


def _row(make_scene, length, *, e=0.0, depth: int | None = 3, sleep=True, threads=1, name="row.toml"):
    """``length`` touching balls along x from 0 (no gravity, no ground) and a ball 0.5 m to their
    left; after 0.6 s at rest the row sleeps (with ``sleep``), and the ball is sent at 2 m/s."""
    position = [[0.2 * k, 0.0, 0.0] for k in range(length)] + [[-0.5, 0.0, 0.0]]
    scene = make_scene(_row_toml(threads, depth, sleep, position, e), name=name)
    block = scene.component("b", ParticleBlock)
    scene.step(60)
    assert block.asleep[:length].all() == sleep
    block.velocity[length] = [2.0, 0.0, 0.0]
    block.asleep[length], block.rest_time[length] = False, 0.0
    return scene, block


@pytest.mark.parametrize("depth", [3, None])
@pytest.mark.parametrize("e", [0.0, 1.0])
def test_a_ball_hitting_a_sleeping_row_moves_it_as_if_it_were_awake(make_scene, e, depth):
    """Four touching sleepers, hit end on: the wake reaches all four in the substep of the hit, so
    momentum is conserved (it was lost to the still sleepers behind the first: the ball came
    back at 1.94 m/s with e = 1) and the velocities are those of the same row awake. So with the
    narrowphase's defaults too (depth None: keep_sleeping is on by default)."""
    runs = []
    for sleep in (True, False):
        scene, block = _row(make_scene, 4, e=e, depth=depth, sleep=sleep, name=f"row{sleep}.toml")
        p0 = float(block.mass[:5] @ block.velocity[:5, 0])
        scene.step(25)  # (contact after 0.2 m: 10 steps)
        assert float(block.mass[:5] @ block.velocity[:5, 0]) == pytest.approx(p0, rel=1e-12)
        runs.append(block.velocity[:5].copy())
    assert runs[0][:4, 0].min() > 0.3  # (the row is under way)
    np.testing.assert_allclose(runs[0], runs[1], rtol=0, atol=1e-12)


@pytest.mark.parametrize("depth", [0, 1, 3])
def test_a_wake_reaches_wake_depth_layers_in_its_substep(make_scene, depth):
    """Eight touching sleepers: in the substep of the hit the first one wakes and, through the row's
    contacts, ``wake_depth`` more; the rest stay asleep until the woken ones move against them."""
    scene, block = _row(make_scene, 8, depth=depth)
    for _ in range(20):
        scene.step(1)
        if not block.asleep[:8].all():
            break
    woken = ~block.asleep[:8]
    assert woken.tolist() == [k <= depth for k in range(8)]


def test_the_wake_spreads_with_the_same_bits_for_any_thread_count(make_scene, monkeypatch):
    """The spread pairs join the contacts solved after both halves; forced parallel kernels give
    the same bits as the serial ones."""
    import systems.broadphase as bp
    import systems.narrowphase as nph

    monkeypatch.setattr(nph, "PARALLEL_MIN", 0)
    monkeypatch.setattr(bp, "PARALLEL_MIN", 0)
    states = []
    for threads in (1, 2):
        scene, block = _row(make_scene, 8, e=0.5, threads=threads, name=f"threads{threads}.toml")
        scene.step(40)
        states.append(np.concatenate([block.position.ravel(), block.velocity.ravel()]))
    np.testing.assert_array_equal(states[0], states[1])


def _reference(x, r, w, asleep, slept, depth, margin, wake_margin):
    """Brute force: the distance of every pair in reach (sorted along x, a block of rows is compared
    with every particle whose x is within the widest cutoff of the block's), layers by distance in the
    graph of touching movable sleepers, then the pairs."""
    n = x.shape[0]
    widest = 2.0 * r.max() + margin + wake_margin
    order = np.argsort(x[:, 0], kind="stable")
    xs = x[order, 0]
    i_all, j_all, d2_all = [], [], []
    for a in range(0, n, 256):
        rows = order[a : a + 256]
        lo, hi = np.searchsorted(xs, [xs[a] - widest, xs[min(a + 256, n) - 1] + widest], side="left")
        cols = order[lo : hi + 1] if hi < n else order[lo:]
        d2 = ((x[rows, None, :] - x[None, cols, :]) ** 2).sum(axis=2)
        ri, ci = np.nonzero(d2 < widest * widest)
        i, j = rows[ri], cols[ci]
        upper = j > i
        i_all.append(i[upper])
        j_all.append(j[upper])
        d2_all.append(d2[ri[upper], ci[upper]])
    i, j, d2 = np.concatenate(i_all), np.concatenate(j_all), np.concatenate(d2_all)
    sleepers = slept[i] & slept[j]
    touch = sleepers & (d2 < (r[i] + r[j] + margin) ** 2)
    layer = np.where(slept & ~asleep, 0, -1)
    for k in range(depth):
        reached = np.zeros(n, dtype=bool)
        reached[j[touch & (layer[i] == k)]] = True
        reached[i[touch & (layer[j] == k)]] = True
        reached &= slept & (layer < 0) & (w > 0.0)
        layer[reached] = k + 1
    woken = layer >= 0
    both = woken[i] & woken[j]
    cut = r[i] + r[j] + margin + np.where(both, 0.0, wake_margin)
    keep = sleepers & (woken[i] | woken[j]) & (d2 < cut * cut)
    return woken, {(int(a), int(b)) for a, b in zip(i[keep], j[keep], strict=True)}


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 80), spread=st.floats(0.5, 4.0),
       depth=st.integers(0, 4), margin=st.sampled_from([0.0, 0.005, 0.1]),
       wake_margin=st.sampled_from([0.0, 0.05, 0.3]))
def test_spread_wake_equals_brute_force(seed, n, spread, depth, margin, wake_margin):
    """Random clusters of sleepers (some immovable), a few of them woken: the woken set and the pairs
    equal the brute-force search."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-spread, spread, size=(n, 3)) + rng.choice([0.0, 50.0], size=(n, 1))
    r = rng.uniform(0.1, 0.4, size=n)
    w = np.where(rng.random(n) < 0.15, 0.0, rng.uniform(0.5, 2.0, size=n))
    slept = rng.random(n) < 0.8
    asleep = slept.copy()
    seeds = slept & (w > 0.0) & (rng.random(n) < 0.15)
    asleep[seeds] = False
    rest_time = np.full(n, 0.3)
    woken, pairs = _reference(x, r, w, asleep, slept, depth, margin, wake_margin)
    before = asleep.copy()
    pi, pj, count = spread_wake(x, r, w, asleep, rest_time, slept, depth, margin, wake_margin)
    assert (~asleep & slept).tolist() == woken.tolist()
    assert count == int(woken.sum() - seeds.sum())
    assert (rest_time[before & ~asleep] == 0.0).all() and (rest_time[asleep | ~slept] == 0.3).all()
    found = list(zip(pi.tolist(), pj.tolist(), strict=True))
    assert len(found) == len(set(found))  # each pair once
    assert set(found) == pairs
    assert all(a < b for a, b in found)


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), depth=st.integers(1, 3), seeds=st.integers(1, 3),
       gap=st.sampled_from([0.0, 0.004, 0.02]))
def test_spread_wake_in_a_large_deposit_equals_brute_force(seed, depth, seeds, gap):
    """A deposit of 9,216 sleepers in a jittered lattice (touching, or within the margin, or apart),
    one to three of them woken: few enough marks that only the sleepers near the seeds are kept and
    gridded (the path a real scene takes), and still the brute-force answer."""
    rng = np.random.default_rng(seed)
    shape = (24, 16, 24)
    n = int(np.prod(shape))
    assert seeds * (2 * depth + 3) ** 3 <= n  # (the seeds' marks: more than n, and every sleeper would be kept)
    r = rng.uniform(0.18, 0.2, size=n)
    grid = np.stack(np.unravel_index(np.arange(n), shape), axis=1).astype(np.float64)
    x = grid * (0.4 + gap) + rng.uniform(-0.002, 0.002, size=(n, 3))
    w = np.where(rng.random(n) < 0.05, 0.0, 1.0)
    slept = np.ones(n, dtype=bool)
    asleep = slept.copy()
    asleep[rng.choice(np.flatnonzero(w > 0.0), size=seeds, replace=False)] = False
    woken, pairs = _reference(x, r, w, asleep, slept, depth, 0.005, 0.05)
    pi, pj, _ = spread_wake(x, r, w, asleep, np.zeros(n), slept, depth, 0.005, 0.05)
    assert (~asleep).tolist() == woken.tolist()
    assert set(zip(pi.tolist(), pj.tolist(), strict=True)) == pairs and len(pi) == len(pairs)


@pytest.mark.parametrize("apart", [3e6, 1e9])
def test_spread_wake_in_a_box_wider_than_its_cell_keys_reach_equals_brute_force(apart):
    """Two touching clusters of sleepers ``apart`` m from each other, one woken in each: the second
    lies beyond the AXIS_CELLS cells counted around the first seed, so its cells along x are clamped
    into the edge one, and the woken set and the pairs are still the brute-force answer."""
    from systems.wake_spread import AXIS_CELLS

    rng = np.random.default_rng(5)
    cluster = np.stack(np.unravel_index(np.arange(64), (4, 4, 4)), axis=1) * 0.39
    x = np.concatenate([cluster, cluster + np.array([apart, 0.0, 0.0])]) + rng.uniform(-0.001, 0.001, size=(128, 3))
    r = np.full(128, 0.2)
    assert apart / (2 * 0.2 + 0.005 + 0.05) > AXIS_CELLS
    asleep = np.ones(128, dtype=bool)
    asleep[[0, 64]] = False
    w, slept = np.ones(128), np.ones(128, dtype=bool)
    woken, pairs = _reference(x, r, w, asleep, slept, 2, 0.005, 0.05)
    pi, pj, _ = spread_wake(x, r, w, asleep, np.zeros(128), slept, 2, 0.005, 0.05)
    assert (~asleep).tolist() == woken.tolist() and 10 < woken.sum() < 128
    assert set(zip(pi.tolist(), pj.tolist(), strict=True)) == pairs and len(pi) == len(pairs)


def test_spread_wake_skips_non_finite_positions():
    """A sleeper with a NaN centre is neither woken nor paired (the guard reports it)."""
    x = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [np.nan, 0.0, 0.0]])
    r = np.full(3, 0.1)
    slept = np.ones(3, dtype=bool)
    asleep = np.array([False, True, True])
    pi, pj, count = spread_wake(x, r, np.ones(3), asleep, np.zeros(3), slept, 3, 0.005, 0.05)
    assert count == 1 and asleep.tolist() == [False, False, True]
    assert list(zip(pi.tolist(), pj.tolist(), strict=True)) == [(0, 1)]


@pytest.mark.parametrize(("keep", "depth"), [(False, None), (True, None), (True, 8), (True, 64)])
def test_a_nudge_on_a_sleeping_heap_does_not_bring_it_down(make_scene, keep, depth):
    """The shipped heap asleep, its top ball sent sideways at 0.3 m/s: with the sleepers' impulses
    kept, the wake spreads (3 layers, or 8, or 64) and the woken layers hold: they fall from rest in
    the substep of the wake as if they had been integrated, so their kept impulses hold their weight
    (woken without that fall, the impulses relaxed away in that substep and the layers sagged after
    it, waking the heap under them: hundreds of balls moved). Without kept impulses (keep_sleeping
    off) the wake does not spread. Either way, in 2 s fewer than 1 % of the balls
    (besides the top one) move by 1 mm, none by 1 cm."""
    text = PILE.read_text()
    assert text.count("[systems.narrowphase]\n") == 1
    text = text.replace("[systems.narrowphase]\n", f"[systems.narrowphase]\nkeep_sleeping = {str(keep).lower()}\n"
                        + ("" if depth is None else f"wake_depth = {depth}\n"))
    scene = make_scene(text, name=f"pile_{keep}_{depth}.toml")
    block = scene.blocks()[0]
    for _ in range(12):
        scene.step(60)
        if block.live("asleep").all():
            break
    assert block.live("asleep").all()
    top = int(np.argmax(block.live("position")[:, 1]))
    block.asleep[top], block.rest_time[top] = False, 0.0
    block.velocity[top] = [0.3, 0.0, 0.0]
    x0 = block.live("position").copy()
    scene.step(round(2.0 / scene.dt))
    moved = np.linalg.norm(block.live("position") - x0, axis=1)
    moved[top] = 0.0
    assert (moved > 1e-3).sum() < 0.01 * moved.shape[0] and moved.max() < 0.01


def _column_toml(position: list) -> str:
    """Balls of radius 0.1 on flat ground under gravity, sleep on, the sleepers' impulses kept."""
    systems = {"gravity": {}, "integrate": {}, "broadphase": {}, "narrowphase": {"keep_sleeping": True},
               "terrain": {}, "sleep": {}}
    return scene_toml(systems, 'name = "ground"\nterrain = { function = "flat", size = [4.0, 4.0], cell = 0.5 }',
                      f'name = "b"\nparticles = {{ position = {position}, radius = 0.1, restitution = 0.0, '
                      'friction = 0.5 }', dt=1.0 / 120.0)


def test_sleepers_the_wake_reaches_in_a_substep_rest_as_if_woken_before_it(make_scene):
    """Four balls stacked on the ground, asleep; the top one pressed down at 0.1 m/s. The wake spreads
    down the column within the substep; the column then goes on as the same column woken by hand
    before the substep (which integrates it as usual): every ball within 0.2 mm of it over the next
    second (the spread's pairs are solved in another order, after the broadphase's). (Woken in the
    substep without falling from rest as integrate would have moved them, the balls got no ground
    row and their kept impulses relaxed away: the column sagged by up to 0.8 mm more.)"""
    heights = []
    for by_hand in (False, True):
        scene = make_scene(_column_toml([[0.0, 0.1 + 0.2 * k, 0.0] for k in range(4)]), name=f"column_{by_hand}.toml")
        block = scene.component("b", ParticleBlock)
        scene.step(240)
        assert block.asleep.all()
        if by_hand:
            block.asleep[:], block.rest_time[:] = False, 0.0
        block.asleep[3], block.rest_time[3] = False, 0.0
        block.velocity[3] = [0.0, -0.1, 0.0]
        scene.step(1)
        assert not block.asleep.any()  # (the spread reached the bottom ball)
        track = [block.position[:, 1].copy()]
        for _ in range(4):
            scene.step(30)
            track.append(block.position[:, 1].copy())
        heights.append(np.array(track))
    np.testing.assert_allclose(heights[0], heights[1], rtol=0, atol=2e-4)


def test_wake_depth_without_keep_sleeping_is_refused(make_scene):
    with pytest.raises(SceneError, match=r"narrowphase\.wake_depth: wake_depth = 2 needs keep_sleeping = true"):
        make_scene("[systems.broadphase]\n[systems.narrowphase]\nkeep_sleeping = false\nwake_depth = 2\n")
    make_scene("[systems.broadphase]\n[systems.narrowphase]\nkeep_sleeping = false\nwake_depth = 0\n",
               name="zero.toml")  # (0 is fine)


def test_spread_wake_of_points_without_margins_finds_nothing():
    """Radius 0 and both margins 0 (only through the API: scenes need radius > 0): no cell size, no
    pair, no error."""
    x = np.zeros((2, 3))
    asleep = np.array([False, True])
    pi, pj, count = spread_wake(x, np.zeros(2), np.ones(2), asleep, np.zeros(2), np.ones(2, dtype=bool), 3, 0.0, 0.0)
    assert (len(pi), len(pj), count) == (0, 0, 0) and asleep.tolist() == [False, True]


@pytest.mark.parametrize("scheme", ["exact", "symplectic-euler", "euler"])
def test_the_fall_given_a_woken_sleeper_is_what_integrate_gives_a_particle_at_rest(scheme):
    """REST_DRIFT (the drift a sleeper woken inside a substep gets, in g h^2) against the integration
    kernels themselves: one substep of each scheme from rest under g moves a particle by it, and
    changes its velocity by g h."""
    from systems.integrate import integrate_euler, integrate_exact
    from systems.narrowphase import REST_DRIFT

    g, h = np.array([0.3, -9.81, 0.2]), 1.0 / 120.0
    x, v, a = np.zeros((1, 3)), np.zeros((1, 3)), g[None, :].copy()
    args = (x, v, a, np.zeros(1), np.zeros(1, dtype=bool), np.ones(1), h)
    if scheme == "exact":
        integrate_exact(*args)
    else:
        integrate_euler(*args, scheme == "symplectic-euler")
    np.testing.assert_allclose(x[0], REST_DRIFT[scheme] * g * h * h, rtol=1e-12, atol=0)
    np.testing.assert_allclose(v[0], g * h, rtol=1e-12)


def test_a_sleeper_woken_while_integrate_is_off_does_not_fall(make_scene):
    """Integrate switched off (a key in the player): nothing integrates, so a sleeper woken by a
    touch gets no fall either (it got g h and kept it: nothing held it up)."""
    systems = {"gravity": {}, "integrate": {}, "broadphase": {}, "narrowphase": {}, "sleep": {}}
    balls = 'name = "b"\nparticles = { position = [[0.0, 0.0, 0.0], [-0.199, 0.0, 0.0]], radius = 0.1, friction = 0.0 }'
    scene = make_scene(scene_toml(systems, balls, dt=0.01))
    block = scene.component("b", ParticleBlock)
    scene.schedule.set_enabled("integrate", False)  # (which wakes every sleeper: put it to sleep after)
    block.asleep[0] = True
    block.velocity[1] = [0.3, 0.0, 0.0]  # (touching the sleeper, inside the wake margin)
    scene.step(1)
    assert not block.asleep[0]
    assert block.velocity[0, 1] == 0.0 and block.position[0, 1] == 0.0


def test_a_plugin_integrator_gives_the_narrowphase_its_gravity_kick(make_scene):
    """The integrate stage run by a plugin (the exact kernel, not lawine's Integrate class): the
    stacked column settles and sleeps exactly as with lawine's own integrator (the narrowphase took
    no integrator for none and left the gravity kick in: the column sank by 4 mm and never slept)."""
    states = []
    for plugin in (False, True):
        text = _column_toml([[0.0, 0.1 + 0.2 * k, 0.0] for k in range(4)])
        if plugin:
            text = text.replace("[systems.integrate]", '[systems.integrate]\nsystem = "probes:PlainIntegrator"')
        scene = make_scene(text, name=f"plugin_{plugin}.toml")
        scene.step(240)
        block = scene.component("b", ParticleBlock)
        states.append((block.asleep.copy(), block.position.copy()))
    assert states[0][0].all() and states[1][0].all()
    np.testing.assert_array_equal(states[0][1], states[1][1])


def test_a_plugin_integrator_that_says_its_scheme_is_taken_at_its_word(make_scene):
    """A plugin integrator stating ``scheme = "symplectic-euler"`` (and integrating so): a column that
    settles, sleeps and is pressed awake again, and a ball bouncing on the ground beside it, go
    exactly as with lawine's Integrate set to that scheme. (Taken for the exact scheme, as before the
    attribute was read, the terrain rebounds the ball from a reconstructed moment of touch and the
    woken fall drifts by g h^2 / 2 instead of g h^2: different bits.)"""
    states = []
    for plugin in (False, True):
        text = _column_toml([[0.0, 0.1 + 0.2 * k, 0.0] for k in range(4)] + [[1.0, 1.0, 1.0]])
        text = text.replace("[systems.integrate]", '[systems.integrate]\nsystem = "probes:EulerIntegrator"' if plugin
                            else '[systems.integrate]\nscheme = "symplectic-euler"')
        text = text.replace("restitution = 0.0", "restitution = 0.6")
        scene = make_scene(text, name=f"euler_{plugin}.toml")
        block = scene.component("b", ParticleBlock)
        scene.step(240)
        assert block.asleep[:4].all()
        block.velocity[3], block.asleep[3], block.rest_time[3] = [0.0, -0.2, 0.0], False, 0.0
        scene.step(30)
        states.append(np.concatenate([block.position.ravel(), block.velocity.ravel()]))
    np.testing.assert_array_equal(states[0], states[1])


def test_a_plugin_integrator_naming_an_unknown_scheme_is_refused(make_scene):
    text = _column_toml([[0.0, 0.1, 0.0]]).replace("[systems.integrate]",
                                                   '[systems.integrate]\nsystem = "probes:OddIntegrator"')
    with pytest.raises(SceneError) as err:
        make_scene(text)
    assert str(err.value).count("systems.integrate: its scheme 'verlet' is not one the contact models know") == 1


def test_the_scheme_comes_from_the_enabled_integrator_that_says_one(make_scene):
    """A helper of the integrate stage that says no scheme is not asked, wherever it is listed; a
    switched-off integrator does not decide; an unknown scheme is refused wherever it is listed."""
    from systems.integrate import integration_scheme

    base = _column_toml([[0.0, 0.1, 0.0]])
    helper_first = base.replace("[systems.integrate]", '[systems.clamp]\nsystem = "probes:SpeedClamp"\n'
                                '[systems.integrate]\nscheme = "euler"')
    scene = make_scene(helper_first, name="helper.toml")
    assert [e.name for e in scene.schedule.order["integrate"]] == ["integrate", "clamp"]
    assert integration_scheme(scene) == "euler"
    assert scene.schedule.by_name["narrowphase"].system._rest_drift == 0.0
    assert not scene.schedule.by_name["terrain"].system.ballistic
    off = base.replace("[systems.integrate]", '[systems.integrate]\nenabled = false\n'
                       '[systems.euler_integrator]\nsystem = "probes:EulerIntegrator"')
    scene = make_scene(off, name="off.toml")
    assert integration_scheme(scene) == "symplectic-euler"
    assert scene.schedule.by_name["narrowphase"].system._rest_drift == 1.0
    late = base.replace("[systems.sleep]", '[systems.sleep]\n[systems.odd]\nsystem = "probes:OddIntegrator"\n'
                        'enabled = false')
    with pytest.raises(SceneError, match=r"systems\.odd: its scheme 'verlet'"):
        make_scene(late, name="late.toml")
