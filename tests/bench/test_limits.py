"""benchmarks/limits.py: the study of the documented limits runs and measures what docs/physics.md says."""

import math

from benchmarks.limits import edge, impacts, run


def test_the_limits_study_runs_and_reports_every_case():
    out = run(quick=True)
    assert set(out) == {"impacts_gain_e1", "impacts_gain_e1_100_sweeps", "impacts_gain_e09_defaults",
                        "edge_rise_j_per_kg", "edge_slow_rise_j_per_kg", "cone_rise_j_per_kg", "heavy_speed_m_s",
                        "heavy_moved_m", "bowl_rise_m", "cell_step_ratio", "slide_drag_speed_error", "rebound_error"}
    assert all(math.isfinite(v) for v in out["cone_rise_j_per_kg"].values())
    assert out["cell_step_ratio"] > 0.0
    # without friction the sliding ball reaches the closed form's terminal speed (the drag's fixed point)
    assert abs(out["slide_drag_speed_error"]["mu=0.0 dt=0.008333"]) < 1e-3
    # with friction it is slower, never faster; the rebound off a resting ball is low, never high
    assert all(v < 0.0 for k, v in out["slide_drag_speed_error"].items() if k.startswith("mu=0.5"))
    assert all(-0.2 < v < 0.0 for v in out["rebound_error"].values())


def test_the_edge_case_gains_nothing_and_the_impact_case_measures_a_closed_system():
    """The edge case is the fixed one: no rise beyond rounding. The impact case measures the kinetic
    energy of an isolated, gravity-free system: with e = 0 (perfectly inelastic) it can only lose."""
    assert edge() < 1e-9
    assert impacts(0.0, 0.0) < 0.0
