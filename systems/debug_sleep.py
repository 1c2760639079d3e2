"""Debug overlay F7: sleeping particles drawn again, tinted blue.

The sleep system marks ``block.asleep``; this overlay picks those rows out of
the flake instances (one boolean mask, one copy) and draws them as slightly
larger impostors with the flake shader and a strong blue tint, so they cover
their untinted selves.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from systems.debug_overlay import DebugOverlay, concat_live, drawn_flakes


class DebugSleep(DebugOverlay):
    """Sleeping particles tinted (F7)."""

    name = "debug_sleep"
    unique = True
    color = (0.15, 0.35, 1.0, 0.75)

    def available(self, rc: Any) -> bool:
        return rc.particle_count > 0 and any(b.asleep[: b.count].any() for b in self.scene.blocks())

    def draw(self, rc: Any, view_proj: np.ndarray) -> None:
        from pyglet import gl

        from engine.gl.buffers import Buffer
        from engine.gl.draw import Impostors
        from systems.render import lit_program, set_lighting

        asleep = concat_live(self.scene, "asleep").astype(bool)
        world = drawn_flakes(self.scene, rc)[asleep]
        rows = np.empty(world.shape, np.float32)
        rows[:, :3] = rc.to_gpu(world[:, :3])
        rows[:, 3] = world[:, 3]
        buf = rc.resource("sleep-instances", Buffer)
        buf.upload(rows)
        imp = rc.resource("sleep-impostors", lambda: Impostors(buf))
        view = rc.view()
        prog = lit_program(rc, "flake").use()
        prog.mat4("u_view", view)
        prog.mat4("u_proj", rc.projection())
        prog.mat4("u_inv_view", np.linalg.inv(view))
        prog.float("u_radius_scale", rc.radius_scale * 1.06)
        prog.vec3("u_albedo", (0.9, 0.9, 1.0))
        prog.vec4("u_tint", self.color)
        set_lighting(prog, rc)
        gl.glDisable(gl.GL_BLEND)
        gl.glDepthMask(gl.GL_TRUE)
        imp.draw(rows.shape[0])
