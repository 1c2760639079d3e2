"""Finding systems: entry points of the ``lawine.systems`` group, or a dotted path.

Built-in systems are registered through the very same entry-point group in
lawine's own ``pyproject.toml``, so built-ins and plugins share one path. A
third-party package adds a system without touching lawine::

    # the plugin's pyproject.toml
    [project.entry-points."lawine.systems"]
    wind = "lawine_wind:Wind"

A scene may also name a class directly, without an entry point::

    [systems.wind]
    system = "mypkg.wind:Wind"    # resolved with pkgutil.resolve_name

(a module found nowhere on the import path is looked for in the scene file's folder too,
so ``system = "mywind:Wind"`` finds ``mywind.py`` next to the scene).

Either way what is named must be a :class:`~engine.system.System` subclass
with a valid stage, or the scene is refused with a clear message.

A name registered twice: a built-in name stays the built-in system (a plugin that
registers it too is ignored, and ``lawine systems`` says so); a name two plugins
register is ambiguous, and a scene using it is refused naming both.
"""

from __future__ import annotations

import importlib.metadata
import pkgutil
import sys
from collections.abc import Mapping
from functools import cache
from pathlib import Path

from engine.errors import LawineError
from engine.system import STAGES, System, is_system_class

__all__ = ["BUILT_IN", "GROUP", "PluginError", "available_systems", "conflicts", "load_system", "resolve_dotted"]

GROUP = "lawine.systems"


class PluginError(LawineError):
    """A system that cannot be found, imported, or is not a system class."""


#: The distribution whose registrations are the built-in systems.
BUILT_IN = "lawine"


def _distribution(ep: importlib.metadata.EntryPoint) -> str:
    return ep.dist.name if ep.dist is not None else "?"


@cache
def _registrations() -> tuple[dict[str, importlib.metadata.EntryPoint], dict[str, list[str]]]:
    """(the entry point each name resolves to, the conflicts: name -> one line per registration
    that was not taken, or that makes the name ambiguous).

    A built-in name stays the built-in system: a plugin registering it as well is ignored (and
    reported). Two plugins registering one name leave it ambiguous: neither is taken, so which
    one a scene gets never depends on the order in which packages happen to be found.
    """
    claims: dict[str, list[importlib.metadata.EntryPoint]] = {}
    for ep in importlib.metadata.entry_points(group=GROUP):
        same = claims.setdefault(ep.name, [])
        if not any(o.value == ep.value and _distribution(o) == _distribution(ep) for o in same):
            same.append(ep)  # (one distribution seen twice on the path is one registration)
    found: dict[str, importlib.metadata.EntryPoint] = {}
    conflicts: dict[str, list[str]] = {}
    for name, eps in claims.items():
        built_in = [ep for ep in eps if _distribution(ep) == BUILT_IN]
        if len(eps) == 1 or len(built_in) == 1:
            chosen = built_in[0] if built_in else eps[0]
            found[name] = chosen
            ignored = [ep for ep in eps if ep is not chosen]
            if ignored:
                conflicts[name] = [
                    f"{_distribution(ep)} also registers {name!r} ({ep.value}): ignored, a built-in system "
                    "keeps its name (register the plugin under another name)" for ep in ignored
                ]
        else:
            found[name] = eps[0]
            who = ", ".join(f"{_distribution(ep)} ({ep.value})" for ep in eps)
            conflicts[name] = [f"{name!r} is registered by several packages: {who}; rename one, or name the "
                               "class in the scene (system = \"module:Class\")"]
    return found, conflicts


def _entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    return _registrations()[0]


def conflicts() -> dict[str, list[str]]:
    """System names registered more than once: name -> what was done about each extra registration."""
    return dict(_registrations()[1])


def refresh() -> None:
    """Forget the cached entry points (after installing a plugin at run time, e.g. in tests)."""
    _registrations.cache_clear()
    importlib.invalidate_caches()


def available_systems() -> dict[str, importlib.metadata.EntryPoint]:
    """Every registered system name and its entry point, built-in and plugins alike."""
    return dict(_entry_points())


def _check(obj: object, what: str) -> type[System]:
    if not is_system_class(obj):
        if isinstance(obj, type) and issubclass(obj, System) and obj is not System:
            raise PluginError(f"{what}: its stage {getattr(obj, 'stage', None)!r} is not one of lawine's "
                              f"({', '.join(STAGES)})")
        raise PluginError(
            f"{what} is {obj!r}, not a lawine system class "
            "(a subclass of engine.System with a stage)"
        )
    from engine.schema import REQUIRED, Context, Field, Kind, as_written

    query = getattr(obj, "query", ())
    if not isinstance(query, tuple) or not all(isinstance(c, type) for c in query):
        raise PluginError(f"{what}: its query must be a tuple of component classes, e.g. (Velocity,), "
                          f"found {query!r}")
    for attribute in ("after", "before", "sets"):
        names = getattr(obj, attribute, ())
        if not isinstance(names, tuple) or not all(isinstance(n, str) for n in names):
            raise PluginError(f"{what}: its {attribute} must be a tuple of system or set names, e.g. "
                              f"(\"gravity\",), found {names!r}")
    params = getattr(obj, "params", {})
    if not isinstance(params, Mapping) or not all(isinstance(k, str) and isinstance(f, Field)
                                                  for k, f in params.items()):
        raise PluginError(f"{what}: its params must map names to engine.Field (Field(Float(), default=...)), "
                          f"found {params!r}")
    taken = set(dir(System)) | {"scene", "instance_name"}
    for key, spec in params.items():
        if key in taken:
            raise PluginError(f"{what}: its param {key!r} would hide the System attribute of that name: rename it")
        if not isinstance(spec.kind, Kind):
            raise PluginError(f"{what}: its param {key!r} has kind {spec.kind!r}, not an engine kind "
                              "(Float(), Int(), Bool(), Vec(3), ...)")
        if spec.default is REQUIRED or spec.default is None:
            continue
        # a default is checked as the same value written in the scene (tuples and arrays as lists), and
        # engine.schema.parse_table hands it over converted, anew for each scene, as it does a written one
        ctx = Context(what)
        spec.kind.convert(as_written(spec.default), ctx, key)
        if ctx.problems:
            raise PluginError(f"{what}: the default of its param {key!r} is not valid: {ctx.problems[0].message}")
    return obj  # type: ignore[return-value]


def resolve_dotted(path: str, beside: Path | None = None) -> type[System]:
    """Import ``"pkg.mod:Class"`` (or ``"pkg.mod.Class"``) and check it is a system class.

    ``beside`` (a scene's folder): a module found nowhere on the import path is looked for there
    too, so ``system = "mywind:Wind"`` finds ``mywind.py`` next to the scene file."""
    try:
        obj = _resolve(path, beside)
    except (ImportError, AttributeError, ValueError) as err:
        raise PluginError(f"cannot import system {path!r}: {err}") from None
    except (Exception, SystemExit) as err:  # a plugin module that raises (or exits) on import
        raise PluginError(f"importing system {path!r} failed: {type(err).__name__}: {err}") from None
    return _check(obj, repr(path))


def _resolve(path: str, beside: Path | None) -> object:
    top = path.split(":", 1)[0].split(".", 1)[0]
    here = beside is not None and ((beside / f"{top}.py").exists() or (beside / top / "__init__.py").exists())
    try:
        obj = pkgutil.resolve_name(path)
    except ModuleNotFoundError as err:
        if err.name != top or not here:
            raise
        sys.path.insert(0, str(beside))
        try:
            obj = pkgutil.resolve_name(path)
        finally:
            sys.path.remove(str(beside))
    except AttributeError:
        if here:
            _not_shadowed(top, beside)
        raise
    if here:
        _not_shadowed(top, beside)
    return obj


def _not_shadowed(top: str, beside: Path) -> None:
    """Refuse when the module ``top`` that was imported is not the one next to the scene (a module
    of that name elsewhere on the import path, or loaded before from another scene's folder)."""
    where = Path(getattr(sys.modules.get(top), "__file__", None) or "")
    folder = where.parent if where.name != "__init__.py" else where.parent.parent
    if folder.resolve() != beside.resolve():
        raise ImportError(f"the {top!r} next to the scene is shadowed by the module {top!r} from {where}: "
                          "rename one")


def load_system(name: str, beside: Path | None = None) -> type[System]:
    """The system class registered as ``name``, or the class a dotted path names (looked for beside
    the scene file too: :func:`resolve_dotted`)."""
    if ":" in name or ("." in name and name not in _entry_points()):
        return resolve_dotted(name, beside)
    eps = _entry_points()
    if name not in eps:
        if not eps:
            raise PluginError(
                f"unknown system {name!r}: no systems are registered at all; "
                "is lawine installed? (pip install -e .)"
            )
        raise PluginError(f"unknown system {name!r} (known: {', '.join(sorted(eps))})")
    ep = eps[name]
    clash = _registrations()[1].get(name)
    if clash and _distribution(ep) != BUILT_IN:  # several plugins, no built-in: ambiguous
        raise PluginError(clash[0])
    try:
        obj = ep.load()
    except (Exception, SystemExit) as err:  # (a plugin that exits on import must not end the listing)
        raise PluginError(f"system {name!r} ({ep.value}) failed to load: {type(err).__name__}: {err}") from None
    return _check(obj, f"system {name!r} ({ep.value})")
