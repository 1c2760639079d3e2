"""Sorting particles into the broadphase's uniform grid (the kernels of :mod:`systems.broadphase`).

Every substep the grid is built anew (see the broadphase's docstring for the
geometry): :func:`box_bounds` finds the box, the largest radius and how many are
awake; :func:`map_rows` lays out the occupied rows of cells (and their spans)
when only those get buckets; :func:`bucket_of` is a cell's bucket in each layout (dense over every
row, dense over the occupied rows along x or along z, hashed); :func:`build_grid`
is the counting sort by bucket that also gathers positions, radii and sleep
flags into sorted order (:func:`build_grid_parallel`: the same in two halves at
once); :func:`near_awake` flags the particles worth gridding when most sleep;
:func:`snap_to_cells` moves chunk bounds onto cell starts and :func:`mark_halves`
splits the sorted order in two.
"""

from __future__ import annotations

import math

import numpy as np

from engine.jit import njit, prange

__all__ = [
    "ALL_ROWS",
    "NO_ROWS",
    "box_bounds",
    "bucket_of",
    "build_grid",
    "build_grid_parallel",
    "cell_index",
    "cell_of",
    "decode",
    "encode",
    "map_rows",
    "mark_halves",
    "near_awake",
    "row_span",
    "snap_to_cells",
    "spatial_hash",
]


@njit
def _box_bounds_finite(x, r, asleep):  # pragma: no cover - compiled
    """:func:`box_bounds` assuming every centre is finite, in one branch-free (vectorised) pass; the
    last value is 0.0 when that held (the sum of x - x over every coordinate: NaN if one is not finite)."""
    lo0 = lo1 = lo2 = np.inf
    hi0 = hi1 = hi2 = -np.inf
    rmax = 0.0
    awake = 0
    bad = 0.0
    for i in range(x.shape[0]):
        a = x[i, 0]
        b = x[i, 1]
        c = x[i, 2]
        bad += (a - a) + (b - b) + (c - c)
        lo0 = a if a < lo0 else lo0
        lo1 = b if b < lo1 else lo1
        lo2 = c if c < lo2 else lo2
        hi0 = a if a > hi0 else hi0
        hi1 = b if b > hi1 else hi1
        hi2 = c if c > hi2 else hi2
        rmax = r[i] if r[i] > rmax else rmax
        awake += np.int64(not asleep[i])
    return np.array([lo0, lo1, lo2]), np.array([hi0, hi1, hi2]), rmax, awake, bad


@njit
def box_bounds(x, r, asleep):  # pragma: no cover - compiled
    """Bounding box of the finite centres, the largest radius and the number of awake particles.

    A non-finite centre (NaN/inf, for the guard to report) is left out of the box: it is clamped
    into an edge cell later and its distance tests are all false, so it pairs with nothing.
    (The usual case, every centre finite, takes one vectorised pass; otherwise the same pass runs
    again over the finite rows only.)
    """
    lo, hi, rmax, awake, bad = _box_bounds_finite(x, r, asleep)
    if bad == 0.0:
        return lo, hi, rmax, awake
    ok = np.empty(x.shape[0], dtype=np.bool_)
    for i in range(x.shape[0]):
        ok[i] = math.isfinite(x[i, 0]) and math.isfinite(x[i, 1]) and math.isfinite(x[i, 2])
    lo, hi, rmax, awake, _ = _box_bounds_finite(x[ok], r[ok], asleep[ok])
    return lo, hi, rmax, awake


@njit
def cell_index(v, lo, inv_h, n):  # pragma: no cover - compiled
    """The cell along one axis, ``floor((v - lo) / h)``, clamped to 0..n-1 (rounding at the box's
    top face; a non-finite coordinate lands in an edge cell and its distance tests are all false)."""
    return min(max(np.int64(math.floor((v - lo) * inv_h)), 0), n - 1)


@njit(inline="always")
def cell_of(x, i, lo, inv_h, nx, ny, nz):  # pragma: no cover - compiled
    """(cx, cy, cz): the cell of particle ``i`` (:func:`cell_index` along each axis)."""
    return (cell_index(x[i, 0], lo[0], inv_h, nx), cell_index(x[i, 1], lo[1], inv_h, ny),
            cell_index(x[i, 2], lo[2], inv_h, nz))


@njit
def encode(cx, cy, cz):  # pragma: no cover - compiled
    """The packed cell key ``cx | cy << 21 | cz << 42`` (:func:`decode` reads it back)."""
    return cx | (cy << 21) | (cz << 42)


@njit
def decode(key):  # pragma: no cover - compiled
    """(cx, cy, cz) of a packed cell key ``cx | cy << 21 | cz << 42``."""
    low = (1 << 21) - 1
    return key & low, (key >> 21) & low, key >> 42


@njit
def bucket_of(cx, cy, cz, nx, ny, dense, mask, rowmap, zrun=False, nz=1):  # pragma: no cover - compiled
    """The bucket of cell (cx, cy, cz).

    Dense: rows of cells run along x, row (cy, cz), or along z with ``zrun``, row (cy, cx); row
    ``key`` holds the cells ``rowmap[key, 1] .. rowmap[key, 2]`` along it (its occupied span) in
    consecutive buckets, cell ``c`` in bucket ``rowmap[key, 0] + c``. Hashed: a spatial hash of
    the cell folded into the table (``mask``). An empty ``rowmap`` (:data:`ALL_ROWS`) stands for
    every row along x with its full span: bucket ``cx + nx (cy + ny cz)``, no table to read.
    """
    if dense:
        if rowmap.shape[0] == 0:
            return cx + nx * (cy + ny * cz)
        if zrun:
            return rowmap[cy + ny * cx, 0] + cz
        return rowmap[cy + ny * cz, 0] + cx
    return spatial_hash(cx, cy, cz, mask)


@njit(inline="always")
def spatial_hash(cx, cy, cz, mask):  # pragma: no cover - compiled
    """Spatial hash of cell (cx, cy, cz) (Teschner et al. 2003 primes), folded into a power-of-two
    table (``mask`` = its size - 1)."""
    return ((cx * 73856093) ^ (cy * 19349663) ^ (cz * 83492791)) & mask


#: the row table of a hashed grid (never read)
NO_ROWS = np.zeros((1, 3), dtype=np.int64)
#: the row table of a dense grid over every cell of the box: empty, the rows are implied
ALL_ROWS = np.zeros((0, 3), dtype=np.int64)


@njit
def map_rows(x, lo, inv_h, dims, rowmap, zrun):  # pragma: no cover - compiled
    """The row table of a dense grid over the occupied cells' rows and spans only.

    Rows run along x (row ``cy + ny cz``) or, with ``zrun``, along z (row ``cy + ny cx``).
    Afterwards ``rowmap[key] = (first, lo, hi)``: the row's cells lo..hi along it (from its
    lowest to its highest occupied cell) are buckets first + lo .. first + hi, rows one after the
    other in key order; an empty row has hi < lo. Returns the number of buckets.
    """
    n = x.shape[0]
    ny = dims[1]
    a = 2 if zrun else 0  # the axis rows run along
    c = 0 if zrun else 2  # the axis that numbers the rows besides y
    na = dims[a]
    nc = dims[c]
    for k in range(rowmap.shape[0]):
        rowmap[k, 0] = 0
        rowmap[k, 1] = na
        rowmap[k, 2] = -1
    for i in range(n):
        ca = cell_index(x[i, a], lo[a], inv_h, na)
        cy = cell_index(x[i, 1], lo[1], inv_h, ny)
        cc = cell_index(x[i, c], lo[c], inv_h, nc)
        key = cy + ny * cc
        if ca < rowmap[key, 1]:
            rowmap[key, 1] = ca
        if ca > rowmap[key, 2]:
            rowmap[key, 2] = ca
    buckets = 0
    for k in range(rowmap.shape[0]):
        if rowmap[k, 2] >= rowmap[k, 1]:
            rowmap[k, 0] = buckets - rowmap[k, 1]
            buckets += rowmap[k, 2] - rowmap[k, 1] + 1
    return buckets


@njit
def row_span(nx, ny, nz, ay, az, rowmap):  # pragma: no cover - compiled
    """(first, lo, hi) of row (ay, az) (see :func:`bucket_of`; ``nx``, ``nz``: the sizes along the
    rows and across them, in the frame of the layout); hi < lo when the row is outside the grid or
    empty."""
    if ay < 0 or ay >= ny or az < 0 or az >= nz:
        return 0, 1, 0
    key = ay + ny * az
    if rowmap.shape[0] == 0:
        return nx * key, 0, nx - 1
    return rowmap[key, 0], rowmap[key, 1], rowmap[key, 2]


@njit
def near_awake(x, asleep, lo, inv_h, dims, marks, include):  # pragma: no cover - compiled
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
        cx, cy, cz = cell_of(x, i, lo, inv_h, nx, ny, nz)
        for dz in range(-1, 2):
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    marks[bucket_of(cx + dx, cy + dy, cz + dz, nx, ny, False, mask, NO_ROWS)] = True
    k = 0
    for i in range(n):
        if asleep[i]:
            cx, cy, cz = cell_of(x, i, lo, inv_h, nx, ny, nz)
            hit = marks[bucket_of(cx, cy, cz, nx, ny, False, mask, NO_ROWS)]
        else:
            hit = True
        include[i] = hit
        if hit:
            k += 1
    return k


@njit
def _scatter_sorted(i0, i1, offsets, bidx, rank, x, r, asleep, cell, order, skey, xr, ss):  # pragma: no cover
    """Put particles i0..i1-1 into sorted order: particle i goes to row ``offsets[bidx[i]] + rank[i]``
    (its bucket's first row for this range, plus its rank among the range's particles there)."""
    for i in range(i0, i1):
        k = offsets[bidx[i]] + rank[i]
        order[k] = i
        xr[k, 0] = x[i, 0]
        xr[k, 1] = x[i, 1]
        xr[k, 2] = x[i, 2]
        xr[k, 3] = r[i]
        ss[k] = asleep[i]
        skey[k] = cell[i]


@njit
def build_grid(x, r, asleep, lo, inv_h, dims, dense, mask, rowmap, zrun, nbuckets, track_awake,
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
        cx, cy, cz = cell_of(x, i, lo, inv_h, nx, ny, nz)
        b = bucket_of(cx, cy, cz, nx, ny, dense, mask, rowmap, zrun, nz)
        cell[i] = encode(cx, cy, cz)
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
    _scatter_sorted(0, n, start, bidx, rank, x, r, asleep, cell, order, skey, xr, ss)


@njit(parallel=True)
def build_grid_parallel(x, r, asleep, lo, inv_h, dims, dense, mask, rowmap, zrun, nbuckets,
                         cell, bidx, start, start1, rank, order, skey, xr, ss):  # pragma: no cover - compiled
    """:func:`build_grid` in two halves of the particle indices at once, when nobody sleeps.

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
            cx, cy, cz = cell_of(x, i, lo, inv_h, nx, ny, nz)
            b = bucket_of(cx, cy, cz, nx, ny, dense, mask, rowmap, zrun, nz)
            cell[i] = encode(cx, cy, cz)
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
        _scatter_sorted(part * n // 2, (part + 1) * n // 2, offsets, bidx, rank, x, r, asleep, cell, order, skey,
                        xr, ss)


@njit
def snap_to_cells(skey, bounds):  # pragma: no cover - compiled
    """Move each inner chunk bound ``bounds[1:-1]`` forward to the first sorted row that starts a
    cell (``skey`` changes there), or to the end: chunks then hold whole cells. Bounds stay ordered."""
    n = skey.shape[0]
    for c in range(1, bounds.shape[0] - 1):
        k = max(bounds[c], bounds[c - 1])
        while 0 < k < n and skey[k] == skey[k - 1]:
            k += 1
        bounds[c] = k


@njit
def mark_halves(order, n, part):  # pragma: no cover - compiled
    """``part[order[k]]`` = 0 for the first half of the sorted order (k < n // 2), 1 for the rest."""
    for k in range(n):
        part[order[k]] = 0 if k < n // 2 else 1
