"""HUD: frame rate, simulated time and slowdown, particle counts, step timings, energy, overlays.

Drawn last, in screen space, with pyglet text over a translucent panel. The
text is rebuilt four times a second of frame time (laying out text costs far
more than drawing it), and on demand (``rc.force_hud``, set for screenshots).

What it shows:

* fps (smoothed) and the simulated time; the *slowdown* is ``clock.slowdown``,
  simulated seconds per wall second over the last few seconds (1.00 = real time;
  lower when the simulation cannot keep up and the clock drops steps rather than
  freeze the window);
* particles: active and sleeping, and how many render-only followers are drawn;
* the last step's ms and the three systems that took longest
  (``scene.schedule`` entries' ``last_ms``);
* kinetic and potential energy (``scene.energy()``), J;
* frame passes' ms and which debug overlays are on.

``H`` adds the controls (the player's one key table) in a second panel.
"""

from __future__ import annotations

import math
from typing import Any

from engine.system import System

__all__ = ["Hud", "help_top", "hud_lines"]


#: SI prefixes the HUD writes numbers with, largest first (u for micro: plain ASCII)
_PREFIXES = ((1e18, "E"), (1e15, "P"), (1e12, "T"), (1e9, "G"), (1e6, "M"), (1e3, "k"), (1.0, ""), (1e-3, "m"),
             (1e-6, "u"), (1e-9, "n"))


def _si(x: float, unit: str) -> str:
    """``x`` with an SI prefix and three significant digits (1.05 PJ, 12.3 J, 4.56 mJ); 0 as 0, never
    -0.0 (a grain's energy in J rounds so), and what is past the prefixes in powers of ten."""
    if not math.isfinite(x):
        return f"{x} {unit}"
    size = abs(x)
    if size < 1e-12:
        return f"0 {unit}"
    for factor, prefix in _PREFIXES:
        if size >= factor * 0.9995:  # (999.96 is written 1.00 k, not 1000 or 1e+03)
            value = x / factor
            if abs(value) >= 999.5:  # (past the largest prefix)
                return f"{x:.2e} {unit}"
            decimals = 0 if abs(value) >= 99.95 else (1 if abs(value) >= 9.995 else 2)
            return f"{value:.{decimals}f} {prefix}{unit}"
    return f"{x:.2e} {unit}"


def hud_lines(scene: Any, rc: Any) -> list[str]:
    """The HUD's text, one string per line (also handy in tests and logs)."""
    clock = scene.clock
    blocks = scene.blocks()
    total = sum(b.count for b in blocks)
    asleep = sum(int(b.asleep[: b.count].sum()) for b in blocks)
    followers = max(rc.instance_count - rc.particle_count, 0)
    fixed = scene.schedule.fixed
    step_ms = sum(e.last_ms for e in fixed)
    top = sorted((e for e in fixed if e.last_ms > 0), key=lambda e: -e.last_ms)[:3]
    k, u = scene.energy()
    status = "PAUSED" if clock.paused else f"slowdown x{clock.slowdown:.2f}"
    lines = [
        f"{scene.name}   {rc.fps:5.1f} fps",
        f"t = {scene.time:7.2f} s   {status}",
        f"particles {total - asleep:,} active / {asleep:,} asleep" + (f"  (+{followers:,} drawn)" if followers else ""),
        f"step {step_ms:.2f} ms" + (": " + ", ".join(f"{e.name} {e.last_ms:.2f}" for e in top) if top else ""),
        f"energy K {_si(k, 'J')}   U {_si(u, 'J')}",
    ]
    passes = ", ".join(f"{n} {ms:.1f}" for n, ms in rc.pass_ms.items() if n != "hud")
    if passes:
        lines.append(f"frame ms: {passes}")
    sched = scene.schedule
    debug_on = sched.set_enabled_flags.get("debug", True)
    overlays = [e.name.removeprefix("debug_") for e in sched.entries if "debug" in e.sets and e.enabled]
    if overlays:
        lines.append("overlays: " + ", ".join(overlays) + ("" if debug_on else "  (hidden: Tab)"))
    lines.append("H: help")
    return lines


def help_lines(scene: Any) -> list[str]:
    from engine.player import BINDINGS, MOUSE, key_label

    keys = [(b.label, b.help) for b in BINDINGS]
    keys += [(key_label(k), f"toggle {name}") for k, name in scene.key_bindings.items()
             if k not in {b.key for b in BINDINGS}]
    width = max(len(k) for k, _ in keys)
    lines = ["keys"] + [f"  {k.ljust(width)}  {h}" for k, h in keys] + ["mouse"]
    # the input first, as in the key rows (a row per input: "right drag, shift + left drag" is two)
    mouse = [(m.strip(), action) for inputs, action in MOUSE for m in inputs.split(",")]
    width = max(len(m) for m, _ in mouse)
    return lines + [f"  {m.ljust(width)}  {action}" for m, action in mouse]



def _side_by_side(width: int, hud_w: float, help_w: float) -> bool:
    """Whether the window is wide enough for the HUD's panel (x 4 .. hud_w + 22) and the help's (from
    width - help_w - 30) side by side, 8 px apart at least."""
    return width - help_w - 30 > 4 + hud_w + 18 + 8


def help_top(width: int, height: int, hud_w: float, hud_h: float, help_w: float, help_h: float = 0.0) -> float:
    """Top (px from the bottom) of the help text: at the top right, or below the HUD's panel when the
    window is too narrow for the two panels side by side (:func:`_side_by_side`); when the help
    (``help_h`` px high) does not fit below the HUD either, at the top, in the HUD's place
    (:func:`help_covers_hud`)."""
    if _side_by_side(width, hud_w, help_w):
        return height - 10
    below = height - hud_h - 18 - 18
    return below if below - help_h - 8 >= 0 else height - 10


def help_covers_hud(width: int, height: int, hud_w: float, hud_h: float, help_w: float, help_h: float) -> bool:
    """Whether the help, placed by :func:`help_top`, takes the HUD's place (a small window: the HUD
    hides while the help shows, instead of the help running off the bottom)."""
    return not _side_by_side(width, hud_w, help_w) and height - hud_h - 36 - help_h - 8 < 0


def _fit(label: Any, size: int, width: float, height: float) -> tuple[float, float]:
    """Set a text label to ``size`` pt, or smaller (down to 4 pt) where its text is wider than ``width``
    or taller than ``height`` px (a small window); returns its content (width, height), px."""
    if label.font_size != size:
        label.font_size = size
    w, h = label.content_width, label.content_height
    if (w > width or h > height) and w > 0 and h > 0:
        label.font_size = max(4, int(size * min(width / w, height / h)))
        w, h = label.content_width, label.content_height
    return w, h


class Hud(System):
    """On-screen statistics: fps, time and slowdown, counts, timings, energy, overlays; help on H."""

    name = "hud"
    stage = "hud"
    unique = True
    params = {}

    def has_work(self) -> bool:
        return "render" in self.scene.resources

    def setup(self) -> None:
        self._since = 1e9  # frame seconds since the text was rebuilt
        self._ui: Any = None

    def _build_ui(self, rc: Any) -> Any:
        import pyglet

        batch = pyglet.graphics.Batch()
        # About 45 text lines fit the window height at any resolution (7 pt at 360 px, 11 pt at 720 px).
        size = max(7, min(12, rc.size[1] // 64))
        back = pyglet.graphics.Group(order=0)
        front = pyglet.graphics.Group(order=1)
        ui = type("HudUi", (), {})()
        ui.size = size
        ui.batch = batch
        ui.panel = pyglet.shapes.Rectangle(0, 0, 10, 10, color=(12, 18, 30, 150), batch=batch, group=back)
        ui.label = pyglet.text.Label(
            "", font_name=("DejaVu Sans Mono", "Monospace"), font_size=size, color=(235, 240, 250, 255),
            x=12, y=0, anchor_y="top", multiline=True, width=900, batch=batch, group=front,
        )
        ui.help_panel = pyglet.shapes.Rectangle(0, 0, 10, 10, color=(12, 18, 30, 190), batch=batch, group=back)
        ui.help = pyglet.text.Label(
            "", font_name=("DejaVu Sans Mono", "Monospace"), font_size=size, color=(235, 240, 250, 255),
            x=0, y=0, anchor_y="top", multiline=True, width=520, batch=batch, group=front,
        )
        ui.delete = lambda: None
        return ui

    def process(self, dt: float) -> None:
        from pyglet import gl
        from pyglet.math import Mat4

        rc = self.scene.resources["render"]
        with rc.timer("hud"):
            ui = rc.resource("hud-ui", lambda: self._build_ui(rc))
            w, h = rc.size
            self._since += max(dt, 0.0)
            if self._since >= 0.25 or rc.force_hud:
                self._since = 0.0
                rc.force_hud = False
                ui.label.text = "\n".join(hud_lines(self.scene, rc))
                ui.label.y = h - 10
                lw, lh = _fit(ui.label, ui.size, w - 30, math.inf)
                ui.panel.x, ui.panel.y = 4, h - lh - 18
                ui.panel.width, ui.panel.height = lw + 18, lh + 14
                covered = False
                if rc.show_help:
                    ui.help.text = "\n".join(help_lines(self.scene))
                    hw, hh = _fit(ui.help, ui.size, w - 30, h - 18)
                    top = help_top(w, h, lw, lh, hw, hh)
                    covered = help_covers_hud(w, h, lw, lh, hw, hh)
                    ui.help.x, ui.help.y = (12, top) if covered else (max(12, w - hw - 20), top)
                    ui.help_panel.x, ui.help_panel.y = ui.help.x - 10, top - hh - 8
                    ui.help_panel.width, ui.help_panel.height = hw + 24, hh + 14
                ui.help.visible = ui.help_panel.visible = rc.show_help
                ui.label.visible = ui.panel.visible = not covered
            gl.glBindFramebuffer(gl.GL_FRAMEBUFFER, 0)
            gl.glViewport(0, 0, w, h)
            gl.glDisable(gl.GL_DEPTH_TEST)
            gl.glEnable(gl.GL_BLEND)
            gl.glBlendFunc(gl.GL_SRC_ALPHA, gl.GL_ONE_MINUS_SRC_ALPHA)
            win = rc.window
            win.projection = Mat4.orthogonal_projection(0, w, 0, h, -255, 255)
            win.view = Mat4()
            ui.batch.draw()
            gl.glEnable(gl.GL_DEPTH_TEST)
