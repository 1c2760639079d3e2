"""Particle blocks: a population of particles stored as numpy columns.

One esper entity per particle costs about 50 times more per step than a numba
kernel over arrays (see DESIGN.md), so lawine's entities are *blocks*: one
entity holds a :class:`ParticleBlock`, a pool of columns with a ``capacity``
and a live ``count``. Rows ``[0, count)`` are alive; rows past ``count`` are
free space that :meth:`ParticleBlock.spawn` writes into.

The design-card components (:class:`Transform`, :class:`Velocity`,
:class:`Mass`, :class:`Elasticity`, :class:`Collider`) are thin *views* of a
block: each holds a reference to the block and exposes the live slice of the
columns it owns. A block entity that lacks a component is simply not matched
by the systems that query it (a block without :class:`Collider` is skipped by
collision), which is how "skip what a scene does not need" falls out of the
ECS query instead of a pile of flags.

Never rebind a column array from outside: views and kernels hold on to it.
Mutate in place (``block.velocity[:n] += ...``); :meth:`spawn` and
:meth:`kill` are the only structural operations, and they keep rows packed.

Units are SI throughout: metres, seconds, kilograms; y is up.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "COLUMNS",
    "VANISHED_CAP",
    "Collider",
    "Column",
    "Elasticity",
    "IdCounter",
    "Mass",
    "ParticleBlock",
    "Transform",
    "Velocity",
]


@dataclass(frozen=True)
class Column:
    """Layout of one per-particle column: dtype, trailing shape, fill value, unit."""

    dtype: Any
    shape: tuple[int, ...] = ()
    fill: float | int | bool = 0
    doc: str = ""


#: Every column a block stores. Systems may rely on all of them existing.
COLUMNS: dict[str, Column] = {
    "position": Column(np.float64, (3,), 0.0, "centre, m"),
    "velocity": Column(np.float64, (3,), 0.0, "linear velocity, m/s"),
    "acceleration": Column(
        np.float64, (3,), 0.0,
        "constant-in-step acceleration accumulated by force systems, m/s^2; "
        "cleared by integrate after each substep",
    ),
    "drag_rate": Column(
        np.float64, (), 0.0,
        "linear drag coefficient divided by mass, k = c/m, 1/s; accumulated by "
        "force systems, cleared by integrate (which integrates it exactly)",
    ),
    "flight_accel": Column(
        np.float64, (3,), 0.0,
        "the acceleration the last substep's integration flew the particle with, m/s^2 (what "
        "``acceleration`` held then; 0 for one that did not move): the terrain rebuilds its path from it",
    ),
    "flight_rate": Column(
        np.float64, (), 0.0,
        "the linear drag rate the last substep's integration flew the particle with, 1/s (what "
        "``drag_rate`` held then)",
    ),
    "prev_position": Column(np.float64, (3,), 0.0, "position at the start of the last step, m"),
    "mass": Column(np.float64, (), 1.0, "kg"),
    "inv_mass": Column(np.float64, (), 1.0, "1/kg; 0 means immovable"),
    "radius": Column(np.float64, (), 0.1, "collision sphere radius, m"),
    "restitution": Column(np.float64, (), 0.5, "coefficient of restitution e in [0, 1]"),
    "friction": Column(np.float64, (), 0.3, "Coulomb friction coefficient mu >= 0"),
    "drag": Column(
        np.float64, (), 1.0,
        "factor >= 0 on the drag system's coefficients for this particle (its shape: a flake with "
        "2 feels twice the drag of a sphere of its radius, 0 none)",
    ),
    "rest_time": Column(np.float64, (), 0.0, "seconds spent below the sleep threshold, s"),
    "rest_velocity": Column(np.float64, (3,), 0.0, "velocity when the current rest window began, m/s"),
    "asleep": Column(np.bool_, (), False, "True while the particle sleeps"),
    "id": Column(np.int64, (), -1, "stable particle id, unique within a scene"),
}


#: bytes one row of a block takes (every column)
ROW_BYTES = sum(np.dtype(col.dtype).itemsize * int(np.prod(col.shape, dtype=np.int64)) for col in COLUMNS.values())


def _read_int(path: str) -> int | None:
    """The integer a one-line file holds; None when it is missing, "max" (no limit) or not a number."""
    try:
        with open(path, encoding="ascii") as f:
            text = f.read().strip()
        return int(text)
    except (OSError, ValueError):
        return None


def available_memory() -> int | None:
    """Bytes of memory a new allocation can get without the process being killed or swapping: Linux's
    MemAvailable, or less where the process's cgroup (a container) has a limit: what is left under it
    (cgroup v2 ``memory.max`` less ``memory.current``, v1 ``memory.limit_in_bytes`` less
    ``memory.usage_in_bytes``). None where none of these can be told."""
    found: list[int] = []
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    found.append(int(line.split()[1]) * 1024)
                    break
    except (OSError, ValueError, IndexError):
        pass
    for limit_file, usage_file in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                                   ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                                    "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        limit, usage = _read_int(limit_file), _read_int(usage_file)
        if limit is not None and usage is not None and limit < 1 << 60:  # (v1 writes "no limit" as ~2^63)
            found.append(max(limit - usage, 0))
    return min(found) if found else None


#: killed particles a block remembers for the sleep system (:meth:`ParticleBlock.take_vanished`);
#: past this many it remembers only that there were more (then every sleeper is woken)
VANISHED_CAP = 65536


class IdCounter:
    """Hands out particle ids, unique across every block of a scene that shares it."""

    __slots__ = ("next",)

    def __init__(self, first: int = 0) -> None:
        self.next = int(first)

    def take(self, n: int) -> np.ndarray:
        ids = np.arange(self.next, self.next + n, dtype=np.int64)
        self.next += n
        return ids


class ParticleBlock:
    """A pool of particles: columns of ``capacity`` rows, the first ``count`` alive.

    >>> b = ParticleBlock(4)
    >>> ids = b.spawn(position=np.zeros((2, 3)), mass=np.array([1.0, 2.0]))
    >>> b.count, b.inv_mass[:2].tolist()
    (2, [1.0, 0.5])
    """

    def __init__(self, capacity: int, *, name: str = "particles", ids: IdCounter | None = None) -> None:
        if capacity < 0:
            raise ValueError(f"capacity must be >= 0, got {capacity}")
        # Filling the columns touches every page: a block larger than the memory there is would get
        # the process killed by the system part way (no error, no message), so it is refused first
        need = int(capacity) * ROW_BYTES
        free = available_memory() if need > 1 << 28 else None  # (a few hundred MB: not worth asking)
        if free is not None and need > free:
            raise MemoryError(f"{int(capacity):,} particle rows of {ROW_BYTES} bytes need {need / 1e9:.3g} GB, "
                              f"more than the {free / 1e9:.3g} GB of memory available")
        self.name = name
        self.capacity = int(capacity)
        self.count = 0
        #: counts the changes of which particle is in which row (spawn, kill, reorder): a copy or a
        #: view of the rows taken before (the broadphase's collision set) is stale once it moves on
        self.rows_version = 0
        #: where new particles get their ids (shared by all blocks of a scene)
        self.ids = ids if ids is not None else IdCounter()
        #: how many particles were killed over the block's life, by reason
        self.killed: dict[str, int] = {}
        # where the particles killed since the last take_vanished() were, and their radii (m): a
        # sleeper they supported must wake (systems.sleep); overflow: more than VANISHED_CAP
        self._vanished: list[np.ndarray] = []
        self._vanished_rows = 0
        self._vanished_overflow = False
        for column_name, col in COLUMNS.items():
            setattr(self, column_name, np.full((self.capacity, *col.shape), col.fill, dtype=col.dtype))

    # Columns are set in __init__ from COLUMNS; these annotations are for readers and type checkers.
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    drag_rate: np.ndarray
    flight_accel: np.ndarray
    flight_rate: np.ndarray
    prev_position: np.ndarray
    mass: np.ndarray
    inv_mass: np.ndarray
    radius: np.ndarray
    restitution: np.ndarray
    friction: np.ndarray
    drag: np.ndarray
    rest_time: np.ndarray
    rest_velocity: np.ndarray
    asleep: np.ndarray
    id: np.ndarray

    @property
    def free(self) -> int:
        """Rows still available for spawning."""
        return self.capacity - self.count

    def live(self, column: str) -> np.ndarray:
        """The live slice ``[0, count)`` of a column (a view, not a copy)."""
        return getattr(self, column)[: self.count]

    def spawn(self, ids: np.ndarray | None = None, **columns: np.ndarray | float) -> np.ndarray:
        """Append particles; return their ids.

        Each keyword names a column and gives per-particle values (or a scalar
        broadcast to all). The number of new particles is the length of the
        first array given (``position`` is the usual one). ``inv_mass`` is
        derived from ``mass`` unless given. Columns not given get their fill
        value. An immovable particle (``inv_mass`` 0) gets velocity zero, whatever
        was given. Raises ``ValueError`` when the block has no room.
        """
        n = _spawn_count(columns)
        if n > self.free:
            raise ValueError(f"block {self.name!r} is full: {n} requested, {self.free} free of {self.capacity}")
        unknown = set(columns) - set(COLUMNS)
        if unknown:
            raise ValueError(f"unknown particle columns: {', '.join(sorted(unknown))}")
        rows = slice(self.count, self.count + n)
        for column_name, col in COLUMNS.items():
            target = getattr(self, column_name)
            if column_name in columns:
                target[rows] = columns[column_name]
            else:
                target[rows] = col.fill
        if "inv_mass" not in columns:
            m = self.mass[rows]
            # inv_mass = 1/m; a mass of +inf means immovable (inv_mass 0).
            self.inv_mass[rows] = np.where(np.isinf(m), 0.0, 1.0 / m)
        # an immovable particle is a fixed obstacle: it has no velocity for contacts to see
        self.velocity[rows][self.inv_mass[rows] == 0.0] = 0.0
        if "prev_position" not in columns:
            self.prev_position[rows] = self.position[rows]
        self.id[rows] = self.ids.take(n) if ids is None else ids
        self.count += n
        self.rows_version += 1
        return self.id[rows].copy()

    def kill(self, mask: np.ndarray, reason: str = "killed") -> int:
        """Remove the live particles where ``mask`` is True; keep the rest packed, in order.

        Returns how many were removed. Survivors keep their ids.
        """
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (self.count,):
            raise ValueError(f"kill mask must have shape ({self.count},), got {mask.shape}")
        dead = int(mask.sum())
        if dead == 0:
            return 0
        self._remember_vanished(mask, dead)
        keep = np.flatnonzero(~mask)
        k = keep.size
        for column_name in COLUMNS:
            arr = getattr(self, column_name)
            # Fancy indexing copies the kept rows first, so the in-place write is safe.
            arr[:k] = arr[keep]
        self.count = k
        self.rows_version += 1
        self.killed[reason] = self.killed.get(reason, 0) + dead
        return dead

    def _remember_vanished(self, mask: np.ndarray, dead: int) -> None:
        """Keep (x, y, z, r) of the ``dead`` live particles where ``mask`` is True, for take_vanished."""
        if self._vanished_overflow or self._vanished_rows + dead > VANISHED_CAP:
            self._vanished, self._vanished_rows, self._vanished_overflow = [], 0, True
            return
        n = self.count
        # rows (x, y, z, r) of the killed particles
        self._vanished.append(np.concatenate([self.position[:n][mask], self.radius[:n][mask, None]], axis=1))
        self._vanished_rows += dead
        if len(self._vanished) > 64:  # many small kills and nobody taking them: keep one array
            self._vanished = [np.concatenate(self._vanished)]

    def remember_moved(self, mask: np.ndarray) -> None:
        """Remember where the live particles in ``mask`` are now, as if they vanished from there: for a
        system about to move them off their place (a merge puts its survivor at the pair's centre of
        mass), so that the sleepers they held up wake (:meth:`take_vanished`) like those of a killed one."""
        mask = np.asarray(mask, dtype=bool)
        moved = int(mask.sum())
        if moved:
            self._remember_vanished(mask, moved)

    def take_vanished(self) -> tuple[np.ndarray, bool]:
        """The particles killed since the last call, and forget them.

        Returns ``(rows, overflow)``: ``rows[k] = (x, y, z, r)`` of each killed particle (m), in the
        order they were killed; ``overflow`` is True when more than :data:`VANISHED_CAP` were
        killed since the last call (``rows`` is then empty: the caller must assume any particle may
        have lost a support).
        """
        rows = np.concatenate(self._vanished) if self._vanished else np.zeros((0, 4))
        overflow = self._vanished_overflow
        self._vanished, self._vanished_rows, self._vanished_overflow = [], 0, False
        return rows, overflow

    def reorder(self, order: np.ndarray) -> None:
        """Permute the live particles: row k gets the particle that was in row ``order[k]``.

        Every column moves together and ids go with their particles, as with :meth:`kill`.
        ``order`` must be a permutation of ``0 .. count - 1`` (``ValueError`` otherwise).
        """
        order = np.asarray(order)
        n = self.count
        if order.shape != (n,) or not np.issubdtype(order.dtype, np.integer):
            raise ValueError(f"reorder needs an integer permutation of shape ({n},), got {order.dtype} {order.shape}")
        if n and (order.min() < 0 or order.max() >= n or np.bincount(order, minlength=n).max() != 1):
            raise ValueError("reorder needs a permutation of the live rows (every row exactly once)")
        for column_name in COLUMNS:
            arr = getattr(self, column_name)
            arr[:n] = arr[order]  # fancy indexing copies first, so the in-place write is safe
        self.rows_version += 1

    def __repr__(self) -> str:
        return f"ParticleBlock({self.name!r}, count={self.count}, capacity={self.capacity})"


def _spawn_count(columns: dict[str, Any]) -> int:
    for value in columns.values():
        arr = np.asarray(value)
        if arr.ndim > 0:
            return int(arr.shape[0])
    raise ValueError("spawn needs at least one per-particle array to know how many particles to add")


class _BlockView:
    """Base of the column components: a reference to the block they view."""

    __slots__ = ("block",)

    def __init__(self, block: ParticleBlock) -> None:
        self.block = block

    @property
    def count(self) -> int:
        return self.block.count

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.block!r})"


class Transform(_BlockView):
    """Where each particle is: ``position`` (n, 3) in metres, y up."""

    __slots__ = ()

    @property
    def position(self) -> np.ndarray:
        return self.block.position[: self.block.count]

    @property
    def prev_position(self) -> np.ndarray:
        return self.block.prev_position[: self.block.count]


class Velocity(_BlockView):
    """How each particle moves: ``linear`` (n, 3) in m/s, plus the per-step ``acceleration`` accumulator."""

    __slots__ = ()

    @property
    def linear(self) -> np.ndarray:
        return self.block.velocity[: self.block.count]

    @property
    def acceleration(self) -> np.ndarray:
        return self.block.acceleration[: self.block.count]

    @property
    def drag_rate(self) -> np.ndarray:
        return self.block.drag_rate[: self.block.count]

    @property
    def drag(self) -> np.ndarray:
        """Each particle's factor on the drag system's coefficients (its shape), dimensionless."""
        return self.block.drag[: self.block.count]


class Mass(_BlockView):
    """Inertia: ``mass`` (n,) in kg and ``inv_mass`` (n,) in 1/kg (0 = immovable)."""

    __slots__ = ()

    @property
    def mass(self) -> np.ndarray:
        return self.block.mass[: self.block.count]

    @property
    def inv_mass(self) -> np.ndarray:
        return self.block.inv_mass[: self.block.count]


class Elasticity(_BlockView):
    """Contact response: ``restitution`` e in [0, 1] and Coulomb ``friction`` mu >= 0, per particle."""

    __slots__ = ()

    @property
    def restitution(self) -> np.ndarray:
        return self.block.restitution[: self.block.count]

    @property
    def friction(self) -> np.ndarray:
        return self.block.friction[: self.block.count]


class Collider(_BlockView):
    """Collision shape: a sphere of ``radius`` (n,) metres around each position."""

    __slots__ = ()

    @property
    def radius(self) -> np.ndarray:
        return self.block.radius[: self.block.count]
