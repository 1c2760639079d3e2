"""Writing benchmark results: atomic files, where and how they were made, the README block.

Every part of ``lawine bench`` writes its outputs as it goes, each through a
temporary file in the same folder and :func:`os.replace` (atomic on POSIX), so
an interrupted run (Ctrl-C) leaves the finished cases complete and never a
half-written file.

* ``bench-out/<part>.json``: everything measured, and how it was made
  (:func:`provenance`): ``part``, the ``command`` as typed, the ``options``
  it ran with (as parsed: ``--qui`` is recorded as ``quick: true``), ``quick``,
  the ``machine`` (:func:`machine_info`, with the code revision), the
  ``planned`` and ``done`` cases or sizes, ``figures`` (the PNGs this run
  wrote) and ``complete`` -- false until the last case *and* the figure are
  written, so the JSON of an interrupted run says so.
* ``bench-out/<part>.csv``: the same rows flat, for a spreadsheet.
* ``bench-out/*.png``: figures (matplotlib is optional -- the ``bench``
  extra -- and imported only here, lazily; JSON and CSV never need it).

``lawine bench readme`` turns the JSON files into a markdown fragment:
``docs/performance.md`` in full, and the same text between the
``<!-- bench:begin -->`` and ``<!-- bench:end -->`` markers of ``README.md``
(only that block is replaced; without the markers README.md is left alone).
Each part's section starts with a ``<!-- bench:part NAME -->`` marker and
ends with the line saying when, on which machine and at which revision it
ran. The rules (:func:`write_readme`):

* results that are unreadable, of another shape, from a ``--quick`` run or
  from a run that did not finish are refused, one error line naming the part
  and the file, and nothing is written;
* a part without a JSON file keeps its published section (and its figures in
  ``docs/img/``) as it is, so ``lawine bench stress && lawine bench readme``
  replaces the stability table and nothing else;
* figures named by a part's ``figures`` are copied to ``docs/img/``.

Nothing in those tables is typed by hand.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import platform
import sys
from collections.abc import Iterable, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from engine.errors import LawineError

__all__ = [
    "BEGIN",
    "END",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_results",
    "command_line",
    "load_json",
    "machine_info",
    "new_figure",
    "plotting_available",
    "provenance",
    "published_sections",
    "read_results",
    "replace_block",
    "save_figure",
    "write_csv",
    "write_json",
    "write_readme",
]

BEGIN = "<!-- bench:begin -->"
END = "<!-- bench:end -->"

#: Figures copied into docs/img must stay small (the repository carries them).
MAX_FIGURE_BYTES = 200_000


# -- atomic files ---------------------------------------------------------------------------------
def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically, creating its folder (see :mod:`engine.output`)."""
    from engine.output import atomic_write_bytes as write

    return write(path, data, make_folder=True)


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def _jsonable(value: Any) -> Any:
    """numpy scalars/arrays to Python; non-finite floats to strings JSON can hold."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if hasattr(value, "tolist"):
        return _jsonable(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)  # "nan", "inf": valid JSON, still readable
    return value


def write_json(path: str | Path, data: Mapping[str, Any]) -> Path:
    return atomic_write_text(path, json.dumps(_jsonable(data), indent=2) + "\n")


def load_json(path: str | Path) -> dict[str, Any] | None:
    from engine.paths import exists

    path = Path(path)
    if not exists(path):
        return None
    return json.loads(path.read_text())


def write_csv(path: str | Path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str] | None = None) -> Path:
    """Rows (dicts) as CSV; columns default to the union of keys in first-seen order."""
    if columns is None:
        seen: dict[str, None] = {}
        for row in rows:
            for k in row:
                seen.setdefault(k, None)
        columns = list(seen)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: _jsonable(row.get(k, "")) for k in columns})
    return atomic_write_text(path, buf.getvalue())


# -- the machine ----------------------------------------------------------------------------------
def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _revision(root: Path | None = None) -> str:
    """The checkout's commit (12 hex digits), "+ uncommitted changes" when tracked files differ from it;
    "unknown" outside a git checkout or without git. Reads only: no index refresh, no lock taken."""
    import subprocess

    root = root or Path(__file__).resolve().parent.parent
    env = {**os.environ, "GIT_OPTIONAL_LOCKS": "0"}
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"], capture_output=True,
                              text=True, timeout=10, env=env)
        if head.returncode != 0:
            return "unknown"
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, env=env)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    changed = dirty.returncode != 0 or bool(dirty.stdout.strip())
    return head.stdout.strip() + (" + uncommitted changes" if changed else "")


def machine_info() -> dict[str, Any]:
    """Where a number was measured: platform, CPU model, cores, Python and library versions, the code
    revision, the date and how busy the machine was."""
    import numpy

    info: dict[str, Any] = {
        "platform": platform.platform(),
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "revision": _revision(),
        "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
    }
    if hasattr(os, "getloadavg"):
        # other work on the machine skews timings; say how busy it was when the part started
        info["load_average_1min"] = round(os.getloadavg()[0], 2)
    try:
        import numba

        info["numba"] = numba.__version__
    except ImportError:  # pragma: no cover
        info["numba"] = "not installed"
    try:
        import esper

        info["esper"] = getattr(esper, "__version__", "installed")
    except ImportError:  # pragma: no cover
        info["esper"] = "not installed"
    return info


def command_line(argv: Sequence[str] | None = None) -> str:
    """The command as typed, for the "Produced by" notes: ``lawine bench ...`` for the console script
    (or ``python -m engine.cli``), ``python -m benchmarks.render ...`` for a module run as a script."""
    argv = list(sys.argv if argv is None else argv)
    if argv:
        first = Path(argv[0])
        if first.name in ("lawine", "__main__.py") or (first.name == "cli.py" and first.parent.name == "engine"):
            argv[0] = "lawine"
        elif first.suffix == ".py" and first.parent.name == "benchmarks":
            argv[0] = f"python -m benchmarks.{first.stem}"
    return " ".join(argv)


def provenance(part: str, options: Mapping[str, Any]) -> dict[str, Any]:
    """The head of a part's JSON: what made it, with ``complete`` false until the part sets it.

    ``options`` are the settings the part actually ran with, as parsed (so an abbreviation such as
    ``--qui`` shows up as ``quick: true``); ``quick`` is copied to the top level, where ``lawine bench
    readme`` looks for it. ``planned`` and ``done`` list the cases or sizes; ``figures`` the PNGs written."""
    return {
        "part": part, "command": command_line(), "options": dict(options), "quick": bool(options.get("quick")),
        "complete": False, "planned": [], "done": [], "figures": [], "machine": machine_info(),
    }


# -- figures --------------------------------------------------------------------------------------
def plotting_available() -> bool:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def new_figure(ncols: int = 1, nrows: int = 1, size: tuple[float, float] = (9.0, 4.0)):
    """A matplotlib figure with the non-interactive Agg backend; None when matplotlib is missing."""
    if not plotting_available():
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(nrows, ncols, figsize=size, squeeze=False)
    return fig, axes


def save_figure(fig: Any, path: str | Path, command: str, dpi: int = 90) -> Path:
    """Save a figure atomically, stamped with the command that produced it, and close it."""
    import matplotlib.pyplot as plt

    fig.text(0.995, 0.005, f"produced by: {command}", ha="right", va="bottom", fontsize=7, color="0.4")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


# -- markdown -------------------------------------------------------------------------------------
def md_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for row in rows:
        lines.append("| " + " | ".join(str(c) for c in row) + " |")
    return "\n".join(lines)


def fmt(x: Any, digits: int = 3) -> str:
    """A number for a table: 3 significant digits, '-' for missing, 'nan'/'inf' spelled out."""
    if x is None or x == "":
        return "-"
    if isinstance(x, str):
        return x
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, int):
        return f"{x:,}"
    if not math.isfinite(x):
        return str(x)
    if x != 0 and (abs(x) < 1e-3 or abs(x) >= 1e7):
        return f"{x:.{digits - 1}e}"
    if abs(x) >= 10 ** digits:
        return f"{x:,.0f}"
    return f"{x:.{digits}g}"


def machine_markdown(info: Mapping[str, Any]) -> str:
    """The line closing a part's section: when, on what, at which revision, how busy."""
    load = (f"; 1-minute load average {info['load_average_1min']} at the start"
            if "load_average_1min" in info else "")
    return (
        f"_Run {info.get('date', '?')} on {info.get('platform', '?')}, CPU {info.get('cpu', '?')} "
        f"({info.get('cores', '?')} cores); Python {info.get('python', '?')}, numpy {info.get('numpy', '?')}, "
        f"numba {info.get('numba', '?')}, esper {info.get('esper', '?')}; code at {info.get('revision', 'unknown')}"
        f"{load}._"
    )


def replace_block(text: str, block: str) -> str | None:
    """``text`` with the part between the bench markers replaced by ``block``; None without markers."""
    start = text.find(BEGIN)
    end = text.find(END, start + len(BEGIN)) if start >= 0 else -1
    if start < 0 or end < 0:
        return None
    return text[: start + len(BEGIN)] + "\n" + block.strip() + "\n" + text[end:]


def block_of(text: str) -> str | None:
    """What lies between the bench markers of ``text``; None without them."""
    start = text.find(BEGIN)
    end = text.find(END, start + len(BEGIN)) if start >= 0 else -1
    return None if start < 0 or end < 0 else text[start + len(BEGIN): end]


# -- the parts' sections --------------------------------------------------------------------------
#: part -> (the heading its section had before sections were marked, the key holding its results, type)
SECTIONS: dict[str, tuple[str, str, type]] = {
    "accuracy": ("### Accuracy", "cases", dict),
    "scaling": ("### Scaling", "rows", list),
    "stress": ("### Stability suite", "cases", list),
    "render": ("### Rendering", "results", list),
}
#: the keys every part's JSON has (:func:`provenance`)
REQUIRED = ("part", "command", "options", "quick", "complete", "planned", "done", "figures", "machine")


def section_marker(name: str) -> str:
    return f"<!-- bench:part {name} -->"


def published_sections(text: str) -> dict[str, str]:
    """The parts' sections in a published fragment (docs/performance.md, or the README block), by part.

    A section runs from its ``<!-- bench:part NAME -->`` marker to the next marker or the end. Text
    written before the markers existed is split at the parts' headings (:data:`SECTIONS`) instead."""
    import re

    marks = list(re.finditer(r"^<!-- bench:part ([a-z]+) -->[ \t]*$", text, flags=re.MULTILINE))
    found: dict[str, str] = {}
    if marks:
        for mark, after in zip(marks, [*marks[1:], None]):
            body = text[mark.end(): after.start() if after else len(text)].strip()
            if mark.group(1) in SECTIONS and body:
                found[mark.group(1)] = body
        return found
    current: str | None = None  # the header above the first section belongs to no part
    lines: dict[str, list[str]] = {}
    machine = ""  # such a page said the machine once, in its header, for all its sections
    for line in text.splitlines():
        if current is None and line.startswith("Measured on "):
            machine = line.removeprefix("Measured on ").split(";", 1)[0].strip().rstrip(".")
        if line.startswith("### "):  # a part's heading starts its section; another ### stays in it
            current = next((n for n, (head, _, _) in SECTIONS.items() if line.startswith(head)), current)
        if current is not None:
            lines.setdefault(current, []).append(line)
    found = {name: "\n".join(body).strip() for name, body in lines.items() if "\n".join(body).strip()}
    if machine:  # (kept without the header, the section says its machine itself)
        found = {name: f"{body}\n\n_Measured on {machine} (the page's header said so for all its sections)._"
                 for name, body in found.items()}
    return found


def _refuse(path: Path, name: str, why: str) -> LawineError:
    from engine.errors import LawineError

    return LawineError(f"--out {path}: {why}: rerun `lawine bench {name}`; nothing written")


def read_results(out_dir: Path, name: str) -> dict[str, Any] | None:
    """``out_dir/<name>.json`` if it is there (None if not), checked to be publishable.

    Raises :class:`~engine.errors.LawineError`, one line naming the part and the file, when the file
    cannot be read, is not JSON, is not this part's results in the shape this version writes, was made
    by a ``--quick`` run, or is from a run that did not finish."""
    from engine.errors import LawineError
    from engine.paths import exists

    path = out_dir / f"{name}.json"
    if not exists(path):
        return None
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except OSError as err:
        raise LawineError(f"--out {path}: cannot read the {name} results: {err.strerror or err}; "
                          "nothing written") from None
    except UnicodeDecodeError:
        raise _refuse(path, name, f"not {name} results (not UTF-8 text)") from None
    except json.JSONDecodeError as err:
        raise _refuse(path, name, f"not {name} results: not valid JSON ({err.msg} at line {err.lineno} "
                                  f"column {err.colno}; cut short?)") from None
    check_results(name, path, data)
    return data


def check_results(name: str, path: Path, data: Any) -> None:
    """Refuse (:class:`~engine.errors.LawineError`) results that must not be published; see :func:`read_results`."""
    if not isinstance(data, dict):
        raise _refuse(path, name, f"not {name} results (a JSON {type(data).__name__}, not an object)")
    if data.get("part", name) != name:
        raise _refuse(path, name, f"holds the results of `lawine bench {data['part']}`, not of {name}")
    missing = [k for k in REQUIRED if k not in data]
    key, kind = SECTIONS[name][1:]
    if not isinstance(data.get(key), kind):
        missing.append(key)
    # (present but of the wrong kind: said as missing, not read into a traceback)
    kinds = {"command": str, "options": dict, "quick": bool, "complete": bool, "planned": list, "done": list,
             "figures": list, "machine": dict}
    missing += [k for k, want in kinds.items() if k in data and not isinstance(data[k], want)]
    if missing:
        raise _refuse(path, name, f"not {name} results as this version writes them (no {', '.join(missing)}; "
                                  "from an older version, or a stray file?)")
    if data["quick"] is not False:
        raise _refuse(path, name, f"made with --quick ({data['command']}): quick numbers are for trying the "
                                  "command, not for publishing")
    if data["complete"] is not True:
        done, planned = list(data["done"]), list(data["planned"])
        left = [p for p in planned if p not in done]
        raise _refuse(path, name, f"the {name} run did not finish ({data['command']}; {len(done)} of "
                                  f"{len(planned)} done" + (f", not done: {', '.join(map(str, left))}" if left else "")
                                  + ")")


def _figure_link(src: Path) -> str | None:
    """``img/NAME`` for a figure that can be copied to docs/img, else None (missing, or too big: said)."""
    from engine.paths import exists

    if not exists(src):
        print(f"lawine bench readme: {src} is not there; the section goes without it", file=sys.stderr)
        return None
    if src.stat().st_size > MAX_FIGURE_BYTES:
        print(f"lawine bench readme: {src} is {src.stat().st_size} bytes, too big for docs/img; not copied",
              file=sys.stderr)
        return None
    return f"img/{src.name}"


def part_section(name: str, data: Mapping[str, Any], out_dir: Path) -> tuple[str, list[Path]]:
    """A part's section (markdown, without its marker) and the figures it links, from checked results."""
    from benchmarks import accuracy, scaling, stress

    render = {"accuracy": accuracy.markdown, "scaling": scaling.markdown, "stress": stress.markdown,
              "render": _render_markdown}[name]
    links: dict[str, str] = {}
    figures: list[Path] = []
    for fig in data.get("figures") or []:
        src = out_dir / Path(str(fig)).name
        rel = _figure_link(src)
        if rel:
            links[src.name] = rel
            figures.append(src)
    try:
        body = render(data, links)
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as err:
        raise _refuse(out_dir / f"{name}.json", name,
                      f"{name} results this version cannot read ({type(err).__name__}: {err})") from None
    return body.rstrip() + "\n\n" + machine_markdown(data.get("machine") or {}), figures


HEADER = (
    "Each section below is generated by one part of `lawine bench` (`lawine bench all`, or `make bench`, runs "
    "them all) and copied in by `lawine bench readme`, which keeps the published section of a part it has no "
    "results for. Each section names the command that produced it and ends with the date, machine, code "
    "revision and load it ran at: the sections may come from different runs. Timings are medians of at least 5 "
    "timed runs after a warm-up run; numba compile time is reported apart."
)


def performance_markdown(sections: Mapping[str, str]) -> str:
    """The "Performance and accuracy" fragment: the header, then each part's section after its marker
    ("not run yet" for a part with neither results nor a published section)."""
    from benchmarks.cli import PARTS

    parts = ["# Performance and accuracy", "", HEADER, ""]
    for name in PARTS:
        body = sections.get(name) or f"### {name.capitalize()}\n\nNot run yet: `lawine bench {name}`."
        parts += [section_marker(name), body.strip(), ""]
    return "\n".join(parts).rstrip() + "\n"


def _render_markdown(data: Mapping[str, Any], links: Mapping[str, str]) -> str:
    """The renderer's results (benchmarks/render.py): median ms per frame part per flake count."""
    lines = ["### Rendering", ""]
    samples = data.get("msaa_samples", 0)
    msaa = f"{samples}x multisampling" if samples else "no multisampling"
    frames = (data.get("options") or {}).get("frames")
    timing = data.get("timing", "")
    if frames:
        timing += f", median of {frames} frames after {data.get('warmup_frames', 3)} warm-up frames"
    lines.append(f"Produced by `{data['command']}`: {data.get('width', '?')}x{data.get('height', '?')}, {msaa}, "
                 f"on {data.get('renderer', 'unknown renderer')}; {timing}.")
    lines.append("")
    results = data["results"]
    if not results:
        lines.append(str(data.get("note", "no results")))
        return "\n".join(lines)
    parts = list((results[0].get("ms") or {}).keys())
    head = ["flakes", "frame ms", "fps", *[f"{p} ms" for p in parts]]
    rows = [[fmt(r.get("flakes")), fmt(r.get("frame_ms")), fmt(r.get("fps")),
             *[fmt((r.get("ms") or {}).get(p)) for p in parts]] for r in results]
    lines.append(md_table(head, rows))
    if "upload_100k_ms" in data:
        lines += ["", f"Uploading 100k positions by pointer: {fmt(data['upload_100k_ms'])} ms."]
    return "\n".join(lines)


def _published(root: Path) -> dict[str, str]:
    """The sections published in ``root``: docs/performance.md's, else the README block's."""
    from engine.errors import LawineError
    from engine.paths import exists

    found: dict[str, str] = {}
    for path, fix in ((root / "README.md", True), (root / "docs" / "performance.md", False)):
        if not exists(path):
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as err:
            raise LawineError(f"{path}: cannot read the published sections: "
                              f"{getattr(err, 'strerror', None) or err}; nothing written") from None
        if fix:  # README's image links point into docs/img; performance.md's are relative to docs/
            text = (block_of(text) or "").replace("](docs/img/", "](img/")
        found.update(published_sections(text))  # performance.md last: it wins
    return found


def write_readme(out_dir: str | Path = "bench-out", root: str | Path = ".") -> list[Path]:
    """Regenerate docs/performance.md and the README block; return the files written.

    Every part's JSON in ``out_dir`` is checked first (:func:`read_results`): one that must not be
    published stops the command before anything is written. A part without a JSON keeps its published
    section as it is; a folder holding no results at all (a mistyped ``--out``) is refused."""
    from benchmarks.cli import PARTS
    from engine.errors import LawineError

    out_dir, root = Path(out_dir), Path(root)
    results = {name: read_results(out_dir, name) for name in PARTS}
    if all(data is None for data in results.values()):
        raise LawineError(f"--out {out_dir}: no benchmark results ({', '.join(f'{p}.json' for p in PARTS)}) in it: "
                          "run `lawine bench all` first; nothing written")
    docs = root / "docs"
    sections = _published(root)
    figures: list[Path] = []
    for name, data in results.items():
        if data is None:
            kept = "kept its published section" if name in sections else "no published section: 'not run yet'"
            print(f"lawine bench readme: no {name}.json in {out_dir}: {kept}")
            continue
        sections[name], figs = part_section(name, data, out_dir)
        figures += figs
    fragment = performance_markdown(sections)
    pictures = []
    for src in figures:  # (every figure read before anything is written: a bad one leaves the pages as they were)
        try:
            pictures.append((src.name, src.read_bytes()))
        except OSError as err:
            from engine.errors import LawineError

            raise LawineError(f"--out {src}: cannot read the figure: {err.strerror or err}; rerun the part that "
                              "makes it; nothing written") from None
    # every page and picture as one set (engine.output.atomic_write_all): a target that cannot be
    # written leaves all of them as they were, so the README and docs/performance.md never disagree
    files: dict[Path, bytes] = {docs / "img" / name: data for name, data in pictures}
    # docs/performance.md lives in docs/, so its image links are relative to docs/.
    files[docs / "performance.md"] = fragment.encode("utf-8")
    readme = root / "README.md"
    if readme.exists():
        # README has its own "## Performance and accuracy" heading above the block; sections become ###
        body = fragment.split("\n", 2)[2] if fragment.startswith("# ") else fragment
        new = replace_block(readme.read_text(encoding="utf-8"), body.replace("](img/", "](docs/img/"))
        if new is not None:
            files[readme] = new.encode("utf-8")
        else:
            print(f"lawine bench readme: {readme} has no {BEGIN} ... {END} block: left alone")
    from engine.output import atomic_write_all, make_folder_for

    for path in files:
        make_folder_for(path)  # (docs/img may be missing in a fresh root)
    return atomic_write_all(files)
