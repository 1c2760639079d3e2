"""The `lawine bench` command: cheap to import, clear about what is missing."""

from __future__ import annotations

import subprocess
import sys

from conftest import ROOT, run_lawine


def test_importing_the_bench_cli_loads_no_numeric_libraries():
    code = ("import benchmarks.cli, sys; "
            "print(sorted(m for m in ('numpy', 'numba', 'esper', 'matplotlib') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_bench_help_lists_every_part():
    done = run_lawine("bench", "--help")
    assert done.returncode == 0
    for part in ("accuracy", "scaling", "stress", "render", "all", "readme"):
        assert part in done.stdout


def test_bench_without_a_part_is_an_input_error():
    done = run_lawine("bench")
    assert done.returncode == 2


def test_bench_readme_writes_the_fragment(tmp_path):
    done = run_lawine("bench", "readme", "--out", str(tmp_path / "none"), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    text = (tmp_path / "docs" / "performance.md").read_text()
    assert text.startswith("# Performance and accuracy") and "Not run yet" in text
