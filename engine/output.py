"""Writing results: time series recorded during a run, saved atomically as .npz.

A headless run writes one ``.npz`` file (``numpy.load`` reads it) with

final state (one row per live particle, concatenated over blocks)
    ``position`` (n, 3) m, ``velocity`` (n, 3) m/s, ``radius`` (n,) m,
    ``mass`` (n,) kg, ``id`` (n,), ``asleep`` (n,), ``block`` (n,)
time series (one row per recorded step)
    ``series_t`` (k,) s, ``series_kinetic`` (k,) J, ``series_potential`` (k,) J,
    ``series_momentum`` (k, 3) kg m/s, ``series_count`` (k,),
    ``series_system_ms`` (k, s) ms per fixed system in that step, with the
    system names in ``system_names`` (s,)
metadata
    ``scene`` (the scene's name), ``scene_file``, ``seed``, ``dt``, ``substeps``,
    ``steps``, ``t``, ``interrupted`` (True when Ctrl-C stopped the run early), ``failed`` (the
    error line when an error stopped it early, the guard's or a system's; "" when none),
    ``failed_step`` (the step that failed, 0 when none: the state written is as that step left
    it, its systems before the failure having run; ``t`` is the time before it),
    ``killed_reasons`` (r,) and ``killed_counts`` (r,): the particles removed during the run by
    reason ("left terrain": off the terrain's extent; "merged"; a plugin's own)

"Atomically" means the file appears complete or not at all: it is written to a
temporary file in the same folder and renamed over the target, so a crash or
Ctrl-C never leaves half a file behind.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np

from engine.errors import LawineError

__all__ = ["Recorder", "atomic_write", "atomic_write_all", "atomic_write_bytes", "check_writable",
           "check_writable_file", "check_writable_folder", "make_folder", "make_folder_for", "remove_made_folders",
           "write_npz"]


def _stage(path: Path, write: Callable[[IO[bytes]], None]) -> str:
    """Call ``write(file)`` on a new temporary file beside ``path`` (given the mode a plain open()
    would, flushed to disk) and return its name; on failure it is removed, and an OSError is one
    error line naming ``path``."""
    folder = path.parent if str(path.parent) else Path(".")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    except OSError as err:
        raise LawineError(f"{path}: cannot write: {err.strerror or err}") from None
    try:
        # mkstemp makes the file private (0600); give it the mode a plain open() would (umask applied)
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
    except BaseException as err:
        _discard(tmp)
        if isinstance(err, OSError):
            raise LawineError(f"{path}: cannot write: {err.strerror or err}") from None
        raise
    return tmp


def _discard(tmp: str) -> None:
    """Remove a staged temporary file (gone already when it was renamed into place)."""
    try:
        os.unlink(tmp)
    except FileNotFoundError:
        pass


def _put_in_place(tmp: str, path: Path) -> None:
    """Rename a staged file over ``path``; an OSError is one error line naming ``path``."""
    try:
        os.replace(tmp, path)
    except OSError as err:
        raise LawineError(f"{path}: cannot write: {err.strerror or err}") from None


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], None]) -> Path:
    """Call ``write(file)`` on a temporary file beside ``path``, then rename it to ``path``."""
    path = Path(path)
    check_writable(path)
    tmp = _stage(path, write)
    try:
        _put_in_place(tmp, path)
    except BaseException:
        _discard(tmp)
        raise
    return path


def atomic_write_all(files: dict[Path, bytes], remove: tuple[Path, ...] = ()) -> list[Path]:
    """Write a set of files that belong together (``{path: contents}``): every one to a temporary
    file beside it first, and only when all are complete, rename them into place one after the
    other. A failure while writing (a path that cannot be written, a full disk) leaves every target
    as it was: no mix of old and new files. (The renames themselves are not one atomic step: should
    one fail, which a writable folder all but rules out, the files renamed before it are new.)

    ``remove``: files of an earlier set that this one has not (a picture not drawn this time), removed
    after the renames, so that the folder holds the new set and nothing stale; one that is not there
    is no error, and a folder of that name is left alone."""
    for path in files:
        check_writable(path)
    staged: list[tuple[str, Path]] = []
    try:
        for path, data in files.items():
            staged.append((_stage(path, lambda f, data=data: f.write(data)), path))
        for tmp, path in staged:
            _put_in_place(tmp, path)
    except BaseException:
        for tmp, _ in staged:
            _discard(tmp)
        raise
    for path in remove:
        if path.is_dir() and not path.is_symlink():
            continue
        try:
            path.unlink()
        except FileNotFoundError:
            pass
        except OSError as err:
            raise LawineError(f"{path}: cannot remove (left from an earlier run): {err.strerror or err}") from None
    return list(files)


def make_folder_for(path: Path) -> list[Path]:
    """Create the folder ``path`` goes in (and those above it) if it is missing; returns the folders
    made, deepest first (for :func:`remove_made_folders` should the write then fail)."""
    check_writable_folder(path.parent)  # (a file where a folder should be: said so, not "File exists")
    return make_folder(path.parent, f"{path}: cannot write")


def make_folder(folder: Path, refusal: str) -> list[Path]:
    """Create ``folder`` and the missing ones above it; returns those made, deepest first. An OSError
    becomes a LawineError ``"<refusal>: <reason>"``."""
    missing = []
    place = Path(folder)
    while not place.exists() and place != place.parent:
        missing.append(place)
        place = place.parent
    try:
        Path(folder).mkdir(parents=True, exist_ok=True)
    except OSError as err:
        remove_made_folders(missing)
        raise LawineError(f"{refusal}: {err.strerror or err}") from None
    return missing


def remove_made_folders(folders: list[Path]) -> None:
    """Remove the folders a write made (deepest first) that are still empty: a write that failed
    leaves no trace, not even an empty folder."""
    for folder in folders:
        try:
            folder.rmdir()
        except OSError:
            return  # (not empty, or gone: the ones above it hold it)


def atomic_write_bytes(path: str | Path, data: bytes, *, make_folder: bool = False) -> Path:
    """Write ``data`` to ``path`` atomically; with ``make_folder``, create the folder first."""
    return _write_in_folder(Path(path), lambda f: f.write(data), make_folder)


def _write_in_folder(path: Path, write: Callable[[IO[bytes]], None], make_folder: bool) -> Path:
    """:func:`atomic_write`, with ``make_folder`` first making the folder it goes in, and removing the
    folders it made again should the write fail."""
    made = make_folder_for(path) if make_folder else []
    try:
        return atomic_write(path, write)
    except BaseException:
        remove_made_folders(made)
        raise


def check_writable(path: str | Path) -> None:
    """Refuse, before any work is done, an output path that cannot be written as a file."""
    path = Path(path)
    try:
        _check_writable(path)
    except OSError as err:  # the system will not even look the name up (too long, ...)
        raise LawineError(f"{path}: cannot write: {err.strerror or err}") from None


def _check_writable(path: Path) -> None:
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise LawineError(f"{path}: cannot write: folder {folder} does not exist")
    if path.is_dir():
        raise LawineError(f"{path}: cannot write: is a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise LawineError(f"{path}: cannot write: folder {folder} is not writable")
    # os.access says yes to root everywhere (and knows nothing of read-only or special file systems):
    # make and drop a file there, as the write will
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as err:
        raise LawineError(f"{path}: cannot write: {err.strerror or err}") from None


def check_writable_folder(folder: str | Path, what: str = "files", files_to_come: tuple[Path, ...] = ()) -> None:
    """Refuse an output folder that exists as a file or cannot be created or written; the message
    says "cannot write ``what``". ``files_to_come``: files the command will write first (``--out``),
    which the folder must not be, nor lie inside."""
    folder = Path(folder)
    try:
        _check_writable_folder(folder, what, files_to_come)
    except (OSError, RuntimeError) as err:  # (RuntimeError: a symbolic link loop, on Python 3.11)
        raise LawineError(f"{folder}: cannot write {what}: {getattr(err, 'strerror', None) or err}") from None


def _check_writable_folder(folder: Path, what: str, files_to_come: tuple[Path, ...] = ()) -> None:
    coming = {os.path.realpath(f) for f in files_to_come}
    for place in (folder, *folder.parents):
        if place.is_symlink() and not place.exists():
            raise LawineError(f"{folder}: cannot write {what}: {place} is a symbolic link to nothing "
                              f"({os.readlink(place)})")
        if os.path.realpath(place) in coming:
            raise LawineError(f"{folder}: cannot write {what}: {place} is the file --out writes")
        if place.exists():
            break
    if folder.exists() and not folder.is_dir():
        raise LawineError(f"{folder}: cannot write {what}: exists and is not a folder")
    parent = folder
    new: list[str] = []  # the folders to be made, deepest first
    while not parent.exists():
        new.append(parent.name)
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise LawineError(f"{folder}: cannot write {what}: {parent} is not a writable folder")
    # a name to be made that is too long for the file system: found now, not when the run is over (the
    # system says ENAMETOOLONG only for names it looks up, and it stops at the first folder missing)
    longest = _name_max(parent)
    for name in new:
        size = len(os.fsencode(name))
        if size > longest:
            raise LawineError(f"{folder}: cannot write {what}: File name too long ({size} bytes, more than the "
                              f"{longest} a name may have in {parent})")
    # os.access says yes to root everywhere (and knows nothing of read-only or special file systems such as
    # /sys): where folders are to be made, make and remove one there, as the write will (an existing folder
    # is probed with a real file by check_writable, for each file to come, naming that file)
    if new:
        try:
            os.rmdir(tempfile.mkdtemp(prefix=".lawine-", suffix=".probe", dir=parent))
        except OSError as err:
            raise LawineError(f"{folder}: cannot write {what}: {parent}: {err.strerror or err}") from None


def _name_max(folder: Path) -> int:
    """The longest name, in bytes, the file system of ``folder`` takes (255 where it does not say)."""
    try:
        return int(os.pathconf(folder, "PC_NAME_MAX"))
    except (OSError, ValueError, AttributeError):  # (AttributeError: no os.pathconf, as on Windows)
        return 255


def write_npz(path: str | Path, arrays: dict[str, Any], *, make_folder: bool = False) -> Path:
    """Save arrays as an uncompressed .npz, atomically; with ``make_folder``, create the folder first."""
    return _write_in_folder(Path(path), lambda f: np.savez(f, **arrays), make_folder)


def check_writable_file(path: str | Path, what: str) -> None:
    """Refuse, before any work is done, a file to be written whose folder may still be missing (it is
    made when the file is written: :func:`write_npz` with ``make_folder``): a missing folder must be
    one that can be made, an existing one writable."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    try:
        there = folder.is_dir()
    except OSError as err:  # the system will not even look the name up (too long, ...)
        raise LawineError(f"{path}: cannot write: {err.strerror or err}") from None
    if there:
        check_writable(path)
        return
    try:
        check_writable_folder(folder, what)
    except LawineError as err:  # (said of the file asked for: the folder is only on its way)
        message, said = str(err), f"{folder}: cannot write {what}: "
        raise LawineError(f"{path}: cannot write: {message.removeprefix(said)}") from None


class Recorder:
    """Collects the per-step time series of a scene (energy, momentum, count, ms per system)."""

    def __init__(self, scene: Any) -> None:
        self.scene = scene
        self.names = [e.name for e in scene.schedule.fixed]
        self.t: list[float] = []
        self.kinetic: list[float] = []
        self.potential: list[float] = []
        self.momentum: list[np.ndarray] = []
        self.count: list[int] = []
        self.system_ms: list[list[float]] = []

    def record(self) -> None:
        s = self.scene
        k, u = s.energy()
        self.t.append(s.time)
        self.kinetic.append(k)
        self.potential.append(u)
        self.momentum.append(s.momentum())
        self.count.append(s.particle_count)
        ms = s.schedule.step_ms()
        self.system_ms.append([ms[n] for n in self.names])

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "series_t": np.asarray(self.t, dtype=np.float64),
            "series_kinetic": np.asarray(self.kinetic, dtype=np.float64),
            "series_potential": np.asarray(self.potential, dtype=np.float64),
            "series_momentum": np.asarray(self.momentum, dtype=np.float64).reshape(-1, 3),
            "series_count": np.asarray(self.count, dtype=np.int64),
            "series_system_ms": np.asarray(self.system_ms, dtype=np.float64).reshape(len(self.t), len(self.names)),
            "system_names": np.asarray(self.names, dtype=str),
        }
