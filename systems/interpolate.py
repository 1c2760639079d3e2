"""Interpolate: the flake positions to draw this frame, uploaded to the GPU in one go.

The physics runs at a fixed ``dt``; frames come whenever the display wants
them. A frame drawn a fraction ``alpha`` of a step after the last physics state
shows every particle at

    x_draw = x_prev + alpha (x - x_prev)          (m)

where ``x_prev`` is ``block.prev_position`` (the position at the start of the
last step; the player sets ``scene.keep_previous``). Without it, motion judders
whenever the frame rate and the step rate beat against each other.

**Render-only followers.** A block may ask for ``K`` extra flakes around each
simulated one (the ``followers`` of the emitter feeding it, scattered within
its ``follower_jitter`` metres; else this system's ``followers``, within
``jitter`` radii). They are drawn, never simulated: follower ``k`` of particle
``id`` sits at

    x_draw + spread * u(id, k),    radius r * s(id, k),    spread = jitter_m + jitter_r * r

with ``u`` in [-1, 1]^3 and ``s`` in [0.35, 0.85] from a hash of ``(id, k)``,
so each follower keeps its place relative to its particle from frame to frame
(no shimmer) even when particles are killed and rows compacted.

Output (``scene.resources["render"]``): ``instances`` rows ``x, y, z, r``
float32, centres relative to the render origin ``rc.origin`` (world minus origin, subtracted in
float64: :class:`engine.gl.context.RenderContext`), simulated flakes first (all blocks, in block order), then all
followers; ``instance_count``, ``particle_count``; the drawn box; and the rows
uploaded to ``instance_buffer`` with one ``glBufferSubData`` by pointer. When
flakes are drawn as a mesh, also one orientation seed per row (``seeds``,
uploaded to ``seed_buffer``; :func:`orientation_seeds`), hashed from the
particle id like the followers, so a flake keeps its orientation when rows move.
"""

from __future__ import annotations

import numpy as np

from components.particles import ParticleBlock, Transform
from engine.jit import njit
from engine.schema import Field, Float, Int
from engine.system import System

__all__ = ["Interpolate", "follower_jitter", "interpolate_block", "orientation_seeds"]

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_INV53 = 1.0 / 9007199254740992.0  # 2^-53


@njit
def _mix(z):  # pragma: no cover - compiled
    """splitmix64's finaliser: a bijective scramble of a 64-bit integer."""
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@njit
def _unit(pid, k, axis):  # pragma: no cover - compiled
    """A uniform number in [0, 1) that depends only on (particle id, follower k, axis)."""
    key = np.uint64(pid) * np.uint64(64) + np.uint64(k) * np.uint64(4) + np.uint64(axis)
    return float(_mix(key * _GOLDEN) >> _S11) * _INV53


@njit
def follower_jitter(ids, followers):  # pragma: no cover - compiled
    """(n, followers, 4): offsets u in [-1, 1]^3 and size factors s in [0.35, 0.85] for each (id, k)."""
    n = ids.shape[0]
    out = np.empty((n, followers, 4))
    for i in range(n):
        for k in range(followers):
            for a in range(3):
                out[i, k, a] = 2.0 * _unit(ids[i], k, a) - 1.0
            out[i, k, 3] = 0.35 + 0.5 * _unit(ids[i], k, 3)
    return out


#: the seed slot of a simulated flake (followers use their own k = 0..63)
_OWN_SLOT = 64
_SEED_SALT = np.uint64(0xD1B54A32D192ED03)
_S40 = np.uint64(40)


@njit
def orientation_seeds(seeds, row, frow, ids, followers):  # pragma: no cover - compiled
    """Per-instance orientation seeds in [0, 1) for a block's rows (simulated from ``row``, followers
    from ``frow``): a hash of (particle id, slot), 24 bits, so exact in float32. A mesh flake turns by
    the rotation its seed gives, so it keeps its orientation when rows move (kills, re-sorts)."""
    for i in range(ids.shape[0]):
        base = np.uint64(ids[i]) * np.uint64(128)
        seeds[row + i] = float(_mix((base + np.uint64(_OWN_SLOT)) * _GOLDEN ^ _SEED_SALT) >> _S40) / 16777216.0
        for k in range(followers):
            seeds[frow + i * followers + k] = float(_mix((base + np.uint64(k)) * _GOLDEN ^ _SEED_SALT) >> _S40) \
                / 16777216.0


@njit
def interpolate_block(
    out, row, frow, prev, pos, radius, ids, alpha, followers, jitter_m, jitter_r, box, origin
):  # pragma: no cover - compiled
    """Write block rows: simulated flakes from ``row``, their followers from ``frow``; grow ``box``.

    ``out`` (m, 4) float32, centres relative to ``origin`` (the render origin, m; subtracted in
    float64); ``box`` (2, 3) float64 [lo, hi] in the world, updated in place.
    """
    n = pos.shape[0]
    for i in range(n):
        r = radius[i]
        o = row + i
        for d in range(3):
            x = prev[i, d] + alpha * (pos[i, d] - prev[i, d])
            out[o, d] = x - origin[d]
            if x - r < box[0, d]:
                box[0, d] = x - r
            if x + r > box[1, d]:
                box[1, d] = x + r
        out[o, 3] = r
        for k in range(followers):
            f = frow + i * followers + k
            spread = jitter_m + jitter_r * r  # m
            for d in range(3):
                out[f, d] = out[o, d] + spread * (2.0 * _unit(ids[i], k, d) - 1.0)
            out[f, 3] = r * (0.35 + 0.5 * _unit(ids[i], k, 3))
        if followers > 0:
            reach = r + jitter_m + jitter_r * r
            for d in range(3):
                c = prev[i, d] + alpha * (pos[i, d] - prev[i, d])
                if c - reach < box[0, d]:
                    box[0, d] = c - reach
                if c + reach > box[1, d]:
                    box[1, d] = c + reach


class Interpolate(System):
    """Interpolated flake positions (plus render-only followers), uploaded for the render passes."""

    name = "interpolate"
    stage = "interpolate"
    unique = True
    query = (Transform,)
    params = {
        "followers": Field(
            Int(ge=0, le=64), default=0,
            doc="extra render-only flakes drawn around each simulated one (an emitter's own setting wins)",
        ),
        "jitter": Field(Float(ge=0.0, le=100.0), default=2.5, doc="follower spread, in radii of their particle"),
    }

    followers: int
    jitter: float

    def has_work(self) -> bool:
        return "render" in self.scene.resources

    def block_followers(self, block: ParticleBlock) -> tuple[int, float, float]:
        """(K, spread in m, spread in radii) for a block: its emitter's followers, else this system's."""
        for em in self._emitters():
            if em.block is block and em.followers > 0:
                if em.follower_jitter is None:  # (an emitter made in code without a scatter)
                    return int(em.followers), 0.0, self.jitter
                return int(em.followers), float(em.follower_jitter), 0.0  # metres, 0 included
        return self.followers, 0.0, self.jitter

    def _emitters(self) -> list:
        try:
            from components.emitter import Emitter
        except ImportError:  # pragma: no cover - the physics package ships it
            return []
        return [em for _, (em,) in self.scene.components(Emitter)]

    def process(self, dt: float) -> None:
        rc = self.scene.resources["render"]
        blocks = [t.block for _, (t,) in self.matches()]
        plans = [(b, *self.block_followers(b)) for b in blocks]
        sims = sum(b.count for b in blocks)
        total = sims + sum(b.count * k for b, k, _, _ in plans)
        if rc.instances.shape[0] < total:
            rc.instances = np.zeros((max(total, 2 * rc.instances.shape[0], 1024), 4), np.float32)
        meshed = self.scene.resources.get("flake_mesh") is not None  # mesh flakes also need their seeds
        if meshed and rc.seeds.shape[0] < total:
            rc.seeds = np.zeros(rc.instances.shape[0], np.float32)
        box = np.array([[np.inf] * 3, [-np.inf] * 3])
        alpha = float(rc.alpha)
        row, frow = 0, sims
        with rc.timer("interpolate"):
            for b, k, jitter_m, jitter_r in plans:
                n = b.count
                if n:
                    interpolate_block(
                        rc.instances, row, frow, b.prev_position[:n], b.position[:n], b.radius[:n], b.id[:n],
                        alpha, k, jitter_m, jitter_r, box, np.asarray(rc.origin, dtype=np.float64),
                    )
                    if meshed:
                        orientation_seeds(rc.seeds, row, frow, b.id[:n], k)
                row += n
                frow += n * k
        rc.instance_count = total
        rc.particle_count = sims
        rc.instances_frame = rc.frames  # (which frame they are of: the overlays trust only this frame's)
        rc.particle_box = (box[0], box[1]) if total else None
        with rc.timer("upload"):
            if rc.instance_buffer is None:
                from engine.gl.buffers import Buffer

                rc.instance_buffer = rc.resource("instances", Buffer)
            rc.instance_buffer.upload(rc.instances[:total])
            if meshed:
                if rc.seed_buffer is None:
                    from engine.gl.buffers import Buffer

                    rc.seed_buffer = rc.resource("instance-seeds", Buffer)
                rc.seed_buffer.upload(rc.seeds[:total])
            rc.instance_version += 1
