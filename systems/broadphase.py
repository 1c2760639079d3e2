"""Broadphase: which pairs of spheres may touch, found with a uniform grid.

Testing every pair costs N(N-1)/2 distance checks; a uniform grid makes it
about N times a few. Every collidable particle (each block with a
:class:`~components.Collider`) goes into a cell of edge

    h = (2 r_max + margin) (1 + 1e-6)        (m)

so two spheres closer than ``r_i + r_j + margin <= 2 r_max + margin`` lie in
the same or in adjacent cells. The ``1e-6`` keeps that true under floating-point
rounding of ``floor((x - origin) / h)``: two particles closer than the cutoff
always get cell coordinates that differ by at most one on each axis.

Each step (substep, really) the grid is rebuilt from the particles' *actual*
bounding box, so the world may have any extent and no memory is spent on empty
space far away:

1. **Cells.** ``c = floor((x - lo) / h)`` per axis, packed into one int64 key
   (21 bits per axis). If the box is so large that an axis would need more
   than 2^21 - 3 cells, ``h`` grows to ``extent / (2^21 - 3)``: still exact, only
   slower for dense clusters in a world hundreds of kilometres wide.
2. **Buckets.** When the box holds at most ``16 N + 65536`` cells, each cell is
   its own bucket (a dense grid, ``bucket = cx + nx (cy + ny cz)``). When it holds
   more but the occupied stretches of its rows of cells along x (or along z) do
   not (a slope, a deposit: most of the box is air or ground), only those get
   buckets: each row (cy, cz), in (cz, cy) order, from its first to its last
   occupied cell (``rowmap``; an empty row has none), or the same with x and z
   swapped, whichever needs fewer buckets. Otherwise cells are hashed into a
   power-of-two table of at least ``2 N`` buckets. A hash collision only costs
   time: the pair loop compares the exact cell key.
3. **Counting sort** of particles by bucket (histogram, exclusive prefix sum,
   stable scatter), then positions, radii and sleep flags are gathered into
   sorted order so the pair loop reads memory in sequence.
4. **Half stencil.** Each particle looks at its own cell (partners later in
   sorted order) and 13 of its 26 neighbours, those with offset
   ``(dz > 0) or (dz == 0 and dy > 0) or (dz == dy == 0 and dx > 0)`` (with
   rows along z, x and z swapped): every unordered pair of neighbouring cells
   is visited exactly once, so every pair is found exactly once.

A pair ``(i, j)``, ``i < j`` in the collision index space, is reported when

    (x_j - x_i)^2 + (y_j - y_i)^2 + (z_j - z_i)^2 < (r_i + r_j + margin)^2

evaluated in float64 in exactly that order: the set equals brute force
exactly (tests/physics/test_broadphase.py). Pairs of two *sleeping* particles
are not reported (they need no narrowphase work); a pair of a sleeper and an
awake particle is reported ``wake_margin`` farther out (so a support moving away
still wakes what rests on it). A cell whose particles and candidates all sleep is
skipped (in the per-particle loops, a sleeper skips neighbour runs that hold no
awake particle); when fewer than a quarter of the particles are awake only the
awake ones and the sleepers in cells next to them are gridded (one marking pass
over all particles); when nothing is awake the broadphase does no work at all.

The pair loop is split into a fixed number of chunks of sorted particles; each
chunk writes its own slice of the output and the slices are joined in chunk
order, so the pairs (and their order) are identical for any thread count.
In a dense grid the loop goes cell by cell (:func:`systems.grid_pairs.cell_chunk`): a cell's
particles share their candidates, which are copied once into a small column buffer and tested
in a branch-free vector loop (a cell whose particles and candidates all sleep is skipped);
in the hashed grid particle by particle, through the hash table.

**Row order** (``sort_every``): every that many substeps, and on the first, the broadphase
moves the particles of the block into the grid's sorted order right after the counting sort
(:meth:`components.particles.ParticleBlock.reorder`; the pair loop then reports pairs in the
new rows), so particles close in space stay close in memory for the contact kernels: each
block in the order the grid sorted its particles (with several blocks the copied columns are
gathered again). Only when the collision set holds at least :data:`SORT_MIN` particles.

Output, in ``scene.resources``:

``"collision"``
    a :class:`CollisionSet`: the collidable particles of all blocks in one
    index space (see there for the cost with several blocks).
``"pairs"``
    a :class:`Pairs`: ``i``, ``j`` (int32, ``count`` entries), candidate pairs
    in the collision index space, ``i < j``, plus ``part``: each particle's half
    (0/1) of the sorted order, which lets the narrowphase sweep two slabs of
    space in parallel (in the hashed grid the halves are scattered, so most
    contacts straddle them and run serially: correct, just not faster).

Cost: ``python -m benchmarks.kernel_profile`` prints the counting sort
(``build_grid``) and the pair loop (``pairs_serial``/``pairs_parallel``)
per substep. On the dense slope a particle has ~1.7 pairs; the by-cell loop
makes more distance tests per particle for them than the per-particle loop
(which skips cells out of reach), at well under half the cost per test.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from components.particles import Collider, ParticleBlock, Transform
from engine.schema import Field, Float, Int
from engine.system import System
from systems.grid_pairs import compact, pairs_parallel, pairs_serial
from systems.grid_sort import (
    ALL_ROWS,
    NO_ROWS,
    box_bounds,
    build_grid,
    build_grid_parallel,
    map_rows,
    mark_halves,
    near_awake,
    snap_to_cells,
)

__all__ = ["HALF_STENCIL", "Broadphase", "CollisionSet", "Pairs", "brute_force_pairs", "find_pairs"]

#: Cells per axis at most (21 bits each, packed into one int64 key).
AXIS_BITS = 21
AXIS_CELLS = (1 << AXIS_BITS) - 1
#: Relative enlargement of the cell so rounding can never put close particles two cells apart.
CELL_GUARD = 1e-6
#: Buckets per particle (+ 65536) a dense grid may have: over every cell of the box, or over its
#: occupied rows of cells (see :meth:`Grid._layout`); beyond, cells are hashed. A dense grid costs
#: at most 8 bytes per bucket and a pass over the buckets; the hashed one loses the by-cell pair
#: loop and the spatial order of the pairs.
DENSE_CELLS = 16
#: Rows of cells per particle (+ 65536) up to which the occupied rows are looked for (each
#: candidate's table costs 24 bytes a row and a pass over the rows every substep).
MAPPED_ROWS = 4
#: Fewest collidable particles for which ``threads > 1`` uses the parallel kernels (dense slope with
#: 2 threads: slower at 10k, faster at 20k; ``lawine bench scaling``). Same pairs either way.
PARALLEL_MIN = 20_000
#: Chunks of the pair loop (fixed, so the output does not depend on the thread count).
CHUNKS = 32
#: Fewest particles a block needs for the broadphase to re-sort its rows (``sort_every``). A
#: scrambled row order slowed the dense slope by about 7 % at 10k particles, 11 % at 30k, 25-40 %
#: at 100k and 70 % at 1M against the packing's own, already spatial, order
#: (``python -m benchmarks.row_order``).
SORT_MIN = 20_000
#: Relative guard (of the coordinates' size) added to the reach when skipping out-of-reach cells.
PRUNE_GUARD = 1e-9


def _half_stencil() -> np.ndarray:
    """Own cell first, then the 13 neighbour offsets of the half stencil, as (14, 3) int64."""
    rows = [(0, 0, 0)]
    for dz in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dz > 0 or (dz == 0 and dy > 0) or (dz == 0 and dy == 0 and dx > 0):
                    rows.append((dx, dy, dz))
    return np.array(rows, dtype=np.int64)


HALF_STENCIL = _half_stencil()


# ---------------------------------------------------------------------------------------------
# The collision index space: one or many blocks seen as one set of arrays
# ---------------------------------------------------------------------------------------------
class CollisionSet:
    """The collidable particles of every block with a Collider, in one index space.

    Rows of block 0 come first, then block 1, and so on (``offsets[b]`` is the
    first row of block ``b``). With a single block every array is a zero-copy
    view of its live columns. With several blocks :meth:`gather` copies the
    columns into scratch buffers kept on the object (position, velocity,
    inv_mass, radius, restitution, friction, asleep, rest_time, id: 97 bytes per
    particle) and :meth:`scatter` writes position, velocity, asleep and
    rest_time back (57 bytes per particle): about 15 MB of memory traffic per
    substep at 100k particles, roughly 1-2 ms here. Keep colliding particles in
    one block when speed matters.
    """

    GATHERED = ("position", "velocity", "inv_mass", "radius", "restitution", "friction", "asleep", "rest_time", "id")
    WRITTEN = ("position", "velocity", "asleep", "rest_time")

    def __init__(self) -> None:
        self.blocks: list[ParticleBlock] = []
        #: every block given to :meth:`gather` (empty ones too) with its ``rows_version`` then
        self._taken: list[tuple[ParticleBlock, int]] = []
        self.offsets = np.zeros(1, dtype=np.int64)
        self.count = 0
        self.copied = False
        self._buffers: dict[str, np.ndarray] = {}
        self.position = self.velocity = self.inv_mass = self.radius = np.zeros(0)
        self.restitution = self.friction = self.rest_time = np.zeros(0)
        self.asleep = np.zeros(0, dtype=np.bool_)
        self.id = np.zeros(0, dtype=np.int64)

    def gather(self, blocks: list[ParticleBlock]) -> None:
        """Point at (one block) or copy (several blocks) the live columns."""
        self.note_rows(blocks)
        self.blocks = [b for b in blocks if b.count > 0]
        counts = [b.count for b in self.blocks]
        self.offsets = np.concatenate([[0], np.cumsum(counts, dtype=np.int64)]) if counts else np.zeros(1, np.int64)
        self.count = int(self.offsets[-1])
        self.copied = len(self.blocks) > 1
        for name in self.GATHERED:
            if not self.copied:
                arr = self.blocks[0].live(name) if self.blocks else getattr(ParticleBlock(0), name)
            else:
                arr = self._buffer(name, self.count)
                for b, start in zip(self.blocks, self.offsets[:-1]):
                    arr[start : start + b.count] = b.live(name)
            setattr(self, name, arr)

    def note_rows(self, blocks: list[ParticleBlock]) -> None:
        """Take the blocks' rows as they are now as the ones gathered (:meth:`current`): what
        :meth:`gather` does, and what a re-sort that moved the rows itself, views and all, says."""
        self._taken = [(b, b.rows_version) for b in blocks]

    def current(self) -> bool:
        """Whether every block still holds in each row the particle it held at :meth:`gather` (no spawn,
        kill or reorder since): else the views are shifted, the copies (and the pairs found on them)
        stale, and :meth:`scatter` would write them over the wrong particles."""
        return all(b.rows_version == v for b, v in self._taken)

    def scatter(self) -> None:
        """Write the columns the contact solver changes back into the blocks (no-op for one block)."""
        if not self.copied:
            return
        for name in self.WRITTEN:
            arr = getattr(self, name)
            for b, start in zip(self.blocks, self.offsets[:-1]):
                b.live(name)[:] = arr[start : start + b.count]

    def locate(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(block number, row in block) of collision indices."""
        block = np.searchsorted(self.offsets, index, side="right") - 1
        return block, index - self.offsets[block]

    def _buffer(self, name: str, n: int) -> np.ndarray:
        buf = self._buffers.get(name)
        if buf is None or buf.shape[0] < n:
            proto = getattr(ParticleBlock(0), name)
            buf = np.empty((max(n, 2 * (0 if buf is None else buf.shape[0])), *proto.shape[1:]), dtype=proto.dtype)
            self._buffers[name] = buf
        return buf[:n]


class Pairs:
    """Candidate pairs: ``i[:count]``, ``j[:count]`` (int32 collision indices, ``i < j``).

    ``margin`` (m): pairs were reported when ``|x_j - x_i| < r_i + r_j + margin``;
    ``wake_margin`` (m): how much farther out sleeper-awake pairs were reported;
    ``part`` (int8 per collision index, or None): a split of the particles into two halves of
    space; contacts inside one half share no particle with contacts inside the other.
    ``split`` (or None): the pairs come grouped by ``part``, ``[0, split[0])`` both in half 0,
    ``[split[0], split[1])`` both in half 1, the rest straddling (each group in the order found).
    """

    __slots__ = ("count", "i", "j", "margin", "part", "split", "time", "wake_margin")

    def __init__(self, i: np.ndarray, j: np.ndarray, margin: float = 0.0, wake_margin: float = 0.0,
                 part: np.ndarray | None = None, time: float | None = None,
                 split: tuple[int, int] | None = None) -> None:
        self.i = i
        self.j = j
        self.count = int(i.shape[0])
        self.margin = float(margin)
        self.wake_margin = float(wake_margin)
        self.part = part
        self.split = split
        #: scene time (s) of the substep they were found in (None: not from a scene)
        self.time = time

    def as_array(self) -> np.ndarray:
        """(count, 2) int64 array of the pairs (a copy)."""
        return np.stack([self.i, self.j], axis=1).astype(np.int64)


# ---------------------------------------------------------------------------------------------
# The grid, with its scratch buffers
# ---------------------------------------------------------------------------------------------
def grid_cells(x: np.ndarray, r: np.ndarray, asleep: np.ndarray, margin: float,
               wake_margin: float = 0.0) -> tuple[np.ndarray, np.ndarray, float, int, float, float]:
    """The grid :meth:`Grid.find` builds over these particles: ``(lo, hi, r_max, awake, wake, h)``,
    the box of the finite centres, the largest radius, how many are awake, the wake margin the
    cells allow for (``wake_margin`` when someone sleeps, else 0) and the cell edge
    ``h = (2 r_max + margin + wake) (1 + 1e-6)`` (larger in a huge world). ``x`` contiguous float64."""
    lo, hi, rmax, awake = box_bounds(x, r, asleep)
    wake = float(wake_margin) if awake < x.shape[0] else 0.0
    h = (2.0 * rmax + margin + wake) * (1.0 + CELL_GUARD)
    if np.isfinite(lo).all():
        widest = float((hi - lo).max())
        if widest / h > AXIS_CELLS - 2:
            h = widest / (AXIS_CELLS - 2)  # a huge world: bigger cells, same exact answer
    return lo, hi, rmax, awake, wake, h


class Grid:
    """Uniform-grid pair finder that keeps its scratch buffers between calls (grown, never shrunk)."""

    def __init__(self, subset: bool = False, force_layout: str | None = None) -> None:
        self._arrays: dict[str, np.ndarray] = {}
        #: tests only: "all", "x", "z" (a dense grid over every cell, or over the occupied stretches
        #: of rows along x or z) or "hashed", whatever the box; None: chosen per call (_layout)
        self.force_layout = force_layout
        self._subset = subset
        self._child: Grid | None = None
        #: particles gridded in the last mostly-asleep call (awake ones and sleepers next to them)
        self.subset_size = 0
        #: half (0 or 1) of every particle in the last grid's sorted order (int8, per index)
        self.part = np.zeros(0, dtype=np.int8)
        #: the last pairs come as three groups: [0, split[0]) both in half 0, [split[0], split[1])
        #: both in half 1, the rest straddling (None: in the order found, ``grouped=False``)
        self.split: tuple[int, int] | None = (0, 0)
        self.pairs_per_particle = 4.0
        #: last grid: cell size (m), lowest corner (m), cells per axis, dense or hashed, buckets
        self.h = 0.0
        self.lo = np.zeros(3)
        self.dims = np.ones(3, dtype=np.int64)
        self.dense = True
        self.nbuckets = 0
        #: the axis the buckets of a row of cells run along (x, or z for a grid over occupied rows)
        self.rows_along = "x"

    def _scratch(self, name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
        arr = self._arrays.get(name)
        if arr is None or arr.shape[0] < shape[0] or arr.dtype != dtype:
            grown = (max(shape[0], int(1.25 * (0 if arr is None else arr.shape[0]))), *shape[1:])
            arr = np.empty(grown, dtype=dtype)
            self._arrays[name] = arr
        return arr[: shape[0]]

    def find(self, x: np.ndarray, r: np.ndarray, asleep: np.ndarray, margin: float = 0.0,
             parallel: bool = False, wake_margin: float = 0.0,
             sort_rows: Callable[[np.ndarray], np.ndarray | None] | None = None,
             grouped: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """All pairs (i < j) with |x_j - x_i| < r_i + r_j + margin, except sleeper-sleeper pairs;
        pairs of one sleeper and one awake particle within r_i + r_j + margin + wake_margin.

        Returns int32 arrays ``(i, j)`` (views of scratch buffers, valid until the next call).
        ``sort_rows``: called with the grid's sorted order (sorted position -> index) once the grid
        is built, before any pair is looked for (not when only the awake part is gridded). When it
        has moved the particles (towards that order) it returns their new indices (old index ->
        new index), and the pairs are reported in the new indices; None: nothing moved.
        ``grouped``: the pairs come in the narrowphase's three groups (``split``); else in the
        order the grid walk finds them, cell by cell (``split`` is None), e.g. for a system that
        picks pairs greedily and must not favour one half of space.
        """
        n = x.shape[0]
        empty = self._scratch("out_i", (0,), np.int32), self._scratch("out_j", (0,), np.int32)
        self.part = self._scratch("part", (0,), np.int8)
        self.split = (0, 0) if grouped else None
        if n < 2:
            return empty
        x = np.ascontiguousarray(x, dtype=np.float64)
        lo, hi, rmax, awake, wake, h = grid_cells(x, r, asleep, margin, wake_margin)
        if awake == 0 or not np.isfinite(lo).all():
            return empty  # nobody awake, or no finite centre at all
        extent = hi - lo
        widest = float(extent.max())
        inv_h = 1.0 / h
        dims = (np.floor(extent * inv_h).astype(np.int64) + 1).clip(1, AXIS_CELLS)
        self.h, self.lo, self.dims = h, lo, dims
        if 4 * awake < n and not self._subset:
            return self._find_near_awake(x, r, asleep, margin, parallel, wake_margin, lo, inv_h, dims, awake,
                                         grouped)
        dense, rowmap, zrun, nbuckets = self._layout(x, lo, inv_h, dims)
        mask = 0 if dense else nbuckets - 1
        self.dense, self.nbuckets, self.rows_along = dense, nbuckets, "z" if zrun else "x"

        cell = self._scratch("cell", (n,), np.int64)
        bidx = self._scratch("bidx", (n,), np.int32)
        start = self._scratch("start", (nbuckets + 1,), np.int32)
        rank = self._scratch("rank", (n,), np.int32)
        track_awake = awake < n  # someone sleeps: the pair loops need awake counts per bucket
        awake_upto = self._scratch("awake_upto", (nbuckets + 1 if track_awake else 1,), np.int32)
        order = self._scratch("order", (n,), np.int64)
        skey = self._scratch("skey", (n,), np.int64)
        xr = self._scratch("xr", (n, 4), np.float64)
        ss = self._scratch("ss", (n,), np.bool_)
        if parallel and not track_awake:
            start1 = self._scratch("start1", (nbuckets + 1,), np.int32)
            build_grid_parallel(x, r, asleep, lo, inv_h, dims, dense, mask, rowmap, zrun, nbuckets,
                                 cell, bidx, start, start1, rank, order, skey, xr, ss)
        else:
            build_grid(x, r, asleep, lo, inv_h, dims, dense, mask, rowmap, zrun, nbuckets, track_awake,
                        cell, bidx, start, rank, awake_upto, order, skey, xr, ss)
        moved = sort_rows(order[:n]) if sort_rows is not None else None
        if moved is not None:
            order[:n] = moved[order[:n]]  # where the caller moved each particle

        # what a partner's reach adds to r_k (m), plus a guard far above the rounding of the cell
        # offsets (~1e-16 of the coordinates), so a skipped cell surely holds no partner
        far = float(margin) + wake + float(rmax) + PRUNE_GUARD * (1.0 + widest + float(np.abs(lo).max()))
        chunks = min(CHUNKS, n)
        bounds = np.linspace(0, n, chunks + 1).astype(np.int64)
        # a dense grid: pairs cell by cell (vectorised); chunks then hold whole cells
        if dense:
            snap_to_cells(skey[:n], bounds)
        counts = self._scratch("counts", (chunks, 3), np.int64)  # per chunk: front, back, lower half
        kernel = pairs_parallel if parallel else pairs_serial
        longest = int(np.diff(bounds).max())
        while True:
            cap = int(self.pairs_per_particle * longest) + 64
            pi = self._scratch("pi", (chunks * cap,), np.int32)
            pj = self._scratch("pj", (chunks * cap,), np.int32)
            kernel(bounds, cap, xr, ss, skey, order, start, awake_upto, dims, dense, mask, rowmap, zrun,
                   float(margin), wake, HALF_STENCIL, lo, inv_h, far, pi, pj, counts,
                   n // 2 if grouped else 0)  # (a split at 0: every pair on one side, in the order found)
            worst = int((counts[:, 0] + counts[:, 1]).max())
            if worst <= cap:
                break
            # A chunk overflowed: grow the per-particle estimate and redo (rare; the estimate is kept).
            self.pairs_per_particle = 1.5 * worst / longest
        total = int(counts[:, :2].sum())
        out_i = self._scratch("out_i", (total,), np.int32)
        out_j = self._scratch("out_j", (total,), np.int32)
        n0, n1 = compact(pi, pj, counts, cap, out_i, out_j)
        self.split = (int(n0), int(n0 + n1)) if grouped else None
        # Two halves of the sorted order (buckets go row after row, rows in (z, y) or, with rows
        # along z, in (x, y) order: so the halves are two slabs of space): every
        # particle gets its half in `part`; the narrowphase solves contacts inside each half
        # independently (in parallel) and the few straddling ones afterwards. The pairs already
        # come in those three groups (half 0, half 1, straddling: `split`, see systems.grid_pairs).
        part = self._scratch("part", (n,), np.int8)
        mark_halves(order, n, part)
        self.part = part
        return out_i, out_j

    def _layout(self, x: np.ndarray, lo: np.ndarray, inv_h: float,
                dims: np.ndarray) -> tuple[bool, np.ndarray, bool, int]:
        """(dense, rowmap, zrun, buckets): a dense grid over every cell of the box when it is small
        enough; else a dense grid over the occupied span of each occupied row of cells, rows along
        x or along z, whichever has fewer buckets (a slope or a deposit fills little of its box);
        else a hash table of at least 2 N buckets. (``rowmap``: see
        :func:`systems.grid_sort.bucket_of`.)"""
        n = x.shape[0]
        nx, ny, nz = int(dims[0]), int(dims[1]), int(dims[2])
        budget = DENSE_CELLS * n + 65536
        if self.force_layout is not None:  # (tests: one layout whatever the box)
            if self.force_layout == "hashed":
                return False, NO_ROWS, False, 1 << max(10, math.ceil(math.log2(2 * n)))
            if self.force_layout in ("x", "z"):
                zrun = self.force_layout == "z"
                table = self._scratch("rowmap_z" if zrun else "rowmap", (ny * (nx if zrun else nz), 3), np.int64)
                return True, table, zrun, int(map_rows(x, lo, inv_h, dims, table, zrun))
            budget = nx * ny * nz  # "all"
        if nx * ny * nz <= budget:
            return True, ALL_ROWS, False, nx * ny * nz
        best: tuple[int, bool] | None = None
        for zrun, rows in ((False, ny * nz), (True, ny * nx)):
            if rows > MAPPED_ROWS * n + 65536:
                continue
            name = "rowmap_z" if zrun else "rowmap"
            buckets = int(map_rows(x, lo, inv_h, dims, self._scratch(name, (rows, 3), np.int64), zrun))
            if buckets <= budget and (best is None or buckets < best[0]):
                best = (buckets, zrun)
        if best is not None:
            name = "rowmap_z" if best[1] else "rowmap"
            rows = ny * (nx if best[1] else nz)
            return True, self._scratch(name, (rows, 3), np.int64), best[1], best[0]
        return False, NO_ROWS, False, 1 << max(10, math.ceil(math.log2(2 * n)))

    def _find_near_awake(self, x, r, asleep, margin, parallel, wake_margin, lo, inv_h, dims, awake, grouped):
        """Mostly asleep: grid only the awake particles and the sleepers next to them.

        A sleeper more than one cell away from every awake particle can only pair with sleepers,
        and those pairs are not reported, so leaving it out gives the same pairs (same order as a
        grid over the subset). Cost: one pass over all particles plus the subset's grid.
        """
        n = x.shape[0]
        marks = self._scratch("marks", (1 << max(10, math.ceil(math.log2(64 * awake))),), np.bool_)
        include = self._scratch("include", (n,), np.bool_)
        near_awake(x, asleep, lo, inv_h, dims, marks, include)
        sub = np.flatnonzero(include)
        if self._child is None:
            self._child = Grid(subset=True, force_layout=self.force_layout)
        i, j = self._child.find(x[sub], r[sub], asleep[sub], margin, parallel, wake_margin, grouped=grouped)
        self.subset_size = sub.shape[0]
        # describe the grid that was built
        self.dense, self.nbuckets, self.rows_along = self._child.dense, self._child.nbuckets, self._child.rows_along
        out_i = self._scratch("out_i", (i.shape[0],), np.int32)
        out_j = self._scratch("out_j", (j.shape[0],), np.int32)
        out_i[:] = sub[i]  # sub is increasing, so i < j still holds
        out_j[:] = sub[j]
        part = self._scratch("part", (n,), np.int8)
        part[:] = 0
        if i.shape[0]:
            part[sub] = self._child.part
        self.part = part
        self.split = self._child.split  # (the subset's pairs, in its groups)
        return out_i, out_j


def find_pairs(x: np.ndarray, r: np.ndarray, asleep: np.ndarray | None = None, margin: float = 0.0,
               parallel: bool = False, wake_margin: float = 0.0) -> np.ndarray:
    """Convenience: the grid's pairs as an (m, 2) int64 array sorted by (i, j)."""
    if asleep is None:
        asleep = np.zeros(x.shape[0], dtype=np.bool_)
    i, j = Grid().find(np.asarray(x, np.float64), np.asarray(r, np.float64), asleep, margin, parallel, wake_margin)
    pairs = np.stack([i, j], axis=1).astype(np.int64)
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


def brute_force_pairs(x: np.ndarray, r: np.ndarray, asleep: np.ndarray | None = None,
                      margin: float = 0.0, wake_margin: float = 0.0) -> np.ndarray:
    """Reference answer by checking every pair with numpy (O(N^2) memory: small N only)."""
    n = x.shape[0]
    i, j = np.triu_indices(n, k=1)
    d = x[j] - x[i]
    cut = r[i] + r[j] + margin
    if asleep is not None and wake_margin > 0.0:
        cut = np.where(asleep[i] != asleep[j], cut + wake_margin, cut)
    hit = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2] < cut * cut
    if asleep is not None:
        hit &= ~(asleep[i] & asleep[j])
    return np.stack([i[hit], j[hit]], axis=1).astype(np.int64)


# ---------------------------------------------------------------------------------------------
# The system
# ---------------------------------------------------------------------------------------------
class Broadphase(System):
    """Uniform-grid broadphase: candidate sphere pairs for the narrowphase."""

    name = "broadphase"
    stage = "collide"
    unique = True
    query = (Transform, Collider)
    before = ("narrowphase",)
    params = {
        "margin": Field(
            Float(ge=0.0, le=100.0), default=0.005,
            doc="extra distance added to r_i + r_j: pairs this close are reported too (the narrowphase "
                "makes them speculative contacts, which keeps resting contacts alive)", unit="m",
        ),
        "wake_margin": Field(
            Float(ge=0.0, le=100.0), default=0.05, unit="m",
            doc="pairs of a sleeper and an awake particle are reported this much farther out, so a "
                "support that moves away still wakes what rests on it",
        ),
        "sort_every": Field(
            Int(ge=0, le=1_000_000), default=100,
            doc="substeps between re-sorts of the particle rows into grid order, so that neighbours in "
                "space stay neighbours in memory (0: never; only when at least 20,000 particles collide; "
                "each block keeps its own rows; ids go with their particles)",
        ),
    }

    margin: float
    wake_margin: float
    sort_every: int

    def setup(self) -> None:
        self.grid = Grid()
        self.collision = CollisionSet()
        #: substeps since the rows were last re-sorted (the first substep sorts), and how many re-sorts
        self._since_sort = self.sort_every
        self.sorts = 0
        self.scene.resources["collision"] = self.collision
        self.scene.resources["pairs"] = Pairs(np.zeros(0, np.int32), np.zeros(0, np.int32))
        #: the system that made them, for a narrowphase that finds them stale (:meth:`CollisionSet.current`)
        self.scene.resources["broadphase"] = self

    def process(self, dt: float) -> None:
        blocks = [comps[0].block for _, comps in self.matches()]
        cs = self.collision
        cs.gather(blocks)
        parallel = self.scene.threads > 1 and cs.count >= PARALLEL_MIN
        sort_rows = None
        self._since_sort += 1
        if self.sort_every > 0 and self._since_sort >= self.sort_every and cs.count >= SORT_MIN:
            sort_rows = self._sort_rows
        i, j = self.grid.find(cs.position, cs.radius, cs.asleep, self.margin, parallel, self.wake_margin,
                              sort_rows)
        cs.note_rows(blocks)  # (its own re-sort moved rows it knows of)
        self.scene.resources["collision"] = cs
        self.scene.resources["pairs"] = Pairs(i, j, self.margin, self.wake_margin, self.grid.part, self.scene.time,
                                              self.grid.split)

    def _sort_rows(self, order: np.ndarray) -> np.ndarray:
        """Move every block's particles into the grid's sorted order (see ``sort_every``); return
        each collision index's new index.

        Each block keeps its own rows, so its particles are put in the order in which the grid
        sorted them (the sorted order restricted to the block); with several blocks the copied
        columns are gathered again afterwards."""
        cs = self.collision
        moved = np.empty(order.shape[0], dtype=np.int64)
        for block, start in zip(cs.blocks, cs.offsets[:-1]):
            start = int(start)
            mine = order[(order >= start) & (order < start + block.count)] - start  # block rows, in sorted order
            block.reorder(mine)
            moved[start + mine] = start + np.arange(block.count)
        if cs.copied:
            cs.gather(cs.blocks)
        self._since_sort = 0
        self.sorts += 1
        return moved
