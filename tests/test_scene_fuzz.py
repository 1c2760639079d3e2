"""Every shipped scene with one value broken: a clear error per problem, never a traceback.

The independent answer is the contract itself: ``lawine validate`` on a scene
with one leaf replaced (by a negative, zero, huge, NaN or infinite number, a
string, a list, a table, a 5000-character string) or removed either accepts it
(exit 0) or exits 2 with lines that each start ``lawine: error: <file>``, and
prints nothing else: no traceback, no numpy warning. Hypothesis picks the
scene, the leaf and the value (derandomized, so CI runs the same cases).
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

from conftest import SCENES
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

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


@settings(max_examples=400, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=st.sampled_from(CASES), value=st.sampled_from(BROKEN))
def test_one_broken_value_gives_clear_errors_and_no_traceback(tmp_path: Path, case, value):
    name, leaf = case
    path = tmp_path / name
    path.write_text(_broken(name, leaf, value))
    err, out = io.StringIO(), io.StringIO()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a numpy RuntimeWarning reaching the user is a failure too
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            try:
                rc = main(["validate", str(path)])
            except SystemExit as stop:
                rc = stop.code
    lines = err.getvalue().strip().splitlines()
    assert rc in (0, 2), (leaf, value, err.getvalue())
    if rc == 2:
        assert lines and all(line.startswith(f"lawine: error: {path}") for line in lines), (leaf, value, lines)
    else:
        assert lines == [], (leaf, value, lines)
