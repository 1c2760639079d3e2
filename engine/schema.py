"""Declarative validation of TOML tables, collecting every problem.

A *schema* is a ``dict[str, Field]``. :func:`parse_table` checks a TOML table
against it and returns the converted values; what is wrong goes into the
:class:`Context` as a :class:`~engine.errors.Problem` naming the file, the key
path (``systems.drag.linear``) and what was expected versus found. Parsing never
stops at the first problem, so a user sees everything at once.

A kind's ``convert`` may be a plugin's code (a :class:`Custom` function, a :class:`Kind` subclass of
its own). :func:`convert` calls it so that a converter which raises becomes one problem at its key,
like a wrong value, instead of a traceback. Defaults are handed over as they are (the engine's own
tables give theirs converted), or, for a system's params (which plugins write), converted as the same
value written in the scene would be, a fresh one each time, down into nested :class:`Table` kinds
(``parse_table(..., convert_defaults=True)``).

Kinds convert and check a single value:

>>> ctx = Context("x.toml")
>>> parse_table({"dt": 0.01}, {"dt": Field(Float(gt=0.0), doc="s")}, ctx, "scene")
{'dt': 0.01}
>>> parse_table({"dt": -1}, {"dt": Field(Float(gt=0.0))}, ctx, "scene"); print(ctx.problems[0])
{}
x.toml: scene.dt: expected a number > 0, found -1
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from engine.errors import LawineError, Problem, SceneError, raised_at
from engine.paths import exists

__all__ = [
    "COORDINATE",
    "INVALID",
    "MAX_COORDINATE",
    "MAX_VELOCITY",
    "REQUIRED",
    "VELOCITY",
    "Array",
    "Bool",
    "Choice",
    "Context",
    "Field",
    "Float",
    "Int",
    "Kind",
    "PerParticle",
    "Str",
    "StrList",
    "Table",
    "Vec",
    "convert",
    "describe",
    "parse_table",
]


class _Sentinel:
    def __init__(self, name: str) -> None:
        self.name = name

    def __repr__(self) -> str:
        return self.name


#: Returned by a kind when the value is wrong (the problem is already recorded).
INVALID: Any = _Sentinel("INVALID")
#: Default of a field that must be given.
REQUIRED: Any = _Sentinel("REQUIRED")


@dataclass
class Context:
    """Where we are parsing (the file, for messages and relative paths) and what went wrong."""

    file: str
    base_dir: Path = field(default_factory=Path.cwd)
    problems: list[Problem] = field(default_factory=list)
    #: whether the table being parsed converts its defaults (a system's params); set by
    #: :func:`parse_table` for its duration, so that a nested :class:`Table` does as its outer table does
    converting_defaults: bool = False

    def problem(self, key: str, message: str) -> Any:
        self.problems.append(Problem(self.file, key, message))
        return INVALID

    def expected(self, key: str, expected: str, found: Any) -> Any:
        return self.problem(key, f"expected {expected}, found {_show(found)}")

    def raise_if_any(self) -> None:
        if self.problems:
            raise SceneError(self.problems)

    def resolve_path(self, raw: str) -> Path:
        """A resource path: absolute, or relative to the scene file's folder, else to lawine's data root."""
        from engine.data import data_root

        try:
            p = Path(raw).expanduser()
        except RuntimeError:  # "~nobody/x.asc": no such user; left as written, the reader says "not found"
            p = Path(raw)
        if p.is_absolute():
            return p
        here = self.base_dir / p
        if exists(here):
            return here
        shipped = data_root() / p
        return shipped if exists(shipped) else here


def _show(value: Any) -> str:
    """A value found in the scene, as the file writes it (TOML's true and false, an array's items
    so too, a table as "a table", an array of tables as such), cut to 60 characters."""
    if isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
        return "an array of tables"
    text = "a table" if isinstance(value, dict) else _as_toml(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _as_toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, list):
        return "[" + ", ".join(_as_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_as_toml(v)}" for k, v in value.items()) + "}"
    return str(value)


class Kind:
    """Converts one TOML value, recording a problem and returning INVALID when wrong."""

    expects: str = "a value"

    def convert(self, value: Any, ctx: Context, key: str) -> Any:  # pragma: no cover - interface
        raise NotImplementedError


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _as_float(value: int | float) -> float:
    """float(value), with integers too large for a float becoming inf (which no finite bound accepts)."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


@dataclass(frozen=True)
class Float(Kind):
    """A finite real number with optional bounds (``ge``/``gt``/``le``/``lt``)."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    allow_inf: bool = False

    @property
    def expects(self) -> str:  # type: ignore[override]
        parts = []
        for op, bound in ((">=", self.ge), (">", self.gt), ("<=", self.le), ("<", self.lt)):
            if bound is not None:
                parts.append(f"{op} {bound:g}")
        bounds = " " + " and ".join(parts) if parts else ""
        return f"a number{bounds}" + (" (inf allowed)" if self.allow_inf else "")

    def check(self, x: float) -> bool:
        if math.isnan(x) or (math.isinf(x) and not self.allow_inf):
            return False
        return not (
            (self.ge is not None and x < self.ge)
            or (self.gt is not None and x <= self.gt)
            or (self.le is not None and x > self.le)
            or (self.lt is not None and x >= self.lt)
        )

    def convert(self, value: Any, ctx: Context, key: str) -> Any:
        if not _is_number(value):
            return ctx.expected(key, self.expects, value)
        x = _as_float(value)
        if not self.check(x):
            return ctx.expected(key, self.expects, value)
        return x


@dataclass(frozen=True)
class Int(Kind):
    """An integer with optional inclusive bounds."""

    ge: int | None = None
    le: int | None = None

    @property
    def expects(self) -> str:  # type: ignore[override]
        parts = [f">= {self.ge}"] if self.ge is not None else []
        parts += [f"<= {self.le}"] if self.le is not None else []
        return "an integer" + (" " + " and ".join(parts) if parts else "")

    def convert(self, value: Any, ctx: Context, key: str) -> Any:
        if not isinstance(value, int) or isinstance(value, bool):
            return ctx.expected(key, self.expects, value)
        if (self.ge is not None and value < self.ge) or (self.le is not None and value > self.le):
            return ctx.expected(key, self.expects, value)
        return value


@dataclass(frozen=True)
class Bool(Kind):
    expects: str = "true or false"

    def convert(self, value: Any, ctx: Context, key: str) -> Any:
        if not isinstance(value, bool):
            return ctx.expected(key, self.expects, value)
        return value


@dataclass(frozen=True)
class Str(Kind):
    expects: str = "a string"
    nonempty: bool = True

    def convert(self, value: Any, ctx: Context, key: str) -> Any:
        if not isinstance(value, str) or (self.nonempty and not value):
            return ctx.expected(key, "a non-empty string" if self.nonempty else "a string", value)
        return value


@dataclass(frozen=True)
class Choice(Kind):
    """One of a fixed set of strings."""

    choices: tuple[str, ...] = ()

    @property
    def expects(self) -> str:  # type: ignore[override]
        return "one of " + ", ".join(repr(c) for c in self.choices)

    def convert(self, value: Any, ctx: Context, key: str) -> Any:
        if value not in self.choices:
            return ctx.expected(key, self.expects, value)
        return value


@dataclass(frozen=True)
class StrList(Kind):
    expects: str = "a list of strings"

    def convert(self, value: Any, ctx: Context, key: str) -> Any:
        if isinstance(value, str):
            return (value,)
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            return ctx.expected(key, self.expects, value)
        return tuple(value)


#: The largest coordinate a scene may give, m (also a DEM's corner, height or offset, and an OBJ terrain's
#: vertex, :mod:`engine.dem`, :mod:`engine.obj_terrain`): map coordinates fit many times over; beyond it
#: squares and float32 vertices overflow.
MAX_COORDINATE = 1e9
#: A coordinate in a scene, m.
COORDINATE = Float(ge=-MAX_COORDINATE, le=MAX_COORDINATE)
#: The largest velocity component a scene may give, m/s (far past any avalanche, 100 m/s at most).
MAX_VELOCITY = 1e5
#: A velocity component in a scene, m/s.
VELOCITY = Float(ge=-MAX_VELOCITY, le=MAX_VELOCITY)


@dataclass(frozen=True)
class Vec(Kind):
    """A fixed-length list of finite numbers, returned as a float64 array."""

    length: int = 3
    element: Float = Float()
    #: a direction: its length must be at least this (0: any vector, the zero vector too)
    min_norm: float = 0.0

    @property
    def expects(self) -> str:  # type: ignore[override]
        what = self.element.expects.replace("a number", "numbers", 1)
        if self.min_norm > 0.0:
            return f"a direction: a list of {self.length} {what}, of length at least {self.min_norm:g}"
        return f"a list of {self.length} {what}"

    def convert(self, value: Any, ctx: Context, key: str) -> Any:
        if (
            not isinstance(value, list)
            or len(value) != self.length
            or not all(_is_number(v) and self.element.check(_as_float(v)) for v in value)
        ):
            return ctx.expected(key, self.expects, value)
        vec = np.asarray(value, dtype=np.float64)
        if self.min_norm > 0.0 and not float(np.hypot.reduce(vec)) >= self.min_norm:
            return ctx.expected(key, self.expects, value)
        return vec


@dataclass(frozen=True)
class Array(Kind):
    """A list of rows of ``width`` finite numbers (e.g. positions), returned as an (n, width) array."""

    width: int = 3
    element: Float = Float()
    max_rows: int = 10_000_000

    @property
    def expects(self) -> str:  # type: ignore[override]
        row = {2: "[x, z]", 3: "[x, y, z]"}.get(self.width, "[...]")
        return f"a list of {row} rows of {self._row}"

    @property
    def _row(self) -> str:
        what = self.element.expects.replace("a number", "numbers", 1)
        return f"{self.width} finite {what}"

    def convert(self, value: Any, ctx: Context, key: str) -> Any:
        if not isinstance(value, list) or not value or len(value) > self.max_rows:
            return ctx.expected(key, self.expects, value)
        for i, row in enumerate(value):
            if (
                not isinstance(row, list)
                or len(row) != self.width
                or not all(_is_number(v) and self.element.check(_as_float(v)) for v in row)
            ):
                return ctx.expected(f"{key}[{i}]", f"a row of {self._row}", row)
        return np.asarray(value, dtype=np.float64).reshape(-1, self.width)


@dataclass(frozen=True)
class PerParticle(Kind):
    """A scalar for all particles, or a list with one value per particle: an array either way (0-d or 1-d)."""

    element: Float = Float()

    @property
    def expects(self) -> str:  # type: ignore[override]
        return f"{self.element.expects} or a list of them"

    def convert(self, value: Any, ctx: Context, key: str) -> Any:
        if isinstance(value, list):
            if not value or not all(_is_number(v) and self.element.check(_as_float(v)) for v in value):
                return ctx.expected(key, self.expects, value)
            return np.asarray(value, dtype=np.float64)
        x = self.element.convert(value, ctx, key)
        return x if x is INVALID else np.asarray(x, dtype=np.float64)


@dataclass(frozen=True)
class Table(Kind):
    """A nested table checked against its own schema."""

    schema: Mapping[str, Field] = field(default_factory=dict)
    expects: str = "a table"

    def convert(self, value: Any, ctx: Context, key: str) -> Any:
        if not isinstance(value, dict):
            return ctx.expected(key, self.expects, value)
        before = len(ctx.problems)
        # (defaults as the outer table takes them: in a system's params, converted, a fresh one each time)
        parsed = parse_table(value, self.schema, ctx, key)
        return parsed if len(ctx.problems) == before else INVALID


@dataclass(frozen=True)
class Custom(Kind):
    """A kind defined by a function ``(value, ctx, key) -> value or INVALID``."""

    func: Callable[[Any, Context, str], Any] = lambda v, c, k: v
    expects: str = "a value"

    def convert(self, value: Any, ctx: Context, key: str) -> Any:
        return self.func(value, ctx, key)


@dataclass(frozen=True)
class Field:
    """One key of a table: its kind, default (``REQUIRED`` if it must be given), doc and unit."""

    kind: Kind
    default: Any = REQUIRED
    doc: str = ""
    unit: str = ""


def join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def as_written(value: Any) -> Any:
    """A default as a TOML file would write it: tuples and arrays as lists (recursively)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [as_written(v) for v in value]
    if isinstance(value, dict):
        return {k: as_written(v) for k, v in value.items()}
    return value


def convert(kind: Kind, value: Any, ctx: Context, key: str) -> Any:
    """``kind.convert(value, ctx, key)``, guarded: the converter may be a plugin's code.

    One that raises records one problem at ``key`` (a :class:`~engine.errors.LawineError` as its
    message, anything else, ``sys.exit`` too, as ``checking the value failed: Type: message (file:line)``)
    and gives INVALID, as a wrong value does. One that gives INVALID without saying why gets the
    kind's ``expects`` said for it, so a value is never dropped silently. A KeyboardInterrupt is
    not caught: Ctrl-C stays Ctrl-C.
    """
    before = len(ctx.problems)
    try:
        out = kind.convert(value, ctx, key)
    except SceneError as err:  # (problems of their own: each is one line already)
        ctx.problems.extend(err.problems)
        return INVALID
    except LawineError as err:
        return ctx.problem(key, str(err))
    except KeyboardInterrupt:  # (Ctrl-C stays an interrupt)
        raise
    except BaseException as err:  # (SystemExit, GeneratorExit, an exception class of its own)
        return ctx.problem(key, f"checking the value failed: {raised_at(err)}")
    if out is INVALID and len(ctx.problems) == before:
        return ctx.expected(key, getattr(kind, "expects", "a valid value"), value)
    return out


def parse_table(table: Mapping[str, Any], schema: Mapping[str, Field], ctx: Context, prefix: str,
                convert_defaults: bool | None = None) -> dict[str, Any]:
    """Check ``table`` against ``schema``; return the valid values, defaults filled in.

    Unknown keys, missing required keys and wrong values are recorded in ``ctx``;
    keys whose value is wrong are left out of the result. With ``convert_defaults`` (a system's
    params, which plugins write), every default but None is converted as the same value written in
    the scene would be (a ``Vec`` default arrives as a fresh float64 array each time, a custom
    converter's default through the converter); otherwise defaults are taken as they are (the
    engine's own tables give theirs in the converted form). Left out (None), it is what the table
    this one is nested in does (``ctx.converting_defaults``): a :class:`Table` inside a system's
    params converts its defaults too.
    """
    if convert_defaults is None:
        convert_defaults = ctx.converting_defaults
    outer, ctx.converting_defaults = ctx.converting_defaults, convert_defaults
    try:
        return _parse_table(table, schema, ctx, prefix, convert_defaults)
    finally:
        ctx.converting_defaults = outer


def _parse_table(table: Mapping[str, Any], schema: Mapping[str, Field], ctx: Context, prefix: str,
                 convert_defaults: bool) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key in table:
        if key not in schema:
            known = ", ".join(sorted(schema)) or "none"
            ctx.problem(join(prefix, key), f"unknown key (known keys: {known})")
    for key, spec in schema.items():
        path = join(prefix, key)
        if key in table:
            value = convert(spec.kind, table[key], ctx, path)
            if value is not INVALID:
                out[key] = value
        elif spec.default is REQUIRED:
            ctx.problem(path, f"missing (expected {spec.kind.expects})")
        elif convert_defaults and spec.default is not None:
            # (converted as a written value is: a plugin's converter sees its default too; a fresh
            # one each time, so a system changing its array in place changes no other's. None is
            # "not given", which the system resolves itself)
            value = convert(spec.kind, as_written(spec.default), ctx, path)
            if value is not INVALID:
                out[key] = value
        else:
            out[key] = spec.default
    return out


def describe(schema: Mapping[str, Field]) -> list[tuple[str, str, str, str]]:
    """Rows of (key, expected, default, doc) for documentation and ``lawine systems --verbose``."""
    rows = []
    for key, spec in schema.items():
        default = "required" if spec.default is REQUIRED else _show(spec.default)
        doc = spec.doc + (f" [{spec.unit}]" if spec.unit else "")
        rows.append((key, spec.kind.expects, default, doc))
    return rows


def as_sequence(value: Any) -> Sequence[Any]:
    return value if isinstance(value, (list, tuple)) else [value]
