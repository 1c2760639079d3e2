"""Shadow: the sun's depth map, which the main pass reads to darken what the sun cannot see.

A shadow map is the scene drawn from the light into a depth texture: each
texel holds the depth of the nearest caster along the sun's direction. The
main pass moves each shaded point into light space and compares its depth
with the stored one; farther means something is in between, so it is in
shadow (``engine/gl/shaders/common.glsl``).

* The light is directional, so its projection is orthographic, fitted around
  the terrain and the flakes (:meth:`components.light.DirectionalLight.matrices`).
* Every flake casts (sphere impostors write the depth of their sunlit cap) and
  receives; the terrain casts and receives.
* Filtering is PCF: (2 r + 1)^2 depth compares averaged, r = ``pcf`` texels,
  which gives soft, anti-aliased edges.
* Acne (a surface shadowing itself in stripes) is removed by a small slope-scaled
  polygon offset on the terrain while drawing the map and by normal-offset
  lookups (one to three texels along the normal); both are a texel or two, so
  contact shadows stay attached (no peter-panning).

The depth texture is a plain ``sampler2D`` compared in the shader, because
pyglet 2.1's uniform table cannot take a ``sampler2DShadow`` (KeyError 35682).
"""

from __future__ import annotations

import ctypes
from typing import Any

import numpy as np

from engine.schema import Field, Float, Int
from engine.system import System
from systems.render_terrain import terrain_meshes

__all__ = ["Shadow", "ShadowMap"]


class ShadowMap:
    """A depth texture of ``size`` x ``size`` texels attached to its own framebuffer."""

    def __init__(self, size: int) -> None:
        from pyglet import gl

        self.size = size
        tex = gl.GLuint(0)
        gl.glGenTextures(1, ctypes.byref(tex))
        self.texture = tex.value
        gl.glBindTexture(gl.GL_TEXTURE_2D, self.texture)
        gl.glTexImage2D(
            gl.GL_TEXTURE_2D, 0, gl.GL_DEPTH_COMPONENT24, size, size, 0, gl.GL_DEPTH_COMPONENT, gl.GL_FLOAT, None
        )
        for pname, value in (
            (gl.GL_TEXTURE_MIN_FILTER, gl.GL_NEAREST),
            (gl.GL_TEXTURE_MAG_FILTER, gl.GL_NEAREST),
            (gl.GL_TEXTURE_WRAP_S, gl.GL_CLAMP_TO_EDGE),
            (gl.GL_TEXTURE_WRAP_T, gl.GL_CLAMP_TO_EDGE),
            (gl.GL_TEXTURE_COMPARE_MODE, gl.GL_NONE),
        ):
            gl.glTexParameteri(gl.GL_TEXTURE_2D, pname, value)
        gl.glBindTexture(gl.GL_TEXTURE_2D, 0)
        fbo = gl.GLuint(0)
        gl.glGenFramebuffers(1, ctypes.byref(fbo))
        self.fbo = fbo.value
        gl.glBindFramebuffer(gl.GL_FRAMEBUFFER, self.fbo)
        gl.glFramebufferTexture2D(gl.GL_FRAMEBUFFER, gl.GL_DEPTH_ATTACHMENT, gl.GL_TEXTURE_2D, self.texture, 0)
        gl.glDrawBuffer(gl.GL_NONE)
        gl.glReadBuffer(gl.GL_NONE)
        status = gl.glCheckFramebufferStatus(gl.GL_FRAMEBUFFER)
        gl.glBindFramebuffer(gl.GL_FRAMEBUFFER, 0)
        if status != gl.GL_FRAMEBUFFER_COMPLETE:
            from engine.gl.context import GLContextError

            raise GLContextError(f"the shadow map framebuffer is incomplete (status 0x{status:x}) at {size} texels")

    def delete(self) -> None:
        from pyglet import gl

        if self.fbo:
            gl.glDeleteFramebuffers(1, ctypes.byref(gl.GLuint(self.fbo)))
            gl.glDeleteTextures(1, ctypes.byref(gl.GLuint(self.texture)))
            self.fbo = self.texture = 0


class Shadow(System):
    """Shadow map of the sun: terrain and every flake cast, PCF-filtered lookups in the main pass."""

    name = "shadow"
    stage = "shadow"
    unique = True
    params = {
        "size": Field(Int(ge=256, le=8192), default=2048, doc="shadow map edge", unit="texels"),
        "pcf": Field(Int(ge=0, le=4), default=2, doc="PCF radius: (2 pcf + 1)^2 compares per lookup", unit="texels"),
        "slope_bias": Field(Float(ge=0.0, le=20.0), default=1.5, doc="glPolygonOffset factor for terrain casters"),
    }

    size: int
    pcf: int
    slope_bias: float

    def has_work(self) -> bool:
        return "render" in self.scene.resources

    def process(self, dt: float) -> None:
        from pyglet import gl

        from engine.gl.draw import Impostors
        from engine.gl.shader import Program

        rc: Any = self.scene.resources["render"]
        with rc.timer("shadow"):
            smap: ShadowMap = rc.resource(f"shadow-map-{self.size}", lambda: ShadowMap(self.size))
            meshes = terrain_meshes(self.scene, rc)
            lo, hi = rc.scene_box()
            view, proj = rc.light.matrices(lo - rc.origin, hi - rc.origin)  # (render coordinates)
            light_vp = proj @ view
            gl.glBindFramebuffer(gl.GL_FRAMEBUFFER, smap.fbo)
            gl.glViewport(0, 0, smap.size, smap.size)
            gl.glEnable(gl.GL_DEPTH_TEST)
            gl.glDepthFunc(gl.GL_LESS)
            gl.glDepthMask(gl.GL_TRUE)
            gl.glClear(gl.GL_DEPTH_BUFFER_BIT)
            gl.glDisable(gl.GL_CULL_FACE)
            if meshes:
                prog = rc.resource("prog-depth", lambda: Program("depth", "depth")).use()
                prog.mat4("u_light_vp", light_vp)
                gl.glEnable(gl.GL_POLYGON_OFFSET_FILL)
                gl.glPolygonOffset(self.slope_bias, 2.0)
                for mesh in meshes:
                    mesh.draw()
                gl.glDisable(gl.GL_POLYGON_OFFSET_FILL)
            # the flakes as the render pass draws them (it sets rc.radius_scale only when it runs, after this)
            scale = self.scene.resources.get("flake_radius_scale")
            scale = float(scale() if scale is not None else rc.radius_scale)
            mesh = self.scene.resources.get("flake_mesh")
            if mesh is not None and rc.instance_count and rc.instance_buffer is not None and rc.seed_buffer is not None:
                from systems.render import flake_mesh_gpu

                prog = rc.resource("prog-depth-mesh", lambda: Program("depth_mesh", "depth")).use()
                prog.mat4("u_light_vp", light_vp)
                prog.float("u_radius_scale", scale)
                flake_mesh_gpu(rc, mesh).draw(rc.instance_count)
            elif rc.instance_count and rc.instance_buffer is not None:
                prog = rc.resource("prog-depth-flake", lambda: Program("depth_flake", "depth_flake")).use()
                prog.mat4("u_light_view", view)
                prog.mat4("u_light_proj", proj)
                prog.float("u_radius_scale", scale)
                rc.resource("impostors", lambda: Impostors(rc.instance_buffer)).draw(rc.instance_count)
            gl.glBindFramebuffer(gl.GL_FRAMEBUFFER, 0)
            w, h = rc.size
            gl.glViewport(0, 0, w, h)
        # What the main pass needs to look the map up.
        width = 2.0 / proj[0, 0]             # m, the orthographic box's width (= its height, square map)
        depth_range = 2.0 / -proj[2, 2]      # m, far - near
        rc.shadow_valid = True
        rc.shadow_texture = smap.texture
        rc.light_view_proj = light_vp
        rc.shadow_texel = 1.0 / smap.size
        rc.shadow_texel_world = max(width, 2.0 / proj[1, 1]) / smap.size
        # Half a texel of depth slope at 45 degrees, in [0, 1] depth units.
        rc.shadow_depth_bias = 0.5 * rc.shadow_texel_world / depth_range
        rc.shadow_pcf = self.pcf
        rc.shadow_box = (np.asarray(lo), np.asarray(hi))
