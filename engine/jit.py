"""numba, set up once: a writable cache folder and the opt-in thread count.

``@njit(cache=True)`` makes numba's *import* of a module fail ("no locator
available") when it cannot write next to the source or into
``NUMBA_CACHE_DIR``. Importing this module before numba points
``NUMBA_CACHE_DIR`` at a folder we can write (the user's cache, else a temp
folder), and, if even that fails, turns caching off so the code still runs.

numba checks a cached function against its own source file only, not against the files of the
functions it calls and inlines: a kernel in ``systems/terrain.py`` that inlines a function of
``components/terrain.py`` would load its old machine code after only the latter changed. So the
cache goes into a subfolder named by a stamp of lawine's own sources (:func:`source_stamp`: the
path, size and modification time of every ``.py`` file of its packages): any change to any of them
starts a fresh cache (the first run compiles again), and stamps older than a week are removed.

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

import hashlib
import os
import shutil
import tempfile
import time
from pathlib import Path

__all__ = ["CACHE_ENABLED", "njit", "prange", "set_threads", "source_stamp"]


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".lawine-write-probe"
        probe.write_text("ok")
        probe.unlink()
        return True
    except OSError:
        return False


#: lawine's packages holding compiled kernels, beside this one
PACKAGES = ("engine", "components", "systems", "benchmarks")
#: a stamp folder of the cache not used for this long is removed (s)
STALE_S = 7 * 24 * 3600.0


def source_stamp(root: Path, packages: tuple[str, ...] = PACKAGES) -> str:
    """16 hex digits that change when any ``.py`` file under ``root / package`` is added, removed,
    resized or touched (sha1 of the sorted relative paths, sizes and modification times, ns)."""
    digest = hashlib.sha1()
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            try:
                st = path.stat()
            except OSError:
                continue
            digest.update(f"{path.relative_to(root).as_posix()}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return digest.hexdigest()[:16]


def _is_stamp(name: str) -> bool:
    """Whether a folder name is a :func:`source_stamp`."""
    return len(name) == 16 and all(c in "0123456789abcdef" for c in name)


def _prune(base: Path, keep: str) -> None:
    """Remove the stamp folders under ``base`` other than ``keep`` unused for :data:`STALE_S` (best effort)."""
    now = time.time()
    try:
        for entry in os.scandir(base):
            name = entry.name
            if (name != keep and _is_stamp(name) and entry.is_dir(follow_symlinks=False)
                    and now - entry.stat().st_mtime > STALE_S):
                shutil.rmtree(entry.path, ignore_errors=True)
    except OSError:
        pass


def _choose_cache_dir() -> bool:
    stamp = source_stamp(Path(__file__).resolve().parent.parent)
    given = os.environ.get("NUMBA_CACHE_DIR")
    if given and _is_stamp(Path(given).name):
        given = str(Path(given).parent)  # (a stamp folder this module chose for a parent process: its base)
    bases = ([Path(given)] if given else []) + [
        Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "lawine" / "numba",
        Path(tempfile.gettempdir()) / f"lawine-numba-{os.getuid() if hasattr(os, 'getuid') else 'user'}",
    ]
    for base in bases:
        folder = base / stamp
        if _writable(folder):
            os.environ["NUMBA_CACHE_DIR"] = str(folder)
            try:
                os.utime(folder)  # (used now: kept from pruning)
            except OSError:
                pass
            _prune(base, stamp)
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
