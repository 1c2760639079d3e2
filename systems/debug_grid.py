"""Debug overlay F3: a world grid on the horizontal plane under the scene, with the axes.

The spacing is a "nice" number (1, 2 or 5 times a power of ten) giving about
20 lines across the scene; x axis red, z axis blue (the lines x = 0 and z = 0), at the lowest
point of the scene, and drawn through whatever stands above it (no depth test, faint): a
terrain above y = 0, or rising from its lowest corner, hid it almost wholly. Rebuilt only when
the scene's box changes noticeably.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from systems.debug_overlay import DebugOverlay


def nice_spacing(extent: float, lines: int = 20) -> float:
    """The 1-2-5 step nearest above extent / lines."""
    raw = max(extent, 1e-6) / lines
    p = 10.0 ** math.floor(math.log10(raw))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * p >= raw:
            return m * p
    return 10.0 * p  # pragma: no cover


def grid_segments(lo: np.ndarray, hi: np.ndarray, y: float, step: float) -> np.ndarray:
    """(n, 6) segments of the lines x = k step and z = k step covering [lo, hi] in x and z, at height y."""
    xs = np.arange(math.floor(lo[0] / step), math.ceil(hi[0] / step) + 1) * step
    zs = np.arange(math.floor(lo[2] / step), math.ceil(hi[2] / step) + 1) * step
    fy, fz0, fz1 = np.full_like(xs, y), np.full_like(xs, zs[0]), np.full_like(xs, zs[-1])
    a = np.column_stack([xs, fy, fz0, xs, fy, fz1])  # lines of constant x
    gy, gx0, gx1 = np.full_like(zs, y), np.full_like(zs, xs[0]), np.full_like(zs, xs[-1])
    b = np.column_stack([gx0, gy, zs, gx1, gy, zs])  # lines of constant z
    return np.vstack([a, b])


class DebugGrid(DebugOverlay):
    """World grid and axes (F3)."""

    name = "debug_grid"
    unique = True
    color = (0.15, 0.15, 0.2, 0.45)
    depth_test = False  # the plane under the scene: seen through the terrain and the flakes

    def draw(self, rc: Any, view_proj: np.ndarray) -> None:
        lo, hi = rc.scene_box()
        if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (lo <= hi).all()):
            return  # nothing finite to lay a grid under
        y = float(lo[1])
        step = nice_spacing(float(max(hi[0] - lo[0], hi[2] - lo[2])))
        key = (round(lo[0] / step), round(lo[2] / step), round(hi[0] / step), round(hi[2] / step), y, step)
        fresh = getattr(self, "_key", None) != key
        if fresh:
            self._key = key
            self._segments = grid_segments(lo, hi, y, step)
        self.draw_segments(rc, "grid-lines", self._segments if fresh else None, view_proj)
        axes = np.array([[lo[0], y, 0, hi[0], y, 0], [0, y, lo[2], 0, y, hi[2]]])
        self.draw_segments(rc, "grid-x", axes[:1], view_proj, (0.9, 0.1, 0.1, 0.9))
        self.draw_segments(rc, "grid-z", axes[1:], view_proj, (0.1, 0.3, 1.0, 0.9))
