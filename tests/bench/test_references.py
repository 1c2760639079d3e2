"""The two reference implementations: right physics, same trajectories, same surface as lawine's terrain."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from benchmarks.accuracy import collision_velocities
from benchmarks.reference_esper import EsperReference
from benchmarks.reference_python import Heightmap, PythonReference, RefScene


def _scene(pos, vel, radius=0.1, mass=1.0, **kw) -> RefScene:
    pos = np.atleast_2d(np.asarray(pos, dtype=float))
    vel = np.atleast_2d(np.asarray(vel, dtype=float))
    n = pos.shape[0]
    return RefScene(position=pos, velocity=vel, radius=np.broadcast_to(radius, n).astype(float),
                    mass=np.broadcast_to(mass, n).astype(float), **kw)


@pytest.mark.parametrize("impl", [PythonReference, EsperReference])
def test_free_fall_follows_the_discrete_closed_form(impl):
    # semi-implicit Euler from rest: v_n = -g n h, y_n = y0 - g h^2 n (n + 1) / 2
    h, g, steps = 0.01, 9.81, 50
    ref = impl(_scene([[0.0, 100.0, 0.0]], [[0.0, 0.0, 0.0]], dt=h))
    ref.run(steps)
    x, v = ref.state()
    assert math.isclose(v[0, 1], -g * h * steps, rel_tol=1e-12)
    assert math.isclose(x[0, 1], 100.0 - g * h * h * steps * (steps + 1) / 2, rel_tol=1e-12)
    getattr(ref, "close", lambda: None)()


@pytest.mark.parametrize("impl", [PythonReference, EsperReference])
def test_head_on_collision_matches_momentum_and_restitution(impl):
    m1, m2, u1, u2, e = 1.0, 3.0, 2.0, -1.0, 0.7
    sc = _scene([[-0.15, 0.0, 0.0], [0.15, 0.0, 0.0]], [[u1, 0, 0], [u2, 0, 0]], radius=0.1,
                mass=np.array([m1, m2]), dt=0.01, gravity=(0.0, 0.0, 0.0), restitution=e)
    ref = impl(sc)
    ref.run(10)
    _, v = ref.state()
    v1, v2 = collision_velocities(m1, m2, u1, u2, e)
    assert v[:, 0] == pytest.approx([v1, v2], abs=1e-12)
    getattr(ref, "close", lambda: None)()


def test_ground_reflection_keeps_e_of_the_normal_speed():
    hm = Heightmap(np.zeros((3, 3)), -10.0, -10.0, 10.0)
    e = 0.5
    sc = _scene([[0.0, 0.1005, 0.0]], [[0.0, -2.0, 0.0]], radius=0.1, dt=0.001,
                gravity=(0.0, 0.0, 0.0), restitution=e, friction=0.0, heightmap=hm)
    ref = PythonReference(sc)
    ref.run(2)
    x, v = ref.state()
    assert v[0, 1] == pytest.approx(e * 2.0, rel=1e-12)
    assert x[0, 1] >= 0.1


def test_isolated_touching_pairs_are_all_found():
    # pairs far apart from each other, each overlapping, straddling voxel borders on purpose
    rng = np.random.default_rng(1)
    pos, k = [], 0
    for cx, cy, cz in itertools.product(range(4), range(3), range(3)):
        base = np.array([cx, cy, cz], dtype=float) * 5.0 + rng.uniform(-0.2, 0.2, 3)
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        pos += [base, base + 0.15 * direction]
        k += 1
    sc = _scene(np.array(pos), np.zeros((2 * k, 3)), radius=0.1, dt=0.0, gravity=(0.0, 0.0, 0.0))
    ref = PythonReference(sc)
    ref.step()
    assert ref.contacts == k


def test_python_and_esper_references_give_identical_trajectories():
    rng = np.random.default_rng(7)
    n = 300
    heights = -0.4 * np.tile(np.arange(21, dtype=float), (21, 1)) + rng.uniform(-0.1, 0.1, (21, 21))
    hm = Heightmap(heights, 0.0, 0.0, 1.0)
    pos = np.column_stack([rng.uniform(1, 19, n), np.zeros(n), rng.uniform(1, 19, n)])
    pos[:, 1] = -0.4 * pos[:, 0] + rng.uniform(0.3, 2.0, n)
    sc = _scene(pos, rng.normal(size=(n, 3)), radius=0.15, dt=0.01, drag_rate=0.1, heightmap=hm)
    a, b = PythonReference(sc), EsperReference(sc)
    a.run(30)
    b.run(30)
    xa, va = a.state()
    xb, vb = b.state()
    b.close()
    assert np.array_equal(xa, xb) and np.array_equal(va, vb)
    assert np.isfinite(xa).all()


def test_heightmap_is_the_same_surface_as_lawines_terrain():
    from components.terrain import Terrain

    rng = np.random.default_rng(3)
    heights = rng.uniform(-2, 2, (6, 9))
    t = Terrain(heights, 0.7, x0=-1.0, z0=2.0)
    hm = Heightmap(heights, -1.0, 2.0, 0.7)
    xs = rng.uniform(-1.0, -1.0 + 8 * 0.7, 500)
    zs = rng.uniform(2.0, 2.0 + 5 * 0.7, 500)
    h_ref, n_ref = t.sample(xs, zs)
    for x, z, h, n in zip(xs, zs, h_ref, n_ref):
        hh, gx, gz = hm.sample(x, z)
        normal = np.array([-gx, 1.0, -gz]) / math.sqrt(gx * gx + 1 + gz * gz)
        assert hh == pytest.approx(h, abs=1e-12)
        assert normal == pytest.approx(n, abs=1e-12)


@pytest.mark.parametrize("impl", [PythonReference, EsperReference])
def test_quadratic_drag_reaches_the_schemes_terminal_speed(impl):
    # v' = (v + g h) / (1 + q h |v + g h|) has the fixed point v^2 + g h v - g/q = 0
    g, h, q = 9.81, 0.01, 0.04
    ref = impl(_scene([[0.0, 1e6, 0.0]], [[0.0, 0.0, 0.0]], dt=h, quadratic=np.array([q])))
    ref.run(3000)
    _, v = ref.state()
    vt = (-g * h + math.sqrt((g * h) ** 2 + 4 * g / q)) / 2
    assert -v[0, 1] == pytest.approx(vt, rel=1e-10)
    getattr(ref, "close", lambda: None)()
