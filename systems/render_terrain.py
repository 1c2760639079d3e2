"""Terrain meshes for drawing: the physics' own triangles, uploaded once per terrain.

Every :class:`components.terrain.Terrain` in the scene is drawn from
``Terrain.mesh()``: exactly the vertices and triangles the collision uses
(heightfield terrains and OBJ terrains alike, since an OBJ is resampled onto a
heightfield before physics sees it), with smooth vertex normals for shading.

The GPU copies live in the render context's cache, keyed by the terrain
object, so the shadow pass, the main pass and the overlays share one upload,
and a terrain replaced by :meth:`Scene.reset`, or given new ``heights``, ``cell``
or origin (the heights are read-only, so a change is an assignment), is uploaded
afresh (the old copy is freed). Each vertex also carries how much sky it sees
(:func:`sky_visibility`), which darkens gullies and lifts ridges so a smooth
snow field still shows its relief.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["mesh_source", "same_source", "sky_visibility", "terrain_components", "terrain_meshes"]


def terrain_components(scene: Any) -> list[Any]:
    """The scene's :class:`~components.terrain.Terrain` components, in entity order."""
    import esper

    from components.terrain import Terrain

    scene.activate()
    return [t for _, t in esper.get_component(Terrain)]


def mesh_source(t: Any) -> tuple:
    """What a terrain's drawn vertices are made from: its heights array (held, so its id cannot be
    reused), cell and origin. The heights are read-only, so a new terrain shape is a new array."""
    return (getattr(t, "heights", None), getattr(t, "cell", None), getattr(t, "x0", None), getattr(t, "z0", None))


def same_source(a: tuple, b: tuple) -> bool:
    """Whether two :func:`mesh_source` values describe the same vertices (the same heights array)."""
    return a[0] is b[0] and a[1:] == b[1:]


def terrain_meshes(scene: Any, rc: Any) -> list[Any]:
    """GPU meshes of the scene's terrains (made on first use); sets ``rc.terrain_box``."""
    from engine.gl.draw import Mesh

    cache: dict[int, tuple[Any, tuple, Any]] = rc.resource("terrain-meshes", dict)
    terrains = terrain_components(scene)
    live = {id(t) for t in terrains}
    for key in [k for k in cache if k not in live]:
        cache.pop(key)[2].delete()
    meshes = []
    for t in terrains:
        made_from = mesh_source(t)
        entry = cache.get(id(t))
        if entry is not None and not same_source(entry[1], made_from):
            cache.pop(id(t))[2].delete()  # new heights, cell or origin: upload afresh
            entry = None
        if entry is None:
            v, vn, tri = t.mesh()
            occlusion = sky_visibility(t.heights, t.cell) if hasattr(t, "heights") else None
            entry = cache[id(t)] = (t, made_from, Mesh(v, vn, tri, occlusion, rc.origin))  # (t held: its id stays
            # unique)
        meshes.append(entry[2])
    if meshes:
        rc.terrain_box = (np.min([m.lo for m in meshes], axis=0), np.max([m.hi for m in meshes], axis=0))
    else:
        rc.terrain_box = None
    return meshes


def sky_visibility(heights: np.ndarray, cell: float, strength: float = 2.5) -> np.ndarray:
    """Per-node fraction of open sky, in [0.35, 1], from how far each node lies below its surroundings.

    A cheap stand-in for ambient occlusion on a heightfield: at radii of 1, 2, 4,
    8 and 16 cells, the mean height of the surrounding box minus the node's own
    height, over the radius in metres, is the tangent of how much higher the
    surroundings rise; gullies (positive) see less sky, ridges (negative) all of
    it. ``visibility = exp(-strength * sum of positive tangents / 5)``.
    Vectorised box filters over the (nz, nx) grid via cumulative sums.
    """
    h = np.asarray(heights, dtype=np.float64)
    total = np.zeros_like(h)
    for r in (1, 2, 4, 8, 16):
        total += np.maximum(_box_mean(h, r) - h, 0.0) / (r * cell)
    return np.clip(np.exp(-strength * total / 5.0), 0.35, 1.0).ravel()


def _box_mean(h: np.ndarray, r: int) -> np.ndarray:
    """Mean over the (2r+1)^2 box around each node, edges clamped (summed-area table)."""
    padded = np.pad(h, r, mode="edge")
    s = np.pad(padded.cumsum(0).cumsum(1), ((1, 0), (1, 0)))
    k = 2 * r + 1
    box = s[k:, k:] - s[:-k, k:] - s[k:, :-k] + s[:-k, :-k]
    return box / (k * k)
