"""lawine's engine: scenes, the schedule, the clock, plugins and the command line.

The public API::

    from engine import Scene, System
    scene = Scene.load("scenes/freefall.toml")
    scene.step(100)
    state = scene.snapshot()

Importing ``engine`` is cheap: numba and pyglet load only when a system that
needs them is used.
"""

from engine.errors import LawineError, Problem, SceneError

#: where each lazily loaded name lives: importing ``engine`` (the ``lawine`` command does, before it
#: can catch a Ctrl-C) loads no numpy; the first use of a name loads its module
_LAZY = {
    **dict.fromkeys(("Array", "Bool", "Choice", "Custom", "Field", "Float", "Int", "PerParticle", "Str", "StrList",
                     "Table", "Vec"), "engine.schema"),
    **dict.fromkeys(("FIXED_STAGES", "FRAME_STAGES", "STAGES", "System"), "engine.system"),
    "Scene": "engine.scene",
}

__all__ = [
    "FIXED_STAGES",
    "FRAME_STAGES",
    "STAGES",
    "Array",
    "Bool",
    "Choice",
    "Custom",
    "Field",
    "Float",
    "Int",
    "LawineError",
    "PerParticle",
    "Problem",
    "Scene",
    "SceneError",
    "Str",
    "StrList",
    "System",
    "Table",
    "Vec",
]


def __getattr__(name: str):
    # (Scene pulls in esper and the entity tables; the schema and System, numpy)
    import importlib

    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    try:  # a submodule, as `import engine; engine.schema.Float` found it bound before the names were lazy
        return importlib.import_module(f"engine.{name}")
    except ModuleNotFoundError as err:
        if err.name != f"engine.{name}":
            raise
    raise AttributeError(f"module 'engine' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
