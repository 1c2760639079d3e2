"""The scaling benchmark's machinery on a small stand-in slope (the timings themselves are not asserted)."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from benchmarks import scaling


def _mini_slope(n: int, threads: int = 1):
    from engine.scene import Scene

    rng = np.random.default_rng(0)
    x = rng.uniform(-4, 4, n)
    z = rng.uniform(-4, 4, n)
    y = -np.tan(np.radians(30)) * x + rng.uniform(0.2, 1.0, n)
    rows = ", ".join(f"[{a:.4f}, {b:.4f}, {c:.4f}]" for a, b, c in zip(x, y, z))
    return Scene.from_toml(
        '[scene]\ndt = 0.01\n[systems.gravity]\n[systems.drag]\nlinear = 0.002\n[systems.integrate]\n'
        '[systems.broadphase]\n[systems.narrowphase]\n[systems.terrain]\n'
        '[[entities]]\nname = "ground"\n[entities.terrain]\nfunction = "incline"\nangle = 30.0\n'
        'size = [20.0, 20.0]\ncell = 0.5\n'
        f'[[entities]]\nname = "snow"\n[entities.particles]\nposition = [{rows}]\nradius = 0.1\n',
        path="<mini-slope>")


@pytest.fixture
def mini(monkeypatch):
    monkeypatch.setattr(scaling, "build_scene", _mini_slope)


def test_fit_exponent_recovers_a_power_law():
    ns = [1_000, 10_000, 100_000, 1_000_000]
    ms = [0.5 + 0.0, 3e-4 * 10_000**1.2, 3e-4 * 100_000**1.2, 3e-4 * 1_000_000**1.2]
    assert scaling.fit_exponent(ns, ms) == pytest.approx(1.2, abs=1e-12)  # the 1k point is left out


def test_fit_exponent_fits_nothing_without_two_sizes_of_10k():
    # 1k is below the fitted range: with 1k and 10k there is one point to fit, so no exponent
    assert math.isnan(scaling.fit_exponent([1_000, 10_000], [1.0, 8.0]))
    assert scaling.fit_sizes([1_000, 10_000, 100_000], [1.0, 8.0, 90.0]) == [10_000, 100_000]


def _lawine_row(n, ms):
    return {"impl": "lawine", "n": n, "threads": 1, "ms_per_step": ms, "min_ms_per_step": ms, "steps_per_s": 1e3 / ms,
            "first_step_s": 0.1, "peak_rss_mb": 100.0, "per_system_ms": {"gravity": ms / 10}}


@pytest.mark.parametrize(("sizes", "heading", "fit"), [
    ([1_000], "### Scaling: the dense slope at 1k particles",
     "No exponent fitted: that needs two sizes of at least 10k, and lawine was measured at N = 1k."),
    ([1_000, 10_000], "### Scaling: the dense slope from 1k to 10k particles",
     "No exponent fitted: that needs two sizes of at least 10k, and lawine was measured at N = 1k, 10k."),
    ([1_000, 10_000, 100_000], "### Scaling: the dense slope from 1k to 100k particles",
     "Fitted exponent: time ~ N^1.20 (lawine; least squares in log-log over N = 10k, 100k)."),
])
def test_the_scaling_section_describes_the_sizes_that_ran(sizes, heading, fit):
    rows = [_lawine_row(n, 3e-4 * n ** 1.2) for n in sizes]
    ns, ms = sizes, [r["ms_per_step"] for r in rows]
    b = scaling.fit_exponent(ns, ms)
    data = {"command": "lawine bench scaling --max-n 1000", "rows": rows, "ratios": scaling.ratios(rows),
            "exponent": None if math.isnan(b) else b, "exponent_sizes": scaling.fit_sizes(ns, ms)}
    text = scaling.markdown(data, {})
    assert text.splitlines()[0] == heading
    assert fit in text.splitlines() and "nan" not in text and "1M" not in text


def test_ratios_divide_reference_time_by_lawine_time():
    rows = [{"impl": "lawine", "n": 1000, "ms_per_step": 2.0}, {"impl": "python", "n": 1000, "ms_per_step": 50.0}]
    (r,) = scaling.ratios(rows)
    assert r["python_speedup"] == 25.0 and r["esper_speedup"] is None


def test_targets_compare_the_matching_rows_with_the_issue_limits():
    rows = [
        {"impl": "lawine", "n": 100_000, "threads": 1, "ms_per_step": 19.0, "min_ms_per_step": 18.0,
         "steps_per_s": 52.6, "first_step_s": 0.1, "peak_rss_mb": 200.0, "per_system_ms": {"narrowphase": 9.0}},
        {"impl": "lawine-parallel", "n": 100_000, "threads": 2, "ms_per_step": 12.5, "min_ms_per_step": 12.0,
         "per_system_ms": {"narrowphase": 6.0}},
        {"impl": "lawine", "n": 1_000_000, "threads": 1, "error": "timed out"},  # not measured: no verdict
    ]
    got = {(t["n"], t["threads"]): (t["target_ms"], t["met"]) for t in scaling.targets({"rows": rows})}
    assert got == {(100_000, 1): (20.0, True), (100_000, 2): (12.0, False)}
    text = scaling.markdown({"command": "lawine bench scaling", "rows": rows, "parallel_threads": 2}, {})
    assert "| 100,000 | 2 | 12 | 12.5 | **not met** |" in text


def test_time_lawine_reports_total_and_per_system_times(mini):
    out = scaling.time_lawine(200, repeats=5)
    assert out["samples"] >= 5 and out["particles_at_end"] <= 200
    assert set(out["per_system_ms"]) == {"gravity", "drag", "integrate", "broadphase", "narrowphase", "terrain"}
    # the systems' own timers cannot add up to more than the whole step
    assert sum(out["per_system_ms"].values()) <= out["ms_per_step"] * 1.05
    assert out["peak_rss_mb"] > 0


def test_reference_scene_carries_the_same_particles_terrain_and_drag(mini):
    scene = _mini_slope(50)
    try:
        ref = scaling.reference_scene(scene)
        snap = scene.snapshot()
        from components.terrain import Terrain

        ((_, (terrain,)),) = scene.components(Terrain)
        assert np.array_equal(ref.position, snap["position"])
        assert np.array_equal(ref.heightmap.heights, terrain.heights)
        assert ref.drag_rate == pytest.approx(np.mean(0.002 / snap["mass"]))
        assert ref.restitution == pytest.approx(0.5) and ref.friction == pytest.approx(0.3)
    finally:
        scene.close()


@pytest.mark.parametrize("impl", ["python", "esper"])
def test_time_reference_runs_both_references(mini, impl):
    out = scaling.time_reference(impl, 100)
    assert out["samples"] >= 5 and out["ms_per_step"] > 0


def test_scaling_says_not_available_without_the_dense_slope(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(scaling, "_dense_slope", lambda: None)
    args = argparse.Namespace(max_n=1000, threads=1, ref_budget=1.0, quick=True, repeats=5)
    assert scaling.run(args, tmp_path) == 0
    assert "not available yet" in capsys.readouterr().out
    assert not (tmp_path / "scaling.json").exists()
