"""The fixed-timestep clock: wall time in, whole physics steps out.

Glenn Fiedler's "Fix Your Timestep": the renderer runs at whatever rate the
display gives, the physics always advances by the same ``dt``. Each frame the
elapsed wall time goes into an accumulator, which pays out whole steps; what is
left over, as a fraction of ``dt``, is the interpolation ``alpha`` the renderer
uses to draw between the last two physics states.

Two guards keep a slow simulation from spiralling (each late frame owing more
steps, which makes the next frame later still):

* a frame's elapsed time is clamped to ``max_frame_time`` (0.25 s), and
* at most ``max_steps`` steps are paid per frame; the rest of the debt is dropped.

Both are counted, so the HUD can show the slowdown: simulated seconds per wall
second over the last few seconds (an exponential window of :data:`SLOWDOWN_WINDOW`,
so a hitch at start-up is forgotten). Frame times that make no sense (negative,
NaN, inf) count as zero and are counted too.

The time source is injected, so tests drive the clock without sleeping:

>>> t = [0.0]
>>> clock = FixedClock(0.01, time_source=lambda: t[0])
>>> clock.start(); t[0] = 0.035; clock.tick()
3
>>> round(clock.alpha, 6)
0.5
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

__all__ = ["SLOWDOWN_WINDOW", "FixedClock"]

#: the time constant (s of wall time) of the window :attr:`FixedClock.slowdown` averages over
SLOWDOWN_WINDOW = 2.0


class FixedClock:
    """Turns wall-clock frame times into a count of fixed steps of ``dt`` seconds."""

    __slots__ = (
        "accumulator",
        "bad_frames",
        "dt",
        "last_time",
        "max_frame_time",
        "max_steps",
        "paused",
        "recent_sim",
        "recent_wall",
        "sim_time",
        "steps_dropped",
        "steps_paid",
        "time_dropped",
        "time_source",
        "wall_time",
    )

    def __init__(
        self,
        dt: float,
        *,
        max_frame_time: float = 0.25,
        max_steps: int = 5,
        time_source: Callable[[], float] = time.perf_counter,
    ) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a finite number > 0, got {dt}")
        self.dt = dt
        self.max_frame_time = max_frame_time
        self.max_steps = max_steps
        self.time_source = time_source
        self.accumulator = 0.0   # s of wall time owed to the simulation
        self.last_time: float | None = None
        self.paused = False
        self.steps_paid = 0      # steps handed out in total
        self.steps_dropped = 0   # whole steps dropped by the per-frame cap
        self.time_dropped = 0.0  # s of wall time dropped by the clamp and the cap
        self.bad_frames = 0      # frame times that were negative, NaN or inf
        self.sim_time = 0.0      # s of simulated time paid out
        self.wall_time = 0.0     # s of (sane, unclamped) wall time seen while running
        self.recent_sim = 0.0    # the same two, each earlier second weighted down by exp(-1 / window)
        self.recent_wall = 0.0

    def start(self) -> None:
        """Start (or restart) measuring from now; the accumulator is emptied."""
        self.last_time = self.time_source()
        self.accumulator = 0.0

    def resume(self) -> None:
        """Unpause, measuring from now, the accumulator emptied: no step is owed for the time paused,
        nor one more (a step paid on resume is simulated time no wall time covers). While paused the
        renderer draws the latest state (alpha 1); from an empty accumulator the next frame draws alpha
        ~0 of the way from the state before it, so whoever interpolates makes the latest state the
        one before it too (the player copies the positions into ``prev_position``), and drawing goes
        on from the state shown while paused."""
        self.paused = False
        self.last_time = self.time_source()
        self.accumulator = 0.0

    def tick(self) -> int:
        """Read the time source and return how many steps to run for the frame since the last tick."""
        now = self.time_source()
        if self.last_time is None:
            self.last_time = now
            return 0
        elapsed = now - self.last_time
        self.last_time = now
        return self.advance(elapsed)

    def advance(self, elapsed: float) -> int:
        """Add ``elapsed`` seconds of wall time; return the whole steps now due (at most ``max_steps``)."""
        if not math.isfinite(elapsed) or elapsed < 0:
            self.bad_frames += 1
            elapsed = 0.0
        if self.paused:
            return 0
        self.wall_time += elapsed
        keep = math.exp(-elapsed / SLOWDOWN_WINDOW)  # (of the window's weight so far)
        self.recent_wall = self.recent_wall * keep + elapsed
        if elapsed > self.max_frame_time:
            self.time_dropped += elapsed - self.max_frame_time
            elapsed = self.max_frame_time
        self.accumulator += elapsed
        # A tiny tolerance so that 0.03 s at dt = 0.01 pays 3 steps despite float rounding.
        due = math.floor(self.accumulator / self.dt + 1e-9)
        self.accumulator = max(0.0, self.accumulator - due * self.dt)
        steps = min(due, self.max_steps)
        if due > steps:
            # The debt beyond the cap is forgiven, not carried: carrying it is the spiral of death.
            self.steps_dropped += due - steps
            self.time_dropped += (due - steps) * self.dt
        self.steps_paid += steps
        self.sim_time += steps * self.dt
        self.recent_sim = self.recent_sim * keep + steps * self.dt
        return steps

    @property
    def alpha(self) -> float:
        """How far the display time is between the last two physics states, in [0, 1)."""
        return min(max(self.accumulator / self.dt, 0.0), 1.0 - 1e-12)

    @property
    def slowdown(self) -> float:
        """Simulated seconds per wall second over the last few seconds (each earlier one weighted by
        exp(-1 / SLOWDOWN_WINDOW)): 1.0 is real time, 0.5 means half speed. (``sim_time / wall_time``
        is the whole run's.)"""
        return self.recent_sim / self.recent_wall if self.recent_wall > 0 else 1.0
