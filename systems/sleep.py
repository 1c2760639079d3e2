"""Sleep: particles at rest stop costing work until something disturbs them.

A particle whose speed stays below ``speed`` (m/s) for ``time`` seconds in a row
goes to sleep: ``block.asleep`` becomes True and its velocity is set to zero.

What sleeping saves:

* :mod:`systems.integrate` skips sleeping rows (no motion, forces discarded);
* :mod:`systems.broadphase` reports no pair of two sleepers, a sleeper skips
  neighbour cells in which everything sleeps, and with nobody awake the grid is
  not built at all;
* :mod:`systems.narrowphase` treats a sleeper as immovable for its awake
  neighbours, so a body resting on a sleeping deposit is held without waking it.

What wakes a sleeper (in :mod:`systems.narrowphase`, before contacts are solved):
touching an awake particle that moves faster than the narrowphase's
``wake_speed`` (its speed as the last substep left it: this substep's gravity kick
does not count, so resting on a sleeper does not wake it). That covers being hit,
being pushed, and having a support move away: a
support that starts to fall or slide wakes what rests on it while they still
touch. With the narrowphase's ``keep_sleeping`` the wake spreads at once, in the same substep,
through the sleepers touching a woken one, ``wake_depth`` contact layers deep
(:mod:`systems.wake_spread`); beyond (and without ``keep_sleeping``, beyond the touched ones),
the woken particles wake their own neighbours a substep later if they move faster than
``wake_speed`` against them.

What sleep costs: a particle moving steadily slower than ``speed`` for ``time`` (a frictionless
glide, a slow push by wind) is put to sleep and stops, like under any sleep threshold; a push
slower than the narrowphase's ``wake_speed`` meets a sleeper as a wall. Lower ``speed`` and
``wake_speed`` where slow motion matters.

Switching a physics system on or off while the scene runs (sleep itself, the terrain, a
plugin's force: any system of the forces, integrate or collide stage, by a key in the player)
wakes every movable sleeper: their rest was judged under the physics before the switch. So does
a change of the ground: a terrain given new heights (``terrain.heights = new``), a new cell size
or position (``x0``, ``z0``), friction or restitution; and a change of the gravity that acts (a
gravity system's ``acceleration`` or the scene's ``gravity`` set while it runs: a tilt, a stronger
pull); and a new value of a declared parameter of a forces, integrate or collide system (drag's
``wind``, a plugin's strength: :meth:`engine.system.System.__setattr__`), or a plugin's word that
its forces changed (:meth:`engine.scene.Scene.physics_changed`). This system sees each at its
next substep (sleepers hold still for the substep in which the physics changed, then move). Awake
particles restart their rest timers then too: a rest window that began under the old physics must
not end in sleep before the new pull has changed the velocity by enough to tell. (The list of
terrains is the scene's from the start: the terrain system takes it when it is set up.)

A support can also vanish without moving: killed by another system (the
terrain's ``outside = "kill"``, a merge, a plugin's sink). Every kill is
remembered by its block (:meth:`components.particles.ParticleBlock.take_vanished`),
and this system, each substep before anything falls asleep, wakes every sleeper
within ``r_s + r_k + support_margin`` of a particle k killed since
(:func:`wake_near_vanished`: the killed particles hashed by cell, one probe per
sleeper, then an exact distance test against those in the 27 cells around it).
Awake particles that near restart their rest timer too (one whose
window ends in the substep its support is killed must not fall asleep in the air).
Immovable sleepers (inv_mass 0) stay asleep, as in the narrowphase. A block that
killed more than :data:`components.particles.VANISHED_CAP` particles since the
last substep remembers only that, and then every movable particle is woken.

The rest timer (``rest_time`` column, s) restarts whenever the speed exceeds
the threshold, and when a particle is woken. Slow is not the same as at rest:
a particle on a slope just steeper than its friction angle creeps off at a tiny
acceleration and stays below ``speed`` for a while, and one sent up a slope it
will slide back down passes through speed 0 as it turns round. So when the
window ends, its velocity is compared with the velocity it began with
(``rest_velocity``, taken at the end of the window's first substep): if it changed by more
than ``acceleration`` times the time since (``time`` less one substep)
(mean acceleration over the window above ``acceleration``, in any direction),
the particle is still under way and the window starts again instead of ending
in sleep. (Comparing speeds would miss the turn: the speed at the end of the
window may well be below the speed at its start.) A window spans two substeps at least,
whatever ``time`` says: one that began in this substep has no earlier velocity to compare.
"""

from __future__ import annotations

import math

import numpy as np

from components.particles import Collider, Velocity
from components.terrain import Terrain
from engine.jit import njit
from engine.schema import Field, Float
from engine.system import PHYSICS_STAGES, System
from systems.grid_sort import spatial_hash

__all__ = ["Sleep", "update_sleep", "wake_near_vanished"]

#: largest bit table of :func:`wake_near_vanished` (entries)
MARKS_MAX = 1 << 22
#: cell coordinates are clamped to +-this before hashing (a far-away particle only costs a test)
CELL_CLAMP = 2.0**40


@njit(inline="always")
def _cell(v, inv_h):  # pragma: no cover - compiled
    """floor(v / h) as an integer, clamped to +-CELL_CLAMP before the conversion (a non-finite v
    never gets here)."""
    return np.int64(math.floor(min(max(v * inv_h, -CELL_CLAMP), CELL_CLAMP)))


@njit
def wake_near_vanished(x, r, inv_mass, asleep, rest_time, dead, margin):  # pragma: no cover - compiled
    """For every movable particle i with ``|x_i - c_k| < r_i + r_k + margin`` for some killed
    particle ``dead[k] = (c_k, r_k)``: wake it if it sleeps, and restart its rest timer either way
    (an awake one at rest must not fall asleep over a support that is gone); return how many woke.

    Cells of size h = (largest movable radius) + (largest killed radius) + margin: a particle
    within reach of a killed one lies in one of the 27 cells around that one's cell.
    The killed particles are chained by the hash of their cell; the 27 cells around each are set
    in a bit table, so a particle far from every kill costs one probe. A hash collision only adds
    a distance test, never misses one. Non-finite positions (the guard's business) are skipped.
    """
    n = x.shape[0]
    rmax_s = -1.0
    for i in range(n):
        if inv_mass[i] > 0.0 and r[i] > rmax_s:
            rmax_s = r[i]
    if rmax_s < 0.0 or dead.shape[0] == 0:
        return 0  # nobody can move, or nothing was killed
    rmax_d = 0.0
    for k in range(dead.shape[0]):
        rmax_d = max(rmax_d, dead[k, 3])
    h = rmax_s + rmax_d + margin
    inv_h = 1.0 / h if h > 0.0 else 1.0
    size = 1024
    while size < 2 * dead.shape[0]:
        size *= 2
    head = np.full(size, -1, dtype=np.int64)
    chain = np.full(dead.shape[0], -1, dtype=np.int64)
    marks_size = size
    while marks_size < 32 * dead.shape[0] and marks_size < MARKS_MAX:
        marks_size *= 2
    marks = np.zeros(marks_size, dtype=np.bool_)
    for k in range(dead.shape[0]):
        if not (math.isfinite(dead[k, 0]) and math.isfinite(dead[k, 1]) and math.isfinite(dead[k, 2])):
            continue
        cx = _cell(dead[k, 0], inv_h)
        cy = _cell(dead[k, 1], inv_h)
        cz = _cell(dead[k, 2], inv_h)
        b = spatial_hash(cx, cy, cz, size - 1)
        chain[k] = head[b]
        head[b] = k
        for dz in range(-1, 2):
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    marks[spatial_hash(cx + dx, cy + dy, cz + dz, marks_size - 1)] = True
    woken = 0
    for i in range(n):
        if inv_mass[i] == 0.0 or (rest_time[i] == 0.0 and not asleep[i]):
            continue  # immovable, or awake with its rest timer not running
        if not (math.isfinite(x[i, 0]) and math.isfinite(x[i, 1]) and math.isfinite(x[i, 2])):
            continue
        cx = _cell(x[i, 0], inv_h)
        cy = _cell(x[i, 1], inv_h)
        cz = _cell(x[i, 2], inv_h)
        if not marks[spatial_hash(cx, cy, cz, marks_size - 1)]:
            continue  # no killed particle in the 27 cells around
        hit = False
        for dz in range(-1, 2):
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    k = head[spatial_hash(cx + dx, cy + dy, cz + dz, size - 1)]
                    while k >= 0 and not hit:
                        d0 = x[i, 0] - dead[k, 0]
                        d1 = x[i, 1] - dead[k, 1]
                        d2 = x[i, 2] - dead[k, 2]
                        cut = r[i] + dead[k, 3] + margin
                        hit = d0 * d0 + d1 * d1 + d2 * d2 < cut * cut
                        k = chain[k]
        if hit:
            if asleep[i]:
                asleep[i] = False
                woken += 1
            rest_time[i] = 0.0
    return woken


@njit
def update_sleep(v, asleep, rest_time, rest_velocity, speed, time, acceleration, dt):  # pragma: no cover
    """Advance rest timers by dt; put particles at rest for `time` seconds to sleep. Returns how many sleep.

    A particle whose velocity changed by more than ``acceleration * (rest_time - dt)`` (m/s) over its rest
    window (from ``rest_velocity``, stored when the window began) is not at rest, only slow: still
    gaining speed, or turning round; its window starts again instead of ending in sleep.
    """
    n = v.shape[0]
    s2 = speed * speed
    sleeping = 0
    for i in range(n):
        if asleep[i]:
            sleeping += 1
            continue
        v2 = v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2]
        if v2 < s2:
            if rest_time[i] == 0.0:  # a rest window begins
                rest_velocity[i, 0] = v[i, 0]
                rest_velocity[i, 1] = v[i, 1]
                rest_velocity[i, 2] = v[i, 2]
            rest_time[i] += dt
            # (over two substeps at least: a window that began this substep has nothing to compare)
            if rest_time[i] >= time and rest_time[i] > dt:
                d0 = v[i, 0] - rest_velocity[i, 0]
                d1 = v[i, 1] - rest_velocity[i, 1]
                d2 = v[i, 2] - rest_velocity[i, 2]
                # (over the window since its first substep ended, when rest_velocity was taken)
                change = acceleration * (rest_time[i] - dt)  # m/s
                if d0 * d0 + d1 * d1 + d2 * d2 > change * change:
                    rest_time[i] = 0.0  # under way (sliding off slowly, turning round): not at rest
                else:
                    asleep[i] = True
                    v[i, 0] = v[i, 1] = v[i, 2] = 0.0
                    sleeping += 1
        else:
            rest_time[i] = 0.0
    return sleeping


class Sleep(System):
    """Put particles that stay slow to sleep (they cost no integration and no contact work)."""

    name = "sleep"
    stage = "post"
    unique = True
    query = (Velocity, Collider)
    after = ("terrain", "narrowphase")
    params = {
        "speed": Field(Float(gt=0.0), default=0.05, unit="m/s", doc="speed below which a particle counts as at rest"),
        "time": Field(Float(ge=0.0), default=0.5, unit="s", doc="how long it must stay at rest to fall asleep"),
        "acceleration": Field(
            Float(ge=0.0), default=0.02, unit="m/s^2",
            doc="a particle whose velocity changes faster than this over its rest window (gaining speed, "
                "turning round) is not at rest",
        ),
        "support_margin": Field(
            Float(ge=0.0), default=0.05, unit="m",
            doc="a sleeper within this gap of a particle that was killed wakes (it may have lost a support)",
        ),
    }

    speed: float
    time: float
    acceleration: float
    support_margin: float

    def setup(self) -> None:
        #: particles asleep after the last substep, over all matched blocks
        self.sleeping = 0
        #: sleepers woken in the last substep because a particle near them was killed
        self.woken_by_kills = 0
        self.scene.schedule.on_switch.append(self._switched)
        #: the ground the sleepers rest on: each terrain's heights array (replaced, never changed in
        #: place) and cell, compared every substep
        self._ground = self._ground_now()
        #: the scene's physics_revision at the last substep (None before the first: changes made
        #: while the scene was being set up are no change)
        self._revision: int | None = None

    def reset(self) -> None:
        if self._switched in self.scene.schedule.on_switch:
            self.scene.schedule.on_switch.remove(self._switched)

    def _switched(self, entries: list) -> None:
        """A physics system (forces, integration, contacts; or this one) went on or off while the scene
        runs: every rest was judged under the physics before, so every movable sleeper wakes (switching
        sleep off, or the terrain away from under a deposit, sets it moving again). Immovable sleepers
        stay: static scenery. Switching an emitter, the guard or the flow maps changes no rest."""
        if not any(e.stage in PHYSICS_STAGES or e.system is self for e in entries):
            return
        self._wake_all_movable()

    def _ground_now(self) -> list[tuple[Terrain, np.ndarray, tuple[float, ...]]]:
        """Each terrain, its heights array (replaced, never changed in place) and what else the terrain
        contact reads from it: cell, position, friction, restitution."""
        return [(t, t.heights, (t.cell, t.x0, t.z0, t.friction, t.restitution))
                for _, (t,) in self.scene.components(Terrain)]

    def _ground_changed(self) -> bool:
        """Whether a terrain got new heights, cell, position, friction or restitution since the last substep."""
        now = self._ground_now()
        changed = len(now) != len(self._ground) or any(
            t is not t0 or h is not h0 or p != p0 for (t, h, p), (t0, h0, p0) in zip(now, self._ground, strict=True))
        self._ground = now
        return changed

    def _wake_all_movable(self) -> None:
        """Wake every sleeper but the immovable ones (static scenery), and restart the rest timer of
        every movable particle, awake ones too: a window that began under the old physics must not
        end in sleep a substep or two after the change, before the new pull has changed the velocity
        by enough to tell (its test is the window's mean acceleration)."""
        for _, (_, col) in self.matches():
            b = col.block
            n = b.count
            movable = b.inv_mass[:n] > 0.0
            b.asleep[:n][movable] = False
            b.rest_time[:n][movable] = 0.0
        self.sleeping = sum(int(col.block.asleep[: col.block.count].sum()) for _, (_, col) in self.matches())

    def _wake_supported(self) -> None:
        """Wake the sleepers near particles killed since the last substep (any colliding block's)."""
        blocks = [col.block for _, (_, col) in self.matches()]
        taken = [b.take_vanished() for b in blocks]
        overflow = any(o for _, o in taken)
        dead = [rows for rows, _ in taken if rows.shape[0]]
        woken = 0
        if overflow or dead:
            rows = np.concatenate(dead) if dead else np.zeros((0, 4))
            for b in blocks:
                n = b.count
                asleep = b.asleep[:n]
                if overflow:  # too many kills to remember: any particle may have lost its support
                    movable = b.inv_mass[:n] > 0.0
                    woken += int((asleep & movable).sum())
                    asleep[movable] = False
                    b.rest_time[:n][movable] = 0.0
                else:
                    woken += wake_near_vanished(b.position[:n], b.radius[:n], b.inv_mass[:n], asleep,
                                                b.rest_time[:n], rows, self.support_margin)
        self.woken_by_kills = woken

    def _parameters_changed(self) -> bool:
        """Whether the physics changed since the last substep: a physics system got a new parameter
        value (a gravity system's ``acceleration`` among them), the scene a new gravity, or a plugin
        said its forces changed (:meth:`engine.scene.Scene.physics_changed`)."""
        revision = self.scene.physics_revision
        changed = self._revision is not None and revision != self._revision
        self._revision = revision
        return changed

    def process(self, dt: float) -> None:
        changes = (self._ground_changed(), self._parameters_changed())  # (both: each notes what it saw)
        if any(changes):
            self._wake_all_movable()
        self._wake_supported()
        total = 0
        for _, (vel, _) in self.matches():
            b = vel.block
            n = b.count
            total += update_sleep(b.velocity[:n], b.asleep[:n], b.rest_time[:n], b.rest_velocity[:n], self.speed,
                                  self.time, self.acceleration, dt)
        self.sleeping = total
