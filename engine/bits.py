"""Bit tricks for the kernels: the index of a power of two without a loop.

A de Bruijn sequence B(2, 6) is a 64-bit number in which every 6-bit window
(read from the top, wrapping) is different. Multiplying it by 2^k shifts it
left by k, so the top 6 bits of the product, ``(2^k * DB) >> 58``, are a
different number for every k in 0..63, and a 64-entry table turns them back
into k (Leiserson, Prokop and Randall 1998). The lowest set bit of ``x`` is
``x & -x``; its index is then one multiply, a shift and a table lookup.
"""

from __future__ import annotations

import numpy as np

from engine.jit import njit

__all__ = ["bit_index"]

_DE_BRUIJN = np.uint64(0x03F79D71B4CB0A89)
_INDEX = np.zeros(64, dtype=np.int64)
for _k in range(64):
    _INDEX[((1 << _k) * 0x03F79D71B4CB0A89 % (1 << 64)) >> 58] = _k


@njit
def bit_index(power):  # pragma: no cover - compiled
    """k for ``power`` = 2^k, 0 <= k < 64 (any other argument gives a meaningless index)."""
    return _INDEX[(np.uint64(power) * _DE_BRUIJN) >> np.uint64(58)]
