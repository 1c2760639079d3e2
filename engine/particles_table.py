"""The ``particles`` entity table: a block of particles given explicitly.

::

    [[entities]]
    name = "balls"
    [entities.particles]
    position = [[0.0, 10.0, 0.0], [1.0, 10.0, 0.0]]   # m, one row per particle
    velocity = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]     # m/s (or one row for all)
    radius = 0.1          # m, scalar or one per particle
    density = 400.0       # kg/m^3 (mass = density * 4/3 pi r^3), or give mass in kg
    restitution = 0.5     # e in [0, 1]
    friction = 0.3        # Coulomb mu >= 0
    drag = 1.0            # factor >= 0 on the drag system's coefficients (shape), scalar or per particle
    collide = true        # false: no Collider component, collision systems skip the block
    capacity = 0          # rows to reserve beyond the given particles (for an emitter adding to the block)

The entity gets a :class:`~components.ParticleBlock` and the column components
:class:`Transform`, :class:`Velocity`, :class:`Mass`, :class:`Elasticity` and,
unless ``collide = false``, :class:`Collider`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from components.particles import Collider, Elasticity, Mass, ParticleBlock, Transform, Velocity
from engine.entities import EntityBuild, entity_table
from engine.schema import COORDINATE, INVALID, VELOCITY, Array, Bool, Context, Field, Float, Int, PerParticle

if TYPE_CHECKING:
    from engine.scene import Scene

#: The default bulk density of a snow particle, kg/m^3 (dense avalanche snow, 300-500).
DEFAULT_DENSITY = 400.0

SCHEMA = {
    "position": Field(Array(3, COORDINATE), doc="particle centres, one [x, y, z] row each", unit="m"),
    "velocity": Field(
        Array(3, VELOCITY), default=None, doc="initial velocities, one row each or a single row for all", unit="m/s"
    ),
    "radius": Field(PerParticle(Float(gt=0.0, le=1e4)), default=0.1, doc="sphere radius", unit="m"),
    "mass": Field(PerParticle(Float(gt=0.0)), default=None, doc="mass (instead of density)", unit="kg"),
    "density": Field(
        PerParticle(Float(gt=0.0)), default=None, doc=f"density (default {DEFAULT_DENSITY:g})", unit="kg/m^3"
    ),
    "restitution": Field(PerParticle(Float(ge=0.0, le=1.0)), default=0.5, doc="coefficient of restitution"),
    "friction": Field(PerParticle(Float(ge=0.0)), default=0.3, doc="Coulomb friction coefficient"),
    "drag": Field(PerParticle(Float(ge=0.0, le=1e6)), default=1.0,
                  doc="factor on the drag system's coefficients (shape; 0: no drag)"),
    "collide": Field(Bool(), default=True, doc="give the block a Collider"),
    "capacity": Field(Int(ge=0, le=50_000_000), default=0, doc="extra rows reserved beyond the given particles"),
}


def sphere_mass(density: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """m = rho * 4/3 pi r^3, kg."""
    with np.errstate(over="ignore", under="ignore"):
        return density * (4.0 / 3.0) * math.pi * radius**3


#: the smallest mass a particle may have, kg (about a million water molecules: far below any flake or
#: ice crystal; below it 1/m heads for the float range, and sums of inverse masses overflow)
MIN_MASS = 1e-20
#: the largest, kg (a block of rock some 70 km on a side: beyond any boulder; above it the energies
#: m v^2 / 2 of fast particles, and their sums, head for the float range)
MAX_MASS = 1e15


def check_mass(mass: np.ndarray, ctx: Context, key: str, derived: bool = True) -> Any:
    """A mass (``derived``: from density and radius, else given) must be a finite number from
    :data:`MIN_MASS` to :data:`MAX_MASS` kg (no overflow, no underflow)."""
    mass = np.asarray(mass, dtype=np.float64)
    bad = ~(np.isfinite(mass) & (mass >= MIN_MASS) & (mass <= MAX_MASS))
    if bad.any():
        first = float(mass[bad][0])
        given = "density and radius give a mass of" if derived else "mass"
        return ctx.problem(
            key, f"{given} {first:g} kg for {int(bad.sum())} particle(s); expected a finite mass of at least "
            f"{MIN_MASS:g} kg and at most {MAX_MASS:g} kg",
        )
    return mass


def per_particle(value: np.ndarray, n: int, ctx: Context, key: str) -> Any:
    """Broadcast a scalar to n values; a list must have exactly n."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.shape != (n,):
        return ctx.problem(key, f"expected one value per particle ({n}), found {arr.shape[0]}")
    return arr


def add_block_components(build: EntityBuild, block: ParticleBlock, collide: bool) -> None:
    """Give an entity a block and the column components that view it."""
    build.components += [block, Transform(block), Velocity(block), Mass(block), Elasticity(block)]
    if collide:
        build.components.append(Collider(block))


@entity_table("particles", SCHEMA, "a block of particles given explicitly")
def build_particles(values: dict[str, Any], ctx: Context, key: str, scene: Scene, build: EntityBuild) -> None:
    if "position" not in values:
        return  # already reported
    pos = values["position"]
    n = pos.shape[0]
    vel = values["velocity"]
    if vel is None:
        vel = np.zeros((n, 3))
    elif vel.shape[0] == 1:
        vel = np.repeat(vel, n, axis=0)
    elif vel.shape[0] != n:
        ctx.problem(f"{key}.velocity", f"expected one row per particle ({n}) or a single row, found {vel.shape[0]}")
        vel = INVALID
    radius = per_particle(values["radius"], n, ctx, f"{key}.radius")
    if values["mass"] is not None and values["density"] is not None:
        ctx.problem(f"{key}.mass", "give mass or density, not both")
        mass = INVALID
    elif values["mass"] is not None:
        mass = per_particle(values["mass"], n, ctx, f"{key}.mass")
        if mass is not INVALID:
            mass = check_mass(mass, ctx, f"{key}.mass", derived=False)
    else:
        density = per_particle(
            values["density"] if values["density"] is not None else DEFAULT_DENSITY, n, ctx, f"{key}.density"
        )
        if density is INVALID or radius is INVALID:
            mass = INVALID
        else:
            mass = check_mass(sphere_mass(density, radius), ctx, f"{key}.density")
    restitution = per_particle(values["restitution"], n, ctx, f"{key}.restitution")
    friction = per_particle(values["friction"], n, ctx, f"{key}.friction")
    drag = per_particle(values["drag"], n, ctx, f"{key}.drag")
    columns = dict(position=pos, velocity=vel, radius=radius, mass=mass, restitution=restitution, friction=friction,
                   drag=drag)
    if any(v is INVALID for v in columns.values()):
        return
    block = ParticleBlock(n + values["capacity"], name=build.name, ids=scene.ids)
    block.spawn(**columns)
    add_block_components(build, block, values["collide"])
