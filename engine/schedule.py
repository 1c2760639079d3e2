"""The schedule: which system runs when, whether it runs, and how long it took.

esper only orders processors by a priority number. lawine's schedule adds what
Bevy and flecs found a game loop needs:

* **Stages** in a fixed order (``engine.system.FIXED_STAGES`` every substep,
  ``FRAME_STAGES`` every drawn frame). Inside a stage, ``before``/``after``
  constraints are sorted with :class:`graphlib.TopologicalSorter`; ties keep the
  order systems were listed in the scene, so the order is deterministic.
  A cycle is an error naming the systems on it; so is a constraint naming a
  system or set the scene does not have (when the scene itself wrote it).
* **Run conditions**: a system runs only if :meth:`System.has_work` says so
  (its component query matches live particles), so a scene pays for nothing it
  does not use.
* **Enabled flags** on systems and on named sets (``debug``), flipped while
  running (a key press in the player) without losing any state.
* **Timing**: milliseconds per system for the last step, summed over its
  substeps, plus running totals for the HUD and the benchmarks.
"""

from __future__ import annotations

import functools
import graphlib
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from engine.errors import LawineError, SystemFailedError
from engine.system import FIXED_STAGES, FRAME_STAGES, STAGES, System

__all__ = ["Schedule", "ScheduleError", "SystemEntry"]


class ScheduleError(LawineError):
    """Ordering constraints that cannot be satisfied (a cycle, an unknown name)."""


def _stage_allows(relation: str, other_index: int, stage_index: int) -> bool:
    """Whether running ``relation`` ("after"/"before") a system of stage ``other_index`` agrees with
    the stage order (a different stage, by index in STAGES)."""
    return other_index < stage_index if relation == "after" else other_index > stage_index


@functools.cache
def player_frame_names() -> dict[str, frozenset[str]]:
    """The frame systems ``lawine play`` adds to a scene that does not list them, and their sets
    (``debug``), each with the stages its systems run in: a scene may order its own frame systems
    against them, and validating or running it headless, where they are absent, is no error as long
    as the order would hold where they run (the stage order checked as if they were there)."""
    from engine.player import FRAME_SYSTEMS
    from engine.plugins import PluginError, load_system

    stages: dict[str, set[str]] = {}
    for name, _ in FRAME_SYSTEMS:
        try:
            cls = load_system(name)
        except PluginError:  # (a frame system that cannot load: the player says so when it starts)
            continue
        for key in (name, *cls.sets):
            stages.setdefault(key, set()).add(cls.stage)
    return {key: frozenset(found) for key, found in stages.items()}


@dataclass
class SystemEntry:
    """A system in the schedule with its switches and timings."""

    system: System
    name: str
    stage: str
    sets: tuple[str, ...]
    enabled: bool = True
    #: ms spent in the last fixed step (all substeps) or the last frame
    last_ms: float = 0.0
    #: ms spent in total, and how many times it ran / was skipped for lack of work
    total_ms: float = 0.0
    runs: int = 0
    skipped: int = 0
    ran_last: bool = False
    after: tuple[str, ...] = ()
    before: tuple[str, ...] = ()
    strict: set[str] = field(default_factory=set)


class Schedule:
    """Ordered systems split into stages, with run conditions, switches and timing."""

    def __init__(self, entries: Iterable[SystemEntry]) -> None:
        self.entries: list[SystemEntry] = list(entries)
        self.by_name: dict[str, SystemEntry] = {}
        for e in self.entries:
            if e.name in self.by_name:
                raise ScheduleError(f"two systems are named {e.name!r}")
            if e.stage not in STAGES:
                raise ScheduleError(f"system {e.name!r} has unknown stage {e.stage!r} (stages: {', '.join(STAGES)})")
            self.by_name[e.name] = e
        self.set_enabled_flags: dict[str, bool] = {s: True for e in self.entries for s in e.sets}
        self.order: dict[str, list[SystemEntry]] = {stage: self._sort_stage(stage) for stage in STAGES}
        self.fixed: list[SystemEntry] = [e for stage in FIXED_STAGES for e in self.order[stage]]
        self.frame: list[SystemEntry] = [e for stage in FRAME_STAGES for e in self.order[stage]]
        #: callbacks run after every system that ran, with its entry (the guard's per-system check)
        self.after_system: list[Callable[[SystemEntry], None]] = []
        #: callbacks run when a switch turns fixed-stage systems on or off, with those entries (the sleep
        #: system wakes its sleepers: their rest was judged under the physics before the switch)
        self.on_switch: list[Callable[[list[SystemEntry]], None]] = []

    # -- ordering ---------------------------------------------------------------------------
    def _members(self, name: str) -> list[SystemEntry]:
        """The systems a constraint name stands for: the system of that name and every system of that
        class name (``[systems.g] system = "gravity"`` is a gravity), or else every member of a set."""
        found = [e for e in self.entries if e.name == name or type(e.system).name == name]
        if found:
            return found
        return [e for e in self.entries if name in e.sets]

    def _sort_stage(self, stage: str) -> list[SystemEntry]:
        listed = [e for e in self.entries if e.stage == stage]
        position = {e.name: i for i, e in enumerate(listed)}
        graph: dict[str, set[str]] = {e.name: set() for e in listed}
        stage_index = STAGES.index(stage)
        for e in listed:
            for relation, names in (("after", e.after), ("before", e.before)):
                for other in names:
                    members = self._members(other)
                    if not members:
                        frame_stages = player_frame_names().get(other)
                        if frame_stages is None:
                            if other in e.strict:
                                raise ScheduleError(
                                    f"system {e.name!r} wants to run {relation} {other!r}, "
                                    f"but the scene has no system or set of that name"
                                )
                            continue  # (a class's constraint on a system the scene does not run)
                        for other_stage in sorted(frame_stages, key=STAGES.index):  # (as play would add it)
                            if other_stage != stage and not _stage_allows(relation, STAGES.index(other_stage),
                                                                          stage_index):
                                who = ("" if other in e.strict else
                                       f": its class {type(e.system).__name__} asks to")
                                raise ScheduleError(f"system {e.name!r} (stage {stage}){who} "
                                                    f"{'cannot ' if not who else ''}run {relation} {other!r} "
                                                    f"(stage {other_stage}, added by lawine play)")
                        continue
                    if members == [e]:  # (a kind or set with other members orders e against those)
                        if other in e.strict and other in (e.name, type(e.system).name):
                            raise ScheduleError(f"system {e.name!r} cannot run {relation} itself")
                        continue
                    for m in members:
                        if m is e:
                            continue
                        if m.stage != stage:
                            # Across stages the stage order decides; contradicting it is an error, in
                            # the scene's constraints and in the class's own alike
                            if not _stage_allows(relation, STAGES.index(m.stage), stage_index):
                                if other not in e.strict:
                                    raise ScheduleError(
                                        f"system {e.name!r} (stage {stage}): its class {type(e.system).__name__} "
                                        f"asks to run {relation} {m.name!r} (stage {m.stage}), against the stage "
                                        "order")
                                raise ScheduleError(
                                    f"system {e.name!r} (stage {stage}) cannot run {relation} "
                                    f"{m.name!r} (stage {m.stage})"
                                )
                            continue
                        if relation == "after":
                            graph[e.name].add(m.name)
                        else:
                            graph[m.name].add(e.name)
        sorter = graphlib.TopologicalSorter(graph)
        try:
            sorter.prepare()
        except graphlib.CycleError as err:
            cycle = err.args[1]
            raise ScheduleError(f"ordering cycle in stage {stage!r}: {' -> '.join(cycle)}") from None
        # graphlib found no cycle; order depth first, staying close to the listing order.
        return [self.by_name[n] for n in _stable_topological(list(graph), graph, position)]

    # -- switching --------------------------------------------------------------------------
    def is_enabled(self, entry: SystemEntry) -> bool:
        return entry.enabled and all(self.set_enabled_flags.get(s, True) for s in entry.sets)

    def set_enabled(self, name: str, enabled: bool) -> None:
        """Switch a system or a whole set on or off (then tell :attr:`on_switch` of the fixed-stage
        systems that went on or off)."""
        before = [self.is_enabled(e) for e in self.fixed]
        if name in self.by_name:
            self.by_name[name].enabled = enabled
        elif name in self.set_enabled_flags:
            self.set_enabled_flags[name] = enabled
        else:
            raise KeyError(f"no system or set named {name!r}")
        changed = [e for e, was in zip(self.fixed, before, strict=True) if self.is_enabled(e) != was]
        if changed:
            for callback in list(self.on_switch):
                callback(changed)

    def toggle(self, name: str) -> bool:
        """Flip a system or set; return its new state."""
        if name in self.by_name:
            new = not self.by_name[name].enabled
        elif name in self.set_enabled_flags:
            new = not self.set_enabled_flags[name]
        else:
            raise KeyError(f"no system or set named {name!r}")
        self.set_enabled(name, new)
        return new

    def enabled_names(self) -> list[str]:
        return [e.name for e in self.entries if self.is_enabled(e)]

    # -- running ----------------------------------------------------------------------------
    def begin_step(self) -> None:
        for e in self.fixed:
            e.last_ms = 0.0
            e.ran_last = False

    def run_fixed(self, dt: float) -> None:
        """Run one substep of every fixed stage."""
        self._run(self.fixed, dt)

    def run_frame(self, dt: float) -> None:
        """Run the frame stages once (interpolation, rendering, overlays, HUD)."""
        for e in self.frame:
            e.last_ms = 0.0
            e.ran_last = False
        self._run(self.frame, dt)

    def _run(self, entries: list[SystemEntry], dt: float) -> None:
        clock = time.perf_counter_ns
        for e in entries:
            if not self.is_enabled(e):
                continue
            system = e.system
            t0 = clock()
            try:
                if not system.has_work():
                    e.skipped += 1
                    continue
                t0 = clock()
                system.process(dt)
            except LawineError as err:
                if type(err) is not LawineError or "systems." in str(err):
                    raise  # (lawine's own errors say where they come from)
                raise SystemFailedError(f"systems.{e.name}: {err}") from err  # (a plugin raising the base class)
            except (Exception, SystemExit) as err:  # a system's bug (a plugin's, say): one line naming it
                raise SystemFailedError(f"systems.{e.name}: failed while running: {_where(err)}") from err
            ms = (clock() - t0) * 1e-6
            e.last_ms += ms
            e.total_ms += ms
            e.runs += 1
            e.ran_last = True
            for hook in self.after_system:
                try:
                    hook(e)
                except LawineError:
                    raise
                except Exception as err:
                    raise SystemFailedError(f"a hook after systems.{e.name} failed: {_where(err)}") from err

    def step_ms(self) -> dict[str, float]:
        """ms per fixed system in the last step."""
        return {e.name: e.last_ms for e in self.fixed}

    def names(self, stages: Iterable[str] = STAGES) -> list[str]:
        wanted = set(stages)
        return [e.name for stage in STAGES if stage in wanted for e in self.order[stage]]


def _stable_topological(names: list[str], graph: dict[str, set[str]], position: dict[str, int]) -> list[str]:
    """Topological order of ``graph`` (node -> predecessors) that stays closest to the listing order.

    Depth first in listing order: before a system, place the predecessors it still lacks
    (themselves in listing order). ``c before a`` in the listing ``a, b, c`` gives ``c, a, b``.
    The graph is known to be acyclic (graphlib checked).
    """
    out: list[str] = []
    placed: set[str] = set()

    def place(n: str) -> None:
        if n in placed:
            return
        placed.add(n)
        for p in sorted(graph[n], key=position.__getitem__):
            place(p)
        out.append(n)

    for n in sorted(names, key=position.__getitem__):
        place(n)
    return out


def _where(err: BaseException) -> str:
    """``Type: message (file:line)``, the line being the innermost frame the error came from."""
    import traceback

    frames = traceback.extract_tb(err.__traceback__)
    at = f" ({frames[-1].filename}:{frames[-1].lineno})" if frames else ""
    return f"{type(err).__name__}: {err}{at}"
