"""Writing benchmark results: atomic files, the machine they ran on, the README block.

Every part of ``lawine bench`` writes its outputs the moment it is done, each
through a temporary file in the same folder and :func:`os.replace` (atomic on
POSIX), so an interrupted run (Ctrl-C) leaves the finished parts complete and
never a half-written file.

* ``bench-out/<part>.json``: everything measured, with :func:`machine_info`
  and the command that produced it.
* ``bench-out/<part>.csv``: the same rows flat, for a spreadsheet.
* ``bench-out/*.png``: figures (matplotlib is optional -- the ``bench``
  extra -- and imported only here, lazily; JSON and CSV never need it).

``lawine bench readme`` (and ``all``) turns the JSON files into a markdown
fragment: ``docs/performance.md`` in full, and the same text between the
``<!-- bench:begin -->`` and ``<!-- bench:end -->`` markers of ``README.md``
(only that block is replaced; without the markers README.md is left alone).
Figures used by the fragment are copied to ``docs/img/``. Nothing in those
tables is typed by hand.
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
from typing import Any

__all__ = [
    "BEGIN",
    "END",
    "atomic_write_bytes",
    "atomic_write_text",
    "load_json",
    "machine_info",
    "new_figure",
    "plotting_available",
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


def machine_info() -> dict[str, Any]:
    """Where a number was measured: platform, CPU model, cores, Python and library versions."""
    import numpy

    info: dict[str, Any] = {
        "platform": platform.platform(),
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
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


def command_line() -> str:
    """The command as typed, for the 'produced by' notes (``lawine bench ...``)."""
    argv = list(sys.argv)
    if argv and Path(argv[0]).name in ("lawine", "__main__.py", "cli.py"):
        argv[0] = "lawine"
    return " ".join(argv)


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
    return (
        f"Measured on {info.get('platform')}, CPU {info.get('cpu')} ({info.get('cores')} cores), "
        f"Python {info.get('python')}, numpy {info.get('numpy')}, numba {info.get('numba')}, "
        f"esper {info.get('esper')}; {info.get('date')}"
        + (f", 1-minute load average {info['load_average_1min']} at the start" if "load_average_1min" in info else "")
        + "."
    )


def replace_block(text: str, block: str) -> str | None:
    """``text`` with the part between the bench markers replaced by ``block``; None without markers."""
    start = text.find(BEGIN)
    end = text.find(END, start + len(BEGIN)) if start >= 0 else -1
    if start < 0 or end < 0:
        return None
    return text[: start + len(BEGIN)] + "\n" + block.strip() + "\n" + text[end:]


def _copy_figure(src: Path, img_dir: Path) -> str | None:
    if not src.exists():
        return None
    if src.stat().st_size > MAX_FIGURE_BYTES:
        print(f"lawine bench: {src} is {src.stat().st_size} bytes, too big for docs/img; not copied",
              file=sys.stderr)
        return None
    atomic_write_bytes(img_dir / src.name, src.read_bytes())
    return f"img/{src.name}"


def performance_markdown(out_dir: Path, img_dir: Path) -> str:
    """The "Performance and accuracy" fragment, built from the JSON files in ``out_dir``."""
    from benchmarks import accuracy, scaling, stress

    parts = ["# Performance and accuracy", ""]
    parts.append(
        "Everything below is generated by `lawine bench all` (or `make bench`) and copied in by "
        "`lawine bench readme`; every table and figure names the command that produced it. "
        "Timings are medians of at least 5 runs after a warm-up run; numba compile time is reported apart."
    )
    parts.append("")
    info = None
    sections = (
        ("accuracy", accuracy.markdown, ("work_precision.png",)),
        ("scaling", scaling.markdown, ("scaling.png",)),
        ("stress", stress.markdown, ()),
        ("render", _render_markdown, ()),
    )
    for name, render, figures in sections:
        data = load_json(out_dir / f"{name}.json")
        if data is None:
            parts += [f"### {name.capitalize()}", "", f"Not run yet: `lawine bench {name}`.", ""]
            continue
        info = info or data.get("machine")
        links = {}
        m = data.get("machine") or {}
        for fig in figures:
            rel = _copy_figure(out_dir / fig, img_dir)
            if rel:
                links[fig] = rel
        parts.append(render(data, links))
        parts.append("")
        if m:
            load = f", 1-minute load average {m['load_average_1min']}" if "load_average_1min" in m else ""
            parts += [f"_Run {m.get('date', '?')}{load}._", ""]
    if info:
        parts.insert(4, machine_markdown(info))
        parts.insert(5, "")
    return "\n".join(parts).rstrip() + "\n"


def _render_markdown(data: Mapping[str, Any], links: Mapping[str, str]) -> str:
    """The renderer's results (benchmarks/render.py): median ms per frame part per flake count."""
    lines = ["### Rendering", ""]
    lines.append(f"Produced by `{data.get('command', 'lawine bench render')}`: "
                 f"{data.get('width', '?')}x{data.get('height', '?')} on {data.get('renderer', 'unknown renderer')}; "
                 f"{data.get('timing', '')}.")
    lines.append("")
    results = data.get("results") or data.get("rows") or []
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


def write_readme(out_dir: str | Path = "bench-out", root: str | Path = ".") -> list[Path]:
    """Regenerate docs/performance.md and the README block; return the files written.

    A folder holding none of the parts' results (a mistyped ``--out``) is refused, so the published
    tables are never replaced by "not run yet"."""
    from benchmarks.cli import PARTS
    from engine.errors import LawineError

    out_dir, root = Path(out_dir), Path(root)
    results = {name: load_json(out_dir / f"{name}.json") for name in PARTS}
    if all(data is None for data in results.values()):
        raise LawineError(f"--out {out_dir}: no benchmark results ({', '.join(f'{p}.json' for p in PARTS)}) in it: "
                          "run `lawine bench all` first; nothing written")
    for name, data in results.items():  # quick numbers are for trying a command, never for the README
        if isinstance(data, dict) and (data.get("quick") or "--quick" in str(data.get("command", "")).split()):
            raise LawineError(f"--out {out_dir / (name + '.json')}: made with --quick ({data.get('command')}): "
                              f"rerun `lawine bench {name}` without it; nothing written")
    docs = root / "docs"
    fragment = performance_markdown(out_dir, docs / "img")
    # docs/performance.md lives in docs/, so its image links are relative to docs/.
    written = [atomic_write_text(docs / "performance.md", fragment)]
    readme = root / "README.md"
    if readme.exists():
        # README has its own "## Performance and accuracy" heading above the block; sections become ###
        body = fragment.split("\n", 2)[2] if fragment.startswith("# ") else fragment
        new = replace_block(readme.read_text(), body.replace("](img/", "](docs/img/"))
        if new is not None:
            written.append(atomic_write_text(readme, new))
    return written
