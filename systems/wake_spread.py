"""Waking spreads through touching sleepers within the substep of the wake.

The narrowphase wakes a sleeper that an awake particle hits, pushes or leaves
(:func:`systems.narrowphase._wake`). Its sleeping neighbours are a problem in that very substep:
the broadphase reports no pair of two sleepers, so the woken particle has no contact with them,
and were it given one, they would be immovable (a sleeper's inverse mass counts as 0). A hit on a
row of touching sleepers then rebounds as from a wall, and momentum is lost to it: a ball into
four touching equal sleepers (e = 0) stops or comes back with the row still, where awake the five
go on together.

So the wake spreads, within the same substep, through contacts among sleepers, ``depth``
contact layers deep (:func:`spread_wake`):

* layer 0: the sleepers the narrowphase woke;
* layer k + 1: every movable sleeper touching a particle of layer k (centres closer than
  ``r_a + r_b + margin``, the broadphase's contact cutoff), for k < ``depth``.

Then it returns the contact pairs that the broadphase could not report: every pair of two
particles that slept through the broadphase, at least one of them woken, closer than
``r_a + r_b + margin`` (two woken) or ``r_a + r_b + margin + wake_margin`` (a woken one and
one still asleep, the broadphase's sleeper-awake cutoff). The narrowphase solves them with the
rest. A woken particle's pairs with awake ones were reported already (sleeper-awake pairs).
Sleepers beyond ``depth`` layers stay immovable for this substep; the woken ones move against
them and wake them in the next substeps if fast enough (the narrowphase's ``wake_speed``).
Immovable sleepers (inverse mass 0, static scenery) never wake, but their pairs with woken
particles are returned (they hold what rests on them).

Every woken sleeper wakes its neighbours whatever its own speed: it has none yet (a sleeper's
velocity is 0 until the solve), and a disturbance that reached it reaches what it rests on or
against. The cost is that a deposit woken at one point is awake ``depth`` layers around it until it
falls asleep again (its rest window, the sleep system's ``time``).

**Woken in the substep, they fall as if integrated.** The sleepers woken here (and the ones the
narrowphase woke) sat out this substep's integration, so the narrowphase moves them as integrate
would have from rest (v + g h, and the scheme's drift; gravity only) before it solves: their
supports' impulses then hold their weight and they get their ground rows. (Without that fall the
woken layers' impulses relaxed away in the substep of the wake, and they sagged after it, waking
the heap under them.)

**Only with kept impulses.** The narrowphase spreads a wake only with ``keep_sleeping`` (its
``wake_depth``; without, no spread): the woken layers' contacts with each other must start from
the impulses they slept with. Started cold, layers woken at once sag under their weight before
their contacts take it up, and disturb the heap around them more than the wake itself would.

**How the neighbours are found**, without a grid of all the sleepers: cells of edge
``h = (2 r_max + margin + wake_margin)(1 + 1e-6)`` (``r_max`` the largest radius of a sleeper;
two particles within a pair's cutoff lie in the same or adjacent cells), counted along each axis
from half of :data:`AXIS_CELLS` cells below the first seed (a sleeper farther out is clamped into
the edge cell: still exact, the edge only crowded, and out of any wake's reach unless seeds lie a
million cells apart). A pass over the particles finds ``r_max`` and the seeds; a second marks, in
a hashed bit table of :data:`TABLE_PER_MARK` slots per mark, every cell within ``depth + 1`` cells
of a seed (a particle of layer k is at most k cells from layer 0, its
partners one cell farther); a third keeps the sleepers in marked cells (a hash collision keeps one
out of reach: with at most 1/16 of the slots set, rarely). When the seeds' marks would outnumber
the particles, every sleeper is kept instead.

The kept ones are copied cell by cell into a local array of (x, y, z, r), the cells in the order
of their packed key ``(cz, cy, cx)``: rows of cells along x, row after row, so the three cells
``dx = -1, 0, 1`` of a row are one run of that array and a particle's 27 cells are nine runs, and
particles close in space are close in memory. The cells are grouped through a hashed bucket per
particle (linear) and then sorted by key (the cells only, fewer than the particles); each cell's
nine runs come from one walk along the sorted keys per row offset. The layers are then found
breadth first, one layer after the other, each in memory order, and then the pairs, each pair
found from both of its particles and kept from one. The tests inside a run are branch-free: a
run is read in sequence at a few ns per candidate (a branch per candidate, mispredicted at
random, cost as much as the reads). A particle the layers grow from keeps the neighbours within
the larger pair cutoff it met, so the pairs pass scans only the last layer's cells.

Cost: nothing in a substep that woke nobody; else three passes over the particles plus the search
among those kept (``python -m benchmarks.dense_slope --n 100000 --settled --disturb 1000`` times the
step of a wake from 1,000 sleepers in a settled deposit). Everything is in index and key order, so
the result is the same on every run and any thread count.
"""

from __future__ import annotations

import math

import numpy as np

from engine.jit import njit
from systems.grid_sort import spatial_hash

__all__ = ["spread_wake"]

#: Relative enlargement of the cell, so rounding never puts two particles within a cutoff two cells apart.
CELL_GUARD = 1e-6
#: Bits per axis of a packed cell key ``(cz << 42) | (cy << 21) | cx``.
AXIS_BITS = 21
#: Cells per axis: coordinates 1 .. AXIS_CELLS, so a neighbour's (0 .. AXIS_CELLS + 1) never carries
#: into the next axis' bits and key + (dz << 42) + (dy << 21) + dx is the neighbour's key.
AXIS_CELLS = (1 << AXIS_BITS) - 3
#: One axis' bits of a packed cell key.
AXIS_MASK = (1 << AXIS_BITS) - 1

#: Slots of the hashed mark table per mark: at most 1/16 of them are set, so a sleeper out of reach
#: is kept by chance with a probability of 1/16 at most.
TABLE_PER_MARK = 16


@njit(inline="always")
def _axis(value, lo, inv_h):  # pragma: no cover - compiled
    """The cell coordinate 1 .. AXIS_CELLS of ``value`` (m) along an axis starting at ``lo``."""
    c = math.floor((value - lo) * inv_h)
    return np.int64(min(max(c, 0.0), AXIS_CELLS - 1.0)) + 1


@njit(inline="always")
def _key(cx, cy, cz):  # pragma: no cover - compiled
    return (cz << (2 * AXIS_BITS)) | (cy << AXIS_BITS) | cx


@njit
def _pow2_at_least(k):  # pragma: no cover - compiled
    size = 1024
    while size < k:
        size *= 2
    return size


@njit
def _grown(a, size):  # pragma: no cover - compiled
    """``a`` copied into a new array of ``size`` entries."""
    out = np.empty(size, dtype=a.dtype)
    out[: a.shape[0]] = a
    return out


@njit
def _cells_by_key(keys, gmask):  # pragma: no cover - compiled
    """The kept particles (cell ``keys[t]``, index order) grouped into their cells, the cells in key order.

    Returns (cell_of, ckey): kept particle t is in cell ``cell_of[t]``, cell c has key ``ckey[c]``
    (ascending). Particles are grouped by hashed bucket first (a counting sort, linear), the
    distinct cells of each bucket found by comparing keys (a bucket holds few cells), then only
    the cells are sorted (fewer than the particles)."""
    k = keys.shape[0]
    size = gmask + 1
    bucket = np.empty(k, dtype=np.int64)
    start = np.zeros(size + 1, dtype=np.int64)
    for t in range(k):
        key = keys[t]
        bucket[t] = spatial_hash(key & AXIS_MASK, (key >> AXIS_BITS) & AXIS_MASK, key >> (2 * AXIS_BITS), gmask)
        start[bucket[t] + 1] += 1
    for b in range(size):
        start[b + 1] += start[b]
    fill = start[:size].copy()
    rows = np.empty(k, dtype=np.int64)  # kept t, bucket by bucket
    for t in range(k):
        rows[fill[bucket[t]]] = t
        fill[bucket[t]] += 1
    cell_of = np.empty(k, dtype=np.int64)
    ckey = np.empty(k, dtype=np.int64)
    cells = 0
    for b in range(size):
        first = cells
        for u in range(start[b], start[b + 1]):
            t = rows[u]
            cell_of[t] = -1
            for o in range(first, cells):
                if ckey[o] == keys[t]:
                    cell_of[t] = o
                    break
            if cell_of[t] < 0:
                ckey[cells] = keys[t]
                cell_of[t] = cells
                cells += 1
    order = np.argsort(ckey[:cells])  # (the keys are distinct: any sort gives this order)
    rank = np.empty(cells, dtype=np.int64)
    for c in range(cells):
        rank[order[c]] = c
    for t in range(k):
        cell_of[t] = rank[cell_of[t]]
    return cell_of, ckey[:cells][order]


@njit
def _runs_around(ckey, cstart):  # pragma: no cover - compiled
    """For each cell c (keys ``ckey`` ascending, particles ``cstart[c] .. cstart[c + 1] - 1``), the
    particles of the 27 cells around and with it as 9 runs, one per row (dz, dy) in that order:
    ``runs[c, 2 o] .. runs[c, 2 o + 1] - 1`` for o = 3 (dz + 1) + (dy + 1). The cells dx = -1, 0, 1 of
    a row are neighbours in key order, so their particles are one run, in that order. One pointer per
    row walks the keys once (the rows' keys grow with c's)."""
    cells = ckey.shape[0]
    runs = np.empty((cells, 18), dtype=np.int64)
    at = np.zeros(9, dtype=np.int64)
    for c in range(cells):
        for o in range(9):
            dz, dy = o // 3 - 1, o % 3 - 1
            centre = ckey[c] + (dz << (2 * AXIS_BITS)) + (dy << AXIS_BITS)
            p = at[o]
            while p < cells and ckey[p] < centre - 1:
                p += 1
            at[o] = p
            q = p
            while q < cells and ckey[q] <= centre + 1:
                q += 1
            runs[c, 2 * o] = cstart[p]
            runs[c, 2 * o + 1] = cstart[q]
    return runs


@njit
def _spread(x, r, w, asleep, rest_time, slept, depth, margin, wake_margin):  # pragma: no cover - compiled
    """The kernel of :func:`spread_wake`: returns (pair i, pair j, newly woken count)."""
    n = x.shape[0]
    # the cell: the largest sleeper's radius, both cutoffs; the first seed with a finite centre
    rmax = 0.0
    seeds = 0
    first = -1
    for i in range(n):
        if slept[i]:
            if r[i] > rmax:
                rmax = r[i]
            if not asleep[i]:
                seeds += 1
                if first < 0 and math.isfinite(x[i, 0] + x[i, 1] + x[i, 2]):
                    first = i
    empty = np.zeros(0, dtype=np.int32)
    if seeds == 0 or first < 0:
        return empty, empty, 0
    h = (2.0 * rmax + margin + wake_margin) * (1.0 + CELL_GUARD)
    if not (h > 0.0 and math.isfinite(h)):
        return empty, empty, 0  # (points with no margin: nothing is within a cutoff of 0)
    inv_h = 1.0 / h
    # cells counted from half the key's range below the first seed: the AXIS_CELLS cells around it
    # are exact, a particle farther out on an axis is clamped into the edge cell (still exact: two
    # particles within a cutoff stay in the same or adjacent cells; only the edge gets crowded)
    lo = np.empty(3)
    for a in range(3):
        lo[a] = x[first, a] - (AXIS_CELLS // 2) * h
    reach = depth + 1  # cells around a seed in which its layers and their partners lie
    side = 2 * reach + 1
    # keep the sleepers near a seed (or all of them when the seeds' marks would outnumber the
    # particles); the table has 16 slots per mark, so a sleeper out of reach is kept by chance rarely
    marked = seeds * side * side * side
    keep_all = marked > n  # (then the marks would cost more than the grid they save)
    marks = np.zeros(1 if keep_all else _pow2_at_least(TABLE_PER_MARK * marked), dtype=np.bool_)
    mask = marks.shape[0] - 1
    if not keep_all:
        for i in range(n):
            if slept[i] and not asleep[i] and math.isfinite(x[i, 0] + x[i, 1] + x[i, 2]):
                cx, cy, cz = _axis(x[i, 0], lo[0], inv_h), _axis(x[i, 1], lo[1], inv_h), _axis(x[i, 2], lo[2], inv_h)
                for dz in range(-reach, reach + 1):
                    for dy in range(-reach, reach + 1):
                        for dx in range(-reach, reach + 1):
                            marks[spatial_hash(cx + dx, cy + dy, cz + dz, mask)] = True
    near = np.empty(n, dtype=np.int64)
    keys = np.empty(n, dtype=np.int64)
    k = 0
    for i in range(n):
        if not slept[i] or not math.isfinite(x[i, 0] + x[i, 1] + x[i, 2]):
            continue
        cx, cy, cz = _axis(x[i, 0], lo[0], inv_h), _axis(x[i, 1], lo[1], inv_h), _axis(x[i, 2], lo[2], inv_h)
        if keep_all or marks[spatial_hash(cx, cy, cz, mask)]:
            near[k] = i
            keys[k] = _key(cx, cy, cz)
            k += 1
    # the kept particles copied cell by cell, cells in key order (rows of cells along x, row after
    # row, plane after plane), index order inside a cell: place s holds (x, y, z, r) in xr[s], its row
    # orig[s], whether immovable fixed[s]; cell c holds places cstart[c] .. cstart[c + 1] - 1
    cell_of, ckey = _cells_by_key(keys[:k], _pow2_at_least(2 * k) - 1)
    cells = ckey.shape[0]
    cstart = np.zeros(cells + 1, dtype=np.int64)
    for t in range(k):
        cstart[cell_of[t] + 1] += 1
    for c in range(cells):
        cstart[c + 1] += cstart[c]
    cfill = cstart[:cells].copy()
    orig = np.empty(k, dtype=np.int64)
    scell = np.empty(k, dtype=np.int64)
    xr = np.empty((k, 4))
    fixed = np.empty(k, dtype=np.bool_)
    layer = np.full(k, -1, dtype=np.int64)  # contact layers from the seeds (-1: not reached)
    for t in range(k):  # (t in index order: stable)
        s = cfill[cell_of[t]]
        cfill[cell_of[t]] += 1
        i = near[t]
        orig[s] = i
        scell[s] = cell_of[t]
        xr[s, 0], xr[s, 1], xr[s, 2], xr[s, 3] = x[i, 0], x[i, 1], x[i, 2], r[i]
        fixed[s] = w[i] == 0.0
        if not asleep[i]:
            layer[s] = 0  # the seeds
    runs = _runs_around(ckey, cstart)
    # layer by layer (breadth first), each in place order: a particle's candidates are the particles
    # of the 27 cells around its own, in (dz, dy, dx) order, index order inside a cell (itself too);
    # each particle the layers grow from keeps those within the larger pair cutoff (near_list)
    woken = 0
    near_first = np.full(k, -1, dtype=np.int64)
    near_count = np.zeros(k, dtype=np.int64)
    near_list = np.empty(max(64, 8 * k), dtype=np.int64)
    near_used = 0
    for grow in range(depth):
        reached = 0
        for q in range(k):
            if layer[q] != grow:
                continue
            near_first[q] = near_used
            xa, ya, za, ra = xr[q, 0], xr[q, 1], xr[q, 2], xr[q, 3]
            c = scell[q]
            for o in range(9):
                first, last = runs[c, 2 * o], runs[c, 2 * o + 1]
                if near_used + last - first > near_list.shape[0]:
                    near_list = _grown(near_list, 2 * (near_used + last - first))
                for t in range(first, last):  # (branch-free but for a wake: the tests are data, not order)
                    d0 = xr[t, 0] - xa
                    d1 = xr[t, 1] - ya
                    d2 = xr[t, 2] - za
                    dist2 = d0 * d0 + d1 * d1 + d2 * d2
                    widest = ra + xr[t, 3] + margin + wake_margin  # (at least either cutoff of the pairs below)
                    near_list[near_used] = t
                    near_used += (t != q) & (dist2 < widest * widest)
                    cut = ra + xr[t, 3] + margin
                    # not reached already, not static scenery (never woken), touching
                    if (layer[t] < 0) & (not fixed[t]) & (dist2 < cut * cut):
                        layer[t] = grow + 1
                        asleep[orig[t]] = False
                        rest_time[orig[t]] = 0.0
                        reached += 1
            near_count[q] = near_used - near_first[q]
        woken += reached
        if reached == 0:
            break
    # the pairs, in place order, each from its woken end (two woken: from the lower index), into
    # buffers that grow; a particle the layers grew from has its candidates within reach listed
    cap = 8 * k + 64
    pi = np.empty(cap, dtype=np.int32)
    pj = np.empty(cap, dtype=np.int32)
    m = 0
    for p in range(k):
        if layer[p] < 0:
            continue
        a = orig[p]
        xa, ya, za, ra = xr[p, 0], xr[p, 1], xr[p, 2], xr[p, 3]
        listed = near_first[p] >= 0
        for o in range(1 if listed else 9):
            if listed:
                first, last = near_first[p], near_first[p] + near_count[p]
            else:
                first, last = runs[scell[p], 2 * o], runs[scell[p], 2 * o + 1]
            if m + last - first > cap:
                cap = 2 * (m + last - first)
                pi = _grown(pi, cap)
                pj = _grown(pj, cap)
            for u in range(first, last):  # (branch-free: each candidate is written, and kept or not)
                t = near_list[u] if listed else u
                c = orig[t]
                both = layer[t] >= 0
                d0 = xr[t, 0] - xa
                d1 = xr[t, 1] - ya
                d2 = xr[t, 2] - za
                cut = ra + xr[t, 3] + margin + (0.0 if both else wake_margin)
                pi[m] = min(a, c)
                pj[m] = max(a, c)
                # not itself, not a pair found from c's side (both woken, c the lower index), in reach
                m += (t != p) & ((not both) | (c > a)) & (d0 * d0 + d1 * d1 + d2 * d2 < cut * cut)
    return pi[:m], pj[:m], woken


def spread_wake(x: np.ndarray, r: np.ndarray, w: np.ndarray, asleep: np.ndarray, rest_time: np.ndarray,
                slept: np.ndarray, depth: int, margin: float, wake_margin: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Spread a wake ``depth`` contact layers through the sleepers; return their new pairs.

    ``slept``: who slept through the broadphase (bool per particle); those of them no longer
    ``asleep`` are the woken seeds. Sleepers woken here get ``asleep`` False and ``rest_time`` 0 (in
    place). ``margin``, ``wake_margin`` (m, >= 0 as its parameters are): the broadphase's. Returns
    ``(i, j, woken)``: the pairs (int32, ``i < j``) of two particles in ``slept``, at least one now
    awake, that the narrowphase must solve (see the module docstring), and how many sleepers woke
    here.
    """
    return _spread(x, r, w, asleep, rest_time, slept, int(depth), float(margin), float(wake_margin))
