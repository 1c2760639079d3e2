"""The ``[view]`` scene table: how the player frames a scene.

::

    [view]
    target = [0.0, 5.0, 0.0]   # m, the point the camera orbits (default: centre of the scene), |x| <= 1e9
    distance = 60.0            # m, from the target, 0.2 to 1e7 (default: far enough to see everything)
    yaw = 35.0                 # degrees about +y; 0 looks along -z
    pitch = 25.0               # degrees above the horizon
    fov = 50.0                 # degrees, vertical field of view
    sun = [-0.3, 0.45, -0.85]     # direction towards the sun (normalised)
    width = 1280               # px, window or screenshot size
    height = 720
    samples = 4                # multisample anti-aliasing (0 = off; default 4 in a window, 0 headless)
    frames = 120               # frames a headless run renders before its screenshot (at 60 per second)

Every key is optional; the player works on a scene without ``[view]``.
Imported by :mod:`engine.sections`, so ``lawine validate`` checks the table
too; it imports nothing heavy (the camera's limits come from :class:`components.camera.Camera`,
which needs only numpy).
"""

from __future__ import annotations

from components.camera import FIT_LIMIT, Camera
from engine.scenefile import register_section
from engine.schema import Field, Float, Int, Vec

__all__ = ["VIEW_SCHEMA"]

VIEW_SCHEMA = {
    "target": Field(Vec(3, Float(ge=-FIT_LIMIT, le=FIT_LIMIT)), default=None,
                    doc="point the camera orbits (default: the scene's centre)", unit="m"),
    # (the camera's own zoom limits: a distance outside them makes a degenerate view matrix)
    "distance": Field(Float(ge=Camera.min_distance, le=Camera.max_distance), default=None,
                      doc="camera distance from the target", unit="m"),
    "yaw": Field(Float(ge=-3600.0, le=3600.0), default=35.0, doc="camera angle about +y", unit="deg"),
    "pitch": Field(Float(ge=-89.0, le=89.0), default=25.0, doc="camera elevation", unit="deg"),
    "fov": Field(Float(ge=5.0, le=150.0), default=50.0, doc="vertical field of view", unit="deg"),
    "sun": Field(Vec(3, Float(ge=-1e6, le=1e6), min_norm=1e-6), default=None,
                 doc="direction towards the sun (default [-0.3, 0.45, -0.85])"),
    "width": Field(Int(ge=16, le=8192), default=1280, doc="window / screenshot width", unit="px"),
    "height": Field(Int(ge=16, le=8192), default=720, doc="window / screenshot height", unit="px"),
    "samples": Field(
        Int(ge=0, le=16), default=None,
        doc="multisample anti-aliasing samples per pixel (0 = off; default 4 in a window, 0 headless)",
    ),
    "frames": Field(Int(ge=1, le=100_000), default=120, doc="frames a headless run renders before its screenshot"),
}

register_section("view", VIEW_SCHEMA)
