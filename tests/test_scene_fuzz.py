"""Every shipped scene with one value broken: a clear error per problem, never a traceback.

The independent answer is the contract itself: ``lawine validate`` on a scene
with one leaf replaced (by a negative, zero, huge, NaN or infinite number, a
string, a list, a table, a 5000-character string) or removed either accepts it
(exit 0) or exits 2 with lines that each start ``lawine: error: <file>``, and
prints nothing else: no traceback, no numpy warning, no line blown up by an
absurd number. It tries every leaf of every scene with every value; the scenes
small enough also run two steps of each variant that validates.
"""

from __future__ import annotations

import contextlib
import copy
import io
import math
import tomllib
import warnings
from pathlib import Path
from typing import Any

import pytest
from conftest import SCENES

from engine.cli import main

SHIPPED = sorted(SCENES.glob("*.toml"))
REMOVE = object()
BROKEN: list[Any] = [REMOVE, -1, 0, -1.5, -0.0, 1e300, -1e300, 1e-300, math.nan, math.inf, 10**12, True, "x",
                     "x" * 5000, [], [1], [1, 2, 3, 4], [[math.nan] * 3], {}, {"a": 1}]


def _toml(value: Any) -> str:
    """A value as inline TOML (a whole document fits on one line per top-level key)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return "{ " + ", ".join(f'"{k}" = {_toml(v)}' for k, v in value.items()) + " }"


def _leaves(node: Any, path: tuple = ()) -> list[tuple]:
    """Key paths of every value that is not a table (or an array of tables)."""
    if isinstance(node, dict):
        return [p for k, v in node.items() for p in _leaves(v, (*path, k))]
    if isinstance(node, list) and node and all(isinstance(v, dict) for v in node):
        return [p for i, v in enumerate(node) for p in _leaves(v, (*path, i))]
    return [path]


DOCS = {scene.name: tomllib.loads(scene.read_text()) for scene in SHIPPED}
CASES = [(name, leaf) for name, doc in DOCS.items() for leaf in _leaves(doc)]


def _broken(name: str, leaf: tuple, value: Any) -> str:
    doc = copy.deepcopy(DOCS[name])
    node = doc
    for key in leaf[:-1]:
        node = node[key]
    if value is REMOVE:
        del node[leaf[-1]]
    else:
        node[leaf[-1]] = value
    return "\n".join(f'"{k}" = {_toml(v)}' for k, v in doc.items()) + "\n"


def test_the_fuzzer_writes_the_shipped_scenes_faithfully(tmp_path):
    for name in DOCS:
        path = tmp_path / name
        path.write_text("\n".join(f'"{k}" = {_toml(v)}' for k, v in DOCS[name].items()) + "\n")
        assert tomllib.loads(path.read_text()) == DOCS[name]


def _lawine(*argv: str) -> tuple[int, list[str]]:
    """Run the command line in this process: (exit status, stderr lines); a warning fails the test."""
    err, out = io.StringIO(), io.StringIO()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a numpy RuntimeWarning reaching the user is a failure too
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            try:
                rc = main(list(argv))
            except SystemExit as stop:
                rc = stop.code
    return rc, err.getvalue().strip().splitlines()


#: scenes small enough to also run two steps of every variant that validates
RUN_TOO = {"billiards.toml", "bounce.toml", "freefall.toml", "incline.toml", "pile.toml", "snowfall.toml"}


@pytest.mark.parametrize(("name", "leaf"), CASES, ids=[f"{n}:{'.'.join(map(str, leaf))}" for n, leaf in CASES])
def test_one_broken_value_gives_clear_errors_and_no_traceback(tmp_path: Path, name, leaf):
    path = tmp_path / name
    for value in BROKEN:
        path.write_text(_broken(name, leaf, value))
        shown = "removed" if value is REMOVE else repr(value)[:40]
        rc, lines = _lawine("validate", str(path))
        assert rc in (0, 2), (shown, lines)
        if rc == 2:
            assert lines and all(line.startswith(f"lawine: error: {path}") for line in lines), (shown, lines)
            if not isinstance(value, str):  # (a long string value may be quoted back whole)
                assert all(len(line) < len(str(path)) + 400 for line in lines), (shown, lines)
            continue
        # a scene that builds says at most what it does less of than it says (a drag with no coefficient)
        warned = f"lawine: warning: {path}: "
        assert all(line.startswith(warned) for line in lines), (shown, lines)
        if name in RUN_TOO:
            rc, lines = _lawine("run", str(path), "--steps", "2", "--quiet", "--out", str(tmp_path / "out.npz"))
            assert rc in (0, 2) and all(line.startswith(("lawine: error: ", warned)) for line in lines), (shown, lines)
