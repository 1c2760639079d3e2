"""The `lawine bench` command: cheap to import, clear about what is missing."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

import pytest
from conftest import ROOT, run_lawine

from bench.part_results import part_results, write_parts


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
    write_json(tmp_path / "some" / "stress.json", part_results("stress"))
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


@pytest.mark.parametrize(("text", "says"), [
    ('{"machine": ', "not valid JSON (Expecting value at line 1 column 13; cut short?)"),
    ("{}", "not stress results as this version writes them (no part, command, options, quick"),
])
def test_bench_readme_answers_broken_results_with_one_line(tmp_path, text, says):
    (tmp_path / "README.md").write_text("published\n")
    out = write_parts(tmp_path / "out", "accuracy")
    (out / "stress.json").write_text(text)
    r = run_lawine("bench", "readme", "--out", str(out), "--root", str(tmp_path))
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith(f"lawine: error: --out {out / 'stress.json'}: ") and says in line, line
    assert (tmp_path / "README.md").read_text() == "published\n" and not (tmp_path / "docs").exists()


def test_bench_readme_takes_no_timing_options(tmp_path):
    """readme times nothing: --repeats (or --quick) there is a mistake, said once, not a note about medians."""
    r = run_lawine("bench", "readme", "--repeats", "1", "--out", str(tmp_path), "--root", str(tmp_path))
    assert r.returncode == 2
    (line,) = r.stderr.strip().splitlines()
    assert "unrecognized arguments: --repeats 1" in line and "raised to" not in r.stderr


def _bench(monkeypatch, part, *argv):
    """``lawine bench PART ARGV`` in this process, with the part's work replaced by a recorder."""
    from benchmarks import accuracy
    from engine import cli

    calls = []
    monkeypatch.setattr(accuracy, "run", lambda args, out: calls.append(args) or 0)
    rc = cli.main(["bench", part, *argv])
    return rc, calls


@pytest.mark.parametrize("repeats", ["1", "1000000000"])
def test_bench_refuses_too_few_or_too_many_repeats_before_any_work(monkeypatch, tmp_path, capsys, repeats):
    rc, calls = _bench(monkeypatch, "accuracy", "--repeats", repeats, "--out", str(tmp_path / "out"))
    assert rc == 2 and calls == []
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line == ("lawine: error: --repeats: expected 5 to 10000 timed runs per point (a median of fewer says "
                    f"little), found {repeats}")


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux's /proc")
@pytest.mark.parametrize("out", ["/proc/nope", "/proc"])
def test_an_out_folder_in_proc_is_refused_for_what_it_is(monkeypatch, capsys, out):
    """/proc exists; a folder (or file) just cannot be made in it. The system's own answer to mkdir there,
    "No such file or directory", said of /proc, would be false."""
    rc, calls = _bench(monkeypatch, "accuracy", "--out", out)
    assert rc == 2 and calls == []
    (line,) = capsys.readouterr().err.strip().splitlines()
    made = "a folder" if out != "/proc" else "a file"
    assert line.startswith(f"lawine: error: --out {out}: cannot write results: ")
    assert (f"/proc exists, but {made} cannot be made in it" in line
            or "/proc is not a writable folder" in line), line  # (the latter where os.access says no)


def test_bench_render_passes_repeats_as_frames(monkeypatch, tmp_path):
    from benchmarks import cli as bench_cli
    from benchmarks import render

    got = {}
    monkeypatch.setattr(render, "run_render_bench", lambda **kw: got.update(kw) or {})
    args = argparse.Namespace(quick=False, repeats=7)
    assert bench_cli._run_render(args, tmp_path) == 0
    assert got == {"out_dir": tmp_path, "quick": False, "repeats": 7}


@pytest.mark.parametrize(("module", "argv", "says"), [
    ("render", ["--size", "abc"], "argument --size: expected WIDTHxHEIGHT in pixels"),
    ("kernel_profile", ["--n", "0"], "argument --n: expected an integer >= 1, found '0'"),
    ("kernel_profile", ["--steps", "0"], "argument --steps: expected an integer >= 1, found '0'"),
    ("threading_layers", ["--n", "0"], "argument --n: expected an integer >= 1, found '0'"),
    ("threading_layers", ["--steps", "x"], "argument --steps: expected an integer >= 1, found 'x'"),
    ("engine_overhead", ["--blocks", "0"], "argument --blocks: expected an integer >= 1, found '0'"),
    ("engine_overhead", ["--systems", "0"], "argument --systems: expected an integer >= 1, found '0'"),
    ("engine_overhead", ["--particles", "5", "--blocks", "10"], "--blocks 10: more blocks than --particles 5"),
    ("engine_overhead", ["--particles", "100", "--blocks", "2", "--scene", "nope.toml"],
     "nope.toml: scene file not found"),
])
def test_the_studies_run_as_modules_answer_bad_input_with_one_line(module, argv, says):
    done = subprocess.run([sys.executable, "-m", f"benchmarks.{module}", *argv], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith(f"python -m benchmarks.{module}: error: {says}"), line


def test_threading_layers_says_which_configuration_failed(monkeypatch, capsys):
    from benchmarks import threading_layers

    # a configuration the dense slope refuses (0 threads): its process fails, and the study says so
    monkeypatch.setattr(threading_layers, "CONFIGS", (("broken", 0, {}),))
    assert threading_layers.main(["--n", "50", "--steps", "1", "--no-contention"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("python -m benchmarks.threading_layers: error: the broken run failed (exit 2): ")
    assert "--threads must be >= 1" in line
