"""A picture of the flow maps: four panels over a hillshade of the terrain.

``lawine run --maps DIR`` calls :func:`render_maps` when matplotlib is installed
(the optional ``bench`` extra) and writes ``DIR/maps.png`` with the grids (one set,
:meth:`systems.flow_maps.FlowMaps.write`); without matplotlib
the ESRI grids and ``runout.json`` are written all the same.

Nodes the DEM had as NODATA (``data`` False) are left blank in every panel: no map value, no
hillshade, no contour lines, as the grids hold NODATA there (the heights the terrain filled in are
for the physics, not terrain to show).

A grid with more than :data:`PICTURE_NODES` nodes along a side is drawn from blocks of nodes
(:func:`pooled`): the heights' mean, each map's largest value, so a track one node wide stays in the
picture. The ESRI grids always hold every node.
"""

from __future__ import annotations

import io
import warnings
from typing import Any

import numpy as np

__all__ = ["PICTURE_NODES", "draw_contours", "hillshade", "pooled", "render_maps"]

#: Nodes along the longer side beyond which the picture is drawn from blocks of nodes: a panel is a
#: few hundred pixels wide, so more nodes add memory and time (a 3000 x 3000 DEM took some 3 GB and
#: most of a minute to draw), not detail.
PICTURE_NODES = 1024


def pooled(a: np.ndarray, k: int, how: str) -> np.ndarray:
    """``a`` (2-D) in blocks of k x k nodes: each block's ``how`` ("max", "mean" or "any"), NaN and
    masked nodes left out (a block of only those: NaN, or False for "any"). The last row and column
    of blocks may be partial."""
    if k <= 1:
        return a
    nz, nx = a.shape
    bz, bx = -(-nz // k), -(-nx // k)
    if how == "any":
        padded = np.zeros((bz * k, bx * k), dtype=np.bool_)
        padded[:nz, :nx] = a
        return padded.reshape(bz, k, bx, k).any(axis=(1, 3))
    values = np.ma.filled(np.ma.asarray(a, dtype=np.float64), np.nan)
    padded = np.full((bz * k, bx * k), np.nan)
    padded[:nz, :nx] = values
    blocks = padded.reshape(bz, k, bx, k)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # (an all-NaN block: NaN, said once per call)
        return np.nanmax(blocks, axis=(1, 3)) if how == "max" else np.nanmean(blocks, axis=(1, 3))


def hillshade(heights: np.ndarray, cell: float, azimuth_deg: float = 315.0, altitude_deg: float = 45.0) -> np.ndarray:
    """Lambertian shading of a heightfield lit from the north-west: values in [0, 1].

    Rows of ``heights`` run north to south (as in the terrain grid, north = -z).
    """
    dz_dy, dz_dx = np.gradient(heights, cell)          # per row (southward), per column (eastward)
    az, alt = np.radians(azimuth_deg), np.radians(altitude_deg)
    # surface normal (-dh/dx east, +dh/dy north, 1) with north = -row direction
    nx, ny, nz = -dz_dx, dz_dy, np.ones_like(heights)
    norm = np.sqrt(nx**2 + ny**2 + nz**2)
    lx, ly, lz = np.sin(az) * np.cos(alt), np.cos(az) * np.cos(alt), np.sin(alt)
    return np.clip((nx * lx + ny * ly + nz * lz) / norm, 0.0, 1.0)


def draw_contours(ax: Any, terrain: Any, levels: int = 15, blank: np.ndarray | None = None) -> Any:
    """Height contours of the terrain on ``ax``, at the nodes' own coordinates (node (row k, column
    i) at x = x0 + i cell, z = z0 + k cell), whichever way the axes run; returns the contour set.
    ``blank``: (nz, nx) bool, True at nodes drawn without contours (NODATA)."""
    nz, nx = terrain.heights.shape
    xs = terrain.x0 + terrain.cell * np.arange(nx)
    zs = terrain.z0 + terrain.cell * np.arange(nz)
    heights = terrain.heights if blank is None else np.ma.masked_array(terrain.heights, mask=blank)
    return ax.contour(xs, zs, heights, levels=levels, colors="k", linewidths=0.3, alpha=0.5)


def render_maps(terrain: Any, maps: dict[str, np.ndarray], runout: dict[str, Any], title: str,
                data: np.ndarray | None = None) -> bytes:
    """The four maps as one PNG image, its bytes. ``data``: (nz, nx) bool, True at the nodes with data;
    the others (the DEM's NODATA) are blank in every panel. None: every node has data."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # a large grid is drawn from blocks of k x k nodes (PICTURE_NODES): the heights' mean, each map's
    # largest value (a narrow track stays in the picture), a block with any data node has data; at
    # least two blocks across the shorter side (shading and contours need two rows and two columns)
    k = max(1, min(-(-max(terrain.heights.shape) // PICTURE_NODES), min(terrain.heights.shape) // 2))
    if k > 1:
        from types import SimpleNamespace

        valid = None if data is None else np.asarray(data, dtype=np.bool_)
        heights = terrain.heights if valid is None else np.where(valid, terrain.heights, np.nan)
        middle = (k - 1) / 2 * terrain.cell  # (a block's centre, from its first node)
        terrain = SimpleNamespace(heights=pooled(heights, k, "mean"), cell=terrain.cell * k,
                                  x0=terrain.x0 + middle, z0=terrain.z0 + middle)
        maps = {key: pooled(np.where(valid, grid, np.nan) if valid is not None else grid, k, "max")
                for key, grid in maps.items()}
        data = None if valid is None else pooled(valid, k, "any")
        terrain.heights = np.where(np.isfinite(terrain.heights), terrain.heights,
                                   np.nanmean(terrain.heights) if np.isfinite(terrain.heights).any() else 0.0)
    nz, nx = terrain.heights.shape
    extent = (terrain.x0 - terrain.cell / 2, terrain.x0 + (nx - 0.5) * terrain.cell,
              terrain.z0 + (nz - 0.5) * terrain.cell, terrain.z0 - terrain.cell / 2)
    blank = None if data is None or data.all() else ~np.asarray(data, dtype=np.bool_)
    shade = hillshade(terrain.heights, terrain.cell)
    if blank is not None:
        shade = np.ma.masked_array(shade, mask=blank)
    panels = [
        ("max_speed", "peak speed (m/s)", "viridis"),
        ("max_flow_depth", "peak flow depth (m)", "Blues"),
        ("max_pressure", "peak pressure (kPa)", "inferno"),
        ("deposit_depth", "deposit depth (m)", "PuBu"),
    ]
    fig, axes = plt.subplots(2, 2, figsize=(10, 8.4), constrained_layout=True)
    for ax, (key, label, cmap) in zip(axes.flat, panels):
        ax.imshow(shade, cmap="gray", extent=extent, vmin=0, vmax=1)
        values = np.ma.masked_less_equal(maps[key], 0.0)  # (no snow: the hillshade shows through)
        if blank is not None:
            values = np.ma.masked_where(blank, values)
        im = ax.imshow(values, cmap=cmap, extent=extent, alpha=0.85)
        draw_contours(ax, terrain, blank=blank)
        fig.colorbar(im, ax=ax, shrink=0.85, label=label)
        if runout.get("start") and runout.get("tip"):
            ax.plot(runout["start"][0], runout["start"][2], "w^", ms=7, mec="k")
            ax.plot(runout["tip"][0], runout["tip"][2], "wv", ms=7, mec="k")
        ax.set_xlabel("x (m, east)")
        ax.set_ylabel("z (m, south)")
        ax.set_aspect("equal")
    alpha = runout.get("alpha_deg")
    fig.suptitle(f"{title}: reach {runout.get('reach_m', 0):.0f} m, drop {runout.get('drop_m', 0):.0f} m"
                 + (f", travel angle {alpha:.1f}°" if alpha is not None else ""))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    return buf.getvalue()
