"""Warm starting: the impulses contacts ended a substep with, kept and matched to the next one.

A contact that persists from one substep to the next (the same two particles,
told by their stable ids) starts the next solve from the impulses it ended
with, and those impulses are applied to the velocities before the first sweep
(:func:`recall_serial` finds them after the narrowphase prepared the contacts,
:func:`systems.contact_sweeps.sweep_warm` applies them, :func:`warm_ground` does
both for the ground rows). A resting stack's support forces then carry over and
the sweeps only correct them (Catto 2005; Box2D).

**Storage** (:func:`store_impulses`): after a solve, the contacts are grouped by
their first particle into a compressed row table: ``row_start[i] ..
row_start[i + 1] - 1`` are particle i's entries, each the partner's row j > i
(``entry_part``, int32) and the impulses ``(P_n, T_0, T_1, T_2)`` (``entry_imp``,
kg m/s); ``row_id[i]`` is the id particle row i had. When the rows still hold the
same ids (nothing was killed or spawned: the usual case, checked once per
substep) a row match is a particle match; otherwise every particle is looked up
under the row its id had (:func:`old_rows`), so kills and spawns, which shift
rows, keep every surviving contact's warm start. Ground rows keep their impulse
per particle (``prev_gpn``, ``prev_gpt``, m/s: the ground is immovable, so per
unit mass), found the same way.

**Sleepers keep theirs** (with the narrowphase's ``keep_sleeping``). The broadphase reports no
pair of two sleepers, so their contacts are
not solved, and a table made of the solved contacts alone would forget them: a deposit woken later
(sleep switched off, a kill overflow, a layer under a disturbance) would start every contact cold
and sag. So before the table is written anew, the stored contacts whose two particles both slept
through this substep's broadphase and sleep still are kept (:func:`kept_for_sleepers`), and so are
the ground impulses of the particles asleep: neither particle of such a contact has moved since
(sleepers do not), so when it is solved again it starts from the impulses it had when it fell
asleep. (The contacts of a sleeper woken in this substep with other sleepers are solved in it,
:mod:`systems.wake_spread`, and stored as solved.) A
substep with no pair at all keeps the sleepers' entries the same way and drops the rest (contacts
of awake particles that have parted). The cost: the kept entries are copied into every new table,
every substep (in a settled deposit, every contact of it: with the wakes it spreads, its step is some 60 % dearer,
docs/physics.md), which is why it is an option.

**Matching** (:func:`recall_serial`): contact (i, j) scans row i of the table for j, a
few entries. The stored tangential impulse is projected onto the
current tangent plane (the normal turned a little), and ``fraction`` of both
is used.

The contact array ``C`` has the layout of :mod:`systems.contact_sweeps`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from engine.jit import njit, prange
from systems.contact_sweeps import ME, N0, N1, N2, PN, T0, T1, T2

__all__ = ["ID_TABLE", "NOTHING_KEPT", "Kept", "kept_for_sleepers", "old_rows", "recall_parallel", "recall_serial",
           "sleeping_entries", "sleeping_ground", "store_impulses", "store_impulses_parallel", "warm_ground"]

#: :func:`old_rows` looks ids up in a table indexed by id while the largest id is below this many
#: times the particle count (plus 1024): a table of at most a few int64 per particle
ID_TABLE = 4


def old_rows(row_id: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """The row each particle (``ids``, by current row) had when ``row_id`` was stored, -1 if none.

    Kills compact a block in order and spawns append, so the stored ids are usually increasing
    and one binary search per particle finds them. After a re-sort they are not; ids are handed
    out counting up, so a table indexed by id (when the largest id is below a few times the
    count) finds them in one pass; otherwise they are sorted first.
    """
    if row_id.shape[0] == 0:
        return np.full(ids.shape[0], -1, dtype=np.int64)
    increasing = bool(np.all(row_id[1:] > row_id[:-1]))
    if not increasing:
        top = int(row_id.max())
        if int(row_id.min()) >= 0 and top < ID_TABLE * row_id.shape[0] + 1024:
            table = np.full(top + 1, -1, dtype=np.int64)
            table[row_id] = np.arange(row_id.shape[0])
            known = (ids >= 0) & (ids <= top)
            return np.where(known, table[np.where(known, ids, 0)], -1).astype(np.int64)
    by_id = None if increasing else np.argsort(row_id, kind="stable")
    sorted_ids = row_id if by_id is None else row_id[by_id]
    pos = np.minimum(np.searchsorted(sorted_ids, ids), row_id.shape[0] - 1)
    rows = pos if by_id is None else by_id[pos]
    return np.where(sorted_ids[pos] == ids, rows, -1).astype(np.int64)


class Kept(NamedTuple):
    """Impulses kept for sleepers (:func:`kept_for_sleepers`): contacts (first, second: current rows,
    first < second; imp: P_n, T) and ground impulses (ground_rows, ground_imp), the first ``count`` /
    ``ground_count`` of each."""

    first: np.ndarray
    second: np.ndarray
    imp: np.ndarray
    count: int
    ground_rows: np.ndarray
    ground_imp: np.ndarray
    ground_count: int


#: nothing kept (nobody slept through the broadphase)
NOTHING_KEPT = Kept(np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros((0, 4)), 0, np.zeros(0, np.int64),
                    np.zeros((0, 4)), 0)


def kept_for_sleepers(get: Callable[..., np.ndarray], n: int, prev_n: int, row_start: np.ndarray,
                      entry_part: np.ndarray, entry_imp: np.ndarray, prev_gpn: np.ndarray, prev_gpt: np.ndarray,
                      moved: bool, old_row: np.ndarray, asleep: np.ndarray) -> Kept:
    """The stored impulses to keep for the sleepers before the table is written anew: the contacts
    between two particles asleep now (``asleep``: they slept through the broadphase, which reported
    none of their contacts, and were not woken) and their ground impulses. ``get(name, shape,
    dtype)`` hands out scratch buffers; ``old_row`` (with ``moved``): each particle's stored row."""
    new_row = np.zeros(0, dtype=np.int64)
    if moved:  # (old_row maps current rows to stored ones; the kept contacts need the other way)
        new_row = np.full(prev_n, -1, dtype=np.int64)
        known = old_row >= 0
        new_row[old_row[known]] = np.flatnonzero(known)
    stored = int(row_start[prev_n])
    first, second = get("kept_first", (stored,), np.int32), get("kept_second", (stored,), np.int32)
    imp = get("kept_imp", (stored, 4))
    count = sleeping_entries(prev_n, row_start, entry_part, entry_imp, moved, new_row, asleep, first, second, imp)
    ground_rows, ground_imp = get("kept_ground_rows", (n,), np.int64), get("kept_ground_imp", (n, 4))
    ground_count = sleeping_ground(n, prev_n, moved, old_row, asleep, prev_gpn, prev_gpt, ground_rows, ground_imp)
    return Kept(first, second, imp, count, ground_rows, ground_imp, ground_count)


@njit
def _recall_range(c0, c1, pi, pj, C, fraction, prev_n, moved, old_row, row_start, entry_part,
                  entry_imp):  # pragma: no cover - compiled
    """Start the active contacts c0..c1-1 from the impulses they ended last substep with (C's PN and
    T rows; zeros for a contact that is new: the preparation, told a recall follows, leaves the
    active contacts' impulse rows unwritten, one pass of writes less over C).

    Contact (i, j), i < j, scans row i of the table for j. The stored tangential impulse is
    projected onto the current tangent plane and both are scaled by ``fraction``. With
    ``moved`` (rows changed since: kills, spawns, a re-sort) each particle is looked up under the
    row it had, ``old_row`` (:func:`old_rows`; -1: it is new); when a re-sort swapped the pair's
    order, the stored tangential impulse (the one on the second particle) changes sign.
    Writes only the contacts' own rows (safe in parallel). A pass of its own after the contact
    preparation: done inside it, the lookups and the preparation's particle reads evict each other
    from the cache. (Written out here, not as a helper called per contact: a call that is not
    inlined costs reference counting on every array argument, several times the lookup.)
    """
    for c in range(c0, c1):
        if C[ME, c] == 0.0:  # inactive (or an infinite inverse mass): no warm start
            C[PN, c] = C[T0, c] = C[T1, c] = C[T2, c] = 0.0
            continue
        i = pi[c]
        j = pj[c]
        # T is the impulse on the pair's second particle (and -T on its first): stored for the pair
        # in its old row order, so it changes sign when the rows swapped the two (a re-sort)
        sign = 1.0
        e0 = e1 = 0  # the entries to scan (none: a new contact)
        if moved:
            a = old_row[i]
            b = old_row[j]
            if a > b:
                a, b = b, a
                sign = -1.0
            if a >= 0:
                e0 = row_start[a]
                e1 = row_start[a + 1]
        else:
            a = i
            b = j
            if b < prev_n:
                e0 = row_start[a]
                e1 = row_start[a + 1]
        pn = t0 = t1 = t2 = 0.0
        for e in range(e0, e1):
            if entry_part[e] != b:
                continue
            n0 = C[N0, c]
            n1 = C[N1, c]
            n2 = C[N2, c]
            o0 = sign * entry_imp[e, 1]
            o1 = sign * entry_imp[e, 2]
            o2 = sign * entry_imp[e, 3]
            tn = o0 * n0 + o1 * n1 + o2 * n2
            pn = fraction * entry_imp[e, 0]
            t0 = fraction * (o0 - tn * n0)
            t1 = fraction * (o1 - tn * n1)
            t2 = fraction * (o2 - tn * n2)
            break
        # every active contact's impulses are written here (the preparation leaves them to this pass)
        C[PN, c] = pn
        C[T0, c] = t0
        C[T1, c] = t1
        C[T2, c] = t2


@njit
def recall_serial(bounds, pi, pj, C, fraction, prev_n, moved, old_row, row_start, entry_part,
                  entry_imp):  # pragma: no cover - compiled
    """:func:`_recall_range` over the chunks ``bounds[k] .. bounds[k + 1]`` of the contacts."""
    for k in range(bounds.shape[0] - 1):
        _recall_range(bounds[k], bounds[k + 1], pi, pj, C, fraction, prev_n, moved, old_row, row_start,
                      entry_part, entry_imp)


@njit(parallel=True)
def recall_parallel(bounds, pi, pj, C, fraction, prev_n, moved, old_row, row_start, entry_part,
                    entry_imp):  # pragma: no cover - compiled
    """:func:`recall_serial` with the chunks spread over the threads (each writes only its rows)."""
    for k in prange(bounds.shape[0] - 1):
        _recall_range(bounds[k], bounds[k + 1], pi, pj, C, fraction, prev_n, moved, old_row, row_start,
                      entry_part, entry_imp)


@njit
def warm_ground(v, fraction, prev_n, moved, old_row, rows, gnormal, gpn, gpt, prev_gpn,
                prev_gpt):  # pragma: no cover - compiled
    """Start the ground rows from last substep's ground impulse of the same particle (under its
    old row when rows ``moved``), and apply it."""
    for k in range(rows.shape[0]):
        i = rows[k]
        o = old_row[i] if moved else i
        if o < 0 or o >= prev_n or prev_gpn[o] == 0.0:
            continue
        n0 = gnormal[k, 0]
        n1 = gnormal[k, 1]
        n2 = gnormal[k, 2]
        p = fraction * prev_gpn[o]
        t0 = prev_gpt[o, 0]
        t1 = prev_gpt[o, 1]
        t2 = prev_gpt[o, 2]
        tn = t0 * n0 + t1 * n1 + t2 * n2
        t0 = fraction * (t0 - tn * n0)
        t1 = fraction * (t1 - tn * n1)
        t2 = fraction * (t2 - tn * n2)
        gpn[k] = p
        gpt[k, 0] = t0
        gpt[k, 1] = t1
        gpt[k, 2] = t2
        v[i, 0] += p * n0 + t0
        v[i, 1] += p * n1 + t1
        v[i, 2] += p * n2 + t2


@njit
def _count_rows(pi, c0, c1, row_start):  # pragma: no cover - compiled
    """Count contacts c0..c1-1 into their first particle's row (``row_start[i + 1]``)."""
    for c in range(c0, c1):
        row_start[pi[c] + 1] += 1


@njit
def _file_entries(pi, pj, C, c0, c1, row_start, entry_part, entry_imp):  # pragma: no cover - compiled
    """Write contacts c0..c1-1 into their rows, ``row_start[i]`` being row i's cursor (advanced)."""
    for c in range(c0, c1):
        i = pi[c]
        e = row_start[i]
        row_start[i] = e + 1
        entry_part[e] = pj[c]
        entry_imp[e, 0] = C[PN, c]
        entry_imp[e, 1] = C[T0, c]
        entry_imp[e, 2] = C[T1, c]
        entry_imp[e, 3] = C[T2, c]


@njit
def sleeping_entries(prev_n, row_start, entry_part, entry_imp, moved, new_row, asleep, first, second,
                     imp):  # pragma: no cover - compiled
    """The stored contacts whose two particles are both asleep (they slept through this substep's
    broadphase, which therefore did not report them, and were not woken): written to ``first``,
    ``second`` (current rows, first < second) and ``imp`` (P_n, T_0, T_1, T_2); returns how many.

    ``new_row`` (with ``moved``): each stored row's current row, -1 for a particle killed since; a
    pair whose order the rows swapped has its tangential impulse (the one on the second particle)
    negated, as :func:`_recall_range` does. Neither particle of such a pair has moved since it was
    stored (sleepers do not), so the impulses are the contact's own when it wakes.
    """
    k = 0
    for a in range(prev_n):
        na = new_row[a] if moved else a
        if na < 0 or not asleep[na]:
            continue
        for e in range(row_start[a], row_start[a + 1]):
            b = entry_part[e]
            nb = new_row[b] if moved else b
            if nb < 0 or not asleep[nb]:
                continue
            sign = 1.0
            if na < nb:
                first[k] = na
                second[k] = nb
            else:
                first[k] = nb
                second[k] = na
                sign = -1.0
            imp[k, 0] = entry_imp[e, 0]
            imp[k, 1] = sign * entry_imp[e, 1]
            imp[k, 2] = sign * entry_imp[e, 2]
            imp[k, 3] = sign * entry_imp[e, 3]
            k += 1
    return k


@njit
def sleeping_ground(n, prev_n, moved, old_row, asleep, prev_gpn, prev_gpt, rows, imp):  # pragma: no cover
    """The stored ground impulses of the particles asleep now (they hold no ground row): their
    current rows into ``rows`` and (P_n, T_0, T_1, T_2) per unit mass into ``imp``; returns how many."""
    k = 0
    for i in range(n):
        if not asleep[i]:
            continue
        o = old_row[i] if moved else i
        if o < 0 or o >= prev_n or prev_gpn[o] == 0.0:
            continue
        rows[k] = i
        imp[k, 0] = prev_gpn[o]
        imp[k, 1] = prev_gpt[o, 0]
        imp[k, 2] = prev_gpt[o, 1]
        imp[k, 3] = prev_gpt[o, 2]
        k += 1
    return k


@njit
def _count_kept(first, nkept, row_start):  # pragma: no cover - compiled
    for k in range(nkept):
        row_start[first[k] + 1] += 1


@njit
def _file_kept(first, second, imp, nkept, row_start, entry_part, entry_imp):  # pragma: no cover - compiled
    """File the kept sleeping contacts after the solved ones (``row_start[i]``: row i's cursor)."""
    for k in range(nkept):
        i = first[k]
        e = row_start[i]
        row_start[i] = e + 1
        entry_part[e] = second[k]
        entry_imp[e, 0] = imp[k, 0]
        entry_imp[e, 1] = imp[k, 1]
        entry_imp[e, 2] = imp[k, 2]
        entry_imp[e, 3] = imp[k, 3]


@njit
def _finish_table(n, row_start, rows, gpn, gpt, prev_gpn, prev_gpt, grows, gimp, ngkept):  # pragma: no cover
    """After filing: every cursor stands at its row's end, so shifting by one restores the starts;
    then keep the sleepers' ground impulses and the ground rows' impulses per particle row."""
    for i in range(n, 0, -1):
        row_start[i] = row_start[i - 1]
    row_start[0] = 0
    for k in range(ngkept):
        i = grows[k]
        prev_gpn[i] = gimp[k, 0]
        prev_gpt[i, 0] = gimp[k, 1]
        prev_gpt[i, 1] = gimp[k, 2]
        prev_gpt[i, 2] = gimp[k, 3]
    for k in range(rows.shape[0]):
        i = rows[k]
        prev_gpn[i] = gpn[k]
        prev_gpt[i, 0] = gpt[k, 0]
        prev_gpt[i, 1] = gpt[k, 1]
        prev_gpt[i, 2] = gpt[k, 2]


@njit
def store_impulses(pi, pj, ids, n, C, rows, gpn, gpt, row_start, row_id, entry_part, entry_imp, prev_gpn,
                   prev_gpt, kept_first, kept_second, kept_imp, nkept, grows, gimp, ngkept):  # pragma: no cover
    """Keep this substep's impulses for the next one: contacts grouped by their first particle (CSR),
    then the kept sleeping contacts (``kept_*``, :func:`sleeping_entries`: none of them is among the
    solved ones), the ground rows' impulses per particle, and the sleepers' kept ground impulses
    (:func:`sleeping_ground`)."""
    for i in range(n + 1):
        row_start[i] = 0
    _count_rows(pi, 0, pi.shape[0], row_start)
    _count_kept(kept_first, nkept, row_start)
    for i in range(n):
        row_start[i + 1] += row_start[i]  # exclusive prefix sums: row i starts at row_start[i]
        row_id[i] = ids[i]
        prev_gpn[i] = 0.0
    _file_entries(pi, pj, C, 0, pi.shape[0], row_start, entry_part, entry_imp)
    _file_kept(kept_first, kept_second, kept_imp, nkept, row_start, entry_part, entry_imp)
    _finish_table(n, row_start, rows, gpn, gpt, prev_gpn, prev_gpt, grows, gimp, ngkept)


@njit(parallel=True)
def store_impulses_parallel(pi, pj, ids, n, C, rows, gpn, gpt, row_start, row_id, entry_part, entry_imp,
                            prev_gpn, prev_gpt, split, kept_first, kept_second, kept_imp, nkept, grows, gimp,
                            ngkept):  # pragma: no cover - compiled
    """:func:`store_impulses` with the two halves' contacts counted and filed at the same time:
    their first particles are disjoint, so they touch disjoint rows; the straddling contacts and the
    kept sleeping ones follow serially, so every row holds the same entries in the same order as the
    serial kernel makes."""
    m = pi.shape[0]
    for i in prange(n + 1):
        row_start[i] = 0
    for part in prange(2):
        _count_rows(pi, split[part], split[part + 1], row_start)
    _count_rows(pi, split[2], m, row_start)
    _count_kept(kept_first, nkept, row_start)
    for i in range(n):
        row_start[i + 1] += row_start[i]
    for i in prange(n):
        row_id[i] = ids[i]
        prev_gpn[i] = 0.0
    for part in prange(2):
        _file_entries(pi, pj, C, split[part], split[part + 1], row_start, entry_part, entry_imp)
    _file_entries(pi, pj, C, split[2], m, row_start, entry_part, entry_imp)
    _file_kept(kept_first, kept_second, kept_imp, nkept, row_start, entry_part, entry_imp)
    _finish_table(n, row_start, rows, gpn, gpt, prev_gpn, prev_gpt, grows, gimp, ngkept)
