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

Either way what is named must be a :class:`~engine.system.System` subclass
with a valid stage, or the scene is refused with a clear message.
"""

from __future__ import annotations

import importlib.metadata
import pkgutil
from functools import cache

from engine.errors import LawineError
from engine.system import System, is_system_class

__all__ = ["GROUP", "PluginError", "available_systems", "load_system", "resolve_dotted"]

GROUP = "lawine.systems"


class PluginError(LawineError):
    """A system that cannot be found, imported, or is not a system class."""


@cache
def _entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    found: dict[str, importlib.metadata.EntryPoint] = {}
    for ep in importlib.metadata.entry_points(group=GROUP):
        # First registration wins; a duplicate from another distribution is ignored.
        found.setdefault(ep.name, ep)
    return found


def refresh() -> None:
    """Forget the cached entry points (after installing a plugin at run time, e.g. in tests)."""
    _entry_points.cache_clear()
    importlib.invalidate_caches()


def available_systems() -> dict[str, importlib.metadata.EntryPoint]:
    """Every registered system name and its entry point, built-in and plugins alike."""
    return dict(_entry_points())


def _check(obj: object, what: str) -> type[System]:
    if not is_system_class(obj):
        raise PluginError(
            f"{what} is {obj!r}, not a lawine system class "
            "(a subclass of engine.System with a stage)"
        )
    return obj  # type: ignore[return-value]


def resolve_dotted(path: str) -> type[System]:
    """Import ``"pkg.mod:Class"`` (or ``"pkg.mod.Class"``) and check it is a system class."""
    try:
        obj = pkgutil.resolve_name(path)
    except (ImportError, AttributeError, ValueError) as err:
        raise PluginError(f"cannot import system {path!r}: {err}") from None
    except Exception as err:  # a plugin module that raises on import
        raise PluginError(f"importing system {path!r} failed: {type(err).__name__}: {err}") from None
    return _check(obj, repr(path))


def load_system(name: str) -> type[System]:
    """The system class registered as ``name``, or the class a dotted path names."""
    if ":" in name or ("." in name and name not in _entry_points()):
        return resolve_dotted(name)
    eps = _entry_points()
    if name not in eps:
        if not eps:
            raise PluginError(
                f"unknown system {name!r}: no systems are registered at all; "
                "is lawine installed? (pip install -e .)"
            )
        raise PluginError(f"unknown system {name!r} (known: {', '.join(sorted(eps))})")
    ep = eps[name]
    try:
        obj = ep.load()
    except Exception as err:
        raise PluginError(f"system {name!r} ({ep.value}) failed to load: {type(err).__name__}: {err}") from None
    return _check(obj, f"system {name!r} ({ep.value})")
