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

**Sleepers keep theirs** (with the narrowphase's ``keep_sleeping``, its default). The broadphase
reports no pair of two sleepers, so their contacts are not solved, and a table made of the solved
contacts alone would forget them: a deposit woken later (sleep switched off, a kill overflow, a
layer under a disturbance) would start every contact cold and sag. So the sleepers' contacts are
kept in a second table, the *dormant* one (:class:`Dormant`): a hash table keyed by the two
particles' ids (which kills, spawns and re-sorts leave alone, so moving rows moves no entry), each
entry stamped with the store that wrote it, and per particle row a flag ``valid`` (it has slept at
every store since ``since``, the store it fell asleep at) and its ground impulse. An entry counts
while both its particles are valid and it is no older than either one's ``since``; an older one
is left from a sleep of theirs that ended. Neither particle of a counting contact has moved since
it was written (sleepers do not), so when it is solved again it starts from the impulses it had
when its particles fell asleep. (One exception: substeps the narrowphase skips, the broadphase
switched off, store nothing, so a sleeper that woke and moved meanwhile keeps its flag until the
next store, and its contacts may start once from the impulses they slept with: only a warm start,
which the sweeps correct.) At each store (:meth:`Dormant.keep`): a particle awake now loses
its flag (its contacts are solved from now on, and stored in the active table as solved); a
particle asleep now but not valid fell asleep since the last store: it becomes valid, and the
active table's entries of two particles asleep now are written in (:func:`_absorb_active`); moved
rows carry the flags to the new rows. A table that would be more than half full is rewritten
with the entries that count (:func:`_compact`), at twice their number.

The two tables never hold the same *counting* contact (a solved contact has a particle awake at
its store, whose flag is cleared then), so a lookup reads the active table, then the dormant one,
and finds exactly what one table holding both would: what the last store held, solved or kept,
of two particles asleep at every store since. A settled deposit thus costs a pass over a flag per
particle per substep, where copying every sleeping contact into every new table cost some 60 % of
its step (docs/physics.md).

**Matching** (:func:`recall_serial`): contact (i, j) scans row i of the table for j, a
few entries. The stored tangential impulse is projected onto the
current tangent plane (the normal turned a little), and ``fraction`` of both
is used.

The contact array ``C`` has the layout of :mod:`systems.contact_sweeps`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from engine.jit import njit, prange
from systems.contact_sweeps import ME, N0, N1, N2, PN, T0, T1, T2

__all__ = ["ID_TABLE", "NO_DORMANT", "Dormant", "old_rows", "recall_parallel", "recall_serial", "store_impulses",
           "store_impulses_parallel", "warm_ground"]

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


@njit(inline="always")
def _recalled(imp, e, sign, fraction, C, c):  # pragma: no cover - compiled
    """Entry e of ``imp`` as contact c's starting impulses (P_n, T_0, T_1, T_2): the stored tangential
    impulse (times ``sign``) projected onto the current tangent plane, both scaled by ``fraction``."""
    n0 = C[N0, c]
    n1 = C[N1, c]
    n2 = C[N2, c]
    o0 = sign * imp[e, 1]
    o1 = sign * imp[e, 2]
    o2 = sign * imp[e, 3]
    tn = o0 * n0 + o1 * n1 + o2 * n2
    return fraction * imp[e, 0], fraction * (o0 - tn * n0), fraction * (o1 - tn * n1), fraction * (o2 - tn * n2)


@njit
def _recall_range(c0, c1, pi, pj, C, fraction, prev_n, moved, old_row, row_start, entry_part, entry_imp, d_live,
                  d_lo, d_hi, d_imp, d_stamp, d_valid, d_since, ids):  # pragma: no cover - compiled
    """Start the active contacts c0..c1-1 from the impulses they ended last substep with (C's PN and
    T rows; zeros for a contact that is new: the preparation, told a recall follows, leaves the
    active contacts' impulse rows unwritten, one pass of writes less over C).

    Contact (i, j), i < j, scans row i of the active table for j; not found there, it looks the pair
    up in the dormant table (``d_live``; :func:`dormant_entry`, by the particles' ``ids``). The
    stored tangential impulse is projected onto the current tangent plane and both are scaled by
    ``fraction``. With
    ``moved`` (rows changed since: kills, spawns, a re-sort) each particle is looked up under the
    row it had, ``old_row`` (:func:`old_rows`; -1: it is new); when a re-sort swapped the pair's
    order, the stored tangential impulse (the one on the second particle) changes sign.
    Writes only the contacts' own rows (safe in parallel). A pass of its own after the contact
    preparation: done inside it, the lookups and the preparation's particle reads evict each other
    from the cache.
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
        a = i
        b = j
        if moved:
            a = old_row[i]
            b = old_row[j]
            if a > b:
                a, b = b, a
                sign = -1.0
        pn = t0 = t1 = t2 = 0.0
        if 0 <= a and b < prev_n:  # both were there at the store (else a new contact)
            found = False
            for e in range(row_start[a], row_start[a + 1]):
                if entry_part[e] == b:
                    pn, t0, t1, t2 = _recalled(entry_imp, e, sign, fraction, C, c)
                    found = True
                    break
            if not found and d_live:
                e = dormant_entry(d_lo, d_hi, d_stamp, d_valid, d_since, a, b, ids[i], ids[j])
                if e >= 0:  # (its T is the impulse on the particle with the higher id)
                    pn, t0, t1, t2 = _recalled(d_imp, e, 1.0 if ids[i] < ids[j] else -1.0, fraction, C, c)
        # every active contact's impulses are written here (the preparation leaves them to this pass)
        C[PN, c] = pn
        C[T0, c] = t0
        C[T1, c] = t1
        C[T2, c] = t2


@njit
def recall_serial(bounds, pi, pj, C, fraction, prev_n, moved, old_row, row_start, entry_part, entry_imp, d_live,
                  d_lo, d_hi, d_imp, d_stamp, d_valid, d_since, ids):  # pragma: no cover - compiled
    """:func:`_recall_range` over the chunks ``bounds[k] .. bounds[k + 1]`` of the contacts."""
    for k in range(bounds.shape[0] - 1):
        _recall_range(bounds[k], bounds[k + 1], pi, pj, C, fraction, prev_n, moved, old_row, row_start,
                      entry_part, entry_imp, d_live, d_lo, d_hi, d_imp, d_stamp, d_valid, d_since, ids)


@njit(parallel=True)
def recall_parallel(bounds, pi, pj, C, fraction, prev_n, moved, old_row, row_start, entry_part, entry_imp,
                    d_live, d_lo, d_hi, d_imp, d_stamp, d_valid, d_since, ids):  # pragma: no cover - compiled
    """:func:`recall_serial` with the chunks spread over the threads (each writes only its rows)."""
    for k in prange(bounds.shape[0] - 1):
        _recall_range(bounds[k], bounds[k + 1], pi, pj, C, fraction, prev_n, moved, old_row, row_start,
                      entry_part, entry_imp, d_live, d_lo, d_hi, d_imp, d_stamp, d_valid, d_since, ids)


@njit
def warm_ground(v, fraction, prev_n, moved, old_row, rows, gnormal, gpn, gpt, prev_gpn, prev_gpt, d_live, d_gpn,
                d_gpt, d_valid):  # pragma: no cover - compiled
    """Start the ground rows from last substep's ground impulse of the same particle (under its
    old row when rows ``moved``; the dormant table's for a particle valid there, which held no
    ground row then), and apply it."""
    for k in range(rows.shape[0]):
        i = rows[k]
        o = old_row[i] if moved else i
        if o < 0 or o >= prev_n:
            continue
        if prev_gpn[o] != 0.0:
            p = prev_gpn[o]
            t0 = prev_gpt[o, 0]
            t1 = prev_gpt[o, 1]
            t2 = prev_gpt[o, 2]
        elif d_live and d_valid[o] and d_gpn[o] != 0.0:
            p = d_gpn[o]
            t0 = d_gpt[o, 0]
            t1 = d_gpt[o, 1]
            t2 = d_gpt[o, 2]
        else:
            continue
        n0 = gnormal[k, 0]
        n1 = gnormal[k, 1]
        n2 = gnormal[k, 2]
        p *= fraction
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
def _finish_table(n, row_start, rows, gpn, gpt, prev_gpn, prev_gpt):  # pragma: no cover - compiled
    """After filing: every cursor stands at its row's end, so shifting by one restores the starts;
    then keep the ground rows' impulses per particle row."""
    for i in range(n, 0, -1):
        row_start[i] = row_start[i - 1]
    row_start[0] = 0
    for k in range(rows.shape[0]):
        i = rows[k]
        prev_gpn[i] = gpn[k]
        prev_gpt[i, 0] = gpt[k, 0]
        prev_gpt[i, 1] = gpt[k, 1]
        prev_gpt[i, 2] = gpt[k, 2]


@njit
def store_impulses(pi, pj, ids, n, C, rows, gpn, gpt, row_start, row_id, entry_part, entry_imp, prev_gpn,
                   prev_gpt):  # pragma: no cover - compiled
    """Keep this substep's impulses for the next one, the active table: contacts grouped by their
    first particle (CSR) and the ground rows' impulses per particle."""
    for i in range(n + 1):
        row_start[i] = 0
    _count_rows(pi, 0, pi.shape[0], row_start)
    for i in range(n):
        row_start[i + 1] += row_start[i]  # exclusive prefix sums: row i starts at row_start[i]
        row_id[i] = ids[i]
        prev_gpn[i] = 0.0
    _file_entries(pi, pj, C, 0, pi.shape[0], row_start, entry_part, entry_imp)
    _finish_table(n, row_start, rows, gpn, gpt, prev_gpn, prev_gpt)


@njit(parallel=True)
def store_impulses_parallel(pi, pj, ids, n, C, rows, gpn, gpt, row_start, row_id, entry_part, entry_imp,
                            prev_gpn, prev_gpt, split):  # pragma: no cover - compiled
    """:func:`store_impulses` with the two halves' contacts counted and filed at the same time:
    their first particles are disjoint, so they touch disjoint rows; the straddling contacts follow
    serially, so every row holds the same entries in the same order as the serial kernel makes."""
    m = pi.shape[0]
    for i in prange(n + 1):
        row_start[i] = 0
    for part in prange(2):
        _count_rows(pi, split[part], split[part + 1], row_start)
    _count_rows(pi, split[2], m, row_start)
    for i in range(n):
        row_start[i + 1] += row_start[i]
    for i in prange(n):
        row_id[i] = ids[i]
        prev_gpn[i] = 0.0
    for part in prange(2):
        _file_entries(pi, pj, C, split[part], split[part + 1], row_start, entry_part, entry_imp)
    _file_entries(pi, pj, C, split[2], m, row_start, entry_part, entry_imp)
    _finish_table(n, row_start, rows, gpn, gpt, prev_gpn, prev_gpt)


# ---------------------------------------------------------------------------------------------
# The dormant table: the sleepers' contacts (module docstring, "Sleepers keep theirs")
# ---------------------------------------------------------------------------------------------
class DormantView(NamedTuple):
    """What a lookup reads of the dormant table.

    ``live``: it holds anything. An open-addressing hash table of ``key_lo.shape[0]`` slots (a power
    of two) keyed by the pair's particle ids (``key_lo`` < ``key_hi``; ``key_lo`` -1: an empty slot;
    ids survive kills, spawns and re-sorts, so rows moving leave the entries where they are): ``imp``
    its impulses (P_n, T in kg m/s, T the impulse on the particle with the higher id), ``stamp``
    the store it was written at. Per particle, by the rows of the last store: ``valid``, it sleeps
    and has slept at every store since ``since`` (the store it fell asleep at), and its ground
    impulse per unit mass ``gpn``, ``gpt`` (m/s). An entry counts when both its particles are valid
    and it was written no earlier than either fell asleep (an older one is from a sleep of theirs
    that ended)."""

    live: bool
    key_lo: np.ndarray
    key_hi: np.ndarray
    imp: np.ndarray
    stamp: np.ndarray
    valid: np.ndarray
    since: np.ndarray
    gpn: np.ndarray
    gpt: np.ndarray


#: an empty dormant table (the arrays typed as a live one's, so the kernels compile once)
NO_DORMANT = DormantView(False, np.full(1, -1, np.int64), np.full(1, -1, np.int64), np.zeros((1, 4)),
                         np.zeros(1, np.int64), np.zeros(0, np.bool_), np.zeros(0, np.int64), np.zeros(0),
                         np.zeros((0, 3)))

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)  # 2^64 / phi (Fibonacci hashing)
#: the fewest slots a table has
MIN_SLOTS = 16


@njit(inline="always")
def _slot(key_lo, key_hi, lo, hi):  # pragma: no cover - compiled
    """The slot holding pair (lo, hi), or the empty slot where it would go (linear probing; the
    table is never more than half full)."""
    mask = np.uint64(key_lo.shape[0] - 1)
    s = (((np.uint64(lo) * _GOLDEN) ^ np.uint64(hi)) * _GOLDEN) >> np.uint64(32)  # (a multiplicative hash)
    while True:
        e = s & mask
        k = key_lo[e]
        if k == -1 or (k == lo and key_hi[e] == hi):
            return np.int64(e)
        s += np.uint64(1)


@njit(inline="always")
def dormant_entry(key_lo, key_hi, stamp, valid, since, a, b, id_a, id_b):  # pragma: no cover - compiled
    """The slot of the counting entry of the particles at rows a and b of the last store (ids id_a,
    id_b), or -1. Its T is the impulse on the one with the higher id."""
    if not (valid[a] and valid[b]):
        return -1
    lo = min(id_a, id_b)
    e = _slot(key_lo, key_hi, lo, max(id_a, id_b))
    if key_lo[e] != lo or stamp[e] < since[a] or stamp[e] < since[b]:
        return -1
    return e


@njit
def _insert(key_lo, key_hi, imp, stamp, lo, hi, p, t0, t1, t2, clock):  # pragma: no cover - compiled
    """Write pair (lo, hi)'s impulses at store ``clock``; returns 1 when it took an empty slot."""
    e = _slot(key_lo, key_hi, lo, hi)
    fresh = 1 if key_lo[e] == -1 else 0
    key_lo[e] = lo
    key_hi[e] = hi
    imp[e, 0] = p
    imp[e, 1] = t0
    imp[e, 2] = t1
    imp[e, 3] = t2
    stamp[e] = clock
    return fresh


@njit
def _fall_asleep(prev_n, moved, old_row, asleep, valid, since, gpn, gpt, prev_gpn, prev_gpt,
                 clock):  # pragma: no cover - compiled
    """The flags at a store (current rows): a particle awake now is not valid; one asleep now but not
    valid fell asleep since the last store: valid from ``clock`` on, with the ground impulse the
    active table has for it (it had a ground row then; else zeros). Returns how many fell asleep."""
    fell = 0
    for i in range(asleep.shape[0]):
        if not asleep[i]:
            valid[i] = False
            continue
        if valid[i]:
            continue
        fell += 1
        valid[i] = True
        since[i] = clock
        o = old_row[i] if moved else i
        known = 0 <= o < prev_n
        gpn[i] = prev_gpn[o] if known else 0.0
        gpt[i, 0] = prev_gpt[o, 0] if known else 0.0
        gpt[i, 1] = prev_gpt[o, 1] if known else 0.0
        gpt[i, 2] = prev_gpt[o, 2] if known else 0.0
    return fell


@njit
def _absorb_active(prev_n, row_start, entry_part, entry_imp, row_id, moved, new_row, asleep, key_lo, key_hi, imp,
                   stamp, clock, fill):  # pragma: no cover - compiled
    """The active table's entries (stored rows; ``row_id`` their ids) whose two particles sleep now
    (``asleep`` by the current rows; ``new_row`` with ``moved``: each stored row's current one, -1
    for a particle killed since): with ``fill``, written into the dormant table at store ``clock``
    (T turned to the particle with the higher id) and the slots they took returned; without, only
    counted. (Such a contact was solved with one of them awake, which therefore fell asleep since.)"""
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
            if not fill:
                k += 1
                continue
            ia = row_id[a]
            ib = row_id[b]
            sign = 1.0 if ia < ib else -1.0  # (stored: T on the pair's second row, b)
            k += _insert(key_lo, key_hi, imp, stamp, min(ia, ib), max(ia, ib), entry_imp[e, 0],
                         sign * entry_imp[e, 1], sign * entry_imp[e, 2], sign * entry_imp[e, 3], clock)
    return k


@njit
def _compact(key_lo, key_hi, imp, stamp, valid, since, row_lo, row_hi, n_lo, n_hi, n_imp, n_stamp,
             fill):  # pragma: no cover - compiled
    """The counting entries (flags by the current rows; ``row_lo``, ``row_hi``: each slot's two
    particles' current rows, -1 for one killed since, whose entries count no more): with ``fill``
    written into the fresh table
    ``n_*`` (empty keys), else only counted. Returns how many."""
    k = 0
    for e in range(key_lo.shape[0]):
        lo = key_lo[e]
        if lo == -1:
            continue
        a = row_lo[e]
        b = row_hi[e]
        if a < 0 or b < 0 or not (valid[a] and valid[b]) or stamp[e] < since[a] or stamp[e] < since[b]:
            continue
        if fill:
            _insert(n_lo, n_hi, n_imp, n_stamp, lo, key_hi[e], imp[e, 0], imp[e, 1], imp[e, 2], imp[e, 3],
                    stamp[e])
        k += 1
    return k


def _slots_for(entries: int) -> int:
    """A power of two at least twice ``entries`` (and at least :data:`MIN_SLOTS`)."""
    return max(MIN_SLOTS, 1 << int(2 * entries - 1).bit_length()) if entries > 0 else MIN_SLOTS


class Dormant:
    """The dormant table (module docstring, "Sleepers keep theirs"): the contacts and ground impulses
    of the sleepers, kept apart from the active table so that a settled deposit is not copied every
    substep. :attr:`view` is what the lookups read; :meth:`keep` brings it up to each store."""

    def __init__(self) -> None:
        self.view: DormantView = NO_DORMANT
        self._used = 0  # slots taken (counting entries and stale ones)
        self._clock = 0  # stores so far

    def clear(self) -> None:
        """Forget every kept impulse."""
        self.view = NO_DORMANT
        self._used = 0

    def keep(self, n: int, prev_n: int, row_start: np.ndarray, entry_part: np.ndarray, entry_imp: np.ndarray,
             prev_gpn: np.ndarray, prev_gpt: np.ndarray, row_id: np.ndarray, moved: bool, old_row: np.ndarray,
             asleep: np.ndarray, ids: np.ndarray) -> None:
        """Bring the table up to a store, before the active table (``row_start`` .. ``prev_gpt``: the
        last solve's, by its ``prev_n`` rows, ``row_id`` their ids) is written anew: ``asleep`` who
        sleeps now and ``ids`` their ids (``n`` current rows); ``moved``: the rows changed since the
        last store, ``old_row`` each particle's row then (:func:`old_rows`).

        Costs a pass over the flags (and, when rows moved, one to carry them to the new rows), plus
        two over the active table when someone fell asleep (count, then write), plus two over the
        table when it needs room (it is then rewritten with the entries that still count, at twice
        their number; it shrinks only then, or when nobody sleeps)."""
        if not asleep.any():
            self.clear()
            return
        self._clock += 1
        view = self.view
        if not view.live:
            view = self._fresh(n, MIN_SLOTS)
        elif moved or view.valid.shape[0] != n:  # the flags go to the current rows; the entries stay
            view = self._moved_flags(n, view, old_row)
        if not _fall_asleep(prev_n, moved, old_row, asleep, view.valid, view.since, view.gpn, view.gpt, prev_gpn,
                            prev_gpt, self._clock) or not row_start[prev_n]:
            return
        new_row = np.zeros(0, dtype=np.int64)
        if moved:  # (old_row maps current rows to stored ones; the entries need the other way)
            new_row = np.full(prev_n, -1, dtype=np.int64)
            known = old_row >= 0
            new_row[old_row[known]] = np.flatnonzero(known)
        args = (prev_n, row_start, entry_part, entry_imp, row_id, moved, new_row, asleep)
        incoming = int(_absorb_active(*args, view.key_lo, view.key_hi, view.imp, view.stamp, self._clock, False))
        if 2 * (self._used + incoming) > view.key_lo.shape[0]:
            view = self._compacted(view, ids, incoming)
        self._used += int(_absorb_active(*args, view.key_lo, view.key_hi, view.imp, view.stamp, self._clock, True))

    def _fresh(self, n: int, slots: int) -> DormantView:
        """An empty table of ``slots`` slots for ``n`` rows, nobody valid."""
        self.view = DormantView(True, np.full(slots, -1, np.int64), np.empty(slots, np.int64), np.empty((slots, 4)),
                                np.empty(slots, np.int64), np.zeros(n, np.bool_), np.zeros(n, np.int64), np.zeros(n),
                                np.zeros((n, 3)))
        self._used = 0
        return self.view

    def _moved_flags(self, n: int, view: DormantView, old_row: np.ndarray) -> DormantView:
        """The flags carried to the current rows (a particle new since the last store is not valid)."""
        known = (old_row >= 0) & (old_row < view.valid.shape[0])
        rows, old = np.flatnonzero(known), old_row[known]
        valid, since = np.zeros(n, np.bool_), np.zeros(n, np.int64)
        gpn, gpt = np.zeros(n), np.zeros((n, 3))
        valid[rows], since[rows], gpn[rows], gpt[rows] = view.valid[old], view.since[old], view.gpn[old], view.gpt[old]
        self.view = view._replace(valid=valid, since=since, gpn=gpn, gpt=gpt)
        return self.view

    def _compacted(self, view: DormantView, ids: np.ndarray, incoming: int) -> DormantView:
        """The table rewritten with its counting entries only, with room for ``incoming`` more."""
        taken = view.key_lo != -1  # (each slot's particles by their ids, as the active table finds them)
        row_lo, row_hi = np.full(taken.shape[0], -1, np.int64), np.full(taken.shape[0], -1, np.int64)
        row_lo[taken], row_hi[taken] = old_rows(ids, view.key_lo[taken]), old_rows(ids, view.key_hi[taken])
        args = (view.key_lo, view.key_hi, view.imp, view.stamp, view.valid, view.since, row_lo, row_hi)
        live = int(_compact(*args, view.key_lo, view.key_hi, view.imp, view.stamp, False))
        slots = _slots_for(live + incoming)
        fresh = self._fresh(view.valid.shape[0], slots)._replace(valid=view.valid, since=view.since, gpn=view.gpn,
                                                                  gpt=view.gpt)
        _compact(*args, fresh.key_lo, fresh.key_hi, fresh.imp, fresh.stamp, True)
        self.view, self._used = fresh, live
        return fresh
