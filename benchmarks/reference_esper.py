"""Reference 2: the same physics as an esper ECS with one entity per particle.

The natural first ECS design gives every particle its own entity with small
components (:class:`Position`, :class:`Velocity`, :class:`Body`) and writes
each system as an esper :class:`~esper.Processor` iterating
``esper.get_components(...)``. DESIGN.md measured it at ~96 ms per step for
10k particles; ``lawine bench scaling`` re-measures it next to the
pure-Python loop (:mod:`benchmarks.reference_python`) and lawine's block
ECS with numba kernels.

The physics is exactly that of :mod:`benchmarks.reference_python` (same
formulas, same pair order), so both references give the same trajectories;
the tests check that.
"""

from __future__ import annotations

import itertools
import math

import esper
import numpy as np

from benchmarks.reference_python import Heightmap, RefScene, collide_voxels

__all__ = ["Body", "EsperReference", "Position", "Velocity"]

_worlds = itertools.count(1)


class Position:
    __slots__ = ("x", "y", "z")

    def __init__(self, x: float, y: float, z: float) -> None:
        self.x, self.y, self.z = x, y, z


class Velocity:
    __slots__ = ("vx", "vy", "vz")

    def __init__(self, vx: float, vy: float, vz: float) -> None:
        self.vx, self.vy, self.vz = vx, vy, vz


class Body:
    __slots__ = ("inv_mass", "mass", "quadratic", "radius")

    def __init__(self, radius: float, mass: float, quadratic: float = 0.0) -> None:
        self.radius = radius
        self.mass = mass
        self.inv_mass = 1.0 / mass
        self.quadratic = quadratic  # c2/m, 1/m


class Motion(esper.Processor):
    """Gravity, exact linear drag, semi-implicit quadratic drag and the position update, per entity."""

    def __init__(self, scene: RefScene) -> None:
        self.g = scene.gravity
        self.dt = scene.dt
        self.decay = math.exp(-scene.drag_rate * scene.dt)

    def process(self) -> None:
        gx, gy, gz = self.g
        dt, decay = self.dt, self.decay
        for _, (pos, vel, body) in esper.get_components(Position, Velocity, Body):
            vel.vx = (vel.vx + gx * dt) * decay
            vel.vy = (vel.vy + gy * dt) * decay
            vel.vz = (vel.vz + gz * dt) * decay
            if body.quadratic > 0.0:
                f = 1.0 / (1.0 + body.quadratic * dt * math.sqrt(vel.vx * vel.vx + vel.vy * vel.vy + vel.vz * vel.vz))
                vel.vx *= f
                vel.vy *= f
                vel.vz *= f
            pos.x += vel.vx * dt
            pos.y += vel.vy * dt
            pos.z += vel.vz * dt


class Collisions(esper.Processor):
    """Voxel dict of entities, then impulses and separation for every touching pair."""

    def __init__(self, scene: RefScene, cell: float) -> None:
        self.e = scene.restitution
        self.cell = cell
        self.contacts = 0

    def process(self) -> None:
        inv_cell = 1.0 / self.cell
        voxels: dict[tuple[int, int, int], list[tuple[Position, Velocity, Body]]] = {}
        for _, (pos, vel, body) in esper.get_components(Position, Velocity, Body):
            key = (math.floor(pos.x * inv_cell), math.floor(pos.y * inv_cell),
                   math.floor(pos.z * inv_cell))
            voxels.setdefault(key, []).append((pos, vel, body))
        self.contacts = collide_voxels(voxels, _collide, self.e)


class Ground(esper.Processor):
    """Heightmap reflection with restitution and Coulomb friction, per entity."""

    def __init__(self, scene: RefScene) -> None:
        self.hm: Heightmap | None = scene.heightmap
        self.e = scene.restitution
        self.mu = scene.friction

    def process(self) -> None:
        hm = self.hm
        if hm is None:
            return
        e, mu = self.e, self.mu
        for _, (pos, vel, body) in esper.get_components(Position, Velocity, Body):
            h, gx, gz = hm.sample(pos.x, pos.z)
            if pos.y - body.radius >= h:
                continue
            inv = 1.0 / math.sqrt(gx * gx + 1.0 + gz * gz)
            nx, ny, nz = -gx * inv, inv, -gz * inv
            pos.y = h + body.radius
            vn = vel.vx * nx + vel.vy * ny + vel.vz * nz
            if vn >= 0.0:
                continue
            tx, ty, tz = vel.vx - vn * nx, vel.vy - vn * ny, vel.vz - vn * nz
            dvn = -(1.0 + e) * vn
            vt = math.sqrt(tx * tx + ty * ty + tz * tz)
            scale = max(0.0, vt - mu * dvn) / vt if vt > 0.0 else 0.0
            vel.vx = tx * scale - e * vn * nx
            vel.vy = ty * scale - e * vn * ny
            vel.vz = tz * scale - e * vn * nz


def _collide(a: tuple[Position, Velocity, Body], b: tuple[Position, Velocity, Body], e: float) -> bool:
    pa, va, ba = a
    pb, vb, bb = b
    dx, dy, dz = pb.x - pa.x, pb.y - pa.y, pb.z - pa.z
    reach = ba.radius + bb.radius
    d2 = dx * dx + dy * dy + dz * dz
    if d2 >= reach * reach or d2 == 0.0:
        return False
    d = math.sqrt(d2)
    nx, ny, nz = dx / d, dy / d, dz / d
    wsum = ba.inv_mass + bb.inv_mass
    vn = (vb.vx - va.vx) * nx + (vb.vy - va.vy) * ny + (vb.vz - va.vz) * nz
    if vn < 0.0:
        j = -(1.0 + e) * vn / wsum
        va.vx -= j * nx * ba.inv_mass
        va.vy -= j * ny * ba.inv_mass
        va.vz -= j * nz * ba.inv_mass
        vb.vx += j * nx * bb.inv_mass
        vb.vy += j * ny * bb.inv_mass
        vb.vz += j * nz * bb.inv_mass
    push = (reach - d) / wsum
    pa.x -= nx * push * ba.inv_mass
    pa.y -= ny * push * ba.inv_mass
    pa.z -= nz * push * ba.inv_mass
    pb.x += nx * push * bb.inv_mass
    pb.y += ny * push * bb.inv_mass
    pb.z += nz * push * bb.inv_mass
    return True


class EsperReference:
    """One esper world, one entity per particle, three processors; ``step()`` advances one ``dt``."""

    def __init__(self, scene: RefScene) -> None:
        self.scene = scene
        self.world = f"lawine-reference-{next(_worlds)}"
        previous = esper.current_world
        esper.switch_world(self.world)
        esper.clear_database()
        quad = scene.quadratic if scene.quadratic is not None else np.zeros(scene.n)
        for x, v, r, m, q in zip(scene.position, scene.velocity, scene.radius, scene.mass, quad):
            esper.create_entity(Position(*map(float, x)), Velocity(*map(float, v)),
                                Body(float(r), float(m), float(q)))
        cell = 2.0 * float(np.max(scene.radius)) if scene.n else 1.0
        self.collisions = Collisions(scene, cell)
        # esper runs higher priority first
        esper.add_processor(Motion(scene), priority=3)
        esper.add_processor(self.collisions, priority=2)
        esper.add_processor(Ground(scene), priority=1)
        esper.switch_world(previous)

    def step(self) -> None:
        previous = esper.current_world
        esper.switch_world(self.world)
        esper.process()
        esper.switch_world(previous)

    def run(self, steps: int) -> None:
        for _ in range(steps):
            self.step()

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        previous = esper.current_world
        esper.switch_world(self.world)
        rows = [(p.x, p.y, p.z, v.vx, v.vy, v.vz) for _, (p, v) in esper.get_components(Position, Velocity)]
        esper.switch_world(previous)
        arr = np.array(rows, dtype=np.float64).reshape(-1, 6)
        return arr[:, :3].copy(), arr[:, 3:].copy()

    def close(self) -> None:
        if esper.current_world == self.world:
            esper.switch_world("default")
        if self.world in esper.list_worlds():
            esper.delete_world(self.world)
