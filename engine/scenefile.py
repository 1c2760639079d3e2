"""Reading and validating scene files (TOML) into a :class:`SceneSpec`.

The format is documented in ``docs/scenes.md``. In short::

    [scene]                      # settings of the whole scene
    name = "freefall"
    seed = 1                     # RNG seed: same seed, bit-identical run
    dt = 0.01                    # s, fixed step
    substeps = 1                 # each step runs the fixed stages this often with dt/substeps
    duration = 2.0               # s, default length of a headless run
    gravity = [0.0, -9.81, 0.0]  # m/s^2, y up

    [systems.gravity]            # systems to run, with parameters
    [systems.integrate]

    [[entities]]                 # things in the scene
    name = "ball"
    particles = { position = [[0.0, 10.0, 0.0]] }

Everything wrong is collected, with the file, the key path, what was expected
and what was found; unknown keys are errors (a typo must not be silently
ignored). :func:`read_scene` raises :class:`~engine.errors.SceneError` listing
all of them.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from engine.entities import entity_tables
from engine.errors import SceneError
from engine.paths import unreadable
from engine.plugins import PluginError, load_system
from engine.schema import Bool, Context, Field, Float, Int, Str, StrList, Vec, parse_table
from engine.system import System

__all__ = ["SCENE_SCHEMA", "EntitySpec", "SceneSpec", "SystemSpec", "parse_scene", "read_scene", "register_section"]

#: Steps a single run may take at most (duration / dt); more is surely a mistake.
MAX_STEPS = 100_000_000

SCENE_SCHEMA: dict[str, Field] = {
    "name": Field(Str(), default="untitled", doc="shown in the window title and outputs"),
    "seed": Field(Int(ge=0, le=2**63 - 1), default=0, doc="seed of the scene's random generator"),
    "dt": Field(Float(gt=0.0, le=1.0), default=1.0 / 120.0, doc="fixed step", unit="s"),
    "substeps": Field(Int(ge=1, le=1000), default=1, doc="fixed-stage runs per step, each dt/substeps long"),
    "duration": Field(Float(gt=0.0, le=1e7), default=10.0, doc="default length of a headless run", unit="s"),
    # (bounded: beyond 1e6 m/s^2, 100,000 g, positions and energies overflow within a run)
    "gravity": Field(Vec(3, Float(ge=-1e6, le=1e6)), default=None,
                     doc="gravitational acceleration (default [0, -9.81, 0])", unit="m/s^2"),
    "threads": Field(Int(ge=1, le=256), default=1, doc="threads for parallel kernels (1 = serial)"),
}

#: Keys every ``[systems.<name>]`` table may have besides the system's own parameters.
COMMON_SYSTEM_KEYS: dict[str, Field] = {
    "system": Field(Str(), default=None, doc="registered name or 'pkg.module:Class' (default: the table name)"),
    "enabled": Field(Bool(), default=True, doc="start switched on"),
    "after": Field(StrList(), default=(), doc="systems or sets this one runs after, in its stage"),
    "before": Field(StrList(), default=(), doc="systems or sets this one runs before, in its stage"),
    "key": Field(Str(), default=None, doc="key that toggles this system in the player (e.g. 'W')"),
}

_SECTIONS: dict[str, dict[str, Field]] = {}


def register_section(name: str, schema: dict[str, Field]) -> None:
    """Allow a top-level table ``[name]`` checked against ``schema`` (e.g. ``[view]`` of the player)."""
    _SECTIONS[name] = schema


def _sections() -> dict[str, dict[str, Field]]:
    import engine.sections  # noqa: F401  (registers the built-in sections)

    return _SECTIONS


@dataclass
class SystemSpec:
    name: str
    cls: type[System]
    params: dict[str, Any]
    enabled: bool = True
    after: tuple[str, ...] = ()
    before: tuple[str, ...] = ()
    key: str | None = None
    #: who added it, when the scene file does not list it ("lawine play": a frame system), for messages
    added_by: str = ""


@dataclass
class EntitySpec:
    name: str
    tables: dict[str, dict[str, Any]]
    index: int


@dataclass
class SceneSpec:
    """A validated scene file, ready to build (``engine.scene.Scene.from_spec``)."""

    path: Path
    settings: dict[str, Any]
    systems: list[SystemSpec] = field(default_factory=list)
    entities: list[EntitySpec] = field(default_factory=list)
    sections: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def file(self) -> str:
        return str(self.path)


def read_scene(path: str | Path) -> SceneSpec:
    """Read and validate a scene file; raise SceneError with every problem found."""
    path = Path(path)
    problem = unreadable(path, "a scene file")
    if problem:
        raise SceneError.single(path, "", problem)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise SceneError.single(path, "", f"cannot read: {err}") from None
    return parse_scene(text, path)


def parse_scene(text: str, path: str | Path = "<scene>") -> SceneSpec:
    """Validate scene TOML text. ``path`` is used in messages and to resolve relative resource paths."""
    path = Path(path)
    text = text.removeprefix("\ufeff")  # a byte-order mark some editors write: not part of the TOML
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise SceneError.single(path, "", f"not valid TOML: {err}") from None
    except RecursionError:  # (arrays or tables nested hundreds deep: the parser recurses per level)
        raise SceneError.single(path, "", "not valid TOML here: arrays or tables nested too deeply") from None
    ctx = Context(str(path), base_dir=path.parent if path.parent != Path("") else Path.cwd())
    try:
        spec = parse_data(data, ctx, path)
    except RecursionError:  # (the checks walk nested values too)
        raise SceneError.single(path, "", "values nested too deeply to check") from None
    ctx.raise_if_any()
    if not spec.systems and not spec.entities:  # (an empty file, or settings alone)
        raise SceneError.single(path, "", "the scene is empty: no [systems.<name>] table and no [[entities]], "
                                "nothing to simulate (see scenes/ for examples)")
    return spec


def parse_data(data: dict[str, Any], ctx: Context, path: Path) -> SceneSpec:
    sections = _sections()
    known = ["scene", "systems", "entities", *sections]
    for key in data:
        if key not in known:
            ctx.problem(key, f"unknown top-level key (known: {', '.join(known)})")
    scene_table = data.get("scene", {})
    if not isinstance(scene_table, dict):
        ctx.expected("scene", "a table", scene_table)
        scene_table = {}
    settings = parse_table(scene_table, SCENE_SCHEMA, ctx, "scene")
    spec = SceneSpec(path=path, settings=settings)
    spec.systems = _parse_systems(data.get("systems", {}), ctx)
    spec.entities = _parse_entities(data.get("entities", []), ctx)
    for name, schema in sections.items():
        table = data.get(name, {})
        if not isinstance(table, dict):
            ctx.expected(name, "a table", table)
            continue
        spec.sections[name] = parse_table(table, schema, ctx, name)
    return spec


def _parse_systems(table: Any, ctx: Context) -> list[SystemSpec]:
    if not isinstance(table, dict):
        ctx.expected("systems", "a table of [systems.<name>] tables", table)
        return []
    out = []
    for name, body in table.items():
        key = f"systems.{name}"
        if not isinstance(body, dict):
            ctx.expected(key, "a table", body)
            continue
        common_values = {k: body[k] for k in COMMON_SYSTEM_KEYS if k in body}
        common = parse_table(common_values, COMMON_SYSTEM_KEYS, ctx, key)
        if "system" in body and "system" not in common:
            continue  # (its own problem is reported: checking the table against the class its name
            # would load instead, or saying that name is unknown, would be a second, wrong one)
        target = common.get("system") or name
        try:
            cls = load_system(target, ctx.base_dir)
        except PluginError as err:
            ctx.problem(f"{key}.system" if "system" in body else key, str(err))
            continue
        own = {k: v for k, v in body.items() if k not in COMMON_SYSTEM_KEYS}
        reserved = set(cls.params) & set(COMMON_SYSTEM_KEYS)
        if reserved:
            ctx.problem(key, f"system class {cls.__name__} declares reserved parameter names {sorted(reserved)}")
        params = parse_table(own, cls.params, ctx, key, convert_defaults=True)
        out.append(
            SystemSpec(
                name=name,
                cls=cls,
                params=params,
                enabled=common.get("enabled", True),
                after=common.get("after", ()),
                before=common.get("before", ()),
                key=common.get("key"),
            )
        )
    _check_keys(out, ctx)
    return out


def _check_keys(systems: list[SystemSpec], ctx: Context) -> None:
    """Each ``key`` must be a key name, not one of the player's own keys, and not taken by another
    system (compared as the player compares them: :func:`engine.keys.key_name`)."""
    from engine.keys import key_name, unknown_key
    from engine.player import BINDINGS

    player_keys = {b.key: b.help for b in BINDINGS}
    # (held with the mouse, not bound: shift + left drag pans, so pressing shift would toggle too)
    player_keys.update(dict.fromkeys(("LSHIFT", "RSHIFT"), "pan with the left mouse button"))
    taken: dict[str, str] = {}
    for sp in systems:
        if sp.key is None:
            continue
        where = f"systems.{sp.name}.key"
        why = unknown_key(sp.key)
        if why is not None:
            ctx.problem(where, why)
            continue
        name = key_name(sp.key)
        if name in player_keys:
            ctx.problem(where, f"{sp.key!r} is the player's own key ({player_keys[name]}): choose another")
        elif name in taken:
            ctx.problem(where, f"{sp.key!r} already toggles systems.{taken[name]}: choose another")
        else:
            taken[name] = sp.name


def _parse_entities(items: Any, ctx: Context) -> list[EntitySpec]:
    if not isinstance(items, list):
        ctx.expected("entities", "an array of [[entities]] tables", items)
        return []
    tables = entity_tables()
    out = []
    seen: dict[str, tuple[int, bool]] = {}  # name -> (the entry that has it, whether written)
    for i, item in enumerate(items):
        key = f"entities[{i}]"
        if not isinstance(item, dict):
            ctx.expected(key, "a table", item)
            continue
        name = item.get("name", f"entity{i}")
        if not isinstance(name, str) or not name:
            ctx.expected(f"{key}.name", "a non-empty string", name)
            name = f"entity{i}"
        written = "name" in item
        if name in seen:
            first, first_written = seen[name]
            if written and not first_written:  # (the name the author wrote clashes with a default)
                ctx.problem(f"{key}.name", f"duplicate entity name {name!r}: entities[{first}] has no name and "
                                           f"is called {name!r} by default; name one of them otherwise")
            elif not written:  # (its default is a name another entry wrote)
                ctx.problem(f"{key}.name", f"no name, and its default {name!r} is the name of entities[{first}]: "
                                           "give this entity a name")
            else:
                ctx.problem(f"{key}.name", f"duplicate entity name {name!r}")
        seen.setdefault(name, (i, written))
        parsed: dict[str, dict[str, Any]] = {}
        for table_name, body in item.items():
            if table_name == "name":
                continue
            tkey = f"{key}.{table_name}"
            if table_name not in tables:
                ctx.problem(tkey, f"unknown component table (known: {', '.join(sorted(tables))})")
                continue
            if not isinstance(body, dict):
                ctx.expected(tkey, "a table", body)
                continue
            parsed[table_name] = parse_table(body, tables[table_name].schema, ctx, tkey)
        if not [k for k in item if k != "name"]:
            ctx.problem(key, f"entity {name!r} has no component tables (known: {', '.join(sorted(tables))})")
        out.append(EntitySpec(name=name, tables=parsed, index=i))
    return out
