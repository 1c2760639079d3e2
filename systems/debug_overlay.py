"""The base of the debug overlays: a frame-stage system in the ``debug`` set.

Every overlay is its own system (so each can be switched alone, F1..F8, or all
together with the ``debug`` set, Tab) and draws with one instanced call, so
turning one on costs about as much as drawing the flakes once more:

* wire boxes (:class:`engine.gl.draw.WireBoxes`) for bounds, cells, emitters;
* segments and points (:class:`engine.gl.draw.Segments`) for the grid,
  heightmap, contacts and velocities;
* tinted impostors for sleeping flakes.

An overlay whose data is absent (no terrain, no broadphase, nothing asleep)
reports no work and is skipped by the schedule; nothing is drawn and nothing
fails.

Overlays draw over the scene with depth testing but without depth writes,
blended, after the main pass and before the HUD.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from engine.system import System

__all__ = ["DebugOverlay", "box_program", "segment_program"]


def box_program(rc: Any) -> Any:
    from engine.gl.shader import Program

    return rc.resource("prog-box", lambda: Program("box", "color"))


def segment_program(rc: Any) -> Any:
    from engine.gl.shader import Program

    return rc.resource("prog-segment", lambda: Program("segment", "color"))


class DebugOverlay(System):
    """A debug overlay; subclasses implement :meth:`available` and :meth:`draw`."""

    stage = "overlay"
    sets = ("debug",)
    #: linear RGBA the overlay draws in
    color: ClassVar[tuple[float, float, float, float]] = (1.0, 1.0, 0.0, 0.8)
    #: hidden behind what is nearer (the depth test); False: drawn over everything (what lies inside
    #: or under the spheres, such as contact points)
    depth_test: ClassVar[bool] = True

    def has_work(self) -> bool:
        rc = self.scene.resources.get("render")
        return rc is not None and self.available(rc)

    def available(self, rc: Any) -> bool:
        """True when there is something to draw."""
        return True

    def process(self, dt: float) -> None:
        from pyglet import gl

        rc = self.scene.resources["render"]
        with rc.timer("overlays"):
            gl.glBindFramebuffer(gl.GL_FRAMEBUFFER, 0)
            w, h = rc.size
            gl.glViewport(0, 0, w, h)
            if self.depth_test:
                gl.glEnable(gl.GL_DEPTH_TEST)
            else:
                gl.glDisable(gl.GL_DEPTH_TEST)
            gl.glDepthFunc(gl.GL_LEQUAL)
            gl.glDepthMask(gl.GL_FALSE)
            gl.glEnable(gl.GL_BLEND)
            gl.glBlendFunc(gl.GL_SRC_ALPHA, gl.GL_ONE_MINUS_SRC_ALPHA)
            # (float32 vertex data: a particle beyond its range, 1e300 m away, is drawn nowhere, not warned about)
            with np.errstate(over="ignore", invalid="ignore"):
                self.draw(rc, rc.projection() @ rc.view())
            gl.glDepthMask(gl.GL_TRUE)
            gl.glEnable(gl.GL_DEPTH_TEST)
            gl.glDepthFunc(gl.GL_LESS)
            gl.glDisable(gl.GL_BLEND)

    def draw(self, rc: Any, view_proj: np.ndarray) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    # helpers
    def draw_segments(self, rc: Any, key: str, rows: np.ndarray | None, view_proj: np.ndarray,
                      color: tuple[float, ...] | None = None, points: float = 0.0, local: bool = False) -> None:
        """Draw (n, 6) rows (from, to) of world points (m, float64) as lines, or as points of ``points``
        px when > 0; they are uploaded relative to the render origin.

        ``rows`` None reuses what was uploaded last under ``key`` (static data); ``local``: the rows are
        float32 relative to the render origin already (``rc.to_gpu``), uploaded as they are.
        """
        from pyglet import gl

        from engine.gl.draw import Segments

        seg = rc.resource(key, Segments)
        if rows is not None:
            seg.upload(np.ascontiguousarray(rows if local else rc.to_gpu(rows), dtype=np.float32))
        prog = segment_program(rc).use()
        prog.mat4("u_view_proj", view_proj)
        prog.vec4("u_color", color or self.color)
        prog.float("u_point_size", max(points, 1.0))
        if points:
            gl.glEnable(gl.GL_PROGRAM_POINT_SIZE)
        seg.draw(points=bool(points))
        if points:
            gl.glDisable(gl.GL_PROGRAM_POINT_SIZE)


def concat_live(scene: Any, column: str) -> np.ndarray:
    """A column of every block, concatenated in block order (the order of the flake instances)."""
    parts = [b.live(column) for b in scene.blocks()]
    if not parts:
        return np.zeros(0)
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def drawn_flakes(scene: Any, rc: Any) -> np.ndarray:
    """The simulated flakes as drawn, rows ``x, y, z, r`` in the world (m, float64), one per live
    particle in block order.

    The interpolated instances when they were filled this frame (stored relative to the render
    origin: it is added back); when they were not (the interpolate system switched off, so they hold
    an older frame: other rows after a re-sort or a kill, older positions), the particles' own
    positions: an overlay then still matches the live columns row for row.
    """
    n = rc.particle_count
    live = concat_live(scene, "position")
    rows = np.empty((live.shape[0], 4))
    if rc.instances_frame == rc.frames and live.shape[0] == n:
        rows[:] = rc.instances[:n]
        rows[:, :3] += rc.origin
        return rows
    rows[:, :3] = live
    rows[:, 3] = concat_live(scene, "radius")
    return rows
