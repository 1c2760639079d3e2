"""Emission: releasing each emitter's pending particles at its rate.

Runs first in every substep (stage ``spawn``). An :class:`~components.emitter.Emitter`
with ``rate`` R particles per second has released exactly ``floor(R T)``
particles (up to ``count``) by time T, whatever the substep. Particles and
their properties were drawn when the scene was built (:mod:`engine.emitter_table`),
so emission is a copy of rows into the block (no Python loop per particle) and
runs are reproducible.

Emitters with no rate released everything at build time; the system has no
work once every emitter is empty, and the schedule then skips it.
"""

from __future__ import annotations

from components.emitter import Emitter
from engine.system import System


class EmitterSystem(System):
    """Release emitters' pending particles at their rate (particles per second)."""

    name = "emitter"
    stage = "spawn"
    unique = True
    query = (Emitter,)

    def has_work(self) -> bool:
        return any(em.pending > 0 for _, (em,) in self.matches())

    def process(self, dt: float) -> None:
        for _, (em,) in self.matches():
            em.emit(dt)
