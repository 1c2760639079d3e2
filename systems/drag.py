"""Air drag: linear and quadratic drag forces, integrated so they are stable at any dt.

Drag is a *force* (N), so it is divided by each particle's mass. Relative to
the air velocity ``w`` (``wind``, m/s), with ``u = v - w``:

    linear     F1 = -c1 u            c1 = ``linear`` (N s/m), or Stokes 6 pi mu_air r from ``viscosity``
    quadratic  F2 = -c2 |u| u        c2 = ``quadratic`` (kg/m), or 1/2 rho_air Cd pi r^2 from ``cd``

both times the particle's own ``drag`` factor f (a column, default 1, set per
particle by the ``particles`` and ``emitter`` tables): the coefficients are per
particle, ``f (linear + 6 pi mu_air r)`` and ``f (quadratic + 1/2 rho_air Cd pi r^2)``,
so flakes of one radius but another shape (a flat flake: f > 1) or a particle
the air does not move (f = 0) share one scene.

How it is integrated
--------------------
*Linear drag alone* becomes a linear drag rate ``k1 = c1/m`` (1/s) added to the
block's ``drag_rate`` column, plus the acceleration ``k1 w`` that makes the air
the rest frame; :mod:`systems.integrate` then solves ``dv/dt = a - k1 v``
exactly over the substep h, so free flight with linear drag follows the closed
form to rounding at any dt.

*With quadratic drag* the whole substep is taken implicitly (backward Euler on
the drag, with the acceleration ``a`` accumulated so far, i.e. gravity):

    u' = (u + a h) / (1 + k1 h + (c2/m) h |u'|)

whose speed ``s = |u'|`` solves ``(c2/m) h s^2 + (1 + k1 h) s = |u + a h|``, so
``s = 2 |u + a h| / ((1 + k1 h) + sqrt((1 + k1 h)^2 + 4 (c2/m) h |u + a h|))``.
Drag replaces the accumulated acceleration by ``a' = (u' + w - v) / h``, the constant
acceleration that takes v to ``u' + w`` over the substep: integrate's ``v += a' h`` lands on
``u' + w`` and its ``x += v h + a' h^2 / 2`` moves the particle by the mean of the old and new
velocities, so a particle at terminal speed falls exactly ``v_t h`` per substep. (Setting the
velocity instead and leaving ``a`` to integrate would make the position lag ``a h / 2`` behind
the velocity: a flake at terminal speed would fall ``g h / 2`` too slowly.) Backward Euler
never steps past the equilibrium (no overshoot of terminal velocity, no sign flip) at any h,
and its fixed point
is exact: ``g = k1 v + (c2/m) v^2``, so with quadratic drag alone
``v_t = sqrt(m g / c2) = sqrt(2 m g / (rho Cd A))`` whatever dt. It is first
order in h on the way there (``v = v_t tanh(g t / v_t)`` from rest, error O(h)).
Because it uses the acceleration accumulated so far, drag runs after gravity
(and after any other force system) in the ``forces`` stage.

*The midpoint rule* (``method = "midpoint"``): second order instead. Over the substep the
relative velocity obeys ``u' = a - lambda(|u|) u`` with the drag rate ``lambda(s) = k1 + (c2/m) s``
(1/s). Held at a fixed rate, that is linear and solved exactly:

    u(t) = u e^(-lambda t) + a (1 - e^(-lambda t)) / lambda

The rule holds the rate at its value half way, ``lambda(s)`` with ``s = |u(h/2)|`` from the same
formula (one scalar equation for s, solved by Newton's method inside the bracket
``0 <= s <= |u| + |a| h/2``, starting from backward Euler's half-way speed), and takes u(h) with it:
the exponential midpoint rule, error O(h^2) (v and x, from rest to ``v_t tanh(g t / v_t)`` and on a
3-d throw against a fine Runge-Kutta reference: tests/physics/test_drag.py). Its properties at any h:
u(h) is a weighted mean of u and ``a / lambda`` with positive weights (no sign flip, bounded); the
terminal velocity is its fixed point exactly (at ``u = v_t`` the half-way speed is ``v_t``); and its
speed is clamped to ``max(|u|, v_t)`` (``k1 v_t + (c2/m) v_t^2 = |a|``), a bound the exact solution
keeps (``d|u|/dt <= |a| - lambda(|u|) |u|``), so it never passes the terminal speed from below, which
the unclamped rule does once h is long against ``v_t / g``. (Moving against the pull at a substep
several times ``v_t / g``, the half-way equation can have several roots; the one Newton's
method finds from backward Euler's start is taken, so there the result is not smooth in dt, though
within the bound. From far above
the terminal speed at such an h, the rate held at the half-way speed is too high for the substep's
end: the speed can dip under ``v_t`` in that first substep, and is back at it in the next, where
backward Euler never passes it; at 45 v_t and a substep of 300 v_t / g: tested.) The acceleration
handed to integrate is ``(u(h) + w - v) / h`` as above: the position moves by the mean of the two
velocities, second order too. It costs a few exponentials per particle and substep more than
backward Euler (``python -m benchmarks.accuracy`` compares the two: ``lawine bench accuracy``).

Sleeping particles are skipped (integrate does not move them anyway).
"""

from __future__ import annotations

import math

import numpy as np

from components.particles import Mass, Velocity
from engine.jit import njit, prange
from engine.schema import VELOCITY, Choice, Field, Float, Vec
from engine.system import System


@njit(inline="always")
def _relax(ux, uy, uz, ax, ay, az, lam, tau):  # pragma: no cover - compiled
    """u(tau) of ``u' = a - lam u`` from u (rate ``lam`` >= 0, 1/s, held fixed): ``u e^(-lam tau) +
    a (1 - e^(-lam tau)) / lam``, and ``W = (1 - e^(-lam tau)) / lam`` (s; tau as lam -> 0). Returns
    (u(tau), E = e^(-lam tau), W)."""
    x = lam * tau
    e = math.exp(-x)
    w = -math.expm1(-x) / lam if x > 1e-12 else tau
    return ux * e + ax * w, uy * e + ay * w, uz * e + az * w, e, w


@njit(inline="always")
def _midpoint_step(ux, uy, uz, ax, ay, az, k1, q, h):  # pragma: no cover - compiled
    """One substep of ``u' = a - (k1 + q |u|) u`` by the exponential midpoint rule (see the module
    docstring): the rate frozen at the speed the same rule gives half way, ``s = |u(h/2)|`` (a scalar
    equation, solved by Newton's method inside a bracket), then u(h) with that rate; its speed at most
    ``max(|u|, v_t)``, as the exact solution's. Returns u(h)."""
    tau = 0.5 * h
    u0 = math.sqrt(ux * ux + uy * uy + uz * uz)
    amag = math.sqrt(ax * ax + ay * ay + az * az)
    lo, hi = 0.0, u0 + amag * tau  # |u(h/2)| <= |u| + |a| h/2 for any rate >= 0: the root lies in [0, hi]
    # start from backward Euler's speed half way: s (1 + k1 tau + q tau s) = |u + a tau|
    px, py, pz = ux + ax * tau, uy + ay * tau, uz + az * tau
    w0 = math.sqrt(px * px + py * py + pz * pz)
    b = 1.0 + k1 * tau
    s = 2.0 * w0 / (b + math.sqrt(b * b + 4.0 * q * tau * w0))
    for _ in range(60):
        lam = k1 + q * s
        mx, my, mz, e, w = _relax(ux, uy, uz, ax, ay, az, lam, tau)
        m = math.sqrt(mx * mx + my * my + mz * mz)
        f = m - s  # F(s) = |u(h/2; s)| - s: positive below the root
        if f > 0.0:
            lo = s
        else:
            hi = s
        # F'(s) = q (u_half . du_half/dlam) / |u_half| - 1, du_half/dlam = -tau u E + a dW/dlam
        dw = (tau * e - w) / lam if lam * tau > 1e-6 else -0.5 * tau * tau
        dx, dy, dz = -tau * ux * e + ax * dw, -tau * uy * e + ay * dw, -tau * uz * e + az * dw
        slope = (q * (mx * dx + my * dy + mz * dz) / m if m > 0.0 else 0.0) - 1.0
        if f == 0.0:
            break  # (the root itself)
        nxt = s - f / slope if slope < 0.0 else -1.0
        if not (lo <= nxt <= hi):
            nxt = 0.5 * (lo + hi)  # (Newton left the bracket: bisect)
        if abs(nxt - s) <= 1e-15 * max(s, 1e-300) or hi - lo <= 1e-15 * hi:
            s = nxt
            break
        s = nxt
    vx, vy, vz, _, _ = _relax(ux, uy, uz, ax, ay, az, k1 + q * s, h)
    # the exact speed never passes the terminal speed v_t (k1 v_t + q v_t^2 = |a|) from below, and
    # never grows from above it: |u(h)| <= max(|u|, v_t)
    vt = 2.0 * amag / (k1 + math.sqrt(k1 * k1 + 4.0 * q * amag)) if amag > 0.0 else 0.0
    bound = max(u0, vt)
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    if speed > bound:
        scale = bound / speed
        vx *= scale
        vy *= scale
        vz *= scale
    return vx, vy, vz


@njit
def apply_drag(v, a, k, mass, radius, factor, asleep, c1, visc, c2, cd_half_rho_pi, wx, wy, wz,
               h, midpoint=False):  # pragma: no cover - compiled
    """Linear drag into ``k`` and ``a`` (exact in integrate); quadratic as a backward-Euler velocity update
    (``midpoint``: the exponential midpoint rule, :func:`_midpoint_step`). ``factor``: each particle's
    ``drag`` column, times both coefficients."""
    for i in range(v.shape[0]):
        if asleep[i]:
            continue
        m = mass[i]
        if not (m > 0.0) or math.isinf(m):
            continue  # immovable
        r = radius[i]
        f = factor[i]
        lin = f * (c1 + 6.0 * math.pi * visc * r) / m  # k1, 1/s
        quad = f * (c2 + cd_half_rho_pi * r * r) / m  # c2/m, 1/m
        if quad > 0.0 and h > 0.0 and midpoint:
            ex, ey, ez = _midpoint_step(v[i, 0] - wx, v[i, 1] - wy, v[i, 2] - wz, a[i, 0], a[i, 1], a[i, 2],
                                        lin, quad, h)
            a[i, 0] = (ex + wx - v[i, 0]) / h
            a[i, 1] = (ey + wy - v[i, 1]) / h
            a[i, 2] = (ez + wz - v[i, 2]) / h
        elif quad > 0.0 and h > 0.0:
            # backward Euler over the substep: u' (1 + k1 h + quad h |u'|) = u + a h
            px = v[i, 0] - wx + a[i, 0] * h
            py = v[i, 1] - wy + a[i, 1] * h
            pz = v[i, 2] - wz + a[i, 2] * h
            w = math.sqrt(px * px + py * py + pz * pz)
            b = 1.0 + lin * h
            s = 2.0 * w / (b + math.sqrt(b * b + 4.0 * quad * h * w))  # stable form of the root, m/s
            scale = 1.0 / (b + quad * h * s)
            # the substep's whole acceleration is the one that takes v to u' + w in h: integrate then
            # gives v' = v + a h = u' + w and x' = x + (v + v') h / 2 (at terminal speed: x' = x + v_t h)
            a[i, 0] = (px * scale + wx - v[i, 0]) / h
            a[i, 1] = (py * scale + wy - v[i, 1]) / h
            a[i, 2] = (pz * scale + wz - v[i, 2]) / h
        elif lin > 0.0:
            k[i] += lin
            # -k1 (v - w) = -k1 v + k1 w: the wind part is a constant acceleration
            a[i, 0] += lin * wx
            a[i, 1] += lin * wy
            a[i, 2] += lin * wz


def _largest_rate(mass: np.ndarray, radius: np.ndarray, factor: np.ndarray, c1: float, visc: float) -> float:
    """The largest linear drag rate f (c1 + 6 pi mu r) / m (1/s) among movable particles (finite m > 0)."""
    movable = (mass > 0.0) & np.isfinite(mass)
    if not movable.any():
        return 0.0
    rate = factor[movable] * (c1 + 6.0 * math.pi * visc * radius[movable]) / mass[movable]
    return float(rate.max())


#: How quadratic drag is integrated (the ``method`` parameter; module docstring).
METHODS = ("backward-euler", "midpoint")
#: Fewest particles for which the parallel kernel pays for starting the threads (measured here).
PARALLEL_MIN = 50_000
#: Fixed chunks of the parallel driver (each chunk runs the serial kernel on its rows).
CHUNKS = 16


@njit(parallel=True)
def apply_drag_parallel(v, a, k, mass, radius, factor, asleep, c1, visc, c2, cd_half_rho_pi, wx, wy, wz,
                        h, midpoint=False):  # pragma: no cover - compiled
    """:func:`apply_drag` over threads: rows are independent, so the result is bit-identical."""
    n = v.shape[0]
    for c in prange(CHUNKS):
        lo = c * n // CHUNKS
        hi = (c + 1) * n // CHUNKS
        apply_drag(v[lo:hi], a[lo:hi], k[lo:hi], mass[lo:hi], radius[lo:hi], factor[lo:hi], asleep[lo:hi],
                   c1, visc, c2, cd_half_rho_pi, wx, wy, wz, h, midpoint)


class Drag(System):
    """Linear and quadratic air drag forces (per particle from radius, or fixed coefficients), stable at any dt."""

    name = "drag"
    stage = "forces"
    unique = True
    query = (Velocity, Mass)
    after = ("gravity",)
    params = {
        "linear": Field(Float(ge=0.0, le=1e12), default=0.0, unit="N s/m",
                        doc="linear drag coefficient c1, F = -f c1 v (f: the particle's drag factor)"),
        "viscosity": Field(
            Float(ge=0.0, le=1e6), default=0.0, doc="air viscosity for Stokes drag c1 = 6 pi mu r (air: 1.8e-5)",
            unit="Pa s",
        ),
        "quadratic": Field(Float(ge=0.0, le=1e12), default=0.0, unit="kg/m",
                           doc="quadratic coefficient c2, F = -f c2 |v| v (f: the particle's drag factor)"),
        "cd": Field(Float(ge=0.0, le=1e3), default=0.0,
                    doc="drag coefficient Cd: c2 = 1/2 rho Cd pi r^2 (sphere ~0.47)"),
        "air_density": Field(Float(ge=0.0, le=1e5), default=1.2, doc="air density rho for cd", unit="kg/m^3"),
        "wind": Field(Vec(3, VELOCITY), default=None, doc="air velocity", unit="m/s"),
        "method": Field(Choice(METHODS), default="backward-euler",
                        doc="how quadratic drag is integrated: backward-euler (first order, never past the terminal "
                            "speed) or midpoint (exponential midpoint rule, second order)"),
    }

    linear: float
    viscosity: float
    quadratic: float
    cd: float
    air_density: float
    wind: np.ndarray | None
    method: str

    def _linear_set(self) -> bool:
        """Linear drag is set: ``linear``, or Stokes drag from ``viscosity``."""
        return self.linear > 0.0 or self.viscosity > 0.0

    def _quadratic_set(self) -> bool:
        """Quadratic drag is set: ``quadratic``, or ``cd`` in air (the step is then implicit)."""
        return self.quadratic > 0.0 or (self.cd > 0.0 and self.air_density > 0.0)

    def _idle(self) -> bool:
        """Whether this drag does nothing: every coefficient 0 (the defaults), or ``cd`` in no air.
        (A subclass with a process of its own may do something else: it is never idle here.)"""
        return type(self).process is Drag.process and not (self._linear_set() or self._quadratic_set())

    def setup(self) -> None:
        if self._switched_off_in_scene():  # (a choice: no warning)
            return
        self._check_explicit_stability()
        if not self._idle():
            return
        if self.cd > 0.0:
            self.scene_warning("air_density", f"air_density = 0: cd = {self.cd:g} has no air to act in, and every "
                                              "other coefficient is 0: this drag does nothing")
        else:
            self.scene_warning("", "every coefficient is 0 (linear, viscosity, quadratic, cd): this drag does "
                                   "nothing; set cd = 0.47 for spheres")

    def has_work(self) -> bool:
        return not self._idle() and super().has_work()

    def _check_explicit_stability(self) -> None:
        """Warn of linear drag that a textbook integration scheme cannot take at this substep.

        Linear drag alone becomes a drag rate ``k = f (c1 + 6 pi mu_air r) / m`` (1/s) that the
        integrate system solves; exactly (its default ``scheme = "exact"``) at any h, but explicit and
        symplectic Euler step ``v <- v (1 - k h) + a h``, which grows without bound once ``k h > 2``
        (a light flake at 1.0 N s/m and dt 1/120: k h = 5, 1e150 m/s in two seconds, all finite, so
        the guard never sees it). A warning, not an error: finding that limit is what the stability
        suite's dt sweep does (``lawine bench stress``). With quadratic drag the step is implicit and
        stable: not checked.
        Particles placed and an emitter's still to come are checked; coefficients changed while the
        scene runs are not."""
        from components.emitter import Emitter
        from systems.integrate import integration_scheme

        if type(self).process is not Drag.process or self._quadratic_set() or not self._linear_set():
            return
        scheme = integration_scheme(self.scene)
        if scheme == "exact":
            return
        h = self.scene.dt / self.scene.substeps
        largest = 0.0
        for _, (vel, _) in self.matches():
            b = vel.block
            n = b.count
            largest = max(largest, _largest_rate(b.mass[:n], b.radius[:n], b.drag[:n], self.linear, self.viscosity))
        for _, (em,) in self.scene.components(Emitter):
            factor = em.drag if em.drag is not None else np.ones(em.count)
            largest = max(largest, _largest_rate(em.mass, em.radius, factor, self.linear, self.viscosity))
        if largest * h > 2.0:  # (at exactly 2 the velocity flips sign each substep, bounded)
            key = "linear" if self.linear > 0.0 else "viscosity"
            self.scene_warning(key, f"a drag rate up to {largest:.4g} 1/s times the substep {h:.4g} s is "
                                    f"{largest * h:.3g}, more than 2: the integrate system's scheme {scheme!r} grows "
                                    "the velocity without bound there (use scheme = \"exact\", the default, a "
                                    "smaller dt, or more substeps)")

    def process(self, dt: float) -> None:
        # (every parameter read each substep: a new value set while the scene runs acts at once)
        w = np.zeros(3) if self.wind is None else np.asarray(self.wind, dtype=np.float64)
        # 1/2 rho Cd pi: times r^2 gives c2 in kg/m
        cd_term = 0.5 * self.air_density * self.cd * math.pi
        threads = self.scene.threads
        for _, (vel, _) in self.matches():
            b = vel.block
            n = b.count
            kernel = apply_drag_parallel if threads > 1 and n >= PARALLEL_MIN else apply_drag
            kernel(
                b.velocity[:n], b.acceleration[:n], b.drag_rate[:n], b.mass[:n], b.radius[:n], b.drag[:n], b.asleep[:n],
                self.linear, self.viscosity, self.quadratic, cd_term, w[0], w[1], w[2], dt, self.method == "midpoint",
            )
