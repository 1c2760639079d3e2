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
    ``steps``, ``t``, ``interrupted`` (True when Ctrl-C stopped the run early)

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

__all__ = ["Recorder", "atomic_write", "write_npz"]


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], None]) -> Path:
    """Call ``write(file)`` on a temporary file beside ``path``, then rename it to ``path``."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise LawineError(f"{path}: cannot write: folder {folder} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def write_npz(path: str | Path, arrays: dict[str, Any]) -> Path:
    """Save arrays as an uncompressed .npz, atomically."""
    return atomic_write(path, lambda f: np.savez(f, **arrays))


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
