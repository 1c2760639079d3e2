"""Gravity: a uniform acceleration added to every particle.

Gravity is an *acceleration* (m/s^2), the same for every particle whatever its
mass: a = g. It is never divided by mass (the original student project did,
which made heavy flakes fall slower). The acceleration is accumulated into the
block's ``acceleration`` column; :mod:`systems.integrate` turns it into motion.
"""

from __future__ import annotations

import numpy as np

from components.particles import Transform, Velocity
from engine.jit import njit, prange
from engine.schema import Field, Float, Vec
from engine.system import System

#: Fewest particles for which the parallel kernel pays for starting the threads (measured here).
PARALLEL_MIN = 500_000
#: Fixed chunks of the parallel kernel.
CHUNKS = 16


@njit
def add_acceleration(a, gx, gy, gz):  # pragma: no cover - compiled
    """a += g for every row, in place (m/s^2): one pass, no temporary (numpy's ``a += g`` allocates none
    either, but pays its broadcasting machinery; this is the same IEEE sum per element)."""
    for i in range(a.shape[0]):
        a[i, 0] += gx
        a[i, 1] += gy
        a[i, 2] += gz


@njit(parallel=True)
def add_acceleration_parallel(a, gx, gy, gz):  # pragma: no cover - compiled
    """:func:`add_acceleration` over threads (rows are independent: bit-identical)."""
    n = a.shape[0]
    for c in prange(CHUNKS):
        add_acceleration(a[c * n // CHUNKS : (c + 1) * n // CHUNKS], gx, gy, gz)


class Gravity(System):
    """Uniform gravitational acceleration (the scene's gravity unless overridden)."""

    name = "gravity"
    stage = "forces"
    unique = True
    query = (Transform, Velocity)
    params = {
        "acceleration": Field(Vec(3, Float(ge=-1e6, le=1e6)), default=None, doc="override of the scene's gravity",
                              unit="m/s^2"),
    }

    acceleration: object

    @property
    def g(self) -> np.ndarray:
        """The acceleration this system applies now, m/s^2: its own ``acceleration``, else the
        scene's gravity. Read every substep, so setting either while the scene runs takes effect in
        the next one (and the sleep system wakes the sleepers: their rest was judged under the old
        pull)."""
        return np.asarray(self.scene.gravity if self.acceleration is None else self.acceleration, dtype=np.float64)

    def process(self, dt: float) -> None:
        gx, gy, gz = (float(c) for c in self.g)
        threads = self.scene.threads
        for _, (_, vel) in self.matches():
            # a += g  (m/s^2) for every live particle; sleeping ones ignore it in integrate.
            a = vel.acceleration
            kernel = add_acceleration_parallel if threads > 1 and a.shape[0] >= PARALLEL_MIN else add_acceleration
            kernel(a, gx, gy, gz)


def acting_gravity(scene) -> np.ndarray:
    """The acceleration the scene's enabled gravity systems apply right now, m/s^2 (zero without any).

    Contact models that reason about gravity (the terrain's time of impact, the narrowphase's
    wake test) use this rather than the scene's setting, so switching gravity off is honoured.
    """
    g = np.zeros(3)
    schedule = scene.schedule
    for entry in schedule.entries:
        if isinstance(entry.system, Gravity) and schedule.is_enabled(entry):
            g += entry.system.g
    return g
