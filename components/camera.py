"""The orbit camera: where the viewer looks from, with smoothed mouse control.

The camera orbits a ``target`` point at ``distance`` metres, at ``yaw``
(radians about +y, 0 looks along -z from the +z side) and ``pitch`` (radians
of elevation, clamped short of the poles). The eye sits at::

    eye = target + distance * (cos(pitch) sin(yaw), sin(pitch), cos(pitch) cos(yaw))

Mouse input changes the *goal* state; :meth:`Camera.update` moves the current
state towards the goal by the exponential smoothing factor
``k = 1 - exp(-dt / smoothing)`` each frame, which is frame-rate independent
(two half frames move exactly as far as one whole frame). ``snap()`` jumps to
the goal (the player snaps at start; a headless run's ``--keys`` drags and
scrolls are smoothed as in a window, so a screenshot taken a few frames after
one shows the camera still on its way).

The camera is plain data plus numpy math; it does not touch OpenGL, so it is
tested without a window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from engine.gl.camera import look_at, perspective

__all__ = ["Camera"]

#: Largest coordinate (m) of the box :meth:`Camera.fit` frames (its corners are clipped to it).
FIT_LIMIT = 1e9
#: the smallest bounding radius :meth:`Camera.fit` frames, m (a single grain: a view a few centimetres across)
FIT_SMALLEST = 0.01
#: Largest |pitch|, rad (just short of straight down / up, where look-at degenerates).
MAX_PITCH = math.radians(89.0)


@dataclass
class _Pose:
    target: np.ndarray
    distance: float
    yaw: float
    pitch: float

    def copy(self) -> _Pose:
        return _Pose(self.target.copy(), self.distance, self.yaw, self.pitch)


@dataclass
class Camera:
    """Orbit camera with goal/current poses; angles in radians, lengths in metres."""

    target: np.ndarray = field(default_factory=lambda: np.zeros(3))
    distance: float = 20.0
    yaw: float = math.radians(30.0)
    pitch: float = math.radians(25.0)
    fov: float = 50.0            # vertical field of view, degrees
    smoothing: float = 0.08      # s, time constant of the exponential smoothing
    min_distance: float = 0.02   # m (a scene of millimetre grains is looked at from centimetres)
    max_distance: float = 1e7    # m (a DEM of a whole mountain range is framed from a few 100 km)
    #: radians of orbit per pixel of mouse drag
    orbit_speed: float = 0.006
    #: factor on distance per wheel click (< 1 zooms in)
    zoom_step: float = 0.88

    def __post_init__(self) -> None:
        self.target = np.asarray(self.target, dtype=np.float64).copy()
        self.pitch = float(np.clip(self.pitch, -MAX_PITCH, MAX_PITCH))
        self.goal = _Pose(self.target.copy(), float(self.distance), float(self.yaw), float(self.pitch))
        #: the scene's extent (m), sets near/far planes and pan speed
        self.scene_radius = max(self.distance, 1.0)

    # -- input: changes the goal ------------------------------------------------------------------
    def orbit(self, dx: float, dy: float) -> None:
        """Drag by (dx, dy) pixels: yaw left/right, pitch up/down."""
        g = self.goal
        g.yaw -= dx * self.orbit_speed
        g.pitch = float(np.clip(g.pitch - dy * self.orbit_speed, -MAX_PITCH, MAX_PITCH))

    def pan(self, dx: float, dy: float, viewport_height: float = 720.0) -> None:
        """Drag by (dx, dy) pixels: slide the target in the view plane so the scene follows the mouse."""
        g = self.goal
        # A pixel at the target's depth is 2 d tan(fov/2) / H metres wide.
        metres_per_pixel = 2.0 * g.distance * math.tan(math.radians(self.fov) / 2.0) / max(viewport_height, 1.0)
        right, up = self._axes(g)
        g.target = g.target - (dx * right + dy * up) * metres_per_pixel

    def zoom(self, clicks: float) -> None:
        """Wheel clicks (positive = towards the target): distance *= zoom_step ** clicks."""
        g = self.goal
        # in logarithms: zoom_step ** clicks overflows past a few thousand clicks out
        log_d = math.log(g.distance) + clicks * math.log(self.zoom_step)
        log_d = min(max(log_d, math.log(self.min_distance)), math.log(self.max_distance))
        g.distance = float(min(max(math.exp(log_d), self.min_distance), self.max_distance))  # (exp rounds)

    # -- time ---------------------------------------------------------------------------------------
    def update(self, dt: float) -> None:
        """Move the current pose towards the goal: x += (goal - x) (1 - exp(-dt / smoothing))."""
        if self.smoothing <= 0:
            self.snap()
            return
        if dt <= 0:
            return
        k = 1.0 - math.exp(-dt / self.smoothing)
        g = self.goal
        self.target = self.target + (g.target - self.target) * k
        # Zoom in log space, so zooming in and out feel the same.
        self.distance = math.exp(math.log(self.distance) + (math.log(g.distance) - math.log(self.distance)) * k)
        self.yaw += (g.yaw - self.yaw) * k
        self.pitch += (g.pitch - self.pitch) * k

    def snap(self) -> None:
        """Jump to the goal pose."""
        g = self.goal
        self.target, self.distance, self.yaw, self.pitch = g.target.copy(), g.distance, g.yaw, g.pitch

    def fit(self, lo: np.ndarray, hi: np.ndarray, aspect: float = 16.0 / 9.0) -> None:
        """Aim at the box [lo, hi] (m) from far enough to see all of it in a view ``aspect`` (width /
        height) wide; snaps. (A box reaching past +-``FIT_LIMIT`` is cut there: a particle 1e300 m away
        must not turn the view into NaN; one smaller than a centimetre is framed as one.)"""
        lo = np.clip(np.asarray(lo, dtype=np.float64), -FIT_LIMIT, FIT_LIMIT)
        hi = np.clip(np.asarray(hi, dtype=np.float64), -FIT_LIMIT, FIT_LIMIT)
        centre = (lo + hi) / 2.0
        radius = max(float(np.linalg.norm(hi - lo)) / 2.0, FIT_SMALLEST)
        # The bounding sphere just fits the narrower field of view: d = r / sin(half angle); the vertical
        # one is fov, the horizontal one 2 atan(aspect tan(fov/2)) (narrower in a tall view)
        half = math.radians(self.fov) / 2.0
        half = min(half, math.atan(max(aspect, 1e-6) * math.tan(half)))
        d = radius / math.sin(half)
        # within the zoom's limits, so the first wheel click moves from where the framing put it
        d = min(max(d, self.min_distance), self.max_distance)
        self.goal.target, self.goal.distance = centre, d
        self.scene_radius = radius
        self.snap()

    # -- matrices -----------------------------------------------------------------------------------
    @staticmethod
    def _offset(pose: _Pose) -> np.ndarray:
        cp = math.cos(pose.pitch)
        return pose.distance * np.array([cp * math.sin(pose.yaw), math.sin(pose.pitch), cp * math.cos(pose.yaw)])

    def _axes(self, pose: _Pose) -> tuple[np.ndarray, np.ndarray]:
        back = self._offset(pose) / pose.distance
        right = np.cross([0.0, 1.0, 0.0], back)
        right /= np.linalg.norm(right)
        return right, np.cross(back, right)

    @property
    def eye(self) -> np.ndarray:
        """Camera position, m."""
        return self.target + self._offset(_Pose(self.target, self.distance, self.yaw, self.pitch))

    def view(self, origin: np.ndarray | None = None) -> np.ndarray:
        """World -> view matrix (4x4); with ``origin`` (m), from coordinates relative to it (the
        render origin: eye and target are shifted in float64 before the matrix is made)."""
        eye, target = self.eye, self.target
        if origin is not None:
            eye, target = eye - origin, target - origin
        return look_at(eye, target, np.array([0.0, 1.0, 0.0]))

    def clip_planes(self) -> tuple[float, float]:
        """(near, far) in m: far reaches past the whole scene, near as far out as that allows."""
        far = self.distance + 3.0 * self.scene_radius + 10.0
        near = max(1e-3, min(self.distance * 0.05, far / 2000.0))
        return near, far

    def projection(self, aspect: float) -> np.ndarray:
        near, far = self.clip_planes()
        return perspective(self.fov, aspect, near, far)
