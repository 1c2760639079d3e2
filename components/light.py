"""The directional light (the sun) and the shadow-map frustum it needs.

A directional light has no position, only a direction. ``direction`` points
*towards* the sun (so a surface with normal n is lit by ``max(n . l, 0)``).
For the shadow map the light looks along ``-direction`` with an orthographic
projection fitted around the box that must cast and receive shadows: the eight
corners of the box go into light view space, and their bounds become the
orthographic box (a little padded). Every point of the box then lands inside
the shadow map, whatever the light's angle.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from engine.gl.camera import look_at, normalize, orthographic

__all__ = ["DirectionalLight"]


def _default_direction() -> np.ndarray:
    return normalize(np.array([-0.3, 0.45, -0.85]))


@dataclass
class DirectionalLight:
    """Sun light: direction towards it, colour, ambient sky term and shadow-map settings."""

    direction: np.ndarray = field(default_factory=_default_direction)
    color: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.96, 0.88]))
    #: sky light reaching every surface regardless of the sun, as a colour
    ambient: np.ndarray = field(default_factory=lambda: np.array([0.26, 0.34, 0.52]))
    #: sun irradiance scale relative to the ambient term
    intensity: float = 1.6
    #: shadow map edge, texels
    shadow_size: int = 2048
    #: PCF kernel radius in texels (the filter averages (2r+1)^2 depth compares)
    pcf_radius: int = 2

    def __post_init__(self) -> None:
        self.direction = normalize(np.asarray(self.direction, dtype=np.float64))
        self.color = np.asarray(self.color, dtype=np.float64)
        self.ambient = np.asarray(self.ambient, dtype=np.float64)

    def matrices(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(view, projection) of the shadow camera covering the world box [lo, hi] (m)."""
        lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        centre = (lo + hi) / 2.0
        radius = max(float(np.linalg.norm(hi - lo)) / 2.0, 0.5)
        up = np.array([0.0, 1.0, 0.0]) if abs(self.direction[1]) < 0.99 else np.array([0.0, 0.0, 1.0])
        eye = centre + self.direction * (2.0 * radius)
        view = look_at(eye, centre, up)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        v = (np.hstack([corners, np.ones((8, 1))]) @ view.T)[:, :3]
        pad = 0.02 * radius
        x0, y0 = v[:, 0].min() - pad, v[:, 1].min() - pad
        x1, y1 = v[:, 0].max() + pad, v[:, 1].max() + pad
        # View z is negative in front of the light: near = -max z, far = -min z.
        near, far = -v[:, 2].max() - pad, -v[:, 2].min() + pad
        return view, orthographic(x0, x1, y0, y1, near, far)
