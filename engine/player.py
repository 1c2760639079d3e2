"""``lawine play``: open a scene in a window, or render it headless to a PNG.

::

    lawine play                                   # the default scene (scenes/avalanche.toml)
    lawine play scenes/freefall.toml              # any scene
    lawine play --headless --frames 120 --screenshot out.png --keys "F1@10,Tab@20,drag:80:0@30"

The simulation advances at its fixed ``dt`` through the scene's
:class:`~engine.clock.FixedClock` (accumulator, clamp, step cap); every frame
draws the flakes interpolated between the last two physics states. When the
simulation cannot keep up, the clock drops the debt instead of freezing the
window, and the HUD shows the slowdown (simulated seconds per wall second).

Headless mode (``--headless``, or no display at all) runs the *same* frame
code offscreen through pyglet's EGL backend, with a fixed 1/60 s per frame so
the result does not depend on the machine's speed, and writes the last frame to
``--screenshot`` (default ``lawine-<scene>.png`` in the current folder), printing its path. ``--keys`` dispatches input
events at given frames: ``KEY@FRAME`` (pyglet key names: ``F1``, ``Tab``,
``Space``, ``.``, ``R``, ``H``), ``drag:DX:DY@FRAME`` (left-button drag: orbit),
``rdrag:DX:DY@FRAME`` (right-button drag: pan) and ``scroll:CLICKS@FRAME``.

The frame systems (interpolate, shadow, render, the eight debug overlays in
the ``debug`` set, hud) are added to every scene that does not list them
itself; a scene may configure one (``[systems.render] radius_scale = 2``),
switch it off (``enabled = false``) or replace it with a plugin under the same
name (``system = "mypkg:MyRender"``). Every system can be switched at run time
(``scene.schedule.toggle``), without a restart and without losing state.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from engine.errors import LawineError, NonFiniteStateError, SystemFailedError, print_warnings
from engine.keys import key_name, unknown_key

__all__ = ["BINDINGS", "FRAME_SYSTEMS", "Binding", "Player", "configure", "key_name", "main", "parse_events"]


@dataclass(frozen=True)
class Binding:
    """One key of the player: pyglet key name, action, what it does."""

    key: str
    action: str
    help: str

    @property
    def label(self) -> str:
        """The key as the README and the help write it (``Space``, ``.``, ``Tab``, ``Esc``; pyglet's names
        are SPACE, PERIOD, TAB, ESCAPE, which ``--keys`` takes too)."""
        return key_label(self.key)


def key_label(key: str) -> str:
    """A key as people write it: pyglet's SPACE, PERIOD, TAB, ESCAPE as ``Space``, ``.``, ``Tab``,
    ``Esc``, and its digits ``_1`` as ``1``."""
    if len(key) == 2 and key[0] == "_" and key[1].isdigit():
        return key[1]
    return _LABELS.get(key, key)


_LABELS = {"SPACE": "Space", "PERIOD": ".", "TAB": "Tab", "ESCAPE": "Esc"}


#: THE key table: the help overlay, ``lawine play --help`` and the event handler all read it.
BINDINGS: tuple[Binding, ...] = (
    Binding("H", "help", "show / hide this help"),
    Binding("SPACE", "pause", "pause / resume the simulation"),
    Binding("PERIOD", "step", "advance one step (pauses)"),
    Binding("R", "reset", "reset the scene to its start"),
    Binding("F1", "toggle debug_bounds", "particle bounding boxes"),
    Binding("F2", "toggle debug_cells", "occupied broadphase cells"),
    Binding("F3", "toggle debug_grid", "world grid"),
    Binding("F4", "toggle debug_heightmap", "terrain heightmap points"),
    Binding("F5", "toggle debug_contacts", "terrain contact points and normals"),
    Binding("F6", "toggle debug_velocity", "velocity vectors"),
    Binding("F7", "toggle debug_sleep", "sleeping particles tinted"),
    Binding("F8", "toggle debug_emitters", "emitter regions"),
    Binding("TAB", "toggle debug", "hide / show the debug overlays switched on"),
    Binding("ESCAPE", "quit", "quit"),
)

#: Mouse controls (shown in the help overlay and --help).
MOUSE: tuple[tuple[str, str], ...] = (
    ("left drag", "orbit"),
    ("right drag, shift + left drag", "pan"),
    ("wheel", "zoom"),
)

#: Frame systems the player adds to a scene that does not list them: (name, enabled at start).
FRAME_SYSTEMS: tuple[tuple[str, bool], ...] = (
    ("interpolate", True),
    ("shadow", True),
    ("render", True),
    ("debug_bounds", False),
    ("debug_cells", False),
    ("debug_grid", False),
    ("debug_heightmap", False),
    ("debug_contacts", False),
    ("debug_velocity", False),
    ("debug_sleep", False),
    ("debug_emitters", False),
    ("hud", True),
)


#: Seconds of wall time one headless frame stands for.
HEADLESS_FRAME = 1.0 / 60.0


def bindings_help() -> str:
    """The controls as a text table (for ``--help`` and the help overlay)."""
    rows = [(b.label, b.help) for b in BINDINGS] + [(m, a) for m, a in MOUSE]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k.ljust(width)}  {h}" for k, h in rows)


# -- command line ------------------------------------------------------------------------------------
def configure(parser: argparse.ArgumentParser) -> None:
    parser.epilog = "controls:\n" + bindings_help() + "\n\nscenes may bind more keys: key = \"W\" in [systems.<name>]"
    parser.add_argument("scene", nargs="?", default=None, help="scene file (default: the avalanche scene)")
    parser.add_argument("--headless", action="store_true", help="render offscreen (EGL) instead of opening a window")
    parser.add_argument(
        "--frames", type=int, default=None, help="headless: frames to render (default: [view] frames, 120)"
    )
    parser.add_argument("--screenshot", type=Path, default=None, help="headless: write the last frame to this PNG "
                        "(default: lawine-<scene>.png in the current folder)")
    parser.add_argument(
        "--keys", default="", help='headless: input events, e.g. "F1@10,Tab@20,drag:80:0@30,scroll:2@40"'
    )
    parser.add_argument("--size", default=None, help="window size WIDTHxHEIGHT (default: [view] width x height)")
    parser.add_argument(
        "--samples", type=int, default=None, choices=range(17), metavar="N",
        help="multisample anti-aliasing, 0 to 16 (default: [view] samples; 4 in a window, 0 headless)",
    )


def main(args: argparse.Namespace) -> int:
    from engine.data import default_scene
    from engine.gl.context import display_status, has_display

    path = Path(args.scene) if args.scene else default_scene()
    size = _parse_size(args.size) if args.size else None
    events = parse_events(args.keys)
    from engine.view_section import VIEW_SCHEMA

    top = VIEW_SCHEMA["frames"].kind.le  # (the bound of a scene's [view] frames)
    if args.frames is not None and not 1 <= args.frames <= top:
        raise LawineError(f"--frames must be >= 1 and <= {top}, got {args.frames}")
    headless = args.headless
    screenshot = args.screenshot
    no_display = not headless and not has_display()
    if no_display:
        headless = True
    if headless and screenshot is None:  # a headless run always leaves its last frame: lawine-<scene>.png here
        screenshot = Path.cwd() / f"lawine-{path.stem}.png"
    if not headless:  # (a window is played by hand, until Esc: frames, events and a last frame are headless's)
        given = [flag for flag, value in (("--frames", args.frames), ("--screenshot", args.screenshot),
                                          ("--keys", args.keys)) if value]
        if given:
            raise LawineError(f"{', '.join(given)}: for headless runs (add --headless); a window is played by hand")
    if args.screenshot is not None:  # refused before any frame is drawn, as --out is by lawine run
        _check_screenshot(screenshot, "--screenshot")
    player = Player(path, size=size, headless=headless, samples=args.samples)
    print_warnings(player.scene.warnings)
    played = False
    try:
        if screenshot is not None and args.screenshot is None:  # (the default one: after the scene's own errors)
            _check_screenshot(screenshot, "the screenshot")
        if headless:
            _check_events(player, args, events)
        if no_display:  # (said once the scene, the flags and the screenshot's path are known to be good)
            print(f"lawine: no display found ({display_status()}); rendering {path.name} headless to {screenshot}")
        shown = len(player.scene.warnings)
        _play(player, args, headless, events, screenshot)
        print_warnings(player.scene.warnings[shown:])  # (any a system reported while the scene played)
        played = True
    except (NonFiniteStateError, SystemFailedError) as err:  # while playing: say which scene, as lawine run does
        raise LawineError(f"{path}: {err}") from None
    finally:
        try:
            player.close()
        except SystemFailedError as err:  # (a system's close; an error already on its way goes first)
            if played:
                raise LawineError(f"{path}: {err}") from None
    return 0


def _play(player: Player, args: argparse.Namespace, headless: bool, events: list[Event],
          screenshot: Path | None) -> None:
    """Run the player: headless for its frames (with the events and the screenshot), or in its window."""
    if not headless:
        player.run_window()
        return
    player.run_headless(args.frames or player.view["frames"], events, screenshot)
    if screenshot is not None:
        print(screenshot)


def _check_events(player: Player, args: argparse.Namespace, events: list[Event]) -> None:
    """Refuse ``--keys`` events that come after the last headless frame."""
    frames = args.frames or player.view["frames"]
    late = [e for e in events if e.frame >= frames]
    if late:  # (frames count from 0: event N acts before frame N is drawn)
        raise LawineError(f"--keys: an event at frame {late[0].frame} comes after the last frame "
                          f"({frames - 1}): raise --frames or move the event")


def _check_screenshot(screenshot: Path, label: str) -> None:
    """Refuse a screenshot path that cannot be written (the folder is made if missing); the error
    starts with ``label`` (the flag that gave the path, or what it is)."""
    from engine.output import check_writable, check_writable_folder

    try:
        if screenshot.is_dir():
            raise LawineError(f"{screenshot}: cannot write the screenshot: is a folder")
        if screenshot.suffix.lower() != ".png":  # (before its folder is made)
            raise LawineError(f"{screenshot}: the screenshot is a PNG image: name it .png")
        check_writable_folder(screenshot.parent, "the screenshot")
        if screenshot.parent.is_dir():
            check_writable(screenshot)  # (a file made and dropped there: os.access alone trusts root)
    except OSError as err:
        raise LawineError(f"{label} {screenshot}: cannot write: {err.strerror or err}") from None
    except LawineError as err:
        raise LawineError(f"{label} {err}") from None


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise LawineError(f"--size: expected WIDTHxHEIGHT such as 1280x720, found {text!r}") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise LawineError(f"--size: each side must be 16 to 8192 pixels, found {text!r}")
    return w, h


@dataclass(frozen=True)
class Event:
    """An input event a headless run dispatches before drawing frame ``frame``."""

    frame: int
    kind: str          # "key", "drag", "rdrag", "scroll"
    key: str = ""
    dx: float = 0.0
    dy: float = 0.0


#: the largest drag (pixels) or scroll (clicks) a ``--keys`` event may give
MAX_EVENT_VALUE = 1e6


class _OutOfRange(Exception):
    """An event's number that is not finite or beyond :data:`MAX_EVENT_VALUE`."""


def _event_value(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and abs(value) <= MAX_EVENT_VALUE):
        raise _OutOfRange
    return value


def parse_events(text: str) -> list[Event]:
    """Parse ``--keys``: comma-separated ``KEY@N``, ``drag:DX:DY@N``, ``rdrag:DX:DY@N``, ``scroll:C@N``."""
    events = []
    for raw in (t.strip() for t in text.split(",")):
        if not raw:
            continue
        what, at, frame = raw.rpartition("@")
        if not at or not what or not (frame.strip().isascii() and frame.strip().isdigit()):
            raise LawineError(f"--keys: {raw!r} is not EVENT@FRAME (e.g. F1@10, drag:50:0@20)")
        n = int(frame)
        parts = what.split(":")
        kind = parts[0].lower()
        try:
            if kind in ("drag", "rdrag") and len(parts) == 3:
                events.append(Event(n, kind, dx=_event_value(parts[1]), dy=_event_value(parts[2])))
                continue
            if kind == "scroll" and len(parts) == 2:
                events.append(Event(n, "scroll", dy=_event_value(parts[1])))
                continue
        except ValueError:
            raise LawineError(f"--keys: {raw!r} has a number that is not a number") from None
        except _OutOfRange:
            raise LawineError(f"--keys: {raw!r}: each number must be finite and at most {MAX_EVENT_VALUE:g} "
                              "(pixels, or scroll clicks)") from None
        if len(parts) != 1:
            raise LawineError(f"--keys: {raw!r}: use KEY@N, drag:DX:DY@N, rdrag:DX:DY@N or scroll:CLICKS@N")
        why = unknown_key(what)
        if why is not None:
            raise LawineError(f"--keys: {why}")
        events.append(Event(n, "key", key=key_name(what)))
    return sorted(events, key=lambda e: e.frame)


# -- the player ---------------------------------------------------------------------------------------
class Player:
    """A scene, its window (or offscreen context) and the input handling; one frame at a time."""

    def __init__(
        self, path: str | Path, *, size: tuple[int, int] | None = None, headless: bool = False,
        samples: int | None = None,
    ) -> None:
        from engine.gl.context import RenderContext, open_window

        self.path = Path(path)
        self.headless = headless
        self.spec = load_spec(self.path)
        self.view = dict(self.spec.sections.get("view") or _view_defaults())
        width, height = size or (self.view["width"], self.view["height"])
        if samples is None:
            samples = self.view["samples"]
        if samples is None:  # multisampling costs about twice the main pass on CPU rendering (headless here)
            samples = 0 if headless else 4
        self.window = open_window(
            width, height, headless=headless, title=f"lawine: {self.spec.settings['name']}", samples=samples
        )
        from engine.scene import Scene

        self.scene = Scene(self.spec)
        self.rc = RenderContext(self.window)
        self._configure_view()
        self.scene.keep_previous = True
        self.scene.resources["render"] = self.rc
        self.bindings = {b.key: b.action for b in BINDINGS}
        self.running = True
        self.steps_last = 0
        self._last = time.perf_counter()
        self._install_handlers()
        self.scene.clock.start()
        #: wall-time budget for the simulation in one frame, s: past it the clock pays fewer steps per frame
        self.sim_budget = 0.040

    # -- setup -----------------------------------------------------------------------------------------
    def _configure_view(self) -> None:
        from components.camera import Camera
        from components.light import DirectionalLight

        v = self.view
        cam = Camera(fov=v["fov"], yaw=math.radians(v["yaw"]), pitch=math.radians(v["pitch"]))
        lo, hi = scene_bounds(self.scene)
        cam.fit(lo, hi, self.rc.aspect)
        if v["target"] is not None:
            cam.goal.target = np.asarray(v["target"], dtype=np.float64)
        if v["distance"] is not None:
            cam.goal.distance = float(v["distance"])
        cam.snap()
        self.rc.camera = cam
        self.rc.origin = render_origin(self.scene)
        if v["sun"] is not None:  # (a direction: the [view] table checked it)
            self.rc.light = DirectionalLight(direction=v["sun"])

    def _install_handlers(self) -> None:
        win = self.window
        player = self

        class Handlers:
            def on_key_press(self, symbol: int, modifiers: int) -> bool:
                from pyglet.window import key

                player.press(key.symbol_string(symbol), modifiers)
                return True  # handled: keeps pyglet's default Esc-closes-window out of the way

            def on_mouse_drag(self, x: int, y: int, dx: int, dy: int, buttons: int, modifiers: int) -> bool:
                from pyglet.window import key, mouse

                if buttons & mouse.RIGHT or (buttons & mouse.LEFT and modifiers & key.MOD_SHIFT):
                    player.rc.camera.pan(dx, dy, player.rc.size[1])
                elif buttons & mouse.LEFT:
                    player.rc.camera.orbit(dx, dy)
                return True

            def on_mouse_scroll(self, x: int, y: int, scroll_x: float, scroll_y: float) -> bool:
                player.rc.camera.zoom(scroll_y)
                return True

            def on_close(self) -> bool:
                player.running = False
                return False

        self._handlers = Handlers()  # kept alive: pyglet holds handlers weakly in places
        win.push_handlers(self._handlers)

    # -- input -----------------------------------------------------------------------------------------
    def press(self, name: str, modifiers: int = 0) -> str | None:
        """Act on a key by name (pyglet's spelling); returns the action taken, if any."""
        name = key_name(name)
        action = self.bindings.get(name)
        if action is None:
            target = self.scene.key_bindings.get(name)
            if target is None:
                return None
            action = f"toggle {target}"
        self.do(action)
        return action

    def do(self, action: str) -> None:
        scene, clock = self.scene, self.scene.clock
        if action == "help":
            self.rc.show_help = not self.rc.show_help
            self.rc.force_hud = True
            if self.rc.show_help:  # the HUD draws the help: one switched off is switched on to show it
                from systems.hud import Hud

                for entry in scene.schedule.entries:
                    if isinstance(entry.system, Hud) and not scene.schedule.is_enabled(entry):
                        scene.schedule.set_enabled(entry.name, True)
        elif action == "pause":
            if clock.paused:
                # drawing goes on from the state shown while paused, not a step before it: that state
                # becomes the one the renderer interpolates from (the clock owes no step on resume)
                scene.remember_positions()
                clock.resume()
            else:
                clock.paused = True
        elif action == "step":
            clock.paused = True
            scene.step(1)
        elif action == "reset":
            self.reset()
        elif action == "quit":
            self.running = False
            if not self.headless:
                self.rc.close()  # GL objects go while their context still exists
                self.window.close()
        elif action.startswith("toggle "):
            name = action.split(" ", 1)[1]
            sched = scene.schedule
            if name not in sched.by_name:  # the scene runs that kind under a name of its own
                name = next((e.name for e in sched.entries if type(e.system).name == name), name)
            if name in sched.by_name or name in sched.set_enabled_flags:
                entry = sched.by_name.get(name)
                hidden = [] if entry is None else [s for s in entry.sets if not sched.set_enabled_flags.get(s, True)]
                if hidden:
                    # the whole debug set is hidden (Tab): the key shows the set again with this overlay on,
                    # instead of switching off an overlay the user cannot see
                    sched.set_enabled(name, True)
                    for s in hidden:
                        sched.set_enabled(s, True)
                else:
                    sched.toggle(name)
        self.rc.paused = clock.paused

    def reset(self) -> None:
        """Rebuild the scene (time 0); switches, camera, paused state and GL objects are kept."""
        paused = self.scene.clock.paused
        self.scene.reset()
        self.scene.keep_previous = True
        self.scene.resources["render"] = self.rc
        self.scene.clock.paused = paused
        self.scene.clock.start()

    def dispatch(self, event: Event) -> None:
        """Send an input event through the window's event queue, as a real key press or drag would."""
        from pyglet.window import key, mouse

        w = self.window
        if event.kind == "key":
            symbol = getattr(key, event.key, None)
            if symbol is None:
                raise LawineError(f"--keys: unknown key {event.key!r} (pyglet key names: F1, TAB, SPACE, PERIOD, R)")
            w.dispatch_event("on_key_press", symbol, 0)
        elif event.kind in ("drag", "rdrag"):
            button = mouse.LEFT if event.kind == "drag" else mouse.RIGHT
            x, y = self.rc.size[0] // 2, self.rc.size[1] // 2
            w.dispatch_event("on_mouse_drag", x, y, int(event.dx), int(event.dy), button, 0)
        elif event.kind == "scroll":
            w.dispatch_event("on_mouse_scroll", 0, 0, 0.0, event.dy)
        w.dispatch_events()

    # -- frames ----------------------------------------------------------------------------------------
    def frame(self, elapsed: float | None = None) -> int:
        """One frame: pay the clock's steps (``elapsed`` wall seconds, or measured), then draw. Returns steps run."""
        scene, rc = self.scene, self.rc
        now = time.perf_counter()
        wall = now - self._last
        self._last = now
        scene.clock.dt = scene.dt  # (a dt set while the scene runs: the clock pays out steps of the new one)
        steps = scene.clock.tick() if elapsed is None else scene.clock.advance(elapsed)
        t0 = time.perf_counter()
        if steps:
            scene.step(steps)
            # (without a guard nothing else looks: NaN would play on as "nan J" in the HUD; lawine run
            # stops there too)
            broken = scene.nonfinite_report()
            if broken:
                raise NonFiniteStateError(broken)
        sim_ms = (time.perf_counter() - t0) * 1e3
        if steps and elapsed is None:
            # Keep the window responsive: pay at most as many steps per frame as fit the budget
            # (the clock drops the rest of the debt, and the HUD shows the slowdown).
            per_step = sim_ms / 1e3 / steps
            scene.clock.max_steps = max(1, min(5, int(self.sim_budget / max(per_step, 1e-6))))
        self.steps_last = steps
        # (its own GL context current: another player in this process, opened or closed since, may
        # have left its own or none)
        self.window.switch_to()
        rc.paused = scene.clock.paused
        # Paused, the latest state is shown as it is; running, one step behind, interpolated.
        rc.alpha = 1.0 if scene.clock.paused else scene.clock.alpha
        # (the fps counts whole frames: before the first there is none, only the set-up since the player began)
        rc.begin_frame(elapsed if elapsed is not None else wall, wall if rc.frames else 0.0)
        rc.pass_ms["simulation"] = sim_ms
        rc.sim_steps = steps
        scene.render(elapsed if elapsed is not None else wall)
        return steps

    def screenshot(self, path: str | Path) -> Path:
        """Write the current frame as a PNG (atomically: temp file + os.replace)."""
        from engine.gl.png import write_png

        self.window.switch_to()  # (its own frame, whichever player drew last)
        return write_png(path, self.rc.read_pixels())

    def run_headless(self, frames: int, events: list[Event] = (), screenshot: str | Path | None = None) -> None:
        """Render ``frames`` frames of 1/60 s offscreen, dispatching ``events``; optionally save the last.
        Nothing waits on a headless frame, so each pays all the steps its 1/60 s is due (the window's cap
        of a few steps per frame would slow a scene of dt < 1/300 s: 600 frames are 10 s of any scene)."""
        pending = list(events)
        self.scene.clock.start()
        for i in range(frames):
            self.scene.clock.max_steps = max(5, math.ceil(HEADLESS_FRAME / self.scene.dt) + 1)  # (dt may change)
            while pending and pending[0].frame <= i:
                self.dispatch(pending.pop(0))
            if not self.running:
                # Esc ended the run before this frame: the screenshot shows the state it ended in (drawn
                # without a step)
                if screenshot is not None:
                    self.rc.force_hud = True
                    self.frame(0.0)
                    self.screenshot(screenshot)
                break
            last = i == frames - 1
            self.rc.force_hud = self.rc.force_hud or last  # the screenshot shows the HUD up to date
            self.frame(HEADLESS_FRAME)
            if last and screenshot is not None:
                self.screenshot(screenshot)
            self.window.flip()

    def run_window(self) -> None:
        import pyglet

        self.scene.clock.start()
        self._last = time.perf_counter()
        @self.window.event
        def on_draw() -> None:
            self.frame()

        self._on_draw = on_draw
        pyglet.app.run(1 / 120)

    def close(self) -> None:
        try:
            self.scene.close()
        finally:
            try:
                if getattr(self.window, "context", None) is not None:
                    self.window.switch_to()
                    self.rc.close()
            finally:
                self.window.close()


# -- scene preparation ---------------------------------------------------------------------------------
def load_spec(path: Path) -> Any:
    """Read a scene and add the frame systems it does not list (see the module docstring)."""
    from engine.plugins import load_system
    from engine.scenefile import SystemSpec, read_scene
    from engine.schema import Context, parse_table

    spec = read_scene(path)
    listed = {s.name for s in spec.systems}
    keys = {b.action.split(" ", 1)[1]: b.key for b in BINDINGS if b.action.startswith("toggle ")}
    ctx = Context(spec.file)
    for name, enabled in FRAME_SYSTEMS:
        if name in listed:
            continue
        cls = load_system(name)
        if any(issubclass(s.cls, cls) for s in spec.systems):
            continue  # (the scene runs one under a name of its own)
        params = parse_table({}, cls.params, ctx, f"systems.{name}", convert_defaults=True)
        spec.systems.append(SystemSpec(name=name, cls=cls, params=params, enabled=enabled, key=keys.get(name),
                                       added_by="lawine play"))
    ctx.raise_if_any()
    return spec


def _view_defaults() -> dict[str, Any]:
    from engine.schema import Context, parse_table
    from engine.view_section import VIEW_SCHEMA

    return parse_table({}, VIEW_SCHEMA, Context("<defaults>"), "view")


def terrain_box(scene: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """World box (m) of the scene's terrains, from their extents and heights (no vertex arrays: a big
    DEM's nodes are never built for it); None without a terrain."""
    try:
        from systems.render_terrain import terrain_components
    except ImportError:  # pragma: no cover
        return None
    los, his = [], []
    for t in terrain_components(scene):
        xmin, xmax, zmin, zmax = t.extent
        los.append((xmin, float(t.heights.min()), zmin))
        his.append((xmax, float(t.heights.max()), zmax))
    if not los:
        return None
    return np.min(los, axis=0), np.max(his, axis=0)


def scene_bounds(scene: Any) -> tuple[np.ndarray, np.ndarray]:
    """World box (m) of the terrain, the particles and what emitters will still release, without OpenGL
    (for the camera's first framing)."""
    los, his = [], []
    terrains = terrain_box(scene)
    if terrains is not None:
        los.append(terrains[0])
        his.append(terrains[1])
    for b in scene.blocks():
        if b.count:
            p, r = b.live("position"), b.live("radius")
            los.append((p - r[:, None]).min(axis=0))
            his.append((p + r[:, None]).max(axis=0))
    from components.emitter import Emitter

    for _, (em,) in scene.components(Emitter):  # where particles are still to come
        if em.pending:
            lo, hi = em.box()
            los.append(lo)
            his.append(hi)
    if not los:
        return np.full(3, -5.0), np.full(3, 5.0)
    return np.min(los, axis=0), np.max(his, axis=0)


def render_origin(scene: Any) -> np.ndarray:
    """The render origin (m, float64; see :class:`engine.gl.context.RenderContext`): the centre of the
    terrains' box (of the scene's box without a terrain), in whole metres. What is drawn lies around
    it, so float32 vertices relative to it keep millimetres however far from the world's origin a
    georeferenced DEM (or a scene's offset, up or sideways) puts it."""
    from components.camera import FIT_LIMIT

    box = terrain_box(scene)
    lo, hi = box if box is not None else scene_bounds(scene)
    return np.clip(np.round((np.asarray(lo, np.float64) + hi) / 2.0), -FIT_LIMIT, FIT_LIMIT)


if __name__ == "__main__":  # pragma: no cover
    from engine.cli import main as cli_main

    sys.exit(cli_main(["play", *sys.argv[1:]]))
