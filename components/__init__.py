"""lawine's components: the data that systems query.

Particle populations are blocks (:class:`ParticleBlock`) viewed by the column
components of the design card; see :mod:`components.particles`.
"""

from components.particles import (
    COLUMNS,
    Collider,
    Elasticity,
    IdCounter,
    Mass,
    ParticleBlock,
    Transform,
    Velocity,
)

__all__ = [
    "COLUMNS",
    "Collider",
    "Elasticity",
    "IdCounter",
    "Mass",
    "ParticleBlock",
    "Transform",
    "Velocity",
]
