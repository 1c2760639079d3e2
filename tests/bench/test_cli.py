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


def test_bench_without_a_part_is_an_input_error_listing_the_parts():
    done = run_lawine("bench")
    assert done.returncode == 2
    for part in ("accuracy", "scaling", "stress", "render", "readme", "all"):
        assert f"lawine bench {part}" in done.stderr, done.stderr


def test_bench_readme_writes_the_fragment(tmp_path):
    from benchmarks.report import write_json

    # a folder without any results (a mistyped --out) is refused: the published tables stay
    (tmp_path / "README.md").write_text("published\n")
    refused = run_lawine("bench", "readme", "--out", str(tmp_path / "none"), "--root", str(tmp_path))
    assert refused.returncode == 2 and "no benchmark results" in refused.stderr, refused.stderr
    assert not (tmp_path / "docs").exists() and (tmp_path / "README.md").read_text() == "published\n"
    write_json(tmp_path / "some" / "stress.json", {
        "command": "lawine bench stress", "machine": {"cpu": "TestCPU", "cores": 2},
        "cases": [{"case": "clock-spikes", "steps": 10, "result": "pass", "worst": "max 5 steps per frame"}],
    })
    done = run_lawine("bench", "readme", "--out", str(tmp_path / "some"), "--root", str(tmp_path))
    assert done.returncode == 0, done.stderr
    text = (tmp_path / "docs" / "performance.md").read_text()
    assert text.startswith("# Performance and accuracy") and "Not run yet" in text and "clock-spikes" in text


def test_bench_readme_rewrites_the_checkout_not_the_folder_it_runs_in(tmp_path):
    """Run from another folder without --root, it goes for the checkout beside benchmarks/ (refused
    here: that folder has no results) and writes nothing where it was run."""
    done = run_lawine("bench", "readme", "--out", str(tmp_path / "none"), cwd=tmp_path)
    assert done.returncode == 2 and "no benchmark results" in done.stderr, done.stderr
    assert not list(tmp_path.iterdir())
    done = run_lawine("bench", "readme", "--out", str(tmp_path), "--root", str(tmp_path / "elsewhere"))
    assert done.returncode == 2 and "no README.md in" in done.stderr, done.stderr


def test_bench_refuses_an_unwritable_out_folder_before_running(tmp_path):
    (tmp_path / "afile").write_text("")
    r = run_lawine("bench", "stress", "--out", str(tmp_path / "afile"))
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line == f"lawine: error: --out {tmp_path / 'afile'}: cannot write results: exists and is not a folder"


def test_bench_refuses_absurd_sizes_and_budgets_before_running(tmp_path):
    for flags, message in ((("--max-n", "0"), "--max-n: expected at least 1000 particles, found 0"),
                           (("--ref-budget", "nan"), "--ref-budget: expected a number of seconds > 0, found nan"),
                           (("--threads", "0"), "--threads: expected 1 to 1024")):
        r = run_lawine("bench", "scaling", "--out", str(tmp_path / "out"), *flags)
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        (line,) = r.stderr.strip().splitlines()
        assert line.startswith(f"lawine: error: {message}"), line
        assert not (tmp_path / "out").exists()
