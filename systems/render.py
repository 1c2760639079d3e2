"""Render: the main pass. Sky, the terrain as a lit mesh, and every flake in one instanced draw.

What is drawn and how:

* **Sky**: one full-screen triangle, coloured by the elevation of each pixel's
  view ray, with a glow around the sun (``sky.frag``). Drawn first, at the far
  plane, without writing depth.
* **Terrain**: the physics triangles (:mod:`systems.render_terrain`), snow
  that turns to rock past about 50 degrees of slope, lit by the sun (Lambert)
  and a hemispheric sky term, shadowed with the map from :mod:`systems.shadow`
  if that pass ran this frame, and fogged with distance.
* **Flakes**: sphere impostors (or, with ``flake_mesh = "resources/flake.obj"``,
  that small mesh turned at a fixed random angle per flake), one camera-facing quad per instance row of
  ``x, y, z, r`` (the buffer :mod:`systems.interpolate` uploaded), drawn with
  a single ``glDrawArraysInstanced``. The fragment shader intersects the view
  ray with the true sphere, writes its depth (so flakes intersect the terrain
  and each other correctly) and shades it with its real normal, shadows
  included.

Lighting is computed in linear colour and gamma-encoded once per pixel.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from engine.schema import Context, Field, Float, Str, Vec
from engine.system import System
from systems.render_terrain import terrain_meshes

__all__ = ["Render", "set_lighting"]


def set_lighting(prog: Any, rc: Any) -> None:
    """Set the uniforms of ``common.glsl`` (sun, sky, shadow map, fog) on a program in use."""
    from pyglet import gl

    light = rc.light
    prog.vec3("u_light_dir", light.direction)
    prog.vec3("u_light_color", light.color * light.intensity)
    prog.float("u_exposure", rc.exposure)
    prog.vec3("u_ambient", light.ambient)
    prog.vec3("u_eye", rc.eye())
    prog.vec3("u_fog_color", rc.fog_color)
    prog.float("u_fog_density", rc.fog_density)
    prog.int("u_use_shadow", 1 if rc.shadow_valid else 0)
    prog.mat4("u_light_vp", rc.light_view_proj)
    prog.vec2("u_shadow_texel", (rc.shadow_texel, rc.shadow_texel))
    prog.float("u_texel_world", rc.shadow_texel_world)
    prog.float("u_depth_bias", rc.shadow_depth_bias)
    gl.glActiveTexture(gl.GL_TEXTURE0 + 1)
    gl.glBindTexture(gl.GL_TEXTURE_2D, rc.shadow_texture if rc.shadow_valid else 0)
    gl.glActiveTexture(gl.GL_TEXTURE0)
    prog.int("u_shadow_map", 1)


def lit_program(rc: Any, name: str) -> Any:
    """The lit program ``name`` (terrain, flake) compiled for the current PCF radius."""
    from engine.gl.shader import Program

    pcf = int(rc.shadow_pcf)
    return rc.resource(f"prog-{name}-pcf{pcf}", lambda: Program(name, name, defines={"PCF_RADIUS": pcf}))


def _colour(value: Any, default: tuple[float, float, float]) -> np.ndarray:
    """A colour parameter as linear RGB: its value, or ``default`` when it is None."""
    return np.asarray(default if value is None else value, dtype=np.float64)


class Render(System):
    """Main pass: sky, lit terrain from the physics triangles, flakes as instanced sphere impostors."""

    name = "render"
    stage = "render"
    unique = True
    params = {
        "flake_color": Field(Vec(3, Float(ge=0.0, le=1.0)), default=None, doc="flake albedo, linear RGB"),
        "snow_color": Field(Vec(3, Float(ge=0.0, le=1.0)), default=None, doc="terrain snow albedo, linear RGB"),
        "rock_color": Field(Vec(3, Float(ge=0.0, le=1.0)), default=None, doc="steep terrain albedo, linear RGB"),
        "radius_scale": Field(Float(gt=0.0, le=100.0), default=1.0, doc="drawn flake radius / collision radius"),
        "fog": Field(Float(ge=0.0, le=10.0), default=0.6, doc="fog strength (0 = none)"),
        "flake_mesh": Field(
            Str(), default=None,
            doc="draw flakes as this OBJ mesh (unit radius, e.g. resources/flake.obj) instead of spheres",
        ),
    }

    flake_color: Any
    snow_color: Any
    rock_color: Any
    radius_scale: float
    fog: float
    flake_mesh: str | None

    def setup(self) -> None:
        # the shadow pass runs before this one each frame, the first frame too: it reads the scale from
        # this system (as it is then: a value set while the scene runs is drawn in both passes at once)
        self.scene.resources["flake_radius_scale"] = lambda: self.radius_scale
        if self.flake_mesh is not None:
            mesh = load_flake_mesh(self.scene, self.flake_mesh)
            if isinstance(mesh, str):
                self.problem("flake_mesh", mesh)
            else:
                # The shadow pass (which runs first each frame) draws the same mesh.
                self.scene.resources["flake_mesh"] = mesh

    # (the colours are read from the parameters each frame: a value set while the scene runs is drawn)
    @property
    def flake(self) -> np.ndarray:
        return _colour(self.flake_color, (0.92, 0.95, 1.0))

    @property
    def snow(self) -> np.ndarray:
        return _colour(self.snow_color, (0.86, 0.89, 0.95))

    @property
    def rock(self) -> np.ndarray:
        return _colour(self.rock_color, (0.16, 0.15, 0.15))

    def has_work(self) -> bool:
        return "render" in self.scene.resources

    def process(self, dt: float) -> None:
        from pyglet import gl

        from engine.gl.draw import Impostors
        from engine.gl.shader import Program

        rc: Any = self.scene.resources["render"]
        rc.radius_scale = self.radius_scale
        with rc.timer("main"):
            meshes = terrain_meshes(self.scene, rc)
            view, proj = rc.view(), rc.projection()
            view_proj = proj @ view
            lo, hi = rc.scene_box()
            size = float(np.linalg.norm(hi - lo))
            # Fog thick enough to separate near from far, never to hide the scene: e^-1 at 3 scene sizes.
            rc.fog_density = self.fog / max(3.0 * size, 1.0)
            w, h = rc.size
            gl.glBindFramebuffer(gl.GL_FRAMEBUFFER, 0)
            gl.glViewport(0, 0, w, h)
            gl.glDisable(gl.GL_BLEND)
            gl.glDisable(gl.GL_CULL_FACE)

            # Sky: at the far plane, no depth writes.
            sky = rc.resource("prog-sky", lambda: Program("sky", "sky")).use()
            sky.mat4("u_inv_view_proj", np.linalg.inv(view_proj))
            sky.vec3("u_light_dir", rc.light.direction)
            sky.vec3("u_zenith", rc.sky_zenith)
            sky.vec3("u_horizon", rc.fog_color)
            gl.glDisable(gl.GL_DEPTH_TEST)
            gl.glDepthMask(gl.GL_FALSE)
            gl.glBindVertexArray(rc.resource("empty-vao", _EmptyVao).id)
            gl.glDrawArrays(gl.GL_TRIANGLES, 0, 3)
            gl.glBindVertexArray(0)
            gl.glEnable(gl.GL_DEPTH_TEST)
            gl.glDepthFunc(gl.GL_LESS)
            gl.glDepthMask(gl.GL_TRUE)

            if meshes:
                prog = lit_program(rc, "terrain").use()
                prog.mat4("u_view_proj", view_proj)
                prog.vec3("u_snow", self.snow)
                prog.vec3("u_rock", self.rock)
                set_lighting(prog, rc)
                for mesh in meshes:
                    mesh.draw()

            mesh = self.scene.resources.get("flake_mesh")
            if mesh is None and rc.instance_count and rc.instance_buffer is not None:
                prog = lit_program(rc, "flake").use()
                prog.mat4("u_view", view)
                prog.mat4("u_proj", proj)
                prog.mat4("u_inv_view", np.linalg.inv(view))
                prog.float("u_radius_scale", self.radius_scale)
                prog.vec3("u_albedo", self.flake)
                prog.vec4("u_tint", (0.0, 0.0, 0.0, 0.0))
                set_lighting(prog, rc)
                rc.resource("impostors", lambda: Impostors(rc.instance_buffer)).draw(rc.instance_count)
            elif rc.instance_count and rc.instance_buffer is not None and rc.seed_buffer is not None:
                prog = lit_program(rc, "flake_mesh").use()
                prog.mat4("u_view_proj", view_proj)
                prog.float("u_radius_scale", self.radius_scale)
                prog.vec3("u_albedo", self.flake)
                prog.vec4("u_tint", (0.0, 0.0, 0.0, 0.0))
                set_lighting(prog, rc)
                flake_mesh_gpu(rc, mesh).draw(rc.instance_count)


def load_flake_mesh(scene: Any, raw: str) -> tuple[np.ndarray, np.ndarray, np.ndarray] | str:
    """(vertices, vertex normals, triangles) of a flake OBJ, or the problem with it as a message."""
    from engine.errors import LawineError
    from engine.obj_terrain import load_obj_mesh

    path = Context(scene.spec.file, base_dir=scene.spec.path.parent).resolve_path(raw)
    try:
        v, t = load_obj_mesh(path)
    except LawineError as err:
        return str(err)
    # a flake is drawn at its particle's radius: the mesh stands for a unit one (the vertices its faces
    # use within about 1 of its origin; a loose vertex is not drawn), and it must have some area to be
    # seen at all
    area = 0.5 * np.linalg.norm(np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]), axis=1).sum()
    reach = float(np.linalg.norm(v[np.unique(t)], axis=1).max())
    if not area > 1e-12 * max(reach, 1.0) ** 2:
        return f"{path}: its faces have no area: a flake drawn from it is invisible"
    if not 0.05 <= reach <= 20.0:
        return (f"{path}: its farthest vertex is {reach:.3g} from its origin; a flake mesh stands for a sphere of "
                "radius 1 (drawn at each particle's radius): scale it to about 1")
    return corner_normals(v, t)


#: a vertex in at most this many triangles compares each with each (:func:`corner_normals`)
PAIRWISE_DEGREE = 32


def corner_normals(v: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices, normals, triangles) with a normal per triangle corner: the area-weighted mean of
    the normals of the triangles at that corner's vertex that face the same side (normals less than
    90 degrees from this triangle's), so a smooth surface shades smoothly, a crease sharper than a
    right angle stays sharp, and the two sides of a two-sided mesh (each face listed once per side,
    sharing vertices) keep their own normals instead of cancelling. Every corner gets its own
    vertex (three per triangle). A corner whose faces have no area gets its triangle's normal, or
    +y when the triangle has none either.

    That compares the triangles at a vertex pairwise; at a vertex in more than
    :data:`PAIRWISE_DEGREE` of them (a fan's centre, a sphere's pole) that would cost the square of
    their number, so there they split into two sides instead by the sign of their normals along an
    axis, each corner taking its side's mean: the triangles' mean normal (area-weighted), or where
    that cancels (a two-sided fan) the vertex's principal normal axis (the eigenvector of the
    largest eigenvalue of the area-weighted sum of n n^T). Linear, and right for a smooth fan,
    however narrow, and for a two-sided one; a sharp crease through such a vertex is smoothed.

    >>> v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    >>> _, n, _ = corner_normals(v, np.array([[0, 1, 2], [0, 2, 1]]))  # one triangle, both sides
    >>> n.round(6).tolist()
    [[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0]]
    """
    v = np.asarray(v, dtype=np.float64)
    t = np.asarray(t, dtype=np.int64)
    face = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])  # twice the area, along the normal
    size = np.linalg.norm(face, axis=1, keepdims=True)
    unit = np.divide(face, size, out=np.zeros_like(face), where=size > 0)
    corner_vertex = t.ravel()
    tri = np.arange(corner_vertex.shape[0]) // 3
    # the triangles at each vertex (CSR): vertex u's are at[first[u]:first[u + 1]]
    order = np.argsort(corner_vertex, kind="stable")
    at, first = order // 3, np.searchsorted(corner_vertex[order], np.arange(v.shape[0] + 1))
    degree = first[corner_vertex + 1] - first[corner_vertex]
    normal = np.zeros((corner_vertex.shape[0], 3))
    # pairwise: every (corner, triangle at its vertex) pair of a small vertex, those facing its side
    small = np.flatnonzero(degree <= PAIRWISE_DEGREE)
    count = degree[small]
    corner = np.repeat(small, count)
    offset = np.arange(corner.shape[0]) - np.repeat(np.cumsum(count) - count, count)
    other = at[first[corner_vertex[corner]] + offset]
    same_side = np.einsum("ij,ij->i", unit[corner // 3], unit[other]) > 0.0
    np.add.at(normal, corner[same_side], face[other[same_side]])
    big = np.flatnonzero(degree > PAIRWISE_DEGREE)
    if big.shape[0]:  # by the principal axis: the sides' sums per vertex
        at_big, tri_big = corner_vertex[big], tri[big]
        moment = np.zeros((v.shape[0], 3, 3))
        np.add.at(moment, at_big, size[tri_big, :, None] * unit[tri_big, :, None] * unit[tri_big, None, :])
        vertices = np.unique(at_big)
        mean, weight = np.zeros((v.shape[0], 3)), np.zeros(v.shape[0])
        np.add.at(mean, at_big, face[tri_big])
        np.add.at(weight, at_big, size[tri_big, 0])
        length = np.linalg.norm(mean[vertices], axis=1, keepdims=True)
        one_sided = length > 1e-6 * weight[vertices, None]  # (two sides cancel to rounding)
        axis = np.zeros((v.shape[0], 3))
        axis[vertices] = np.where(one_sided, mean[vertices] / np.where(one_sided, length, 1.0),
                                  np.linalg.eigh(moment[vertices])[1][:, :, -1])
        side = (np.einsum("ij,ij->i", unit[tri_big], axis[at_big]) < 0.0).astype(np.int64)
        total = np.zeros((v.shape[0], 2, 3))  # (a big vertex's corners are its triangles, one each)
        np.add.at(total, (at_big, side), face[tri_big])
        normal[big] = total[at_big, side]
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    fallback = np.where(size[tri] > 0, unit[tri], np.array([0.0, 1.0, 0.0]))
    normal = np.where(length > 0, normal / np.where(length > 0, length, 1.0), fallback)
    return v[corner_vertex], normal, np.arange(corner_vertex.shape[0], dtype=t.dtype).reshape(-1, 3)


def mesh_digest(rc: Any, mesh: tuple[np.ndarray, np.ndarray, np.ndarray]) -> str:
    """A key for the GPU meshes made of a flake mesh: its contents' hash (a reset loads the same file
    again into new arrays: an id would make a new GPU mesh every time, and could be reused by an
    unrelated array), computed once per loaded mesh."""
    import hashlib

    known = getattr(rc, "_flake_mesh_digest", None)  # (mesh arrays, digest)
    if known is None or known[0] is not mesh[0]:
        known = (mesh[0], hashlib.sha1(b"".join(np.ascontiguousarray(a).tobytes() for a in mesh)).hexdigest())
        rc._flake_mesh_digest = known
    return known[1]


def flake_mesh_gpu(rc: Any, mesh: tuple[np.ndarray, np.ndarray, np.ndarray]) -> Any:
    from engine.gl.draw import InstancedMesh

    return rc.resource(f"flake-mesh-{mesh_digest(rc, mesh)}",
                       lambda: InstancedMesh(*mesh, rc.instance_buffer, rc.seed_buffer))


class _EmptyVao:
    """Core profile draws need some vertex array bound, even one without attributes."""

    def __init__(self) -> None:
        from engine.gl.buffers import VertexArray

        self._vao = VertexArray()
        self.id = self._vao.id

    def delete(self) -> None:
        self._vao.delete()
