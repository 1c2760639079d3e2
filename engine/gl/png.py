"""Screenshots as PNG files, written atomically, with numpy and zlib only.

A PNG is an 8-byte signature and a list of chunks (length, type, data, CRC-32):
``IHDR`` (size, bit depth 8, colour type 2 = RGB or 6 = RGBA), ``IDAT`` (the
zlib-deflated scanlines, each prefixed by a filter byte) and ``IEND``. The
writer uses filter 1 ("sub": each byte minus the byte one pixel to the left),
which compresses rendered images well and costs one numpy subtraction.

The file is written to a temporary name in the target folder and moved into
place with :func:`os.replace`, so a reader never sees half a screenshot.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

__all__ = ["encode_png", "write_atomic", "write_png"]

_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def encode_png(pixels: np.ndarray, level: int = 6) -> bytes:
    """PNG bytes of an (h, w, 3) or (h, w, 4) uint8 image, row 0 at the top."""
    img = np.ascontiguousarray(pixels)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ValueError(f"expected an (h, w, 3|4) uint8 image, got {img.dtype} {img.shape}")
    h, w, c = img.shape
    rows = img.reshape(h, w * c)
    sub = rows.copy()
    sub[:, c:] = rows[:, c:] - rows[:, :-c]  # filter 1: Sub(x) = Raw(x) - Raw(x - bpp), mod 256
    raw = np.hstack([np.ones((h, 1), np.uint8), sub]).tobytes()
    header = struct.pack(">IIBBBBB", w, h, 8, 2 if c == 3 else 6, 0, 0, 0)
    return _SIGNATURE + _chunk(b"IHDR", header) + _chunk(b"IDAT", zlib.compress(raw, level)) + _chunk(b"IEND", b"")


def write_atomic(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically, creating its folder (see :mod:`engine.output`)."""
    from engine.output import atomic_write_bytes as write

    return write(path, data, make_folder=True)


def write_png(path: str | Path, pixels: np.ndarray) -> Path:
    """Encode and atomically write a screenshot; returns the path."""
    return write_atomic(path, encode_png(pixels))
