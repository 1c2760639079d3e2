"""Free fall: the integrator against the closed form x(t) = x0 + v0 t + g t^2 / 2.

gravity + integrate is exact for constant acceleration at any dt, so the error
is rounding only: we ask for 1e-9 relative, which a first-order scheme (error
O(dt)) misses by orders of magnitude.
"""

import numpy as np
import pytest
from tests_support import SCENES

from engine import Scene

G = np.array([0.0, -9.81, 0.0])


def closed_form(x0, v0, t):
    return x0 + v0 * t + 0.5 * G * t**2, v0 + G * t


def test_shipped_freefall_scene_matches_closed_form():
    with Scene.load(SCENES / "freefall.toml") as s:
        x0, v0 = s.snapshot()["position"], s.snapshot()["velocity"]
        s.step(round(s.duration / s.dt))
        snap = s.snapshot()
        x, v = closed_form(x0, v0, s.time)
        np.testing.assert_allclose(snap["position"], x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(snap["velocity"], v, rtol=1e-9, atol=1e-12)
        assert s.time == pytest.approx(2.0, rel=1e-15)


@pytest.mark.parametrize(("dt", "substeps"), [(0.5, 1), (0.1, 3), (1 / 120, 1), (0.001, 7)])
def test_exact_at_any_dt(make_scene, dt, substeps):
    s = make_scene(f"""
[scene]
dt = {dt}
substeps = {substeps}
[systems.gravity]
[systems.integrate]
[[entities]]
name = "p"
particles = {{ position = [[1.0, 100.0, -2.0]], velocity = [[2.0, 15.0, 1.0]] }}
""")
    n = round(2.0 / dt)
    s.step(n)
    x, v = closed_form(np.array([1.0, 100.0, -2.0]), np.array([2.0, 15.0, 1.0]), n * dt)
    np.testing.assert_allclose(s.snapshot()["position"][0], x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(s.snapshot()["velocity"][0], v, rtol=1e-9, atol=1e-9)


def test_heavy_and_light_fall_alike(make_scene):
    """Gravity is an acceleration: mass must not matter (the student project divided by it)."""
    s = make_scene("""
[systems.gravity]
[systems.integrate]
[[entities]]
name = "p"
particles = { position = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], mass = [0.001, 1000.0] }
""")
    s.step(50)
    y = s.snapshot()["position"][:, 1]
    assert y[0] == y[1] < 0


@pytest.mark.parametrize("scheme", ["symplectic-euler", "euler"])
def test_textbook_schemes_are_first_order(make_scene, scheme):
    """Halving dt halves the position error of the Euler schemes (order 1), the reference for benchmarks."""
    errors = []
    for dt in (0.02, 0.01):
        s = make_scene(f"""
[scene]
dt = {dt}
[systems.gravity]
[systems.integrate]
scheme = "{scheme}"
[[entities]]
name = "p"
particles = {{ position = [[0.0, 0.0, 0.0]] }}
""", name=f"{scheme}-{dt}.toml")
        s.step(round(1.0 / dt))
        errors.append(abs(s.snapshot()["position"][0, 1] - 0.5 * G[1]))
    assert errors[0] / errors[1] == pytest.approx(2.0, rel=1e-6)


def test_immovable_particles_stay_put(make_scene):
    """inv_mass = 0 (infinite mass) is a fixed obstacle: gravity does not move it."""
    s = make_scene("""
[systems.gravity]
[systems.integrate]
[[entities]]
name = "p"
particles = { position = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]] }
""")
    s.blocks()[0].inv_mass[0] = 0.0
    s.step(20)
    pos = s.snapshot()["position"]
    assert (pos[0] == 0.0).all() and pos[1, 1] < 0.0


def test_dt_changed_while_the_scene_runs_counts_time_on_from_the_change(make_scene):
    """1 s at dt = 0.01, then dt = 0.05 with 2 substeps for 1 s more: the scene's time is 2 s (the sum
    of the steps taken), and the particle is where the closed form puts it at t = 2 s."""
    s = make_scene("""
[scene]
dt = 0.01
[systems.gravity]
[systems.integrate]
[[entities]]
name = "p"
particles = { position = [[1.0, 100.0, -2.0]], velocity = [[2.0, 15.0, 1.0]] }
""")
    s.step(100)
    assert s.time == pytest.approx(1.0, rel=1e-14)
    s.dt, s.substeps = 0.05, 2
    s.step(20)
    assert s.time == pytest.approx(2.0, rel=1e-14) and s.steps == 120
    x, v = closed_form(np.array([1.0, 100.0, -2.0]), np.array([2.0, 15.0, 1.0]), 2.0)
    snap = s.snapshot()
    np.testing.assert_allclose(snap["position"][0], x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(snap["velocity"][0], v, rtol=1e-9, atol=1e-12)


def test_the_frame_clock_pays_out_steps_of_a_dt_changed_while_the_scene_runs(make_scene):
    """0.04 s of wall time pays 4 steps at dt = 0.01, and 2 at dt = 0.02 once dt is changed."""
    s = make_scene("""
[scene]
dt = 0.01
[systems.gravity]
[systems.integrate]
[[entities]]
name = "p"
particles = { position = [[0.0, 0.0, 0.0]] }
""")
    assert s.frame(0.04) == 4
    s.dt = 0.02
    assert s.frame(0.04) == 2
    assert s.time == pytest.approx(0.08, rel=1e-14)


@pytest.mark.parametrize(("gravity_table", "g"), [("acceleration = [0.0, -1.62, 0.0]", -1.62), ("", -9.81)])
def test_energy_counts_the_pull_the_particles_feel(make_scene, gravity_table, g):
    """K + U is conserved in free fall with U = -m g . x for the g the gravity system applies (its own
    ``acceleration`` overriding the scene's): 1 kg dropped from 100 m has m |g| 100 m in all."""
    s = make_scene(f"""
[scene]
dt = 0.01
[systems.gravity]
{gravity_table}
[systems.integrate]
[[entities]]
name = "ball"
particles = {{ position = [[0.0, 100.0, 0.0]], mass = 1.0 }}
""")
    total = -g * 100.0
    k, u = s.energy()
    assert k == 0.0 and u == pytest.approx(total, rel=1e-12)
    s.step(100)
    k, u = s.energy()
    assert k == pytest.approx(0.5 * (g * s.time) ** 2, rel=1e-9) and k + u == pytest.approx(total, rel=1e-9)
    s.schedule.set_enabled("gravity", False)  # nothing pulls any more: no potential energy, K is all
    assert s.energy()[1] == 0.0
