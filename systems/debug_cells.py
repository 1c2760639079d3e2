"""Debug overlay F2: the broadphase grid cells that hold at least one particle.

The broadphase (:mod:`systems.broadphase`) files every collidable particle in
a cell of edge ``h``: ``c = floor((x - lo) / h)`` per axis, with ``lo`` the
smallest centre. This overlay recomputes the occupied cells of the collision
set it left in ``scene.resources["collision"]`` with the grid's ``h`` (and its
``lo`` when the grid records one), keeps each distinct cell once
(``np.unique`` over packed keys) and draws them as instanced wire cubes.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from systems.debug_overlay import DebugOverlay, box_program


def occupied_cells(x: np.ndarray, lo: np.ndarray, h: float) -> np.ndarray:
    """(k, 3) int64 distinct cell coordinates floor((x - lo) / h) of the points x (n, 3)."""
    if x.shape[0] == 0:
        return np.zeros((0, 3), np.int64)
    c = np.floor((x - lo) / h).astype(np.int64)
    return np.unique(c, axis=0)


class DebugCells(DebugOverlay):
    """Occupied broadphase cells (F2)."""

    name = "debug_cells"
    unique = True
    color = (0.2, 0.9, 1.0, 0.55)

    def _grid(self) -> Any:
        """The broadphase's grid (not another system's: merge keeps a grid of its own, of its own
        cell size, and runs first), once it has been built."""
        from systems.broadphase import Broadphase

        for entry in self.scene.schedule.entries:
            if isinstance(entry.system, Broadphase):
                grid = getattr(entry.system, "grid", None)
                if grid is not None and getattr(grid, "h", 0.0) > 0.0:
                    return grid
        return None

    def cells_source(self) -> tuple[np.ndarray, np.ndarray, float] | None:
        """``(centres, lo, h)`` to draw: the collision set the broadphase last gridded, with its grid;
        before the broadphase has run (paused at the start, or just after R) the colliding particles
        as they are, in the cells the broadphase will make of them
        (:func:`systems.broadphase.grid_cells`). None when there is nothing to draw."""
        from components.particles import Collider, Transform
        from systems.broadphase import Broadphase, grid_cells

        cs = self.scene.resources.get("collision")
        grid = self._grid()
        if cs is not None and getattr(cs, "count", 0) > 0 and grid is not None:
            x = np.asarray(cs.position)[: cs.count]
            return x, np.asarray(getattr(grid, "lo", x.min(axis=0)), dtype=np.float64), float(grid.h)
        broad = next((e.system for e in self.scene.schedule.entries if isinstance(e.system, Broadphase)), None)
        blocks = [tr.block for _, (tr, _col) in self.scene.components(Transform, Collider)]
        if broad is None or not blocks:
            return None
        x = np.ascontiguousarray(np.concatenate([b.live("position") for b in blocks]), dtype=np.float64)
        r = np.concatenate([b.live("radius") for b in blocks])
        asleep = np.concatenate([b.live("asleep") for b in blocks]).astype(np.bool_)
        if x.shape[0] < 2:
            return None
        lo, _, _, awake, _, h = grid_cells(x, r, asleep, broad.margin, broad.wake_margin)
        if awake == 0 or not np.isfinite(lo).all():
            return None  # (the broadphase grids nothing then either)
        return x, lo, h

    def available(self, rc: Any) -> bool:
        return self.cells_source() is not None

    def draw(self, rc: Any, view_proj: np.ndarray) -> None:
        from engine.gl.draw import WireBoxes

        source = self.cells_source()
        if source is None:
            return
        x, lo, h = source
        cells = occupied_cells(x, lo, h)
        rows = np.empty((cells.shape[0], 4), np.float32)
        rows[:, :3] = rc.to_gpu(lo + (cells + 0.5) * h)
        rows[:, 3] = 0.5 * h
        boxes = rc.resource("cell-boxes", WireBoxes)
        boxes.instances.upload(rows)
        prog = box_program(rc).use()
        prog.mat4("u_view_proj", view_proj)
        prog.vec4("u_color", self.color)
        boxes.draw(rows.shape[0])
