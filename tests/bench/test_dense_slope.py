"""The dense-slope benchmark's settled and disturbed deposits (benchmarks/dense_slope.py), small."""

from __future__ import annotations

import pytest


def test_a_disturbed_deposit_wakes_more_when_the_wake_spreads():
    """Sleepers woken at once on a settled deposit: with the sleepers' impulses kept (the default)
    the wake spreads wake_depth layers in the step of the wake, so more of the deposit is awake
    after it than the seeds and what they push; without, only those."""
    from benchmarks.dense_slope import run_settled

    awake = {}
    for keep in (True, False):
        result = run_settled(2000, steps=5, keep_sleeping=keep, disturb=20)
        assert result["asleep_fraction"] >= 0.995
        disturbed = result["disturbed"]
        assert disturbed["seeds"] == 20 and disturbed["wake_step_ms"] > 0.0 and disturbed["step_ms"] > 0.0
        assert set(disturbed["systems_ms"]) >= {"broadphase", "narrowphase", "sleep"}
        awake[keep] = disturbed["awake_after_wake"]
    assert awake[False] >= 20 / 2000
    assert awake[True] > 3 * awake[False]


def test_disturb_needs_the_settled_deposit(capsys):
    from benchmarks.dense_slope import main

    with pytest.raises(SystemExit):
        main(["--n", "100", "--disturb", "5"])
    assert "give --settled too" in capsys.readouterr().err
