"""The broadphase's pair loops over a sorted grid (the kernels of :mod:`systems.broadphase`).

Given the counting sort of :mod:`systems.grid_sort`, each loop finds the pairs of
a chunk of sorted particles and writes them into the chunk's own slice of the
output (:func:`pairs_serial`, :func:`pairs_parallel`; :func:`compact` joins the
slices in chunk order, so the pairs and their order do not depend on the thread
count). Three loops, one test: the same float64 distance test as brute force.

**Groups.** The sorted order is cut in two halves at ``split`` (two slabs of
space, see :mod:`systems.broadphase`). A pair with both particles in one half goes to
the front of its chunk's slice, one that straddles the cut to the back
(:func:`_emit`), and :func:`compact` writes all half-0 pairs, then all half-1
pairs, then the straddling ones, each in the order they were found: the
narrowphase's three groups, with no pass of its own to sort them.

* :func:`cell_chunk`: a dense grid, cell by cell, the candidates shared by a
  cell's particles and tested in a vector loop (cells where everything sleeps
  skipped);
* :func:`particle_chunk`: a dense grid, particle by particle, skipping cells out
  of reach: for the cells :func:`cell_chunk` finds too crowded for its buffer;
* :func:`hashed_chunk`: a hashed grid, the 14 stencil cells one by one.
"""

from __future__ import annotations

import numpy as np

from engine.bits import bit_index
from engine.jit import njit, prange
from systems.grid_sort import NO_ROWS, bucket_of, decode, encode, row_span

__all__ = ["CELL_CANDIDATES", "cell_chunk", "compact", "hashed_chunk", "pairs_parallel", "pairs_serial",
           "particle_chunk"]


@njit(inline="always")
def _prober(k, xr, ss, skey):  # pragma: no cover - compiled
    """Sorted particle k as the one looking for partners: its cell (cx, cy, cz), its centre, its
    radius (m) and its sleep flag.

    Every pair test below reaches ``(r_k + r_m) + margin``, summed in that order: the radius sum is
    the same bits whichever of the two is k, so the answer does not depend on the particles' row
    order, and it is the brute force's and the narrowphase's sum (``r_i + r_j + margin``) to the
    last bit. ``(r_k + margin) + r_m`` can round the other way at the cutoff."""
    cx, cy, cz = decode(skey[k])
    return cx, cy, cz, xr[k, 0], xr[k, 1], xr[k, 2], xr[k, 3], ss[k]


@njit(inline="always")
def _emit(pi, pj, out0, cap, front, back, low, a, b, ka, kb, split):  # pragma: no cover - compiled
    """Report pair (a, b) (collision indices) of the sorted particles at ka and kb into the slice
    ``pi/pj[out0 : out0 + cap]``: at the front when both lie on one side of ``split``, else at the
    back (filled from the end). ``front``, ``back``: pairs so far (written while they fit, counted
    on past ``cap`` so the caller can grow and redo); ``low``: front pairs in the lower half.
    Returns the three counts."""
    lo = min(a, b)
    hi = max(a, b)
    below = ka < split
    if below == (kb < split):
        if front + back < cap:
            pi[out0 + front] = lo
            pj[out0 + front] = hi
        front += 1
        if below:
            low += 1
    else:
        if front + back < cap:
            pi[out0 + cap - 1 - back] = lo
            pj[out0 + cap - 1 - back] = hi
        back += 1
    return front, back, low


@njit
def particle_chunk(k0, k1, out0, cap, xr, ss, skey, order, start, awake_upto, dims, rowmap, zrun,
                 margin, wake, lo, inv_h, far, pi, pj, split, front, back, low):  # pragma: no cover
    """Dense grid: pairs found from sorted particles k0..k1-1, written to pi/pj[out0 : out0 + cap]
    (:func:`_emit`, starting from the counts ``front``, ``back``, ``low`` already there).

    Returns the counts (front, back, low) (even past ``cap``, so the caller can grow and redo).
    The cells of a row along x are consecutive buckets (over the row's span, see
    :func:`systems.grid_sort.bucket_of`), so the half stencil is five runs of buckets:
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
    for k in range(k0, k1):
        cx, cy, cz, xk0, xk1, xk2, rk, sk = _prober(k, xr, ss, skey)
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
                first, _, rhi = row_span(nx, ny, nz, cy, cz, rowmap)
                b0 = first + cx
                b1 = first + min(xb, rhi) + 1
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
                first, rlo, rhi = row_span(nx, ny, nz, ay, az, rowmap)
                a0 = max(xa, rlo)
                a1 = min(xb, rhi)
                if a0 > a1:
                    continue  # outside the grid, an empty row, or no cell of it within reach
                b0 = first + a0
                b1 = first + a1 + 1
                m0 = start[b0]
            if sk and awake_upto[b1] - awake_upto[b0] == 0:
                continue  # a sleeper needs no partner from buckets where everything sleeps
            m1 = start[b1]
            if wake == 0.0 and not sk and not (k < split <= m1 - 1):
                # the common case (an awake particle, no wake margin, the run on its side of the
                # split: partners lie after k), as a tight loop: unsigned indices (no negative-index
                # fix-up), the same test as below, every pair to the front
                below = k < split
                for mm in range(m1 - m0):
                    m = np.uint64(m0 + mm)
                    d0 = xr[m, 0] - xk0
                    d1 = xr[m, 1] - xk1
                    d2 = xr[m, 2] - xk2
                    cut = (rk + xr[m, 3]) + margin
                    if d0 * d0 + d1 * d1 + d2 * d2 < cut * cut:
                        if front + back < cap:  # (i, j) with i < j in the collision index space
                            pi[out0 + front] = min(order[k], order[m])
                            pj[out0 + front] = max(order[k], order[m])
                        front += 1
                        low += below
                continue
            for m in range(m0, m1):
                d0 = xr[m, 0] - xk0
                d1 = xr[m, 1] - xk1
                d2 = xr[m, 2] - xk2
                cut = (rk + xr[m, 3]) + margin
                if wake > 0.0 and sk != ss[m]:
                    cut += wake  # sleeper-awake pairs are reported a little early (see wake_margin)
                if d0 * d0 + d1 * d1 + d2 * d2 < cut * cut:
                    if sk and ss[m]:
                        continue  # two sleepers: no work
                    front, back, low = _emit(pi, pj, out0, cap, front, back, low, order[k], order[m], k, m, split)
    return front, back, low


@njit
def hashed_chunk(k0, k1, out0, cap, xr, ss, skey, order, start, awake_upto, dims, mask,
                  margin, wake, stencil, pi, pj, split):  # pragma: no cover - compiled
    """Hashed grid: like :func:`particle_chunk`, visiting the 14 stencil cells one by one.

    A bucket may hold several cells, so each partner's exact cell key is compared.
    """
    nx, ny, nz = dims[0], dims[1], dims[2]
    front = back = low = 0
    for k in range(k0, k1):
        cx, cy, cz, xk0, xk1, xk2, rk, sk = _prober(k, xr, ss, skey)
        for s in range(stencil.shape[0]):
            ax = cx + stencil[s, 0]
            ay = cy + stencil[s, 1]
            az = cz + stencil[s, 2]
            if ax < 0 or ay < 0 or az < 0 or ax >= nx or ay >= ny or az >= nz:
                continue
            b = bucket_of(ax, ay, az, nx, ny, False, mask, NO_ROWS)
            if sk and awake_upto[b + 1] - awake_upto[b] == 0:
                continue
            want = encode(ax, ay, az)
            m0 = k + 1 if s == 0 else start[b]
            m1 = start[b + 1]
            for m in range(m0, m1):
                if skey[m] != want:
                    continue  # another cell hashed into the same bucket
                d0 = xr[m, 0] - xk0
                d1 = xr[m, 1] - xk1
                d2 = xr[m, 2] - xk2
                cut = (rk + xr[m, 3]) + margin
                if wake > 0.0 and sk != ss[m]:
                    cut += wake
                if d0 * d0 + d1 * d1 + d2 * d2 < cut * cut:
                    if sk and ss[m]:
                        continue
                    front, back, low = _emit(pi, pj, out0, cap, front, back, low, order[k], order[m], k, m, split)
    return front, back, low


#: candidates one cell's particles test at most in :func:`cell_chunk` (more: that cell goes the slow way)
CELL_CANDIDATES = 1024
#: rows of :func:`cell_chunk`'s candidate buffer: x, y, z, r and the sleep flag (1.0 asleep, else 0.0)
CAND_ROWS = 5


@njit(error_model="numpy", inline="always")
def _distance2(cand, q, xk0, xk1, xk2):  # pragma: no cover - compiled
    """|x_q - x_k|^2 of candidate q (columns of ``cand``), as dx*dx + dy*dy + dz*dz in float64."""
    d0 = cand[0, q] - xk0
    d1 = cand[1, q] - xk1
    d2 = cand[2, q] - xk2
    return d0 * d0 + d1 * d1 + d2 * d2


@njit(error_model="numpy")
def _hit_bits(cand, q0, count, xk0, xk1, xk2, rk, margin):  # pragma: no cover - compiled
    """Bit t set when candidate q0 + t (t < count <= 64) is within reach of particle k.

    The same test, in the same float64 arithmetic, as the pair loop of :func:`particle_chunk`; no
    branch and contiguous columns, so it compiles to vector instructions (four candidates each)."""
    bits = np.uint64(0)
    for t in range(count):
        q = np.uint64(q0 + t)
        cut = (rk + cand[3, q]) + margin
        bits |= np.uint64(_distance2(cand, q, xk0, xk1, xk2) < cut * cut) << np.uint64(t)
    return bits


@njit(error_model="numpy")
def _hit_bits_sleeping(cand, q0, count, xk0, xk1, xk2, rk, sk, margin, wake):  # pragma: no cover - compiled
    """:func:`_hit_bits` among sleepers: no bit for two sleepers (``sk``, ``cand[4]``: 1.0 asleep,
    else 0.0), and a sleeper-awake pair reaches ``wake`` farther, ``((r_k + r_q) + margin) + wake``:
    the float64 sum of :func:`particle_chunk` (adding ``wake * 0.0`` to the others changes no bit)."""
    bits = np.uint64(0)
    for t in range(count):
        q = np.uint64(q0 + t)
        sq = cand[4, q]
        cut = ((rk + cand[3, q]) + margin) + wake * abs(sk - sq)
        hit = np.uint64(_distance2(cand, q, xk0, xk1, xk2) < cut * cut) & np.uint64(sk * sq == 0.0)
        bits |= hit << np.uint64(t)
    return bits


@njit(error_model="numpy")
def cell_chunk(k0, k1, out0, cap, xr, ss, skey, order, start, awake_upto, dims, rowmap, zrun, margin, wake, lo,
                inv_h, far, pi, pj, split, track_awake):  # pragma: no cover - compiled
    """Dense grid: the pairs of sorted particles k0..k1-1 (whole cells), cell by cell.

    A cell's particles share their candidates: the cell itself and the next one along x, then the
    four half-stencil rows of three cells (as in :func:`particle_chunk`). They are copied once per
    cell into a small column buffer ``cand`` (the cell's own particles first), and particle p of
    the cell tests candidates p + 1 .. L - 1 in one branch-free vector loop that sets a bit per
    hit (:func:`_hit_bits`); the set bits are then read off in order. No cell-face pruning: twice
    the distance tests of :func:`particle_chunk`, each less than half as costly. Same pairs (the same
    float64 test, each pair once), in a different order. A cell with more than
    :data:`CELL_CANDIDATES` candidates goes through :func:`particle_chunk` instead. ``zrun``: rows
    along z, the same in the frame (z, y, x).

    Sleepers (``track_awake``: someone sleeps, ``awake_upto`` counts the awake per bucket): a cell
    whose particles and candidates all sleep is skipped (no pair of two sleepers is reported), and
    one with a sleeper among them tests with :func:`_hit_bits_sleeping` (no two sleepers, the
    sleeper-awake pairs ``wake`` farther out), the others as above.
    """
    nx, ny, nz = dims[0], dims[1], dims[2]
    if zrun:
        nx, nz = nz, nx
    cand = np.empty((CAND_ROWS, CELL_CANDIDATES))
    cand_id = np.empty(CELL_CANDIDATES, dtype=np.int64)
    cand_at = np.empty(CELL_CANDIDATES, dtype=np.int64)  # sorted positions
    front = back = low_half = 0
    k = k0
    while k < k1:
        key = skey[k]
        cx, cy, cz = decode(key)
        if zrun:
            cx, cz = cz, cx
        first, _, rhi = row_span(nx, ny, nz, cy, cz, rowmap)
        c0 = start[first + cx]
        c1 = start[first + cx + 1]
        own_end = start[first + min(cx + 1, rhi) + 1]
        # candidate ranges: own cell + the next along x, then rows (dy, dz) = (1, 0), (-1..1, 1)
        total = own_end - c0
        awake = 0  # (with track_awake) the awake among them
        if track_awake:
            awake = awake_upto[first + min(cx + 1, rhi) + 1] - awake_upto[first + cx]
        for run in range(1, 5):
            ay = cy + 1 if run == 1 else cy + run - 3
            az = cz if run == 1 else cz + 1
            f2, rlo, rhi2 = row_span(nx, ny, nz, ay, az, rowmap)
            a0 = max(cx - 1, rlo)
            a1 = min(cx + 1, rhi2)
            if a0 <= a1:
                total += start[f2 + a1 + 1] - start[f2 + a0]
                if track_awake:
                    awake += awake_upto[f2 + a1 + 1] - awake_upto[f2 + a0]
        if track_awake and awake == 0:
            k = c1  # the cell and its candidates all sleep: no pair
            continue
        sleeping = track_awake and awake < total  # a sleeper among them
        if total > CELL_CANDIDATES:
            front, back, low_half = particle_chunk(c0, c1, out0, cap, xr, ss, skey, order, start, awake_upto,
                                                   dims, rowmap, zrun, margin, wake, lo, inv_h, far, pi, pj, split,
                                                   front, back, low_half)
            k = c1
            continue
        size = 0
        last = c0  # the last sorted position among the candidates
        for run in range(5):
            if run == 0:
                a0 = c0
                a1 = own_end
            else:
                ay = cy + 1 if run == 1 else cy + run - 3
                az = cz if run == 1 else cz + 1
                f2, rlo, rhi = row_span(nx, ny, nz, ay, az, rowmap)
                if max(cx - 1, rlo) > min(cx + 1, rhi):
                    continue
                a0 = start[f2 + max(cx - 1, rlo)]
                a1 = start[f2 + min(cx + 1, rhi) + 1]
            if sleeping:  # (the sleep flags only where someone sleeps: a copy less per candidate else)
                for m in range(a0, a1):
                    cand[4, size + m - a0] = 1.0 if ss[m] else 0.0
            for m in range(a0, a1):
                cand[0, size] = xr[m, 0]
                cand[1, size] = xr[m, 1]
                cand[2, size] = xr[m, 2]
                cand[3, size] = xr[m, 3]
                cand_id[size] = order[m]
                cand_at[size] = m
                size += 1
            last = max(last, a1 - 1)
        # every candidate lies after the cell's first particle: unless the split falls among them,
        # all the cell's pairs go to the front, without a test per pair
        mixed = c0 < split <= last
        before = front
        for p in range(c1 - c0):
            xk0 = cand[0, p]
            xk1 = cand[1, p]
            xk2 = cand[2, p]
            rk = cand[3, p]
            sk = cand[4, p] if sleeping else 0.0
            a = cand_id[p]
            for q0 in range(p + 1, size, 64):
                if sleeping:
                    bits = _hit_bits_sleeping(cand, q0, min(64, size - q0), xk0, xk1, xk2, rk, sk, margin, wake)
                else:
                    bits = _hit_bits(cand, q0, min(64, size - q0), xk0, xk1, xk2, rk, margin)
                while bits != np.uint64(0):
                    low = bits & (~bits + np.uint64(1))  # lowest set bit
                    bits ^= low
                    q = q0 + bit_index(low)
                    if mixed:
                        front, back, low_half = _emit(pi, pj, out0, cap, front, back, low_half, a, cand_id[q],
                                                      c0 + p, cand_at[q], split)
                        continue
                    if front + back < cap:
                        c = cand_id[q]
                        pi[out0 + front] = min(a, c)
                        pj[out0 + front] = max(a, c)
                    front += 1
        if not mixed and c0 < split:
            low_half += front - before
        k = c1
    return front, back, low_half


@njit
def _chunk(c, bounds, cap, xr, ss, skey, order, start, awake_upto, dims, dense, mask, rowmap, zrun,
           margin, wake, stencil, lo, inv_h, far, pi, pj, split):  # pragma: no cover - compiled
    if dense:  # (someone sleeps exactly when awake_upto has a count per bucket, not its one entry)
        return cell_chunk(bounds[c], bounds[c + 1], c * cap, cap, xr, ss, skey, order, start, awake_upto,
                          dims, rowmap, zrun, margin, wake, lo, inv_h, far, pi, pj, split,
                          awake_upto.shape[0] > 1)
    return hashed_chunk(bounds[c], bounds[c + 1], c * cap, cap, xr, ss, skey, order, start,
                         awake_upto, dims, mask, margin, wake, stencil, pi, pj, split)


@njit
def pairs_serial(bounds, cap, xr, ss, skey, order, start, awake_upto, dims, dense, mask, rowmap, zrun,
                  margin, wake, stencil, lo, inv_h, far, pi, pj, counts, split):  # pragma: no cover
    """The pairs of every chunk ``bounds[c] .. bounds[c + 1]`` of the sorted particles into its slice
    ``c * cap ..`` of pi/pj; ``counts[c]`` = (front, back, low) as :func:`_emit` counts them. In a
    dense grid the chunks hold whole cells (:func:`systems.grid_sort.snap_to_cells`)."""
    for c in range(bounds.shape[0] - 1):
        counts[c, 0], counts[c, 1], counts[c, 2] = _chunk(
            c, bounds, cap, xr, ss, skey, order, start, awake_upto, dims, dense, mask, rowmap, zrun, margin, wake,
            stencil, lo, inv_h, far, pi, pj, split)


@njit(parallel=True)
def pairs_parallel(bounds, cap, xr, ss, skey, order, start, awake_upto, dims, dense, mask, rowmap, zrun,
                    margin, wake, stencil, lo, inv_h, far, pi, pj, counts, split):  # pragma: no cover
    """:func:`pairs_serial` with the chunks spread over the threads."""
    for c in prange(bounds.shape[0] - 1):
        counts[c, 0], counts[c, 1], counts[c, 2] = _chunk(
            c, bounds, cap, xr, ss, skey, order, start, awake_upto, dims, dense, mask, rowmap, zrun, margin, wake,
            stencil, lo, inv_h, far, pi, pj, split)


@njit
def compact(pi, pj, counts, cap, out_i, out_j):  # pragma: no cover - compiled
    """Join the chunks' slices: every chunk's lower-half pairs, then every chunk's upper-half
    pairs, then every chunk's straddling ones (read back from the slice's end), each in the order
    found. Returns the number of lower-half and upper-half pairs."""
    w = 0
    for c in range(counts.shape[0]):
        base = c * cap
        for t in range(counts[c, 2]):
            out_i[w] = pi[base + t]
            out_j[w] = pj[base + t]
            w += 1
    n0 = w
    for c in range(counts.shape[0]):
        base = c * cap
        for t in range(counts[c, 2], counts[c, 0]):
            out_i[w] = pi[base + t]
            out_j[w] = pj[base + t]
            w += 1
    n1 = w - n0
    for c in range(counts.shape[0]):
        top = c * cap + cap - 1
        for t in range(counts[c, 1]):
            out_i[w] = pi[top - t]
            out_j[w] = pj[top - t]
            w += 1
    return n0, n1
