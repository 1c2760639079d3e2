"""Looking at an input path before reading it, without the look itself raising.

``Path.exists()`` raises (instead of saying False) when the system refuses to
look the name up at all: a name longer than the file system allows, a
component that is not a folder in some cases, a permission denied on the way.
The readers of scene files, DEMs and OBJ meshes ask :func:`unreadable` first,
so every such case becomes their usual one-line error naming the file.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["exists", "unreadable"]


def exists(path: Path) -> bool:
    """``path.exists()``, False where the system refuses to look the name up."""
    try:
        return path.exists()
    except OSError:
        return False


def unreadable(path: Path, noun: str) -> str | None:
    """Why ``path`` cannot be opened as a ``noun`` ("a DEM file", "an OBJ file", ...), or None.

    The reasons: ``"<what> not found"`` (``noun`` without its article), ``"is a symbolic link
    that leads nowhere"`` (to nothing, or in a loop), ``"is a folder, not <noun>"``, ``"is not a
    regular file ..."`` (a pipe or a device: reading one could wait for ever), or ``"cannot look it
    up: <the system's reason>"``."""
    what = noun.split(" ", 1)[1] if noun.startswith(("a ", "an ")) else noun
    try:
        if not path.exists():
            if path.is_symlink():
                return f"is a symbolic link that leads nowhere (to {os.readlink(path)}: missing, or a loop)"
            return f"{what} not found"
        if path.is_dir():
            return f"is a folder, not {noun}"
        if not path.is_file():
            return f"is not a regular file (a pipe, a socket or a device), not {noun}"
    except OSError as err:
        return f"cannot look it up: {err.strerror or err}"
    return None
