"""The guard: NaN and inf are caught in the step they appear, with the system that made them.

A non-finite number in a particle's state spreads: one NaN position becomes a
NaN pair distance, a NaN impulse, and a few steps later the whole pile is NaN
and nothing says where it started. The guard checks every particle block's
``position``, ``velocity``, ``acceleration`` and ``drag_rate`` columns, the ``mass``,
``inv_mass`` and ``radius`` they are computed with (a mass must be positive, +inf for an
immovable particle; an inverse mass and a radius finite), and the coefficients the contacts
and drag read (``restitution``, ``friction``, ``drag``: a NaN there gives no NaN state, only
wrong physics, so it is caught where it is written), and stops the run with
:class:`engine.errors.NonFiniteStateError` naming

* the system that produced it (with ``every_system = true``, the default, the
  check runs after *each* fixed-stage system through the schedule's
  ``after_system`` hook, so the first system whose output is non-finite is
  blamed, not the one that tripped over it later),
* the step and simulated time,
* the block and how many of its particles (and the first few ids).

With ``every_system = false`` it checks once per substep in the ``post`` stage
(cheaper; the message then names the stage, not the system). ``action =
"kill"`` removes the offending particles instead (counted in
``block.killed["non-finite"]``) and records each event in :attr:`Guard.events`.

Cost: one pass over 16 floats per particle per check.
"""

from __future__ import annotations

import math
import time

import numpy as np

from components.particles import ParticleBlock
from engine.errors import NonFiniteStateError
from engine.jit import njit
from engine.schedule import SystemEntry
from engine.schema import Bool, Choice, Field
from engine.system import FIXED_STAGES, System

CHECKED = ("position", "velocity", "acceleration", "drag_rate", "mass", "inv_mass", "radius", "restitution",
           "friction", "drag")


@njit
def count_nonfinite(x, v, a, k, m, w, r, e, mu, f):  # pragma: no cover - compiled
    """How many rows have a non-finite value in any of the columns, or a mass that is not positive
    (NaN, or <= 0: +inf, an immovable particle's, passes)."""
    bad = 0
    for i in range(x.shape[0]):
        s = (x[i, 0] + x[i, 1] + x[i, 2] + v[i, 0] + v[i, 1] + v[i, 2] + a[i, 0] + a[i, 1] + a[i, 2] + k[i]
             + w[i] + r[i] + e[i] + mu[i] + f[i])
        # a sum of finite numbers can overflow to inf; only then look closer
        if not math.isfinite(s) or not m[i] > 0.0:
            ok = (math.isfinite(k[i]) and math.isfinite(w[i]) and math.isfinite(r[i]) and math.isfinite(e[i])
                  and math.isfinite(mu[i]) and math.isfinite(f[i]) and m[i] > 0.0)
            for d in range(3):
                ok = ok and math.isfinite(x[i, d]) and math.isfinite(v[i, d]) and math.isfinite(a[i, d])
            if not ok:
                bad += 1
    return bad


def _bad_rows(block: ParticleBlock, column: str) -> np.ndarray:
    """Bool per live particle: its value in ``column`` is broken (see :func:`count_nonfinite`)."""
    values = getattr(block, column)[: block.count]
    if column == "mass":
        return ~(values > 0.0)
    ok = np.isfinite(values)
    return ~ok.all(axis=1) if ok.ndim == 2 else ~ok


def nonfinite_mask(block: ParticleBlock) -> np.ndarray:
    mask = np.zeros(block.count, dtype=np.bool_)
    for column in CHECKED:
        mask |= _bad_rows(block, column)
    return mask


class Guard(System):
    """Stop on NaN/inf in particle state, naming the system, step and particle count."""

    name = "guard"
    stage = "post"
    unique = True
    query = (ParticleBlock,)
    params = {
        "every_system": Field(Bool(), default=True, doc="check after every fixed system (names the culprit)"),
        "action": Field(Choice(("raise", "kill")), default="raise", doc="raise NonFiniteStateError or kill them"),
    }

    every_system: bool
    action: str

    def setup(self) -> None:
        #: (system name, block name, count) of each event when action = "kill"
        self.events: list[tuple[str, str, int]] = []
        self._entry: SystemEntry | None = None
        if self.every_system:
            self.scene.schedule.after_system.append(self._after)
            self._entry = self.scene.schedule.by_name.get(self.instance_name)

    def reset(self) -> None:
        hooks = self.scene.schedule.after_system
        if self._after in hooks:
            hooks.remove(self._after)

    def _after(self, entry: SystemEntry) -> None:
        own = self._entry
        if entry.stage not in FIXED_STAGES or own is None or not self.scene.schedule.is_enabled(own):
            return
        t0 = time.perf_counter_ns()
        self.check(f"system {entry.name!r} (stage {entry.stage})")
        ms = (time.perf_counter_ns() - t0) * 1e-6
        own.last_ms += ms
        own.total_ms += ms

    def process(self, dt: float) -> None:
        if not self.every_system:
            self.check("the fixed stages")

    def check(self, culprit: str) -> None:
        """Check every block; raise (or kill) on the first one with non-finite rows."""
        for _, (block,) in self.scene.components(ParticleBlock):
            n = block.count
            if n == 0:
                continue
            bad = count_nonfinite(block.position[:n], block.velocity[:n], block.acceleration[:n],
                                  block.drag_rate[:n], block.mass[:n], block.inv_mass[:n], block.radius[:n],
                                  block.restitution[:n], block.friction[:n], block.drag[:n])
            if bad == 0:
                continue
            mask = nonfinite_mask(block)
            if self.action == "kill":
                block.kill(mask, "non-finite")
                self.events.append((culprit, block.name, bad))
                continue
            columns = [c for c in CHECKED if _bad_rows(block, c)[mask].any()]
            ids = block.id[:n][mask][:5].tolist()
            raise NonFiniteStateError(
                f"non-finite state after {culprit} in step {self.scene.steps + 1} (t = {self.scene.time:.6g} s): "
                f"{bad} of {n} particles of block {block.name!r} have NaN or inf in {', '.join(columns)} "
                f"(first ids: {', '.join(map(str, ids))})"
            )
