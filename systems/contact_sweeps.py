"""Gauss-Seidel sweeps over contacts, in colour batches the processor runs eight at a time.

The narrowphase (:mod:`systems.narrowphase`) sets up one row per contact and
then sweeps the rows several times; this module holds the sweeps. The math of
one contact update is in the narrowphase's docstring; here is how the updates
are *ordered* so that a sweep is fast and the same for any thread count.

**Colours.** Two contacts that share no particle commute: applying them in
either order gives the same bits. A greedy edge colouring (:func:`colour_group`:
each contact, in order, takes the lowest colour that neither of its particles
has used yet, a 64-bit mask per particle) splits the contacts into colours in
which no particle appears twice; a dense packing of spheres needs about 12.
A sweep visits the colours in order, and inside a colour the contacts are
independent, so it runs them as *batches*: gather the two particles'
velocities of up to :data:`BATCH` contacts into a small staging buffer
(:data:`STAGE_ROWS`), update all of them in one branch-free loop over
contiguous memory (which LLVM compiles to AVX vector instructions, four contacts
per instruction), scatter the velocities back. That is Gauss-Seidel in colour order, exactly: each contact
still sees every update made before it. A contact whose particles have used
all 63 colours goes into a last, *sequential* bin, swept one contact at a time.

**Columns.** The per-contact data is one ``(NCOL, m)`` float64 array ``C``
(structure of arrays: every column contiguous, so the batch loop reads it as
vectors). Row names: ``N0..N2`` unit normal from i to j, ``ME`` effective mass
``1/(w_i + w_j)`` (kg; 0 marks an inactive contact, which every update leaves
unchanged), ``TG`` target normal velocity (m/s), ``FR`` friction coefficient,
``PN`` accumulated normal impulse (kg m/s), ``T0..T2`` accumulated tangential
impulse, ``WI``/``WJ`` inverse masses in this contact (1/kg), ``RS`` the radius
sum (m).

**Bins.** ``bins`` is an ``(nbins, 3)`` int64 table of ``(first, end, kind)``
contact ranges, ``kind`` :data:`BATCHED` (a colour) or :data:`SEQUENTIAL`.
The contacts come in three *groups* (the narrowphase's partition: both
particles in half 0 of space, both in half 1, straddling); each group is
coloured on its own and ``gbins[g, 0] .. gbins[g, 1] - 1`` are its bins. Groups 0
and 1 share no particle, so with threads they are swept side by side; one
thread sweeps group 0 then group 1. Either way every contact sees the same
updates before it, so the result is bit-identical for any thread count.

**Fused multiply-adds.** The sweep kernels let LLVM fuse a multiply and an add into one
instruction with one rounding (numba ``fastmath={"contract"}``, nothing else of fast-math: no
reassociation, NaN and infinity kept): a few per cent faster solves on the dense slope
(measured side by side while adding it). Every update is still applied equally and oppositely, and one
machine gives the same bits with any thread count; a processor without FMA rounds
differently.

What it buys: ``python -m benchmarks.kernel_profile`` prints the whole solve
(``solve_serial``/``solve_parallel``) and the colouring per substep. On the
dense slope at 100k particles the batched sweeps took about half the time of
the same sweeps one contact at a time in the order the contacts came in.
"""

from __future__ import annotations

import math

import numpy as np

from engine.bits import bit_index
from engine.jit import njit, prange

__all__ = [
    "BATCH",
    "BATCHED",
    "CHUNK",
    "NCOL",
    "POSITION_READS",
    "ROW",
    "SEQUENTIAL",
    "STAGE",
    "STAGE_ROWS",
    "VELOCITY_READS",
    "VELOCITY_WRITES",
    "WARM_READS",
    "all_finite",
    "bins_needed",
    "colour_group",
    "colour_groups",
    "colour_groups_parallel",
    "solve_parallel",
    "solve_serial",
    "sweep_positions",
    "sweep_velocities",
    "sweep_warm",
]

# Rows of the per-contact array C (see the module docstring).
N0, N1, N2 = 0, 1, 2   # unit normal from i to j
ME = 3                 # effective mass m_eff = 1/(w_i + w_j), kg (0: inactive contact)
TG = 4                 # target normal velocity (restitution), m/s
FR = 5                 # friction coefficient mu
PN = 6                 # accumulated normal impulse, kg m/s
T0, T1, T2 = 7, 8, 9   # accumulated tangential impulse, kg m/s
WI, WJ = 10, 11        # inverse masses in this contact (0 for an immovable or sleeping particle), 1/kg
RS = 12                # r_i + r_j, m
NCOL = 13

#: The rows of C each kind of sweep needs per contact (its result depends on them), and the rows a
#: velocity sweep writes: what a sweep must move through memory when C does not fit in the caches
#: (``benchmarks/roofline.py``; checked against the kernels in tests/physics/test_contact_sweeps.py).
#: A position sweep also reads the normal where two centres coincide, which costs no traffic otherwise.
VELOCITY_READS = (N0, N1, N2, ME, TG, FR, PN, T0, T1, T2, WI, WJ)
VELOCITY_WRITES = (PN, T0, T1, T2)
POSITION_READS = (ME, WI, WJ, RS)
WARM_READS = (N0, N1, N2, PN, T0, T1, T2, WI, WJ)

#: Contacts per batch: the staging buffer's ten rows of this many float64 stay in L1 (20 KB).
BATCH = 256
#: Row length of the staging buffer ``U`` (float64): one batch. (A pad against rows starting a
#: multiple of 4 KB apart made no difference we could measure.)
ROW = BATCH
#: The staging buffer of one thread: 1-D, ``STAGE_ROWS`` rows of ``ROW``: the velocities (or
#: positions) of particle i (rows 0-2) and j (rows 3-5) of each contact of a batch, then the
#: contacts' new accumulated impulses P_n, T_0, T_1, T_2 (rows 6-9). Row r of contact k is
#: ``U[r * ROW + k]``: every row at a constant offset from one base, which is what lets LLVM
#: vectorise the batch loops (below) with few runtime alias checks.
STAGE_ROWS = 10
STAGE = STAGE_ROWS * ROW
#: Kinds of bin.
BATCHED, SEQUENTIAL = 0, 1
#: Contacts coloured together: a run of them touches few enough particles to stay in cache.
CHUNK = 4096
#: Colours a particle can take part in (bits of its mask); contacts beyond go to the sequential bin.
COLOURS = 63


# ---------------------------------------------------------------------------------------------
# Colouring
# ---------------------------------------------------------------------------------------------
@njit
def colour_group(si, sj, c0, c1, mask, colour, count, pi, pj, bins, nb):  # pragma: no cover - compiled
    """Colour contacts c0..c1-1 of (si, sj) greedily; write them in colour order (stable) to the same
    positions of (pi, pj) and append their bins.

    ``mask`` (int64 per particle) must be zero for the group's particles and is left zero.
    ``colour`` is scratch of at least c1 entries, ``count`` of COLOURS + 2.
    Bins go to ``bins[nb:]``; returns the new number of bins.
    """
    for k in range(COLOURS + 2):
        count[k] = 0
    full = (np.int64(1) << COLOURS) - 1
    for c in range(c0, c1):
        i = si[c]
        j = sj[c]
        used = mask[i] | mask[j]
        if used == full:
            k = COLOURS  # every colour taken: the sequential bin
        else:
            free = ~used & (used + 1)  # the lowest clear bit
            k = bit_index(free)
            mask[i] |= free
            mask[j] |= free
        colour[c] = k
        count[k + 1] += 1
    for c in range(c0, c1):  # leave the masks clean for the next group
        mask[si[c]] = 0
        mask[sj[c]] = 0
    for k in range(COLOURS + 1):  # exclusive prefix sums: count[k] = first slot of colour k
        count[k + 1] += count[k]
    for k in range(COLOURS + 1):
        lo = c0 + count[k]
        hi = c0 + count[k + 1]
        if hi > lo:
            bins[nb, 0] = lo
            bins[nb, 1] = hi
            bins[nb, 2] = SEQUENTIAL if k == COLOURS else BATCHED
            nb += 1
    for c in range(c0, c1):  # stable scatter into colour order
        k = colour[c]
        s = c0 + count[k]
        count[k] += 1
        pi[s] = si[c]
        pj[s] = sj[c]
    return nb


@njit
def _colour_chunks(si, sj, c0, c1, chunk, mask, colour, count, pi, pj, bins, first):  # pragma: no cover - compiled
    """Colour contacts c0..c1-1 in runs of ``chunk`` contacts, each on its own; bins from row ``first``.
    Returns the row after the last bin."""
    nb = first
    for s in range(c0, c1, chunk):
        nb = colour_group(si, sj, s, min(s + chunk, c1), mask, colour, count, pi, pj, bins, nb)
    return nb


def bins_needed(m: int, chunk: int) -> int:
    """Rows of ``bins`` each group may need: (chunks + 1) x (COLOURS + 1)."""
    return (m // chunk + 2) * (COLOURS + 1)


@njit
def colour_groups(si, sj, split, chunk, mask, colour, count, pi, pj, bins, gbins):  # pragma: no cover - compiled
    """Colour the three groups [split[0], split[1]), [split[1], split[2]), [split[2], m) of (si, sj)
    chunk by chunk, into (pi, pj).

    Group g's bins are rows ``gbins[g, 0] .. gbins[g, 1] - 1`` of ``bins``, which has
    ``3 * cap`` rows, group g owning rows from ``g * cap``. ``count`` is (3, COLOURS + 2).
    """
    m = si.shape[0]
    cap = bins.shape[0] // 3
    for g in range(3):
        c1 = split[g + 1] if g < 2 else m
        gbins[g, 0] = g * cap
        gbins[g, 1] = _colour_chunks(si, sj, split[g], c1, chunk, mask, colour, count[g], pi, pj, bins, g * cap)


@njit(parallel=True)
def colour_groups_parallel(si, sj, split, chunk, mask, colour, count, pi, pj, bins, gbins):  # pragma: no cover
    """:func:`colour_groups` with groups 0 and 1 (no shared particle, disjoint rows) at the same time."""
    m = si.shape[0]
    cap = bins.shape[0] // 3
    for g in prange(2):
        gbins[g, 0] = g * cap
        gbins[g, 1] = _colour_chunks(si, sj, split[g], split[g + 1], chunk, mask, colour, count[g], pi, pj, bins,
                                     g * cap)
    gbins[2, 0] = 2 * cap
    gbins[2, 1] = _colour_chunks(si, sj, split[2], m, chunk, mask, colour, count[2], pi, pj, bins, 2 * cap)


# ---------------------------------------------------------------------------------------------
# Velocity sweeps
# ---------------------------------------------------------------------------------------------
@njit(error_model="numpy", inline="always", fastmath={"contract"})
def _staged_pair(U, k):  # pragma: no cover - compiled
    """Contact k's staged vectors (rows 0-5 of U): particle i's three components, then j's."""
    return (U[np.uint64(0 * ROW) + k], U[np.uint64(1 * ROW) + k], U[np.uint64(2 * ROW) + k],
            U[np.uint64(3 * ROW) + k], U[np.uint64(4 * ROW) + k], U[np.uint64(5 * ROW) + k])


@njit(error_model="numpy", inline="always", fastmath={"contract"})
def _stage_pair(U, k, i0, i1, i2, j0, j1, j2):  # pragma: no cover - compiled
    """Write contact k's two vectors back into rows 0-5 of U."""
    U[np.uint64(0 * ROW) + k] = i0
    U[np.uint64(1 * ROW) + k] = i1
    U[np.uint64(2 * ROW) + k] = i2
    U[np.uint64(3 * ROW) + k] = j0
    U[np.uint64(4 * ROW) + k] = j1
    U[np.uint64(5 * ROW) + k] = j2


@njit(error_model="numpy", fastmath={"contract"})
def _velocity_update(C, c, vi0, vi1, vi2, vj0, vj1, vj2):  # pragma: no cover - compiled
    """One contact's normal + friction update (narrowphase docstring): returns the impulse d (kg m/s)
    that acts on j (and -d on i), the inverse masses, and the new accumulated impulses
    (P_n, T_0, T_1, T_2), which the caller stores into C.

    Branch-free, so the batch loop vectorises: an inactive row (ME = 0, PN = T = 0, WI = WJ = 0)
    gives d = 0 when the velocities are finite. (A non-finite velocity would reach the partner
    through 0 * NaN: then the solve sweeps one contact at a time and skips inactive rows, see
    ``careful`` in :func:`sweep_velocities`. A select here instead stops LLVM vectorising the loop.)
    The only division, limit / sqrt(mag2), is taken only when mag2 > limit^2 >= 0.
    """
    me = C[ME, c]
    wi = C[WI, c]
    wj = C[WJ, c]
    n0 = C[N0, c]
    n1 = C[N1, c]
    n2 = C[N2, c]
    old = C[PN, c]
    o0 = C[T0, c]
    o1 = C[T1, c]
    o2 = C[T2, c]
    u0 = vj0 - vi0
    u1 = vj1 - vi1
    u2 = vj2 - vi2
    un = u0 * n0 + u1 * n1 + u2 * n2
    # normal impulse, accumulated and clamped >= 0 (contacts push, never pull), kg m/s
    acc = max(old - me * (un - C[TG, c]), 0.0)
    dp = acc - old
    # relative velocity after it: u + (w_i + w_j) dp n
    k = dp * (wi + wj)
    u0 += k * n0
    u1 += k * n1
    u2 += k * n2
    un = u0 * n0 + u1 * n1 + u2 * n2
    # tangential relative velocity u_t = u - (u.n) n, m/s; the impulse to stop it: -m_eff u_t
    a0 = o0 - me * (u0 - un * n0)
    a1 = o1 - me * (u1 - un * n1)
    a2 = o2 - me * (u2 - un * n2)
    # Coulomb cone |T| <= mu P_n (mu = 0: the cone is the axis, T = 0)
    limit = C[FR, c] * acc
    mag2 = a0 * a0 + a1 * a1 + a2 * a2
    sc = limit / math.sqrt(mag2) if mag2 > limit * limit else 1.0
    a0 *= sc
    a1 *= sc
    a2 *= sc
    return dp * n0 + (a0 - o0), dp * n1 + (a1 - o1), dp * n2 + (a2 - o2), wi, wj, acc, a0, a1, a2


@njit(error_model="numpy", fastmath={"contract"})
def _velocity_batch(C, U, b0, count):  # pragma: no cover - compiled
    """Update contacts b0..b0+count-1 (no shared particle) from the velocities gathered in U
    (rows 0-5, see :data:`STAGE_ROWS`), overwritten with the new ones.

    The loop writes only U (the new impulses to rows 6-9, copied into C after it): had it written
    C's four impulse rows as well, LLVM would need more runtime alias checks than it allows
    (about 200, "too many memory checks needed") and leave the loop scalar, about half as fast.
    (A caller compiled with its own copy of this loop, as numba does when it loads the caller from
    its cache, used to get a vectorised one anyway: so the speed depended on whether the process
    had compiled the kernels or loaded them; docs/benchmarks.md, "Compiled or loaded".) Unsigned
    indices: no negative-index fix-up, so the loop is affine."""
    for t in range(count):
        k = np.uint64(t)
        c = np.uint64(b0) + k
        vi0, vi1, vi2, vj0, vj1, vj2 = _staged_pair(U, k)
        d0, d1, d2, wi, wj, acc, a0, a1, a2 = _velocity_update(C, c, vi0, vi1, vi2, vj0, vj1, vj2)
        U[np.uint64(6 * ROW) + k] = acc
        U[np.uint64(7 * ROW) + k] = a0
        U[np.uint64(8 * ROW) + k] = a1
        U[np.uint64(9 * ROW) + k] = a2
        _stage_pair(U, k, vi0 - wi * d0, vi1 - wi * d1, vi2 - wi * d2, vj0 + wj * d0, vj1 + wj * d1, vj2 + wj * d2)
    # the new accumulated impulses into C: a plain copy per row
    _copy_row(U, 6 * ROW, C[PN], b0, count)
    _copy_row(U, 7 * ROW, C[T0], b0, count)
    _copy_row(U, 8 * ROW, C[T1], b0, count)
    _copy_row(U, 9 * ROW, C[T2], b0, count)


@njit(error_model="numpy", fastmath={"contract"})
def _copy_row(U, off, dst, b0, count):  # pragma: no cover - compiled
    """dst[b0 + t] = U[off + t] for t < count."""
    for t in range(count):
        dst[np.uint64(b0) + np.uint64(t)] = U[np.uint64(off) + np.uint64(t)]


@njit(error_model="numpy", fastmath={"contract"})
def _gather(pi, pj, a, U, b0, count):  # pragma: no cover - compiled
    for t in range(count):
        k = np.uint64(t)
        c = np.uint64(b0) + k
        i = np.uint64(pi[c])
        j = np.uint64(pj[c])
        U[np.uint64(0 * ROW) + k] = a[i, 0]
        U[np.uint64(1 * ROW) + k] = a[i, 1]
        U[np.uint64(2 * ROW) + k] = a[i, 2]
        U[np.uint64(3 * ROW) + k] = a[j, 0]
        U[np.uint64(4 * ROW) + k] = a[j, 1]
        U[np.uint64(5 * ROW) + k] = a[j, 2]


@njit(error_model="numpy", fastmath={"contract"})
def _scatter(pi, pj, a, U, b0, count):  # pragma: no cover - compiled
    for t in range(count):
        k = np.uint64(t)
        c = np.uint64(b0) + k
        i = np.uint64(pi[c])
        j = np.uint64(pj[c])
        a[i, 0] = U[np.uint64(0 * ROW) + k]
        a[i, 1] = U[np.uint64(1 * ROW) + k]
        a[i, 2] = U[np.uint64(2 * ROW) + k]
        a[j, 0] = U[np.uint64(3 * ROW) + k]
        a[j, 1] = U[np.uint64(4 * ROW) + k]
        a[j, 2] = U[np.uint64(5 * ROW) + k]


@njit(error_model="numpy", fastmath={"contract"})
def _velocities_one_by_one(pi, pj, v, C, c0, c1):  # pragma: no cover - compiled
    """Sequential Gauss-Seidel over contacts c0..c1-1 (they may share particles); inactive rows
    are skipped."""
    for t in range(c0, c1):
        c = np.uint64(t)
        if C[ME, c] == 0.0:
            continue
        i = np.uint64(pi[c])
        j = np.uint64(pj[c])
        vi0 = v[i, 0]
        vi1 = v[i, 1]
        vi2 = v[i, 2]
        vj0 = v[j, 0]
        vj1 = v[j, 1]
        vj2 = v[j, 2]
        d0, d1, d2, wi, wj, acc, a0, a1, a2 = _velocity_update(C, c, vi0, vi1, vi2, vj0, vj1, vj2)
        C[PN, c] = acc
        C[T0, c] = a0
        C[T1, c] = a1
        C[T2, c] = a2
        v[i, 0] = vi0 - wi * d0
        v[i, 1] = vi1 - wi * d1
        v[i, 2] = vi2 - wi * d2
        v[j, 0] = vj0 + wj * d0
        v[j, 1] = vj1 + wj * d1
        v[j, 2] = vj2 + wj * d2


@njit(error_model="numpy", fastmath={"contract"})
def sweep_velocities(pi, pj, v, C, bins, b0, b1, U, careful=False):  # pragma: no cover - compiled
    """One Gauss-Seidel velocity sweep over bins b0..b1-1, in order (module docstring).

    ``careful`` (some velocity is not finite) sweeps every bin one contact at a time, skipping the
    inactive rows, so a NaN reaches only the particles it really touches (in the same order as the
    batches: a colour's contacts share no particle)."""
    for b in range(b0, b1):
        lo = bins[b, 0]
        hi = bins[b, 1]
        if careful or bins[b, 2] == SEQUENTIAL:
            _velocities_one_by_one(pi, pj, v, C, lo, hi)
            continue
        for s in range(lo, hi, BATCH):
            count = min(BATCH, hi - s)
            _gather(pi, pj, v, U, s, count)
            _velocity_batch(C, U, s, count)
            _scatter(pi, pj, v, U, s, count)


@njit(error_model="numpy", fastmath={"contract"})
def _warm_batch(C, U, b0, count):  # pragma: no cover - compiled
    """Apply the warm-start impulses P_n n + T of contacts b0..b0+count-1 (no shared particle)."""
    for t in range(count):
        k = np.uint64(t)
        c = np.uint64(b0) + k
        p = C[PN, c]
        q0 = p * C[N0, c] + C[T0, c]
        q1 = p * C[N1, c] + C[T1, c]
        q2 = p * C[N2, c] + C[T2, c]
        wi = C[WI, c]
        wj = C[WJ, c]
        U[np.uint64(0 * ROW) + k] -= wi * q0
        U[np.uint64(1 * ROW) + k] -= wi * q1
        U[np.uint64(2 * ROW) + k] -= wi * q2
        U[np.uint64(3 * ROW) + k] += wj * q0
        U[np.uint64(4 * ROW) + k] += wj * q1
        U[np.uint64(5 * ROW) + k] += wj * q2


@njit(error_model="numpy", fastmath={"contract"})
def sweep_warm(pi, pj, v, C, bins, b0, b1, U):  # pragma: no cover - compiled
    """Apply every contact's starting impulse (``PN``, ``T``: the warm start) to the velocities, bins
    b0..b1-1 in order; an inactive or unmatched row holds zeros and changes nothing."""
    for b in range(b0, b1):
        lo = bins[b, 0]
        hi = bins[b, 1]
        if bins[b, 2] == SEQUENTIAL:
            for c in range(lo, hi):
                _gather(pi, pj, v, U, c, 1)
                _warm_batch(C, U, c, 1)
                _scatter(pi, pj, v, U, c, 1)
            continue
        for s in range(lo, hi, BATCH):
            count = min(BATCH, hi - s)
            _gather(pi, pj, v, U, s, count)
            _warm_batch(C, U, s, count)
            _scatter(pi, pj, v, U, s, count)


# ---------------------------------------------------------------------------------------------
# Position sweeps
# ---------------------------------------------------------------------------------------------
@njit(error_model="numpy", fastmath={"contract"})
def _position_update(C, c, xi0, xi1, xi2, xj0, xj1, xj2, beta, slop, max_corr):  # pragma: no cover
    """Push one overlapping pair apart along the centre line (narrowphase docstring, "Positions").

    Returns the displacement (m) of j (and the scaled opposite of i): (s n, w_i, w_j), exactly zero
    for an inactive contact or one that overlaps by at most ``slop`` (also when a position is not
    finite). Branch-free like the velocity update.
    """
    d0 = xj0 - xi0
    d1 = xj1 - xi1
    d2 = xj2 - xi2
    dist2 = d0 * d0 + d1 * d1 + d2 * d2
    cut = C[RS, c]
    wi = C[WI, c]
    wj = C[WJ, c]
    dist = math.sqrt(dist2)
    inv = 1.0 / dist if dist2 > 0.0 else 0.0
    # unit normal; the prepared one when the centres coincide
    n0 = d0 * inv if dist2 > 0.0 else C[N0, c]
    n1 = d1 * inv if dist2 > 0.0 else C[N1, c]
    n2 = d2 * inv if dist2 > 0.0 else C[N2, c]
    pen = cut - dist  # penetration depth, m
    active = C[ME, c] != 0.0 and dist2 < cut * cut and pen > slop
    corr = min(beta * (pen - slop), max_corr) if active else 0.0
    s = corr / (wi + wj) if active else 0.0
    return (s * n0 if active else 0.0), (s * n1 if active else 0.0), (s * n2 if active else 0.0), wi, wj


@njit(error_model="numpy", fastmath={"contract"})
def _position_batch(C, U, b0, count, beta, slop, max_corr):  # pragma: no cover - compiled
    for t in range(count):
        k = np.uint64(t)
        c = np.uint64(b0) + k
        xi0, xi1, xi2, xj0, xj1, xj2 = _staged_pair(U, k)
        s0, s1, s2, wi, wj = _position_update(C, c, xi0, xi1, xi2, xj0, xj1, xj2, beta, slop, max_corr)
        _stage_pair(U, k, xi0 - wi * s0, xi1 - wi * s1, xi2 - wi * s2, xj0 + wj * s0, xj1 + wj * s1, xj2 + wj * s2)


@njit(error_model="numpy", fastmath={"contract"})
def _positions_one_by_one(pi, pj, x, C, c0, c1, beta, slop, max_corr):  # pragma: no cover - compiled
    for t in range(c0, c1):
        c = np.uint64(t)
        i = np.uint64(pi[c])
        j = np.uint64(pj[c])
        s0, s1, s2, wi, wj = _position_update(C, c, x[i, 0], x[i, 1], x[i, 2], x[j, 0], x[j, 1], x[j, 2],
                                              beta, slop, max_corr)
        x[i, 0] = x[i, 0] - wi * s0
        x[i, 1] = x[i, 1] - wi * s1
        x[i, 2] = x[i, 2] - wi * s2
        x[j, 0] = x[j, 0] + wj * s0
        x[j, 1] = x[j, 1] + wj * s1
        x[j, 2] = x[j, 2] + wj * s2


@njit(error_model="numpy", fastmath={"contract"})
def sweep_positions(pi, pj, x, C, bins, b0, b1, U, beta, slop, max_corr):  # pragma: no cover - compiled
    """One Gauss-Seidel position sweep over bins b0..b1-1: overlaps pushed apart, velocities untouched."""
    for b in range(b0, b1):
        lo = bins[b, 0]
        hi = bins[b, 1]
        if bins[b, 2] == SEQUENTIAL:
            _positions_one_by_one(pi, pj, x, C, lo, hi, beta, slop, max_corr)
            continue
        for s in range(lo, hi, BATCH):
            count = min(BATCH, hi - s)
            _gather(pi, pj, x, U, s, count)
            _position_batch(C, U, s, count, beta, slop, max_corr)
            _scatter(pi, pj, x, U, s, count)


# ---------------------------------------------------------------------------------------------
# Ground rows (particle against the immovable terrain), and the substep's motion
# ---------------------------------------------------------------------------------------------
@njit
def _ground_velocities(rows, v, gnormal, gmu, gpn, gpt):  # pragma: no cover - compiled
    """One sweep over the ground rows: the ground is immovable, so impulses per unit mass (m/s)."""
    for k in range(rows.shape[0]):
        i = rows[k]
        n0 = gnormal[k, 0]
        n1 = gnormal[k, 1]
        n2 = gnormal[k, 2]
        vn = v[i, 0] * n0 + v[i, 1] * n1 + v[i, 2] * n2
        old = gpn[k]
        acc = old - vn  # target normal velocity 0: resting contact
        if acc < 0.0:
            acc = 0.0
        dp = acc - old
        gpn[k] = acc
        v[i, 0] += dp * n0
        v[i, 1] += dp * n1
        v[i, 2] += dp * n2
        f = gmu[k]
        if f > 0.0:
            vn = v[i, 0] * n0 + v[i, 1] * n1 + v[i, 2] * n2
            t0 = v[i, 0] - vn * n0
            t1 = v[i, 1] - vn * n1
            t2 = v[i, 2] - vn * n2
            o0 = gpt[k, 0]
            o1 = gpt[k, 1]
            o2 = gpt[k, 2]
            a0 = o0 - t0
            a1 = o1 - t1
            a2 = o2 - t2
            limit = f * acc
            mag2 = a0 * a0 + a1 * a1 + a2 * a2
            if mag2 > limit * limit:
                sc = limit / math.sqrt(mag2)
                a0 *= sc
                a1 *= sc
                a2 *= sc
            gpt[k, 0] = a0
            gpt[k, 1] = a1
            gpt[k, 2] = a2
            v[i, 0] += a0 - o0
            v[i, 1] += a1 - o1
            v[i, 2] += a2 - o2


@njit
def _ground_positions(rows, x, r, gnormal, gref, beta, slop, max_corr):  # pragma: no cover - compiled
    """One position sweep over the ground rows: lift particles out of the surface along its normal.

    The penetration is ``r - (p - gref) . n`` against the plane of the triangle the row was made
    on: over that triangle the same as :mod:`systems.terrain`'s ``r - (y - s(x, z)) n_y``. The
    plane is kept for the substep (the pushes are millimetres; the terrain system, which runs
    next, checks the exact surface), so no surface lookup per row and sweep.
    """
    for k in range(rows.shape[0]):
        i = rows[k]
        n0 = gnormal[k, 0]
        n1 = gnormal[k, 1]
        n2 = gnormal[k, 2]
        pen = r[i] - ((x[i, 0] - gref[k, 0]) * n0 + (x[i, 1] - gref[k, 1]) * n1 + (x[i, 2] - gref[k, 2]) * n2)
        if pen <= slop:
            continue
        corr = beta * (pen - slop)
        if corr > max_corr:
            corr = max_corr
        x[i, 0] += corr * n0
        x[i, 1] += corr * n1
        x[i, 2] += corr * n2


@njit
def _finish_substep(x, v, v_before, half_h, impact, touching, kick):  # pragma: no cover - compiled
    """The contacts' share of the substep's motion (narrowphase docstring, "The substep's motion").

    A resting contact's impulse stands for a force over the substep just integrated: a constant
    force changing the velocity by dv over h moves the particle by dv h / 2 as well. That force
    holds up the particle against this substep's pull, and friction adds at most mu times as much
    across: the share is the part of dv up to ``kick`` = |g| h sqrt(1 + mu^2) (m/s, mu the largest
    friction of any contact; a resting or sliding particle's dv stays within it). What goes
    beyond it stopped motion the particle had before the substep, at one instant, as does the
    impulse of a particle that bounced, or of one whose contacts are all speculative (it arrives
    with the velocity its contact allows): no share for those, or every slow arrival would be
    pulled back by half of its last substep's travel and stop short of its support.
    """
    for i in range(v.shape[0]):
        if impact[i] or not touching[i]:
            continue
        d0 = v[i, 0] - v_before[i, 0]
        d1 = v[i, 1] - v_before[i, 1]
        d2 = v[i, 2] - v_before[i, 2]
        size2 = d0 * d0 + d1 * d1 + d2 * d2
        f = half_h
        if size2 > kick * kick:
            f = half_h * kick / math.sqrt(size2)
        x[i, 0] += d0 * f
        x[i, 1] += d1 * f
        x[i, 2] += d2 * f


@njit
def _separate_impacts(pi, pj, x, C, shift):  # pragma: no cover - compiled
    """Move each impact pair apart along its normal, i by ``shift[0, c]`` and j by ``shift[1, c]`` (m):
    from where the substep left them overlapping to where their rebound from the moment of touch puts
    them (narrowphase docstring, "Impacts"; the preparation shares it out). In contact order, one
    thread: a particle in two impacts gets both."""
    for c in range(shift.shape[1]):
        a = shift[0, c]
        b = shift[1, c]
        if a == 0.0 and b == 0.0:
            continue
        i = pi[c]
        j = pj[c]
        for k in range(3):
            x[i, k] -= a * C[N0 + k, c]
            x[j, k] += b * C[N0 + k, c]


# ---------------------------------------------------------------------------------------------
# The whole solve
# ---------------------------------------------------------------------------------------------
@njit
def _half_velocities(pi, pj, v, C, bins, gbins, U, g, first, warm, ground, kg, gnormal, gmu, gpn,
                     gpt, careful):  # pragma: no cover - compiled
    """One velocity sweep of contact group g (0 or 1) and the ground rows of its half, with the
    group's warm start before the ``first`` sweep. Touches only the particles of half g."""
    if first and warm:
        sweep_warm(pi, pj, v, C, bins, gbins[g, 0], gbins[g, 1], U)
    sweep_velocities(pi, pj, v, C, bins, gbins[g, 0], gbins[g, 1], U, careful)
    a, b = kg[g], kg[g + 1]
    _ground_velocities(ground[a:b], v, gnormal[a:b], gmu[a:b], gpn[a:b], gpt[a:b])


@njit
def _half_positions(pi, pj, x, r, C, bins, gbins, U, g, ground, kg, gnormal, gref, beta, slop,
                    max_corr):  # pragma: no cover - compiled
    """One position sweep of contact group g and the ground rows of its half."""
    sweep_positions(pi, pj, x, C, bins, gbins[g, 0], gbins[g, 1], U, beta, slop, max_corr)
    a, b = kg[g], kg[g + 1]
    _ground_positions(ground[a:b], x, r, gnormal[a:b], gref[a:b], beta, slop, max_corr)


@njit
def all_finite(a):  # pragma: no cover - compiled
    """Whether every entry of the (n, 3) array ``a`` is finite."""
    for i in range(a.shape[0]):
        if not (math.isfinite(a[i, 0]) and math.isfinite(a[i, 1]) and math.isfinite(a[i, 2])):
            return False
    return True


@njit
def solve_serial(pi, pj, x, v, r, C, bins, gbins, U, rows, kg, gnormal, gref, gmu, gpn, gpt, iterations,
                 position_iterations, beta, slop, max_corr, v_before, half_h, impact, warm,
                 careful, shift, touching, kick):  # pragma: no cover - compiled
    """The whole contact solve of a substep, in this order:

    1. with ``warm``, the straddling group's warm start (:func:`sweep_warm`);
    2. ``iterations`` velocity sweeps, each: group 0 (its warm start before the first sweep),
       the ground rows of half 0 (``rows[kg[0]:kg[1]]``), group 1 and the ground rows of half 1
       likewise, then the straddling group;
    3. the impulses' share of the substep's motion (:func:`_finish_substep`), and the impact
       pairs' separation (:func:`_separate_impacts`, with a non-empty ``shift``: (2, m), m);
    4. ``position_iterations`` position sweeps in the same order.

    Group g and half g's ground rows touch only half g's particles (and the straddling group
    runs alone), so every particle sees its updates in the same order as if all warm starts came
    first, and :func:`solve_parallel` gives the same bits. ``careful``: some velocity is not
    finite (:func:`sweep_velocities`).
    """
    u = U[0]
    if warm:
        sweep_warm(pi, pj, v, C, bins, gbins[2, 0], gbins[2, 1], u)
        if iterations == 0:  # (otherwise each half's warm start opens its first sweep)
            for g in range(2):
                sweep_warm(pi, pj, v, C, bins, gbins[g, 0], gbins[g, 1], u)
    for sweep in range(iterations):
        for g in range(2):
            _half_velocities(pi, pj, v, C, bins, gbins, u, g, sweep == 0, warm, rows, kg, gnormal, gmu, gpn, gpt,
                             careful)
        sweep_velocities(pi, pj, v, C, bins, gbins[2, 0], gbins[2, 1], u, careful)
    _finish_substep(x, v, v_before, half_h, impact, touching, kick)
    if shift.shape[1]:
        _separate_impacts(pi, pj, x, C, shift)
    for _ in range(position_iterations):
        for g in range(2):
            _half_positions(pi, pj, x, r, C, bins, gbins, u, g, rows, kg, gnormal, gref, beta, slop, max_corr)
        sweep_positions(pi, pj, x, C, bins, gbins[2, 0], gbins[2, 1], u, beta, slop, max_corr)


@njit(parallel=True)
def solve_parallel(pi, pj, x, v, r, C, bins, gbins, U, rows, kg, gnormal, gref, gmu, gpn, gpt, iterations,
                   position_iterations, beta, slop, max_corr, v_before, half_h, impact, warm,
                   careful, shift, touching, kick):  # pragma: no cover - compiled
    """:func:`solve_serial` with the two halves (groups 0 and 1 and their ground rows) swept at the
    same time: one parallel region per sweep, plus one for the substep's motion."""
    n = x.shape[0]
    if warm:
        sweep_warm(pi, pj, v, C, bins, gbins[2, 0], gbins[2, 1], U[0])
        if iterations == 0:
            for g in prange(2):
                sweep_warm(pi, pj, v, C, bins, gbins[g, 0], gbins[g, 1], U[g])
    for sweep in range(iterations):
        for g in prange(2):
            _half_velocities(pi, pj, v, C, bins, gbins, U[g], g, sweep == 0, warm, rows, kg, gnormal, gmu, gpn,
                             gpt, careful)
        sweep_velocities(pi, pj, v, C, bins, gbins[2, 0], gbins[2, 1], U[0], careful)
    for hf in prange(2):
        a, b = hf * n // 2, (hf + 1) * n // 2
        _finish_substep(x[a:b], v[a:b], v_before[a:b], half_h, impact[a:b], touching[a:b], kick)
    if shift.shape[1]:
        _separate_impacts(pi, pj, x, C, shift)
    for _ in range(position_iterations):
        for g in prange(2):
            _half_positions(pi, pj, x, r, C, bins, gbins, U[g], g, rows, kg, gnormal, gref, beta, slop, max_corr)
        sweep_positions(pi, pj, x, C, bins, gbins[2, 0], gbins[2, 1], U[0], beta, slop, max_corr)
