"""Debug overlay F6: each particle's velocity as a segment from its drawn position.

The segment runs from the interpolated centre to ``centre + scale * v``, so
with ``scale`` = 0.1 s it shows where the particle will be a tenth of a second
later in free flight (m/s times s = m).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from engine.schema import Field, Float
from systems.debug_overlay import DebugOverlay, concat_live, drawn_flakes


class DebugVelocity(DebugOverlay):
    """Velocity vectors (F6)."""

    name = "debug_velocity"
    unique = True
    color = (1.0, 0.2, 0.1, 0.9)
    params = {"scale": Field(Float(gt=0.0, le=100.0), default=0.1, doc="segment length per m/s", unit="s")}

    scale: float

    def available(self, rc: Any) -> bool:
        return rc.particle_count > 0

    def draw(self, rc: Any, view_proj: np.ndarray) -> None:
        centres = drawn_flakes(self.scene, rc)[:, :3]
        v = concat_live(self.scene, "velocity")
        rows = np.empty((centres.shape[0], 6))
        rows[:, :3] = centres
        rows[:, 3:] = centres + self.scale * v
        self.draw_segments(rc, "velocity", rows, view_proj)
