"""benchmarks.timing and benchmarks.report: medians, warm-up, atomic files, the README block."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from bench.part_results import part_results, write_parts
from benchmarks import report
from benchmarks.cli import PARTS
from benchmarks.report import (
    BEGIN,
    END,
    block_of,
    command_line,
    provenance,
    published_sections,
    replace_block,
    section_marker,
    write_csv,
    write_json,
    write_readme,
)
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


def _checkout(tmp_path):
    """A checkout with a README holding the bench markers; returns (root, README text)."""
    root = tmp_path / "checkout"
    root.mkdir()
    text = f"# x\n{BEGIN}\nstale\n{END}\nrest\n"
    (root / "README.md").write_text(text)
    return root, text


def test_write_readme_fills_the_block_from_the_json_files(tmp_path):
    root, _ = _checkout(tmp_path)
    out = write_parts(tmp_path / "bench-out", "stress")
    written = write_readme(out, root)
    readme = (root / "README.md").read_text()
    assert "stale" not in readme and readme.endswith(f"{END}\nrest\n")
    assert "| clock-spikes | 10 | pass | max 5 steps per frame |" in readme
    assert "TestCPU" in readme and "lawine bench stress" in readme
    assert "Not run yet: `lawine bench accuracy`" in readme  # nothing published for it yet
    assert (root / "docs" / "performance.md") in written


def test_write_readme_writes_the_pages_as_one_set(tmp_path, monkeypatch):
    """A README that cannot be written (a read-only file system, here its check): docs/performance.md is
    not written either (the pages were written one after the other, and a failure on the last left them
    disagreeing)."""
    import engine.output as output

    root, text = _checkout(tmp_path)
    out = write_parts(tmp_path / "bench-out", "stress")
    real = output.check_writable

    def read_only_readme(path):
        if path.name == "README.md":
            raise LawineError(f"{path}: cannot write: Read-only file system")
        return real(path)

    monkeypatch.setattr(output, "check_writable", read_only_readme)
    with pytest.raises(LawineError, match=r"README\.md: cannot write"):
        write_readme(out, root)
    assert (root / "README.md").read_text() == text and not (root / "docs" / "performance.md").exists()


def _refused(tmp_path, part, data, match):
    """write_readme on a folder whose ``part`` JSON is ``data`` (text: written as it is) must refuse with
    one line naming the part's file, and leave the README alone."""
    root, text = _checkout(tmp_path)
    out = write_parts(tmp_path / "bench-out", *[p for p in PARTS if p != part])
    path = out / f"{part}.json"
    if isinstance(data, str):
        path.write_text(data)
    else:
        write_json(path, data)
    with pytest.raises(LawineError, match=match) as err:
        write_readme(out, root)
    (line,) = str(err.value).splitlines()
    assert line.startswith(f"--out {path}: ") and line.endswith(f"rerun `lawine bench {part}`; nothing written")
    assert (root / "README.md").read_text() == text and not (root / "docs").exists()


@pytest.mark.parametrize("part", ["accuracy", "stress"])
def test_write_readme_refuses_quick_results(tmp_path, part):
    """Quick numbers are for trying a command: a part run with --quick is never published, whatever
    the command line looked like (an abbreviation such as --qui is recorded as quick: true)."""
    data = part_results(part, quick=True, command=f"lawine bench {part} --qui", options={"quick": True})
    _refused(tmp_path, part, data, r"made with --quick \(lawine bench \S+ --qui\)")


@pytest.mark.parametrize("part", PARTS)
def test_write_readme_refuses_results_that_do_not_say_how_they_were_made(tmp_path, part):
    """Results without the quick flag, the completion mark or the command (an older version's, or
    ``python -m benchmarks.render`` before it recorded them) are not published under a guessed label."""
    data = part_results(part)
    for key in ("quick", "complete", "command"):
        del data[key]
    _refused(tmp_path, part, data, "not [a-z]+ results as this version writes them \\(no command, quick, complete;")


def test_write_readme_refuses_an_interrupted_run_and_says_what_it_lacks(tmp_path):
    data = part_results("accuracy", complete=False, planned=["linear-drag", "bounce", "runout"],
                        done=["linear-drag"])
    _refused(tmp_path, "accuracy", data,
             r"the accuracy run did not finish \(lawine bench accuracy; 1 of 3 done, not done: bounce, runout\)")


@pytest.mark.parametrize(("text", "match"), [
    ('{"machine": ', r"not valid JSON \(Expecting value at line 1 column 13; cut short\?\)"),
    ("{}", "not scaling results as this version writes them"),
    ("[1, 2]", r"not scaling results \(a JSON list, not an object\)"),
    ('{"part": "stress"}', "holds the results of `lawine bench stress`, not of scaling"),
])
def test_write_readme_refuses_unreadable_results_in_one_line(tmp_path, text, match):
    _refused(tmp_path, "scaling", text, match)


def test_write_readme_refuses_results_of_a_shape_it_cannot_read(tmp_path):
    data = part_results("scaling", rows=[{"impl": "lawine"}])  # a row without its numbers
    _refused(tmp_path, "scaling", data, r"scaling results this version cannot read \(KeyError: 'n'\)")


@pytest.mark.parametrize(("field", "value"), [("machine", "x"), ("figures", 5), ("done", 5), ("command", 7)])
def test_write_readme_refuses_provenance_fields_of_the_wrong_kind(tmp_path, field, value):
    """A provenance field of the wrong kind (a review: machine "x", figures 5, done 5 raised tracebacks)
    is refused in one line, as a missing one is."""
    data = part_results("stress", **({"complete": False} if field == "done" else {}))
    data[field] = value
    _refused(tmp_path, "stress", data, rf"not stress results as this version writes them \(no {field};")


def test_a_part_without_results_keeps_its_published_section_and_figures(tmp_path):
    """On a fresh clone bench-out/ is empty: `lawine bench stress && lawine bench readme` must replace the
    stability table and leave the other published sections, and their figures, as they are."""
    root, _ = _checkout(tmp_path)
    first = write_parts(tmp_path / "first", *PARTS)
    (first / "work_precision.png").write_bytes(b"png of the accuracy run")
    write_json(first / "accuracy.json", part_results("accuracy", figures=["work_precision.png"]))
    write_readme(first, root)
    docs = root / "docs" / "performance.md"
    before = published_sections(docs.read_text())
    assert set(before) == set(PARTS) and "![work-precision diagram](img/work_precision.png)" in before["accuracy"]
    readme_before = published_sections(block_of((root / "README.md").read_text()))

    second = tmp_path / "second"
    write_json(second / "stress.json", part_results(
        "stress", cases=[{"case": "nan-guard", "steps": 4, "result": "pass", "worst": "caught"}]))
    write_readme(second, root)
    after = published_sections(docs.read_text())
    assert {p: after[p] for p in PARTS if p != "stress"} == {p: before[p] for p in PARTS if p != "stress"}
    assert "| nan-guard | 4 | pass | caught |" in after["stress"] and "clock-spikes" not in after["stress"]
    readme_after = published_sections(block_of((root / "README.md").read_text()))
    assert readme_after["accuracy"] == readme_before["accuracy"]
    assert "](docs/img/work_precision.png)" in readme_after["accuracy"]
    assert (root / "docs" / "img" / "work_precision.png").read_bytes() == b"png of the accuracy run"
    assert "Not run yet" not in docs.read_text()


LEGACY = """# Performance and accuracy

Everything below is generated by `lawine bench all` (or `make bench`) and copied in by `lawine bench readme`.

Measured on OldOS, CPU OldCPU (2 cores); 2026-12-12 18:48 UTC.

### Accuracy: error against run time

Produced by `lawine bench all`.

![work-precision diagram](img/work_precision.png)

| case | closed form |
|---|---|
| linear-drag | x(t) closed form |

_Run 2026-12-12 18:48 UTC, 1-minute load average 0.35._

### Scaling: the dense slope from 1k to 1M particles

| N | ms/step (median) |
|---|---|
| 1,000 | 0.766 |

_Run 2026-12-12 19:05 UTC, 1-minute load average 0.55._

### Stability suite

| bounce-drift | 100,000 | pass | energy drift 1.85e-13 |

### Rendering

| 10,000 | 119 | 8.4 |
"""


def test_sections_published_before_the_part_markers_are_kept_too(tmp_path):
    root, _ = _checkout(tmp_path)
    (root / "docs").mkdir()
    (root / "docs" / "performance.md").write_text(LEGACY)
    write_readme(write_parts(tmp_path / "out", "stress"), root)
    text = (root / "docs" / "performance.md").read_text()
    sections = published_sections(text)
    assert sections["accuracy"].startswith("### Accuracy: error against run time")
    assert "_Run 2026-12-12 18:48 UTC, 1-minute load average 0.35._" in sections["accuracy"]
    assert "| 1,000 | 0.766 |" in sections["scaling"] and "| 10,000 | 119 | 8.4 |" in sections["render"]
    assert "bounce-drift" not in text and "clock-spikes" in sections["stress"]
    # the old header said the machine once for all sections: each kept section now says it itself
    # (the header goes: the new stress section names its own), so no number is left without one
    header = text.split(section_marker("accuracy"))[0]
    assert "OldCPU" not in header and "OldCPU" not in sections["stress"]
    for kept in ("accuracy", "scaling", "render"):
        assert sections[kept].endswith("_Measured on OldOS, CPU OldCPU (2 cores) (the page's header said so for all "
                                       "its sections)._")


def test_every_section_names_its_own_machine_and_revision(tmp_path):
    root, _ = _checkout(tmp_path)
    out = write_parts(tmp_path / "out", "accuracy", cpu="CPU-of-accuracy")
    write_parts(out, "stress", cpu="CPU-of-stress", machine={
        "cpu": "CPU-of-stress", "cores": 16, "platform": "OtherOS", "date": "2026-02-02 02:02 UTC",
        "revision": "fedcba987654 + uncommitted changes", "load_average_1min": 1.5})
    write_readme(out, root)
    text = (root / "docs" / "performance.md").read_text()
    sections = published_sections(text)
    header = text.split(section_marker("accuracy"))[0]
    assert "CPU-of" not in header
    assert "CPU CPU-of-accuracy (2 cores)" in sections["accuracy"] and "CPU-of-stress" not in sections["accuracy"]
    last = sections["stress"].splitlines()[-1]
    assert last.startswith("_Run 2026-02-02 02:02 UTC on OtherOS, CPU CPU-of-stress (16 cores)")
    assert "code at fedcba987654 + uncommitted changes; 1-minute load average 1.5 at the start._" in last


def test_the_render_section_names_the_recorded_command_and_multisampling(tmp_path):
    root, _ = _checkout(tmp_path)
    out = write_parts(tmp_path / "out", "render", command="python -m benchmarks.render --samples 4 --out x",
                      msaa_samples=4, options={"quick": False, "frames": 20})
    write_readme(out, root)
    section = published_sections((root / "docs" / "performance.md").read_text())["render"]
    assert "Produced by `python -m benchmarks.render --samples 4 --out x`: 1280x720, 4x multisampling" in section
    assert "median of 20 frames after 3 warm-up frames" in section


def test_the_command_is_recorded_as_it_would_be_typed(tmp_path):
    root = Path(report.__file__).resolve().parent.parent
    assert command_line([str(root / "benchmarks" / "render.py"), "--quick"]) == "python -m benchmarks.render --quick"
    assert command_line([str(root / ".venv" / "bin" / "lawine"), "bench", "all"]) == "lawine bench all"
    assert command_line([str(root / "engine" / "cli.py"), "bench"]) == "lawine bench"


def test_provenance_records_the_options_and_the_quick_flag_and_starts_incomplete():
    made = provenance("scaling", {"quick": True, "max_n": 1000})
    assert made["part"] == "scaling" and made["quick"] is True and made["complete"] is False
    assert made["options"] == {"quick": True, "max_n": 1000} and made["done"] == [] and made["figures"] == []
    assert {"cpu", "date", "revision"} <= set(made["machine"])


def test_write_readme_refuses_a_figure_it_cannot_read_and_writes_nothing(tmp_path):
    # (a folder where the figure was: IsADirectoryError's traceback, after some images were copied)
    root, text = _checkout(tmp_path)
    out = write_parts(tmp_path / "bench-out", "stress", figures=["work_precision.png"])
    (out / "work_precision.png").mkdir()
    with pytest.raises(LawineError) as err:
        write_readme(out, root)
    (line,) = str(err.value).splitlines()
    assert line.startswith(f"--out {out / 'work_precision.png'}: cannot read the figure: ")
    assert line.endswith("nothing written")
    assert (root / "README.md").read_text() == text and not (root / "docs").exists()


def test_write_readme_says_when_the_readme_has_no_block(tmp_path, capsys):
    root, _ = _checkout(tmp_path)
    (root / "README.md").write_text("# x\nno markers here\n")
    write_readme(write_parts(tmp_path / "bench-out", "stress"), root)
    assert (root / "README.md").read_text() == "# x\nno markers here\n"
    assert f"{root / 'README.md'} has no {BEGIN} ... {END} block: left alone" in capsys.readouterr().out
