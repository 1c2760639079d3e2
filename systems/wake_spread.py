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
two particles within a pair's cutoff lie in the same or adjacent cells). A pass over the particles
finds ``r_max`` and the seeds; a second marks, in a hashed bit table of :data:`TABLE_PER_MARK`
slots per mark, every cell within ``depth + 1`` cells of a seed (a particle of layer k is at most k
cells from layer 0, its partners one cell farther); a third keeps the sleepers in marked cells
(a hash collision keeps one out of reach: with at most 1/16 of the slots set, rarely). Those are
sorted into a small hashed grid (counting sort), in which the layers are found breadth first and
then the pairs, each pair found from both of its particles and kept from one (exact cell keys
are compared, so collisions cost time only). The particles of a cell share its neighbour list (the
27 cells' particles), found once, for both passes; a particle the layers grow from keeps the
neighbours within the larger pair cutoff it met, so the pairs pass scans only the last layer's
cells. When the seeds' marks would outnumber the particles,
every sleeper is kept instead and gridded. Cost: nothing in
a substep that woke nobody; else three passes over the particles plus the search among those kept,
which reads its grid in breadth-first order, not in memory order. The order of everything is the
index order, so the result is the same on every run and any thread count.
"""

from __future__ import annotations

import math

import numpy as np

from engine.jit import njit
from systems.grid_sort import spatial_hash

__all__ = ["spread_wake"]

#: Relative enlargement of the cell, so rounding never puts two particles within a cutoff two cells apart.
CELL_GUARD = 1e-6
#: Cell coordinates are clamped to +-2^40 (a far-away cell only shares a bucket with another: still exact).
CELL_CLAMP = float(1 << 40)

#: Slots of the hashed mark table per mark: at most 1/16 of them are set, so a sleeper out of reach
#: is kept by chance with a probability of 1/16 at most.
TABLE_PER_MARK = 16


@njit(inline="always")
def _axis(value, inv_h):  # pragma: no cover - compiled
    c = min(max(value * inv_h, -CELL_CLAMP), CELL_CLAMP)
    return np.int64(math.floor(c))


@njit
def _pow2_at_least(k):  # pragma: no cover - compiled
    size = 1024
    while size < k:
        size *= 2
    return size


@njit(inline="always")
def _neighbours(q, cell, start, rows, gmask, found):  # pragma: no cover - compiled
    """Write into ``found`` the local indices of the particles in the 27 cells around (and in)
    local particle q's cell, q itself included; returns how many (a bucket's other cells, hash
    collisions, are left out by their exact cell)."""
    k = 0
    for dz in range(-1, 2):
        for dy in range(-1, 2):
            for dx in range(-1, 2):
                cx, cy, cz = cell[q, 0] + dx, cell[q, 1] + dy, cell[q, 2] + dz
                b = spatial_hash(cx, cy, cz, gmask)
                for s in range(start[b], start[b + 1]):
                    t = rows[s]
                    if cell[t, 0] == cx and cell[t, 1] == cy and cell[t, 2] == cz:
                        found[k] = t
                        k += 1
    return k


@njit
def _grown(a, size):  # pragma: no cover - compiled
    """``a`` copied into a new array of ``size`` entries."""
    out = np.empty(size, dtype=a.dtype)
    out[: a.shape[0]] = a
    return out


@njit
def _candidates(q, cell, cell_of, start, rows, gmask, found, listed, listed_n, lists, used):  # pragma: no cover
    """Local particle q's neighbours (the particles in the 27 cells around its own, :func:`_neighbours`,
    in that order): its cell's list, found the first time one of the cell's particles asks and kept
    in ``lists`` (grown when full; ``used`` entries taken). Returns (lists, used, first, count)."""
    cid = cell_of[q]
    if listed[cid] < 0:
        count = _neighbours(q, cell, start, rows, gmask, found)
        if used + count > lists.shape[0]:
            lists = _grown(lists, 2 * (used + count))
        lists[used : used + count] = found[:count]
        listed[cid] = used
        listed_n[cid] = count
        used += count
    return lists, used, listed[cid], listed_n[cid]


@njit
def _spread(x, r, w, asleep, rest_time, slept, depth, margin, wake_margin):  # pragma: no cover - compiled
    """The kernel of :func:`spread_wake`: returns (pair i, pair j, newly woken count)."""
    n = x.shape[0]
    # the cell: the largest sleeper's radius, both cutoffs
    rmax = 0.0
    seeds = 0
    for i in range(n):
        if slept[i]:
            if r[i] > rmax:
                rmax = r[i]
            if not asleep[i]:
                seeds += 1
    empty = np.zeros(0, dtype=np.int32)
    if seeds == 0:
        return empty, empty, 0
    h = (2.0 * rmax + margin + wake_margin) * (1.0 + CELL_GUARD)
    if not h > 0.0:
        return empty, empty, 0  # (points with no margin: nothing is within a cutoff of 0)
    inv_h = 1.0 / h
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
                cx, cy, cz = _axis(x[i, 0], inv_h), _axis(x[i, 1], inv_h), _axis(x[i, 2], inv_h)
                for dz in range(-reach, reach + 1):
                    for dy in range(-reach, reach + 1):
                        for dx in range(-reach, reach + 1):
                            marks[spatial_hash(cx + dx, cy + dy, cz + dz, mask)] = True
    near = np.empty(n, dtype=np.int64)
    k = 0
    for i in range(n):
        if not slept[i] or not math.isfinite(x[i, 0] + x[i, 1] + x[i, 2]):
            continue
        if keep_all or marks[spatial_hash(_axis(x[i, 0], inv_h), _axis(x[i, 1], inv_h), _axis(x[i, 2], inv_h),
                                          mask)]:
            near[k] = i
            k += 1
    # a hashed grid over them: bucket b holds local rows start[b] .. start[b + 1] - 1
    size = _pow2_at_least(2 * k)
    gmask = size - 1
    cell = np.empty((k, 3), dtype=np.int64)
    bucket = np.empty(k, dtype=np.int64)
    start = np.zeros(size + 1, dtype=np.int64)
    for t in range(k):
        i = near[t]
        cell[t, 0], cell[t, 1], cell[t, 2] = _axis(x[i, 0], inv_h), _axis(x[i, 1], inv_h), _axis(x[i, 2], inv_h)
        bucket[t] = spatial_hash(cell[t, 0], cell[t, 1], cell[t, 2], gmask)
        start[bucket[t] + 1] += 1
    for b in range(size):
        start[b + 1] += start[b]
    fill = start[:size].copy()
    rows = np.empty(k, dtype=np.int64)  # local indices, bucket by bucket, index order inside a bucket
    for t in range(k):
        rows[fill[bucket[t]]] = t
        fill[bucket[t]] += 1
    # each kept particle's cell as a number (the cells of a bucket numbered in the order they come):
    # the particles of a cell share their neighbour list, found once (_candidates)
    cell_of = np.empty(k, dtype=np.int64)
    cells = 0
    seen = np.empty(k, dtype=np.int64)  # one particle of each cell met so far in the bucket
    for b in range(size):
        distinct = 0
        for u in range(start[b], start[b + 1]):
            t = rows[u]
            cell_of[t] = -1
            for v in range(distinct):  # (a bucket holds few cells, however many particles)
                o = seen[v]
                if cell[o, 0] == cell[t, 0] and cell[o, 1] == cell[t, 1] and cell[o, 2] == cell[t, 2]:
                    cell_of[t] = cell_of[o]
                    break
            if cell_of[t] < 0:
                cell_of[t] = cells
                cells += 1
                seen[distinct] = t
                distinct += 1
    listed = np.full(cells, -1, dtype=np.int64)  # where a cell's neighbour list starts in `lists`
    listed_n = np.zeros(cells, dtype=np.int64)
    lists = np.empty(max(64, 4 * k), dtype=np.int64)  # (grown when needed; at most 27 k entries)
    used = 0
    # breadth first: layer 0 the woken seeds (index order), then outwards
    layer = np.full(k, -1, dtype=np.int64)
    queue = np.empty(k, dtype=np.int64)
    head = tail = 0
    for t in range(k):
        if not asleep[near[t]]:
            layer[t] = 0
            queue[tail] = t
            tail += 1
    woken = 0
    found = np.empty(k, dtype=np.int64)  # a particle's neighbours: local indices in its 27 cells
    # for each particle the layers grow from, its neighbours within the larger pair cutoff
    near_first = np.full(k, -1, dtype=np.int64)
    near_count = np.zeros(k, dtype=np.int64)
    near_list = np.empty(max(64, 8 * k), dtype=np.int64)
    near_used = 0
    while head < tail:
        q = queue[head]
        head += 1
        if layer[q] >= depth:
            continue
        a = near[q]
        lists, used, first, count = _candidates(q, cell, cell_of, start, rows, gmask, found, listed, listed_n, lists,
                                                used)
        if near_used + count > near_list.shape[0]:
            near_list = _grown(near_list, 2 * (near_used + count))
        near_first[q] = near_used
        for f in range(first, first + count):
            t = lists[f]
            c = near[t]
            d0 = x[c, 0] - x[a, 0]
            d1 = x[c, 1] - x[a, 1]
            d2 = x[c, 2] - x[a, 2]
            dist2 = d0 * d0 + d1 * d1 + d2 * d2
            widest = r[a] + r[c] + margin + wake_margin  # (at least either cutoff of the pairs below)
            if t != q and dist2 < widest * widest:
                near_list[near_used] = t
                near_used += 1
            if layer[t] >= 0 or w[c] == 0.0:
                continue  # woken already, or static scenery (never woken)
            cut = r[a] + r[c] + margin
            if dist2 < cut * cut:
                layer[t] = layer[q] + 1
                asleep[c] = False
                rest_time[c] = 0.0
                queue[tail] = t
                tail += 1
                woken += 1
        near_count[q] = near_used - near_first[q]
    # the pairs, each from its woken end (two woken: from the lower index), into buffers that grow;
    # a particle the layers grew from has its candidates within reach listed already (in order)
    cap = 8 * tail + 64
    pi = np.empty(cap, dtype=np.int32)
    pj = np.empty(cap, dtype=np.int32)
    m = 0
    for e in range(tail):
        p = queue[e]
        a = near[p]
        if near_first[p] >= 0:
            source, first, count = near_list, near_first[p], near_count[p]
        else:
            lists, used, first, count = _candidates(p, cell, cell_of, start, rows, gmask, found, listed, listed_n,
                                                    lists, used)
            source = lists
        for f in range(first, first + count):
            t = source[f]
            c = near[t]
            both = layer[t] >= 0
            if t == p or (both and c < a):
                continue  # itself, or a pair found from c's side
            d0 = x[c, 0] - x[a, 0]
            d1 = x[c, 1] - x[a, 1]
            d2 = x[c, 2] - x[a, 2]
            cut = r[a] + r[c] + margin + (0.0 if both else wake_margin)
            if d0 * d0 + d1 * d1 + d2 * d2 < cut * cut:
                if m == cap:
                    cap *= 2
                    pi = _grown(pi, cap)
                    pj = _grown(pj, cap)
                pi[m] = min(a, c)
                pj[m] = max(a, c)
                m += 1
    pi = pi[:m]
    pj = pj[:m]
    return pi, pj, woken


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
