"""The accuracy study's closed forms, and each case's convergence order at a small size.

The closed forms are checked against independent answers (a fine RK4 integration,
a direct point-mass simulation, conservation laws); the engine is then checked
against the closed forms: free flight and contacts that lawine treats exactly
must be exact to rounding, the first-order methods must show order 1.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks import accuracy as A


def _rk4(f, y0, t_end, n=20_000):
    y, h = np.array(y0, dtype=float), t_end / n
    for _ in range(n):
        k1 = f(y)
        k2 = f(y + 0.5 * h * k1)
        k3 = f(y + 0.5 * h * k2)
        k4 = f(y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return y


def test_linear_drag_closed_form_matches_rk4():
    k, g = 0.5, np.array([0.0, -9.81, 0.0])
    x0, v0 = np.zeros(3), np.array([12.0, 15.0, 0.0])
    y = _rk4(lambda s: np.concatenate([s[3:], g - k * s[3:]]), np.concatenate([x0, v0]), 2.0)
    assert A.linear_drag_position(x0, v0, g, k, 2.0) == pytest.approx(y[:3], rel=1e-10)


def test_quadratic_drag_closed_form_matches_rk4():
    c = 0.04
    v = _rk4(lambda s: np.array([9.81 - c * s[0] * abs(s[0])]), [0.0], 3.0)[0]
    assert A.quadratic_drag_velocity(9.81, c, 3.0) == pytest.approx(v, rel=1e-10)


def test_runout_on_a_smooth_foot_is_the_energy_line():
    h, a, mu = 4.0, math.radians(25.0), 0.2
    s = A.runout_distance(h, a, mu, sharp_kink=False)
    assert h / (h / math.tan(a) + s) == pytest.approx(mu, rel=1e-12)


def test_runout_at_a_sharp_kink_matches_a_direct_point_mass_run():
    h, a, mu, g = 4.0, math.radians(25.0), 0.2, 9.81
    # slide down the slope with tiny steps
    acc = g * (math.sin(a) - mu * math.cos(a))
    length = h / math.sin(a)
    v, s, dt = 0.0, 0.0, 1e-5
    while s < length:
        v += acc * dt
        s += v * dt
    v = math.sqrt(2 * acc * length)  # the last step overshoots; take the exact speed at the foot
    # inelastic impact on the flat: normal part removed, Coulomb takes mu * (normal impulse)
    vn, vt = v * math.sin(a), v * math.cos(a)
    vt -= mu * vn
    runout = 0.0
    while vt > 0:
        vt -= mu * g * dt
        runout += max(vt, 0.0) * dt
    assert A.runout_distance(h, a, mu, sharp_kink=True) == pytest.approx(runout, rel=1e-4)


def test_collision_keeps_momentum_and_loses_one_minus_e_squared_of_relative_energy():
    m1, m2, u1, u2, e = 1.0, 3.0, 2.0, -1.0, 0.7
    v1, v2 = A.collision_velocities(m1, m2, u1, u2, e)
    assert m1 * v1 + m2 * v2 == pytest.approx(m1 * u1 + m2 * u2, abs=1e-14)
    lost = 0.5 * (m1 * u1**2 + m2 * u2**2) - 0.5 * (m1 * v1**2 + m2 * v2**2)
    assert lost == pytest.approx(0.5 * m1 * m2 / (m1 + m2) * (u1 - u2) ** 2 * (1 - e**2), rel=1e-12)


def test_bounce_apexes_follow_from_the_rebound_speed():
    h0, e, g = 1.0, 0.8, 9.81
    v = math.sqrt(2 * g * h0)
    expected = [(e**n * v) ** 2 / (2 * g) for n in (1, 2, 3)]
    assert A.bounce_apexes(h0, e, 3) == pytest.approx(expected, rel=1e-12)


def _errors(case, method, dts):
    return [{"dt": dt, "error": A.error_at(A.CASES[case], method, dt).error} for dt in dts]


EXACT, SYMPLECTIC, EULER = A.INTEGRATORS[0], A.INTEGRATORS[2], A.INTEGRATORS[3]


@pytest.mark.parametrize("case", ["linear-drag", "incline", "bounce"])
def test_exactly_integrated_cases_are_exact_at_any_dt(case):
    for row in _errors(case, EXACT, (0.05, 0.01)):
        assert row["error"] < 1e-12, row


@pytest.mark.parametrize(("case", "method"), [
    ("linear-drag", SYMPLECTIC), ("linear-drag", EULER), ("incline", SYMPLECTIC), ("quadratic-drag", EXACT),
])
def test_first_order_methods_converge_with_order_one(case, method):
    rows = _errors(case, method, (0.04, 0.02, 0.01))
    assert A.convergence_order(rows) == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize("method", [EXACT, SYMPLECTIC, EULER])
def test_a_runout_at_a_long_substep_stays_first_order(method):
    # at dt = 0.1 s a 2 mm ball's path dips under the slope it slides on every substep (g h^2 >> r):
    # that dip is its resting contact, not a face it went into; counted as one, the ball was held at
    # the kink substep after substep while gravity sped it up, and ran out twice too far (error 1.05).
    # First order: doubling dt from 0.05 s may double the error, not multiply it
    coarse, fine = _errors("runout", method, (0.1, 0.05))
    assert coarse["error"] < 3.0 * fine["error"]


def test_runout_converges_to_the_sharp_kink_closed_form(monkeypatch):
    """First order: the foot is met at the end of the step that crosses it, so one slope height's
    error depends on where the foot falls in a step (its fitted order can be anything); the envelope
    over slope heights, the worst error per dt, falls as dt."""
    dts = (0.01, 0.005, 0.0025)
    worst = {dt: 0.0 for dt in dts}
    for height in (3.9, 3.95, 4.0, 4.05, 4.1):
        monkeypatch.setattr(A, "RUNOUT_H", height)
        for row in _errors("runout", EXACT, dts):
            worst[row["dt"]] = max(worst[row["dt"]], row["error"])
    assert 0.7 < A.convergence_order([{"dt": dt, "error": e} for dt, e in worst.items()]) < 1.3
    assert worst[dts[-1]] < 5e-3


@pytest.mark.parametrize("dt", [0.05, 0.01, 0.005, 0.002])
def test_two_sphere_collision_is_exact_and_conserves_momentum(dt):
    # 3 m/s approach, e = 0.7: the impulse uses the pre-contact normal velocity, so any dt is exact
    out = A.error_at(A.CASES["two-spheres"], EXACT, dt)
    assert out.details["momentum_error"] < 1e-12
    assert out.error < 1e-12, out.details
    assert out.details["energy_lost"] == pytest.approx(out.details["energy_lost_exact"], rel=1e-12)


def test_cheapest_picks_the_fastest_point_within_budget():
    rows = [{"method": "a", "dt": 0.1, "error": 1e-3, "time_ms": 1.0},
            {"method": "b", "dt": 0.1, "error": 1e-7, "time_ms": 3.0},
            {"method": "a", "dt": 0.01, "error": 1e-5, "time_ms": 10.0}]
    assert A.cheapest(rows, 1e-2)["method"] == "a"
    assert A.cheapest(rows, 1e-4)["method"] == "b"
    assert A.cheapest(rows, 1e-9) is None


def test_cheapest_skips_a_coarse_point_that_met_the_budget_by_luck():
    """A method whose coarse point is within the budget but whose finer one is not (an error not
    monotone in dt) does not count at that coarse point."""
    rows = [{"method": "lucky", "dt": 0.1, "error": 1e-5, "time_ms": 1.0},
            {"method": "lucky", "dt": 0.01, "error": 1e-3, "time_ms": 10.0},
            {"method": "steady", "dt": 0.05, "error": 5e-5, "time_ms": 4.0}]
    assert A.cheapest(rows, 1e-4)["method"] == "steady"
    assert A.cheapest(rows, 1e-2)["method"] == "lucky"


def test_convergence_order_leaves_out_the_points_at_rounding():
    """A first-order series whose two finest points reach rounding (1e-15) is first order, not eighth."""
    rows = [{"dt": 0.1, "error": 1e-2}, {"dt": 0.05, "error": 5e-3}, {"dt": 0.025, "error": 2.5e-3},
            {"dt": 0.0125, "error": 1e-15}, {"dt": 0.00625, "error": 1e-15}]
    assert A.convergence_order(rows) == pytest.approx(1.0, abs=1e-9)
