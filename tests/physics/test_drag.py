"""Air drag against closed forms.

* linear drag, dv/dt = g - k v with k = c/m: v = g/k + (v0 - g/k) e^{-kt},
  x = x0 + (g/k) t + (v0 - g/k)(1 - e^{-kt})/k  -- exact at any dt (1e-9 relative);
* quadratic drag: terminal speed v_t = sqrt(2 m g / (rho Cd A)) (the fixed point is exact at any dt),
  and from rest v = v_t tanh(g t / v_t), x = (v_t^2 / g) ln cosh(g t / v_t) (first order in dt);
  a particle at terminal speed falls v_t t (1e-9) at any dt;
* huge dt: no overshoot past terminal velocity, no sign flip;
* a particle's ``drag`` factor f scales both coefficients: k = f c1 / m, v_t / sqrt(f).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from components.particles import ParticleBlock
from engine import SceneError

G = np.array([0.0, -9.81, 0.0])


def _scene(make_scene, drag: str, particles: str, dt: float, substeps: int = 1):
    return make_scene(f"""
[scene]
dt = {dt}
substeps = {substeps}
[systems.gravity]
[systems.drag]
{drag}
[systems.integrate]
[[entities]]
name = "p"
particles = {{ {particles} }}
""")


def _linear_closed_form(x0, v0, k, t, wind=None):
    vinf = G / k + (np.zeros(3) if wind is None else wind)
    decay = math.exp(-k * t)
    return x0 + vinf * t + (v0 - vinf) * (1 - decay) / k, vinf + (v0 - vinf) * decay


@pytest.mark.parametrize(("dt", "substeps"), [(0.5, 1), (0.1, 3), (1 / 120, 1), (0.002, 2)])
def test_linear_drag_matches_closed_form_at_any_dt(make_scene, dt, substeps):
    c, m = 0.3, 2.0  # N s/m, kg
    s = _scene(make_scene, f"linear = {c}",
               f"position = [[0.0, 10.0, 0.0]], velocity = [[5.0, 12.0, -3.0]], mass = {m}", dt, substeps)
    b = s.component("p", ParticleBlock)
    s.step(round(3.0 / dt))
    x, v = _linear_closed_form(np.array([0.0, 10.0, 0.0]), np.array([5.0, 12.0, -3.0]), c / m, s.time)
    np.testing.assert_allclose(b.position[0], x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(b.velocity[0], v, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize(("c", "m"), [(1e-6, 1000.0), (4.3e-6, 1.0), (0.3, 2.0)])
def test_weak_linear_drag_is_exact_too(make_scene, c, m):
    """k = c/m from 1e-9 to 0.15 per second (Stokes drag on a boulder to a light flake), 10 s at dt =
    1/120: the closed form in 50-digit decimal arithmetic (no float cancellation in the reference,
    where g/k and the terms it cancels against are 1e10 times the answer)."""
    from decimal import Decimal, getcontext

    getcontext().prec = 50
    s = _scene(make_scene, f"linear = {c}",
               f"position = [[0.0, 10.0, 0.0]], velocity = [[5.0, 12.0, -3.0]], mass = {m}", 1 / 120)
    b = s.component("p", ParticleBlock)
    s.step(1200)
    k, t = Decimal(c) / Decimal(m), Decimal(s.time)
    grow = (1 - (-k * t).exp()) / k  # (1 - e^{-kt}) / k
    for d, (x0, v0) in enumerate([(0.0, 5.0), (10.0, 12.0), (0.0, -3.0)]):
        g = Decimal(G[d])
        x = Decimal(x0) + Decimal(v0) * grow + g * (t - grow) / k
        v = Decimal(v0) * (-k * t).exp() + g * grow
        assert b.position[0, d] == pytest.approx(float(x), rel=1e-9, abs=1e-9)
        assert b.velocity[0, d] == pytest.approx(float(v), rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("dt", [0.5, 1 / 120])
def test_without_drag_coefficients_free_flight_is_untouched(make_scene, dt):
    s = _scene(make_scene, "linear = 0.0", "position = [[0.0, 10.0, 0.0]], velocity = [[5.0, 12.0, -3.0]]", dt)
    b = s.component("p", ParticleBlock)
    s.step(round(3.0 / dt))
    t = s.time
    v0 = np.array([5.0, 12.0, -3.0])
    np.testing.assert_allclose(b.position[0], np.array([0.0, 10.0, 0.0]) + v0 * t + 0.5 * G * t * t, rtol=1e-9)
    np.testing.assert_allclose(b.velocity[0], v0 + G * t, rtol=1e-9)


def test_stokes_drag_from_radius_and_wind(make_scene):
    mu_air, r, rho = 1.8e-5, 0.001, 1000.0  # Pa s, m, kg/m^3: a 2 mm droplet
    m = rho * 4 / 3 * math.pi * r**3
    wind = np.array([2.0, 0.0, -1.0])
    s = _scene(make_scene, f"viscosity = {mu_air}\nwind = [2.0, 0.0, -1.0]",
               f"position = [[0.0, 0.0, 0.0]], radius = {r}, density = {rho}", 0.05)
    b = s.component("p", ParticleBlock)
    s.step(40)
    k = 6 * math.pi * mu_air * r / m  # 1/s
    x, v = _linear_closed_form(np.zeros(3), np.zeros(3), k, s.time, wind)
    np.testing.assert_allclose(b.position[0], x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(b.velocity[0], v, rtol=1e-9, atol=1e-12)


def _terminal(m, r, cd, rho):
    return math.sqrt(2 * m * 9.81 / (rho * cd * math.pi * r * r))


@pytest.mark.parametrize("method", ["backward-euler", "midpoint"])
@pytest.mark.parametrize("dt", [0.01, 0.1, 1.0])
def test_quadratic_drag_reaches_exact_terminal_velocity(make_scene, dt, method):
    m, r, cd, rho = 0.01, 0.05, 0.47, 1.2
    vt = _terminal(m, r, cd, rho)
    s = _scene(make_scene, f"cd = {cd}\nair_density = {rho}\nmethod = \"{method}\"",
               f"position = [[0.0, 0.0, 0.0]], radius = {r}, mass = {m}", dt)
    b = s.component("p", ParticleBlock)
    speeds = []
    for _ in range(round(20.0 / dt)):
        s.step(1)
        speeds.append(-b.velocity[0, 1])
    speeds = np.array(speeds)
    assert speeds[-1] == pytest.approx(vt, rel=1e-9)
    assert (speeds <= vt * (1 + 1e-12)).all(), "from rest it never overshoots v_t"
    assert (np.diff(speeds) >= -1e-12).all(), "and speeds up monotonically"


@pytest.mark.parametrize("method", ["backward-euler", "midpoint"])
@pytest.mark.parametrize("dt", [1 / 120, 0.1, 1.0])
def test_at_terminal_speed_the_position_moves_at_terminal_speed(make_scene, dt, method):
    # at the fixed point v = v_t of backward Euler the particle must fall v_t t, not (v_t - g dt/2) t
    m, r, cd, rho = 0.01, 0.05, 0.47, 1.2
    vt = _terminal(m, r, cd, rho)
    s = _scene(make_scene, f"cd = {cd}\nair_density = {rho}\nmethod = \"{method}\"",
               f"position = [[0.0, 0.0, 0.0]], velocity = [[0.0, {-vt!r}, 0.0]], radius = {r}, mass = {m}", dt)
    b = s.component("p", ParticleBlock)
    s.step(round(10.0 / dt))
    assert -b.velocity[0, 1] == pytest.approx(vt, rel=1e-9)
    assert -b.position[0, 1] == pytest.approx(vt * s.time, rel=1e-9)


def test_quadratic_drag_follows_tanh_with_first_order_error(make_scene):
    m, r, cd, rho = 0.01, 0.05, 0.47, 1.2
    vt = _terminal(m, r, cd, rho)
    errors, position_errors = [], []
    for dt in (0.004, 0.002):
        s = _scene(make_scene, f"cd = {cd}\nair_density = {rho}",
               f"position = [[0.0, 0.0, 0.0]], radius = {r}, mass = {m}", dt)
        b = s.component("p", ParticleBlock)
        worst = worst_x = 0.0
        for _ in range(round(1.5 / dt)):
            s.step(1)
            worst = max(worst, abs(-b.velocity[0, 1] - vt * math.tanh(9.81 * s.time / vt)))
            # fallen distance from rest: (v_t^2 / g) ln cosh(g t / v_t)
            worst_x = max(worst_x, abs(-b.position[0, 1] - vt * vt / 9.81 * math.log(math.cosh(9.81 * s.time / vt))))
        errors.append(worst / vt)
        position_errors.append(worst_x / (vt * s.time))
    assert errors[0] < 2e-3
    assert errors[1] == pytest.approx(errors[0] / 2, rel=0.2), "first order: half the dt, half the error"
    assert position_errors[0] < 2e-3
    assert position_errors[1] == pytest.approx(position_errors[0] / 2, rel=0.2), "the position too"


@pytest.mark.parametrize("method", ["backward-euler", "midpoint"])
def test_huge_dt_from_above_terminal_no_overshoot_no_sign_flip(make_scene, method):
    m, r, cd, rho = 0.01, 0.05, 0.47, 1.2
    vt = _terminal(m, r, cd, rho)
    s = _scene(make_scene, f"cd = {cd}\nair_density = {rho}\nmethod = \"{method}\"",
               f"position = [[0.0, 0.0, 0.0]], velocity = [[0.0, -300.0, 0.0]], radius = {r}, mass = {m}", 1.0)
    b = s.component("p", ParticleBlock)
    speeds = []
    for _ in range(20):
        s.step(1)
        assert b.velocity[0, 1] < 0, "still falling: no sign flip"
        speeds.append(-b.velocity[0, 1])
    speeds = np.array(speeds)
    if method == "backward-euler":
        assert (np.diff(speeds) <= 1e-12).all() and (speeds >= vt * (1 - 1e-12)).all(), \
            "slows towards v_t, never past it"
    else:  # (the midpoint rule, 45 v_t at dt = 300 v_t / g: may dip under v_t in the first substep, as documented)
        assert (speeds < 300.0).all() and (speeds[2:] >= vt * (1 - 1e-12)).all()
    assert speeds[-1] == pytest.approx(vt, rel=1e-6)


@pytest.mark.parametrize("method", ["backward-euler", "midpoint"])
def test_pure_quadratic_drag_at_huge_dt_keeps_direction(make_scene, method):
    s = make_scene(f"""
[scene]
dt = 1.0
gravity = [0.0, 0.0, 0.0]
[systems.drag]
quadratic = 0.5
method = "{method}"
[systems.integrate]
[[entities]]
name = "p"
particles = {{ position = [[0.0, 0.0, 0.0]], velocity = [[30.0, -40.0, 0.0]], mass = 1.0 }}
""")
    b = s.component("p", ParticleBlock)
    prev = 50.0
    for _ in range(10):
        s.step(1)
        v = b.velocity[0]
        speed = float(np.linalg.norm(v))
        assert 0 < speed < prev
        np.testing.assert_allclose(v / speed, [0.6, -0.8, 0.0], atol=1e-12)
        prev = speed


def _fall_errors(make_scene, method, dt, duration=1.5):
    """Largest errors of a fall from rest under quadratic drag against the closed form, v = v_t tanh(g t /
    v_t) and x = (v_t^2 / g) ln cosh(g t / v_t), relative to v_t and to v_t t."""
    m, r, cd, rho = 0.01, 0.05, 0.47, 1.2
    vt = _terminal(m, r, cd, rho)
    s = _scene(make_scene, f'cd = {cd}\nair_density = {rho}\nmethod = "{method}"',
               f"position = [[0.0, 0.0, 0.0]], radius = {r}, mass = {m}", dt)
    b = s.component("p", ParticleBlock)
    worst = worst_x = 0.0
    for _ in range(round(duration / dt)):
        s.step(1)
        worst = max(worst, abs(-b.velocity[0, 1] - vt * math.tanh(9.81 * s.time / vt)))
        worst_x = max(worst_x, abs(-b.position[0, 1] - vt * vt / 9.81 * math.log(math.cosh(9.81 * s.time / vt))))
    return worst / vt, worst_x / (vt * s.time)


def test_midpoint_quadratic_drag_follows_tanh_with_second_order_error(make_scene):
    """The midpoint rule: half the dt, a quarter of the error, in the velocity and the position; and far
    below backward Euler's at the same dt."""
    (v1, x1), (v2, x2) = (_fall_errors(make_scene, "midpoint", dt) for dt in (0.02, 0.01))
    assert v1 < 1e-4 and x1 < 1e-4
    assert math.log2(v1 / v2) == pytest.approx(2.0, abs=0.15) and math.log2(x1 / x2) == pytest.approx(2.0, abs=0.15)
    be_v, be_x = _fall_errors(make_scene, "backward-euler", 0.01)
    assert v2 < be_v / 50 and x2 < be_x / 50


def _rk4_quadratic_drag(v0, q, duration, n):
    """A fine classical Runge-Kutta reference for x' = v, v' = g - q |v| v (numpy, n steps)."""
    h = duration / n
    x, v = np.zeros(3), np.asarray(v0, dtype=float)

    def f(u):
        return G - q * np.linalg.norm(u) * u

    for _ in range(n):
        k1 = f(v)
        k2 = f(v + 0.5 * h * k1)
        k3 = f(v + 0.5 * h * k2)
        k4 = f(v + h * k3)
        x = x + h / 6 * (v + 2 * (v + 0.5 * h * k1) + 2 * (v + 0.5 * h * k2) + (v + h * k3))
        v = v + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x, v


def test_midpoint_quadratic_drag_is_second_order_on_a_3d_throw(make_scene):
    """Thrown up and sideways (8, 15, 3) m/s with c2/m = 0.3 1/m for 2 s: over the top, where the drag's
    direction turns round, against a fine RK4 reference: second order in x and v."""
    v0, q, duration = (8.0, 15.0, 3.0), 0.3, 2.0
    x_ref, v_ref = _rk4_quadratic_drag(v0, q, duration, 8000)
    errors = []
    for dt in (0.04, 0.02):
        s = _scene(make_scene, f'quadratic = {q}\nmethod = "midpoint"',
                   f"position = [[0.0, 0.0, 0.0]], velocity = [[{v0[0]}, {v0[1]}, {v0[2]}]], mass = 1.0", dt)
        b = s.component("p", ParticleBlock)
        s.step(round(duration / dt))
        errors.append((np.linalg.norm(b.position[0] - x_ref), np.linalg.norm(b.velocity[0] - v_ref)))
    (x1, u1), (x2, u2) = errors
    assert x1 < 5e-3 * np.linalg.norm(x_ref) and u1 < 1e-3 * np.linalg.norm(v_ref)
    assert math.log2(x1 / x2) == pytest.approx(2.0, abs=0.2) and math.log2(u1 / u2) == pytest.approx(2.0, abs=0.2)


def test_immovable_particles_feel_no_drag(make_scene):
    s = make_scene("""
[scene]
gravity = [0.0, 0.0, 0.0]
[systems.drag]
linear = 1.0
cd = 0.5
[[entities]]
name = "p"
particles = { position = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], velocity = [[1.0, 0.0, 0.0]], mass = [1.0, 1.0] }
""")
    b = s.component("p", ParticleBlock)
    b.mass[1] = np.inf
    b.inv_mass[1] = 0.0
    s.step(1)  # drag alone (no integrate clears what it accumulates): a force on the moving one only
    assert b.acceleration[0, 0] < 0.0
    assert b.drag_rate[1] == 0.0 and (b.acceleration[1] == 0.0).all()  # an infinite mass: no acceleration


def test_per_particle_drag_factor_scales_each_particles_coefficients(make_scene):
    """Three particles, one scene: factor f multiplies both coefficients. Linear drag then has
    k = f c1 / m (closed form, to 1e-9); quadratic drag the terminal speed v_t / sqrt(f); f = 0 is
    free flight."""
    c, m, dt = 0.3, 2.0, 0.05
    factors = [1.0, 2.5, 0.0]
    s = _scene(make_scene, f"linear = {c}",
               "position = [[0.0, 10.0, 0.0], [3.0, 10.0, 0.0], [6.0, 10.0, 0.0]], "
               f"velocity = [[5.0, 12.0, -3.0]], mass = {m}, drag = {factors}", dt)
    b = s.component("p", ParticleBlock)
    np.testing.assert_array_equal(b.drag[:3], factors)
    s.step(60)
    v0 = np.array([5.0, 12.0, -3.0])
    for row, f in enumerate(factors[:2]):
        x0 = np.array([3.0 * row, 10.0, 0.0])
        x, v = _linear_closed_form(x0, v0, f * c / m, s.time)
        np.testing.assert_allclose(b.position[row], x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(b.velocity[row], v, rtol=1e-9, atol=1e-9)
    t = s.time
    np.testing.assert_allclose(b.velocity[2], v0 + G * t, rtol=1e-9)

    mq, r, cd, rho = 0.01, 0.05, 0.47, 1.2
    vt = _terminal(mq, r, cd, rho)
    q = _scene(make_scene, f"cd = {cd}\nair_density = {rho}",
               f"position = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], radius = {r}, mass = {mq}, drag = [1.0, 4.0]", 0.1)
    q.step(300)
    w = q.component("p", ParticleBlock).velocity
    assert -w[0, 1] == pytest.approx(vt, rel=1e-9)
    assert -w[1, 1] == pytest.approx(vt / 2.0, rel=1e-9)  # v_t = sqrt(2 m g / (f rho Cd A)), f = 4


@pytest.mark.parametrize(("value", "message"), [
    ("-1.0", r"entities\[0\]\.particles\.drag: expected a number >= 0"),
    ("[1.0, 2.0]", r"entities\[0\]\.particles\.drag: expected one value per particle"),
])
def test_bad_drag_factor_is_an_error_naming_the_key(make_scene, value, message):
    with pytest.raises(SceneError, match=message):
        _scene(make_scene, "cd = 0.5", f"position = [[0.0, 0.0, 0.0]], drag = {value}", 0.01)


STIFF = """
[scene]
dt = 0.008333333333333333
[systems.gravity]
[systems.drag]
linear = 1.0
[systems.integrate]
scheme = "{scheme}"
[[entities]]
name = "flake"
particles = {{ position = [[0.0, 10.0, 0.0]], radius = 0.05, density = 3.0 }}
"""


@pytest.mark.parametrize("scheme", ["symplectic-euler", "euler"])
def test_linear_drag_too_stiff_for_an_explicit_scheme_is_warned_of(make_scene, scheme):
    """k = c1 / m = 1.0 / (3 * 4/3 pi 0.05^3) = 637 1/s: k h = 5.3 at dt 1/120. Explicit and symplectic
    Euler multiply the velocity by (1 - k h) = -4.3 per step: 1e150 m/s after 2 s, all finite (it ran
    and wrote that, exit 0, without a word). A warning naming the coefficient (the stability suite
    runs such scenes on purpose); the exact scheme takes it at any h."""
    m = 3.0 * 4.0 / 3.0 * math.pi * 0.05**3
    kh = 1.0 / m / 120.0
    assert kh > 2.0
    s = make_scene(STIFF.format(scheme=scheme))
    (warning,) = s.warnings
    assert warning.key == "systems.drag.linear"
    assert warning.message.startswith(f"a drag rate up to {1.0 / m:.4g} 1/s times the substep 0.008333 s is "
                                      f"{kh:.3g}, more than 2: the integrate system's scheme '{scheme}'")
    s.step(240)
    assert abs(s.snapshot()["velocity"][0, 1]) > 1e100  # (what it warned of)
    s = make_scene(STIFF.format(scheme="exact"))
    assert s.warnings == []
    s.step(240)
    v_t = -9.81 * m / 1.0  # terminal velocity g / k
    assert s.snapshot()["velocity"][0, 1] == pytest.approx(v_t, rel=1e-9)
    # below the limit the explicit schemes run without a warning (k h = 1.3 at dt 1/480)
    assert make_scene(STIFF.format(scheme="symplectic-euler").replace(
        "dt = 0.008333333333333333", "dt = 0.0020833333333333333")).warnings == []
