"""Timing done the same way everywhere: warm-up excluded, median of several runs.

A benchmark number is only worth reporting when it says what it measured:

* The **first** call of anything numba-compiled pays the compile (or the cache
  load); it is timed on its own and reported as ``first_s``, with
  ``compile_s = first_s - median_s`` as the estimate of what compiling cost.
  It never enters the median.
* Then the function runs ``repeats`` times (at least 5); we report the
  **median** (robust against one slow run when another process takes the
  core), the minimum and every sample, so a reader can judge the spread.
* ``time.perf_counter`` is the clock: monotonic, the best resolution the
  platform has.

::

    t = measure(lambda: scene.step(10), repeats=5, setup=lambda: scene.reset())
    print(t.median_s, t.compile_s)

Progress goes to stderr, and only when stderr is a terminal, so logs and pipes
stay clean (:func:`say`).
"""

from __future__ import annotations

import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

__all__ = ["MIN_REPEATS", "Timing", "measure", "say", "show"]

#: The fewest timed runs any reported median is made of.
MIN_REPEATS = 5


@dataclass
class Timing:
    """What :func:`measure` found, all in seconds."""

    #: the first (warm-up) call: includes numba compilation or cache loading
    first_s: float
    #: median of the timed calls (the number to report)
    median_s: float
    #: fastest timed call
    min_s: float
    #: every timed call, in order
    samples: list[float] = field(default_factory=list)

    @property
    def compile_s(self) -> float:
        """Estimated one-off cost of the first call (compile or cache load): first minus median, >= 0."""
        return max(0.0, self.first_s - self.median_s)

    @property
    def repeats(self) -> int:
        return len(self.samples)

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["compile_s"] = self.compile_s
        d["repeats"] = self.repeats
        return d


def measure(
    fn: Callable[[], Any],
    *,
    repeats: int = MIN_REPEATS,
    setup: Callable[[], Any] | None = None,
    warmup: bool = True,
    budget_s: float | None = None,
    clock: Callable[[], float] = time.perf_counter,
) -> Timing:
    """Time ``fn()``: one warm-up call timed apart, then the median of ``repeats`` calls.

    ``setup`` runs (untimed) before every call, e.g. to rebuild the state.
    ``budget_s`` stops taking samples once that much time went into the timed
    calls, but never before :data:`MIN_REPEATS` samples: a slow reference gets
    its five runs and no more. ``clock`` is injectable for tests.
    """
    repeats = max(MIN_REPEATS, int(repeats))
    first = 0.0
    if warmup:
        if setup is not None:
            setup()
        t0 = clock()
        fn()
        first = clock() - t0
    samples: list[float] = []
    spent = 0.0
    for i in range(repeats):
        if setup is not None:
            setup()
        t0 = clock()
        fn()
        dt = clock() - t0
        samples.append(dt)
        spent += dt
        if budget_s is not None and spent > budget_s and i + 1 >= MIN_REPEATS:
            break
    med = statistics.median(samples)
    return Timing(first_s=first if warmup else med, median_s=med, min_s=min(samples), samples=samples)


_progress_shown = [False]


def say(message: str, *, end: str = "\n") -> None:
    """Progress message on stderr, only when stderr is a terminal (``end="\\r"``: overwrite it next time)."""
    stream = sys.stderr
    if stream.isatty():
        # \r\033[K: back to the line start and clear it, so a shorter message leaves no tail
        stream.write("\r\033[K" + message + end)
        stream.flush()
        _progress_shown[0] = end == "\r"


def show(message: str) -> None:
    """A result line on stdout; first clears a progress line left on the terminal."""
    if _progress_shown[0] and sys.stderr.isatty():
        sys.stderr.write("\r\033[K")
        sys.stderr.flush()
        _progress_shown[0] = False
    print(message, flush=True)
