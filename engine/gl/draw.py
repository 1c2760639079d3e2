"""Instanced drawing primitives shared by the render systems and the debug overlays.

Each primitive is one vertex array and one draw call, however many instances:

:class:`Impostors`
    Flakes: a unit quad (4 vertices, triangle strip) drawn once per row of an
    instance buffer of ``x, y, z, radius`` float32 rows. The sphere is traced in
    the fragment shader (``flake.frag``, ``depth_flake.frag``).
:class:`WireBoxes`
    The 12 edges of a cube (24 line vertices) per instance of ``x, y, z, half``
    and an optional per-axis scale. Particle bounds reuse the flake buffer
    itself: no copy at all.
:class:`Segments`
    One line (2 vertices) or one point per instance of ``from xyz, to xyz``.
:class:`InstancedMesh`
    Flakes as a small mesh (an OBJ file), one instance per flake row, each
    turned by a fixed random rotation (a hash of the instance index).
:class:`Mesh`
    An indexed triangle mesh with positions, normals and an ambient-occlusion
    factor per vertex (the terrain).
"""

from __future__ import annotations

import ctypes

import numpy as np
from pyglet import gl

from engine.gl.buffers import Buffer, VertexArray, static_buffer

__all__ = ["Impostors", "InstancedMesh", "Mesh", "Segments", "WireBoxes", "cube_edges"]


def cube_edges() -> np.ndarray:
    """(24, 3) float32: the 12 edges of the cube [-1, 1]^3 as line-segment endpoints."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float32)
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if np.abs(corners[a] - corners[b]).sum() == 2]
    return np.ascontiguousarray(corners[np.array(edges).ravel()])


class Impostors:
    """Instanced quads for sphere impostors over an instance buffer of (x, y, z, r) rows."""

    def __init__(self, instances: Buffer) -> None:
        self.quad = static_buffer(np.array([[-1, -1], [1, -1], [-1, 1], [1, 1]], np.float32))
        self.vao = VertexArray()
        self.vao.attribute(0, self.quad, 2, 2)
        self.vao.attribute(1, instances, 4, 4, divisor=1)
        gl.glBindVertexArray(0)

    def draw(self, count: int) -> None:
        if count <= 0:
            return
        self.vao.bind()
        gl.glDrawArraysInstanced(gl.GL_TRIANGLE_STRIP, 0, 4, count)
        gl.glBindVertexArray(0)

    def delete(self) -> None:
        self.vao.delete()
        self.quad.delete()


class InstancedMesh:
    """A small indexed mesh (a flake) drawn once per row of an (x, y, z, r) instance buffer, turned by
    the rotation each row's orientation seed (a float per row of ``seeds``) gives."""

    def __init__(self, vertices: np.ndarray, normals: np.ndarray, triangles: np.ndarray, instances: Buffer,
                 seeds: Buffer) -> None:
        gl.glBindVertexArray(0)
        self.vbo = static_buffer(np.ascontiguousarray(np.hstack([vertices, normals]), dtype=np.float32))
        self.ibo = static_buffer(np.ascontiguousarray(triangles, dtype=np.uint32).ravel(), gl.GL_ELEMENT_ARRAY_BUFFER)
        self.count = int(triangles.size)
        self.vao = VertexArray()
        self.vao.attribute(0, self.vbo, 3, 6, 0)
        self.vao.attribute(1, self.vbo, 3, 6, 3)
        self.vao.attribute(2, instances, 4, 4, divisor=1)
        self.vao.attribute(3, seeds, 1, 1, divisor=1)
        self.vao.indices(self.ibo)
        gl.glBindVertexArray(0)

    def draw(self, instances: int) -> None:
        if instances <= 0:
            return
        self.vao.bind()
        gl.glDrawElementsInstanced(gl.GL_TRIANGLES, self.count, gl.GL_UNSIGNED_INT, ctypes.c_void_p(0), instances)
        gl.glBindVertexArray(0)

    def delete(self) -> None:
        self.vao.delete()
        self.vbo.delete()
        self.ibo.delete()


class WireBoxes:
    """Instanced wire cubes: instance rows (x, y, z, half) plus an optional (sx, sy, sz) scale buffer."""

    def __init__(self, instances: Buffer | None = None, scales: Buffer | None = None) -> None:
        self.edges = static_buffer(cube_edges())
        self.own = instances is None
        self.instances = instances if instances is not None else Buffer()
        self.scales = scales
        self.vao = VertexArray()
        self.vao.attribute(0, self.edges, 3, 3)
        self.vao.attribute(1, self.instances, 4, 4, divisor=1)
        if scales is not None:
            self.vao.attribute(2, scales, 3, 3, divisor=1)
        else:
            gl.glDisableVertexAttribArray(2)
        gl.glBindVertexArray(0)

    def draw(self, count: int) -> None:
        if count <= 0:
            return
        self.vao.bind()
        if self.scales is None:
            gl.glVertexAttrib3f(2, 1.0, 1.0, 1.0)  # the constant value a disabled attribute reads
        gl.glDrawArraysInstanced(gl.GL_LINES, 0, 24, count)
        gl.glBindVertexArray(0)

    def delete(self) -> None:
        self.vao.delete()
        self.edges.delete()
        if self.own:
            self.instances.delete()


class Segments:
    """Instanced segments (or points) from rows of (from xyz, to xyz) float32."""

    def __init__(self) -> None:
        self.t = static_buffer(np.array([0.0, 1.0], np.float32))
        self.instances = Buffer()
        self.vao = VertexArray()
        self.vao.attribute(0, self.t, 1, 1)
        self.vao.attribute(1, self.instances, 3, 6, 0, divisor=1)
        self.vao.attribute(2, self.instances, 3, 6, 3, divisor=1)
        gl.glBindVertexArray(0)
        self.count = 0

    def upload(self, rows: np.ndarray) -> None:
        """``rows``: (n, 6) float32 C-contiguous."""
        self.instances.upload(rows)
        self.count = rows.shape[0]

    def draw(self, points: bool = False) -> None:
        if self.count <= 0:
            return
        self.vao.bind()
        if points:
            gl.glDrawArraysInstanced(gl.GL_POINTS, 0, 1, self.count)
        else:
            gl.glDrawArraysInstanced(gl.GL_LINES, 0, 2, self.count)
        gl.glBindVertexArray(0)

    def delete(self) -> None:
        self.vao.delete()
        self.t.delete()
        self.instances.delete()


class Mesh:
    """An indexed triangle mesh: float32 positions, normals and occlusion (1 = open sky), uint32 indices."""

    def __init__(
        self, vertices: np.ndarray, normals: np.ndarray, triangles: np.ndarray, occlusion: np.ndarray | None = None,
        origin: np.ndarray | None = None,
    ) -> None:
        """``vertices`` in the world (m, float64), uploaded relative to ``origin`` (the render origin);
        ``lo``, ``hi`` are the world box."""
        gl.glBindVertexArray(0)  # so binding the index buffer below changes no other vertex array
        ao = np.ones(len(vertices)) if occlusion is None else np.asarray(occlusion, dtype=np.float64)
        local = np.asarray(vertices, dtype=np.float64) - (np.zeros(3) if origin is None else origin)
        data = np.ascontiguousarray(np.hstack([local, normals, ao[:, None]]), dtype=np.float32)
        self.vbo = static_buffer(data)
        self.ibo = static_buffer(np.ascontiguousarray(triangles, dtype=np.uint32).ravel(), gl.GL_ELEMENT_ARRAY_BUFFER)
        self.count = int(triangles.size)
        self.vao = VertexArray()
        self.vao.attribute(0, self.vbo, 3, 7, 0)
        self.vao.attribute(1, self.vbo, 3, 7, 3)
        self.vao.attribute(2, self.vbo, 1, 7, 6)
        self.vao.indices(self.ibo)
        gl.glBindVertexArray(0)
        self.lo = vertices.min(axis=0)
        self.hi = vertices.max(axis=0)

    def draw(self) -> None:
        self.vao.bind()
        gl.glDrawElements(gl.GL_TRIANGLES, self.count, gl.GL_UNSIGNED_INT, ctypes.c_void_p(0))
        gl.glBindVertexArray(0)

    def delete(self) -> None:
        self.vao.delete()
        self.vbo.delete()
        self.ibo.delete()
