"""The roofline study on a small dense slope: its floor is the byte count over the bandwidth."""

from __future__ import annotations

import math

import pytest

from benchmarks import roofline as R
from systems import contact_sweeps as S


def test_bytes_per_contact_counts_the_rows_each_sweep_moves():
    # 6 velocity sweeps (12 rows read, 4 written), 2 position sweeps (4 rows), the warm start (9 rows)
    assert R.bytes_per_contact(6, 2) == 8 * (6 * (12 + 4) + 2 * 4 + 9) == 904
    assert R.bytes_per_contact(1, 0, warm=False) == 8 * (len(S.VELOCITY_READS) + len(S.VELOCITY_WRITES))


def test_the_study_runs_and_its_floor_is_bytes_over_bandwidth():
    (row,) = R.study(2000, [1], mib=8, steps=2)
    assert row["contacts"] > 1000  # a packing: about 1.7 contacts per particle
    assert row["mb_per_step"] == pytest.approx(row["contacts"] * 904 / 1e6)
    assert row["c_mb"] == pytest.approx(row["contacts"] * S.NCOL * 8 / 1e6)  # the size of C, printed too
    assert row["floor_ms"] == pytest.approx(row["mb_per_step"] / row["stream_gbps"])
    assert row["achieved_gbps"] == pytest.approx(row["mb_per_step"] / row["solve_ms"])
    assert all(math.isfinite(row[k]) and row[k] > 0.0 for k in ("stream_gbps", "solve_ms", "floor_ms"))


def test_the_command_line_refuses_bad_thread_counts(capsys):
    with pytest.raises(SystemExit) as exc:
        R.main(["--threads", "1,x"])
    assert exc.value.code == 2
    assert "--threads" in capsys.readouterr().err


def test_two_threads_below_the_parallel_minimum_time_the_serial_solve():
    # 2000 particles have far fewer pairs than the narrowphase's parallel minimum: with threads = 2
    # it still solves serially, and the study says so instead of failing
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has one thread on this machine")
    (row,) = R.study(2000, [2], mib=8, steps=2)
    assert row["kernel"] == "solve_serial"
    assert row["solve_ms"] > 0.0
