"""The interpolation kernel against a numpy brute force, and follower stability per particle id."""

import numpy as np
import pytest

from systems.interpolate import follower_jitter, interpolate_block


def _run(prev, pos, radius, ids, alpha, k, jitter):
    n = pos.shape[0]
    out = np.zeros((n * (k + 1), 4), np.float32)
    box = np.array([[np.inf] * 3, [-np.inf] * 3])
    interpolate_block(out, 0, n, prev, pos, radius, ids, alpha, k, 0.0, jitter, box, np.zeros(3))
    return out, box


def test_interpolated_positions_are_prev_plus_alpha_times_the_step():
    rng = np.random.default_rng(0)
    prev = rng.normal(size=(257, 3)) * 10
    pos = prev + rng.normal(size=(257, 3))
    radius = rng.uniform(0.05, 0.5, 257)
    ids = np.arange(257, dtype=np.int64)
    for alpha in (0.0, 0.3, 1.0):
        out, box = _run(prev, pos, radius, ids, alpha, 0, 0.0)
        expected = prev + alpha * (pos - prev)
        assert out[:, :3] == pytest.approx(expected.astype(np.float32), rel=1e-6, abs=1e-5)
        assert out[:, 3] == pytest.approx(radius.astype(np.float32))
        assert box[0] == pytest.approx((expected - radius[:, None]).min(axis=0))
        assert box[1] == pytest.approx((expected + radius[:, None]).max(axis=0))


def test_followers_keep_their_place_per_particle_id_whatever_the_row_order():
    rng = np.random.default_rng(1)
    n, k, jitter = 50, 3, 2.0
    pos = rng.normal(size=(n, 3))
    radius = rng.uniform(0.1, 0.3, n)
    ids = rng.permutation(10_000)[:n].astype(np.int64)
    out, box = _run(pos, pos, radius, ids, 1.0, k, jitter)
    order = rng.permutation(n)  # the same particles in another order (e.g. after compaction)
    out2, _ = _run(pos[order], pos[order], radius[order], ids[order], 1.0, k, jitter)
    f1 = out[n:].reshape(n, k, 4)
    f2 = out2[n:].reshape(n, k, 4)
    assert np.array_equal(f1[order], f2)
    # Each follower lies within jitter * r of its particle on every axis, and is smaller than it.
    offset = f1[:, :, :3] - pos[:, None, :].astype(np.float32)
    assert np.all(np.abs(offset) <= jitter * radius[:, None, None] * (1 + 1e-5) + 1e-6)
    assert np.all(f1[:, :, 3] < radius[:, None]) and np.all(f1[:, :, 3] > 0.3 * radius[:, None])
    # The jitter table of the same ids says the same.
    table = follower_jitter(ids, k)
    assert offset == pytest.approx((jitter * radius[:, None, None] * table[:, :, :3]).astype(np.float32), abs=1e-5)
    assert np.all(box[0] <= f1[:, :, :3].min(axis=(0, 1)) - f1[:, :, 3].min() + 1e-9)


def test_follower_jitter_looks_uniform():
    u = follower_jitter(np.arange(20_000, dtype=np.int64), 2)
    offsets = u[:, :, :3].ravel()
    assert offsets.min() >= -1.0 and offsets.max() < 1.0
    assert abs(offsets.mean()) < 0.01 and offsets.std() == pytest.approx(1 / np.sqrt(3), rel=0.01)
    # Neighbouring ids are not correlated.
    assert abs(np.corrcoef(u[:-1, 0, 0], u[1:, 0, 0])[0, 1]) < 0.03


def test_orientation_seeds_belong_to_the_particle_id_not_the_row():
    from systems.interpolate import orientation_seeds

    ids = np.array([7, 3, 12, 5], np.int64)
    k = 3
    seeds = np.zeros(4 + 4 * k, np.float32)
    orientation_seeds(seeds, 0, 4, ids, k)
    perm = np.array([2, 0, 3, 1])
    again = np.zeros_like(seeds)
    orientation_seeds(again, 0, 4, ids[perm], k)
    np.testing.assert_array_equal(again[:4], seeds[:4][perm])  # each particle's own seed moved with it
    np.testing.assert_array_equal(again[4:].reshape(4, k), seeds[4:].reshape(4, k)[perm])  # and its followers'
    assert np.all((seeds >= 0.0) & (seeds < 1.0))
    assert np.unique(seeds).size == seeds.size  # every flake its own orientation
