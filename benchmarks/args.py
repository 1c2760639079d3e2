"""Command lines of the studies run as modules (``python -m benchmarks.render``, ``.kernel_profile``, ...).

Bad input gets one line on stderr and exit status 2, the way ``lawine``
itself answers (:mod:`engine.cli`), not argparse's usage block nor a
traceback::

    $ python -m benchmarks.kernel_profile --n 0
    python -m benchmarks.kernel_profile: error: argument --n: expected an integer >= 1, found '0' (see ... --help)

:class:`StudyParser` is the parser; :func:`int_at_least` and :func:`size` are
argument types that say what they expected; :func:`one_line` turns an error
met while running (a :class:`~engine.errors.LawineError`, a scene the study
built and the engine refused) into the same kind of line.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable

__all__ = ["StudyParser", "int_at_least", "one_line", "size"]


class StudyParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (``PROG: error: ... (see PROG --help)``), status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise SystemExit(one_line(self.prog, f"{message} (see {self.prog} --help)"))


def one_line(prog: str, message: object) -> int:
    """Print ``PROG: error: MESSAGE`` (its first line: a scene error lists its problems one per line, the
    first is enough to act on) on stderr; return 2, the exit status of an input error."""
    from engine.errors import printable

    text = str(message).strip().splitlines() or ["failed"]
    print(f"{prog}: error: {printable(text[0])}", file=sys.stderr)
    return 2


def int_at_least(least: int) -> Callable[[str], int]:
    """An argparse type: an integer >= ``least``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < least:
            raise argparse.ArgumentTypeError(f"expected an integer >= {least}, found {text!r}")
        return value

    parse.__name__ = f"integer >= {least}"
    return parse


def size(text: str) -> tuple[int, int]:
    """An argparse type: ``WIDTHxHEIGHT`` in pixels, each 16 to 16384."""
    match = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if match is None or not all(16 <= int(v) <= 16384 for v in match.groups()):
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels, each 16 to 16384 (as 1280x720), "
                                         f"found {text!r}")
    return int(match.group(1)), int(match.group(2))
