"""Reference 1: the per-particle pure-Python loop the original student project used.

This is what lawine's numba kernels are measured against in ``lawine bench
scaling``: the same physics written the obvious way, one Python object per
particle, a dict of voxels for the neighbour search, elastic sphere collisions
and reflection off a heightmap. It is deliberately *not* optimised beyond what
a careful first version would do (no numpy in the loops), because its purpose
is to show what the array layout buys.

One step of ``dt`` seconds, for every particle (semi-implicit Euler):

    v <- v + g dt                  gravity is an acceleration, m/s^2
    v <- v e^{-k dt}               linear drag k = c/m, 1/s, integrated exactly
    v <- v / (1 + q |v| dt)        quadratic drag q = c2/m, 1/m, semi-implicit
    x <- x + v dt

then sphere pairs found through the voxel dict (cell = the largest diameter,
so only the 27 neighbouring cells can hold a contact) get an impulse along the
normal n = (x_j - x_i)/|x_j - x_i| when they approach:

    j = -(1 + e) (v_rel . n) / (1/m_i + 1/m_j),   v_i -= j n / m_i,  v_j += j n / m_j

and are pushed apart along n in proportion to their inverse masses; finally a
particle below the heightmap (the triangle surface lawine's terrain uses) is put back
on it and its normal velocity reflected with restitution e, the tangential
part reduced by Coulomb friction (|dv_t| <= mu |dv_n|, never reversing).

:class:`RefScene` is the plain-array description of a scene both references
(this one and :mod:`benchmarks.reference_esper`) start from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Heightmap", "Particle", "PythonReference", "RefScene"]


@dataclass
class Heightmap:
    """Heights ``h[j, i]`` (m) at x = x0 + i*cell, z = z0 + j*cell (rows along z, like lawine's Terrain).

    The surface is the same piecewise-linear one lawine's terrain uses: each cell
    split into two triangles along the diagonal from node (i, j) to (i+1, j+1).
    Outside the grid the height is clamped to the nearest cell's plane.
    """

    heights: np.ndarray
    x0: float = 0.0
    z0: float = 0.0
    cell: float = 1.0

    def __post_init__(self) -> None:
        self.heights = np.asarray(self.heights, dtype=np.float64)
        # Python lists: indexing them in the per-particle loop is much faster than numpy scalars.
        self.rows: list[list[float]] = self.heights.tolist()
        self.nz, self.nx = self.heights.shape

    def sample(self, x: float, z: float) -> tuple[float, float, float]:
        """(height, dh/dx, dh/dz) of the triangle under (x, z)."""
        s = self.cell
        u = (x - self.x0) / s
        w = (z - self.z0) / s
        i = min(max(math.floor(u), 0), self.nx - 2)
        j = min(max(math.floor(w), 0), self.nz - 2)
        fu = u - i
        fw = w - j
        r0, r1 = self.rows[j], self.rows[j + 1]
        h00, h10, h01, h11 = r0[i], r0[i + 1], r1[i], r1[i + 1]
        if fw >= fu:  # triangle (00, 01, 11)
            gx, gz = h11 - h01, h01 - h00
        else:         # triangle (00, 11, 10)
            gx, gz = h10 - h00, h11 - h10
        return h00 + fu * gx + fw * gz, gx / s, gz / s


@dataclass
class RefScene:
    """A scene as plain arrays: what both reference implementations start from (SI units, y up)."""

    position: np.ndarray          # (n, 3) m
    velocity: np.ndarray          # (n, 3) m/s
    radius: np.ndarray            # (n,) m
    mass: np.ndarray              # (n,) kg
    dt: float                     # s
    gravity: tuple[float, float, float] = (0.0, -9.81, 0.0)   # m/s^2
    drag_rate: float = 0.0        # k = c/m, 1/s (linear drag)
    quadratic: np.ndarray | None = None   # (n,) q = c2/m, 1/m (quadratic drag), per particle
    restitution: float = 0.5      # e, particle-particle and particle-ground
    friction: float = 0.3         # Coulomb mu against the ground
    heightmap: Heightmap | None = None
    extra: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.position.shape[0])


class Particle:
    """One particle as the student project had it: an object with its own fields."""

    __slots__ = ("inv_mass", "mass", "quadratic", "radius", "vx", "vy", "vz", "x", "y", "z")

    def __init__(self, x: float, y: float, z: float, vx: float, vy: float, vz: float, r: float, m: float,
                 quadratic: float = 0.0) -> None:
        self.x, self.y, self.z = x, y, z
        self.vx, self.vy, self.vz = vx, vy, vz
        self.radius = r
        self.mass = m
        self.inv_mass = 1.0 / m
        self.quadratic = quadratic  # c2/m, 1/m


def collide_pair(a: Particle, b: Particle, e: float) -> bool:
    """Resolve one sphere pair if it overlaps: impulse with restitution e, then separation. True if touching."""
    dx, dy, dz = b.x - a.x, b.y - a.y, b.z - a.z
    reach = a.radius + b.radius
    d2 = dx * dx + dy * dy + dz * dz
    if d2 >= reach * reach or d2 == 0.0:
        return False
    d = math.sqrt(d2)
    nx, ny, nz = dx / d, dy / d, dz / d
    wsum = a.inv_mass + b.inv_mass
    # relative normal velocity; < 0 means approaching
    vn = (b.vx - a.vx) * nx + (b.vy - a.vy) * ny + (b.vz - a.vz) * nz
    if vn < 0.0:
        j = -(1.0 + e) * vn / wsum  # impulse magnitude, kg m/s
        a.vx -= j * nx * a.inv_mass
        a.vy -= j * ny * a.inv_mass
        a.vz -= j * nz * a.inv_mass
        b.vx += j * nx * b.inv_mass
        b.vy += j * ny * b.inv_mass
        b.vz += j * nz * b.inv_mass
    # push apart by the overlap, shared by inverse mass (no velocity change)
    push = (reach - d) / wsum
    a.x -= nx * push * a.inv_mass
    a.y -= ny * push * a.inv_mass
    a.z -= nz * push * a.inv_mass
    b.x += nx * push * b.inv_mass
    b.y += ny * push * b.inv_mass
    b.z += nz * push * b.inv_mass
    return True


def ground_contact(p: Particle, hm: Heightmap, e: float, mu: float) -> None:
    """Put a particle below the heightmap back on it; reflect and rub its velocity."""
    h, gx, gz = hm.sample(p.x, p.z)
    if p.y - p.radius >= h:
        return
    # surface normal of y = h(x, z): (-dh/dx, 1, -dh/dz) normalised
    inv = 1.0 / math.sqrt(gx * gx + 1.0 + gz * gz)
    nx, ny, nz = -gx * inv, inv, -gz * inv
    # lift along the vertical to the surface (what the original did)
    p.y = h + p.radius
    vn = p.vx * nx + p.vy * ny + p.vz * nz
    if vn >= 0.0:
        return
    tx, ty, tz = p.vx - vn * nx, p.vy - vn * ny, p.vz - vn * nz
    dvn = -(1.0 + e) * vn  # normal speed change, m/s (> 0)
    vt = math.sqrt(tx * tx + ty * ty + tz * tz)
    # Coulomb: the tangential speed drops by at most mu * dvn, and never below zero
    scale = max(0.0, vt - mu * dvn) / vt if vt > 0.0 else 0.0
    p.vx = tx * scale - e * vn * nx
    p.vy = ty * scale - e * vn * ny
    p.vz = tz * scale - e * vn * nz


class PythonReference:
    """The whole simulation as Python objects and loops; ``step()`` advances one ``dt``."""

    def __init__(self, scene: RefScene) -> None:
        self.scene = scene
        quad = scene.quadratic if scene.quadratic is not None else np.zeros(scene.n)
        self.particles = [
            Particle(*map(float, x), *map(float, v), float(r), float(m), float(q))
            for x, v, r, m, q in zip(scene.position, scene.velocity, scene.radius, scene.mass, quad)
        ]
        self.cell = 2.0 * float(np.max(scene.radius)) if scene.n else 1.0
        self.contacts = 0

    def step(self) -> None:
        s = self.scene
        dt = s.dt
        gx, gy, gz = s.gravity
        decay = math.exp(-s.drag_rate * dt)
        # 1. forces and motion, one particle at a time
        for p in self.particles:
            p.vx = (p.vx + gx * dt) * decay
            p.vy = (p.vy + gy * dt) * decay
            p.vz = (p.vz + gz * dt) * decay
            if p.quadratic > 0.0:
                f = 1.0 / (1.0 + p.quadratic * dt * math.sqrt(p.vx * p.vx + p.vy * p.vy + p.vz * p.vz))
                p.vx *= f
                p.vy *= f
                p.vz *= f
            p.x += p.vx * dt
            p.y += p.vy * dt
            p.z += p.vz * dt
        # 2. voxel dict: cell key -> particles in it
        inv_cell = 1.0 / self.cell
        voxels: dict[tuple[int, int, int], list[Particle]] = {}
        for p in self.particles:
            key = (math.floor(p.x * inv_cell), math.floor(p.y * inv_cell), math.floor(p.z * inv_cell))
            voxels.setdefault(key, []).append(p)
        # 3. sphere collisions: each pair once (same cell: i < j; neighbour cells: half of the 26)
        self.contacts = collide_voxels(voxels, collide_pair, s.restitution)
        # 4. heightmap reflection
        if s.heightmap is not None:
            for p in self.particles:
                ground_contact(p, s.heightmap, s.restitution, s.friction)

    def run(self, steps: int) -> None:
        for _ in range(steps):
            self.step()

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """(positions, velocities) as (n, 3) arrays."""
        x = np.array([(p.x, p.y, p.z) for p in self.particles]).reshape(-1, 3)
        v = np.array([(p.vx, p.vy, p.vz) for p in self.particles]).reshape(-1, 3)
        return x, v


#: The 13 neighbour offsets with (x, y, z) lexicographically > (0, 0, 0): each neighbouring
#: cell pair is visited once.
def collide_voxels(voxels: dict, collide, e: float) -> int:
    """Collide each pair of the voxel dict once (same voxel: i < j; neighbours: half of the 26); count contacts."""
    contacts = 0
    for (cx, cy, cz), members in voxels.items():
        for ia, a in enumerate(members):
            for b in members[ia + 1:]:
                contacts += collide(a, b, e)
        for ox, oy, oz in _HALF_STENCIL:
            other = voxels.get((cx + ox, cy + oy, cz + oz))
            if other is None:
                continue
            for a in members:
                for b in other:
                    contacts += collide(a, b, e)
    return contacts


_HALF_STENCIL: tuple[tuple[int, int, int], ...] = tuple(
    (ox, oy, oz)
    for ox in (-1, 0, 1)
    for oy in (-1, 0, 1)
    for oz in (-1, 0, 1)
    if (ox, oy, oz) > (0, 0, 0)
)
