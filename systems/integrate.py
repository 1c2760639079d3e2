"""Integration: from accumulated acceleration and drag to new velocities and positions.

Over one substep of length h, force systems have accumulated a constant
acceleration ``a`` (m/s^2) and a linear drag rate ``k = c/m`` (1/s) for each
particle. The motion dv/dt = a - k v then has a closed form, so free flight is
integrated *exactly* at any h (contacts are applied afterwards as velocity
impulses and position corrections, which makes the whole step a semi-implicit
Euler method in the sense of Macklin et al. 2019):

    k = 0:   v' = v + a h
             x' = x + v h + a h^2 / 2
    k > 0:   v' = v e^{-k h} + a G             G = (1 - e^{-k h}) / k, s
             x' = x + v G + a h^2 phi(k h)     phi(z) = (z - 1 + e^{-z}) / z^2

(the same as ``v_inf + (v - v_inf) e^{-kh}`` with the terminal velocity
``v_inf = a / k``, written without it: that form subtracts two terms of size
``a h / k`` and loses every digit when k is small, a Stokes drag on a heavy
particle.) ``G`` is computed as ``-expm1(-kh)/k`` and ``phi`` by its series
``1/2 - z/6 + z^2/24 - ...`` below z = 0.1, so both stay accurate when kh is
tiny (``phi(0) = 1/2``: the drag-free formulas). Sleeping particles and immovable ones (``inv_mass = 0``,
infinite mass) do not move: an immovable particle is a fixed obstacle that
contacts push against, and its velocity is kept zero (one made immovable while moving stops).

For the work-precision benchmarks two textbook schemes are selectable too:
``symplectic-euler`` (v' = v + (a - k v) h, x' = x + v' h) and ``euler``
(explicit: x' = x + v h, v' = v + (a - k v) h).

After integrating, ``acceleration`` and ``drag_rate`` are cleared for the next substep; what they
held goes to ``flight_accel`` and ``flight_rate`` (0 for a particle that did not move), the flight
the terrain rebuilds the substep's path from (:mod:`systems.terrain`).
"""

from __future__ import annotations

import math

from components.particles import Transform, Velocity
from engine.jit import njit, prange
from engine.schema import Choice, Field
from engine.system import System

SCHEMES = ("exact", "symplectic-euler", "euler")


def integration_scheme(scene) -> str:
    """How the scene's integrator moves a particle between contacts, one of :data:`SCHEMES`.

    An integrator says so in ``scheme``: lawine's Integrate in its parameter, a plugin in a class
    attribute. Of the enabled systems of the integrate stage, in the order they run, the first that
    says one decides; one that names a scheme the contact models do not know is refused at its key
    (switched off or not).
    A system of the stage that says none (a helper that clamps speeds, say) is not asked. Without
    any: "exact" (also for a plugin integrator that does not say: lawine's default). Read when the
    contact systems are set up: switching integrators on or off while the scene runs does not
    change it.

    The contact models build on it: with "exact" free flight, terrain and narrowphase reconstruct
    an impact's moment of touch and rebound from it, and a sleeper woken in the narrowphase falls
    from rest as the scheme would have moved it (1/2, 1 or 0 g h^2)."""
    schedule = scene.schedule
    chosen = None
    for entry in schedule.order["integrate"]:
        scheme = getattr(entry.system, "scheme", None)
        if scheme is None:
            continue
        if scheme not in SCHEMES:  # (refused switched off too: it may be switched on)
            entry.system.problem("", f"its scheme {scheme!r} is not one the contact models know: give the class "
                                 f"scheme = {' or '.join(repr(k) for k in SCHEMES)} (how it moves a free particle)")
        elif chosen is None and schedule.is_enabled(entry):
            chosen = scheme
    return chosen or "exact"


@njit(inline="always")
def phi_drag(z):  # pragma: no cover - compiled
    """phi(z) = (z - 1 + e^{-z}) / z^2 for z = k h >= 0: the position's share of a constant
    acceleration under linear drag (x' = x + v G + a h^2 phi(kh)); 1/2 at z = 0. For |z| < 0.1 by
    its series sum_n (-z)^n / (n + 2)! (ten terms: the rest is below 1e-18), else directly (a
    relative rounding error of a few 1e-15 there). (At -z: the same share of the flight run
    backwards, (e^z - 1 - z) / z^2, which the terrain rebuilds a substep's path with.)"""
    if abs(z) < 0.1:
        term = 0.5  # (-z)^0 / 2!
        total = 0.5
        for n in range(1, 10):
            term *= -z / (n + 2)
            total += term
        return total
    return (z + math.expm1(-z)) / (z * z)


@njit
def integrate_exact(x, v, a, k, asleep, inv_mass, h, fa=None, fk=None):  # pragma: no cover - compiled
    """Free flight over the substep h, exactly (see the module text); ``fa``, ``fk`` (optional) get
    each particle's flight, the acceleration and drag rate it flew with (0 for one that did not
    move)."""
    record = fa is not None and fk is not None
    n = x.shape[0]
    for i in range(n):
        if asleep[i] or inv_mass[i] == 0.0:
            if inv_mass[i] == 0.0:  # a fixed obstacle (also one made immovable while moving)
                v[i, 0] = v[i, 1] = v[i, 2] = 0.0
            a[i, 0] = a[i, 1] = a[i, 2] = 0.0
            k[i] = 0.0
            if record:
                fa[i, 0] = fa[i, 1] = fa[i, 2] = 0.0
                fk[i] = 0.0
            continue
        ki = k[i]
        if record:  # (the flight, for the terrain's path)
            fa[i, 0] = a[i, 0]
            fa[i, 1] = a[i, 1]
            fa[i, 2] = a[i, 2]
            fk[i] = ki
        if ki == 0.0:
            for d in range(3):
                x[i, d] += v[i, d] * h + 0.5 * a[i, d] * h * h
                v[i, d] += a[i, d] * h
        else:
            z = ki * h
            decay = math.exp(-z)
            growth = -math.expm1(-z) / ki  # G = (1 - e^{-kh}) / k, s
            pos = h * h * phi_drag(z)  # integral of G over the substep, s^2
            for d in range(3):
                x[i, d] += v[i, d] * growth + a[i, d] * pos
                v[i, d] = v[i, d] * decay + a[i, d] * growth
        a[i, 0] = a[i, 1] = a[i, 2] = 0.0
        k[i] = 0.0


@njit
def integrate_euler(x, v, a, k, asleep, inv_mass, h, symplectic, fa=None,
                    fk=None):  # pragma: no cover - compiled
    """A textbook scheme over the substep h (``symplectic``: symplectic Euler, else explicit);
    ``fa``, ``fk`` (optional) as for :func:`integrate_exact`."""
    record = fa is not None and fk is not None
    n = x.shape[0]
    for i in range(n):
        if record:
            moves = inv_mass[i] != 0.0 and not asleep[i]
            for d in range(3):
                fa[i, d] = a[i, d] if moves else 0.0
            fk[i] = k[i] if moves else 0.0
        if inv_mass[i] == 0.0:  # a fixed obstacle: no velocity
            v[i, 0] = v[i, 1] = v[i, 2] = 0.0
        elif not asleep[i]:
            for d in range(3):
                acc = a[i, d] - k[i] * v[i, d]
                if symplectic:
                    v[i, d] += acc * h
                    x[i, d] += v[i, d] * h
                else:
                    x[i, d] += v[i, d] * h
                    v[i, d] += acc * h
        a[i, 0] = a[i, 1] = a[i, 2] = 0.0
        k[i] = 0.0


#: Fewest particles for which the parallel kernel pays for starting the threads (measured here).
PARALLEL_MIN = 200_000
#: Fixed chunks of the parallel drivers (each chunk runs the serial kernel on its rows).
CHUNKS = 16


@njit(parallel=True)
def integrate_exact_parallel(x, v, a, k, asleep, inv_mass, h, fa=None, fk=None):  # pragma: no cover - compiled
    """:func:`integrate_exact` over threads: rows are independent, so the result is bit-identical."""
    n = x.shape[0]
    for c in prange(CHUNKS):
        lo = c * n // CHUNKS
        hi = (c + 1) * n // CHUNKS
        if fa is None or fk is None:
            integrate_exact(x[lo:hi], v[lo:hi], a[lo:hi], k[lo:hi], asleep[lo:hi], inv_mass[lo:hi], h)
        else:
            integrate_exact(x[lo:hi], v[lo:hi], a[lo:hi], k[lo:hi], asleep[lo:hi], inv_mass[lo:hi], h, fa[lo:hi],
                            fk[lo:hi])


@njit(parallel=True)
def integrate_euler_parallel(x, v, a, k, asleep, inv_mass, h, symplectic, fa=None,
                             fk=None):  # pragma: no cover - compiled
    """:func:`integrate_euler` over threads (bit-identical, as above)."""
    n = x.shape[0]
    for c in prange(CHUNKS):
        lo = c * n // CHUNKS
        hi = (c + 1) * n // CHUNKS
        if fa is None or fk is None:
            integrate_euler(x[lo:hi], v[lo:hi], a[lo:hi], k[lo:hi], asleep[lo:hi], inv_mass[lo:hi], h, symplectic)
        else:
            integrate_euler(x[lo:hi], v[lo:hi], a[lo:hi], k[lo:hi], asleep[lo:hi], inv_mass[lo:hi], h, symplectic,
                            fa[lo:hi], fk[lo:hi])


class Integrate(System):
    """Advance velocities and positions; free flight (gravity, linear drag) exactly."""

    name = "integrate"
    stage = "integrate"
    unique = True
    query = (Transform, Velocity)
    params = {
        "scheme": Field(Choice(SCHEMES), default="exact", doc="exact, symplectic-euler or euler"),
    }

    scheme: str

    def setup(self) -> None:
        self.scene.schedule.on_switch.append(self._switched)

    def reset(self) -> None:
        if self._switched in self.scene.schedule.on_switch:
            self.scene.schedule.on_switch.remove(self._switched)

    def _switched(self, entries: list) -> None:
        """Switched on or off while the scene runs: drop the accelerations and drag rates the force
        systems gathered meanwhile (this system clears them as it applies them; switched off, nothing
        does), so switching back on applies one substep's forces, not all the substeps' since."""
        if not any(e.system is self for e in entries):
            return
        for _, (_, vel) in self.matches():
            b = vel.block
            b.acceleration[: b.count] = 0.0
            b.drag_rate[: b.count] = 0.0
            b.flight_accel[: b.count] = 0.0  # (no flight while it is off: nothing moves)
            b.flight_rate[: b.count] = 0.0

    def process(self, dt: float) -> None:
        for _, (_, vel) in self.matches():
            b = vel.block
            n = b.count
            args = (b.position[:n], b.velocity[:n], b.acceleration[:n], b.drag_rate[:n], b.asleep[:n],
                    b.inv_mass[:n], dt)
            parallel = self.scene.threads > 1 and n >= PARALLEL_MIN
            flight = (b.flight_accel[:n], b.flight_rate[:n])
            if self.scheme == "exact":
                (integrate_exact_parallel if parallel else integrate_exact)(*args, *flight)
            else:
                (integrate_euler_parallel if parallel else integrate_euler)(*args, self.scheme == "symplectic-euler",
                                                                            *flight)

