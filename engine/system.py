"""The system base class: what every built-in and plugin system derives from.

A system is an esper :class:`~esper.Processor` with a little metadata that the
:class:`~engine.schedule.Schedule` reads:

``name``
    The name scenes use (``[systems.drag]``) and the entry-point name; required (a class without
    one is refused when it is loaded), also for a class a scene names by dotted path, whose kind
    ``after``/``before`` find by it.
``stage``
    Which stage it runs in: fixed-step stages ``spawn, forces, integrate,
    collide, post`` (run every substep, ``dt`` = the substep in seconds) or frame
    stages ``interpolate, shadow, render, overlay, hud`` (run once per drawn frame).
``query``
    The component types it needs. It runs only when some entity has all of
    them and :meth:`System.has_work` agrees (by default: a matched particle
    block has live particles). An empty query means "always has work".
``after`` / ``before``
    Names of systems (or sets) it must run after / before inside its stage: a name stands
    for the system of that scene name and for every system of that class ``name`` (so
    ``after = ("gravity",)`` also orders it after ``[systems.g] system = "gravity"``).
    Class-level constraints are soft: a name absent from the scene is ignored.
``unique``
    True, set on the class itself: a scene may run one system of this class (or of a subclass
    of it) only: a second integration, terrain or gravity would do the physics twice. The
    built-in systems are; a plugin is not unless it says so (:func:`unique_root`).
``sets``
    Named sets it belongs to (``debug``); a set can be switched off as a whole.
``params``
    Its parameters as a schema (``dict[str, Field]``). The scene table is
    validated against it and the values arrive as keyword arguments.

Example plugin::

    from engine import System, Field, Float
    from components import Velocity

    class Wind(System):
        '''Constant wind pushing particles sideways.'''
        name = "wind"
        stage = "forces"
        query = (Velocity,)
        params = {"speed": Field(Float(), default=5.0, unit="m/s")}

        def process(self, dt):
            for _, (vel,) in self.matches():
                vel.linear[:, 0] += 0.1 * (self.speed - vel.linear[:, 0]) * dt
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, ClassVar

import esper

from components.particles import ParticleBlock
from engine.schema import Field

if TYPE_CHECKING:
    from engine.scene import Scene

__all__ = ["FIXED_STAGES", "FRAME_STAGES", "PHYSICS_STAGES", "STAGES", "System", "is_system_class", "unique_root"]

#: Stages run every fixed (sub)step, in this order.
FIXED_STAGES: tuple[str, ...] = ("spawn", "forces", "integrate", "collide", "post")
#: Stages run once per drawn frame, in this order.
FRAME_STAGES: tuple[str, ...] = ("interpolate", "shadow", "render", "overlay", "hud")
STAGES: tuple[str, ...] = FIXED_STAGES + FRAME_STAGES
#: The stages whose systems decide whether a particle rests: switching one, or giving one of its
#: declared parameters a new value while the scene runs, wakes the sleepers (:mod:`systems.sleep`).
PHYSICS_STAGES: tuple[str, ...] = ("forces", "integrate", "collide")


class System(esper.Processor):
    """Base class of lawine systems. Subclasses set the class attributes and override :meth:`process`."""

    name: ClassVar[str] = ""
    stage: ClassVar[str] = "post"
    query: ClassVar[tuple[type, ...]] = ()
    after: ClassVar[tuple[str, ...]] = ()
    before: ClassVar[tuple[str, ...]] = ()
    sets: ClassVar[tuple[str, ...]] = ()
    params: ClassVar[Mapping[str, Field]] = {}
    unique: ClassVar[bool] = False

    def __init__(self, scene: Scene, **params: Any) -> None:
        super().__init__()
        self.scene = scene
        #: instance name: the key of the scene's ``[systems.<name>]`` table
        self.instance_name = type(self).name
        for key, value in params.items():
            setattr(self, key, value)
        object.__setattr__(self, "_constructed", True)

    def __setattr__(self, name: str, value: Any) -> None:
        """Set an attribute; a declared parameter of a physics system (stage forces, integrate or
        collide) given a value after construction tells the scene (:meth:`engine.scene.Scene.physics_changed`):
        the rests the sleep system judged under the old value no longer hold. (Changing an array
        parameter in place is not seen: assign a new one.)"""
        object.__setattr__(self, name, value)
        if name in type(self).params and type(self).stage in PHYSICS_STAGES and self.__dict__.get("_constructed"):
            self.scene.physics_changed()

    # -- hooks -------------------------------------------------------------------------------
    def setup(self) -> None:
        """Called once after every entity and system exists. Record problems with :meth:`problem`."""

    def problem(self, key: str, message: str) -> None:
        """Report a scene problem found in :meth:`setup` (e.g. dt too large for this system)."""
        self.scene.report_problem(self._scene_key(key), message)

    def scene_warning(self, key: str, message: str) -> None:
        """Report something in the scene that works but is likely not what was meant (a system set up to
        do nothing). It goes to :attr:`Scene.warnings <engine.scene.Scene.warnings>` (once), which
        ``lawine validate``, ``run`` and ``play`` print as ``lawine: warning: <file>:
        systems.<name>.<key>: ...``: those from :meth:`setup` once the scene is built, those reported
        while it runs when ``run`` or ``play`` ends."""
        self.scene.report_warning(self._scene_key(key), message)

    def _scene_key(self, key: str) -> str:
        """``systems.<name>.<key>``, the key of this system's table (``key`` "": the table itself)."""
        where = f"systems.{self.instance_name}"
        return f"{where}.{key}" if key else where

    def _switched_off_in_scene(self) -> bool:
        """Whether the scene file switched this system off (``enabled = false``): a choice, so its setup
        leaves the checks of what it would do until it is switched on."""
        own = self.scene.schedule.by_name.get(self.instance_name)
        return own is not None and not own.enabled

    def matches(self) -> list[tuple[int, tuple[Any, ...]]]:
        """The (entity, components) pairs of the query, from esper's cache."""
        if not self.query:
            return []
        return esper.get_components(*self.query)

    def has_work(self) -> bool:
        """Run condition. Default: the query matches and a matched block has live particles."""
        if not self.query:
            return True
        for _, comps in esper.get_components(*self.query):
            first = comps[0]
            block = first if isinstance(first, ParticleBlock) else getattr(first, "block", None)
            if block is None or block.count > 0:
                return True
        return False

    def process(self, dt: float) -> None:  # type: ignore[override]
        """Advance by ``dt`` seconds (a substep for fixed stages, the frame time for frame stages)."""
        raise NotImplementedError(f"{type(self).__name__}.process")

    def reset(self) -> None:
        """Forget run-time caches (called when the scene is rebuilt)."""

    # -- description ----------------------------------------------------------------------------
    @classmethod
    def description(cls) -> str:
        doc = inspect.cleandoc(cls.__dict__.get("__doc__") or "")  # (its own: not a base class's, as getdoc gives)
        return doc.strip().splitlines()[0] if doc.strip() else "(no description)"


def is_system_class(obj: object) -> bool:
    """True for a concrete subclass of :class:`System` with a name (a non-empty string: the name
    ``after``/``before`` find its kind by, and the default of ``instance_name``) and a valid stage."""
    return (
        inspect.isclass(obj)
        and issubclass(obj, System)
        and obj is not System
        and isinstance(getattr(obj, "name", None), str)
        and obj.name != ""
        and isinstance(getattr(obj, "stage", None), str)
        and obj.stage in STAGES
    )


def unique_root(cls: type) -> type | None:
    """The class whose ``unique = True`` (set in its own body) makes ``cls`` one-per-scene: the farthest
    base of ``cls`` (or ``cls``) that says so, so that a subclass of Gravity is a gravity even when it
    says ``unique = True`` itself; None when none does (a plugin on a shared base, e.g. a debug overlay)."""
    for klass in reversed(cls.__mro__):
        if klass.__dict__.get("unique", False):
            return klass
    return None
