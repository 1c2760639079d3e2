"""Outputs as they are written: each part's files appear when it is done, and survive Ctrl-C."""

from __future__ import annotations

import argparse
import json

import pytest

from benchmarks import accuracy as A
from benchmarks import report, scaling, stress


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
