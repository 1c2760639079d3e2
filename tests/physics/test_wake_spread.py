"""A wake spreads through touching sleepers within its substep (systems/wake_spread.py).

Independent answers: momentum is conserved when a ball hits a row of sleepers (a sleeper left
immovable behind the woken one would take momentum out of the system), the same scene with
nobody asleep gives the same velocities, the woken layers are counted along a row, and the
kernel's woken set and pairs equal a brute-force breadth-first search over every pair.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from components.particles import ParticleBlock
from systems.wake_spread import spread_wake

ROW = """
[scene]
dt = 0.01
threads = {threads}
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
wake_depth = {depth}
{sleep}
[[entities]]
name = "b"
particles = {{ position = {position}, radius = 0.1, restitution = {e}, friction = 0.0 }}
"""


def _row(make_scene, length, *, e=0.0, depth=3, sleep=True, threads=1, name="row.toml"):
    """``length`` touching balls along x from 0 (no gravity, no ground) and a ball 0.5 m to their
    left; after 0.6 s at rest the row sleeps (with ``sleep``), and the ball is sent at 2 m/s."""
    position = [[0.2 * k, 0.0, 0.0] for k in range(length)] + [[-0.5, 0.0, 0.0]]
    scene = make_scene(ROW.format(threads=threads, depth=depth, sleep="[systems.sleep]" if sleep else "",
                                  position=position, e=e), name=name)
    block = scene.component("b", ParticleBlock)
    scene.step(60)
    assert block.asleep[:length].all() == sleep
    block.velocity[length] = [2.0, 0.0, 0.0]
    block.asleep[length], block.rest_time[length] = False, 0.0
    return scene, block


@pytest.mark.parametrize("e", [0.0, 1.0])
def test_a_ball_hitting_a_sleeping_row_moves_it_as_if_it_were_awake(make_scene, e):
    """Four touching sleepers, hit end on: the wake reaches all four in the substep of the hit, so
    momentum is conserved (it was lost to the still sleepers behind the first: the ball came
    back at 1.94 m/s with e = 1) and the velocities are those of the same row awake."""
    runs = []
    for sleep in (True, False):
        scene, block = _row(make_scene, 4, e=e, sleep=sleep, name=f"row{sleep}.toml")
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
    """Brute force: layers by distance in the graph of touching movable sleepers, then every pair."""
    n = x.shape[0]
    d2 = ((x[:, None, :] - x[None, :, :]) ** 2).sum(axis=2)
    touch = d2 < (r[:, None] + r[None, :] + margin) ** 2
    layer = np.where(slept & ~asleep, 0, -1)
    for k in range(depth):
        frontier = layer == k
        reached = touch[frontier].any(axis=0) & slept & (layer < 0) & (w > 0.0)
        layer[reached] = k + 1
    woken = layer >= 0
    i, j = np.triu_indices(n, k=1)
    both = woken[i] & woken[j]
    cut = r[i] + r[j] + margin + np.where(both, 0.0, wake_margin)
    keep = slept[i] & slept[j] & (woken[i] | woken[j]) & (d2[i, j] < cut * cut)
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


def test_spread_wake_skips_non_finite_positions():
    """A sleeper with a NaN centre is neither woken nor paired (the guard reports it)."""
    x = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [np.nan, 0.0, 0.0]])
    r = np.full(3, 0.1)
    slept = np.ones(3, dtype=bool)
    asleep = np.array([False, True, True])
    pi, pj, count = spread_wake(x, r, np.ones(3), asleep, np.zeros(3), slept, 3, 0.005, 0.05)
    assert count == 1 and asleep.tolist() == [False, False, True]
    assert list(zip(pi.tolist(), pj.tolist(), strict=True)) == [(0, 1)]
