"""Terrain from a Wavefront OBJ mesh, resampled onto a heightfield.

The mesh is read with pywavefront, from the file's vertex and face lines as
:mod:`engine.obj_lines` checks and hands them over. Its triangles are
projected straight down onto the x-z plane and *rasterised* onto a regular grid
of spacing ``cell`` covering the mesh's x-z bounding box (from its smallest x and
z; where the spans are not whole cells, the last row and column of nodes lie up
to a cell beyond the mesh, and continue its slope from the two nodes before
them): the height of each grid node is the highest triangle
above it (the top surface, the one a falling particle meets), by barycentric
interpolation. Nodes no triangle covers are filled from their neighbours like
NODATA cells of a DEM, and are NODATA for the flow maps as those are. The grid spans
the vertices the faces use (a loose vertex is no terrain). The mesh is y-up (y the
height, as everywhere in lawine) unless the terrain table says ``up = "z"`` (x east, y north,
z the height, as GIS tools write meshes). A landscape read the wrong side up stands on edge: it
folds over itself seen from above, or its faces are steep on the average (90 degrees less its
own slopes). So without ``up`` a mesh that does either (:func:`orientation_problem`) is refused,
saying which ``up`` to give; a given ``up`` is taken as it is (``up = "y"`` reads any mesh y-up
as it stands, its top surface: a closed solid, a cliff). A z-up slope steeper than 35 degrees that
does not fold reads y-up as a slope of 90 degrees less, which a y-up terrain may have: only ``up``
tells them apart, so give ``up = "z"`` for a z-up mesh.

The result is an ordinary :class:`components.terrain.Terrain`, and *that*
heightfield is what both the collision and the renderer use, so the drawn
surface is the physics surface (not the original OBJ triangles; choose ``cell``
near the mesh's edge length to keep its detail).

A file that is not a surface -- no faces, or faces whose x-z projection has no area (a wall, a
line) -- is an :class:`ObjTerrainError` naming the file; the vertex and face lines pywavefront would misread or
fail on without saying where (too few values, values that are no numbers or out of bounds, a face
corner that refers to no vertex defined before it: :mod:`engine.obj_lines`) are refused naming
the line. Only vertices and faces are read (no texture coordinates, normals or materials).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from engine.dem import MAX_CELLSIZE, MIN_CELLSIZE, fill_nodata
from engine.errors import LawineError
from engine.jit import njit
from engine.obj_lines import obj_statements
from engine.paths import unreadable

__all__ = ["MAX_NODES", "ObjCellError", "ObjTerrainError", "load_obj_mesh", "obj_heightfield", "rasterize",
           "too_many_nodes"]


class ObjTerrainError(LawineError):
    """An OBJ file that cannot be used as terrain; the message names the file."""


class ObjCellError(ObjTerrainError):
    """The grid cell does not suit the mesh (too coarse to sample it, or too fine for memory)."""


#: most nodes a terrain resampled from a mesh (or made by a height function) may have: 128 MB of heights
MAX_NODES = 16_000_000


def too_many_nodes(span_x: float, span_z: float, cell: float) -> tuple[float, float] | None:
    """The nodes along x and z (``span / cell + 1``) when a grid of ``cell`` over the spans would
    clearly pass :data:`MAX_NODES`, else None. Counted in Python floats (inf past the float range,
    no warning), so a tiny cell is refused before it becomes a 300-digit integer; the exact integer
    count is checked afterwards by the caller, against MAX_NODES itself."""
    ax = float(span_x) / float(cell) + 1.0
    az = float(span_z) / float(cell) + 1.0
    return (ax, az) if ax * az > 2.0 * MAX_NODES else None



def _reader(path: Path) -> type:
    """pywavefront's ``Wavefront`` reading :func:`engine.obj_lines.obj_statements` of ``path``
    (its vertices and faces, checked, nothing else) instead of the file itself."""
    import pywavefront
    from pywavefront.obj import ObjParser

    class Parser(ObjParser):
        def create_line_generator(self):  # type: ignore[override]
            yield from obj_statements(path, ObjTerrainError)

    class Reader(pywavefront.Wavefront):
        parser_cls = Parser

    return Reader


def load_obj_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (n, 3) float64, triangles (k, 3) int64) of an OBJ file, checked."""
    path = Path(path)
    problem = unreadable(path, "an OBJ file")
    if problem:
        raise ObjTerrainError(f"{path}: {problem}")
    # pywavefront logs every unknown statement as a warning; we check the result ourselves.
    logger = logging.getLogger("pywavefront")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        scene = _reader(path)(str(path), collect_faces=True, create_materials=True)
    except ObjTerrainError:  # (a line the reading refused)
        raise
    except IndexError:  # pywavefront's face parser indexes the vertex lists directly
        raise ObjTerrainError(f"{path}: a face corner references a vertex that does not exist") from None
    except Exception as err:  # pywavefront raises bare Exceptions, ValueError...
        raise ObjTerrainError(f"{path}: not a readable OBJ file: {type(err).__name__}: {err}") from None
    finally:
        logger.setLevel(level)
    # x y z of each vertex (a vertex may carry a colour or a weight after them, some and not others)
    verts = np.asarray([v[:3] for v in scene.vertices], dtype=np.float64).reshape(-1, 3)
    if verts.shape[0] == 0:
        raise ObjTerrainError(f"{path}: no vertices ('v' lines): not a surface")
    faces = [f for mesh in scene.mesh_list for f in mesh.faces]
    if not faces:
        raise ObjTerrainError(f"{path}: no faces ('f' lines): not a surface")
    tris = np.asarray(faces, dtype=np.int64)
    if tris.ndim != 2 or tris.shape[1] != 3:
        raise ObjTerrainError(f"{path}: faces are not triangles after triangulation")
    # (every coordinate finite and within the scene's bound, engine.schema.MAX_COORDINATE, and every
    # corner a vertex defined before it: obj_statements checked each line)
    return verts, tris


@njit
def rasterize(verts, tris, x0, z0, cell, nx, nz, out, covered):  # pragma: no cover - compiled
    """Highest triangle height above each grid node; ``covered`` marks nodes some triangle covers."""
    for t in range(tris.shape[0]):
        ax, ay, az = verts[tris[t, 0], 0], verts[tris[t, 0], 1], verts[tris[t, 0], 2]
        bx, by, bz = verts[tris[t, 1], 0], verts[tris[t, 1], 1], verts[tris[t, 1], 2]
        cx, cy, cz = verts[tris[t, 2], 0], verts[tris[t, 2], 1], verts[tris[t, 2], 2]
        # twice the signed x-z area; a wall (zero area from above) covers no node
        det = (bx - ax) * (cz - az) - (cx - ax) * (bz - az)
        if abs(det) < 1e-12 * cell * cell:
            continue
        i_lo = max(0, int(np.ceil((min(ax, bx, cx) - x0) / cell - 1e-9)))
        i_hi = min(nx - 1, int(np.floor((max(ax, bx, cx) - x0) / cell + 1e-9)))
        j_lo = max(0, int(np.ceil((min(az, bz, cz) - z0) / cell - 1e-9)))
        j_hi = min(nz - 1, int(np.floor((max(az, bz, cz) - z0) / cell + 1e-9)))
        for j in range(j_lo, j_hi + 1):
            pz = z0 + j * cell
            for i in range(i_lo, i_hi + 1):
                px = x0 + i * cell
                # barycentric coordinates of (px, pz) in the projected triangle
                l1 = ((px - ax) * (cz - az) - (cx - ax) * (pz - az)) / det
                l2 = ((bx - ax) * (pz - az) - (px - ax) * (bz - az)) / det
                l0 = 1.0 - l1 - l2
                eps = -1e-9
                if l0 >= eps and l1 >= eps and l2 >= eps:
                    y = l0 * ay + l1 * by + l2 * cy
                    if not covered[j, i] or y > out[j, i]:
                        out[j, i] = y
                        covered[j, i] = True


def _continue_slope(out: np.ndarray, covered: np.ndarray) -> None:
    """Fill the uncovered nodes of the last row of ``out`` (rows along its first axis) whose two rows
    before are covered: h[-1] = 2 h[-2] - h[-3], in place (views: the last column with ``.T``)."""
    fill = ~covered[-1] & covered[-2] & covered[-3]
    out[-1, fill] = 2.0 * out[-2, fill] - out[-3, fill]
    covered[-1, fill] = True


#: A mesh whose faces seen from above cover the ground under them this many times over, on the
#: average, folds over itself: no heightfield. (A heightfield covers it once, a little less where
#: the samples lie a little beyond the faces' edges; tests/physics/test_dem.py refuses a closed
#: solid, twice over its ground, and keeps double-sided planes and the shipped terrain.)
FOLDED = 1.25
#: A mesh whose faces' slopes, averaged weighted by their areas, are steeper than this (degrees
#: from level) looks stood on edge: a z-up landscape read y-up is 90 degrees less its own slope
STEEPEST_MEAN = 55.0
#: Most samples of the fine grid the fold is measured on (its spacing a quarter of the median edge)
FOLD_SAMPLES = 4_000_000


def median_edge(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    """The median length seen from above (in x-z, m) of the triangles' edges a-b, b-c, c-a (corner
    arrays (k, 3)), edges of no length left out."""
    edges = np.concatenate([np.hypot(*(p - q)[:, [0, 2]].T) for p, q in ((a, b), (b, c), (c, a))])
    return float(np.median(edges[edges > 0]))


def _unique_faces(verts: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """The faces, each once whatever its winding and whichever copies of its corners it uses (a
    double-sided export lists every face twice, sometimes on vertices of its own per side)."""
    _, welded = np.unique(verts, axis=0, return_inverse=True)  # one id per position
    corners = np.sort(welded.reshape(-1)[tris], axis=1).astype(np.int64)
    if welded.max(initial=0) < (1 << 21):  # three ids of 21 bits in one key
        keys = (corners[:, 0] << 42) | (corners[:, 1] << 21) | corners[:, 2]
        _, first = np.unique(keys, return_index=True)
    else:
        _, first = np.unique(corners, axis=0, return_index=True)
    return tris[np.sort(first)]


def orientation_problem(verts: np.ndarray, tris: np.ndarray) -> str | None:
    """Why a mesh read y-up does not look like a terrain the right side up, or None.

    Faces listed twice (a double-sided export) count once. *On edge*: the faces' slopes (degrees
    from level), averaged weighted by the faces' areas, are steeper than :data:`STEEPEST_MEAN`: a
    z-up landscape read y-up, whose slopes are 90 degrees less its own. *Folded*: the faces' area
    seen from above is more than :data:`FOLDED` times the ground they cover (sampled at a quarter of
    the median edge, at most :data:`FOLD_SAMPLES` samples): a landscape on edge, or a closed solid.
    A z-up slope steeper than 90 - STEEPEST_MEAN degrees that does not fold passes: read y-up it is
    a slope a y-up terrain may have, and only ``up`` tells them apart.
    """
    tris = _unique_faces(verts, tris)
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    normal = np.cross(b - a, c - a)  # twice each face's area, along its normal
    area2 = np.linalg.norm(normal, axis=1)
    keep = area2 > 0.0
    slope = np.degrees(np.arccos(np.clip(np.abs(normal[keep, 1]) / area2[keep], 0.0, 1.0)))
    mean_slope = float(np.average(slope, weights=area2[keep])) if keep.any() else 90.0
    if mean_slope > STEEPEST_MEAN:
        return (f"its faces are {mean_slope:.0f} degrees from level on the average, seen y-up: a landscape "
                "stood on edge")
    above = 0.5 * float(np.abs(normal[:, 1]).sum())
    step = median_edge(a, b, c) / 4.0
    used = verts[np.unique(tris)]
    x0, z0 = float(used[:, 0].min()), float(used[:, 2].min())
    width, depth = float(used[:, 0].max()) - x0, float(used[:, 2].max()) - z0
    samples = (width / step + 1.0) * (depth / step + 1.0)
    if samples > FOLD_SAMPLES:
        step *= math.sqrt(samples / FOLD_SAMPLES)
    nx, nz = int(width / step) + 2, int(depth / step) + 2
    covered = np.zeros((nz, nx), dtype=np.bool_)
    rasterize(verts, np.ascontiguousarray(tris), x0, z0, step, nx, nz, np.zeros((nz, nx)), covered)
    ground = float(covered.sum()) * step * step
    if ground > 0.0 and above > FOLDED * ground:
        return (f"it folds over itself seen from above: its faces cover {above:.4g} m^2 over {ground:.4g} m^2 "
                f"of ground ({above / ground:.2f} times)")
    return None


def obj_heightfield(path: str | Path, cell: float | None = None,
                    up: str | None = None) -> tuple[np.ndarray, float, float, float, np.ndarray]:
    """Resample an OBJ surface: (heights (nz, nx), cell, x0, z0, holes).

    ``up``: the mesh's up axis. ``"y"``, lawine's own; ``"z"``, a z-up mesh (x east, y north, z
    the height), turned y-up as ``(x, y, z) -> (x, z, -y)`` (north is -z in lawine, as for DEMs);
    None (not said): y, but a mesh that does not look y-up (:func:`orientation_problem`: it folds
    over itself seen from above, or its faces average steeper than :data:`STEEPEST_MEAN`) is
    refused, saying which ``up`` to give. A given ``up`` is taken as it is, unchecked.

    ``cell`` defaults to the median x-z edge length of the mesh. ``holes`` (nz, nx) bool: the nodes
    under no face (filled from their neighbours; the far row and column continuing the mesh's slope
    are not holes). The grid spans the vertices the faces use (a vertex no face uses is no terrain).
    """
    verts, tris = load_obj_mesh(path)
    if up == "z":
        verts = np.stack([verts[:, 0], verts[:, 2], -verts[:, 1]], axis=1)
    used = verts[np.unique(tris)]  # (a loose vertex, a line's or a point's, would stretch the grid)
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    area2 = np.abs((b[:, 0] - a[:, 0]) * (c[:, 2] - a[:, 2]) - (c[:, 0] - a[:, 0]) * (b[:, 2] - a[:, 2]))
    hint = " (a z-up mesh? give up = \"z\")" if up is None else ""
    if not (area2 > 0).any():
        raise ObjTerrainError(f"{path}: every face is vertical or degenerate seen from above: not a terrain "
                              f"surface{hint}")
    problem = orientation_problem(verts, tris) if up is None else None
    if problem:
        raise ObjTerrainError(f"{path}: the mesh does not look y-up: {problem}; give up = \"z\" if it is z-up, "
                              "or up = \"y\" to read it y-up as it stands (its top surface)")
    given = cell is not None
    if cell is None:
        cell = median_edge(a, b, c)
        if not MIN_CELLSIZE <= cell <= MAX_CELLSIZE:  # (the bounds a cell written in the scene has, and a DEM's)
            raise ObjCellError(f"{path}: the default cell (the median edge) {cell:.10g} m is outside "
                               f"[{MIN_CELLSIZE:g}, {MAX_CELLSIZE:g}] m: check the file's units, or give cell")
    x0, z0 = float(used[:, 0].min()), float(used[:, 2].min())
    x1, z1 = float(used[:, 0].max()), float(used[:, 2].max())
    # (what the errors call the cell: the user's, or the default they never wrote)
    which = f"cell {cell:.10g} m" if given else f"the default cell (the median edge) {cell:.10g} m"
    width, depth = x1 - x0, z1 - z0  # the mesh's extent, m
    far_too_many = too_many_nodes(width, depth, cell)
    if far_too_many:
        ax, az = far_too_many
        raise ObjCellError(f"{path}: {which} makes {ax:.3g} x {az:.3g} nodes, more than {MAX_NODES:,}: "
                           "choose a larger cell")
    # enough nodes to reach the far edges: the last row and column may lie up to a cell beyond the
    # mesh (those nodes, under no face, are filled from their neighbours like the mesh's holes)
    nx = int(np.ceil(width / cell - 1e-9)) + 1
    nz = int(np.ceil(depth / cell - 1e-9)) + 1
    if nx < 2 or nz < 2 or width < cell or depth < cell:
        # (the grid's last row and column may reach up to a cell past the mesh, filled from inside it:
        # with a cell wider than the mesh that fill would be most of the terrain)
        raise ObjCellError(f"{path}: the surface ({width:.10g} x {depth:.10g} m) is narrower than {which}: "
                           "set a smaller cell")
    if nx * nz > MAX_NODES:
        raise ObjCellError(f"{path}: {nx}x{nz} nodes at {which} is more than {MAX_NODES:,}: "
                           "choose a larger cell")
    out = np.zeros((nz, nx))
    covered = np.zeros((nz, nx), dtype=np.bool_)
    rasterize(verts, np.ascontiguousarray(tris), x0, z0, float(cell), nx, nz, out, covered)
    # the last column and row, where they lie beyond the mesh, continue its slope from the two nodes
    # before them (exact for a plane), so the strip of mesh before them is not drawn flat
    if x0 + (nx - 1) * cell > x1 and nx >= 3:
        _continue_slope(out.T, covered.T)
    if z0 + (nz - 1) * cell > z1 and nz >= 3:
        _continue_slope(out, covered)
    if not covered.any():
        raise ObjCellError(f"{path}: no grid node lies under a face at {which}: choose a smaller cell")
    if not covered.all():
        out = fill_nodata(out, covered)
    return out, float(cell), x0, z0, ~covered
