"""The dormant table keeps exactly the sleepers' impulses a table rewritten every store would keep.

Independent answer: a reference model of the rule, written with dicts keyed by particle id (no
rows, no flags, no hashing). At every store, the impulses kept for the sleepers are those of the
contacts and ground rows the last store held (solved ones or kept ones) whose particles sleep now;
the table the next substep reads is those plus the contacts and ground rows just solved. A contact
is solved only with one of its particles awake. The dormant table
(:class:`systems.contact_memory.Dormant`) must answer every lookup as that model does, through
random sequences of particles falling asleep, waking, being killed, spawned and re-sorted.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st


def _csr(n: int, active: dict[tuple[int, int], np.ndarray]):
    """The active table (by rows) of contacts ``active`` {(row a, row b), a < b: impulses}."""
    row_start = np.zeros(n + 1, np.int32)
    for a, _ in active:
        row_start[a + 1] += 1
    row_start = np.cumsum(row_start).astype(np.int32)
    cursor = row_start[:-1].copy()
    part = np.zeros(max(len(active), 1), np.int32)
    imp = np.zeros((max(len(active), 1), 4))
    for (a, b), value in active.items():
        part[cursor[a]] = b
        imp[cursor[a]] = value
        cursor[a] += 1
    return row_start, part, imp


def _as_pair(ids: np.ndarray, a: int, b: int, value: np.ndarray):
    """Rows (a, b), a < b, and their impulses (T on b) as the model keeps them: by ids, T on the second."""
    return (int(ids[a]), int(ids[b])), value.copy()


def _model_lookup(model: dict, ia: int, ib: int) -> np.ndarray | None:
    """The model's impulses for ids (ia, ib), T on ib."""
    if (ia, ib) in model:
        return model[(ia, ib)]
    if (ib, ia) in model:
        value = model[(ib, ia)].copy()
        value[1:] *= -1.0  # T is the impulse on the second particle: the other one's is -T
        return value
    return None


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n0=st.integers(2, 30), steps=st.integers(1, 25),
       p_sleep=st.floats(0.0, 0.6), p_wake=st.floats(0.0, 0.4), p_move=st.floats(0.0, 0.5))
def test_the_dormant_table_answers_as_a_table_rewritten_every_store(seed, n0, steps, p_sleep, p_wake, p_move):
    from systems.contact_memory import Dormant, dormant_entry

    rng = np.random.default_rng(seed)
    ids = np.arange(n0, dtype=np.int64)
    next_id = n0
    asleep = np.zeros(n0, np.bool_)
    dormant = Dormant()
    # the last store: its rows' ids, active table (rows) and ground impulses (rows), and the model
    stored_ids = ids.copy()
    active: dict[tuple[int, int], np.ndarray] = {}
    ground = np.zeros(n0)
    ground_t = np.zeros((n0, 3))
    model: dict[tuple[int, int], np.ndarray] = {}  # by ids: what the last store held, solved or kept
    model_ground: dict[int, np.ndarray] = {}
    for _ in range(steps):
        # the rows change: kills, spawns (awake), a re-sort
        if rng.random() < p_move:
            keep = rng.random(ids.shape[0]) > 0.15
            ids, asleep = ids[keep], asleep[keep]
            spawned = int(rng.integers(0, 3))
            ids = np.concatenate([ids, np.arange(next_id, next_id + spawned)])
            asleep = np.concatenate([asleep, np.zeros(spawned, np.bool_)])
            next_id += spawned
            if rng.random() < 0.5:
                order = rng.permutation(ids.shape[0])
                ids, asleep = ids[order], asleep[order]
        n, prev_n = ids.shape[0], stored_ids.shape[0]
        where = {int(k): r for r, k in enumerate(stored_ids)}
        old_row = np.array([where.get(int(k), -1) for k in ids], dtype=np.int64)
        moved = not (n == prev_n and np.array_equal(ids, stored_ids))
        # particles fall asleep and wake
        asleep = np.where(asleep, rng.random(n) > p_wake, rng.random(n) < p_sleep)
        row_start, part, imp = _csr(prev_n, active)
        dormant.keep(n, prev_n, row_start, part, imp, ground, ground_t, stored_ids, moved, old_row, asleep, ids)
        # the model: keep what the last store held of two (one) particles asleep now
        sleeping = {int(k) for k in ids[asleep]}
        model = {pair: value for pair, value in model.items() if pair[0] in sleeping and pair[1] in sleeping}
        model_ground = {k: value for k, value in model_ground.items() if k in sleeping}
        # every lookup the next substep can make of the sleepers' contacts, against the model
        view = dormant.view
        for a in range(n):
            if asleep[a] and view.live and view.valid[a] and view.gpn[a] != 0.0:
                got_ground = np.array([view.gpn[a], *view.gpt[a]])
            else:
                got_ground = None
            want_ground = model_ground.get(int(ids[a]))
            assert (got_ground is None) == (want_ground is None)
            if want_ground is not None:
                np.testing.assert_array_equal(got_ground, want_ground)
            for b in range(a + 1, n):
                e = -1
                if view.live:
                    e = dormant_entry(view.key_lo, view.key_hi, view.stamp, view.valid, view.since, a, b, ids[a],
                                      ids[b])
                want = _model_lookup(model, int(ids[a]), int(ids[b]))
                assert (e >= 0) == (want is not None), (a, b)
                if want is not None:  # (the table's T is the impulse on the higher id)
                    got = view.imp[e] * (1.0 if ids[a] < ids[b] else np.array([1.0, -1.0, -1.0, -1.0]))
                    np.testing.assert_array_equal(got, want)
        # this substep solves contacts with a particle awake, and ground rows of awake particles
        active = {}
        for _ in range(int(rng.integers(0, 2 * n)) if n >= 2 else 0):
            a, b = sorted(rng.choice(n, 2, replace=False).tolist())
            if asleep[a] and asleep[b]:
                continue
            active[(a, b)] = rng.normal(size=4)
        ground = np.where(~asleep & (rng.random(n) < 0.5), rng.random(n) + 0.1, 0.0)
        ground_t = rng.normal(size=(n, 3)) * (ground != 0.0)[:, None]
        for (a, b), value in active.items():
            pair, kept = _as_pair(ids, a, b, value)
            model.pop((pair[1], pair[0]), None)
            model[pair] = kept
        for a in np.flatnonzero(ground):
            model_ground[int(ids[a])] = np.array([ground[a], *ground_t[a]])
        stored_ids = ids.copy()


def test_the_table_is_written_only_when_someone_falls_asleep():
    """Nobody falls asleep or wakes: a store touches only the flags (the same key arrays), also when
    rows move (a spawn, a reversal: the entries are keyed by particle ids); the entries are then
    found under the new rows."""
    from systems.contact_memory import Dormant, dormant_entry

    n = 6
    ids = np.arange(n, dtype=np.int64)
    asleep = np.ones(n, np.bool_)
    row_start = np.array([0, 1, 2, 2, 2, 2, 2], np.int32)  # (0, 1) and (1, 2), solved while awake
    part, imp = np.array([1, 2], np.int32), np.arange(8.0).reshape(2, 4)
    dormant = Dormant()
    dormant.keep(n, n, row_start, part, imp, np.zeros(n), np.zeros((n, 3)), ids, False, np.zeros(0, np.int64),
                 asleep, ids)
    keys = dormant.view.key_lo
    nothing = (np.zeros(n + 2, np.int32), part[:0], imp[:0], np.zeros(n + 1), np.zeros((n + 1, 3)))
    for _ in range(3):
        dormant.keep(n, n, *nothing[:1], part[:0], imp[:0], np.zeros(n), np.zeros((n, 3)), ids, False,
                     np.zeros(0, np.int64), asleep, ids)
        assert dormant.view.key_lo is keys and (keys != -1).sum() == 2
    spawned = np.arange(n + 1, dtype=np.int64)  # one more particle, awake
    dormant.keep(n + 1, n, *nothing[:1], part[:0], imp[:0], np.zeros(n), np.zeros((n, 3)), ids, True,
                 np.array([0, 1, 2, 3, 4, 5, -1]), np.append(asleep, False), spawned)
    reversed_ids = spawned[::-1].copy()
    dormant.keep(n + 1, n + 1, *nothing, spawned, True, np.arange(n, -1, -1), np.insert(asleep, 0, False),
                 reversed_ids)
    view = dormant.view
    assert view.key_lo is keys
    row = {int(k): r for r, k in enumerate(reversed_ids)}
    first = dormant_entry(view.key_lo, view.key_hi, view.stamp, view.valid, view.since, row[1], row[0], 1, 0)
    np.testing.assert_array_equal(view.imp[first], imp[0])
    assert dormant_entry(view.key_lo, view.key_hi, view.stamp, view.valid, view.since, row[2], row[1], 2, 1) >= 0
    assert dormant_entry(view.key_lo, view.key_hi, view.stamp, view.valid, view.since, row[3], row[2], 3, 2) == -1


def test_the_table_stays_near_the_size_of_what_counts_in_it():
    """Particles waking and falling asleep again with other partners, store after store, leave
    entries that no longer count: the table is rewritten with the counting ones when it needs
    room, so it stays near twice their number instead of growing with every pair that ever slept."""
    from systems.contact_memory import Dormant

    rng = np.random.default_rng(5)
    n = 400
    ids = np.arange(n, dtype=np.int64)
    asleep = rng.random(n) < 0.5
    dormant = Dormant()
    row_start, part, imp = np.zeros(n + 1, np.int32), np.zeros(1, np.int32), np.zeros((1, 4))
    largest = 0
    for _ in range(3000):
        flip = rng.random(n) < 0.02
        asleep = asleep ^ flip
        dormant.keep(n, n, row_start, part, imp, np.zeros(n), np.zeros((n, 3)), ids, False, np.zeros(0, np.int64),
                     asleep, ids)
        # contacts solved this substep: each new sleeper-to-be with random partners
        active = {}
        for a in np.flatnonzero(~asleep)[:40]:
            for b in rng.choice(n, 3, replace=False):
                if a != b:
                    active[(min(a, b), max(a, b))] = rng.normal(size=4)
        row_start = np.zeros(n + 1, np.int32)
        for a, _ in active:
            row_start[a + 1] += 1
        row_start = np.cumsum(row_start).astype(np.int32)
        cursor = row_start[:-1].copy()
        part, imp = np.zeros(max(len(active), 1), np.int32), np.zeros((max(len(active), 1), 4))
        for (a, b), value in sorted(active.items()):
            part[cursor[a]], imp[cursor[a]] = b, value
            cursor[a] += 1
        largest = max(largest, dormant.view.key_lo.shape[0])
    assert largest <= 512  # (it needs 128 here; sized from every entry it ever took, 4096)
