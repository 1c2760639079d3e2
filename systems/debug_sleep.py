"""Debug overlay F7: sleeping particles drawn again, tinted blue.

The sleep system marks ``block.asleep``; this overlay picks those rows out of
the flake instances, each sleeper's own and its render-only followers', and draws
them slightly larger with a strong blue tint, so they cover their untinted selves: as sphere
impostors with the flake shader, or, when the render system draws a flake mesh,
as that mesh, each turned as the renderer turns it (its orientation seed from
its particle id).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from systems.debug_overlay import DebugOverlay, concat_live, drawn_flakes


class DebugSleep(DebugOverlay):
    """Sleeping particles tinted (F7)."""

    name = "debug_sleep"
    unique = True
    color = (0.15, 0.35, 1.0, 0.75)

    def available(self, rc: Any) -> bool:
        return rc.particle_count > 0 and any(b.asleep[: b.count].any() for b in self.scene.blocks())

    def draw(self, rc: Any, view_proj: np.ndarray) -> None:
        from engine.gl.buffers import Buffer
        from engine.gl.draw import Impostors
        from systems.render import lit_program

        asleep = concat_live(self.scene, "asleep").astype(bool)
        mesh = self.scene.resources.get("flake_mesh")
        picked = self._sleepers_drawn(rc, asleep)
        if picked is None:  # (the instances are not this frame's: the sleepers themselves, no followers)
            world = drawn_flakes(self.scene, rc)[asleep]
            rows = np.empty(world.shape, np.float32)
            rows[:, :3] = rc.to_gpu(world[:, :3])
            rows[:, 3] = world[:, 3]
            seeds = None
        else:  # (this frame's rows as uploaded, render coordinates already)
            rows = np.ascontiguousarray(rc.instances[picked])
            seeds = rc.seeds[picked] if mesh is not None else None
        buf = rc.resource("sleep-instances", Buffer)
        buf.upload(rows)
        if mesh is not None:
            self._draw_mesh(rc, view_proj, mesh, buf, concat_live(self.scene, "id")[asleep], seeds)
            return
        imp = rc.resource("sleep-impostors", lambda: Impostors(buf))
        view = rc.view()
        prog = lit_program(rc, "flake").use()
        prog.mat4("u_view", view)
        prog.mat4("u_proj", rc.projection())
        prog.mat4("u_inv_view", np.linalg.inv(view))
        self._tinted(prog, rc)
        imp.draw(rows.shape[0])

    def _sleepers_drawn(self, rc: Any, asleep: np.ndarray) -> np.ndarray | None:
        """The rows of this frame's flake instances that belong to sleepers: each sleeper's own row and
        its followers' (the interpolate system's layout: the simulated flakes of all blocks first, then
        each block's followers, K per particle in its row order). None when the instances are not
        this frame's (the interpolate system switched off, or not in the scene)."""
        from systems.interpolate import Interpolate

        interp = next((e.system for e in self.scene.schedule.entries
                       if isinstance(e.system, Interpolate) and self.scene.schedule.is_enabled(e)), None)
        if interp is None or rc.particle_count != asleep.shape[0]:
            return None
        own = [np.flatnonzero(asleep)]
        row, frow = 0, asleep.shape[0]
        for _, (tr,) in interp.matches():
            b = tr.block
            n = b.count
            k = interp.block_followers(b)[0]
            if k and n:
                sleepers = np.flatnonzero(asleep[row : row + n])
                own.append((frow + sleepers[:, None] * k + np.arange(k)[None, :]).ravel())
            row += n
            frow += n * k
        picked = np.concatenate(own)
        return picked if frow == rc.instance_count else None

    def _draw_mesh(self, rc: Any, view_proj: np.ndarray, mesh: tuple, instances: Any, ids: np.ndarray,
                   seeds: np.ndarray | None) -> None:
        """The sleepers as the render system's flake mesh (instance rows in ``instances``; their
        orientation seeds ``seeds``, or made from the sleepers' ``ids``), tinted."""
        from engine.gl.buffers import Buffer
        from engine.gl.draw import InstancedMesh
        from systems.interpolate import orientation_seeds
        from systems.render import lit_program, mesh_digest

        if seeds is None:
            seeds = np.empty(ids.shape[0], np.float32)
            orientation_seeds(seeds, 0, ids.shape[0], ids.astype(np.int64), 0)
        seeds = np.ascontiguousarray(seeds, dtype=np.float32)
        seed_buffer = rc.resource("sleep-seeds", Buffer)
        seed_buffer.upload(seeds)
        drawn = rc.resource(f"sleep-mesh-{mesh_digest(rc, mesh)}",
                            lambda: InstancedMesh(*mesh, instances, seed_buffer))
        prog = lit_program(rc, "flake_mesh").use()
        prog.mat4("u_view_proj", view_proj)
        self._tinted(prog, rc)
        drawn.draw(seeds.shape[0])

    def _tinted(self, prog: Any, rc: Any) -> None:
        """The tint's settings of a flake program in use: 6 % larger, pale, blue, lit, opaque."""
        from pyglet import gl

        from systems.render import set_lighting

        prog.float("u_radius_scale", rc.radius_scale * 1.06)
        prog.vec3("u_albedo", (0.9, 0.9, 1.0))
        prog.vec4("u_tint", self.color)
        set_lighting(prog, rc)
        gl.glDisable(gl.GL_BLEND)
        gl.glDepthMask(gl.GL_TRUE)
