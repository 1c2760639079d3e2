"""The terrain: a heightfield, and the exact triangles both physics and renderer use.

A :class:`Terrain` is a regular grid of heights over the horizontal x-z plane
(y is up, SI metres). Node ``(i, j)`` -- column ``i`` along +x, row ``j`` along
+z -- sits at::

    x_i = x0 + i * cell,    z_j = z0 + j * cell,    y = heights[j, i]

``heights`` has shape ``(nz, nx)``: one row per z line, so ``heights[j]`` is the
line ``z = z_j``. (DEM files are mapped with north to -z, so the first row of an
ESRI grid, its northern edge, is ``j = 0``; see :mod:`engine.dem`.)

The surface
-----------
The surface is *piecewise linear*: each grid cell ``(i, j)`` is split into two
triangles along the fixed diagonal from node ``(i, j)`` to node ``(i+1, j+1)``.
With the local cell coordinates ``fu = (x - x_i)/cell`` and
``fw = (z - z_j)/cell`` in [0, 1] and the corner heights ``h00 = h[j, i]``,
``h10 = h[j, i+1]``, ``h01 = h[j+1, i]``, ``h11 = h[j+1, i+1]``:

* triangle A, ``fw >= fu`` (corners 00, 01, 11)::

      h = h00 + fu (h11 - h01) + fw (h01 - h00)

* triangle B, ``fw < fu`` (corners 00, 11, 10)::

      h = h00 + fu (h10 - h00) + fw (h11 - h10)

The normal of a triangle is ``(-dh/dx, 1, -dh/dz)`` normalised; it is constant
over the triangle. On the shared diagonal both formulas agree (the surface is
continuous); :func:`surface_at` picks A there, the rule above. Points on the
last grid line belong to the last cell.

The *same* triangles come out of :meth:`Terrain.mesh` for drawing: vertex
``j * nx + i`` is node ``(i, j)``; the cell ``(i, j)`` yields triangles
``2 c`` (A) and ``2 c + 1`` (B) with ``c = j * (nx - 1) + i``, both wound
counter-clockwise seen from above, so ``(b - a) x (c - a)`` points up. What
the renderer draws is therefore exactly what particles collide with.

The extent is ``[x0, x0 + (nx-1) cell] x [z0, z0 + (nz-1) cell]``; outside it
:meth:`height_at` returns NaN and the collision system applies its extent
policy (see :mod:`systems.terrain`).

``restitution`` and ``friction`` are the terrain's *factors*: the collision
uses ``e = e_particle * restitution`` and ``mu = mu_particle * friction``. Both
default to 1, so by default a particle's own coefficients apply unchanged.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from engine.jit import njit

__all__ = ["Terrain", "clear_above", "clear_lift", "clearance_table", "support_at", "surface_at"]


@njit(inline="always")
def _locate(heights, x0, z0, cell, x, z):  # pragma: no cover - compiled
    """``(inside, i, j, fu, fw)``: the cell ``(i, j)`` under (x, z) and the offsets in it (in cells);
    ``inside`` is False (and the rest 0) outside the grid's extent."""
    nrow = heights.shape[0]
    ncol = heights.shape[1]
    u = (x - x0) / cell
    w = (z - z0) / cell
    # NaN compares False everywhere, so a NaN coordinate is "outside" too.
    if not (u >= 0.0 and w >= 0.0 and u <= ncol - 1 and w <= nrow - 1):
        return False, 0, 0, 0.0, 0.0
    # u, w >= 0 here, so int() truncation is floor()
    i = min(int(u), ncol - 2)
    j = min(int(w), nrow - 2)
    return True, i, j, u - i, w - j


@njit(inline="always")
def _triangle(heights, i, j, fu, fw):  # pragma: no cover - compiled
    """``(h, gx, gz)``: the height at offsets (fu, fw) of cell (i, j), and the height steps along x
    and z (per cell) of the triangle there."""
    h00 = heights[j, i]
    h10 = heights[j, i + 1]
    h01 = heights[j + 1, i]
    h11 = heights[j + 1, i + 1]
    if fw >= fu:  # triangle A: corners 00, 01, 11
        gx = h11 - h01
        gz = h01 - h00
    else:  # triangle B: corners 00, 11, 10
        gx = h10 - h00
        gz = h11 - h10
    return h00 + fu * gx + fw * gz, gx, gz


@njit
def surface_at(heights, x0, z0, cell, x, z):  # pragma: no cover - compiled
    """Height and unit normal of the surface above (x, z).

    Returns ``(inside, h, nx, ny, nz)``; ``inside`` is False (and the rest 0)
    outside the grid's extent. ``heights`` is ``(rows along z, columns along x)``.
    """
    inside, i, j, fu, fw = _locate(heights, x0, z0, cell, x, z)
    if not inside:
        return False, 0.0, 0.0, 0.0, 0.0
    h, gx, gz = _triangle(heights, i, j, fu, fw)
    # gradient in m/m is g/cell; normal = (-dh/dx, 1, -dh/dz) / |.|
    ax = -gx / cell
    az = -gz / cell
    inv = 1.0 / math.sqrt(ax * ax + 1.0 + az * az)
    return True, h, ax * inv, inv, az * inv


@njit(inline="always")
def _closest_on_triangle(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):  # pragma: no cover - compiled
    """The point of triangle abc nearest p (Ericson, Real-Time Collision Detection, 5.1.5)."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return bx, by, bz
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        t = d1 / (d1 - d3)
        return ax + t * abx, ay + t * aby, az + t * abz
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return cx, cy, cz
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        t = d2 / (d2 - d6)
        return ax + t * acx, ay + t * acy, az + t * acz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return bx + t * (cx - bx), by + t * (cy - by), bz + t * (cz - bz)
    denom = 1.0 / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    return ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w


@njit(inline="always")
def _corner_points(heights, x0, z0, cell, i, j, lower):  # pragma: no cover - compiled
    """The corners of triangle ``lower`` (0: A, corners 00, 01, 11; 1: B, corners 00, 11, 10) of cell
    (i, j), in world coordinates."""
    xa, za = x0 + i * cell, z0 + j * cell
    a = (xa, heights[j, i], za)
    c11 = (xa + cell, heights[j + 1, i + 1], za + cell)
    if lower == 0:
        return a, (xa, heights[j + 1, i], za + cell), c11
    return a, c11, (xa + cell, heights[j, i + 1], za)


@njit(inline="always")
def _nearest_on(heights, x0, z0, cell, i, j, lower, x, y, z):  # pragma: no cover - compiled
    """The point of triangle ``lower`` of cell (i, j) nearest p (:func:`_corner_points`)."""
    a, b, c = _corner_points(heights, x0, z0, cell, i, j, lower)
    return _closest_on_triangle(x, y, z, a[0], a[1], a[2], b[0], b[1], b[2], c[0], c[1], c[2])


@njit(inline="always")
def _distance_to_triangle(heights, x0, z0, cell, i, j, lower, x, y, z):  # pragma: no cover - compiled
    """(distance, unit vector from the triangle's nearest point to p) for triangle ``lower`` of cell (i, j)."""
    qx, qy, qz = _nearest_on(heights, x0, z0, cell, i, j, lower, x, y, z)
    ux, uy, uz = x - qx, y - qy, z - qz
    dist = math.sqrt(ux * ux + uy * uy + uz * uz)
    if dist > 0.0:
        return dist, ux / dist, uy / dist, uz / dist
    return 0.0, 0.0, 1.0, 0.0


@njit
def clear_lift(heights, x0, z0, cell, x, y, z, r, normals):  # pragma: no cover - compiled
    """The least lift ``t >= 0`` (m) that leaves a sphere (centre x, y, z, radius r <= cell) clear of the
    surface when raised straight up: its centre above it and at least r from every triangle under its
    footprint (the cells within r of the centre in x and z). Also writes into ``normals`` (a
    ``(k, 3)`` array, k >= 18) the unit normals, at the lifted centre (from each one's nearest point
    to it), of the triangles the sphere was lifted clear of or touches there: those it was wedged
    against. Returns ``(t, count)``; ``(-1, 0)`` outside the extent.

    The centre must not end under the surface, so t starts at ``max(0, s - y)``. The distance from a
    triangle (a convex set) to a point moving up a vertical line is convex in t, so the heights where
    it is below r form one interval; t moves to the top of each interval it lies in (bisection, to
    about 1e-12 of the range) until it lies in none."""
    inside, s, _, _, _ = surface_at(heights, x0, z0, cell, x, z)
    if not inside:
        return -1.0, 0
    nrow, ncol = heights.shape
    i0 = max(0, min(math.floor((x - r - x0) / cell), ncol - 2))
    i1 = max(0, min(math.floor((x + r - x0) / cell), ncol - 2))
    j0 = max(0, min(math.floor((z - r - z0) / cell), nrow - 2))
    j1 = max(0, min(math.floor((z + r - z0) / cell), nrow - 2))
    i1, j1 = min(i1, i0 + 2), min(j1, j0 + 2)  # (r <= cell spans 3 cells; rounding at a grid line, 4)
    top = -math.inf  # the highest corner under the footprint: r above it the sphere is clear
    for j in range(j0, j1 + 2):
        for i in range(i0, i1 + 2):
            top = max(top, heights[j, i])
    t = max(0.0, s - y)
    span = max(top + r - y, t) + r  # (clear at t = span)
    passed = 0  # bit per triangle (2 per cell, row by row over the footprint's cells) lifted clear of
    for _ in range(64):  # (each round lifts past at least one triangle's interval; 18 at most)
        moved = False
        for j in range(j0, j1 + 1):
            for i in range(i0, i1 + 1):
                for lower in range(2):
                    if _distance_to_triangle(heights, x0, z0, cell, i, j, lower, x, y + t, z)[0] >= r:
                        continue
                    passed |= 1 << (2 * ((j - j0) * 3 + (i - i0)) + lower)
                    lo, hi = t, span
                    for _ in range(60):
                        mid = 0.5 * (lo + hi)
                        if _distance_to_triangle(heights, x0, z0, cell, i, j, lower, x, y + mid, z)[0] < r:
                            lo = mid
                        else:
                            hi = mid
                    t = hi
                    moved = True
        if not moved:
            break
    touching = 0
    for j in range(j0, j1 + 1):
        for i in range(i0, i1 + 1):
            for lower in range(2):
                dist, ux, uy, uz = _distance_to_triangle(heights, x0, z0, cell, i, j, lower, x, y + t, z)
                was = (passed >> (2 * ((j - j0) * 3 + (i - i0)) + lower)) & 1
                if (was or dist <= r * (1.0 + 1e-9) + 1e-12) and touching < normals.shape[0]:
                    normals[touching, 0] = ux
                    normals[touching, 1] = uy
                    normals[touching, 2] = uz
                    touching += 1
    return t, touching


#: the support plane's normal must rise at least this much (n_y) to stand for the contact
SUPPORT_MIN_NY = 0.05


@njit
def support_at(heights, x0, z0, cell, x, y, z, r):  # pragma: no cover - compiled
    """:func:`surface_at` for a sphere (centre x, y, z, radius r): the plane its contact is resolved
    against, as ``(inside, s, nx, ny, nz)`` (the gap is ``(y - s) n_y - r``).

    That is the plane of the triangle under the centre, unless the sphere is past a *convex* edge of
    it: its nearest point on that plane (the foot) then lies over another triangle, lower there than
    the plane. The plane stands above the surface there and would read a sphere rolling over the
    edge as deep inside it, and push it up. Then the gap is measured to the nearer of the triangle
    itself (its nearest point on the edge or a corner) and the triangle under the foot (across a
    fold too slight to tell from a plane, that one's face: measured to the first triangle's edge
    alone, a sphere sank into it by up to r (1 - cos t) on a slope t), never deeper than the plane
    (the plane itself where the neighbour reads deeper), and the plane returned is the one through
    that nearest point square to the line from it to the centre. (A concave crease,
    where the neighbour rises above the plane, keeps the plane; the collision re-projects against
    the next triangle.)
    """
    inside, i, j, fu, fw = _locate(heights, x0, z0, cell, x, z)
    if not inside:
        return False, 0.0, 0.0, 0.0, 0.0
    h, gx, gz = _triangle(heights, i, j, fu, fw)
    ax = -gx / cell
    az = -gz / cell
    inv = 1.0 / math.sqrt(ax * ax + 1.0 + az * az)
    nx, ny, nz = ax * inv, inv, az * inv
    d = (y - h) * ny - r
    if not d < 0.0:
        return True, h, nx, ny, nz
    # the foot: the centre moved onto the plane along its normal
    back = d + r
    fx, fy, fz = x - back * nx, y - back * ny, z - back * nz
    f_in, fi, fj, ffu, ffw = _locate(heights, x0, z0, cell, fx, fz)
    if not f_in or (fi == i and fj == j and (ffw >= ffu) == (fw >= fu)):
        return True, h, nx, ny, nz  # (over the same triangle, or off the extent: the plane)
    hf, fgx, fgz = _triangle(heights, fi, fj, ffu, ffw)
    if not hf < fy - 1e-9 * (1.0 + abs(fy)):
        return True, h, nx, ny, nz  # (the neighbour is not lower: a concave crease or flush)
    # the nearest point of the triangle, and of the one under the foot: the sphere touches whichever is
    # nearer (across a fold too slight to tell, the neighbour's face; past a real edge, the edge)
    qx, qy, qz = _nearest_on(heights, x0, z0, cell, i, j, 0 if fw >= fu else 1, x, y, z)
    ux, uy, uz = x - qx, y - qy, z - qz
    dist = math.sqrt(ux * ux + uy * uy + uz * uz)
    # (the foot's triangle is no nearer than its plane: where that is as far, its nearest point is not
    # looked for; a real edge's steep face below)
    fax, faz = -fgx / cell, -fgz / cell
    plane_far = abs(y - (hf - fax * (x - fx) - faz * (z - fz))) / math.sqrt(fax * fax + 1.0 + faz * faz)
    dist_foot = math.inf
    if plane_far < dist:
        kx, ky, kz = _nearest_on(heights, x0, z0, cell, fi, fj, 0 if ffw >= ffu else 1, x, y, z)
        wx, wy, wz = x - kx, y - ky, z - kz
        dist_foot = math.sqrt(wx * wx + wy * wy + wz * wz)
    if dist_foot < dist:
        if dist_foot - r < d:
            return True, h, nx, ny, nz  # (never deeper than the plane it replaces: the plane)
        qx, qy, qz, ux, uy, uz, dist = kx, ky, kz, wx, wy, wz, dist_foot
    if not dist > 0.0:
        return True, h, nx, ny, nz
    mx, my, mz = ux / dist, uy / dist, uz / dist
    if my < SUPPORT_MIN_NY:
        return True, h, nx, ny, nz  # (beside the edge rather than over it: the plane, as before)
    # the plane through q square to (centre - q): its height over (x, z)
    return True, qy - (mx * (x - qx) + mz * (z - qz)) / my, mx, my, mz


def _round_up32(a: np.ndarray) -> np.ndarray:
    """float32 values no smaller than ``a`` (float64)."""
    b = a.astype(np.float32)
    return np.where(b.astype(np.float64) < a, np.nextafter(b, np.float32(np.inf)), b)


def clearance_table(heights: np.ndarray, cell: float, rows_per_block: int = 512) -> np.ndarray:
    """Per cell ``(j, i)``: an upper bound on the surface height over it and on ``1 / n_y`` of its
    two triangles, both padded a little above the rounding of :func:`surface_at`.

    With them :func:`clear_above` tells in a few operations that a sphere is clear of the surface,
    exactly when ``surface_at``'s gap ``(y - s) n_y - r`` would be positive: the surface over a
    triangle lies between its corner heights, and ``n_y = 1 / sqrt(1 + (dh/dx)^2 + (dh/dz)^2)``.
    Shape ``(nz - 1, nx - 1, 2)``, float32 rounded up (bounds stay bounds; half the memory of the
    heights), made ``rows_per_block`` rows of cells at a time (little scratch for a large DEM).
    """
    nz, nx = heights.shape
    table = np.empty((nz - 1, nx - 1, 2), dtype=np.float32)
    for j0 in range(0, nz - 1, rows_per_block):
        h = heights[j0 : min(j0 + rows_per_block, nz - 1) + 1]
        h00, h10, h01, h11 = h[:-1, :-1], h[:-1, 1:], h[1:, :-1], h[1:, 1:]
        top = np.maximum(np.maximum(h00, h10), np.maximum(h01, h11))
        size = np.maximum(np.maximum(np.abs(h00), np.abs(h10)), np.maximum(np.abs(h01), np.abs(h11)))
        # far above the few ulps surface_at's sums can round up
        table[j0 : j0 + top.shape[0], :, 0] = _round_up32(top + 1e-12 * (1.0 + size))
        # |gradient|^2 of triangle A (corners 00, 01, 11) and B (00, 11, 10), as surface_at computes them
        slope_a = ((h11 - h01) / cell) ** 2 + ((h01 - h00) / cell) ** 2
        slope_b = ((h10 - h00) / cell) ** 2 + ((h11 - h10) / cell) ** 2
        table[j0 : j0 + top.shape[0], :, 1] = _round_up32(np.sqrt(1.0 + np.maximum(slope_a, slope_b)) * (1.0 + 1e-12))
    return table


@njit(inline="always")
def clear_above(table, heights, x0, z0, cell, x, y, z, r):  # pragma: no cover - compiled
    """True when the sphere at (x, y, z) of radius r is inside the extent and surely clear of the
    surface: :func:`surface_at` would give a gap ``(y - s) n_y - r > 0``. False says nothing (look
    the surface up).

    With the :func:`clearance_table` of the cell under it: first ``y - r K > max(s)`` (``K`` the
    bound on ``1/n_y``), then ``y - s > r K`` with the height ``s`` computed exactly as
    :func:`surface_at` computes it (the same :func:`_locate` and :func:`_triangle`), but no normal (no
    square root, no division)."""
    inside, i, j, fu, fw = _locate(heights, x0, z0, cell, x, z)
    if not inside:
        return False
    reach = r * table[j, i, 1]
    if y - reach > table[j, i, 0]:
        return True
    s, _, _ = _triangle(heights, i, j, fu, fw)
    return y - s > reach


@njit
def _sample(heights, x0, z0, cell, xs, zs, h_out, n_out):  # pragma: no cover - compiled
    for k in range(xs.shape[0]):
        inside, h, nx, ny, nz = surface_at(heights, x0, z0, cell, xs[k], zs[k])
        if inside:
            h_out[k] = h
            n_out[k, 0] = nx
            n_out[k, 1] = ny
            n_out[k, 2] = nz
        else:
            h_out[k] = np.nan
            n_out[k, 0] = np.nan
            n_out[k, 1] = np.nan
            n_out[k, 2] = np.nan


class Terrain:
    """A heightfield terrain component; see the module docstring for the exact surface."""

    __slots__ = ("_clearance", "_heights", "cell", "friction", "georef", "inputs", "name", "nodata", "origin_lines",
                 "projection", "restitution", "source", "x0", "z0")

    def __init__(
        self,
        heights: np.ndarray,
        cell: float,
        x0: float = 0.0,
        z0: float = 0.0,
        *,
        restitution: float = 1.0,
        friction: float = 1.0,
        name: str = "terrain",
        source: str = "",
        georef: tuple[float, float] = (0.0, 0.0),
        nodata: np.ndarray | None = None,
        origin_lines: tuple[str, ...] = (),
        projection: bytes | None = None,
        inputs: tuple[Path, ...] = (),
    ) -> None:
        if not (cell > 0.0 and math.isfinite(cell)):
            raise ValueError(f"terrain cell size must be > 0, got {cell}")
        self._clearance: tuple[tuple[np.ndarray, float], np.ndarray] | None = None
        self.heights = heights  # (checked and frozen by the setter)
        #: grid spacing, m (square cells)
        self.cell = float(cell)
        #: world x and z of node (0, 0), m
        self.x0 = float(x0)
        self.z0 = float(z0)
        #: factors on the particles' coefficients: e = e_p * restitution, mu = mu_p * friction
        self.restitution = float(restitution)
        self.friction = float(friction)
        self.name = name
        #: where the heights came from (file path or procedural function), for messages
        self.source = source
        #: map coordinates of the world origin, m: easting = georef[0] + x, northing = georef[1] - z
        #: (north is -z). (0, 0) for terrains without a map (procedural, OBJ).
        self.georef = (float(georef[0]), float(georef[1]))
        #: (nz, nx) bool, True at nodes the DEM had as NODATA (their heights were filled in, for a
        #: continuous surface); maps written on this grid mark them NODATA. None: every node is data.
        self.nodata = None if nodata is None else np.asarray(nodata, dtype=np.bool_).copy()
        #: a DEM's header origin lines as its file writes them (:attr:`engine.dem.Dem.origin_lines`), written
        #: back into maps on this grid; () for terrains without a map
        self.origin_lines = tuple(origin_lines)
        #: a DEM's coordinate system (its ``.prj`` file's bytes), copied beside each map; None: none known
        self.projection = projection
        #: the files the heights were read from (a DEM and its ``.prj``, an OBJ mesh), which no output
        #: of a run may overwrite; () for a procedural terrain
        self.inputs = tuple(Path(p) for p in inputs)

    # -- the heights ----------------------------------------------------------------------------
    @property
    def heights(self) -> np.ndarray:
        """(nz, nx) node heights, m; row j is the line z = z0 + j cell. Read-only: the contact
        kernels skip particles by bounds made from these heights (:meth:`clearance`), and the
        renderer's mesh is made from them once, so a change in place would go unseen. To change
        the terrain, assign a new array: ``terrain.heights = new`` (a copy is kept, frozen)."""
        return self._heights

    @heights.setter
    def heights(self, value: np.ndarray) -> None:
        heights = np.array(value, dtype=np.float64, order="C", copy=True)
        if heights.ndim != 2 or heights.shape[0] < 2 or heights.shape[1] < 2:
            raise ValueError(f"terrain heights must be a 2-d grid of at least 2x2 nodes, got shape {heights.shape}")
        if not np.isfinite(heights).all():
            raise ValueError("terrain heights must all be finite")
        heights.flags.writeable = False
        old = getattr(self, "_heights", None)
        self._heights = heights
        self._clearance = None  # (made anew from these heights when first asked for)
        if old is not None and old.shape != heights.shape:
            self.nodata = None  # (the NODATA nodes were those of the old grid)

    def __setstate__(self, state: tuple) -> None:
        """Unpickling and ``copy`` restore the slots; the heights go through the setter, so a copy's
        heights are read-only too."""
        _, slots = state
        for name, value in slots.items():
            if name == "_heights":
                self.heights = value
            elif name != "_clearance":
                setattr(self, name, value)
        self._clearance = None

    # -- shape ----------------------------------------------------------------------------------
    @property
    def nx(self) -> int:
        """Nodes along x."""
        return self.heights.shape[1]

    @property
    def nz(self) -> int:
        """Nodes along z."""
        return self.heights.shape[0]

    @property
    def origin(self) -> tuple[float, float]:
        """World (x, z) of node (0, 0), m."""
        return self.x0, self.z0

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, z_min, z_max) of the surface, m."""
        return (
            self.x0,
            self.x0 + (self.nx - 1) * self.cell,
            self.z0,
            self.z0 + (self.nz - 1) * self.cell,
        )

    def clearance(self) -> np.ndarray:
        """:func:`clearance_table` of the heights, made on first use and kept: the heights are
        read-only, and assigning new ``heights`` or a new ``cell`` makes a new table."""
        # keyed by the heights array itself (held, so its id cannot be reused) and the cell
        cached = self._clearance
        if cached is None or cached[0][0] is not self._heights or cached[0][1] != self.cell:
            cached = self._clearance = ((self._heights, self.cell), clearance_table(self._heights, self.cell))
        return cached[1]

    def inside(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """True where (x, z) lies over the terrain (edges included)."""
        xmin, xmax, zmin, zmax = self.extent
        x = np.asarray(x, dtype=np.float64)
        z = np.asarray(z, dtype=np.float64)
        return (x >= xmin) & (x <= xmax) & (z >= zmin) & (z <= zmax)

    # -- queries (vectorised) -------------------------------------------------------------------
    def sample(self, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(height (n,), unit normal (n, 3)) of the surface above each (x, z); NaN outside the extent."""
        xs = np.ascontiguousarray(np.asarray(x, dtype=np.float64).ravel())
        zs = np.ascontiguousarray(np.asarray(z, dtype=np.float64).ravel())
        if xs.shape != zs.shape:
            raise ValueError(f"x and z must have the same size, got {xs.shape} and {zs.shape}")
        h = np.empty(xs.shape[0])
        n = np.empty((xs.shape[0], 3))
        _sample(self.heights, self.x0, self.z0, self.cell, xs, zs, h, n)
        return h, n

    def height_at(self, x: np.ndarray | float, z: np.ndarray | float) -> np.ndarray:
        """Surface height y(x, z), m, same shape as ``x``; NaN outside the extent."""
        shape = np.shape(x)
        h, _ = self.sample(x, z)
        return h.reshape(shape)

    def normal_at(self, x: np.ndarray | float, z: np.ndarray | float) -> np.ndarray:
        """Unit upward normal of the triangle above (x, z), shape ``(*x.shape, 3)``; NaN outside."""
        shape = np.shape(x)
        _, n = self.sample(x, z)
        return n.reshape((*shape, 3))

    # -- drawing --------------------------------------------------------------------------------
    def vertices(self) -> np.ndarray:
        """(nx*nz, 3) node positions, m; vertex j*nx + i is node (i, j)."""
        i = np.arange(self.nx, dtype=np.float64)
        j = np.arange(self.nz, dtype=np.float64)
        xs, zs = np.meshgrid(self.x0 + i * self.cell, self.z0 + j * self.cell)
        return np.stack([xs.ravel(), self.heights.ravel(), zs.ravel()], axis=1)

    def triangles(self) -> np.ndarray:
        """(2 (nx-1)(nz-1), 3) vertex indices, counter-clockwise from above; see the module docstring."""
        nx, nz = self.nx, self.nz
        i, j = np.meshgrid(np.arange(nx - 1), np.arange(nz - 1))
        v00 = (j * nx + i).ravel()
        v10 = v00 + 1
        v01 = v00 + nx
        v11 = v01 + 1
        tris = np.empty((v00.size * 2, 3), dtype=np.int64)
        tris[0::2] = np.stack([v00, v01, v11], axis=1)  # A: fw >= fu
        tris[1::2] = np.stack([v00, v11, v10], axis=1)  # B: fw < fu
        return tris

    def face_normals(self) -> np.ndarray:
        """(triangles, 3) unit normal of each triangle: the normal the collision uses."""
        v = self.vertices()
        t = self.triangles()
        n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def mesh(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(vertices (m, 3), vertex normals (m, 3), triangles (k, 3) int64) for drawing.

        The vertices and triangles are exactly the collision surface. The vertex
        normals are the area-weighted mean of the adjacent face normals, for
        smooth shading only; the physics uses :meth:`face_normals`.
        """
        v = self.vertices()
        t = self.triangles()
        area_n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])  # 2 * area * unit normal
        vn = np.zeros_like(v)
        for corner in range(3):
            np.add.at(vn, t[:, corner], area_n)
        vn /= np.linalg.norm(vn, axis=1, keepdims=True)
        return v, vn, t

    def __repr__(self) -> str:
        return (
            f"Terrain({self.name!r}, {self.nx}x{self.nz} nodes, cell={self.cell:g} m, "
            f"origin=({self.x0:g}, {self.z0:g}), source={self.source!r})"
        )
