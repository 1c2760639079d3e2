"""numba, set up once: a writable cache folder and the opt-in thread count.

``@njit(cache=True)`` makes numba's *import* of a module fail ("no locator
available") when it cannot write next to the source or into
``NUMBA_CACHE_DIR``. Importing this module before numba points
``NUMBA_CACHE_DIR`` at a folder we can write (the user's cache, else a temp
folder), and, if even that fails, turns caching off so the code still runs.

Parallel kernels are opt-in (the scene's ``threads`` setting). The threading
layer is OpenMP with ``OMP_WAIT_POLICY=passive`` (threads sleep at the end of a
parallel loop instead of spinning), falling back to ``workqueue`` where OpenMP
(Debian's ``libgomp1``) is missing. ``NUMBA_THREADING_LAYER``, ``NUMBA_THREADING_LAYER_PRIORITY``
and ``OMP_WAIT_POLICY``, when set, win; all three only act if this module is imported before
numba is. (GNU OpenMP is not fork-safe once a parallel kernel has run: use ``spawn`` for
worker processes.)
Why, measured by ``python -m benchmarks.threading_layers`` on this 2-core machine
(dense slope, 100k particles, 2 threads): numba's ``workqueue`` layer barely
speeds up the contact sweeps (its idle workers poll with short sleeps and two
threads ran no faster than one); OpenMP's default *active* waiting is fastest
on an idle machine but collapses when another process holds a core (slower
than the serial kernels, up to twice their time in our runs: the DESIGN.md trap,
spinning threads wait for the one that is descheduled); passive OpenMP is within
a few per cent of active when idle and about as fast as serial under contention.

Hot kernels use :func:`njit` from here::

    from engine.jit import njit, prange

    @njit
    def kernel(x): ...
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["CACHE_ENABLED", "njit", "prange", "set_threads"]


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".lawine-write-probe"
        probe.write_text("ok")
        probe.unlink()
        return True
    except OSError:
        return False


def _choose_cache_dir() -> bool:
    given = os.environ.get("NUMBA_CACHE_DIR")
    if given and _writable(Path(given)):
        return True
    candidates = [
        Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "lawine" / "numba",
        Path(tempfile.gettempdir()) / f"lawine-numba-{os.getuid() if hasattr(os, 'getuid') else 'user'}",
    ]
    for folder in candidates:
        if _writable(folder):
            os.environ["NUMBA_CACHE_DIR"] = str(folder)
            return True
    return False


CACHE_ENABLED: bool = _choose_cache_dir()
#: the threading-layer variables the environment set itself (the others get lawine's defaults below)
_GIVEN = tuple(k for k in ("NUMBA_THREADING_LAYER", "NUMBA_THREADING_LAYER_PRIORITY") if k in os.environ)
# OpenMP first (passive waiting), workqueue if OpenMP cannot be loaded; see the module docstring
os.environ.setdefault("NUMBA_THREADING_LAYER", "default")
os.environ.setdefault("NUMBA_THREADING_LAYER_PRIORITY", "omp workqueue tbb")
os.environ.setdefault("OMP_WAIT_POLICY", "passive")


def _check_thread_count() -> None:
    """numba reads NUMBA_NUM_THREADS when it is imported and fails with a traceback on a bad value:
    refuse it first, in one line."""
    given = os.environ.get("NUMBA_NUM_THREADS")
    if given is None:
        return
    if not (given.strip().isdigit() and int(given) >= 1):
        from engine.errors import LawineError

        raise LawineError(f"NUMBA_NUM_THREADS={given!r}: expected a whole number >= 1 (numba's thread pool size), "
                          "or leave it unset for one thread per core")


_check_thread_count()

import numba  # noqa: E402  (must come after NUMBA_CACHE_DIR is set)

prange = numba.prange


def njit(*args, **kwargs):
    """``numba.njit`` with ``cache=True`` when a writable cache exists. Works bare or with options."""
    kwargs.setdefault("cache", CACHE_ENABLED)
    if args and callable(args[0]) and len(args) == 1 and not kwargs.get("_options_only"):
        return numba.njit(**kwargs)(args[0])
    return numba.njit(*args, **kwargs)


def set_threads(n: int) -> None:
    """Use ``n`` threads in parallel kernels (1 = serial). Clamped to what numba was started with.

    The first call starts numba's threading layer; one the environment asks for that cannot start
    (``NUMBA_THREADING_LAYER=tbb`` without TBB, a name numba does not know, a bad priority list) is
    a :class:`~engine.errors.LawineError` naming the variables, not numba's traceback."""
    try:
        numba.set_num_threads(max(1, min(int(n), numba.config.NUMBA_NUM_THREADS)))
    except ValueError as err:
        from engine.errors import LawineError

        asked = ", ".join(f"{k}={os.environ[k]!r}" for k in _GIVEN if k in os.environ)
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        check = f"; check {asked}" if asked else ""
        raise LawineError(f"{n} threads: numba's threading layer does not start ({first}){check}") from None
