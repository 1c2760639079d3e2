"""Looking at an input path before reading it, without the look itself raising.

``Path.exists()`` raises (instead of saying False) when the system refuses to
look the name up at all: a name longer than the file system allows, a
component that is not a folder in some cases, a permission denied on the way.
The readers of scene files, DEMs and OBJ meshes ask :func:`unreadable` first,
so every such case becomes their usual one-line error naming the file.
"""

from __future__ import annotations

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

    The reasons: ``"<what> not found"`` (``noun`` without its article), ``"is a folder, not
    <noun>"``, or ``"cannot look it up: <the system's reason>"``."""
    what = noun.split(" ", 1)[1] if noun.startswith(("a ", "an ")) else noun
    try:
        if not path.exists():
            return f"{what} not found"
        if path.is_dir():
            return f"is a folder, not {noun}"
    except OSError as err:
        return f"cannot look it up: {err.strerror or err}"
    return None
