"""A running scene: one esper world, its schedule, its clock and its resources.

::

    from engine import Scene

    scene = Scene.load("scenes/freefall.toml")
    scene.step(100)              # 100 fixed steps of scene.dt (each with its substeps)
    state = scene.snapshot()     # dict of numpy arrays: position, velocity, radius, mass, id, ...
    scene.close()                # or use it as a context manager

A scene owns its own esper world (named ``lawine-<n>``); every call that runs
systems switches to it first, so several scenes can live side by side (tests
do this). Particle data lives in :class:`~components.ParticleBlock` components;
systems run over them in the order the :class:`~engine.schedule.Schedule`
decided.

Shared state that is not a component (the broadphase's pair list, a terrain
lookup, the renderer's window) goes into :attr:`Scene.resources`, a plain dict
keyed by name.
"""

from __future__ import annotations

import copy
import itertools
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import esper
import numpy as np

from components.particles import IdCounter, Mass, ParticleBlock, Velocity
from engine.clock import FixedClock
from engine.entities import EntityBuild, build_order, entity_tables
from engine.errors import LawineError, Problem, SceneError, SystemFailedError, raised_at
from engine.keys import key_name
from engine.scenefile import MAX_STEPS, SceneSpec, parse_scene, read_scene
from engine.schedule import Schedule, ScheduleError, SystemEntry
from engine.schema import Context
from engine.system import unique_root

__all__ = ["DEFAULT_GRAVITY", "Scene"]

#: m/s^2, y up
DEFAULT_GRAVITY = np.array([0.0, -9.81, 0.0])

_world_numbers = itertools.count(1)


class Scene:
    """A scene built from a :class:`~engine.scenefile.SceneSpec`; see the module docstring."""

    def __init__(self, spec: SceneSpec) -> None:
        self.spec = spec
        self.world = f"lawine-{next(_world_numbers)}"
        self._problems: list[Problem] = []
        self._closed = False
        self._build()

    # -- construction -----------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path) -> Scene:
        """Read, validate and build a scene file. Raises SceneError listing every problem."""
        return cls(read_scene(path))

    @classmethod
    def from_toml(cls, text: str, path: str | Path = "<scene>") -> Scene:
        """Build a scene from TOML text (``path`` is used in messages and for relative resources)."""
        return cls(parse_scene(text, path))

    def _build(self) -> None:
        try:
            self._build_world()
        except BaseException:
            # a scene that failed to build leaves no esper world behind, and "default" current
            self._drop_world()
            raise

    def _build_world(self) -> None:
        s = self.spec.settings
        self.name: str = s["name"]
        self.seed: int = s["seed"]
        self.dt: float = s["dt"]
        self.substeps: int = s["substeps"]
        self.duration: float = s["duration"]
        self.threads: int = s["threads"]
        self._gravity: np.ndarray = DEFAULT_GRAVITY.copy() if s["gravity"] is None else np.array(s["gravity"])
        self.sections = self.spec.sections
        self.rng = np.random.default_rng(self.seed)
        self.ids = IdCounter()
        #: the time and step count at which the current dt and substeps took effect, and those
        #: (a dt changed while the scene runs counts on from where the time was)
        self._t0, self._steps0 = 0.0, 0
        self._timing = (self.dt, self.substeps)
        self.time = 0.0          # simulated seconds since the start
        self.steps = 0           # fixed steps taken
        self.resources: dict[str, Any] = {}
        #: counts the changes of what acts on the particles made while the scene runs
        #: (:meth:`physics_changed`); the sleep system wakes its sleepers when it moves on
        self.physics_revision = 0
        #: copy positions into prev_position at each step start (the renderer interpolates with it)
        self.keep_previous = False
        self.entities: dict[str, int] = {}
        self.clock = FixedClock(self.dt)
        self._problems = []
        #: what works but is likely not meant (:meth:`report_warning`); the commands print these
        self.warnings: list[Problem] = []
        if self.duration / self.dt > MAX_STEPS:
            self.report_warning("scene.duration", f"duration/dt is more than {MAX_STEPS:,} steps (is dt or duration "
                                                  "wrong?): lawine run refuses a run of the scene's own duration; "
                                                  "give --steps or --duration")
        if round(self.duration / self.dt) == 0:  # (a headless run rounds its duration to whole steps)
            self.report_warning("scene.duration", f"{self.duration:g} s is less than half a step (dt = {self.dt:g} "
                                                  "s): a run of the scene's own duration has no step to run (lawine "
                                                  "run refuses it; give --steps or --duration)")
        if self.threads > 1:
            from engine.jit import set_threads

            try:
                set_threads(self.threads)
            except LawineError as err:  # (the environment's threading layer cannot start; said with the rest)
                self.report_problem("scene.threads", str(err))

        esper.switch_world(self.world)
        esper.clear_database()
        ctx = Context(self.spec.file, base_dir=self.spec.path.parent)
        tables = entity_tables()
        for entity in self.spec.entities:
            build = EntityBuild(entity.name, entity.tables, index=entity.index)
            for table_name in build_order(list(entity.tables)):
                key = f"entities[{entity.index}].{table_name}"
                try:
                    tables[table_name].build(entity.tables[table_name], ctx, key, self, build)
                except MemoryError as err:
                    why = f" ({err})" if str(err) else ""
                    ctx.problem(key, f"not enough memory to build it{why}: are the counts or sizes what you meant?")
            if build.components:
                self.entities[entity.name] = esper.create_entity(*build.components)
        self._problems.extend(ctx.problems)
        # Systems set up on a half-built world only add knock-on errors: report the entities' first.
        self._raise_problems()

        entries = []
        first_of: dict[type, str] = {}  # unique system class -> the scene name of its system
        for sys_spec in self.spec.systems:
            root = unique_root(sys_spec.cls)
            if root is not None:
                if root in first_of:
                    self.report_problem(f"systems.{sys_spec.name}",
                                        f"a second {root.name} system (the first is "
                                        f"systems.{first_of[root]}): a scene runs one, else it would do "
                                        "that work twice")
                    continue
                first_of[root] = sys_spec.name
            try:
                system = sys_spec.cls(self, **_fresh(sys_spec.params))
            except KeyboardInterrupt:  # (Ctrl-C stays an interrupt)
                raise
            except BaseException as err:  # a plugin's constructor (sys.exit too): report it, do not end
                self.report_problem(f"systems.{sys_spec.name}", f"cannot start: {type(err).__name__}: {err}")
                continue
            system.instance_name = sys_spec.name
            entries.append(
                SystemEntry(
                    system=system,
                    name=sys_spec.name,
                    stage=sys_spec.cls.stage,
                    sets=tuple(sys_spec.cls.sets),
                    enabled=sys_spec.enabled,
                    after=tuple(sys_spec.cls.after) + tuple(sys_spec.after),
                    before=tuple(sys_spec.cls.before) + tuple(sys_spec.before),
                    scene_after=tuple(sys_spec.after),
                    scene_before=tuple(sys_spec.before),
                    added_by=sys_spec.added_by,
                )
            )
        self._raise_problems()
        try:
            self.schedule = Schedule(entries)
        except ScheduleError as err:  # (every problem, each at its key: systems.<name>.after, ...)
            for key, message in err.problems:
                self.report_problem(key, message)
            self._raise_problems()
        self._check_emitters_run()
        #: key name (pyglet's spelling, e.g. "W", "F9", "_1") -> system or set name, from the scene's ``key``
        #: settings (checked by the scene file: known names, none of the player's, none twice)
        self.key_bindings: dict[str, str] = {key_name(sp.key): sp.name for sp in self.spec.systems if sp.key}
        for entry in self.schedule.entries:
            try:
                entry.system.setup()
            except SceneError as err:  # (problems at their own keys: reported with the others)
                for problem in err.problems:
                    _add_once(self._problems, problem)
            except LawineError as err:  # (a plugin's own error: at its table, with the others)
                self.report_problem(f"systems.{entry.name}", f"setup failed: {err}")
            except KeyboardInterrupt:  # (Ctrl-C stays an interrupt)
                raise
            except BaseException as err:  # a plugin's setup (sys.exit too): report it, do not end
                self.report_problem(f"systems.{entry.name}", f"setup failed: {type(err).__name__}: {err}")
        self._raise_problems()
        self._check_silent()

    def _check_silent(self) -> None:
        """Warn about a scene that runs but does less than it says: particles that nothing moves, a
        terrain that nothing collides with. (A switched-off system is a choice, not a slip; and a
        plugin in a fixed stage may do either in its own way, so a scene with one is not judged.)"""
        from components.emitter import Emitter
        from components.terrain import Terrain
        from engine.system import FIXED_STAGES
        from systems.terrain import TerrainCollision

        entries = self.schedule.entries
        if any(e.stage in FIXED_STAGES and type(e.system).__module__.split(".")[0] not in ("systems", "engine")
               for e in entries):
            return
        if self.particle_count == 0 and not esper.get_component(Emitter):
            return  # (nothing to move or to collide)
        if not any(e.stage == "integrate" for e in entries):
            self.report_warning("systems", "no system of the integrate stage: nothing moves the particles "
                                           "(add [systems.integrate])")
        if any(isinstance(e.system, TerrainCollision) for e in entries):
            return
        for entity in self.spec.entities:
            if "terrain" in entity.tables and entity.name in self.entities and \
                    esper.try_component(self.entities[entity.name], Terrain) is not None:
                self.report_warning(f"entities[{entity.index}].terrain",
                                    "no terrain system in the scene: particles pass through this terrain "
                                    "(add [systems.terrain])")

    def report_warning(self, key: str, message: str) -> None:
        """Record something that works but is likely not meant (:attr:`warnings`), once."""
        self._record(self.warnings, key, message)

    def _record(self, found: list[Problem], key: str, message: str) -> None:
        """Append the problem or warning at ``key`` of this scene's file to ``found``, unless it is there."""
        _add_once(found, Problem(self.spec.file, key, message))

    def _check_emitters_run(self) -> None:
        """An emitter with a rate needs a system that releases its particles (the emitter system);
        without one it would silently release nothing."""
        from components.emitter import Emitter

        if any(Emitter in getattr(e.system, "query", ()) for e in self.schedule.entries):
            return
        for entity in self.spec.entities:
            if "emitter" not in entity.tables or entity.name not in self.entities:
                continue
            em = esper.try_component(self.entities[entity.name], Emitter)
            if em is not None and em.pending > 0:
                self.report_problem(
                    f"entities[{entity.index}].emitter.rate",
                    f"releases {em.rate:g} particles per second, but no system of the scene releases them: "
                    "add [systems.emitter]",
                )

    @property
    def gravity(self) -> np.ndarray:
        """The scene's gravitational acceleration, m/s^2 (``[scene] gravity``; a gravity system applies it
        unless it has an ``acceleration`` of its own)."""
        return self._gravity

    @gravity.setter
    def gravity(self, value: Any) -> None:
        """A new gravity while the scene runs is a change of the physics (:meth:`physics_changed`); the
        same values again are not. (Changing the array in place is not seen: assign a new one.)"""
        new = np.array(value, dtype=np.float64)
        if not np.array_equal(new, self._gravity):
            self.physics_changed()
        self._gravity = new

    def physics_changed(self) -> None:
        """Say that what acts on the particles changed while the scene runs (a plugin's force field
        given new values, say): the sleep system wakes every movable sleeper at its next substep, as
        when a physics system is switched. A new value of a declared parameter of a forces, integrate
        or collide system (:meth:`engine.system.System.__setattr__`) and a new :attr:`gravity` call it
        themselves; a changed terrain is seen without it."""
        self.physics_revision += 1

    def report_problem(self, key: str, message: str) -> None:
        """Record a problem found while building (systems call this from ``setup``); the same problem
        reported twice (two systems asking the same question) is recorded once."""
        self._record(self._problems, key, message)

    def _raise_problems(self) -> None:
        if self._problems:
            problems, self._problems = self._problems, []
            self._drop_world()
            raise SceneError(problems)

    def reset(self) -> None:
        """Rebuild the scene from its spec: time 0, initial state; systems keep their on/off switches."""
        switches = {e.name: e.enabled for e in self.schedule.entries}
        sets = dict(self.schedule.set_enabled_flags)
        keep_previous = self.keep_previous
        for entry in self.schedule.entries:
            try:
                entry.system.reset()
            except LawineError:
                raise
            except KeyboardInterrupt:  # (Ctrl-C stays an interrupt)
                raise
            except BaseException as err:  # a plugin's reset (sys.exit too): one error line, not a traceback
                raise SystemFailedError(f"systems.{entry.name}: reset failed: {raised_at(err)}") from err
        self._build()
        self.keep_previous = keep_previous
        for name, on in switches.items():
            self.schedule.by_name[name].enabled = on
        self.schedule.set_enabled_flags.update(sets)

    # -- running ----------------------------------------------------------------------------
    def activate(self) -> None:
        """Make this scene's esper world the current one."""
        if self._closed:
            raise RuntimeError(f"scene {self.name!r} is closed")
        if esper.current_world != self.world:
            esper.switch_world(self.world)

    def remember_positions(self) -> None:
        """Copy every block's positions into ``prev_position``, the state the renderer interpolates from."""
        for block in self.blocks():
            block.prev_position[: block.count] = block.position[: block.count]

    def step(self, n: int = 1) -> None:
        """Advance ``n`` fixed steps of ``dt`` seconds, each running the fixed stages ``substeps`` times."""
        self.activate()
        if (self.dt, self.substeps) != self._timing:  # set while the scene runs: time goes on from here
            self._t0, self._steps0, self._timing = self.time, self.steps, (self.dt, self.substeps)
        h = self.dt / self.substeps
        for _ in range(n):
            if self.keep_previous:
                self.remember_positions()
            self.schedule.begin_step()
            for k in range(1, self.substeps + 1):
                self.schedule.run_fixed(h)
                # t = t0 + (steps since t0 + k/substeps) dt, computed afresh so rounding does not accumulate
                self.time = self._t0 + ((self.steps - self._steps0) + k / self.substeps) * self.dt
            self.steps += 1

    def frame(self, elapsed: float) -> int:
        """One drawn frame: pay out the clock's fixed steps for ``elapsed`` wall seconds, then run frame stages."""
        self.clock.dt = self.dt  # (a dt set while the scene runs: the clock pays out steps of the new one)
        steps = self.clock.advance(elapsed)
        if steps:
            self.step(steps)
        self.render(elapsed)
        return steps

    def render(self, elapsed: float = 0.0) -> None:
        """Run the frame stages (interpolate, shadow, render, overlay, hud) once."""
        self.activate()
        self.schedule.run_frame(elapsed)

    # -- queries ----------------------------------------------------------------------------
    def blocks(self) -> list[ParticleBlock]:
        """Every particle block in the scene, in entity order."""
        self.activate()
        return [block for _, block in esper.get_component(ParticleBlock)]

    def components(self, *types: type) -> list[tuple[int, tuple[Any, ...]]]:
        """esper's ``get_components`` in this scene's world."""
        self.activate()
        return esper.get_components(*types)

    def entity(self, name: str) -> int:
        return self.entities[name]

    def component(self, name: str, component_type: type) -> Any:
        """The component of ``component_type`` on the entity named ``name``."""
        self.activate()
        return esper.component_for_entity(self.entities[name], component_type)

    @property
    def particle_count(self) -> int:
        return sum(b.count for b in self.blocks())

    def _live(self, column: str) -> np.ndarray:
        parts = [b.live(column) for b in self.blocks()]
        if not parts:
            from components.particles import COLUMNS

            col = COLUMNS[column]
            return np.zeros((0, *col.shape), dtype=col.dtype)
        return np.concatenate(parts) if len(parts) > 1 else parts[0].copy()

    def snapshot(self) -> dict[str, np.ndarray]:
        """The state as numpy arrays (copies), concatenated over blocks in entity order.

        Keys: ``position`` (n, 3) m, ``velocity`` (n, 3) m/s, ``radius`` (n,) m,
        ``mass`` (n,) kg, ``id`` (n,), ``asleep`` (n,), ``block`` (n,) block index,
        ``t`` (s) and ``step`` (0-d arrays).
        """
        blocks = self.blocks()
        out = {c: self._live(c) for c in ("position", "velocity", "radius", "mass", "id", "asleep")}
        block_index = [np.full(b.count, i, dtype=np.int32) for i, b in enumerate(blocks)]
        out["block"] = np.concatenate(block_index) if blocks else np.zeros(0, np.int32)
        out["t"] = np.asarray(self.time)
        out["step"] = np.asarray(self.steps)
        return out

    def energy(self) -> tuple[float, float]:
        """(kinetic, potential) energy in J of every particle with finite mass.

        K = sum 1/2 m |v|^2;  U = -sum m (g . x), zero at the origin, with g the acceleration the
        enabled gravity systems apply now (:func:`systems.gravity.acting_gravity`: a gravity system's
        own ``acceleration`` if it has one, else :attr:`gravity`; zero when none runs), the pull the
        particles feel, so K + U is conserved in free flight. (inf, not a warning, past the float
        range.)
        """
        with np.errstate(over="ignore", invalid="ignore"):
            return self._energy()

    def _energy(self) -> tuple[float, float]:
        from systems.gravity import acting_gravity

        g = acting_gravity(self)
        kinetic = potential = 0.0
        for _, (vel, mass) in self.components(Velocity, Mass):
            m = mass.mass
            finite = np.isfinite(m)
            if not finite.all():
                m = np.where(finite, m, 0.0)
            v = vel.linear
            kinetic += 0.5 * float(np.einsum("i,ij,ij->", m, v, v))
            potential -= float(m @ (vel.block.position[: vel.block.count] @ g))
        return kinetic, potential

    def nonfinite_report(self) -> str:
        """"" when every particle's position and velocity are finite, else the error line saying how
        many are not and since when (at the latest): what ``lawine run`` and ``lawine play`` stop with
        when no guard in the scene (``[systems.guard]``) stopped the step it appeared in."""
        bad = total = 0
        for _, (block,) in self.components(ParticleBlock):
            n = block.count
            total += n
            bad += int(n - np.count_nonzero(np.isfinite(block.position[:n]).all(axis=1)
                                            & np.isfinite(block.velocity[:n]).all(axis=1)))
        if not bad:
            return ""
        return (f"non-finite state: {bad} of {total} particles have NaN or inf in position or velocity by step "
                f"{self.steps} (t = {self.time:.6g} s); add [systems.guard] to stop in the step it appears and "
                "name the system that made it")

    def momentum(self) -> np.ndarray:
        """Total linear momentum sum m v, kg m/s (finite masses only; inf past the float range)."""
        total = np.zeros(3)
        with np.errstate(over="ignore", invalid="ignore"):
            for _, (vel, mass) in self.components(Velocity, Mass):
                m = np.where(np.isfinite(mass.mass), mass.mass, 0.0)
                total += m @ vel.linear
        return total

    def state_hash(self) -> str:
        """SHA-256 of the exact bytes of the state (every column of every block, the time and the
        random generator's state): equal hashes mean bit-identical runs."""
        import hashlib

        from components.particles import COLUMNS

        h = hashlib.sha256()
        for block in self.blocks():
            h.update(np.int64(block.count).tobytes())
            for column in COLUMNS:
                h.update(np.ascontiguousarray(block.live(column)).tobytes())
        h.update(np.float64(self.time).tobytes())
        h.update(repr(self.rng.bit_generator.state).encode())
        return h.hexdigest()

    def systems(self) -> Iterator[SystemEntry]:
        return iter(self.schedule.entries)

    # -- teardown ---------------------------------------------------------------------------
    def _drop_world(self) -> None:
        if esper.current_world == self.world:
            esper.switch_world("default")
        if self.world in esper.list_worlds():
            esper.delete_world(self.world)

    def close(self) -> None:
        """Delete the scene's esper world. The scene cannot run afterwards."""
        if not self._closed:
            failure: SystemFailedError | None = None
            for entry in getattr(self, "schedule", Schedule([])).entries:
                close = getattr(entry.system, "close", None)
                if callable(close):
                    try:
                        close()
                    except KeyboardInterrupt:  # (Ctrl-C stays an interrupt)
                        raise
                    except BaseException as err:  # (every system is closed all the same; the first
                        if failure is None:                 # failure is said; a sys.exit is a failure too)
                            failure = SystemFailedError(f"systems.{entry.name}: close failed: {raised_at(err)}")
                            failure.__cause__ = err
            self._closed = True
            self._drop_world()
            if failure is not None:
                raise failure

    def __enter__(self) -> Scene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Scene({self.name!r}, t={self.time:.4g} s, particles={self.particle_count})"


def _fresh(params: Mapping[str, Any]) -> dict[str, Any]:
    """A system's parameters, each value a copy of the parsed one: a system that changes its array or
    table in place changes neither the spec nor what the next build (``reset()``) hands over."""
    out = {}
    for key, value in params.items():
        try:
            out[key] = copy.deepcopy(value)
        except Exception:  # (a value a plugin's own kind made that cannot be copied: handed over as it is)
            out[key] = value
    return out


def _add_once(found: list[Problem], problem: Problem) -> None:
    """Append ``problem`` to ``found`` unless the same one is there (two systems asking one question)."""
    if problem not in found:
        found.append(problem)
