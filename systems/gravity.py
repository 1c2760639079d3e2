"""Gravity: a uniform acceleration added to every particle.

Gravity is an *acceleration* (m/s^2), the same for every particle whatever its
mass: a = g. It is never divided by mass (the original student project did,
which made heavy flakes fall slower). The acceleration is accumulated into the
block's ``acceleration`` column; :mod:`systems.integrate` turns it into motion.
"""

from __future__ import annotations

from components.particles import Transform, Velocity
from engine.schema import Field, Vec
from engine.system import System


class Gravity(System):
    """Uniform gravitational acceleration (the scene's gravity unless overridden)."""

    name = "gravity"
    stage = "forces"
    query = (Transform, Velocity)
    params = {
        "acceleration": Field(Vec(3), default=None, doc="override of the scene's gravity", unit="m/s^2"),
    }

    acceleration: object

    def setup(self) -> None:
        self.g = self.scene.gravity if self.acceleration is None else self.acceleration

    def process(self, dt: float) -> None:
        g = self.g
        for _, (_, vel) in self.matches():
            # a += g  (m/s^2) for every live particle; sleeping ones ignore it in integrate.
            vel.acceleration[:] += g
