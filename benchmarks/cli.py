"""``lawine bench``: run time against error, scaling with N, and the stability suite.

::

    lawine bench accuracy            # work-precision study -> bench-out/accuracy.{json,csv}, work_precision.png
    lawine bench scaling --max-n 100000   # dense slope at 1k..100k + the two references -> scaling.{json,csv,png}
    lawine bench stress              # stability suite; prints a table -> stress.{json,csv}
    lawine bench render              # renderer frame times (benchmarks/render.py)
    lawine bench readme              # regenerate docs/performance.md and the README block from bench-out/
    lawine bench all                 # all of the above, in that order (what `make bench` runs; --quick: no readme)

Every part writes its files as it goes (atomically), so Ctrl-C keeps what
finished; its JSON says ``complete: false`` until the part is done, and
``readme`` refuses such results (:mod:`benchmarks.report`). ``--quick`` runs
every part at a small size (seconds, for trying the command out); published
numbers come from runs without it. ``scaling`` times N = 1k, 10k, 100k and 1M,
those up to ``--max-n`` (default 1000000; with ``--quick``, at most 10k).
``--repeats N`` (5 to 10000) is the number of timed runs per point of accuracy,
scaling (lawine and both references) and render (frames per flake count,
default 20, 8 with ``--quick``); stress times nothing and does not take it. Progress goes to stderr
when it is a terminal.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

__all__ = ["configure", "main"]

PARTS = ("accuracy", "scaling", "stress", "render")


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the ``bench`` sub-subcommands to ``parser`` (kept free of heavy imports)."""
    sub = parser.add_subparsers(dest="bench_part", metavar="PART", parser_class=type(parser))
    out = argparse.ArgumentParser(add_help=False)
    out.add_argument("--out", default="bench-out", help="output folder (default: bench-out)")
    quick = argparse.ArgumentParser(add_help=False)
    quick.add_argument("--quick", action="store_true", help="small sizes, a few seconds per part")
    repeats = argparse.ArgumentParser(add_help=False)
    repeats.add_argument("--repeats", type=int, default=None,
                         help="timed runs per point, 5 to 10000 (default 5; render: frames per flake count, "
                              "default 20, 8 with --quick)")
    root = argparse.ArgumentParser(add_help=False)
    root.add_argument("--root", default=None,
                      help="the checkout whose README.md and docs/ readme rewrites (default: the one holding "
                           "this benchmarks/ folder, wherever the command runs from)")
    scaling = argparse.ArgumentParser(add_help=False)
    scaling.add_argument("--max-n", type=int, default=1_000_000,
                         help="largest particle count for the scaling run (default 1000000)")
    scaling.add_argument("--ref-budget", type=float, default=3.0,
                         help="skip reference sizes expected to take more than this many s per step (default 3)")
    scaling.add_argument("--threads", type=int, default=1, help="numba threads for lawine (default 1)")
    scaling.add_argument("--parallel-threads", type=int, default=2,
                         help="also time N >= 10k with this many threads, for the targets (default 2; 0 or 1: skip)")
    for name, parents, help_text in (
        ("accuracy", [out, quick, repeats], "work-precision study against closed forms"),
        ("scaling", [out, quick, repeats, scaling], "ms per step against N, and the two reference implementations"),
        ("stress", [out, quick], "stability suite: drift, piles, fast particles, clock spikes, dt sweep, NaN guard"),
        ("render", [out, quick, repeats], "renderer frame times (benchmarks/render.py)"),
        ("readme", [out, root], "regenerate docs/performance.md and the README block from the JSON files"),
        ("all", [out, quick, repeats, scaling, root], "accuracy, scaling, stress, render, then readme"),
    ):
        sub.add_parser(name, parents=parents, help=help_text, description=help_text)


def main(args: argparse.Namespace) -> int:
    part = getattr(args, "bench_part", None)
    if not part:
        print("lawine bench: name a part:\n" + __doc__.split("::\n\n", 1)[1].split("\n\n", 1)[0], file=sys.stderr)
        return 2
    from engine.errors import LawineError

    out = Path(args.out)
    if getattr(args, "max_n", 1_000) < 1_000:  # (the smallest size the scaling run has)
        raise LawineError(f"--max-n: expected at least 1000 particles, found {args.max_n}")
    if not 1 <= getattr(args, "threads", 1) <= 1024:
        raise LawineError(f"--threads: expected 1 to 1024, found {args.threads}")
    if not 0 <= getattr(args, "parallel_threads", 0) <= 1024:
        raise LawineError(f"--parallel-threads: expected 0 to 1024, found {args.parallel_threads}")
    if not getattr(args, "ref_budget", 1.0) > 0.0:
        raise LawineError(f"--ref-budget: expected a number of seconds > 0, found {args.ref_budget}")
    if getattr(args, "repeats", None) is not None and not 5 <= args.repeats <= 10_000:
        raise LawineError(f"--repeats: expected 5 to 10000 timed runs per point (a median of fewer says little), "
                          f"found {args.repeats}")
    if part != "readme":  # (readme only reads the folder) refuse an unwritable one before any work
        check_out(out)
    parts = [*PARTS, "readme"] if part == "all" else [part]
    if part == "all" and args.quick:
        # quick numbers are for trying the command, never for the README
        parts.remove("readme")
    status = 0
    for name in parts:
        rc = _run_part(name, args, out)
        status = max(status, rc)
    return status


def check_out(out: Path) -> None:
    """Refuse an ``--out`` that cannot take the results, before any work, saying why.

    :func:`engine.output.check_writable_folder` finds most reasons; first, a real probe where the
    files will go: a folder that exists and that ``os.access`` calls writable may still refuse new
    entries (``/proc``, ``/sys``, a read-only mount), and the system's own word for it can mislead
    (making a folder in /proc says "No such file or directory", of /proc)."""
    import os
    import tempfile

    from engine.errors import LawineError
    from engine.output import check_writable_folder

    place = out
    try:
        while not place.exists() and not place.is_symlink() and place != place.parent:
            place = place.parent
        probe = place.is_dir() and not place.is_symlink() and os.access(place, os.W_OK | os.X_OK)
    except OSError:
        probe = False
    if probe:
        made = "a folder" if place != out else "a file"
        try:
            if place != out:
                os.rmdir(tempfile.mkdtemp(prefix=".lawine-", suffix=".probe", dir=place))
            else:
                fd, name = tempfile.mkstemp(prefix=".lawine-", suffix=".probe", dir=place)
                os.close(fd)
                os.unlink(name)
        except OSError as err:
            raise LawineError(f"--out {out}: cannot write results: {place} exists, but {made} cannot be made in "
                              f"it (the system says: {err.strerror or err})") from None
    try:
        check_writable_folder(out, "results")
    except LawineError as err:
        raise LawineError(f"--out {err}") from None


def _run_part(name: str, args: argparse.Namespace, out: Path) -> int:
    if name == "readme":
        from benchmarks.report import write_readme
        from engine.errors import LawineError

        # the checkout's README and docs/, wherever the command is run from (benchmarks/ sits beside them)
        root = Path(__file__).resolve().parent.parent if args.root is None else Path(args.root)
        if not (root / "README.md").is_file():
            raise LawineError(f"lawine bench readme: no README.md in {root}: it rewrites a checkout's README "
                              "and docs/ (give --root)")
        for path in write_readme(out, root):
            print(f"wrote {path}")
        return 0
    if name == "render":
        return _run_render(args, out)
    module = importlib.import_module(f"benchmarks.{name}")
    return int(module.run(args, out) or 0)


def _run_render(args: argparse.Namespace, out: Path) -> int:
    """The render benchmark belongs to the renderer (benchmarks/render.py); call it if it exists. It
    records its own provenance (the command, options, ``quick``) and writes render.json itself."""
    try:
        module = importlib.import_module("benchmarks.render")
    except ModuleNotFoundError as err:
        if err.name in ("benchmarks.render",):
            print("lawine bench render: not available yet (benchmarks/render.py does not exist)")
            return 0
        raise
    fn = getattr(module, "run_render_bench", None)
    if fn is None:
        print("lawine bench render: not available yet (benchmarks/render.py has no run_render_bench)")
        return 0
    # --repeats: frames per flake count (the renderer's own default, 20 or 8 with --quick, when not given)
    fn(out_dir=out, quick=args.quick, repeats=args.repeats)
    return 0
