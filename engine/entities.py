"""Entity tables: how ``[[entities]]`` in a scene file become esper entities.

Each key of an ``[[entities]]`` entry other than ``name`` names an *entity
table* (``particles``, ``terrain``, ``emitter``; a module listed in ``_MODULES`` or added
with :func:`register_module` may define more). An entity table has a schema (checked when the
scene is parsed) and a builder (run when the scene is built) that turns the checked values into
components and appends them to the entity under construction. Builders record problems found while
building (a missing resource file, per-particle lists of the wrong length) in
the :class:`~engine.schema.Context` instead of raising, so every problem of a
scene is reported at once.

Modules that define entity tables are listed in ``_MODULES`` and imported on
first use, so importing the engine stays cheap.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from engine.schema import Context, Field

if TYPE_CHECKING:
    from engine.scene import Scene

__all__ = ["EntityBuild", "EntityTable", "entity_table", "entity_tables"]


@dataclass
class EntityBuild:
    """An entity under construction: its name, all its validated tables, and the components so far."""

    name: str
    tables: dict[str, dict[str, Any]]
    components: list[object] = field(default_factory=list)
    #: the entity's place in the scene's ``[[entities]]`` list (0 first)
    index: int = 0

    def find(self, component_type: type) -> Any:
        """The component of this type added so far, or None."""
        for c in self.components:
            if isinstance(c, component_type):
                return c
        return None


Builder = Callable[[dict[str, Any], Context, str, "Scene", EntityBuild], None]


@dataclass(frozen=True)
class EntityTable:
    name: str
    schema: Mapping[str, Field]
    build: Builder
    doc: str
    #: tables that must be built before this one when both are on an entity
    after: tuple[str, ...] = ()


_TABLES: dict[str, EntityTable] = {}
_MODULES: tuple[str, ...] = ("engine.particles_table", "engine.terrain_table", "engine.emitter_table")
_loaded = False


def entity_table(
    name: str, schema: Mapping[str, Field], doc: str, after: tuple[str, ...] = ()
) -> Callable[[Builder], Builder]:
    """Register a builder for the entity table ``name``."""

    def register(build: Builder) -> Builder:
        _TABLES[name] = EntityTable(name, schema, build, doc, after)
        return build

    return register


def register_module(module: str) -> None:
    """Add a module that defines entity tables (imported on first use)."""
    global _MODULES, _loaded
    if module not in _MODULES:
        _MODULES = (*_MODULES, module)
        _loaded = False


def entity_tables() -> dict[str, EntityTable]:
    global _loaded
    if not _loaded:
        for module in _MODULES:
            importlib.import_module(module)
        _loaded = True
    return _TABLES


def build_order(names: list[str]) -> list[str]:
    """Order an entity's tables so each is built after the tables it depends on."""
    tables = entity_tables()
    ordered: list[str] = []

    def visit(n: str) -> None:
        if n in ordered:
            return
        for dep in tables[n].after:
            if dep in names:
                visit(dep)
        ordered.append(n)

    for n in names:
        visit(n)
    return ordered
