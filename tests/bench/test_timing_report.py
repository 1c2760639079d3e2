"""benchmarks.timing and benchmarks.report: medians, warm-up, atomic files, the README block."""

from __future__ import annotations

import json
import os

import pytest

from benchmarks.report import BEGIN, END, replace_block, write_csv, write_json, write_readme
from benchmarks.timing import MIN_REPEATS, measure
from engine.errors import LawineError


class FakeClock:
    """A clock that advances by the next scripted duration on each call to work()."""

    def __init__(self, durations):
        self.t = 0.0
        self.durations = list(durations)
        self.calls = 0

    def __call__(self):
        return self.t

    def work(self):
        self.calls += 1
        self.t += self.durations.pop(0)


def test_measure_excludes_the_warm_up_and_takes_the_median():
    # first call 2.0 s (a "compile"), then five timed calls
    # (durations exact in binary, so the clock differences are exact too)
    clock = FakeClock([2.0, 0.375, 0.125, 0.5, 0.25, 0.4375])
    t = measure(clock.work, repeats=5, clock=clock)
    assert clock.calls == 6
    assert t.first_s == 2.0
    assert t.samples == [0.375, 0.125, 0.5, 0.25, 0.4375]
    assert t.median_s == 0.375 and t.min_s == 0.125
    assert t.compile_s == 1.625


def test_measure_never_takes_fewer_than_five_samples():
    clock = FakeClock([1.0] * 20)
    t = measure(clock.work, repeats=2, clock=clock, budget_s=0.5)
    assert t.repeats == MIN_REPEATS


def test_measure_runs_setup_untimed_before_every_call():
    clock = FakeClock([0.125] * 6)
    setups = []

    def setup():
        setups.append(clock.t)
        clock.t += 100.0  # setup time must not show up in the samples

    t = measure(clock.work, setup=setup, clock=clock)
    assert len(setups) == 6
    assert t.samples == [0.125] * 5


def test_json_and_csv_are_written_whole_with_no_temp_files(tmp_path):
    write_json(tmp_path / "a.json", {"x": [1.0, float("nan")], "n": 3})
    write_csv(tmp_path / "a.csv", [{"a": 1, "b": 2.5}, {"a": 3, "c": "z"}])
    assert json.loads((tmp_path / "a.json").read_text()) == {"x": [1.0, "nan"], "n": 3}
    assert (tmp_path / "a.csv").read_text().splitlines() == ["a,b,c", "1,2.5,", "3,,z"]
    assert sorted(os.listdir(tmp_path)) == ["a.csv", "a.json"]


def test_replace_block_changes_only_what_is_between_the_markers():
    text = f"intro\n{BEGIN}\nold table\n{END}\noutro\n"
    new = replace_block(text, "new table")
    assert new == f"intro\n{BEGIN}\nnew table\n{END}\noutro\n"
    assert replace_block("no markers here", "x") is None


def test_write_readme_fills_the_block_from_the_json_files(tmp_path):
    out = tmp_path / "bench-out"
    write_json(out / "stress.json", {
        "command": "lawine bench stress", "machine": {"cpu": "TestCPU", "cores": 2},
        "cases": [{"case": "clock-spikes", "steps": 10, "result": "pass", "worst": "max 5 steps per frame"}],
    })
    (tmp_path / "README.md").write_text(f"# x\n{BEGIN}\nstale\n{END}\nrest\n")
    written = write_readme(out, tmp_path)
    readme = (tmp_path / "README.md").read_text()
    assert "stale" not in readme and readme.endswith(f"{END}\nrest\n")
    assert "| clock-spikes | 10 | pass | max 5 steps per frame |" in readme
    assert "TestCPU" in readme and "lawine bench stress" in readme
    assert "Not run yet: `lawine bench accuracy`" in readme
    assert (tmp_path / "docs" / "performance.md") in written


@pytest.mark.parametrize("made", [{"command": "lawine bench accuracy --quick"},
                                  {"command": "lawine bench stress", "quick": True}])
def test_write_readme_refuses_quick_results(tmp_path, made):
    """Quick numbers are for trying a command: a part run with --quick is never published."""
    out = tmp_path / "bench-out"
    write_json(out / "stress.json", {**made, "machine": {"cpu": "TestCPU", "cores": 2}, "cases": []})
    (tmp_path / "README.md").write_text(f"# x\n{BEGIN}\nstale\n{END}\n")
    with pytest.raises(LawineError, match="made with --quick"):
        write_readme(out, tmp_path)
    assert "stale" in (tmp_path / "README.md").read_text() and not (tmp_path / "docs").exists()
