"""The render benchmark's results (benchmarks/render.py): what they record, whichever command ran it.

A tiny run (50 flakes, 64x48, 5 frames) on the headless renderer; its timings are not asserted."""

from __future__ import annotations

import json

import pytest

from benchmarks import report
from engine.errors import LawineError


def test_a_quick_render_run_says_it_was_quick_and_how_it_ran(tmp_path):
    from benchmarks.render import run_render_bench

    run_render_bench(out_dir=tmp_path, quick=True, repeats=5, counts=(50,), width=64, height=48)
    data = json.loads((tmp_path / "render.json").read_text())
    assert data["part"] == "render" and data["quick"] is True and data["complete"] is True
    assert data["options"] == {"quick": True, "frames": 5, "counts": [50], "width": 64, "height": 48, "samples": 0}
    assert data["planned"] == data["done"] == ["50 flakes"] and data["results"][0]["frames"] == 5
    assert data["command"] and "cpu" in data["machine"] and "revision" in data["machine"]
    # ... which readme refuses, as it refuses every part's quick results
    with pytest.raises(LawineError, match="made with --quick"):
        report.check_results("render", tmp_path / "render.json", data)
