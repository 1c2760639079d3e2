"""engine.bits.bit_index against the definition: bit_index(2**k) == k for every k < 64."""

from __future__ import annotations

import numpy as np

from engine.bits import bit_index


def test_bit_index_of_every_power_of_two():
    for k in range(64):
        assert bit_index(np.uint64(1) << np.uint64(k)) == k


def test_lowest_set_bit_of_random_words():
    rng = np.random.default_rng(0)
    for x in rng.integers(1, 2**63 - 1, 200, dtype=np.int64):
        low = int(x) & -int(x)
        assert bit_index(np.uint64(low)) == (low.bit_length() - 1)
