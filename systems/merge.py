"""Merge: slow, touching particles stick together and become one.

Two collidable particles that touch and whose relative speed ``|v_j - v_i|`` is below
``speed`` (m/s) combine. Touching is overlapping (``|x_j - x_i| < r_i + r_j``), or, within
the broadphase's ``margin``, closing the gap in this substep (approaching at ``-u_n`` with
``-u_n h >= gap``). (The narrowphase lets a slow approach close exactly its gap and no more,
with a speculative contact: two flakes meeting slowly would otherwise never overlap, so never
merge. Side by side at one velocity, or a hair apart in a lattice, they do not touch. Without
a broadphase in the scene only overlaps count.) The heavier
one survives (the lower collision index on a tie) and becomes

    m   = m_1 + m_2                                   kg    (mass conserved)
    v   = (m_1 v_1 + m_2 v_2) / m                     m/s   (momentum conserved)
    x   = (m_1 x_1 + m_2 x_2) / m                     m     (at the centre of mass)
    r   = (r_1^3 + r_2^3)^(1/3)                       m     (volume conserved)
    e, mu, drag factor: mass-weighted means; inv_mass = 1/m; awake, rest timer 0

and keeps its id; the other is removed with ``block.kill(mask, reason="merged")``. Both leave
their places, so the sleep system wakes what rested on either
(:meth:`components.particles.ParticleBlock.remember_moved` for the survivor).
A particle takes part in at most one merge per substep (pairs are taken in the
broadphase's deterministic order), so a cluster grows by pair-wise steps.
Immovable particles (inv_mass 0) and pairs of sleepers never merge, and a merge
whose result would be larger than ``max_radius`` is skipped; with a terrain the
limit is also the smallest terrain cell (the terrain contact assumes radius <=
cell). Keep ``max_radius`` modest anyway: the broadphase's cells grow with the
largest radius.

Merge runs in the collide stage *before* the broadphase (it removes rows, which
would invalidate the broadphase's pair list) and finds its pairs with the same
grid (:class:`systems.broadphase.Grid`). Kinetic energy is not conserved: the
merge is a perfectly inelastic collision, losing ``1/2 m_1 m_2/(m_1+m_2) |v_1 - v_2|^2``.

**Geometry, and the energy it moves.** Mass, momentum, volume and the centre of mass are
conserved, so the merged sphere, larger than either, does not fit where the two were: it sits
at their centre of mass and may reach into the ground or into neighbours, which the contacts
then push apart (positions only, but upwards against gravity: potential energy is *gained*),
or leave a gap under it, into which it falls. Two equal spheres side by side on flat ground
merge into one whose centre, at their height r, is ``(2^(1/3) - 1) r`` too low: the terrain
lifts it by that much, a gain of ``m g (2^(1/3) - 1) r`` (tested); two stacked ones merge into
one floating ``(2 - 2^(1/3)) r`` above the ground. In a pile that merges throughout, these
shifts add up: the pile gains potential energy and collapses, at speeds of metres per second,
before it settles again. Merge suits flakes that
meet in the air or on the move; for a deposit at rest, turn it off or raise ``speed`` no
further than the collisions it is meant to join.
"""

from __future__ import annotations

import math

import numpy as np

from components.particles import Collider, Transform
from engine.jit import njit
from engine.schema import Field, Float
from engine.system import System
from systems.broadphase import Broadphase, CollisionSet, Grid

__all__ = ["Merge", "choose_merges", "merge_particles"]


@njit
def choose_merges(pi, pj, x, v, m, w, r, speed, max_radius, used, survivor, absorbed, h):  # pragma: no cover
    """Pick disjoint merging pairs in pair order; return how many (written to survivor/absorbed).

    A pair that does not overlap merges only when it closes its gap within this substep of ``h`` s:
    approaching at ``u_n = (v_j - v_i) . n < 0`` with ``-u_n h >= gap`` (side by side at the same
    velocity, or a hair apart in a lattice, it does not touch and does not merge)."""
    s2 = speed * speed
    k = 0
    max_r3 = max_radius * max_radius * max_radius
    for c in range(pi.shape[0]):
        i = pi[c]
        j = pj[c]
        if used[i] or used[j] or w[i] == 0.0 or w[j] == 0.0:
            continue
        u0 = v[j, 0] - v[i, 0]
        u1 = v[j, 1] - v[i, 1]
        u2 = v[j, 2] - v[i, 2]
        if u0 * u0 + u1 * u1 + u2 * u2 >= s2:
            continue
        d0 = x[j, 0] - x[i, 0]
        d1 = x[j, 1] - x[i, 1]
        d2 = x[j, 2] - x[i, 2]
        rs = r[i] + r[j]
        dd = d0 * d0 + d1 * d1 + d2 * d2
        if dd >= rs * rs:  # apart: only if it closes the gap within the substep (a hair of rounding spared)
            dist = math.sqrt(dd)
            closing = -(u0 * d0 + u1 * d1 + u2 * d2) / dist  # m/s, > 0 approaching
            if not closing * h * (1.0 + 1e-9) + 1e-12 >= dist - rs:
                continue
        if r[i] ** 3 + r[j] ** 3 > max_r3:
            continue
        used[i] = True
        used[j] = True
        if m[j] > m[i]:
            survivor[k] = j
            absorbed[k] = i
        else:
            survivor[k] = i
            absorbed[k] = j
        k += 1
    for c in range(k):
        used[survivor[c]] = False
        used[absorbed[c]] = False
    return k


def _column(blocks: list, name: str) -> np.ndarray:
    parts = [b.live(name) for b in blocks]
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def merge_particles(cs: CollisionSet, i: np.ndarray, j: np.ndarray, *, speed: float,
                    max_radius: float = np.inf, used: np.ndarray | None = None, h: float = 0.0) -> int:
    """Merge the qualifying pairs among (i, j) of the collision set's blocks; return how many merged."""
    if i.shape[0] == 0:
        return 0
    blocks = cs.blocks
    m = _column(blocks, "mass")
    drag = _column(blocks, "drag")
    v, w, r = cs.velocity, cs.inv_mass, cs.radius
    if used is None or used.shape[0] < cs.count:
        used = np.zeros(cs.count, dtype=np.bool_)
    survivor = np.empty(i.shape[0], dtype=np.int64)
    absorbed = np.empty(i.shape[0], dtype=np.int64)
    k = choose_merges(i, j, cs.position, v, m, w, r, float(speed), float(max_radius), used, survivor, absorbed,
                      float(h))
    if k == 0:
        return 0
    s, a = survivor[:k], absorbed[:k]
    x = cs.position
    m1, m2 = m[s], m[a]
    mt = m1 + m2                                          # kg
    f1 = (m1 / mt)[:, None]
    f2 = (m2 / mt)[:, None]
    new = {
        "mass": mt,
        "inv_mass": 1.0 / mt,
        # momentum / mass, computed as p / m so that m v reproduces m_1 v_1 + m_2 v_2 to rounding
        "velocity": (m1[:, None] * v[s] + m2[:, None] * v[a]) / mt[:, None],
        "position": f1 * x[s] + f2 * x[a],
        "radius": np.cbrt(r[s] ** 3 + r[a] ** 3),
        "restitution": f1[:, 0] * cs.restitution[s] + f2[:, 0] * cs.restitution[a],
        "friction": f1[:, 0] * cs.friction[s] + f2[:, 0] * cs.friction[a],
        "drag": f1[:, 0] * drag[s] + f2[:, 0] * drag[a],
        "asleep": np.zeros(k, dtype=np.bool_),
        "rest_time": np.zeros(k),
    }
    sb, sr = cs.locate(s)
    ab, ar = cs.locate(a)
    # the previous position (what the renderer interpolates from) is the pair's centre of mass too,
    # else the merged flake would be drawn jumping from the survivor's old place
    prev = _column(blocks, "prev_position")
    new["prev_position"] = f1 * prev[s] + f2 * prev[a]
    for b_index, block in enumerate(blocks):
        mine = sb == b_index
        if mine.any():
            rows = sr[mine]
            # the survivor leaves its place for the centre of mass: what rested on it must wake, as on
            # the absorbed one (killed below)
            moved = np.zeros(block.count, dtype=np.bool_)
            moved[rows] = True
            block.remember_moved(moved)
            for name, values in new.items():
                getattr(block, name)[rows] = values[mine]
    for b_index, block in enumerate(blocks):
        mine = ab == b_index
        if mine.any():
            mask = np.zeros(block.count, dtype=np.bool_)
            mask[ar[mine]] = True
            block.kill(mask, reason="merged")
    return k


class Merge(System):
    """Combine slowly touching particles into one (mass, momentum and volume conserved)."""

    name = "merge"
    stage = "collide"
    unique = True
    query = (Transform, Collider)
    before = ("broadphase", "narrowphase")
    params = {
        "speed": Field(
            Float(gt=0.0), default=0.5, unit="m/s", doc="relative speed below which touching particles merge",
        ),
        "max_radius": Field(Float(gt=0.0, allow_inf=True), default=float("inf"), unit="m",
                            doc="merges that would grow a particle past this radius are skipped"),
    }

    speed: float
    max_radius: float

    def setup(self) -> None:
        self.grid = Grid()
        self.collision = CollisionSet()
        self.merged = 0
        self._used = np.zeros(0, dtype=np.bool_)
        self._revision: int | None = None
        self._limits()

    def _limits(self) -> None:
        """``limit`` and ``reach`` from the parameters now: again whenever a physics parameter was
        given a new value (``scene.physics_revision``: this system's ``max_radius``, the broadphase's
        ``margin``), so a change while the scene runs acts in the next substep."""
        if self._revision == self.scene.physics_revision:
            return
        self._revision = self.scene.physics_revision
        # With a terrain, merged particles must stay within its cell (the terrain contact needs r <= cell).
        from components.terrain import Terrain

        cells = [t.cell for _, (t,) in self.scene.components(Terrain)]
        #: the largest radius a merge may make, m
        self.limit = min([self.max_radius, *cells])
        # candidates: pairs within the broadphase's margin, where the narrowphase lets a slow approach close
        # its gap (a speculative contact); choose_merges keeps those that overlap or close it this substep
        broadphase = next((e.system for e in self.scene.schedule.fixed if isinstance(e.system, Broadphase)), None)
        #: how far apart candidates may be, m (the broadphase's margin)
        self.reach = float(getattr(broadphase, "margin", 0.0))

    def process(self, dt: float) -> None:
        cs = self.collision
        cs.gather([comps[0].block for _, comps in self.matches()])
        if cs.count < 2:
            return
        self._limits()
        # in the order the grid walk finds them (cell by cell): the greedy choice favours no half of space
        i, j = self.grid.find(cs.position, cs.radius, cs.asleep, self.reach, self.scene.threads > 1,
                              grouped=False)
        if self._used.shape[0] < cs.count:
            self._used = np.zeros(max(cs.count, 2 * self._used.shape[0]), dtype=np.bool_)
        self.merged += merge_particles(cs, i, j, speed=self.speed, max_radius=self.limit, used=self._used, h=dt)
