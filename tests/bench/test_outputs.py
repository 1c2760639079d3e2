"""Outputs as they are written: each part's files appear when it is done, and survive Ctrl-C."""

from __future__ import annotations

import argparse
import json

import pytest

from benchmarks import accuracy as A
from benchmarks import report, scaling, stress
from engine.errors import LawineError


def _args(**kw):
    base = dict(quick=True, repeats=5, max_n=1000, threads=1, ref_budget=1.0)
    base.update(kw)
    return argparse.Namespace(**base)


def test_interrupted_accuracy_run_keeps_the_finished_cases(monkeypatch, tmp_path):
    case = A.CASES["linear-drag"]
    small = A.Case(case.name, case.title, case.reference, 0.2, case.scene, case.evaluate,
                   requires=case.requires, methods=A.INTEGRATORS[:1], dts=(0.05, 0.02))

    def interrupted(*_a, **_k):
        raise KeyboardInterrupt

    broken = A.Case("broken", "t", "r", 0.1, case.scene, interrupted, requires=case.requires,
                    methods=A.INTEGRATORS[:1], dts=(0.05,))
    monkeypatch.setattr(A, "CASES", {"linear-drag": small, "broken": broken})
    with pytest.raises(KeyboardInterrupt):
        A.run(_args(quick=False), tmp_path)
    data = json.loads((tmp_path / "accuracy.json").read_text())
    assert [r["dt"] for r in data["cases"]["linear-drag"]["rows"]] == [0.05, 0.02]
    assert (tmp_path / "accuracy.csv").read_text().count("\n") == 3  # header + 2 rows
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    # ... and say that they are not the whole run, which readme then refuses
    assert data["complete"] is False and data["planned"] == ["linear-drag", "broken"]
    assert data["done"] == ["linear-drag"] and data["figures"] == []
    with pytest.raises(LawineError, match=r"accuracy\.json: the accuracy run did not finish \(.*1 of 2 done, "
                                          r"not done: broken\)"):
        report.write_readme(tmp_path, _checkout(tmp_path))


def _checkout(tmp_path):
    root = tmp_path / "checkout"
    root.mkdir(exist_ok=True)
    (root / "README.md").write_text(f"{report.BEGIN}\npublished\n{report.END}\n")
    return root


def _small_accuracy(monkeypatch):
    case = A.CASES["linear-drag"]
    small = A.Case(case.name, case.title, case.reference, 0.2, case.scene, case.evaluate,
                   requires=case.requires, methods=A.INTEGRATORS[:1], dts=(0.05,))
    monkeypatch.setattr(A, "CASES", {"linear-drag": small})


def test_a_finished_accuracy_run_says_so_only_once_its_figure_is_written(monkeypatch, tmp_path):
    _small_accuracy(monkeypatch)

    def interrupted(*_a, **_k):  # Ctrl-C while the figure is drawn: the table would not match it
        raise KeyboardInterrupt

    monkeypatch.setattr(A, "plot", interrupted)
    with pytest.raises(KeyboardInterrupt):
        A.run(_args(quick=False, repeats=None), tmp_path)
    data = json.loads((tmp_path / "accuracy.json").read_text())
    assert data["done"] == data["planned"] == ["linear-drag"] and data["complete"] is False
    monkeypatch.undo()
    _small_accuracy(monkeypatch)
    assert A.run(_args(quick=False, repeats=None), tmp_path) == 0
    data = json.loads((tmp_path / "accuracy.json").read_text())
    assert data["complete"] is True and data["quick"] is False
    assert data["options"] == {"quick": False, "repeats": 5}  # (--repeats not given: the default)
    assert data["cases"]["linear-drag"]["rows"][0]["repeats"] == 5
    assert data["figures"] == (["work_precision.png"] if report.plotting_available() else [])
    for name in data["figures"]:
        assert (tmp_path / name).stat().st_size > 0


def test_an_interrupted_stress_run_is_marked_incomplete(monkeypatch, tmp_path):
    def interrupted():
        raise KeyboardInterrupt

    monkeypatch.setattr(stress, "CASES", {"clock-spikes": (stress.clock_spikes, stress.clock_spikes),
                                          "nan-guard": (interrupted, interrupted)})
    with pytest.raises(KeyboardInterrupt):
        stress.run(_args(), tmp_path)
    data = json.loads((tmp_path / "stress.json").read_text())
    assert data["complete"] is False and data["done"] == ["clock-spikes"]
    assert data["planned"] == ["clock-spikes", "nan-guard"]


class FakeSpawn:
    """scaling._spawn without the processes: a made-up row per (impl, N); Ctrl-C at ``stop``."""

    def __init__(self, stop=None):
        self.calls = []
        self.stop = stop

    def __call__(self, impl, n, threads, repeats, timeout):
        self.calls.append((impl, n, threads, repeats))
        if (impl, n) == self.stop:
            raise KeyboardInterrupt
        ms = {"lawine": 1e-3, "python": 2e-2, "esper": 3e-2}[impl] * n ** 1.1
        return {"impl": impl, "n": n, "threads": threads, "ms_per_step": ms, "min_ms_per_step": ms,
                "steps_per_s": 1e3 / ms, "first_step_s": 0.1, "peak_rss_mb": 100.0, "samples": repeats,
                "per_system_ms": {"gravity": ms / 10}}


def _scaling(monkeypatch, tmp_path, spawn, **kw):
    monkeypatch.setattr(scaling, "_spawn", spawn)
    monkeypatch.setattr(scaling, "plot", lambda data, path: None)
    args = _args(**{"quick": False, "max_n": 10_000, "parallel_threads": 0, "ref_budget": 100.0, **kw})
    rc = scaling.run(args, tmp_path)
    return rc, json.loads((tmp_path / "scaling.json").read_text())


def test_an_interrupted_scaling_run_is_marked_incomplete_and_refused(monkeypatch, tmp_path):
    with pytest.raises(KeyboardInterrupt):
        _scaling(monkeypatch, tmp_path, FakeSpawn(stop=("python", 10_000)))
    data = json.loads((tmp_path / "scaling.json").read_text())
    assert data["complete"] is False
    assert data["planned"] == ["lawine 1,000", "lawine 10,000", "python 1,000", "python 10,000", "esper 1,000",
                               "esper 10,000"]
    assert data["done"] == ["lawine 1,000", "lawine 10,000", "python 1,000"]
    with pytest.raises(LawineError, match=r"scaling run did not finish \(.*3 of 6 done, not done: python 10,000, "
                                          r"esper 1,000, esper 10,000\)"):
        report.write_readme(tmp_path, _checkout(tmp_path))


def test_a_scaling_run_records_its_options_and_times_the_references_with_repeats(monkeypatch, tmp_path, capsys):
    spawn = FakeSpawn()
    rc, data = _scaling(monkeypatch, tmp_path, spawn, repeats=7, quick=True)
    assert rc == 0 and data["complete"] is True and data["done"] == data["planned"]
    assert {impl: r for impl, _, _, r in spawn.calls} == {"lawine": 7, "python": 7, "esper": 7}
    # --qui, --quick or quick=True: the flag is what argparse made of the command line
    assert data["quick"] is True and data["options"]["quick"] is True and data["options"]["repeats"] == 7
    assert data["options"]["max_n"] == 10_000 and data["sizes"] == [1_000, 10_000]
    # two sizes, only one of them >= 10k: nothing to fit, and the output says so instead of fitting both
    assert data["exponent"] is None and data["exponent_sizes"] == []
    out = capsys.readouterr().out
    assert "no exponent fitted: that needs two sizes of at least 10k, and lawine was measured at N = 1k, 10k" in out
    assert "N >= 10k)" not in out and "nan" not in out


def test_stress_run_writes_json_csv_and_prints_the_table(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(stress, "CASES", {"clock-spikes": (stress.clock_spikes, stress.clock_spikes)})
    assert stress.run(_args(), tmp_path) == 0
    out = capsys.readouterr().out
    assert "clock-spikes" in out and "pass" in out
    data = json.loads((tmp_path / "stress.json").read_text())
    assert data["cases"][0]["case"] == "clock-spikes" and "cpu" in data["machine"]


def test_markdown_sections_render_from_json_shaped_data():
    acc = {"command": "lawine bench accuracy", "cases": {
        "x": {"title": "t", "reference": "ref", "rows": [], "orders": {"m": 1.0, "e": None},
              "cheapest": {"1e-02": {"method": "m", "dt": 0.1, "time_ms": 1.0, "error": 1e-3},
                           "1e-04": None, "1e-06": None},
              "default": {"error": 1e-3, "time_ms": 2.0}},
        "y": {"title": "t", "unavailable": ["terrain"]}}}
    md = A.markdown(acc, {"work_precision.png": "img/work_precision.png"})
    assert "![work-precision diagram](img/work_precision.png)" in md
    assert "m, dt 0.1: 1 ms" in md and "not reached" in md and "exact to rounding" in md
    assert "not available yet (needs terrain)" in md
    sc = {"command": "lawine bench scaling", "threads": 1, "memory_method": "ru_maxrss", "exponent": 1.02,
          "rows": [{"impl": "lawine", "n": 1000, "ms_per_step": 1.0, "min_ms_per_step": 0.9, "steps_per_s": 1000.0,
                    "first_step_s": 0.5,
                    "peak_rss_mb": 150.0, "per_system_ms": {"gravity": 0.1}}],
          "ratios": [{"n": 1000, "lawine_ms": 1.0, "python_ms": 80.0, "python_speedup": 80.0,
                      "esper_ms": None, "esper_speedup": None}]}
    md = scaling.markdown(sc, {})
    assert "| 1,000 | 1 | 0.9 | 1,000 | 0.5 | 150 | 0.1 |" in md and "80.0x" in md
    rd = {"command": "lawine bench render", "width": 1280, "height": 720, "renderer": "llvmpipe",
          "results": [{"flakes": 10000, "frame_ms": 70.4, "fps": 14.2, "ms": {"shadow": 15.4, "main": 33.8}}]}
    md = report._render_markdown(rd, {})
    assert "| 10,000 | 70.4 | 14.2 | 15.4 | 33.8 |" in md
