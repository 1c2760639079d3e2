"""Errors a user can fix, and how they are reported.

Every mistake in user input (a scene file, a resource, a command-line flag)
becomes a :class:`LawineError`. The command line prints each of its lines as
``lawine: error: <line>`` and exits with status 2, with no traceback.

A :class:`SceneError` carries every :class:`Problem` found in a scene file, so
``lawine validate`` can report them all at once instead of one per run.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

__all__ = ["LawineError", "NonFiniteStateError", "Problem", "SceneError", "print_warnings", "printable", "raised_at"]


def printable(text: str) -> str:
    """``text`` with control characters (a NUL in a file name, an escape sequence) written as
    Python escapes: an error line must not move the terminal's cursor or hide part of itself."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def print_warnings(warnings: list[Problem]) -> None:
    """Print a scene's warnings (:attr:`engine.scene.Scene.warnings`) to stderr, one line each."""
    import sys

    for warning in warnings:
        print(f"lawine: warning: {printable(str(warning))}", file=sys.stderr)


def raised_at(err: BaseException) -> str:
    """``Type: message (file:line)``, the line being the innermost frame ``err`` came from: how an
    exception from code lawine calls (a plugin's) is said in one error line, without a traceback."""
    import traceback

    frames = traceback.extract_tb(err.__traceback__)
    at = f" ({frames[-1].filename}:{frames[-1].lineno})" if frames else ""
    said = str(err)
    return f"{type(err).__name__}{': ' + said if said else ''}{at}"


class LawineError(Exception):
    """A user-fixable error. ``str(err)`` is one line per problem, no traceback needed."""


@dataclass(frozen=True)
class Problem:
    """One thing wrong with an input: where (file and key path) and what."""

    file: str
    key: str
    message: str

    def __str__(self) -> str:
        where = f"{self.file}: {self.key}" if self.key else self.file
        return f"{where}: {self.message}"


class SceneError(LawineError):
    """One or more problems in a scene file (all of them, not just the first)."""

    def __init__(self, problems: list[Problem]) -> None:
        self.problems = list(problems)
        super().__init__("\n".join(str(p) for p in self.problems))

    @classmethod
    def single(cls, file: str | Path, key: str, message: str) -> SceneError:
        return cls([Problem(str(file), key, message)])


class NonFiniteStateError(LawineError):
    """The simulation produced NaN or inf: which system, which step, how many particles."""


class SystemFailedError(LawineError):
    """A system raised while it ran (a bug in it, usually a plugin's): which system, when, what.

    The original exception is kept as ``__cause__`` (and so in a traceback, for whoever debugs
    it from Python); ``lawine`` prints the one line and keeps the results computed so far."""
