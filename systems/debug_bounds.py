"""Debug overlay F1: each particle's axis-aligned bounding box (centre +- radius).

Drawn as instanced wire cubes straight from the flake instance buffer
(rows ``x, y, z, r``): the box of a sphere of radius r is the cube of half edge
r, so no data is copied at all. Render-only followers are not boxed.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from systems.debug_overlay import DebugOverlay, box_program


class DebugBounds(DebugOverlay):
    """Particle bounding boxes (F1)."""

    name = "debug_bounds"
    unique = True
    color = (1.0, 0.85, 0.1, 0.9)

    def available(self, rc: Any) -> bool:
        return rc.particle_count > 0 and rc.instance_buffer is not None

    def draw(self, rc: Any, view_proj: np.ndarray) -> None:
        from engine.gl.draw import WireBoxes

        boxes = rc.resource("bounds-boxes", lambda: WireBoxes(rc.instance_buffer))
        prog = box_program(rc).use()
        prog.mat4("u_view_proj", view_proj)
        prog.vec4("u_color", self.color)
        boxes.draw(rc.particle_count)
