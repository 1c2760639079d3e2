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
   than 2^21 cells, ``h`` grows to ``extent / (2^21 - 1)``: still exact, only
   slower for dense clusters in a world hundreds of kilometres wide.
2. **Buckets.** When the box holds at most ``16 N + 65536`` cells, each cell is
   its own bucket (a dense grid, ``bucket = cx + nx (cy + ny cz)``). When it holds
   more but its *occupied* rows of cells along x (or along z) do not (a slope, a
   deposit: most of the box is air or ground), only those rows get buckets,
   ``bucket = cx + nx row(cy, cz)`` with the rows numbered in (cz, cy) order
   (``rowmap``; an empty row has none), or the same with x and z swapped,
   whichever needs fewer buckets. Otherwise cells are hashed into a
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
still wakes what rests on it). A sleeping particle skips neighbour runs that hold
no awake particle; when fewer than a quarter of the particles are awake only the
awake ones and the sleepers in cells next to them are gridded (one marking pass
over all particles); when nothing is awake the broadphase does no work at all.

The pair loop is split into a fixed number of chunks of sorted particles; each
chunk writes its own slice of the output and the slices are joined in chunk
order, so the pairs (and their order) are identical for any thread count.
When nobody sleeps in a dense grid (a moving scene) the loop goes cell by cell
(:func:`_cell_chunk`): a cell's particles share their candidates, which are
copied once into a small column buffer and tested in a branch-free vector loop;
otherwise particle by particle (:func:`_dense_chunk`, which also skips cells
out of reach and handles sleepers), or through the hash table.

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
(``_build_grid``) and the pair loop (``_pairs_serial``/``_pairs_parallel``)
per substep. On the dense slope a particle has ~1.7 pairs; the by-cell loop
makes about 40 distance tests per particle for them, the per-particle loop
about 21 (it skips cells out of reach) at over twice the cost per test.
"""

from __future__ import annotations

import math

import numpy as np

from components.particles import Collider, ParticleBlock, Transform
from engine.bits import bit_index
from engine.jit import njit, prange
from engine.schema import Field, Float
from engine.system import System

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
#: candidate's map costs 4 bytes a row and a pass over the rows every substep).
MAPPED_ROWS = 4
#: Fewest collidable particles for which ``threads > 1`` uses the parallel kernels (dense slope with
#: 2 threads: slower at 10k, faster at 20k; ``lawine bench scaling``). Same pairs either way.
PARALLEL_MIN = 20_000
#: Chunks of the pair loop (fixed, so the output does not depend on the thread count).
CHUNKS = 32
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
    """

    __slots__ = ("count", "i", "j", "margin", "part", "time", "wake_margin")

    def __init__(self, i: np.ndarray, j: np.ndarray, margin: float = 0.0, wake_margin: float = 0.0,
                 part: np.ndarray | None = None, time: float | None = None) -> None:
        self.i = i
        self.j = j
        self.count = int(i.shape[0])
        self.margin = float(margin)
        self.wake_margin = float(wake_margin)
        self.part = part
        #: scene time (s) of the substep they were found in (None: not from a scene)
        self.time = time

    def as_array(self) -> np.ndarray:
        """(count, 2) int64 array of the pairs (a copy)."""
        return np.stack([self.i, self.j], axis=1).astype(np.int64)


# ---------------------------------------------------------------------------------------------
# Kernels
# ---------------------------------------------------------------------------------------------
@njit
def _bounds(x, r, asleep):  # pragma: no cover - compiled
    """Bounding box of the finite centres, the largest radius and the number of awake particles.

    A non-finite centre (NaN/inf, for the guard to report) is left out of the box: it is clamped
    into an edge cell later and its distance tests are all false, so it pairs with nothing.
    """
    n = x.shape[0]
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    rmax = 0.0
    awake = 0
    for i in range(n):
        if not (math.isfinite(x[i, 0]) and math.isfinite(x[i, 1]) and math.isfinite(x[i, 2])):
            continue
        for d in range(3):
            v = x[i, d]
            if v < lo[d]:
                lo[d] = v
            if v > hi[d]:
                hi[d] = v
        if r[i] > rmax:
            rmax = r[i]
        if not asleep[i]:
            awake += 1
    return lo, hi, rmax, awake


@njit
def _bucket_of(cx, cy, cz, nx, ny, dense, mask, rowmap, zrun=False, nz=1):  # pragma: no cover - compiled
    if dense:
        # the cell's row of the grid's occupied rows, then its place along the row: rows run
        # along x (row (cy, cz)), or along z with ``zrun`` (row (cy, cx))
        if zrun:
            return cz + nz * np.int64(rowmap[cy + ny * cx])
        return cx + nx * np.int64(rowmap[cy + ny * cz])
    # Spatial hash of the cell (Teschner et al. 2003 primes), folded into the table.
    h = (cx * 73856093) ^ (cy * 19349663) ^ (cz * 83492791)
    return h & mask


_NO_ROWS = np.zeros(1, dtype=np.int32)


@njit
def _map_rows(x, lo, inv_h, dims, rowmap, zrun):  # pragma: no cover - compiled
    """Number the occupied rows of cells: ``rowmap[cy + ny cz]`` (rows along x) or
    ``rowmap[cy + ny cx]`` (``zrun``: rows along z) = the row's place among the occupied rows in
    that order, -1 for an empty row. Returns how many rows are occupied."""
    n = x.shape[0]
    ny = dims[1]
    c = 0 if zrun else 2  # the axis that numbers the rows besides y
    nc = dims[c]
    for k in range(rowmap.shape[0]):
        rowmap[k] = -1
    for i in range(n):
        cy = min(max(np.int64(math.floor((x[i, 1] - lo[1]) * inv_h)), 0), ny - 1)
        cc = min(max(np.int64(math.floor((x[i, c] - lo[c]) * inv_h)), 0), nc - 1)
        rowmap[cy + ny * cc] = 0
    rows = 0
    for k in range(rowmap.shape[0]):
        if rowmap[k] == 0:
            rowmap[k] = rows
            rows += 1
    return rows


@njit
def _row_start(nx, ny, nz, ay, az, rowmap):  # pragma: no cover - compiled
    """First bucket of row (ay, az), or -1 when the row is outside the grid or empty."""
    if ay < 0 or ay >= ny or az < 0 or az >= nz:
        return -1
    rid = rowmap[ay + ny * az]
    return -1 if rid < 0 else nx * np.int64(rid)


@njit
def _near_awake(x, asleep, lo, inv_h, dims, marks, include):  # pragma: no cover - compiled
    """Flag the particles that can be in a reported pair: the awake ones, and sleepers in a cell
    next to (or in) an awake particle's cell. Cells are marked in a hashed bit table (``marks``,
    power-of-two length): a hash collision only includes an extra sleeper, never misses one.
    Returns how many are flagged.
    """
    n = x.shape[0]
    nx, ny, nz = dims[0], dims[1], dims[2]
    mask = marks.shape[0] - 1
    for b in range(marks.shape[0]):
        marks[b] = False
    for i in range(n):
        if asleep[i]:
            continue
        cx = min(max(np.int64(math.floor((x[i, 0] - lo[0]) * inv_h)), 0), nx - 1)
        cy = min(max(np.int64(math.floor((x[i, 1] - lo[1]) * inv_h)), 0), ny - 1)
        cz = min(max(np.int64(math.floor((x[i, 2] - lo[2]) * inv_h)), 0), nz - 1)
        for dz in range(-1, 2):
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    marks[_bucket_of(cx + dx, cy + dy, cz + dz, nx, ny, False, mask, _NO_ROWS)] = True
    k = 0
    for i in range(n):
        if asleep[i]:
            cx = min(max(np.int64(math.floor((x[i, 0] - lo[0]) * inv_h)), 0), nx - 1)
            cy = min(max(np.int64(math.floor((x[i, 1] - lo[1]) * inv_h)), 0), ny - 1)
            cz = min(max(np.int64(math.floor((x[i, 2] - lo[2]) * inv_h)), 0), nz - 1)
            hit = marks[_bucket_of(cx, cy, cz, nx, ny, False, mask, _NO_ROWS)]
        else:
            hit = True
        include[i] = hit
        if hit:
            k += 1
    return k


@njit
def _build_grid(x, r, asleep, lo, inv_h, dims, dense, mask, rowmap, zrun, nbuckets, track_awake,
                cell, bidx, start, rank, awake_upto, order, skey, xr, ss):  # pragma: no cover - compiled
    """Counting sort of the particles by bucket.

    Afterwards, in sorted order k: ``order[k]`` is the particle index, ``skey[k]`` its packed cell,
    ``xr[k] = (x, y, z, r)``, ``ss[k]`` its sleep flag. Bucket b holds the sorted rows
    ``start[b] .. start[b+1]-1`` and, with ``track_awake``, ``awake_upto[b]`` counts the awake
    particles in buckets < b (without it, when nobody sleeps, ``awake_upto`` is left untouched: the
    pair loops read it only for sleepers).

    One histogram pass also records each particle's ``rank`` among the earlier particles of its
    bucket, so the scatter needs no cursor array: particle i goes to ``start[b] + rank[i]`` (stable:
    inside a bucket particles keep their index order) and is copied into sorted order right there.
    """
    n = x.shape[0]
    nx, ny, nz = dims[0], dims[1], dims[2]
    for b in range(nbuckets + 1):
        start[b] = 0
    if track_awake:
        for b in range(nbuckets + 1):
            awake_upto[b] = 0
    for i in range(n):
        # c = floor((x - lo) / h) per axis, clamped against rounding at the top face of the box
        cx = min(max(np.int64(math.floor((x[i, 0] - lo[0]) * inv_h)), 0), nx - 1)
        cy = min(max(np.int64(math.floor((x[i, 1] - lo[1]) * inv_h)), 0), ny - 1)
        cz = min(max(np.int64(math.floor((x[i, 2] - lo[2]) * inv_h)), 0), nz - 1)
        b = _bucket_of(cx, cy, cz, nx, ny, dense, mask, rowmap, zrun, nz)
        cell[i] = cx | (cy << 21) | (cz << 42)
        bidx[i] = b
        rank[i] = start[b + 1]
        start[b + 1] += 1
        if track_awake and not asleep[i]:
            awake_upto[b + 1] += 1
    for b in range(nbuckets):  # exclusive prefix sums
        start[b + 1] += start[b]
    if track_awake:
        for b in range(nbuckets):
            awake_upto[b + 1] += awake_upto[b]
    for i in range(n):
        k = start[bidx[i]] + rank[i]
        order[k] = i
        xr[k, 0] = x[i, 0]
        xr[k, 1] = x[i, 1]
        xr[k, 2] = x[i, 2]
        xr[k, 3] = r[i]
        ss[k] = asleep[i]
        skey[k] = cell[i]


@njit(parallel=True)
def _build_grid_parallel(x, r, asleep, lo, inv_h, dims, dense, mask, rowmap, zrun, nbuckets,
                         cell, bidx, start, start1, rank, order, skey, xr, ss):  # pragma: no cover - compiled
    """:func:`_build_grid` in two halves of the particle indices at once, when nobody sleeps.

    Each half counts its particles per bucket (half 0 into ``start``, half 1 into ``start1``) and
    ranks them inside it; one serial prefix pass then gives bucket b's rows to half 0 first and
    half 1 after (``start1[b] = start[b] + count0[b]``), so both halves scatter at the same time
    and every particle lands exactly where the serial stable sort puts it.
    """
    n = x.shape[0]
    nx, ny, nz = dims[0], dims[1], dims[2]
    for part in prange(2):
        counts = start if part == 0 else start1
        for b in range(nbuckets + 1):
            counts[b] = 0
    for part in prange(2):
        counts = start if part == 0 else start1
        for i in range(part * n // 2, (part + 1) * n // 2):
            # c = floor((x - lo) / h) per axis, clamped against rounding at the top face of the box
            cx = min(max(np.int64(math.floor((x[i, 0] - lo[0]) * inv_h)), 0), nx - 1)
            cy = min(max(np.int64(math.floor((x[i, 1] - lo[1]) * inv_h)), 0), ny - 1)
            cz = min(max(np.int64(math.floor((x[i, 2] - lo[2]) * inv_h)), 0), nz - 1)
            b = _bucket_of(cx, cy, cz, nx, ny, dense, mask, rowmap, zrun, nz)
            cell[i] = cx | (cy << 21) | (cz << 42)
            bidx[i] = b
            rank[i] = counts[b]
            counts[b] += 1
    run = 0
    for b in range(nbuckets):  # exclusive prefix sums: half 0's rows of a bucket, then half 1's
        c0 = start[b]
        c1 = start1[b]
        start[b] = run
        start1[b] = run + c0
        run += c0 + c1
    start[nbuckets] = run
    for part in prange(2):
        offsets = start if part == 0 else start1
        for i in range(part * n // 2, (part + 1) * n // 2):
            k = offsets[bidx[i]] + rank[i]
            order[k] = i
            xr[k, 0] = x[i, 0]
            xr[k, 1] = x[i, 1]
            xr[k, 2] = x[i, 2]
            xr[k, 3] = r[i]
            ss[k] = asleep[i]
            skey[k] = cell[i]


@njit
def _dense_chunk(k0, k1, out0, cap, xr, ss, skey, order, start, awake_upto, dims, rowmap, zrun,
                 margin, wake, lo, inv_h, far, pi, pj):  # pragma: no cover - compiled
    """Dense grid: pairs found from sorted particles k0..k1-1, written to pi/pj[out0 : out0 + cap].

    Returns how many pairs there are (even past ``cap``, so the caller can grow and redo).
    Cells along x are consecutive buckets (row (cy, cz) starts at bucket ``nx rowmap[cy + ny cz]``;
    an empty row has no buckets), so the half stencil is five runs of buckets:
    own cell (partners later in sorted order) + the cell at dx = +1; then the 3-cell rows
    (dy = +1, dz = 0) and (dy = -1, 0, +1; dz = +1), each for dx = -1..+1.

    Neighbour cells out of reach are skipped: no partner can be closer than
    ``reach = r_k + far`` (``far = margin + wake + r_max`` plus a rounding guard, m), so a particle
    whose distance to a face of its own cell, ``f h`` with ``f`` its offset in the cell (in cells,
    computed exactly as the grid computed its cell), is at least ``reach`` has no partner across
    that face: the dx = -1 / +1 cells leave the runs, and the dy = -1 / +1 and dz = +1 rows are
    not visited. About a fifth fewer distance tests on the dense slope, same pairs in the same order.
    With ``zrun`` the rows run along z: the same in the frame (z, y, x) (cell coordinates, sizes and
    offsets swapped; the distance test is the same float64 arithmetic either way).
    """
    nx, ny, nz = dims[0], dims[1], dims[2]
    if zrun:
        nx, nz = nz, nx
    lowbits = (1 << 21) - 1
    found = 0
    for k in range(k0, k1):
        key = skey[k]
        cx = key & lowbits
        cy = (key >> 21) & lowbits
        cz = key >> 42
        xk0 = xr[k, 0]
        xk1 = xr[k, 1]
        xk2 = xr[k, 2]
        rk = xr[k, 3] + margin
        sk = ss[k]
        # reach in cells, and the offsets in the cell (a non-finite centre pairs with nothing anyway)
        lim = (xr[k, 3] + far) * inv_h
        fx = (xk0 - lo[0]) * inv_h - cx
        fy = (xk1 - lo[1]) * inv_h - cy
        fz = (xk2 - lo[2]) * inv_h - cz
        if zrun:
            cx, cz = cz, cx
            fx, fz = fz, fx
        xa = cx if fx >= lim else max(cx - 1, 0)
        xb = cx if 1.0 - fx >= lim else min(cx + 1, nx - 1)
        up_y = 1.0 - fy < lim  # row dy = +1 within reach
        down_y = fy < lim  # row dy = -1 within reach
        up_z = 1.0 - fz < lim  # rows dz = +1 within reach
        for run in range(5):
            if run == 0:
                row = nx * np.int64(rowmap[cy + ny * cz])
                b0 = row + cx
                b1 = row + xb + 1
                m0 = k + 1
            else:
                if run == 1:
                    ay = cy + 1
                    az = cz
                else:
                    ay = cy + run - 3
                    az = cz + 1
                if (ay > cy and not up_y) or (ay < cy and not down_y) or (az > cz and not up_z):
                    continue
                row = _row_start(nx, ny, nz, ay, az, rowmap)
                if row < 0:
                    continue  # outside the grid, or an empty row
                b0 = row + xa
                b1 = row + xb + 1
                m0 = start[b0]
            if sk and awake_upto[b1] - awake_upto[b0] == 0:
                continue  # a sleeper needs no partner from buckets where everything sleeps
            m1 = start[b1]
            if wake == 0.0 and not sk:
                # the common case (an awake particle, no wake margin), as a tight loop: unsigned
                # indices (no negative-index fix-up) and the same test as below
                for mm in range(m1 - m0):
                    m = np.uint64(m0 + mm)
                    d0 = xr[m, 0] - xk0
                    d1 = xr[m, 1] - xk1
                    d2 = xr[m, 2] - xk2
                    cut = rk + xr[m, 3]
                    if d0 * d0 + d1 * d1 + d2 * d2 < cut * cut:
                        if found < cap:
                            a = order[k]
                            c = order[m]
                            if a < c:
                                pi[out0 + found] = a
                                pj[out0 + found] = c
                            else:
                                pi[out0 + found] = c
                                pj[out0 + found] = a
                        found += 1
                continue
            for m in range(m0, m1):
                d0 = xr[m, 0] - xk0
                d1 = xr[m, 1] - xk1
                d2 = xr[m, 2] - xk2
                cut = rk + xr[m, 3]
                if wake > 0.0 and sk != ss[m]:
                    cut += wake  # sleeper-awake pairs are reported a little early (see wake_margin)
                if d0 * d0 + d1 * d1 + d2 * d2 < cut * cut:
                    if sk and ss[m]:
                        continue  # two sleepers: no work
                    if found < cap:
                        a = order[k]
                        c = order[m]
                        if a < c:
                            pi[out0 + found] = a
                            pj[out0 + found] = c
                        else:
                            pi[out0 + found] = c
                            pj[out0 + found] = a
                    found += 1
    return found


@njit
def _hashed_chunk(k0, k1, out0, cap, xr, ss, skey, order, start, awake_upto, dims, mask,
                  margin, wake, stencil, pi, pj):  # pragma: no cover - compiled
    """Hashed grid: like :func:`_dense_chunk`, visiting the 14 stencil cells one by one.

    A bucket may hold several cells, so each partner's exact cell key is compared.
    """
    nx, ny, nz = dims[0], dims[1], dims[2]
    lowbits = (1 << 21) - 1
    found = 0
    for k in range(k0, k1):
        key = skey[k]
        cx = key & lowbits
        cy = (key >> 21) & lowbits
        cz = key >> 42
        xk0 = xr[k, 0]
        xk1 = xr[k, 1]
        xk2 = xr[k, 2]
        rk = xr[k, 3] + margin
        sk = ss[k]
        for s in range(stencil.shape[0]):
            ax = cx + stencil[s, 0]
            ay = cy + stencil[s, 1]
            az = cz + stencil[s, 2]
            if ax < 0 or ay < 0 or az < 0 or ax >= nx or ay >= ny or az >= nz:
                continue
            b = _bucket_of(ax, ay, az, nx, ny, False, mask, _NO_ROWS)
            if sk and awake_upto[b + 1] - awake_upto[b] == 0:
                continue
            want = ax | (ay << 21) | (az << 42)
            m0 = k + 1 if s == 0 else start[b]
            m1 = start[b + 1]
            for m in range(m0, m1):
                if skey[m] != want:
                    continue  # another cell hashed into the same bucket
                d0 = xr[m, 0] - xk0
                d1 = xr[m, 1] - xk1
                d2 = xr[m, 2] - xk2
                cut = rk + xr[m, 3]
                if wake > 0.0 and sk != ss[m]:
                    cut += wake
                if d0 * d0 + d1 * d1 + d2 * d2 < cut * cut:
                    if sk and ss[m]:
                        continue
                    if found < cap:
                        a = order[k]
                        c = order[m]
                        if a < c:
                            pi[out0 + found] = a
                            pj[out0 + found] = c
                        else:
                            pi[out0 + found] = c
                            pj[out0 + found] = a
                    found += 1
    return found


#: candidates one cell's particles test at most in :func:`_cell_chunk` (more: that cell goes the slow way)
CELL_CANDIDATES = 1024


@njit(error_model="numpy")
def _hit_bits(cand, q0, count, xk0, xk1, xk2, rk):  # pragma: no cover - compiled
    """Bit t set when candidate q0 + t (t < count <= 64) is within reach of particle k.

    The same test, in the same float64 arithmetic, as the pair loop of :func:`_dense_chunk`; no
    branch and contiguous columns, so it compiles to vector instructions (four candidates each)."""
    bits = np.uint64(0)
    for t in range(count):
        q = np.uint64(q0 + t)
        d0 = cand[0, q] - xk0
        d1 = cand[1, q] - xk1
        d2 = cand[2, q] - xk2
        cut = rk + cand[3, q]
        bits |= np.uint64(d0 * d0 + d1 * d1 + d2 * d2 < cut * cut) << np.uint64(t)
    return bits


@njit(error_model="numpy")
def _cell_chunk(k0, k1, out0, cap, xr, ss, skey, order, start, awake_upto, dims, rowmap, zrun, margin, lo,
                inv_h, far, pi, pj):  # pragma: no cover - compiled
    """Dense grid with nobody asleep: the pairs of sorted particles k0..k1-1 (whole cells), cell by cell.

    A cell's particles share their candidates: the cell itself and the next one along x, then the
    four half-stencil rows of three cells (as in :func:`_dense_chunk`). They are copied once per
    cell into a small column buffer ``cand`` (the cell's own particles first), and particle p of
    the cell tests candidates p + 1 .. L - 1 in one branch-free vector loop that sets a bit per
    hit (:func:`_hit_bits`); the set bits are then read off in order. No cell-face pruning: twice
    the distance tests of :func:`_dense_chunk`, each less than half as costly. Same pairs (the same
    float64 test, each pair once), in a different order. A cell with more than
    :data:`CELL_CANDIDATES` candidates goes through :func:`_dense_chunk` instead. ``zrun``: rows
    along z, the same in the frame (z, y, x).
    """
    nx, ny, nz = dims[0], dims[1], dims[2]
    if zrun:
        nx, nz = nz, nx
    lowbits = (1 << 21) - 1
    cand = np.empty((4, CELL_CANDIDATES))
    cand_id = np.empty(CELL_CANDIDATES, dtype=np.int64)
    found = 0
    k = k0
    while k < k1:
        key = skey[k]
        cx = key & lowbits
        cy = (key >> 21) & lowbits
        cz = key >> 42
        if zrun:
            cx, cz = cz, cx
        row = nx * np.int64(rowmap[cy + ny * cz])
        c0 = start[row + cx]
        c1 = start[row + cx + 1]
        # candidate ranges: own cell + the next along x, then rows (dy, dz) = (1, 0), (-1..1, 1)
        total = start[row + min(cx + 1, nx - 1) + 1] - c0
        for run in range(1, 5):
            ay = cy + 1 if run == 1 else cy + run - 3
            az = cz if run == 1 else cz + 1
            r2 = _row_start(nx, ny, nz, ay, az, rowmap)
            if r2 >= 0:
                total += start[r2 + min(cx + 1, nx - 1) + 1] - start[r2 + max(cx - 1, 0)]
        if total > CELL_CANDIDATES:
            found += _dense_chunk(c0, c1, out0 + found, cap - found if found < cap else 0, xr, ss, skey, order,
                                  start, awake_upto, dims, rowmap, zrun, margin, 0.0, lo, inv_h, far, pi, pj)
            k = c1
            continue
        size = 0
        for run in range(5):
            if run == 0:
                a0 = c0
                a1 = start[row + min(cx + 1, nx - 1) + 1]
            else:
                ay = cy + 1 if run == 1 else cy + run - 3
                az = cz if run == 1 else cz + 1
                r2 = _row_start(nx, ny, nz, ay, az, rowmap)
                if r2 < 0:
                    continue
                a0 = start[r2 + max(cx - 1, 0)]
                a1 = start[r2 + min(cx + 1, nx - 1) + 1]
            for m in range(a0, a1):
                cand[0, size] = xr[m, 0]
                cand[1, size] = xr[m, 1]
                cand[2, size] = xr[m, 2]
                cand[3, size] = xr[m, 3]
                cand_id[size] = order[m]
                size += 1
        for p in range(c1 - c0):
            xk0 = cand[0, p]
            xk1 = cand[1, p]
            xk2 = cand[2, p]
            rk = cand[3, p] + margin
            a = cand_id[p]
            for q0 in range(p + 1, size, 64):
                bits = _hit_bits(cand, q0, min(64, size - q0), xk0, xk1, xk2, rk)
                while bits != np.uint64(0):
                    low = bits & (~bits + np.uint64(1))  # lowest set bit
                    bits ^= low
                    q = q0 + bit_index(low)
                    if found < cap:
                        c = cand_id[q]
                        pi[out0 + found] = min(a, c)
                        pj[out0 + found] = max(a, c)
                    found += 1
        k = c1
    return found


@njit
def _chunk(c, bounds, cap, xr, ss, skey, order, start, awake_upto, dims, dense, mask, rowmap, zrun,
           margin, wake, stencil, lo, inv_h, far, pi, pj, by_cell):  # pragma: no cover - compiled
    if by_cell:
        return _cell_chunk(bounds[c], bounds[c + 1], c * cap, cap, xr, ss, skey, order, start, awake_upto,
                           dims, rowmap, zrun, margin, lo, inv_h, far, pi, pj)
    if dense:
        return _dense_chunk(bounds[c], bounds[c + 1], c * cap, cap, xr, ss, skey, order, start,
                            awake_upto, dims, rowmap, zrun, margin, wake, lo, inv_h, far, pi, pj)
    return _hashed_chunk(bounds[c], bounds[c + 1], c * cap, cap, xr, ss, skey, order, start,
                         awake_upto, dims, mask, margin, wake, stencil, pi, pj)


@njit
def _pairs_serial(bounds, cap, xr, ss, skey, order, start, awake_upto, dims, dense, mask, rowmap, zrun,
                  margin, wake, stencil, lo, inv_h, far, pi, pj, counts, by_cell):  # pragma: no cover - compiled
    for c in range(bounds.shape[0] - 1):
        counts[c] = _chunk(c, bounds, cap, xr, ss, skey, order, start, awake_upto, dims, dense, mask, rowmap,
                           zrun, margin, wake, stencil, lo, inv_h, far, pi, pj, by_cell)


@njit(parallel=True)
def _pairs_parallel(bounds, cap, xr, ss, skey, order, start, awake_upto, dims, dense, mask, rowmap, zrun,
                    margin, wake, stencil, lo, inv_h, far, pi, pj, counts, by_cell):  # pragma: no cover - compiled
    for c in prange(bounds.shape[0] - 1):
        counts[c] = _chunk(c, bounds, cap, xr, ss, skey, order, start, awake_upto, dims, dense, mask, rowmap,
                           zrun, margin, wake, stencil, lo, inv_h, far, pi, pj, by_cell)


@njit
def _compact(pi, pj, counts, cap, out_i, out_j):  # pragma: no cover - compiled
    w = 0
    for c in range(counts.shape[0]):
        base = c * cap
        for t in range(counts[c]):
            out_i[w] = pi[base + t]
            out_j[w] = pj[base + t]
            w += 1
    return w


# ---------------------------------------------------------------------------------------------
# The grid, with its scratch buffers
# ---------------------------------------------------------------------------------------------
class Grid:
    """Uniform-grid pair finder that keeps its scratch buffers between calls (grown, never shrunk)."""

    def __init__(self, subset: bool = False) -> None:
        self._arrays: dict[str, np.ndarray] = {}
        self._subset = subset
        self._child: Grid | None = None
        #: particles gridded in the last mostly-asleep call (awake ones and sleepers next to them)
        self.subset_size = 0
        #: half (0 or 1) of every particle in the last grid's sorted order (int8, per index)
        self.part = np.zeros(0, dtype=np.int8)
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
             parallel: bool = False, wake_margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """All pairs (i < j) with |x_j - x_i| < r_i + r_j + margin, except sleeper-sleeper pairs;
        pairs of one sleeper and one awake particle within r_i + r_j + margin + wake_margin.

        Returns int32 arrays ``(i, j)`` (views of scratch buffers, valid until the next call).
        """
        n = x.shape[0]
        empty = self._scratch("out_i", (0,), np.int32), self._scratch("out_j", (0,), np.int32)
        self.part = self._scratch("part", (0,), np.int8)
        if n < 2:
            return empty
        x = np.ascontiguousarray(x, dtype=np.float64)
        lo, hi, rmax, awake = _bounds(x, r, asleep)
        if awake == 0 or not np.isfinite(lo).all():
            return empty  # nobody awake, or no finite centre at all
        extent = hi - lo
        wake = float(wake_margin) if awake < n else 0.0
        h = (2.0 * rmax + margin + wake) * (1.0 + CELL_GUARD)
        widest = float(extent.max())
        if widest / h > AXIS_CELLS - 2:
            h = widest / (AXIS_CELLS - 2)  # a huge world: bigger cells, same exact answer
        inv_h = 1.0 / h
        dims = (np.floor(extent * inv_h).astype(np.int64) + 1).clip(1, AXIS_CELLS)
        self.h, self.lo, self.dims = h, lo, dims
        if 4 * awake < n and not self._subset:
            return self._find_near_awake(x, r, asleep, margin, parallel, wake_margin, lo, inv_h, dims, awake)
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
            _build_grid_parallel(x, r, asleep, lo, inv_h, dims, dense, mask, rowmap, zrun, nbuckets,
                                 cell, bidx, start, start1, rank, order, skey, xr, ss)
        else:
            _build_grid(x, r, asleep, lo, inv_h, dims, dense, mask, rowmap, zrun, nbuckets, track_awake,
                        cell, bidx, start, rank, awake_upto, order, skey, xr, ss)

        # what a partner's reach adds to r_k (m), plus a guard far above the rounding of the cell
        # offsets (~1e-16 of the coordinates), so a skipped cell surely holds no partner
        far = float(margin) + wake + float(rmax) + PRUNE_GUARD * (1.0 + widest + float(np.abs(lo).max()))
        chunks = min(CHUNKS, n)
        bounds = np.linspace(0, n, chunks + 1).astype(np.int64)
        # nobody asleep in a dense grid: pairs cell by cell (vectorised); chunks then hold whole cells
        by_cell = dense and not track_awake
        if by_cell:
            firsts = np.flatnonzero(skey[1:] != skey[:-1]) + 1  # sorted rows that start a cell
            bounds[1:-1] = firsts[np.minimum(np.searchsorted(firsts, bounds[1:-1]), firsts.shape[0] - 1)] \
                if firsts.shape[0] else n
            bounds = np.maximum.accumulate(bounds)
        counts = self._scratch("counts", (chunks,), np.int64)
        kernel = _pairs_parallel if parallel else _pairs_serial
        longest = int(np.diff(bounds).max())
        while True:
            cap = int(self.pairs_per_particle * longest) + 64
            pi = self._scratch("pi", (chunks * cap,), np.int32)
            pj = self._scratch("pj", (chunks * cap,), np.int32)
            kernel(bounds, cap, xr, ss, skey, order, start, awake_upto, dims, dense, mask, rowmap, zrun,
                   float(margin), wake, HALF_STENCIL, lo, inv_h, far, pi, pj, counts, by_cell)
            worst = int(counts.max())
            if worst <= cap:
                break
            # A chunk overflowed: grow the per-particle estimate and redo (rare; the estimate is kept).
            self.pairs_per_particle = 1.5 * worst / longest
        total = int(counts.sum())
        out_i = self._scratch("out_i", (total,), np.int32)
        out_j = self._scratch("out_j", (total,), np.int32)
        _compact(pi, pj, counts, cap, out_i, out_j)
        # Two halves of the sorted order (buckets go row after row, rows in (z, y) or, with rows
        # along z, in (x, y) order: so the halves are two slabs of space): every
        # particle gets its half in `part`; the narrowphase solves contacts inside each half
        # independently (in parallel) and the few straddling ones afterwards.
        part = self._scratch("part", (n,), np.int8)
        part[order[: n // 2]] = 0
        part[order[n // 2 :]] = 1
        self.part = part
        return out_i, out_j

    def _layout(self, x: np.ndarray, lo: np.ndarray, inv_h: float,
                dims: np.ndarray) -> tuple[bool, np.ndarray, bool, int]:
        """(dense, rowmap, zrun, buckets): a dense grid over every row of cells along x when the box
        is small enough; else a dense grid over the occupied rows only, along x or along z, whichever
        has fewer buckets (a slope or a deposit fills few of its box's rows along one of them); else
        a hash table of at least 2 N buckets."""
        n = x.shape[0]
        nx, ny, nz = int(dims[0]), int(dims[1]), int(dims[2])
        budget = DENSE_CELLS * n + 65536
        if nx * ny * nz <= budget:
            rowmap = self._arrays.get("rowmap_all")
            if rowmap is None or rowmap.shape[0] < ny * nz:
                rowmap = self._arrays["rowmap_all"] = np.arange(2 * ny * nz, dtype=np.int32)
            return True, rowmap[: ny * nz], False, nx * ny * nz
        best: tuple[int, bool] | None = None
        for zrun, run, rows in ((False, nx, ny * nz), (True, nz, ny * nx)):
            if rows > MAPPED_ROWS * n + 65536:
                continue
            name = "rowmap_z" if zrun else "rowmap"
            occupied = int(_map_rows(x, lo, inv_h, dims, self._scratch(name, (rows,), np.int32), zrun))
            if run * occupied <= budget and (best is None or run * occupied < best[0]):
                best = (run * occupied, zrun)
        if best is not None:
            name = "rowmap_z" if best[1] else "rowmap"
            rows = ny * (nx if best[1] else nz)
            return True, self._scratch(name, (rows,), np.int32), best[1], best[0]
        return False, _NO_ROWS, False, 1 << max(10, math.ceil(math.log2(2 * n)))

    def _find_near_awake(self, x, r, asleep, margin, parallel, wake_margin, lo, inv_h, dims, awake):
        """Mostly asleep: grid only the awake particles and the sleepers next to them.

        A sleeper more than one cell away from every awake particle can only pair with sleepers,
        and those pairs are not reported, so leaving it out gives the same pairs (same order as a
        grid over the subset). Cost: one pass over all particles plus the subset's grid.
        """
        n = x.shape[0]
        marks = self._scratch("marks", (1 << max(10, math.ceil(math.log2(64 * awake))),), np.bool_)
        include = self._scratch("include", (n,), np.bool_)
        _near_awake(x, asleep, lo, inv_h, dims, marks, include)
        sub = np.flatnonzero(include)
        if self._child is None:
            self._child = Grid(subset=True)
        i, j = self._child.find(x[sub], r[sub], asleep[sub], margin, parallel, wake_margin)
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
    }

    margin: float
    wake_margin: float

    def setup(self) -> None:
        self.grid = Grid()
        self.collision = CollisionSet()
        self.scene.resources["collision"] = self.collision
        self.scene.resources["pairs"] = Pairs(np.zeros(0, np.int32), np.zeros(0, np.int32))

    def process(self, dt: float) -> None:
        blocks = [comps[0].block for _, comps in self.matches()]
        cs = self.collision
        cs.gather(blocks)
        parallel = self.scene.threads > 1 and cs.count >= PARALLEL_MIN
        i, j = self.grid.find(cs.position, cs.radius, cs.asleep, self.margin, parallel, self.wake_margin)
        self.scene.resources["collision"] = cs
        self.scene.resources["pairs"] = Pairs(i, j, self.margin, self.wake_margin, self.grid.part, self.scene.time)
