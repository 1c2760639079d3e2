"""Results as each part of ``lawine bench`` writes them (:func:`benchmarks.report.provenance`), for the tests
of ``lawine bench readme``: complete, not quick, on a named test machine."""

from __future__ import annotations

from pathlib import Path
from typing import Any

#: the smallest body each part's markdown reads
BODIES: dict[str, dict[str, Any]] = {
    "accuracy": {"cases": {"y": {"title": "t", "unavailable": ["terrain"]}}},
    "scaling": {"threads": 1, "memory_method": "VmHWM", "exponent": None, "exponent_sizes": [], "ratios": [],
                "rows": [{"impl": "lawine", "n": 1000, "ms_per_step": 1.0, "min_ms_per_step": 0.9,
                          "steps_per_s": 1000.0, "first_step_s": 0.5, "peak_rss_mb": 150.0,
                          "per_system_ms": {"gravity": 0.1}}]},
    "stress": {"cases": [{"case": "clock-spikes", "steps": 10, "result": "pass", "worst": "max 5 steps per frame"}]},
    "render": {"width": 1280, "height": 720, "msaa_samples": 0, "renderer": "llvmpipe", "timing": "median",
               "results": [{"flakes": 10000, "frame_ms": 70.4, "fps": 14.2, "ms": {"shadow": 15.4}}]},
}


def part_results(part: str, cpu: str = "TestCPU", **fields: Any) -> dict[str, Any]:
    """A complete, non-quick result of ``part`` as measured on ``cpu``; ``fields`` override any key."""
    data: dict[str, Any] = {
        "part": part, "command": f"lawine bench {part}", "options": {"quick": False}, "quick": False,
        "complete": True, "planned": ["all"], "done": ["all"], "figures": [],
        "machine": {"cpu": cpu, "cores": 2, "platform": "TestOS", "date": "2026-01-01 00:00 UTC",
                    "revision": "0123456789ab"},
        **BODIES[part],
    }
    data.update(fields)
    return data


def write_parts(folder: Path, *parts: str, **fields: Any) -> Path:
    """``folder/<part>.json`` for each part; returns the folder."""
    from benchmarks.report import write_json

    for part in parts:
        write_json(folder / f"{part}.json", part_results(part, **fields))
    return folder
