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
pair of two sleepers, so their contacts are not solved, and a table made of the solved contacts
alone would forget them: a deposit woken later (sleep switched off, a kill overflow, a layer under
a disturbance) would start every contact cold and sag. So the sleepers' contacts go into a second
table of the same layout, the *dormant* one (:class:`Dormant`), with a flag per particle row:
``valid[i]``, particle i has slept at every store since the dormant table was written. An entry
counts while both its particles are valid; the ground impulse of a valid sleeper likewise
(``gpn``, ``gpt``). Neither particle of such a contact has moved since (sleepers do not), so when
it is solved again it starts from the impulses it had when its particles fell asleep. At each store
(:meth:`Dormant.keep`):

* a particle that sleeps now but is not valid (it fell asleep since the table was written, or
  woke and fell asleep again), or rows that moved (kills, spawns, a re-sort), rewrite the dormant
  table: every entry of the active table (the last solve's) and every counting dormant entry whose
  two particles sleep now, under their current rows (:func:`_count_dormant`,
  :func:`_file_dormant`), and the ground impulses of the particles asleep now;
* otherwise nothing is copied: a particle awake now loses its flag (a woken sleeper's contacts are
  solved from now on, and stored in the active table as solved), one pass over the flags.

The two tables never hold the same contact (a solved contact has a particle awake at its store,
whose flag is cleared then), so a lookup reads the active table, then the dormant one, and finds
exactly what one table holding both would. A settled deposit thus costs one pass over a flag per
particle per substep, where a copy of every sleeping contact into every new table cost some 60 % of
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
                  d_keys, d_imp, d_stamp, d_valid, d_since):  # pragma: no cover - compiled
    """Start the active contacts c0..c1-1 from the impulses they ended last substep with (C's PN and
    T rows; zeros for a contact that is new: the preparation, told a recall follows, leaves the
    active contacts' impulse rows unwritten, one pass of writes less over C).

    Contact (i, j), i < j, scans row i of the active table for j; not found there, it looks the pair
    up in the dormant table (``d_live``; :func:`dormant_entry`). The stored tangential impulse is
    projected onto the current tangent plane and both are scaled by ``fraction``. With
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
                e = dormant_entry(d_keys, d_stamp, d_valid, d_since, a, b)
                if e >= 0:
                    pn, t0, t1, t2 = _recalled(d_imp, e, sign, fraction, C, c)
        # every active contact's impulses are written here (the preparation leaves them to this pass)
        C[PN, c] = pn
        C[T0, c] = t0
        C[T1, c] = t1
        C[T2, c] = t2


@njit
def recall_serial(bounds, pi, pj, C, fraction, prev_n, moved, old_row, row_start, entry_part, entry_imp, d_live,
                  d_keys, d_imp, d_stamp, d_valid, d_since):  # pragma: no cover - compiled
    """:func:`_recall_range` over the chunks ``bounds[k] .. bounds[k + 1]`` of the contacts."""
    for k in range(bounds.shape[0] - 1):
        _recall_range(bounds[k], bounds[k + 1], pi, pj, C, fraction, prev_n, moved, old_row, row_start,
                      entry_part, entry_imp, d_live, d_keys, d_imp, d_stamp, d_valid, d_since)


@njit(parallel=True)
def recall_parallel(bounds, pi, pj, C, fraction, prev_n, moved, old_row, row_start, entry_part, entry_imp,
                    d_live, d_keys, d_imp, d_stamp, d_valid, d_since):  # pragma: no cover - compiled
    """:func:`recall_serial` with the chunks spread over the threads (each writes only its rows)."""
    for k in prange(bounds.shape[0] - 1):
        _recall_range(bounds[k], bounds[k + 1], pi, pj, C, fraction, prev_n, moved, old_row, row_start,
                      entry_part, entry_imp, d_live, d_keys, d_imp, d_stamp, d_valid, d_since)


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
    """What a lookup reads of the dormant table, all by the particle rows of the last store.

    ``live``: it holds anything. An open-addressing hash table of ``keys.shape[0]`` slots (a power of
    two): ``keys`` the pair ``a << 32 | b`` (stored rows, a < b; -1 an empty slot), ``imp`` its
    impulses (P_n, T in kg m/s, as the active table's), ``stamp`` the store it was written at. Per
    particle row: ``valid``, it sleeps and has slept at every store since ``since`` (the store it
    fell asleep at), and its ground impulse per unit mass ``gpn``, ``gpt`` (m/s). An entry counts
    when both its particles are valid and it was written no earlier than either fell asleep (an
    older one is from a sleep of theirs that ended)."""

    live: bool
    keys: np.ndarray
    imp: np.ndarray
    stamp: np.ndarray
    valid: np.ndarray
    since: np.ndarray
    gpn: np.ndarray
    gpt: np.ndarray


#: an empty dormant table (the arrays typed as a live one's, so the kernels compile once)
NO_DORMANT = DormantView(False, np.full(1, -1, np.int64), np.zeros((1, 4)), np.zeros(1, np.int64),
                         np.zeros(0, np.bool_), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3)))

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)  # 2^64 / phi (Fibonacci hashing)


@njit(inline="always")
def _slot(keys, key):  # pragma: no cover - compiled
    """The slot holding ``key``, or the empty slot where it would go (linear probing; the table is
    never more than half full)."""
    mask = np.uint64(keys.shape[0] - 1)
    s = (np.uint64(key) * _GOLDEN) >> np.uint64(32)  # (a multiplicative hash: its middle bits)
    while True:
        k = keys[s & mask]
        if k == key or k == -1:
            return np.int64(s & mask)
        s += np.uint64(1)


@njit(inline="always")
def dormant_entry(keys, stamp, valid, since, a, b):  # pragma: no cover - compiled
    """The slot of the counting entry of pair (a, b), a < b (stored rows), or -1."""
    if not (valid[a] and valid[b]):
        return -1
    key = (np.int64(a) << 32) | np.int64(b)
    e = _slot(keys, key)
    if keys[e] != key or stamp[e] < since[a] or stamp[e] < since[b]:
        return -1
    return e


@njit
def _insert(keys, imp, stamp, key, p, t0, t1, t2, clock):  # pragma: no cover - compiled
    """Write pair ``key``'s impulses at store ``clock``; returns 1 when it took an empty slot."""
    e = _slot(keys, key)
    fresh = 1 if keys[e] == -1 else 0
    keys[e] = key
    imp[e, 0] = p
    imp[e, 1] = t0
    imp[e, 2] = t1
    imp[e, 3] = t2
    stamp[e] = clock
    return fresh


@njit
def _carry_over(keys, imp, stamp, valid, since, gpn, gpt, new_row, n_keys, n_imp, n_stamp, n_valid, n_since, n_gpn,
                n_gpt, asleep, clock):  # pragma: no cover - compiled
    """Write the counting entries of a table (by its rows) whose particles both sleep now into a fresh
    one (``n_*``, empty keys) under the current rows: ``new_row`` each old row's current one (-1:
    killed; the identity when the rows did not move). A pair whose order the rows swapped has its
    tangential impulse (the one on the second particle) negated, as :func:`_recall_range` does. The
    flags go over likewise (a particle awake now is not valid), every sleeper's ``since`` and every
    entry's stamp becoming ``clock``. Returns the slots taken."""
    for i in range(n_valid.shape[0]):
        n_valid[i] = False
        n_since[i] = clock
    for o in range(valid.shape[0]):
        i = new_row[o]
        if 0 <= i < n_valid.shape[0] and valid[o] and asleep[i]:
            n_valid[i] = True
            n_gpn[i] = gpn[o]
            n_gpt[i, 0] = gpt[o, 0]
            n_gpt[i, 1] = gpt[o, 1]
            n_gpt[i, 2] = gpt[o, 2]
    used = 0
    for e in range(keys.shape[0]):
        key = keys[e]
        if key == -1:
            continue
        a = key >> 32
        b = key & 0xFFFFFFFF
        if not (valid[a] and valid[b]) or stamp[e] < since[a] or stamp[e] < since[b]:
            continue
        na = new_row[a]
        nb = new_row[b]
        if not (0 <= na < n_valid.shape[0] and 0 <= nb < n_valid.shape[0] and n_valid[na] and n_valid[nb]):
            continue
        sign = 1.0 if na < nb else -1.0
        used += _insert(n_keys, n_imp, n_stamp, (min(na, nb) << 32) | max(na, nb), imp[e, 0], sign * imp[e, 1],
                        sign * imp[e, 2], sign * imp[e, 3], clock)
    return used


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
def _absorb_active(prev_n, row_start, entry_part, entry_imp, moved, new_row, asleep, keys, imp, stamp,
                   clock):  # pragma: no cover - compiled
    """Write the active table's entries (stored rows) whose two particles sleep now into the dormant
    table under the current rows, at store ``clock``. (Such a contact was solved with one of them
    awake, which therefore fell asleep since.) Returns the slots taken."""
    used = 0
    for a in range(prev_n):
        na = new_row[a] if moved else a
        if na < 0 or not asleep[na]:
            continue
        for e in range(row_start[a], row_start[a + 1]):
            b = entry_part[e]
            nb = new_row[b] if moved else b
            if nb < 0 or not asleep[nb]:
                continue
            sign = 1.0 if na < nb else -1.0
            used += _insert(keys, imp, stamp, (np.int64(min(na, nb)) << 32) | np.int64(max(na, nb)), entry_imp[e, 0],
                            sign * entry_imp[e, 1], sign * entry_imp[e, 2], sign * entry_imp[e, 3], clock)
    return used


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
             prev_gpn: np.ndarray, prev_gpt: np.ndarray, moved: bool, old_row: np.ndarray,
             asleep: np.ndarray) -> None:
        """Bring the table up to a store, before the active table (``row_start`` .. ``prev_gpt``: the
        last solve's, by its ``prev_n`` rows) is written anew: ``asleep`` who sleeps now (``n``
        current rows); ``moved``: the rows changed since the last store, ``old_row`` each particle's
        row then (:func:`old_rows`). Costs a pass over the flags, plus the active table's entries
        when someone fell asleep, plus the whole table when rows moved or it needs room."""
        if not asleep.any():
            self.clear()
            return
        self._clock += 1
        new_row = np.zeros(0, dtype=np.int64)
        if moved:  # (old_row maps current rows to stored ones; the entries need the other way)
            new_row = np.full(prev_n, -1, dtype=np.int64)
            known = old_row >= 0
            new_row[old_row[known]] = np.flatnonzero(known)
        view = self.view
        entries = int(row_start[prev_n])  # the most the active table can add
        if not view.live:
            self._fresh(n, max(entries, 1))
        elif moved or view.valid.shape[0] != n or 2 * (self._used + entries) > view.keys.shape[0]:
            # rewrite under the current rows, dropping what no longer counts (and making room)
            identity = np.arange(view.valid.shape[0], dtype=np.int64)
            old = view
            self._fresh(n, self._used + entries)
            v = self.view
            self._used = int(_carry_over(old.keys, old.imp, old.stamp, old.valid, old.since, old.gpn, old.gpt,
                                         new_row if moved else identity, v.keys, v.imp, v.stamp, v.valid, v.since,
                                         v.gpn, v.gpt, asleep, self._clock))
        v = self.view
        if _fall_asleep(prev_n, moved, old_row, asleep, v.valid, v.since, v.gpn, v.gpt, prev_gpn, prev_gpt,
                        self._clock) and entries:
            self._used += int(_absorb_active(prev_n, row_start, entry_part, entry_imp, moved, new_row, asleep, v.keys,
                                             v.imp, v.stamp, self._clock))

    def _fresh(self, n: int, entries: int) -> None:
        """An empty table for ``n`` rows with room for ``entries`` (at most half full), nobody valid."""
        slots = 1 << max(4, int(2 * entries - 1).bit_length())
        self.view = DormantView(True, np.full(slots, -1, np.int64), np.empty((slots, 4)), np.empty(slots, np.int64),
                                np.zeros(n, np.bool_), np.zeros(n, np.int64), np.zeros(n), np.zeros((n, 3)))
        self._used = 0
