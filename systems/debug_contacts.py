"""Debug overlay F5: where particles touch the terrain, and the contact normals.

If the terrain collision publishes ``scene.resources["terrain_contacts"]``
(an object or dict with ``points`` and ``normals``, each (n, 3)), that is
drawn. Otherwise the contacts are found here from the terrain itself, with the
collision's own definition (:mod:`systems.terrain`): for a particle of radius r
at x over the triangle with unit normal n and surface height s,

    gap d = (y - s) n_y - r          (m; the sphere's distance from the triangle's plane)

and it touches when ``d < tolerance`` (``0.05 r``). The contact point is the
centre's foot on that plane, ``x - n (y - s) n_y``. Points are drawn as dots,
normals as segments of ``length`` metres, both over everything else (a contact lies under its own
sphere, which would hide it). No terrain, no contacts: no work.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from engine.schema import Field, Float
from systems.debug_overlay import DebugOverlay


def contact_arrays(contacts: Any) -> tuple[np.ndarray, np.ndarray]:
    """(points, normals), each (n, 3), from the terrain's contact record."""
    if isinstance(contacts, dict):
        p, n = contacts.get("points"), contacts.get("normals")
    else:
        p, n = getattr(contacts, "points", None), getattr(contacts, "normals", None)
    if p is None or n is None:
        return np.zeros((0, 3)), np.zeros((0, 3))
    p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(n, dtype=np.float64).reshape(-1, 3)
    k = min(p.shape[0], n.shape[0])
    return p[:k], n[:k]


def terrain_contacts(scene: Any, tolerance: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """(points, normals) of every particle within ``tolerance * r`` of touching a terrain, vectorised."""
    from systems.render_terrain import terrain_components

    points, normals = [], []
    terrains = terrain_components(scene)
    for b in scene.blocks() if terrains else []:
        if not b.count:
            continue
        x, r = b.live("position"), b.live("radius")
        for t in terrains:
            s, n = t.sample(x[:, 0], x[:, 2])
            inside = np.isfinite(s)
            above = (x[:, 1] - np.where(inside, s, 0.0)) * np.where(inside, n[:, 1], 0.0)  # centre-plane distance
            touching = inside & (above - r < tolerance * r)
            if touching.any():
                points.append(x[touching] - n[touching] * above[touching, None])
                normals.append(n[touching])
    if not points:
        return np.zeros((0, 3)), np.zeros((0, 3))
    return np.concatenate(points), np.concatenate(normals)


class DebugContacts(DebugOverlay):
    """Terrain contact points and normals (F5)."""

    name = "debug_contacts"
    unique = True
    color = (1.0, 0.1, 0.5, 1.0)
    depth_test = False  # a contact lies under its own sphere: drawn over it
    params = {"length": Field(Float(gt=0.0, le=100.0), default=0.5, doc="drawn normal length", unit="m")}

    length: float

    def contacts(self) -> tuple[np.ndarray, np.ndarray]:
        published = self.scene.resources.get("terrain_contacts")
        return contact_arrays(published) if published is not None else terrain_contacts(self.scene)

    def available(self, rc: Any) -> bool:
        from systems.render_terrain import terrain_components

        return "terrain_contacts" in self.scene.resources or bool(terrain_components(self.scene))

    def draw(self, rc: Any, view_proj: np.ndarray) -> None:
        p, n = self.contacts()
        if not p.shape[0]:
            return
        self.draw_segments(rc, "contact-points", np.hstack([p, p]), view_proj, points=5.0)
        self.draw_segments(rc, "contact-normals", np.hstack([p, p + self.length * n]), view_proj, (1.0, 1.0, 0.2, 1.0))
