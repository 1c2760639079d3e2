"""Every case of the stability suite (`lawine bench stress`) at a small size.

The full sizes (100,000 steps, 10k-particle pile, 5000 fast particles) run from
the bench command; here the same functions run small enough for `make test`.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks import stress as S


@pytest.mark.parametrize("name", list(S.CASES))
def test_stress_case_passes_at_small_size(name):
    result = S.run_case(name, quick=True)
    assert result.result == "pass", f"{name}: {result.worst} {result.details}"


def test_shadow_energy_is_what_symplectic_euler_keeps_in_free_flight():
    # no ground: semi-implicit Euler changes K + U by -m g^2 h^2 / 2 per step, but keeps
    # K + U + 1/2 h m (v . g) exactly (up to rounding)
    scene = S._scene('[scene]\ndt = 0.01\n[systems.gravity]\n[systems.integrate]\nscheme = "symplectic-euler"\n'
                     '[[entities]]\nname = "b"\n[entities.particles]\nposition = [[0.0, 0.0, 0.0]]\n'
                     'velocity = [[1.0, 20.0, 0.0]]\nmass = 2.0\n', "shadow")
    try:
        e0, raw0 = S.shadow_energy(scene, "symplectic-euler"), sum(scene.energy())
        scene.step(200)
        e1, raw1 = S.shadow_energy(scene, "symplectic-euler"), sum(scene.energy())
    finally:
        scene.close()
    assert e1 == pytest.approx(e0, rel=1e-12)
    assert raw1 - raw0 == pytest.approx(-200 * 2.0 * 9.81**2 * 0.01**2 / 2, rel=1e-9)


def test_dt_sweep_finds_the_euler_stability_limit_two_over_k():
    dts = (0.05, 0.09, 0.11, 0.2)
    out = S.dt_sweep(dts).details["stiff-drag"]
    assert out["exact"] == {"inaccurate_from": None, "unstable_from": None}
    for scheme in ("symplectic-euler", "euler"):
        assert out[scheme]["unstable_from"] == 0.11  # first dt above 2/k = 0.1 s


def test_dt_sweep_fails_when_the_exact_scheme_breaks_on_resting_contact(monkeypatch):
    """The resting half of the sweep can fail the case: the exact scheme losing the resting contact is a
    failure (it only reported it before), the Euler schemes' limits are reported."""
    real = S.resting_check
    monkeypatch.setattr(S, "resting_check",
                        lambda scheme, dt, seconds=5.0: (False, False) if scheme == "exact" and dt > 0.1
                        else real(scheme, dt, 0.2))
    r = S.dt_sweep((0.05, 0.2))
    assert r.result == "fail" and r.worst.startswith("exact scheme broke on resting from dt = 0.2 s")


def test_clock_spikes_never_pay_more_than_max_steps():
    r = S.clock_spikes()
    assert max(r.details["steps"]) <= 5
    assert all(math.isfinite(float(s)) or s in ("nan", "inf", "-inf") for s in r.details["spikes"])
    assert np.sum(r.details["steps"]) == r.steps


def test_stress_table_has_one_row_per_case():
    rows = [S.StressResult("a", 10, "pass", "ok"), S.StressResult("bb", 1_000, "fail", "2 lost")]
    lines = S.table(rows).splitlines()
    assert lines[0].split() == ["case", "steps", "result", "worst", "figure"]
    assert lines[2].split()[:3] == ["a", "10", "pass"] and lines[3].split()[:3] == ["bb", "1,000", "fail"]


def test_the_pile_case_fails_a_pile_put_to_sleep_before_it_rests(monkeypatch):
    """Sleepers have no velocity, so the first watch alone would pass any pile that sleeps: with a
    sleep threshold of 1000 m/s (and 1000 m/s^2) the pile is put to sleep in mid-fall, and woken it falls on."""
    scene = S.pile_scene
    monkeypatch.setattr(S, "pile_scene", lambda *a, **k: scene(*a, **k).replace(
        "[systems.sleep]\n", "[systems.sleep]\nspeed = 1000.0\ntime = 0.0\nacceleration = 1000.0\n"))
    result = S.pile(300, settle_s=0.1, watch_s=1.0)
    assert result.details["ke_per_mgr"] == 0.0  # asleep: nothing moves
    assert result.result == "fail" and result.details["ke_per_mgr_woken"] > 1e-3
