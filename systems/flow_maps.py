"""Flow maps: what an avalanche modeller wants from a run -- deposit, peak depth, speed, pressure, runout.

On the terrain's own grid (one map cell per heightfield node, ``cell`` metres
square, centred on the node, like the cells of the DEM it came from; with several
terrains, the one ``terrain`` names, by default the first the scene lists: the others
are not mapped, and snow over them, outside the mapped grid, counts in none of the maps; only
particle blocks with a Collider are mapped: a ``collide = false`` block, which the terrain does not
hold either, counts nowhere) the system
records, every ``every`` steps:

``max_flow_depth`` (m)
    the largest depth of *moving* snow seen in the cell: the volume of the
    moving particles in it, spread over the cell and divided by the packing
    fraction phi of granular snow:  d = sum(4/3 pi r^3) / (cell^2 phi).
``max_speed`` (m/s)
    the largest flow speed seen in the cell: the speed of the moving snow's centre of
    mass there, U = |sum m v| / sum m (the bulk velocity, as depth-averaged models
    report it: one stray fast particle among slow ones does not make the cell fast).
``max_pressure`` (kPa)
    the largest dynamic pressure p = rho_flow U^2 / 1000, with the flow's bulk
    density rho_flow = phi * (particle density): the quantity hazard zoning
    uses (e.g. the Swiss 30 kPa limit of the red zone). A particle's density is
    that of the snow it is made of (a clump: 300-500 kg/m^3 for dense avalanche
    snow); a packing of them has phi times that.

and at the end (:meth:`FlowMaps.maps`):

``deposit_depth`` (m)
    the depth of all snow in the cell at that moment, moving or not, by the
    same volume formula.

The snow is every colliding particle block, or the blocks ``blocks`` names (name them when
boulders or scenery collide too: a boulder settling onto the ground moves, and would count as
flowing snow where it lies). The peaks take in the state at the end of the run too (not only every
``every`` steps). A particle counts as moving when |v| > ``moving_speed``. The *runout* summary
(:meth:`FlowMaps.runout`) takes the ground under the highest particle of the released snow as the
start (a particle is released once a record sees it farther than its radius from where it was
first seen, and counts from there: a boulder lying higher that stays put, or only settles, is not
the start; while nothing has moved, the highest particle seen) and the affected cell (peak flow
depth above ``min_depth``) farthest from it horizontally as the tip; the travel angle ("alpha angle" of avalanche
statistics) is ``atan(drop / horizontal distance)`` between the two, ground to ground. The reach is
that straight line, not the length along a curved path, and it takes spreading sideways as much
as running out: before the snow has left its release zone, it is the zone's diagonal from its
highest corner.

``runout.json`` holds: ``start``, ``tip`` ([x, y, z] in the scene's coordinates, m:
x east, y up, z south, after the terrain's ``anchor`` and ``offset``), ``start_map``, ``tip_map``
(the same points as [easting, northing] on the DEM's map, m: georef_east + x and georef_north - z,
see :attr:`components.terrain.Terrain.georef`; for a terrain without a map, x and -z), ``reach_m`` (horizontal start-tip
distance), ``drop_m``, ``alpha_deg`` (null when nothing was affected),
``affected_area_m2`` (cells whose peak flow depth passed ``min_depth``),
``deposit_volume_m3`` (deposit depth summed over the cells: the particles' volume
over the packing), ``max_speed_m_s``, ``max_flow_depth_m``, ``max_pressure_kpa``,
``scene``, ``t`` (s, the time the run reached), ``cell_m``, ``packing``,
``left_extent`` (particles the terrain killed for leaving its extent: when not 0, the flow
was cut off at the edge, so the reach is at least, and the alpha angle at most, what is
given), ``off_map_particles`` and ``off_map_volume_m3`` (the particles alive at the end whose
cell is off the mapped grid, or a node the DEM had as NODATA, and their volume over the packing
as in ``deposit_volume_m3``: snow in none of the maps, as with the terrain system's
``outside = "ignore"``, which lets particles fly on past the extent, with a DEM clipped by
NODATA, or over another terrain, outside the mapped grid; when not 0, the reach and the deposit
volume are lower bounds, and ``deposit_volume_m3 + off_map_volume_m3`` is all the colliding snow
still there; particles with a non-finite position or velocity, in a failed run, are in neither, and a
peak that overflows float64 is left out of its map: no grid holds inf, and runout.json is strict
JSON, a value it cannot hold written as null), and
``sample_travel_m`` (the farthest the fastest particle moved between two records, its speed at a
record times ``every`` steps: the peaks are sampled at the records, so where this exceeds a cell, a
fast particle may skip cells on its path and the peak maps and the affected area have gaps; lower
``every``), ``interrupted`` / ``failed`` (true / the error line, when the run stopped early:
the maps then show part of the run), ``start_on_ground`` (false when the start lies off
the mapped terrain or over one of its NODATA nodes: then its y is the particle's centre). Nodes the DEM had as NODATA
are NODATA (-9999) in the grids, blank in the picture, and count for none of the summary's
figures.

Binning is a numba kernel over the particle arrays: no per-particle Python.
``lawine run --maps DIR`` writes the maps as ESRI ASCII grids with the
terrain's georeference (a DEM's header origin lines as its file has them, and its ``.prj``
file, the coordinate system, beside each grid as ``<map>.prj``; an earlier run's ``.prj`` files
are removed when this DEM has none), the summary as ``runout.json`` and, with matplotlib, a
picture of all four as ``maps.png``; without matplotlib, a ``maps.png`` an earlier run left in
``DIR`` is removed with the writing of the new set (it would show another run), and the command
says so. It warns, one line each, when ``left_extent`` or ``off_map_particles`` is not 0, and
when ``sample_travel_m`` is more than a cell.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import esper
import numpy as np

from components.particles import Collider, Transform
from engine.jit import njit
from engine.schema import Field, Float, Int, Str, StrList
from engine.system import System
from systems.terrain import LEFT_TERRAIN

__all__ = ["MAP_NAMES", "NODATA", "FlowMaps", "bin_particles"]

#: The maps' NODATA value, at nodes the DEM had none (every map value is >= 0).
NODATA = -9999.0
#: the maps, in the order :meth:`FlowMaps.maps` gives them (each written as NAME.asc)
MAP_NAMES = ("deposit_depth", "max_flow_depth", "max_speed", "max_pressure")


def picture_problem() -> str | None:
    """Why the maps picture cannot be drawn here, in a few words; None when it can. matplotlib is
    optional: missing, or installed but failing to import (a broken install), the grids and
    runout.json are written without the picture."""
    import importlib.util

    if importlib.util.find_spec("matplotlib") is None:
        return "no matplotlib"
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot  # (what render_maps draws with)
    except Exception as err:  # (anything a broken install raises: the maps are still written)
        return f"matplotlib does not import: {type(err).__name__}: {err}"
    return None


@njit
def bin_particles(pos, vel, radius, mass, x0, z0, cell, moving_speed, volume, moving_volume, moving_mass,
                  moving_momentum):  # pragma: no cover - compiled
    """Add each particle's volume (m^3) and mass (kg) to the map cell of its nearest node.

    volume: all particles; moving_volume / moving_mass / moving_momentum (kg m/s, (nz, nx, 3)): particles
    with |v| > moving_speed. Particles outside the grid, or not finite (a run the guard stopped), are
    skipped.
    """
    nz, nx = volume.shape
    for p in range(pos.shape[0]):
        if not (math.isfinite(pos[p, 0]) and math.isfinite(pos[p, 2])):
            continue  # (a NaN node index would be whatever the processor makes of it)
        if not (math.isfinite(vel[p, 0]) and math.isfinite(vel[p, 1]) and math.isfinite(vel[p, 2])):
            continue  # (a run that failed: its last state is the guard's to report, not a peak)
        i = math.floor((pos[p, 0] - x0) / cell + 0.5)
        j = math.floor((pos[p, 2] - z0) / cell + 0.5)
        if i < 0 or j < 0 or i >= nx or j >= nz:
            continue
        r = radius[p]
        v = 4.0 / 3.0 * math.pi * r * r * r
        volume[j, i] += v
        speed = math.sqrt(vel[p, 0] ** 2 + vel[p, 1] ** 2 + vel[p, 2] ** 2)
        if speed > moving_speed:
            moving_volume[j, i] += v
            moving_mass[j, i] += mass[p]
            for d in range(3):
                moving_momentum[j, i, d] += mass[p] * vel[p, d]


@njit
def fold_peaks(moving_volume, moving_mass, moving_momentum, cell_area, packing, max_flow_depth, max_speed,
               max_pressure):  # pragma: no cover - compiled
    """Fold one record into the peak maps, cell by cell (only cells with moving snow change):
    depth = V / (cell^2 phi); U = |sum m v| / sum m; p = (phi m / V) U^2 / 1000, kPa. A value that
    overflows float64 (a run blowing up: finite speeds of 1e160 m/s square to inf) is left out of
    its map, as non-finite state is, so no grid or summary holds inf."""
    nz, nx = moving_mass.shape
    for j in range(nz):
        for i in range(nx):
            m = moving_mass[j, i]
            if m <= 0.0:
                continue
            vol = moving_volume[j, i]
            depth = vol / (cell_area * packing)
            p0 = moving_momentum[j, i, 0]
            p1 = moving_momentum[j, i, 1]
            p2 = moving_momentum[j, i, 2]
            # |p| scaled by its largest component, so its square does not overflow before the root
            big = max(abs(p0), abs(p1), abs(p2))
            u = big / m * math.sqrt((p0 / big) ** 2 + (p1 / big) ** 2 + (p2 / big) ** 2) if big > 0.0 else 0.0
            pressure = packing * m / vol * u * u * 1e-3
            if depth > max_flow_depth[j, i] and math.isfinite(depth):
                max_flow_depth[j, i] = depth
            if u > max_speed[j, i] and math.isfinite(u):
                max_speed[j, i] = u
            if pressure > max_pressure[j, i] and math.isfinite(pressure):
                max_pressure[j, i] = pressure


def _dem_origin(terrain, xll: float, yll: float) -> tuple[str, ...]:
    """The terrain's DEM header origin lines (``xllcorner``/``xllcenter`` and the y pair, as its file
    writes them), when they give the lower-left corner the maps are on (``xll``, ``yll``, m, to well
    under a millimetre: the same cells); () otherwise, and for a terrain without a DEM. Written back as
    they are, the maps' georeference is the DEM's to the byte, where the corner recomputed through the
    world frame carries rounding (1200000.2999999998 for 1200000.3)."""
    lines = tuple(getattr(terrain, "origin_lines", ()))
    if len(lines) != 2:
        return ()
    half = 0.5 * terrain.cell
    for line, corner in zip(lines, (xll, yll), strict=True):
        key, value = line.split()
        at = float(value) - (half if key.endswith("center") else 0.0)
        if abs(at - corner) > 1e-6 * max(1.0, terrain.cell):
            return ()
    return lines


def _json_safe(value: Any) -> Any:
    """``value`` with every non-finite float (nested in dicts and lists) as None: JSON has no inf or NaN
    (Python writes ``Infinity``, which other readers refuse)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


class FlowMaps(System):
    """Peak flow depth, speed and pressure per terrain cell, the final deposit, and the runout."""

    name = "flow_maps"
    stage = "post"
    unique = True
    query = (Transform, Collider)
    params = {
        "every": Field(Int(ge=1, le=100_000), default=5, doc="record every N steps"),
        "packing": Field(Float(gt=0.0, le=1.0), default=0.6, doc="packing fraction phi of deposited snow"),
        "moving_speed": Field(Float(ge=0.0), default=0.1, doc="speed above which a particle counts as flowing",
                              unit="m/s"),
        "min_depth": Field(Float(ge=0.0), default=0.01, doc="peak flow depth that marks a cell as affected",
                           unit="m"),
        "terrain": Field(Str(), default=None, doc="the terrain entity to map (default: the first terrain listed)"),
        "blocks": Field(StrList(), default=None,
                        doc="the particle blocks (entity names) that are snow, mapped and measured "
                            "(default: every colliding block; name them when boulders or scenery collide too)"),
    }

    every: int
    packing: float
    moving_speed: float
    min_depth: float
    terrain: Any  # the entity's name as given (None: the first), then the Terrain mapped
    blocks: tuple[str, ...] | None

    def setup(self) -> None:
        from components.terrain import Terrain

        terrains = esper.get_component(Terrain)
        if not terrains:
            self.problem("", "flow maps need a terrain entity to map onto")
            return
        if self.terrain is None:
            self.terrain = terrains[0][1]
        else:
            named = self.scene.entities.get(self.terrain)
            found = esper.try_component(named, Terrain) if named is not None else None
            if found is None:
                listed = [n for n, e in self.scene.entities.items() if esper.has_component(e, Terrain)]
                self.problem("terrain", f"no terrain entity named {self.terrain!r} (the terrains: {', '.join(listed)})")
                return
            self.terrain = found
        if self.blocks is not None and not self.blocks:
            self.problem("blocks", "names no block: leave it out to map every colliding block")
            return
        if self.blocks is not None:
            colliding = [tr.block.name for _, (tr, _col) in self.matches()]
            unknown = [name for name in self.blocks if name not in colliding]
            if unknown:
                self.problem("blocks", f"no colliding particle block named {', '.join(map(repr, unknown))} (the "
                             f"colliding blocks: {', '.join(colliding) or 'none'})")
                return
        shape = self.terrain.heights.shape
        self.max_flow_depth = np.zeros(shape)
        self.max_speed = np.zeros(shape)
        self.max_pressure = np.zeros(shape)
        self._volume = np.zeros(shape)
        self._moving_volume = np.zeros(shape)
        self._moving_mass = np.zeros(shape)
        self._moving_momentum = np.zeros((*shape, 3))
        self._substep = 0
        self._recorded_at = -1  # the substep of the last record
        #: the runout summary :meth:`write` wrote last ({} before)
        self.runout_written: dict[str, Any] = {}
        #: files of an earlier run that :meth:`write` removed last (a maps.png it could not draw anew)
        self.removed: list[Path] = []
        # the released snow, by particle id (sorted): where each particle was first seen, and whether
        # a record has seen it farther than its radius from there since (_observe)
        self._seen_ids = np.zeros(0, dtype=np.int64)
        self._seen_at = np.zeros((0, 3))
        self._released = np.zeros(0, dtype=np.bool_)
        self._highest_seen: np.ndarray | None = None  # the highest particle seen (while none was released)
        #: the farthest the fastest particle moved between two records, estimated at each record as
        #: its speed times the time between records, m
        self.sample_travel = 0.0
        #: the runout's start, (3,) m: where the highest particle of the released snow was first seen
        #: (or, while none has moved, the highest particle seen); None without particles
        self.start: np.ndarray | None = None
        self._observe()

    def _observe(self) -> None:
        """Bring the start up to the present state (see the module docstring): a particle is part of
        the released snow once a record sees it farther than its own radius from where it was first
        seen (at setup, or the record after it was spawned), and counts from there. So a boulder or a
        block of scenery that stays where it lies (settling onto the ground included) cannot be the
        start, however high it lies, and a release zone is measured from where its top was before it
        slid."""
        ids, at, radius = [], [], []
        fastest = 0.0  # the largest |v|^2 now, m^2/s^2
        for b in self._snow():
            n = b.count
            if n:
                v = b.velocity[:n]
                ids.append(b.id[:n])
                at.append(b.position[:n])
                radius.append(b.radius[:n])
                with np.errstate(invalid="ignore", over="ignore"):
                    speed2 = np.einsum("ij,ij->i", v, v)
                    fastest = max(fastest, float(speed2.max(initial=0.0, where=np.isfinite(speed2))))
        # how far the fastest particle moves between two records, m (the peaks are sampled, so a
        # particle moving more than a cell between them may skip cells on its path)
        self.sample_travel = max(self.sample_travel, math.sqrt(fastest) * self.every * self.scene.dt)
        if not ids:
            return
        id_now, at_now, r_now = np.concatenate(ids), np.concatenate(at), np.concatenate(radius)
        where = self._where_seen(id_now)
        new = where < 0
        if new.any():  # (first seen now: spawned since the last record, or the first record)
            fresh, first = np.unique(id_now[new], return_index=True)
            merged = np.concatenate([self._seen_ids, fresh])
            order = np.argsort(merged, kind="stable")
            self._seen_ids = merged[order]
            self._seen_at = np.concatenate([self._seen_at, at_now[new][first]])[order]
            self._released = np.concatenate([self._released, np.zeros(fresh.shape[0], dtype=np.bool_)])[order]
            where = self._where_seen(id_now)
        # released: moved by more than its own radius from where it was first seen (a boulder settling
        # onto the ground, or a flake jostled in place, has not left; one that slid or fell away has)
        with np.errstate(invalid="ignore", over="ignore"):
            moved = ((at_now - self._seen_at[where]) ** 2).sum(axis=1) > r_now**2
        self._released[where[moved]] = True
        with np.errstate(invalid="ignore"):
            finite = np.isfinite(self._seen_at).all(axis=1)
        candidates = self._released & finite
        if candidates.any():
            k = int(np.argmax(np.where(candidates, self._seen_at[:, 1], -np.inf)))
            self.start = self._seen_at[k].copy()
            return
        ok = np.isfinite(at_now).all(axis=1)
        if ok.any():
            top = at_now[int(np.argmax(np.where(ok, at_now[:, 1], -np.inf)))]
            if self._highest_seen is None or top[1] > self._highest_seen[1]:
                self._highest_seen = top.copy()
        self.start = None if self._highest_seen is None else self._highest_seen.copy()

    def _snow(self) -> list[Any]:
        """The particle blocks mapped: ``blocks`` named, or every colliding one."""
        found = [tr.block for _, (tr, _col) in self.matches()]
        return found if self.blocks is None else [b for b in found if b.name in self.blocks]

    def _where_seen(self, ids: np.ndarray) -> np.ndarray:
        """Each id's index in the seen table, -1 for one not in it."""
        k = np.searchsorted(self._seen_ids, ids)
        inside = k < self._seen_ids.shape[0]
        hit = np.zeros(ids.shape[0], dtype=np.bool_)
        hit[inside] = self._seen_ids[k[inside]] == ids[inside]
        return np.where(hit, k, -1)

    def process(self, dt: float) -> None:
        # Record once per `every` fixed steps (the system runs every substep).
        self._substep += 1
        if self._substep % (self.every * self.scene.substeps):
            return
        self._record()

    def _record(self) -> None:
        """Fold the present state into the peaks."""
        self._recorded_at = self._substep
        # the start is the highest point snow was released from: with a rate emitter, particles
        # released later may start higher than the first ones
        self._observe()
        self._bin()
        # peak depth, bulk speed and pressure: rho_flow = phi m / V of the moving particles (kg/m^3),
        # U = |sum m v| / sum m (m/s)
        fold_peaks(self._moving_volume, self._moving_mass, self._moving_momentum, self.terrain.cell**2,
                   self.packing, self.max_flow_depth, self.max_speed, self.max_pressure)

    def _bin(self) -> None:
        for arr in (self._volume, self._moving_volume, self._moving_mass, self._moving_momentum):
            arr[:] = 0.0
        t = self.terrain
        for b in self._snow():
            n = b.count
            bin_particles(b.position[:n], b.velocity[:n], b.radius[:n], b.mass[:n], t.x0, t.z0, t.cell,
                          self.moving_speed, self._volume, self._moving_volume, self._moving_mass,
                          self._moving_momentum)

    # -- results --------------------------------------------------------------------------------
    def maps(self, final: bool = True) -> dict[str, np.ndarray]:
        """The maps as (nz, nx) arrays on the terrain grid (row j is the line z = z0 + j cell); with
        ``final`` the peaks take in the present state (recorded now unless it was at this substep
        already; not for a run that failed, whose state may be a half-done step)."""
        self.scene.activate()
        if final and self._recorded_at != self._substep:
            self._record()
        else:
            self._bin()  # (the same state as recorded: the deposit's volumes)
        deposit = self._volume / (self.terrain.cell**2 * self.packing)
        return dict(zip(MAP_NAMES, (deposit, self.max_flow_depth.copy(), self.max_speed.copy(),
                                    self.max_pressure.copy()), strict=True))

    def runout(self, maps: dict[str, np.ndarray] | None = None) -> dict[str, Any]:
        """Runout summary: start, tip, horizontal reach, drop, travel (alpha) angle, areas and volumes
        (of ``maps``, :meth:`maps` now by default)."""
        t = self.terrain
        maps = self.maps() if maps is None else maps
        data = self._data_nodes(maps["deposit_depth"].shape)  # (not the DEM's NODATA nodes)
        affected = (maps["max_flow_depth"] > self.min_depth) & data
        out: dict[str, Any] = {
            "affected_area_m2": float(affected.sum() * t.cell**2),
            "deposit_volume_m3": float(maps["deposit_depth"][data].sum() * t.cell**2),
            "max_speed_m_s": float(maps["max_speed"][data].max(initial=0.0)),
            "max_flow_depth_m": float(maps["max_flow_depth"][data].max(initial=0.0)),
            "max_pressure_kpa": float(maps["max_pressure"][data].max(initial=0.0)),
            "left_extent": sum(b.killed.get(LEFT_TERRAIN, 0) for b in self._snow()),
            "sample_travel_m": self.sample_travel,
        }
        off_count, off_volume = self._off_map(data)
        out.update(off_map_particles=off_count, off_map_volume_m3=off_volume / self.packing)
        if self.start is None or not affected.any():
            out.update(reach_m=0.0, drop_m=0.0, alpha_deg=None, start=None, start_on_ground=None, tip=None,
                       start_map=None, tip_map=None)
            return out
        j, i = np.nonzero(affected)
        xs = t.x0 + i * t.cell
        zs = t.z0 + j * t.cell
        dist = np.hypot(xs - self.start[0], zs - self.start[2])
        k = int(np.argmax(dist))
        tip = np.array([xs[k], t.heights[j[k], i[k]], zs[k]])
        # ground to ground, as the alpha angle is defined: the surface under the highest particle
        # (not its centre, which stands the slab's depth above it)
        ground = float(t.height_at(self.start[0], self.start[2]))
        # (a start off the mapped terrain, or over a NODATA node, whose height was only filled in for
        # the physics: its particle's centre)
        row, column = self._node(np.array([self.start[0]]), np.array([self.start[2]]))
        on_ground = math.isfinite(ground) and bool(data[int(row[0]), int(column[0])])
        start = np.array([self.start[0], ground if on_ground else self.start[1], self.start[2]])
        drop = float(start[1] - tip[1])
        reach = float(dist[k])
        east_ref, north_ref = getattr(t, "georef", (0.0, 0.0))
        out.update(
            start_on_ground=on_ground,
            start=[float(v) for v in start],
            tip=[float(v) for v in tip],
            # (where they are on the map: easting = E_ref + x, northing = N_ref - z)
            start_map=[float(east_ref + start[0]), float(north_ref - start[2])],
            tip_map=[float(east_ref + tip[0]), float(north_ref - tip[2])],
            reach_m=reach,
            drop_m=drop,
            alpha_deg=float(math.degrees(math.atan2(drop, reach))) if reach > 0 else None,
        )
        return out

    def _node(self, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, column) of the map node whose cell holds each point (x, z), as :func:`bin_particles`
        rounds, kept in floats (a far point's index overflows an integer; NaN for a NaN point)."""
        t = self.terrain
        with np.errstate(invalid="ignore", over="ignore"):
            return np.floor((z - t.z0) / t.cell + 0.5), np.floor((x - t.x0) / t.cell + 0.5)

    def _off_map(self, data: np.ndarray) -> tuple[int, float]:
        """(count, sum of 4/3 pi r^3 in m^3) of the live particles whose nearest node, as
        :func:`bin_particles` finds it, is off the grid or not a ``data`` node: the snow the deposit
        map does not hold. Particles :func:`bin_particles` skips (a non-finite position or
        velocity: a failed run) count in neither."""
        nz, nx = data.shape
        count, volume = 0, 0.0
        for b in self._snow():
            n = b.count
            pos, radius = b.position[:n], b.radius[:n]
            finite = np.isfinite(pos[:, 0]) & np.isfinite(pos[:, 2]) & np.isfinite(b.velocity[:n]).all(axis=1)
            fj, fi = self._node(pos[:, 0], pos[:, 2])
            on_grid = finite & (fi >= 0) & (fi < nx) & (fj >= 0) & (fj < nz)
            mapped = on_grid.copy()
            mapped[on_grid] = data[fj[on_grid].astype(np.int64), fi[on_grid].astype(np.int64)]
            off = finite & ~mapped
            count += int(off.sum())
            volume += float((4.0 / 3.0 * math.pi * radius[off] ** 3).sum())
        return count, volume

    def _data_nodes(self, shape: tuple[int, ...]) -> np.ndarray:
        """Bool per map node: True where the terrain has data (False at the DEM's NODATA nodes)."""
        nodata = self.terrain.nodata
        if nodata is None or nodata.shape != shape:
            return np.ones(shape, dtype=np.bool_)
        return ~nodata

    @classmethod
    def file_names(cls) -> tuple[str, ...]:
        """The names of the files :meth:`write` writes (or, for a ``.prj``, may remove) in its folder:
        the grids, runout.json, maps.png only with a matplotlib that imports (:func:`picture_problem`),
        and a ``.prj`` beside each grid (the terrain's coordinate system, or an earlier run's file
        that would give these grids the wrong one)."""
        picture = () if picture_problem() else ("maps.png",)
        return (*(f"{name}.asc" for name in MAP_NAMES), "runout.json", *picture,
                *(f"{name}.prj" for name in MAP_NAMES))

    def write(self, folder, *, interrupted: bool = False, failed: str = "") -> list:
        """Write the maps as ESRI ASCII grids, runout.json and (with matplotlib) maps.png into ``folder``,
        as one set: every file is made first, then all are written to temporary files and renamed into
        place (:func:`engine.output.atomic_write_all`), so a failure while writing leaves the folder as
        it was (the renames at the end are one after the other, not one atomic step).
        :meth:`file_names` lists them. Without matplotlib, a maps.png already in ``folder`` (an earlier
        run's picture) is removed after the renames; :attr:`removed` lists what was.

        Nodes the DEM had as NODATA are NODATA (-9999) in the maps too. Each map has enough decimals
        for four significant digits of its smallest value above 0 (at least 4, at most 20: the thin
        deposit of a few particles on cells of kilometres still has its digits), so summing a grid
        gives its total. ``interrupted`` / ``failed``
        (the run stopped early by Ctrl-C / an error, and which): recorded in runout.json, since maps
        of part of a run look like those of a whole one. A folder it made for a set it then failed to
        write is removed again: a failure leaves no trace."""
        from engine.output import make_folder, remove_made_folders

        folder = Path(folder)
        made = make_folder(folder, f"{folder}: cannot write maps")
        try:
            return self._write(folder, interrupted, failed)
        except BaseException:
            remove_made_folders(made)  # (a set not written leaves no empty folder behind)
            raise

    def _write(self, folder: Path, interrupted: bool, failed: str) -> list:
        """:meth:`write` into a folder that exists."""
        import json

        from engine.dem import dem_bytes
        from engine.output import atomic_write_all

        t = self.terrain
        east_ref, north_ref = getattr(t, "georef", (0.0, 0.0))
        nz = t.heights.shape[0]
        # node (i, j): easting = E_ref + x0 + i cell, northing = N_ref - (z0 + j cell); row 0 (j = 0) is north.
        xll = east_ref + t.x0 - 0.5 * t.cell
        yll = north_ref - (t.z0 + (nz - 1) * t.cell) - 0.5 * t.cell
        origin_lines = _dem_origin(t, xll, yll)
        # every file is made in memory first, then they are written as one set (engine.output.atomic_write_all)
        files: dict[Path, bytes] = {}
        maps = self.maps(final=not failed)  # (binned once: the grids, the summary and the picture agree)
        data = self._data_nodes(maps["deposit_depth"].shape)
        for name, grid in maps.items():
            # four significant digits of the smallest value that is not 0 (a thin deposit of small
            # particles on coarse cells must not be written as 0), at least 4 decimals, at most 20
            values = grid[data]
            least = float(values[values > 0.0].min(initial=math.inf))
            decimals = 4 if not 0.0 < least < math.inf else min(20, max(4, 3 - math.floor(math.log10(least))))
            grid_text = dem_bytes(np.where(data, grid, NODATA), t.cell, xllcorner=xll, yllcorner=yll, nodata=NODATA,
                                  decimals=decimals, origin_lines=origin_lines)
            files[folder / f"{name}.asc"] = grid_text
        summary = self.runout(maps)
        summary.update(scene=self.scene.name, t=self.scene.time, cell_m=t.cell, packing=self.packing,
                       interrupted=bool(interrupted), failed=failed or None)
        files[folder / "runout.json"] = json.dumps(_json_safe(summary), indent=2, allow_nan=False).encode()
        self.runout_written = summary
        # the DEM's coordinate system beside each grid (a GIS reads it from there), or none: then an
        # earlier run's .prj must not stay to give these grids another run's coordinate system
        prj = [folder / f"{name}.prj" for name in MAP_NAMES]
        projection = getattr(t, "projection", None)
        if projection is not None:
            files.update(dict.fromkeys(prj, projection))
        picture = folder / "maps.png"
        self.removed = [] if projection is not None else [p for p in prj if p.is_symlink() or p.is_file()]
        if picture.name in self.file_names():  # (matplotlib is optional: the picture needs it, the grids do not)
            from engine.maps_plot import render_maps

            files[picture] = render_maps(t, maps, summary, self.scene.name, data=data)
        elif picture.is_symlink() or picture.is_file():
            self.removed.append(picture)  # (it would show another run beside these grids)
        return atomic_write_all(files, remove=tuple(self.removed))
