"""The ``terrain`` entity table: a heightfield from a DEM, an OBJ mesh or a height function.

::

    [[entities]]
    name = "ground"
    [entities.terrain]
    file = "resources/slope.asc"   # ESRI ASCII grid (.asc) or Wavefront mesh (.obj) ...
    # function = "slope"           # ... or a procedural function: flat, incline, slope
    # size = [64.0, 64.0]          # m, extent in x and z (functions only)
    # cell = 0.5                   # m, grid spacing (functions and .obj; a DEM has its own)
    # angle = 30.0                 # degrees, incline/slope, falling towards +x
    # bumpiness = 0.3              # m, slope: bumps within +-bumpiness
    # wavelength = 8.0             # m, slope: bump wavelength
    # height = 0.0                 # m, functions: height at x = 0
    # seed = 0                     # slope: seed of the bumps
    # up = "z"                     # OBJ: a z-up mesh (x east, y north, z up); y-up by default
    anchor = "center"              # DEM: "center" puts the grid's centre at x = z = 0, "file" keeps map coordinates
    offset = [0.0, 0.0, 0.0]       # m, added to the whole terrain after anchoring
    restitution = 1.0              # factor on the particles' e (e = e_p * this), in [0, 1]
    friction = 1.0                 # factor on the particles' mu (mu = mu_p * this), >= 0

Functions are centred: the grid spans ``[-size/2, size/2]`` in x and z before
``offset``. Exactly one of ``file`` and ``function`` must be given. Problems
with the file (missing, broken header, all NODATA, an OBJ that is not a
surface) are reported with the file and line, at the key ``...terrain.file``.

The entity gets a :class:`components.terrain.Terrain`; the first terrain of a
scene is also ``scene.resources["terrain"]`` (emitters place particles on it).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from engine.dem import MAX_CELLSIZE, MIN_CELLSIZE
from engine.entities import EntityBuild, entity_table
from engine.errors import LawineError
from engine.heightfields import FUNCTIONS
from engine.obj_terrain import MAX_NODES, too_many_nodes
from engine.schema import COORDINATE, MAX_COORDINATE, Choice, Context, Field, Float, Int, Str, Vec

if TYPE_CHECKING:
    from engine.scene import Scene

SCHEMA = {
    "file": Field(Str(), default=None, doc="ESRI ASCII grid (.asc) or OBJ mesh (.obj), relative to the scene"),
    "function": Field(Choice(tuple(FUNCTIONS)), default=None, doc="procedural height function"),
    "size": Field(Vec(2, Float(gt=0.0, le=1e6)), default=None, doc="extent in x and z (functions)", unit="m"),
    "cell": Field(Float(ge=MIN_CELLSIZE, le=MAX_CELLSIZE), default=None, doc="grid spacing (functions, OBJ)", unit="m"),
    # (the function keys default to None here, so that a key given where it means nothing is found:
    # their defaults are FUNCTION_DEFAULTS)
    "angle": Field(Float(gt=-89.0, lt=89.0), default=None, doc="incline/slope angle, falling towards +x (30)",
                   unit="deg"),
    "bumpiness": Field(Float(ge=0.0, le=1e6), default=None, doc="slope bump amplitude (0)", unit="m"),
    "wavelength": Field(Float(ge=MIN_CELLSIZE, le=1e9), default=None,
                        doc="slope bump wavelength (8; at least 2.8 cells)", unit="m"),
    "height": Field(COORDINATE, default=None, doc="function height at x = 0 (0)", unit="m"),
    "seed": Field(Int(ge=0), default=None, doc="seed of the slope's bumps (0)"),
    "anchor": Field(
        Choice(("center", "file")), default=None,
        doc="DEM placement: grid centre at 0 (center, the default), or map coordinates (file); .asc only",
    ),
    "up": Field(Choice(("y", "z")), default=None,
                doc="OBJ: the mesh's up axis, y (the default, as lawine) or z (x east, y north, z up); .obj only"),
    "offset": Field(Vec(3, COORDINATE), default=None, doc="translation added to the terrain", unit="m"),
    "restitution": Field(Float(ge=0.0, le=1.0), default=1.0, doc="factor on particle restitution"),
    "friction": Field(Float(ge=0.0), default=1.0, doc="factor on particle friction"),
}


#: the keys each height function reads, and their defaults
FUNCTION_DEFAULTS: dict[str, dict[str, Any]] = {
    "flat": {"height": 0.0},
    "incline": {"angle": 30.0, "height": 0.0},
    "slope": {"angle": 30.0, "bumpiness": 0.0, "wavelength": 8.0, "seed": 0, "height": 0.0},
}
FUNCTION_KEYS = tuple(dict.fromkeys(key for keys in FUNCTION_DEFAULTS.values() for key in keys))
#: the shortest bump wavelength, in cells: the bumps' wavenumbers reach 1.4 times the nominal one, and
#: a wave needs two cells at least to be drawn (and felt) as a wave on the grid rather than as noise
MIN_WAVELENGTH_CELLS = 2.0 * 1.4


def _function_keys(values: dict[str, Any], ctx: Context, key: str) -> dict[str, Any] | None:
    """The function's own keys with their defaults filled in; a key it does not read is a problem."""
    function = values["function"]
    own = FUNCTION_DEFAULTS[function]
    users = {k: [f for f, keys in FUNCTION_DEFAULTS.items() if k in keys] for k in FUNCTION_KEYS}
    stray = [k for k in FUNCTION_KEYS if values[k] is not None and k not in own]
    for k in stray:
        ctx.problem(f"{key}.{k}", f"{k} is for function {' or '.join(map(repr, users[k]))}, not {function!r}: "
                    "remove it")
    if stray:
        return None
    return {k: values[k] if values[k] is not None else default for k, default in own.items()}


def _from_function(values: dict[str, Any], ctx: Context, key: str) -> tuple[np.ndarray, float, float, float] | None:
    size = values["size"] if values["size"] is not None else np.array([64.0, 64.0])
    cell = values["cell"] if values["cell"] is not None else 0.5
    shape = _function_keys(values, ctx, key)
    if shape is None:
        return None
    noise = "wavelength" in shape and shape["bumpiness"] > 0.0 and shape["wavelength"] < MIN_WAVELENGTH_CELLS * cell
    if noise:  # (the grid's own problems below are said too)
        shortest = MIN_WAVELENGTH_CELLS * cell
        ctx.problem(f"{key}.wavelength", f"bumps of wavelength {shape['wavelength']:g} m on a grid of cell {cell:g} m "
                    f"would be noise: give at least {MIN_WAVELENGTH_CELLS:g} cells ({shortest:g} m), or a smaller cell")
    far_too_many = too_many_nodes(size[0], size[1], cell)
    if far_too_many:
        ax, az = far_too_many
        ctx.problem(f"{key}.cell", f"cell {cell:g} m over the size {size.tolist()} m makes "
                    f"{ax:.3g} x {az:.3g} nodes, more than {MAX_NODES:,}: choose a larger cell")
        return None
    nx = round(size[0] / cell) + 1
    nz = round(size[1] / cell) + 1
    cells = size / cell
    if nx >= 2 and nz >= 2 and not np.allclose(cells, np.round(cells), rtol=1e-9, atol=1e-6):
        # (rounded, the extent would not be the size asked for: 1 m at cell 0.3 m is 0.9 m)
        ctx.problem(f"{key}.size", f"the size {size.tolist()} m is not a whole number of cells of {cell:g} m "
                    f"({cells[0]:.4g} x {cells[1]:.4g}): give a cell that divides it")
        return None
    if nx < 2 or nz < 2:
        ctx.problem(f"{key}.cell", f"cell {cell:g} m is larger than the size {size.tolist()}: need at least 2x2 nodes")
        return None
    if nx * nz > MAX_NODES:
        ctx.problem(f"{key}.cell", f"{nx}x{nz} nodes is more than {MAX_NODES:,}: choose a larger cell")
        return None
    if noise:
        return None
    x0 = -0.5 * (nx - 1) * cell
    z0 = -0.5 * (nz - 1) * cell
    xs, zs = np.meshgrid(x0 + cell * np.arange(nx), z0 + cell * np.arange(nz))
    func = FUNCTIONS[values["function"]]
    heights = func(xs, zs, **shape)
    return np.asarray(heights, dtype=np.float64), cell, x0, z0


def _from_file(values: dict[str, Any], ctx: Context, key: str) -> tuple[Any, ...] | None:
    path = ctx.resolve_path(values["file"])
    suffix = path.suffix.lower()
    try:
        if suffix == ".asc":
            from engine.dem import read_dem

            dem = read_dem(path)
            nrows, ncols = dem.shape
            if values["anchor"] == "file":  # (None: the default, "center")
                # world x = easting, z = -northing (north is -z)
                x0, z0 = dem.east0, -dem.north0
            else:
                x0, z0 = -0.5 * (ncols - 1) * dem.cellsize, -0.5 * (nrows - 1) * dem.cellsize
            return (dem.heights, dem.cellsize, x0, z0, (dem.east0, dem.north0), dem.nodata,
                    (dem.origin_lines, dem.projection, (path, dem.projection_file) if dem.projection_file else (path,)))
        if suffix == ".obj":
            from engine.obj_terrain import ObjCellError, obj_heightfield

            try:
                heights, cell, x0, z0, holes = obj_heightfield(path, values["cell"], values["up"])
                # (nodes under no face are NODATA for the maps, as a DEM's are; no map coordinates)
                return heights, cell, x0, z0, None, holes if holes.any() else None, ((), None, (path,))
            except ObjCellError as err:  # the cell given does not suit the mesh: say so at .cell
                ctx.problem(f"{key}.cell" if values["cell"] is not None else f"{key}.file", str(err))
                return None
    except LawineError as err:
        ctx.problem(f"{key}.file", str(err))
        return None
    ctx.problem(f"{key}.file", f"{path}: unknown terrain file type {suffix!r} (expected .asc or .obj)")
    return None


#: a terrain with more than this share of its nodes filled in (a DEM's NODATA, nodes under no face of an
#: OBJ mesh) is warned of
MOSTLY_FILLED = 0.5


@entity_table("terrain", SCHEMA, "a heightfield terrain from a DEM, an OBJ mesh or a height function")
def build_terrain(values: dict[str, Any], ctx: Context, key: str, scene: Scene, build: EntityBuild) -> None:
    from components.terrain import Terrain

    has_file, has_function = values.get("file") is not None, values.get("function") is not None
    if has_file == has_function:
        if "file" in values and "function" in values:  # both valid but both or neither given
            ctx.problem(key, "give exactly one of file and function")
        return
    # keys of the other kind of terrain: every one is said (then nothing is built)
    misplaced = len(ctx.problems)
    if has_file and values["size"] is not None:
        ctx.problem(f"{key}.size", "size is for functions; a file has its own extent")
    if has_file:
        for k in FUNCTION_KEYS:
            if values[k] is not None:
                ctx.problem(f"{key}.{k}", f"{k} is for function terrains; a file has its own heights (move it "
                            "with offset)")
        suffix = Path(values["file"]).suffix.lower()
        if suffix == ".asc" and values["cell"] is not None:
            ctx.problem(f"{key}.cell", "a DEM has its own cellsize; remove cell")
        if suffix == ".asc" and values["up"] is not None:
            ctx.problem(f"{key}.up", "up is for OBJ meshes; a DEM's heights are its values")
        if suffix == ".obj" and values["anchor"] is not None:
            ctx.problem(f"{key}.anchor", "anchor is for DEMs (.asc); an OBJ mesh keeps its own coordinates "
                        "(move it with offset)")
    if has_function and values["up"] is not None:
        ctx.problem(f"{key}.up", "up is for OBJ meshes; a function's heights are y")
    if has_function and values["anchor"] is not None:
        ctx.problem(f"{key}.anchor", "anchor is for DEMs (.asc); a function terrain is centred at x = z = 0 "
                    "(move it with offset)")
    if len(ctx.problems) > misplaced:
        if has_function:
            _function_keys(values, ctx, key)  # (and a key of another function's: said in the same go)
        return
    grid = _from_file(values, ctx, key) if has_file else _from_function(values, ctx, key)
    if grid is None:
        return
    heights, cell, x0, z0, *from_map = grid
    map_node0, nodata, (origin_lines, projection, inputs) = from_map if from_map else (None, None, ((), None, ()))
    offset = values["offset"] if values["offset"] is not None else np.zeros(3)
    x0, z0 = x0 + offset[0], z0 + offset[2]
    # georef: map coordinates of the world origin, so that node 0 at world (x0, z0) lies at the
    # file's (east0, north0): easting = E + x, northing = N - z.
    georef = (map_node0[0] - x0, map_node0[1] + z0) if map_node0 else (0.0, 0.0)
    with np.errstate(over="ignore", invalid="ignore"):
        lifted = heights + offset[1]
    if not np.isfinite(lifted).all():  # (heights near the float range: bumps or an offset pushed them past)
        ctx.problem(f"{key}.offset" if values["offset"] is not None else key,
                    "the terrain's heights leave the float range")
        return
    highest = float(np.abs(lifted).max())
    if highest > MAX_COORDINATE:  # (as a DEM's or an OBJ's heights are bounded: a function's and an offset's too)
        # said at the offset only when the heights without it were within the bound
        by_offset = values["offset"] is not None and float(np.abs(heights).max()) <= MAX_COORDINATE
        ctx.problem(f"{key}.offset" if by_offset else key,
                    f"the terrain's heights reach {highest:.6g} m, beyond {MAX_COORDINATE:g} m: not a terrain")
        return
    terrain = Terrain(
        lifted,
        cell,
        x0,
        z0,
        restitution=values["restitution"],
        friction=values["friction"],
        name=build.name,
        source=values["file"] if has_file else f"function {values['function']}",
        georef=georef,
        nodata=nodata,
        origin_lines=origin_lines,
        projection=projection,
        inputs=inputs,
    )
    if nodata is not None and nodata.mean() > MOSTLY_FILLED:
        # (two small patches far apart make a large grid that is nearly all fill: likely not meant)
        dem = Path(values["file"]).suffix.lower() == ".asc"
        where = "have data" if dem else "lie under a face of the mesh"
        scene.report_warning(f"{key}.file", f"{values['file']}: only {int((~nodata).sum()):,} of the grid's "
                                            f"{nodata.size:,} nodes {where}; the rest are filled from their "
                                            "neighbours (NODATA in the maps): is that the surface meant?")
    build.components.append(terrain)
    scene.resources.setdefault("terrain", terrain)
