"""The schedule: which system runs when, whether it runs, and how long it took.

esper only orders processors by a priority number. lawine's schedule adds what
Bevy and flecs found a game loop needs:

* **Stages** in a fixed order (``engine.system.FIXED_STAGES`` every substep,
  ``FRAME_STAGES`` every drawn frame). Inside a stage, ``before``/``after``
  constraints are sorted with :class:`graphlib.TopologicalSorter`; ties keep the
  order systems were listed in the scene, so the order is deterministic.
  A cycle is an error naming the systems on it (and, for each of its orders,
  whether the scene or a class asked for it); so is a constraint naming a
  system or set the scene does not have (when the scene itself wrote it).
  Every such problem is collected, each with the key a scene file would say it
  at (``systems.gravity.after``), and raised together as one :class:`ScheduleError`.
* **Run conditions**: a system runs only if :meth:`System.has_work` says so
  (its component query matches live particles), so a scene pays for nothing it
  does not use.
* **Enabled flags** on systems and on named sets (``debug``), flipped while
  running (a key press in the player) without losing any state. A system may
  not be named like a set, or switching the set would switch it instead.
* **Timing**: milliseconds per system for the last step, summed over its
  substeps, plus running totals for the HUD and the benchmarks.
"""

from __future__ import annotations

import difflib
import functools
import graphlib
import itertools
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from engine.errors import LawineError, SystemFailedError, raised_at
from engine.system import FIXED_STAGES, FRAME_STAGES, STAGES, System

__all__ = ["Schedule", "ScheduleError", "SystemEntry"]


class ScheduleError(LawineError):
    """Ordering constraints that cannot be satisfied (a cycle, an unknown name), and names that clash.

    ``problems``: every one found, each as ``(key, message)``, the key being where a scene file says
    it (``systems.gravity.after`` for a name the scene wrote, ``systems.gravity`` for its class's own
    constraint or its name, ``systems`` for a cycle); ``str()`` is one line per problem."""

    def __init__(self, problems: list[tuple[str, str]] | str) -> None:
        self.problems: list[tuple[str, str]] = [("systems", problems)] if isinstance(problems, str) else list(problems)
        super().__init__("\n".join(f"{key}: {message}" for key, message in self.problems))


def _stage_allows(relation: str, other_index: int, stage_index: int) -> bool:
    """Whether running ``relation`` ("after"/"before") a system of stage ``other_index`` agrees with
    the stage order (a different stage, by index in STAGES)."""
    return other_index < stage_index if relation == "after" else other_index > stage_index


@functools.cache
def _player_frame_classes() -> tuple[tuple[str, type[System]], ...]:
    """The frame systems ``lawine play`` adds to a scene that does not list them, loaded: (name, class)."""
    from engine.player import FRAME_SYSTEMS
    from engine.plugins import PluginError, load_system

    found = []
    for name, _ in FRAME_SYSTEMS:
        try:
            found.append((name, load_system(name)))
        except PluginError:  # (a frame system that cannot load: the player says so when it starts)
            continue
    return tuple(found)


@functools.cache
def player_frame_names() -> dict[str, frozenset[str]]:
    """The frame systems ``lawine play`` adds to a scene that does not list them, and their sets
    (``debug``), each with the stages its systems run in: a scene may order its own frame systems
    against them, and validating or running it headless, where they are absent, is no error as long
    as the order would hold where they run (the stage order checked as if they were there)."""
    stages: dict[str, set[str]] = {}
    for name, cls in _player_frame_classes():
        for key in (name, *cls.sets):
            stages.setdefault(key, set()).add(cls.stage)
    return {key: frozenset(found) for key, found in stages.items()}


@functools.cache
def player_frame_sets() -> dict[str, tuple[str, ...]]:
    """The sets of the frame systems ``lawine play`` adds (``debug``: the debug overlays, which Tab
    switches), each with those of its systems: no system of a scene may take one of these names."""
    sets: dict[str, list[str]] = {}
    for name, cls in _player_frame_classes():
        for s in cls.sets:
            sets.setdefault(s, []).append(name)
    return {s: tuple(names) for s, names in sets.items()}


@dataclass
class SystemEntry:
    """A system in the schedule with its switches and timings.

    ``after``/``before`` are all its ordering constraints, its class's and the scene's;
    ``scene_after``/``scene_before`` those of them the scene file wrote (a name there that the scene
    lacks is an error at ``systems.<name>.after``; a class's own naming an absent system is ignored)."""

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
    scene_after: tuple[str, ...] = ()
    scene_before: tuple[str, ...] = ()
    #: who added it when the scene file does not list it ("lawine play"), for messages
    added_by: str = ""

    @property
    def strict(self) -> set[str]:
        """The names the scene's own ``after``/``before`` gave (either relation)."""
        return set(self.scene_after) | set(self.scene_before)

    def written(self, relation: str, name: str) -> bool:
        """Whether the scene file wrote ``name`` in this system's ``relation`` ("after"/"before")."""
        return name in (self.scene_after if relation == "after" else self.scene_before)


class Schedule:
    """Ordered systems split into stages, with run conditions, switches and timing.

    Raises :class:`ScheduleError` with every problem found: each constraint that names nothing or
    goes against the stage order, a cycle in each stage, a system named like a set."""

    def __init__(self, entries: Iterable[SystemEntry]) -> None:
        self.entries: list[SystemEntry] = list(entries)
        self.by_name: dict[str, SystemEntry] = {}
        problems: list[tuple[str, str]] = []
        for e in self.entries:
            if e.name in self.by_name:
                problems.append((f"systems.{e.name}", f"two systems are named {e.name!r}"))
            elif e.stage not in STAGES:
                problems.append((f"systems.{e.name}",
                                 f"system {e.name!r} has unknown stage {e.stage!r} (stages: {', '.join(STAGES)})"))
            self.by_name.setdefault(e.name, e)
        if problems:  # (with two of a name, or a stage unknown, there is nothing to order by)
            raise ScheduleError(problems)
        self.set_enabled_flags: dict[str, bool] = {s: True for e in self.entries for s in e.sets}
        problems += self._set_names()
        problems += self._frame_names()
        self.order: dict[str, list[SystemEntry]] = {stage: self._sort_stage(stage, problems) for stage in STAGES}
        if problems:
            raise ScheduleError(list(dict.fromkeys(problems)))  # (each once, in the order found)
        self.fixed: list[SystemEntry] = [e for stage in FIXED_STAGES for e in self.order[stage]]
        self.frame: list[SystemEntry] = [e for stage in FRAME_STAGES for e in self.order[stage]]
        #: callbacks run after every system that ran, with its entry (the guard's per-system check)
        self.after_system: list[Callable[[SystemEntry], None]] = []
        #: the scene name of the system running now (left at the one that raised, when one did)
        self.running: str | None = None
        #: callbacks run when a switch turns fixed-stage systems on or off, with those entries (the sleep
        #: system wakes its sleepers: their rest was judged under the physics before the switch)
        self.on_switch: list[Callable[[list[SystemEntry]], None]] = []

    def _set_names(self) -> list[tuple[str, str]]:
        """A system named like a set (its own, another's, or the ``debug`` set of the overlays ``lawine
        play`` adds): switching that name (Tab, :meth:`set_enabled`) would find the system, not the set."""
        members: dict[str, list[str]] = {}
        for e in self.entries:
            for s in e.sets:
                members.setdefault(s, []).append(e.name)
        problems = []
        for e in self.entries:
            if e.name in members:
                whose = ", ".join(members[e.name])
            elif e.name in player_frame_sets():
                whose = "the overlays lawine play adds: " + ", ".join(player_frame_sets()[e.name])
            else:
                continue
            problems.append((f"systems.{e.name}",
                             f"{e.name!r} is the name of a set ({whose}): switching it (Tab in lawine play, "
                             f"Schedule.set_enabled) would switch this system instead of the set; give "
                             f"[systems.{e.name}] another name"))
        return problems

    def _runs_kind(self, cls: type[System]) -> bool:
        """Whether the scene runs a system of this class (or a subclass), under any name: then lawine
        play adds none of it."""
        return any(isinstance(e.system, cls) for e in self.entries)

    def _frame_names(self) -> list[tuple[str, str]]:
        """A system named like a frame system ``lawine play`` adds (``render``, ``debug_bounds``, ...) that
        runs in another stage: play adds none under a name the scene has taken, so the scene would be
        played without it (a gravity named ``render``: nothing drawn) or its key would switch this one.
        (A system of that name in that stage stands in for it: a renderer of one's own.)"""
        problems = []
        for name, cls in _player_frame_classes():
            e = self.by_name.get(name)
            if e is None or e.stage == cls.stage or self._runs_kind(cls):
                continue  # (one of that class under another name: play adds none, and nothing is lost)
            problems.append((f"systems.{name}",
                             f"{name!r} is the name of the {cls.stage}-stage system lawine play adds "
                             f"({cls.__name__}); this one runs in stage {e.stage}, so play would leave "
                             f"{name} out: give [systems.{name}] another name"))
        return problems

    # -- ordering ---------------------------------------------------------------------------
    def _members(self, name: str) -> list[SystemEntry]:
        """The systems a constraint name stands for: the system of that name and every system of that
        class name (``[systems.g] system = "gravity"`` is a gravity), or else every member of a set."""
        found = [e for e in self.entries if e.name == name or type(e.system).name == name]
        if found:
            return found
        return [e for e in self.entries if name in e.sets]

    def _unknown(self, name: str) -> str:
        """"; did you mean ...?" for a constraint name close to one the scene has, else ""."""
        known = {e.name for e in self.entries} | {type(e.system).name for e in self.entries}
        known |= set(self.set_enabled_flags) | set(player_frame_names())
        close = difflib.get_close_matches(name, sorted(known), n=1)
        return f"; did you mean {close[0]!r}?" if close else ""

    def _sort_stage(self, stage: str, problems: list[tuple[str, str]]) -> list[SystemEntry]:
        """The systems of ``stage`` in run order; what is wrong is added to ``problems`` (key, message)."""
        listed = [e for e in self.entries if e.stage == stage]
        position = {e.name: i for i, e in enumerate(listed)}
        graph: dict[str, set[str]] = {e.name: set() for e in listed}
        #: (earlier, later) -> who asked for that order, for the message about a cycle
        asked: dict[tuple[str, str], list[str]] = {}
        stage_index = STAGES.index(stage)
        # the frame systems lawine play would add to this stage (the scene runs none of their kind),
        # by each name a constraint may give them (theirs, their sets'), and the orders among them
        absent, played = self._played(stage, asked)
        for e in listed:
            cls_name = type(e.system).__name__
            for relation, names in (("after", e.after), ("before", e.before)):
                for other in dict.fromkeys(names):  # (a name the class and the scene both give: once)
                    by_scene = e.written(relation, other)
                    # a constraint the scene wrote is reported at that key; a class's own at its system
                    key = f"systems.{e.name}.{relation}" if by_scene else f"systems.{e.name}"
                    members = self._members(other)
                    # in its own stage, the order is kept against the systems play adds (a cycle through
                    # them is refused here too, not only when the scene is played)
                    for added in absent.get(other, ()):
                        earlier, later = (added, e.name) if relation == "after" else (e.name, added)
                        played.setdefault(later, set()).add(earlier)
                        asked.setdefault((earlier, later), []).append(
                            (f"systems.{e.name}.{relation}" if by_scene
                             else f"class {cls_name}'s own {relation} (systems.{e.name})") + f" (play adds {added})")
                    if not members:
                        frame_stages = player_frame_names().get(other)
                        if frame_stages is None:
                            if by_scene:
                                problems.append((key, f"system {e.name!r} wants to run {relation} {other!r}, "
                                                      "but the scene has no system or set of that name"
                                                      + self._unknown(other)))
                            continue  # (a class's constraint on a system the scene does not run)
                        for other_stage in sorted(frame_stages, key=STAGES.index):  # (as play would add it)
                            if other_stage != stage and not _stage_allows(relation, STAGES.index(other_stage),
                                                                          stage_index):
                                who = "" if by_scene else f": its class {cls_name} asks to"
                                problems.append((key, f"system {e.name!r} (stage {stage}){who} "
                                                      f"{'cannot ' if not who else ''}run {relation} {other!r} "
                                                      f"(stage {other_stage}, added by lawine play)"
                                                      + (", against the stage order" if who else "")))
                        continue
                    if members == [e]:  # (a kind or set with other members orders e against those)
                        if by_scene and other in (e.name, type(e.system).name):
                            problems.append((key, f"system {e.name!r} cannot run {relation} itself"))
                        continue
                    # members in other stages: the stage order decides; contradicting it is an error, in
                    # the scene's constraints and in the class's own alike, said once for the name given
                    # (a set or a kind with members in one stage: one line, as validate says it)
                    against = [m for m in members if m is not e and m.stage != stage
                               and not _stage_allows(relation, STAGES.index(m.stage), stage_index)]
                    if against:
                        group = [m for m in against if m.name == other] or against  # (the system, or the set)
                        stages = ", ".join(sorted({m.stage for m in group}, key=STAGES.index))
                        added = ", added by lawine play" if all(m.added_by for m in group) else ""
                        if by_scene:
                            problems.append((key, f"system {e.name!r} (stage {stage}) cannot run {relation} "
                                                  f"{other!r} (stage {stages}{added})"))
                        else:
                            problems.append((key, f"system {e.name!r} (stage {stage}): its class {cls_name} "
                                                  f"asks to run {relation} {other!r} (stage {stages}{added}), "
                                                  "against the stage order"))
                    for m in members:
                        if m is e or m.stage != stage:
                            continue
                        earlier, later = (m.name, e.name) if relation == "after" else (e.name, m.name)
                        graph[later].add(earlier)
                        source = (f"systems.{e.name}.{relation}" if by_scene
                                  else f"class {cls_name}'s own {relation} (systems.{e.name})")
                        asked.setdefault((earlier, later), []).append(source)
        # (nodes in listing order, then those play adds: the cycle reported is the same every time)
        with_played = {n: graph[n] | played.get(n, set()) for n in graph}
        with_played.update({n: set(p) for n, p in played.items() if n not in graph})
        try:
            graphlib.TopologicalSorter(with_played).prepare()
        except graphlib.CycleError as err:
            cycle = err.args[1]  # (each before the next, the first again at the end)
            steps = [f"{a} before {b}: {', '.join(dict.fromkeys(asked[a, b]))}" for a, b in itertools.pairwise(cycle)]
            problems.append(("systems", f"ordering cycle in stage {stage!r}: {' -> '.join(cycle)} "
                                        f"({'; '.join(steps)})"))
            return listed
        # graphlib found no cycle; order depth first, staying close to the listing order.
        return [self.by_name[n] for n in _stable_topological(list(graph), graph, position)]

    def _played(self, stage: str, asked: dict[tuple[str, str], list[str]]
                ) -> tuple[dict[str, list[str]], dict[str, set[str]]]:
        """The frame systems of ``stage`` that ``lawine play`` adds to this scene (it runs no system of
        their class): ``{name a constraint may give: [the added systems it stands for]}`` (a system's
        own name, and its sets', ``debug``), and the orders their classes ask among them and against
        the scene's systems (``{later: {earlier}}``, the sources added to ``asked``). With these in the
        graph a cycle through a system play adds is found by validate and run as well."""
        classes = [(name, cls) for name, cls in _player_frame_classes() if cls.stage == stage
                   and name not in self.by_name and not self._runs_kind(cls)]
        absent: dict[str, list[str]] = {}
        for name, cls in classes:
            for key in (name, *cls.sets):
                absent.setdefault(key, []).append(name)
        played: dict[str, set[str]] = {}
        here = {e.name for e in self.entries if e.stage == stage}
        for name, cls in classes:
            for relation, names in (("after", cls.after), ("before", cls.before)):
                for other in names:
                    targets = absent.get(other, []) + [m.name for m in self._members(other) if m.name in here]
                    for t in targets:
                        if t == name:
                            continue
                        earlier, later = (t, name) if relation == "after" else (name, t)
                        played.setdefault(later, set()).add(earlier)
                        asked.setdefault((earlier, later), []).append(f"class {cls.__name__}'s own {relation} "
                                                                      f"({name}, added by lawine play)")
        return absent, played

    # -- switching --------------------------------------------------------------------------
    def is_enabled(self, entry: SystemEntry | str) -> bool:
        """Whether a system runs (its entry, or its scene name): switched on, and every set it belongs
        to on. A set's name: whether the set is switched on. An unknown name is a KeyError, as for
        :meth:`set_enabled`."""
        if isinstance(entry, str):
            if entry in self.by_name:
                entry = self.by_name[entry]
            elif entry in self.set_enabled_flags:
                return self.set_enabled_flags[entry]
            else:
                raise KeyError(f"no system or set named {entry!r}")
        return entry.enabled and all(self.set_enabled_flags.get(s, True) for s in entry.sets)

    def set_enabled(self, name: str, enabled: bool) -> None:
        """Switch a system or a whole set on or off (then tell :attr:`on_switch` of the fixed-stage
        systems that went on or off). ``enabled`` must be a bool (a string such as ``"no"`` would read
        as on): anything else is a TypeError."""
        if not isinstance(enabled, (bool, np.bool_)):
            raise TypeError(f"set_enabled({name!r}, ...): expected True or False, found {enabled!r}")
        enabled = bool(enabled)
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
                self.running = e.name
                system.process(dt)
                self.running = None
            except LawineError as err:
                if type(err) is not LawineError or "systems." in str(err):
                    raise  # (lawine's own errors say where they come from)
                raise SystemFailedError(f"systems.{e.name}: {err}") from err  # (a plugin raising the base class)
            except KeyboardInterrupt:  # (Ctrl-C stays an interrupt)
                raise
            except BaseException as err:  # a system's bug (a plugin's, say): one line naming it
                raise SystemFailedError(f"systems.{e.name}: failed while running: {raised_at(err)}") from err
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
                    raise SystemFailedError(f"a hook after systems.{e.name} failed: {raised_at(err)}") from err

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


#: (the name this module gave it first; :func:`engine.errors.raised_at` is the one to use)
_where = raised_at
