"""``lawine run``: run a scene headless and write the results.

::

    lawine run scenes/freefall.toml --duration 2 --out run.npz

runs the scene's fixed stages (no window, no frame stages) for ``--duration``
seconds of simulated time (default: the scene's ``duration``) or ``--steps``
steps, and writes the final state and time series to ``--out`` (see
:mod:`engine.output` for the keys). Ctrl-C stops cleanly: what was computed is
still written, marked ``interrupted``, and the exit status is 130. So does an
error while stepping (the guard finding NaN, a system that raises): the results
so far are written, marked ``failed`` with the error's line, which is printed,
and the exit status is 2.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from engine.errors import LawineError, Problem, SceneError, SystemFailedError, printable
from engine.scenefile import MAX_STEPS

__all__ = ["RunResult", "configure", "main", "run_scene"]


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", type=Path, help="scene file (TOML)")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--duration", type=float, help="simulated seconds to run (default: the scene's duration)")
    group.add_argument("--steps", type=int, help="fixed steps to run instead of a duration")
    p.add_argument("--out", type=_named("a .npz file name"), help="write final state and time series here (.npz)")
    p.add_argument("--maps", type=_named("a folder name"), metavar="DIR",
                   help="write deposit, peak flow depth, speed and pressure maps (ESRI ASCII) and runout.json "
                        "into DIR; adds the flow_maps system if the scene lacks it (needs a terrain)")
    p.add_argument("--record-every", type=int, default=None, metavar="N",
                   help="record the time series every N >= 1 steps (default: about 1000 samples per run)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary")


def _named(expected: str):
    """An argparse type: a Path, refusing the empty string (which ``Path`` reads as the current folder:
    a script whose ``--maps "$DIR"`` lost its variable would scatter maps wherever it runs)."""

    def path(text: str) -> Path:
        if not text:
            raise argparse.ArgumentTypeError(f"expected {expected}, found an empty string")
        return Path(text)

    return path


class RunResult:
    def __init__(self, scene, recorder, interrupted: bool, wall_s: float, failed: str = "",
                 failed_step: int | None = None) -> None:
        self.scene = scene
        self.recorder = recorder
        self.interrupted = interrupted
        self.wall_s = wall_s
        #: why the run stopped early with an error (the guard's non-finite state, a system that
        #: raised), "" when it did not. The state is then as the failing step left it: the systems of
        #: that step before the failure ran (``failed_step`` is its number, ``t`` the time before it);
        #: or, for a non-finite state found between steps (no guard in the scene), the step after which
        #: it was found (``failed_step``: that step, ``t`` the time after it)
        self.failed = failed
        self.failed_step = (scene.steps + 1 if failed_step is None else failed_step) if failed else 0

    def arrays(self) -> dict[str, np.ndarray]:
        s = self.scene
        out = s.snapshot()
        out.update(self.recorder.arrays())
        out.update(
            scene=np.asarray(s.name), scene_file=np.asarray(str(s.spec.path)), seed=np.asarray(s.seed),
            dt=np.asarray(s.dt), substeps=np.asarray(s.substeps), steps=np.asarray(s.steps),
            interrupted=np.asarray(self.interrupted), failed=np.asarray(self.failed),
            failed_step=np.asarray(self.failed_step),
        )
        killed = self.killed()
        out.update(killed_reasons=np.asarray(list(killed), dtype=str),
                   killed_counts=np.asarray(list(killed.values()), dtype=np.int64))
        return out

    def killed(self) -> dict[str, int]:
        """Particles removed during the run, by reason ("left terrain", "merged", ...), all blocks
        together, in the order the reasons first occur."""
        total: dict[str, int] = {}
        for block in self.scene.blocks():
            for reason, count in block.killed.items():
                total[reason] = total.get(reason, 0) + int(count)
        return total


def _steps_for(scene, duration: float | None, steps: int | None) -> int:
    if steps is not None:
        if steps < 0 or steps > MAX_STEPS:
            raise LawineError(f"--steps: expected 0..{MAX_STEPS}, found {steps}")
        return steps
    d = scene.duration if duration is None else duration
    if not math.isfinite(d) or d < 0:
        raise LawineError(f"--duration: expected a finite number >= 0, found {d}")
    steps_needed = d / scene.dt
    where = "--duration" if duration is not None else f"{scene.spec.file}: scene.duration"
    if steps_needed > MAX_STEPS:  # (the bound the scene warns of: engine.scene)
        raise LawineError(
            f"{where}: {d:g} s at dt = {scene.dt:g} s is {steps_needed:.3g} steps; that is surely a mistake"
        )
    n = round(steps_needed)
    if n == 0 and d > 0:
        raise LawineError(f"{where}: {d:g} s is less than half a step (dt = {scene.dt:g} s): no step would run")
    return n


def run_scene(scene, n_steps: int, *, record_every: int = 0, progress: bool = False) -> RunResult:
    """Step ``scene`` ``n_steps`` times recording the time series; Ctrl-C ends early, keeping what was done,
    and so does an error while stepping (the guard's, a system's: ``RunResult.failed``), the time series
    then ending at the last step recorded before it."""
    from engine.output import Recorder
    from engine.progress import Progress

    every = record_every if record_every > 0 else max(1, n_steps // 1000)
    recorder = Recorder(scene)
    recorder.record()
    bar = Progress(n_steps, printable(scene.name), enabled=None if progress else False)
    t0 = time.perf_counter()
    failed = ""
    failed_step = None
    # Ctrl-C sets a flag that is read between steps, so the state written is never half a step.
    with _InterruptFlag() as stop:
        try:
            for i in range(1, n_steps + 1):
                try:
                    scene.step(1)
                except LawineError as err:  # NonFiniteStateError, SystemFailedError
                    failed = str(err)
                    break
                except KeyboardInterrupt:  # (Ctrl-C only sets the flag here: a system raised this itself)
                    who = scene.schedule.running
                    failed = f"systems.{who}: failed while running: raised KeyboardInterrupt" if who else \
                        "raised KeyboardInterrupt while stepping"
                    break
                if i % every == 0 or i == n_steps:
                    recorder.record()
                    bar.update(i)
                    failed = scene.nonfinite_report()  # (without a guard in the scene, nothing else looks)
                    if failed:
                        failed_step = scene.steps
                        break
                if stop.raised:
                    break
        finally:
            bar.close()
    if stop.raised and not failed and (not recorder.t or recorder.t[-1] != scene.time):
        recorder.record()
    if not failed:  # (the last state, whether or not the last step was a recorded one)
        failed = scene.nonfinite_report()
        failed_step = scene.steps
    return RunResult(scene, recorder, stop.raised, time.perf_counter() - t0, failed, failed_step)


class _InterruptFlag:
    """While active, SIGINT (Ctrl-C) only sets ``raised``; outside the main thread it does nothing."""

    def __init__(self) -> None:
        self.raised = False
        self._previous = None

    def _handle(self, signum, frame) -> None:
        self.raised = True

    def __enter__(self) -> _InterruptFlag:
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        import signal

        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)


def _ensure_flow_maps(spec) -> tuple[type, str | None]:
    """Append the flow_maps system (default parameters) to a scene spec that lacks it, or switch on the
    scene's own if it is off; return its class and the name it was added under (None: the scene's)."""
    from engine.plugins import load_system
    from engine.scenefile import SystemSpec

    cls = load_system("flow_maps")
    own = [s for s in spec.systems if issubclass(s.cls, cls)]
    for system in own:
        if not system.enabled:
            print(f"lawine: note: --maps switches on systems.{system.name} (enabled = false in the scene)",
                  file=sys.stderr)
            system.enabled = True
    if own:
        return cls, None
    taken = {s.name for s in spec.systems}
    name = next(n for n in ("flow_maps", *(f"flow_maps_{k}" for k in range(2, 10_000))) if n not in taken)
    params = {k: f.default for k, f in cls.params.items()}
    spec.systems.append(SystemSpec(name=name, cls=cls, params=params))
    return cls, name


def _scene_inputs(scene) -> dict[str, str]:
    """The files a scene was read from, by real path: the scene file and its terrains' files (a DEM and
    its ``.prj``, an OBJ mesh), each with what it is, for a message."""
    from components.terrain import Terrain

    inputs: dict[str, str] = {}
    named = [(scene.spec.path, "the scene file")]
    for _, (terrain,) in scene.components(Terrain):
        named += [(path, f"an input of terrain {printable(terrain.name)!r}") for path in terrain.inputs]
    for path, what in named:
        # the file read, and the name it was read by (a link there, replaced by a write, is the input gone)
        inputs.setdefault(os.path.realpath(path), what)
        inputs.setdefault(_where_written(path), what)
    return inputs


def _where_written(path: Path) -> str:
    """The file a write to ``path`` replaces: its folder resolved, its own name kept (an atomic write
    renames over a link there; it does not write through it)."""
    path = Path(path)
    return os.path.join(os.path.realpath(path.parent), path.name)


def _check_outputs(scene, args: argparse.Namespace, maps_class: type | None) -> None:
    """Refuse, before the run, outputs that would overwrite the scene's own input files, and map files
    that cannot be written (every file the maps will take, ``.prj`` beside each grid included)."""
    from engine.output import check_writable

    map_files = [] if maps_class is None else [args.maps / name for name in maps_class.file_names()]
    inputs = _scene_inputs(scene)
    for option, path in [*([] if args.out is None else [("--out", args.out)]), *(("--maps", p) for p in map_files)]:
        what = inputs.get(_where_written(path))
        if what is not None:
            raise LawineError(f"{option} {printable(str(path))}: would overwrite {what}: write it elsewhere")
    if map_files and args.maps.is_dir():  # (a folder still to be made holds nothing to clash)
        for path in map_files:
            try:
                check_writable(path)
            except LawineError as err:
                raise LawineError(f"--maps {err}") from None


def main(args: argparse.Namespace) -> int:
    from engine.errors import print_warnings
    from engine.output import check_writable_file, check_writable_folder, write_npz
    from engine.scene import Scene
    from engine.scenefile import read_scene

    if args.out is not None:
        if args.out.suffix.lower() != ".npz":  # (run.NPZ too: numpy reads it the same)
            raise LawineError(f"--out {args.out}: expected a .npz file name")
        try:
            check_writable_file(args.out, "the results")  # (a missing folder is made, as for --maps)
        except LawineError as err:
            raise LawineError(f"--out {err}") from None
    if args.maps is not None:
        try:
            check_writable_folder(args.maps, "maps", () if args.out is None else (args.out,))
        except LawineError as err:
            raise LawineError(f"--maps {err}") from None
    if args.record_every is not None and not 1 <= args.record_every <= MAX_STEPS:
        raise LawineError(f"--record-every: expected a number of steps from 1 to {MAX_STEPS}, "
                          f"found {args.record_every}")
    spec = read_scene(args.scene)
    added: str | None = None
    if args.maps is not None:
        maps_class, added = _ensure_flow_maps(spec)
    try:
        scene = Scene(spec)
    except SceneError as err:
        if added is None:
            raise
        # problems of the flow_maps system --maps added are --maps's, not a key the file has
        mine = f"systems.{added}"
        raise SceneError([Problem(p.file, "--maps", p.message) if p.key == mine or p.key.startswith(mine + ".")
                          else p for p in err.problems]) from None
    try:
        _check_outputs(scene, args, maps_class if args.maps is not None else None)
    except LawineError:
        scene.close()
        raise
    # (a duration too short for a step is this command's error when it runs it, and nothing when given its own)
    print_warnings([w for w in scene.warnings if w.key != "scene.duration"])
    try:
        n = _steps_for(scene, args.duration, args.steps)
        if not args.quiet:
            print(f"{printable(scene.name)}: running {n} steps of {scene.dt:g} s ({scene.particle_count} particles)",
                  file=sys.stderr, flush=True)
        shown = len(scene.warnings)
        result = run_scene(scene, n, record_every=args.record_every or 0, progress=not args.quiet)
        print_warnings(scene.warnings[shown:])  # (any a system reported while the scene ran)
        out_error = maps_error = ""  # (each output is written even when the other cannot be)
        # (a Ctrl-C while the results are written waits for them; a run that had ended stays ended)
        with _InterruptFlag() as late:
            if args.out is not None:
                try:
                    write_npz(args.out, result.arrays(), make_folder=True)
                except LawineError as err:
                    out_error = f"--out {err}"
                except MemoryError:
                    out_error = f"--out {printable(str(args.out))}: not enough memory to write the results"
            if args.maps is not None:
                maps = next(e.system for e in scene.schedule.entries if isinstance(e.system, maps_class))
                try:
                    written = maps.write(args.maps, interrupted=result.interrupted, failed=result.failed)
                except LawineError as err:
                    maps_error = f"--maps {err}"
                else:
                    from systems.flow_maps import picture_problem

                    problem = picture_problem()
                    if not args.quiet:
                        gone = "".join(f"; removed {p} of an earlier run ("
                                       + (f"{problem}: not drawn anew)" if p.suffix == ".png"
                                          else "this terrain has no .prj: no coordinate system)")
                                       for p in maps.removed)
                        print(f"maps: {', '.join(str(p) for p in written)}{gone}")
                    if problem and problem != "no matplotlib":  # (installed, but broken: say so)
                        print(f"lawine: warning: no maps.png: {problem}", file=sys.stderr)
                    summary = maps.runout_written
                    lost = summary.get("left_extent", 0)
                    if lost:
                        print(f"lawine: warning: {lost} particles left the terrain's extent: the flow was cut off "
                              "at its edge, so the runout reaches at least as far as the maps show", file=sys.stderr)
                    off = summary.get("off_map_particles", 0)
                    if off:
                        print(f"lawine: warning: {off} particles ({summary['off_map_volume_m3']:.4g} m3 of deposit) "
                              "ended off the mapped grid or over its NODATA nodes: they are in no map, so the runout "
                              "reaches at least as far, and the deposit holds at least as much, as the maps show",
                              file=sys.stderr)
                    travel, cell = summary.get("sample_travel_m", 0.0), summary.get("cell_m", math.inf)
                    if travel > cell:
                        print(f"lawine: warning: the fastest snow moved up to {travel:.3g} m between two records of "
                              f"the maps (every {maps.every} steps), more than a cell ({cell:g} m): the peak maps "
                              "and the affected area may miss cells on its path; lower [systems.flow_maps] every",
                              file=sys.stderr)
        from systems.terrain import LEFT_TERRAIN

        lost = result.killed().get(LEFT_TERRAIN, 0)
        if lost and args.maps is None:  # (with --maps its summary says so, with what it means for the runout)
            print(f"lawine: warning: {lost} particles left the terrain's extent and were removed "
                  "(the terrain's outside = \"kill\")", file=sys.stderr)
        from systems.narrowphase import Narrowphase

        for entry in scene.schedule.entries:
            contacts = entry.system
            if isinstance(contacts, Narrowphase) and contacts.fast_substeps:
                print(f"lawine: warning: in {contacts.fast_substeps} substeps a particle moved more than its own "
                      f"radius (up to {contacts.most_radii:.3g} radii in one): contacts may have been missed or "
                      "found deep; lower dt or raise substeps", file=sys.stderr)
        if late.raised and not result.interrupted:
            print("lawine: note: Ctrl-C while the results were written: the run had ended; they were written "
                  "in full", file=sys.stderr)
        if (out_error or maps_error) and not result.failed:  # (the run itself ended well: say what was kept)
            kept = [f"{what} were written: {printable(str(p))}" for what, p, bad in (
                ("the results", args.out, out_error), ("the maps", args.maps, maps_error)) if p is not None and not bad]
            raise LawineError("; ".join(e for e in (out_error, maps_error) if e)
                              + "".join(f" ({k})" for k in kept))
        if result.failed:
            kept = [str(p) for p, bad in ((args.out, out_error), (args.maps, maps_error)) if p is not None and not bad]
            # one line: the error, then where it stopped and what was kept
            written = f"; the results so far were written: {printable(', '.join(kept))}, marked failed" if kept else ""
            lost = "".join(f"; {error}" for error in (out_error, maps_error) if error)  # (said in the same line)
            print(f"lawine: error: {printable(str(args.scene))}: {printable(result.failed)} (stopped at t = "
                  f"{scene.time:.4g} s{written}{lost})", file=sys.stderr)
            return 2
        if not args.quiet:
            k, u = scene.energy()
            rate = scene.steps / result.wall_s if result.wall_s > 0 else float("inf")
            print(
                f"{printable(scene.name)}: {scene.steps} steps, t = {scene.time:.4g} s, {scene.particle_count} "
                "particles, "
                f"{result.wall_s:.2f} s wall ({rate:.3g} steps/s), E = {k + u:.6g} J"
                + (f" -> {printable(str(args.out))}" if args.out else ""),
                file=sys.stderr if args.out is None else sys.stdout,
            )
        if result.interrupted:
            print(f"lawine: interrupted at t = {scene.time:.4g} s; results so far were written", file=sys.stderr)
            return 130
        return 0
    finally:
        pending = sys.exc_info()[0]  # an error on its way out (it goes first)
        try:
            scene.close()
        except SystemFailedError as err:  # a system's close: said with the scene
            if pending is None:
                raise LawineError(f"{printable(str(args.scene))}: {err}") from None
