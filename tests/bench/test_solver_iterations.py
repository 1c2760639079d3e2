"""The solver-iterations study on a small dense slope: Gauss-Seidel converges to the reference."""

from __future__ import annotations

import numpy as np

from benchmarks import solver_iterations as S


def test_more_sweeps_come_closer_to_the_converged_step():
    rows = S.study(1500, [1, 4, 16], reference=120, settle=5, steps=1)
    err = {r["iterations"]: r["velocity_error"] for r in rows}
    assert err[120] == 0.0  # the reference against itself
    # Gauss-Seidel on a packing converges: every added sweep brings the step closer to the
    # converged one (an independent answer: 120 sweeps of the same state)
    assert err[16] < err[4] < err[1]
    assert err[1] > 1e-3  # one sweep is visibly short of converged (the study measures something)
    assert all(np.isfinite(r["step_ms"]) and r["overlap_max_m"] >= r["overlap_mean_m"] >= 0.0 for r in rows)


def test_the_command_line_refuses_a_bad_sweep_list(capsys):
    import pytest

    with pytest.raises(SystemExit) as exc:
        S.main(["--iterations", "2,x"])
    assert exc.value.code == 2
    assert "--iterations" in capsys.readouterr().err

