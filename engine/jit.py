"""numba, set up once: a writable cache folder and the opt-in thread count.

``@njit(cache=True)`` makes numba's *import* of a module fail ("no locator
available") when it cannot write next to the source or into
``NUMBA_CACHE_DIR``. Importing this module before numba points
``NUMBA_CACHE_DIR`` at a folder we can write (the user's cache, else a temp
folder), and, if even that fails, turns caching off so the code still runs.

Parallel kernels are opt-in (the scene's ``threads`` setting). The threading
layer is ``workqueue``: OpenMP collapses on this 2-core machine when another
process holds a core (DESIGN.md).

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
os.environ.setdefault("NUMBA_THREADING_LAYER", "workqueue")

import numba  # noqa: E402  (must come after NUMBA_CACHE_DIR is set)

prange = numba.prange


def njit(*args, **kwargs):
    """``numba.njit`` with ``cache=True`` when a writable cache exists. Works bare or with options."""
    kwargs.setdefault("cache", CACHE_ENABLED)
    if args and callable(args[0]) and len(args) == 1 and not kwargs.get("_options_only"):
        return numba.njit(**kwargs)(args[0])
    return numba.njit(*args, **kwargs)


def set_threads(n: int) -> None:
    """Use ``n`` threads in parallel kernels (1 = serial). Clamped to what numba was started with."""
    numba.set_num_threads(max(1, min(int(n), numba.config.NUMBA_NUM_THREADS)))
