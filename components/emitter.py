"""The emitter component: particles waiting to be released into a block.

An :class:`Emitter` is built by the ``emitter`` entity table
(:mod:`engine.emitter_table`). Everything about its particles -- positions,
velocities, radii, masses, restitution, friction, drag factors -- is drawn *once*, when the
scene is built, from the scene's seeded RNG, so a run is reproducible
bit for bit and the emission itself is a copy of rows. ``rate`` decides when
they appear: ``None`` means all at once (at build time), otherwise
``rate`` particles per second, paid out by :class:`systems.emitter.EmitterSystem`:
by time t exactly floor(rate t) have been released (so 0.5 particles per substep
gives one every other substep, never zero). A particle due inside a substep is released at
the substep's start and flies the whole substep: up to one substep early, so a stream's
positions lead the exact ones by up to ``v h`` (and are spaced unevenly when ``1 / rate`` is not a
whole number of substeps; a smaller dt narrows both). Placing each at its true age would need the
integration to fly it for part of the substep (its drag and the contacts' time of impact too).

``followers`` is for the renderer only: each simulated particle is drawn with
``followers`` extra flakes scattered within ``follower_jitter`` metres of it
(no physics). The emitter just carries the numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from components.particles import ParticleBlock

__all__ = ["Emitter"]


@dataclass(eq=False)
class Emitter:
    """Pending particles of one block and when to release them."""

    #: the block the particles go into
    block: ParticleBlock
    #: (count, 3) centres, m
    position: np.ndarray
    #: (count, 3) initial velocities, m/s
    velocity: np.ndarray
    #: (count,) m
    radius: np.ndarray
    #: (count,) kg
    mass: np.ndarray
    #: (count,) coefficient of restitution
    restitution: np.ndarray
    #: (count,) Coulomb friction coefficient
    friction: np.ndarray
    #: (count,) factor on the drag system's coefficients (None: 1 for every particle)
    drag: np.ndarray | None = None
    #: particles per second, or None for all at once
    rate: float | None = None
    #: "random" or "lattice"
    layout: str = "random"
    #: render-only extra flakes per particle, and how far they scatter, m (None: the interpolate
    #: system's ``jitter`` radii; a scene file's emitter table fills in 3 mean radii)
    followers: int = 0
    follower_jitter: float | None = None
    #: particles released so far
    emitted: int = 0
    #: seconds of emission so far, s: (substeps of one length so far) x (that length), plus the
    #: seconds before the length last changed; a product, not a running sum, so it does not drift
    elapsed: float = 0.0
    _before: float = field(default=0.0, repr=False)
    _substep: float = field(default=0.0, repr=False)
    _substeps: int = field(default=0, repr=False)

    @property
    def count(self) -> int:
        """Total particles this emitter releases."""
        return int(self.position.shape[0])

    @property
    def pending(self) -> int:
        """Particles not yet released."""
        return self.count - self.emitted

    @property
    def max_radius(self) -> float:
        """Largest radius among all its particles (released or not), m."""
        return float(self.radius.max()) if self.count else 0.0

    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) world corners, m, of the box holding every particle it places (spheres included)."""
        if not self.count:
            return np.zeros(3), np.zeros(3)
        r = self.max_radius
        return self.position.min(axis=0) - r, self.position.max(axis=0) + r

    def release(self, k: int) -> np.ndarray:
        """Spawn the next ``k`` pending particles into the block; return their ids."""
        k = min(int(k), self.pending)
        if k <= 0:
            return np.zeros(0, dtype=np.int64)
        rows = slice(self.emitted, self.emitted + k)
        ids = self.block.spawn(
            position=self.position[rows],
            velocity=self.velocity[rows],
            radius=self.radius[rows],
            mass=self.mass[rows],
            restitution=self.restitution[rows],
            friction=self.friction[rows],
            drag=1.0 if self.drag is None else self.drag[rows],
        )
        self.emitted += k
        return ids

    def emit(self, dt: float) -> int:
        """Release what ``rate`` owes after ``dt`` more seconds; return how many."""
        if self.pending == 0:
            return 0
        if self.rate is None:
            k = self.pending
        else:
            if dt != self._substep:  # (a new substep length: the time so far is kept as it is)
                self._before, self._substep, self._substeps = self.elapsed, dt, 0
            self._substeps += 1
            self.elapsed = self._before + self._substeps * dt
            # floor(R t) are owed by time t; the tolerance keeps the rounding of t = k h (a few ulp,
            # whatever k) from withholding one at exact boundaries (10 x 0.01 s is 0.1 s to an ulp).
            # Relative only (1e-12 R t, some thousand times rounding's reach, so a substep early only
            # when R t falls that close below a whole number): an absolute 1e-9 released a particle a
            # substep early at 1 per second and dt = 0.4999999998 s
            owed = math.floor(self.rate * self.elapsed * (1.0 + 1e-12))
            k = min(max(owed - self.emitted, 0), self.pending)
        self.release(k)
        return k
