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
        dormant.keep(n, prev_n, row_start, part, imp, ground, ground_t, moved, old_row, asleep)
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
                e = dormant_entry(view.keys, view.stamp, view.valid, view.since, a, b) if view.live else -1
                want = _model_lookup(model, int(ids[a]), int(ids[b]))
                assert (e >= 0) == (want is not None), (a, b)
                if want is not None:
                    np.testing.assert_array_equal(view.imp[e], want)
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


def test_a_settled_table_is_not_rewritten():
    """Nobody falls asleep, wakes or moves: a store touches only the flags (the same arrays)."""
    from systems.contact_memory import Dormant

    n = 6
    asleep = np.ones(n, np.bool_)
    row_start = np.array([0, 1, 2, 2, 2, 2, 2], np.int32)  # (0, 1) and (1, 2), solved while awake
    part, imp = np.array([1, 2], np.int32), np.arange(8.0).reshape(2, 4)
    dormant = Dormant()
    dormant.keep(n, n, row_start, part, imp, np.zeros(n), np.zeros((n, 3)), False, np.zeros(0, np.int64), asleep)
    keys = dormant.view.keys
    empty = np.zeros(n + 1, np.int32)
    for _ in range(3):
        dormant.keep(n, n, empty, part[:0], imp[:0], np.zeros(n), np.zeros((n, 3)), False, np.zeros(0, np.int64),
                     asleep)
        assert dormant.view.keys is keys
        assert (dormant.view.keys != -1).sum() == 2
