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
from engine.schema import Array, Bool, Choice, Field, Float, Int, PerParticle, Str, StrList, Vec
from engine.system import FIXED_STAGES, FRAME_STAGES, STAGES, System

__all__ = [
    "FIXED_STAGES",
    "FRAME_STAGES",
    "STAGES",
    "Array",
    "Bool",
    "Choice",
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
    "Vec",
]


def __getattr__(name: str):
    # Scene pulls in esper and the entity tables; load it on first use.
    if name == "Scene":
        from engine.scene import Scene

        return Scene
    raise AttributeError(f"module 'engine' has no attribute {name!r}")
