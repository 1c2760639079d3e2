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
so ``system = "mywind:Wind"`` finds ``mywind.py`` next to the scene). Such a module belongs to
its folder: it is imported as a submodule of a package private to that folder
(``_lawine_scene_<hash>.mywind``), so two folders that each have a ``mywind.py`` give each of their
scenes its own, in one ``lawine validate a/s.toml b/s.toml`` or one Python process, and within
it ``from . import helpers`` finds the ``helpers.py`` of the same folder. (An absolute ``import
helpers`` at its top works too, the folder being on the import path while its module is imported;
but a plain name is one module in a process, so a second folder whose module imports its own
``helpers`` so is refused: :func:`_import_beside`.)
A module of that name that the import path does have, elsewhere, shadows the one next to the
scene: that is refused (rename one), rather than run the one the author did not mean.

Either way what is named must be a :class:`~engine.system.System` subclass
with a name and a valid stage, or the scene is refused with a clear message.

A name registered twice: a built-in name stays the built-in system (a plugin that
registers it too is ignored, and ``lawine systems`` says so); a name two plugins
register is ambiguous, and a scene using it is refused naming both.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.metadata
import pkgutil
import sys
import types
from collections.abc import Mapping
from functools import cache
from pathlib import Path

from engine.errors import LawineError, raised_at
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
            name = getattr(obj, "name", None)
            if not isinstance(name, str) or not name:
                raise PluginError(f"{what}: its name is {name!r}: a system class says its name (name = \"wind\"), "
                                  "the one after/before find it by")
            raise PluginError(f"{what}: its stage {getattr(obj, 'stage', None)!r} is not one of lawine's "
                              f"({', '.join(STAGES)})")
        import types

        # (a module as its file: lawine imports a scene's modules under names private to their folder)
        shown = f"module {getattr(obj, '__file__', None) or obj.__name__}" if isinstance(obj, types.ModuleType) \
            else repr(obj)
        raise PluginError(
            f"{what} is {shown}, not a lawine system class "
            "(a subclass of engine.System with a name and a stage)"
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
        # (nested Table defaults too: converting_defaults)
        ctx = Context(what, converting_defaults=True)
        try:
            spec.kind.convert(as_written(spec.default), ctx, key)
        except KeyboardInterrupt:  # (Ctrl-C stays an interrupt)
            raise
        except BaseException as err:  # the plugin's own converter (Custom, a Kind of its own)
            raise PluginError(f"{what}: checking the default of its param {key!r} failed: {raised_at(err)}") from None
        if ctx.problems:
            first = ctx.problems[0]
            inner = f"{first.key}: " if first.key != key else ""  # (a default nested in a Table default)
            raise PluginError(f"{what}: the default of its param {key!r} is not valid: {inner}{first.message}")
    return obj  # type: ignore[return-value]


def resolve_dotted(path: str, beside: Path | None = None) -> type[System]:
    """Import ``"pkg.mod:Class"`` (or ``"pkg.mod.Class"``) and check it is a system class.

    ``beside`` (a scene's folder): a module found nowhere on the import path is looked for there
    too, so ``system = "mywind:Wind"`` finds ``mywind.py`` next to the scene file."""
    try:
        obj = _resolve(path, beside)
    except (ImportError, AttributeError, ValueError) as err:
        raise PluginError(f"cannot import system {path!r}: {err}") from None
    except KeyboardInterrupt:  # (Ctrl-C stays an interrupt)
        raise
    except BaseException as err:  # a plugin module that raises (or exits) on import
        raise PluginError(f"importing system {path!r} failed: {type(err).__name__}: {err}") from None
    return _check(obj, repr(path))


def _resolve(path: str, beside: Path | None) -> object:
    top = path.split(":", 1)[0].split(".", 1)[0]
    if beside is None or not top.isidentifier() or not _in_folder(top, beside):
        return pkgutil.resolve_name(path)
    beside = beside.resolve()
    found = _on_import_path(top)
    if found is not None:
        if Path(found).is_absolute() and _folder_of(found) == beside:
            return pkgutil.resolve_name(path)  # (the folder is on the import path: the same file, imported as usual)
        raise ImportError(f"the {top!r} next to the scene is shadowed by the module {top!r} from {found}: "
                          "rename one")
    return _import_beside(path, top, beside)


def _in_folder(top: str, folder: Path) -> bool:
    """Whether ``folder`` has a module ``top``: ``top.py`` or a package ``top/__init__.py``."""
    return (folder / f"{top}.py").is_file() or (folder / top / "__init__.py").is_file()


#: Folders whose modules :func:`_import_beside` imported (resolved): what it left in sys.modules under
#: their own names (a sibling imported by absolute name) is no module of the import path proper.
_SCENE_FOLDERS: set[Path] = set()


def _folder_of(location: str | Path) -> Path:
    """The folder a module's file is in (a package's ``__init__.py``: the folder holding the package)."""
    where = Path(location)
    return (where.parent.parent if where.name == "__init__.py" else where.parent).resolve()


def _file_of(module: types.ModuleType) -> str | None:
    spec = getattr(module, "__spec__", None)
    return getattr(module, "__file__", None) or (spec.origin if spec is not None else None)


def _on_import_path(top: str) -> str | None:
    """Where the import path finds the top-level module ``top`` (its file, or what stands in for one:
    ``built-in``, a namespace package's folder), without importing it; None where it has none.

    A module already imported counts as found where it was found, except one a scene folder's import
    left behind (:data:`_SCENE_FOLDERS`): those are asked of the import path's finders anew."""
    module = sys.modules.get(top)
    if module is not None:
        file = _file_of(module)
        if file is None or not Path(file).is_absolute() or _folder_of(file) not in _SCENE_FOLDERS:
            return file or repr(module)
    for finder in sys.meta_path:  # (what importlib does for an import, short of loading: no sys.modules)
        find_spec = getattr(finder, "find_spec", None)
        spec = find_spec(top, None) if find_spec is not None else None
        if spec is not None:
            if spec.origin not in (None, "namespace"):
                return spec.origin
            return next(iter(spec.submodule_search_locations or ()), top)  # (a namespace package)
    return None


def _scene_package(folder: Path) -> str:
    """The name of the package private to ``folder`` (made on first use): its modules are its submodules."""
    name = "_lawine_scene_" + hashlib.sha256(str(folder).encode("utf-8", "surrogateescape")).hexdigest()[:16]
    if name not in sys.modules:
        package = types.ModuleType(name, f"the modules next to the scenes in {folder}")
        package.__path__ = [str(folder)]
        package.__package__ = name
        package.__spec__ = importlib.machinery.ModuleSpec(name, None, is_package=True)
        package.__spec__.submodule_search_locations = [str(folder)]
        sys.modules[name] = package
    return name


def _import_beside(path: str, top: str, folder: Path) -> object:
    """What ``path`` names, its module ``top`` imported from ``folder`` (the scene's) as a submodule of
    the folder's own package, so that another folder's module of that name is another module.

    A sibling that another scene folder's module imported by absolute name (``import helpers``) sits in
    sys.modules under that plain name. It is set aside while this folder's module is imported, so that
    an absolute import there finds this folder's own, and put back after: where this folder's module
    imported its own under the same plain name, the two folders would share one name for two modules
    (the first folder's module importing it again, at run time, would get the second's), so that is
    refused (``from . import helpers`` keeps each folder's private)."""
    package = _scene_package(folder)
    others = _SCENE_FOLDERS - {folder}
    aside: dict[str, types.ModuleType] = {}
    if others:
        own = {p.stem for p in folder.glob("*.py")} | {p.parent.name for p in folder.glob("*/__init__.py")}
        for name, module in list(sys.modules.items()):
            if name.split(".", 1)[0] not in own or module is None:
                continue
            file = _file_of(module)
            if file is not None and Path(file).is_absolute() and _folder_of(file) in others:
                aside[name] = sys.modules.pop(name)
    _SCENE_FOLDERS.add(folder)
    before = set(sys.modules)
    sys.path.insert(0, str(folder))  # (for an absolute import of a sibling while the module is imported)
    try:
        found = pkgutil.resolve_name(f"{package}.{path}")
    except (ImportError, AttributeError, ValueError) as err:
        if type(err) not in (ImportError, ModuleNotFoundError, AttributeError, ValueError):
            raise
        # said as the scene wrote it, without the private package's name
        raise type(err)(str(err).replace(f"{package}.", "")) from None
    finally:
        sys.path.remove(str(folder))
        clash = sorted(name for name in aside if name in sys.modules)
        sys.modules.update(aside)  # (the first folder's stay what its modules import, refused or not)
    if clash:
        # forget what this folder's refused import left (its modules, under the package or plain names;
        # the first folder's, put back above, are not this folder's), so that loading the scene again
        # imports it again, and is refused again
        for name in set(sys.modules) - before:
            module = sys.modules[name]
            file = _file_of(module) if module is not None else None
            if name.startswith(package + ".") or (
                    file is not None and Path(file).is_absolute() and _folder_of(file) == folder):
                del sys.modules[name]
        first = _folder_of(_file_of(aside[clash[0]]) or "")
        raise ImportError(f"{clash[0]!r} is imported by absolute name (import {clash[0]}) from this scene's "
                          f"folder and from {first}: one name, one module in a process; import it relatively "
                          f"(from . import {clash[0]}) or rename one")
    return found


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
    except KeyboardInterrupt:  # (Ctrl-C stays an interrupt)
        raise
    except BaseException as err:  # (a plugin that exits on import must not end the listing)
        raise PluginError(f"system {name!r} ({ep.value}) failed to load: {type(err).__name__}: {err}") from None
    return _check(obj, f"system {name!r} ({ep.value})")
