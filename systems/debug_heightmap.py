"""Debug overlay F4: the terrain's heightmap nodes as points.

Each node ``(i, j)`` of each :class:`~components.terrain.Terrain` is drawn at
``(x0 + i cell, heights[j, i], z0 + j cell)``: exactly the vertices of the
triangles the physics collides with. Uploaded once per terrain.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from systems.debug_overlay import DebugOverlay
from systems.render_terrain import mesh_source, same_source, terrain_components


class DebugHeightmap(DebugOverlay):
    """Terrain heightmap points (F4)."""

    name = "debug_heightmap"
    unique = True
    color = (1.0, 0.45, 0.05, 0.9)

    def available(self, rc: Any) -> bool:
        return bool(terrain_components(self.scene))

    def draw(self, rc: Any, view_proj: np.ndarray) -> None:
        for k, t in enumerate(terrain_components(self.scene)):
            key = f"heightmap-{k}"
            rows = None
            made_from = mesh_source(t)
            seen = self.__dict__.get(key)
            if seen is None or seen[0] is not t or not same_source(seen[1:], made_from):
                self.__dict__[key] = (t, *made_from)  # a new terrain, or new heights, cell or origin: upload again
                v = t.vertices()
                v -= rc.origin  # (in place, then float32: a big DEM's nodes cost 24 bytes each once)
                v = v.astype(np.float32)
                rows = np.hstack([v, v])
            size = 3.0 if t.nx * t.nz < 40_000 else 1.5
            self.draw_segments(rc, key, rows, view_proj, points=size, local=True)
