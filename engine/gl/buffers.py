"""Vertex buffers and vertex arrays, fed from numpy by pointer.

The per-frame path is :meth:`Buffer.upload`: one ``glBufferSubData`` with
``arr.ctypes.data`` of a C-contiguous array. The buffer grows by doubling
(``glBufferData`` with no data, "orphaning" the old store), so a growing
particle count reallocates only log2(n) times. Going through Python lists
instead costs 100 to 1000 times more (DESIGN.md).

Instanced attributes (one value per flake, not per vertex) are plain
attributes with ``divisor=1``.
"""

from __future__ import annotations

import ctypes

import numpy as np
from pyglet import gl

__all__ = ["Buffer", "VertexArray"]

_GL_TYPES = {np.dtype(np.float32): gl.GL_FLOAT, np.dtype(np.uint32): gl.GL_UNSIGNED_INT}


class Buffer:
    """A GL buffer object whose contents are replaced from numpy arrays."""

    def __init__(self, target: int = gl.GL_ARRAY_BUFFER, usage: int = gl.GL_DYNAMIC_DRAW) -> None:
        self.target = target
        self.usage = usage
        self.capacity = 0  # bytes allocated on the GPU side
        self.nbytes = 0    # bytes of valid data
        handle = gl.GLuint(0)
        gl.glGenBuffers(1, ctypes.byref(handle))
        self.id = handle.value

    def bind(self) -> None:
        gl.glBindBuffer(self.target, self.id)

    def upload(self, arr: np.ndarray) -> None:
        """Replace the contents with ``arr`` (must be C-contiguous float32 or uint32)."""
        if not arr.flags.c_contiguous or arr.dtype not in _GL_TYPES:
            raise ValueError(f"upload wants a C-contiguous float32/uint32 array, got {arr.dtype}, {arr.flags}")
        n = arr.nbytes
        gl.glBindBuffer(self.target, self.id)
        if n > self.capacity:
            self.capacity = max(n, 2 * self.capacity, 256)
            gl.glBufferData(self.target, self.capacity, None, self.usage)
        if n:
            gl.glBufferSubData(self.target, 0, n, ctypes.c_void_p(arr.ctypes.data))
        self.nbytes = n

    def delete(self) -> None:
        if self.id:
            gl.glDeleteBuffers(1, ctypes.byref(gl.GLuint(self.id)))
            self.id = 0


class VertexArray:
    """A vertex array object: which buffers feed which attribute locations."""

    def __init__(self) -> None:
        handle = gl.GLuint(0)
        gl.glGenVertexArrays(1, ctypes.byref(handle))
        self.id = handle.value

    def bind(self) -> None:
        gl.glBindVertexArray(self.id)

    def attribute(
        self, location: int, buffer: Buffer, size: int, stride_floats: int, offset_floats: int = 0, divisor: int = 0
    ) -> None:
        """Attribute ``location`` reads ``size`` floats every ``stride_floats`` floats of ``buffer``."""
        gl.glBindVertexArray(self.id)
        buffer.bind()
        gl.glEnableVertexAttribArray(location)
        gl.glVertexAttribPointer(
            location, size, gl.GL_FLOAT, gl.GL_FALSE, 4 * stride_floats, ctypes.c_void_p(4 * offset_floats)
        )
        gl.glVertexAttribDivisor(location, divisor)

    def indices(self, buffer: Buffer) -> None:
        gl.glBindVertexArray(self.id)
        gl.glBindBuffer(gl.GL_ELEMENT_ARRAY_BUFFER, buffer.id)

    def delete(self) -> None:
        if self.id:
            gl.glDeleteVertexArrays(1, ctypes.byref(gl.GLuint(self.id)))
            self.id = 0


def static_buffer(arr: np.ndarray, target: int = gl.GL_ARRAY_BUFFER) -> Buffer:
    """A buffer filled once (meshes, unit shapes)."""
    b = Buffer(target, gl.GL_STATIC_DRAW)
    b.upload(np.ascontiguousarray(arr))
    return b
