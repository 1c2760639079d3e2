"""FixedClock: accumulator, clamp, step cap, alpha and bad frame times, with an injected time source."""

import math

import pytest

from engine.clock import FixedClock


class FakeTime:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_accumulator_pays_whole_steps_and_keeps_the_remainder():
    t = FakeTime()
    c = FixedClock(0.01, time_source=t)
    c.start()
    t.now += 0.025
    assert c.tick() == 2
    assert c.alpha == pytest.approx(0.5)
    t.now += 0.005
    assert c.tick() == 1           # 0.005 + 0.005 left over = one step
    assert c.alpha == pytest.approx(0.0, abs=1e-9)
    assert c.sim_time == pytest.approx(0.03)


def test_sum_of_paid_steps_tracks_wall_time_over_many_uneven_frames():
    c = FixedClock(1 / 60)
    frames = [0.013, 0.021, 0.0165, 0.034, 0.002] * 200
    steps = sum(c.advance(f) for f in frames)
    # every second of wall time becomes 60 steps, up to the leftover in the accumulator
    assert abs(steps * c.dt + c.accumulator - sum(frames)) < 1e-9


def test_long_frame_is_clamped_and_capped():
    c = FixedClock(0.01, max_frame_time=0.25, max_steps=5)
    assert c.advance(10.0) == 5
    assert c.steps_dropped == 20            # 0.25 s clamp = 25 steps owed, 5 paid
    assert c.time_dropped == pytest.approx(9.75 + 0.20)
    assert c.accumulator < c.dt


@pytest.mark.parametrize("bad", [-0.5, math.nan, math.inf, -math.inf])
def test_nonsense_frame_times_count_as_zero(bad):
    c = FixedClock(0.01)
    c.advance(0.005)
    assert c.advance(bad) == 0
    assert c.bad_frames == 1
    assert c.accumulator == pytest.approx(0.005)


def test_pause_stops_paying_steps():
    c = FixedClock(0.01)
    c.paused = True
    assert c.advance(0.1) == 0 and c.sim_time == 0.0
    c.paused = False
    assert c.advance(0.03) == 3


def test_resuming_owes_no_step():
    """Resumed after a pause, the clock owes nothing for the time paused, nor one step more: each
    resume paid a step no wall time covered, so pausing and resuming ran the simulation ahead of the
    wall clock (and the HUD's slowdown above 1). The player makes the state shown while paused the
    one it draws from (tests/render: resume draws no step back)."""
    t = FakeTime()
    c = FixedClock(0.04, time_source=t)
    c.start()
    t.now += 0.05
    assert c.tick() == 1
    c.paused = True
    t.now += 3.0
    assert c.tick() == 0
    c.resume()
    t.now += 1 / 60
    assert not c.paused and c.tick() == 0
    assert c.alpha == pytest.approx((1 / 60) / 0.04, rel=1e-9)
    t.now += 0.04
    assert c.tick() == 1
    assert c.sim_time == pytest.approx(0.08) and c.slowdown == pytest.approx(0.08 / (0.05 + 1 / 60 + 0.04), rel=0.05)


def test_the_slowdown_forgets_a_start_up_hitch():
    """A first frame of 0.4 s (start-up: clamped, its steps dropped), then a minute of frames the
    simulation keeps up with: the HUD's slowdown is 1, not the whole run's average (0.99 after a
    minute, 0.77 after the first second)."""
    c = FixedClock(1 / 60)
    c.advance(0.4)
    for _ in range(60):
        c.advance(1 / 60)
    assert c.sim_time / c.wall_time < 0.8  # the whole run's, after its first second
    for _ in range(60 * 20):
        c.advance(1 / 60)
    assert c.slowdown == pytest.approx(1.0, abs=1e-3)


def test_slowdown_reports_simulated_over_wall_time():
    c = FixedClock(0.01, max_steps=2)
    for _ in range(10):
        c.advance(0.04)                 # 4 steps owed, 2 paid each frame
    assert c.slowdown == pytest.approx(0.5)


def test_invalid_dt_rejected():
    with pytest.raises(ValueError):
        FixedClock(0.0)
    with pytest.raises(ValueError):
        FixedClock(math.nan)
