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
``wake_speed``. That covers being hit, and having a support move away: a
support that starts to fall or slide wakes what rests on it while they still
touch, and the woken particles then wake their own neighbours a substep later,
so a disturbance spreads through the contact graph (island by island, one
contact layer per substep). A sleeper whose support vanishes without moving
(killed by another system) is not woken: limitation.

The rest timer (``rest_time`` column, s) restarts whenever the speed exceeds
the threshold, and when a particle is woken. Slow is not the same as at rest:
a particle on a slope just steeper than its friction angle creeps off at a tiny
acceleration and stays below ``speed`` for a while. So when the window ends,
its speed is compared with the speed it began with (``rest_speed``); if it
gained more than ``acceleration`` x ``time``, it is still accelerating and the
window starts again instead of ending in sleep.
"""

from __future__ import annotations

import math

from components.particles import Collider, Velocity
from engine.jit import njit
from engine.schema import Field, Float
from engine.system import System

__all__ = ["Sleep", "update_sleep"]


@njit
def update_sleep(v, asleep, rest_time, rest_speed, speed, time, acceleration, dt):  # pragma: no cover - compiled
    """Advance rest timers by dt; put particles at rest for `time` seconds to sleep. Returns how many sleep.

    A particle still gaining speed at more than `acceleration` (m/s^2) over its rest window is not
    at rest, only slow: its window starts again instead of ending in sleep.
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
            now = math.sqrt(v2)
            if rest_time[i] == 0.0:
                rest_speed[i] = now  # a rest window begins
            rest_time[i] += dt
            if rest_time[i] >= time:
                if now - rest_speed[i] > acceleration * rest_time[i]:
                    rest_time[i] = 0.0  # accelerating (e.g. sliding off slowly): not at rest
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
    query = (Velocity, Collider)
    after = ("terrain", "narrowphase")
    params = {
        "speed": Field(Float(gt=0.0), default=0.05, unit="m/s", doc="speed below which a particle counts as at rest"),
        "time": Field(Float(ge=0.0), default=0.5, unit="s", doc="how long it must stay at rest to fall asleep"),
        "acceleration": Field(
            Float(ge=0.0), default=0.02, unit="m/s^2",
            doc="a particle gaining speed faster than this over its rest window is not at rest",
        ),
    }

    speed: float
    time: float
    acceleration: float

    def setup(self) -> None:
        #: particles asleep after the last substep, over all matched blocks
        self.sleeping = 0

    def process(self, dt: float) -> None:
        total = 0
        for _, (vel, _) in self.matches():
            b = vel.block
            n = b.count
            total += update_sleep(b.velocity[:n], b.asleep[:n], b.rest_time[:n], b.rest_speed[:n], self.speed,
                                  self.time, self.acceleration, dt)
        self.sleeping = total
