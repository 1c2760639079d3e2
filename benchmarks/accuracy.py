"""The work-precision study: error against a closed form versus wall time.

Which ``dt`` and which integrator should a scene use? That depends on the error
a reader can live with and the time they can pay, so this study measures both,
for verification cases whose exact answer is known:

=================  =====================================================================
case               closed form (SI units, y up, g = 9.81 m/s^2)
=================  =====================================================================
linear-drag        free flight, dv/dt = g - k v:
                   x(t) = x0 + v_inf t + (v0 - v_inf)(1 - e^{-kt})/k,  v_inf = g/k
quadratic-drag     drop from rest, dv/dt = g - (c/m)|v|v:  v(t) = v_t tanh(g t / v_t),
                   v_t = sqrt(m g / c)
bounce             apex heights after n ground bounces with restitution e: h_n = e^{2n} h0
incline            sliding from rest with Coulomb friction: s(t) = g (sin a - mu cos a) t^2 / 2
runout             point mass from rest down a slope onto flat ground, Coulomb mu on both:
                   the energy line (drop / travel = mu) less what the sharp foot takes,
                   s = v_b^2 (cos a - mu sin a)^2 / (2 mu g)  (see :func:`runout_distance`);
                   the foot is met at the end of the step that crosses it, so every scheme
                   is first order here, with a constant that depends on where in a step the
                   foot falls (another slope height gives other errors and fitted orders)
two-spheres        head-on collision: momentum kept, kinetic energy lost = (1 - e^2) of
                   the energy of relative motion, 1/2 m1 m2/(m1+m2) (u1-u2)^2 (the error
                   is the velocities': the positions can end up to the broadphase margin off,
                   a speculative contact turning the pair round before it touches)
=================  =====================================================================

For every case, every *method* (integrator scheme x substeps, and the contact
treatments the collision systems offer) runs once per ``dt``; a point is the
median wall time of at least 5 runs (warm-up excluded, :mod:`benchmarks.timing`)
against the relative error the run reached. ``work_precision.png`` draws, per
case, error versus time (log-log, one curve per method) and error versus dt
with slope-1 and slope-2 guides; the table under it names the cheapest setting
that reaches an error of 1e-2, 1e-4 and 1e-6.

The wall time is that of ``scene.step(steps)`` alone; the error comes from an
identical, separately instrumented run (sampling every step would otherwise be
part of the time). Errors of exactly 0 are drawn at 1e-16.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.timing import MIN_REPEATS, measure, say, show
from engine.errors import LawineError

__all__ = [
    "CASES",
    "Case",
    "Method",
    "bounce_apexes",
    "cheapest",
    "collision_velocities",
    "convergence_order",
    "incline_distance",
    "linear_drag_position",
    "quadratic_drag_velocity",
    "run",
    "run_case",
    "runout_distance",
]

G = 9.81  # m/s^2
BUDGETS = (1e-2, 1e-4, 1e-6)
#: the scene defaults (engine/scenefile.py): what "default settings" means in the report
DEFAULT_DT = 1.0 / 120.0
ERROR_FLOOR = 1e-16
#: errors below this are rounding: the method is exact for the case
ROUNDING = 1e-12


# -- closed forms ---------------------------------------------------------------------------------
def linear_drag_position(x0: np.ndarray, v0: np.ndarray, g: np.ndarray, k: float, t: float) -> np.ndarray:
    """x(t) for dv/dt = g - k v (k in 1/s): x0 + v_inf t + (v0 - v_inf)(1 - e^{-kt})/k."""
    vinf = g / k
    return x0 + vinf * t + (v0 - vinf) * (-math.expm1(-k * t)) / k


def quadratic_drag_velocity(g: float, c_over_m: float, t: float) -> float:
    """Downward speed after falling from rest for t s with drag c|v|v/m: v_t tanh(g t / v_t)."""
    vt = math.sqrt(g / c_over_m)
    return vt * math.tanh(g * t / vt)


def bounce_apexes(h0: float, e: float, n: int) -> np.ndarray:
    """Apex heights (m above the ground) after bounces 1..n: h_n = e^{2n} h0."""
    return h0 * e ** (2.0 * np.arange(1, n + 1))


def incline_distance(angle: float, mu: float, t: float, g: float = G) -> float:
    """Distance slid from rest in t s: g (sin a - mu cos a) t^2 / 2 (0 if friction holds it)."""
    a = g * (math.sin(angle) - mu * math.cos(angle))
    return 0.5 * max(a, 0.0) * t * t


def runout_distance(height: float, angle: float, mu: float, sharp_kink: bool = True) -> float:
    """Distance travelled on the flat after sliding from rest down ``height`` m of a slope.

    On the slope the speed grows as v^2 = 2 g L (sin a - mu cos a) over the slope
    length L = height / sin a; on the flat it decays as v^2 = v_b^2 - 2 mu g s.

    * A smooth foot that keeps the speed gives the *energy line*: the friction
      work is mu m g times the horizontal distance, so height / (horizontal
      distance travelled) = mu and s = height / mu - L cos a.
    * At a sharp kink (lawine's heightfield: two planes meeting on a grid line)
      the particle hits the flat with normal speed v_b sin a. With restitution 0
      that is removed by a normal impulse, and Coulomb friction takes up to mu
      times that impulse from the tangential speed v_b cos a, leaving
      v_b (cos a - mu sin a); then s = v_b^2 (cos a - mu sin a)^2 / (2 mu g).
    """
    length = height / math.sin(angle)
    vb2 = 2.0 * G * length * (math.sin(angle) - mu * math.cos(angle))
    if not sharp_kink:
        return height / mu - length * math.cos(angle)
    return vb2 * (math.cos(angle) - mu * math.sin(angle)) ** 2 / (2.0 * mu * G)


def collision_velocities(m1: float, m2: float, u1: float, u2: float, e: float) -> tuple[float, float]:
    """Velocities along the line of centres after a collision with restitution e.

    Momentum m1 u1 + m2 u2 is kept and the relative velocity reverses scaled by e:
    v2 - v1 = -e (u2 - u1).
    """
    p = m1 * u1 + m2 * u2
    v1 = (p - m2 * e * (u1 - u2)) / (m1 + m2)
    v2 = (p + m1 * e * (u1 - u2)) / (m1 + m2)
    return v1, v2


# -- methods and cases ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Method:
    """One way of running a case: an integrator scheme, substeps, and extra system parameters."""

    label: str
    scheme: str = "exact"
    substeps: int = 1
    #: {system name: {param: value}} merged into the case's system tables
    options: tuple[tuple[str, tuple[tuple[str, Any], ...]], ...] = ()

    def option(self, system: str) -> dict[str, Any]:
        for name, pairs in self.options:
            if name == system:
                return dict(pairs)
        return {}


INTEGRATORS = (
    Method("exact", "exact", 1),
    Method("exact x4 substeps", "exact", 4),
    Method("symplectic Euler", "symplectic-euler", 1),
    Method("explicit Euler", "euler", 1),
)

SUBSTEPS = (
    Method("exact", "exact", 1),
    Method("exact x4 substeps", "exact", 4),
    Method("exact x16 substeps", "exact", 16),
)

#: quadratic drag: backward Euler (the drag system's default) with substeps, and the midpoint rule
DRAG_METHODS = (
    *SUBSTEPS,
    Method("midpoint drag", "exact", 1, (("drag", (("method", "midpoint"),)),)),
)

#: contact treatments of the sphere narrowphase: Gauss-Seidel sweeps per substep
CONTACTS = (
    Method("exact", "exact", 1),
    Method("exact, 1 narrowphase iteration", "exact", 1, (("narrowphase", (("iterations", 1),)),)),
    Method("exact x4 substeps", "exact", 4),
    Method("symplectic Euler", "symplectic-euler", 1),
)


@dataclass
class Outcome:
    """What an instrumented run found: the relative error and case-specific figures."""

    error: float
    details: dict[str, Any] = field(default_factory=dict)


@dataclass
class Case:
    name: str
    title: str
    #: one line: the closed form the error is measured against
    reference: str
    #: simulated seconds a run lasts
    duration: float
    #: builds the scene TOML for a method and a dt
    scene: Callable[[Method, float], str]
    #: runs a freshly reset scene for ``steps`` steps and measures the error
    evaluate: Callable[[Any, int, float], Outcome]
    #: systems the case needs (entry-point names)
    requires: tuple[str, ...] = ("gravity", "integrate")
    methods: Sequence[Method] = INTEGRATORS
    dts: Sequence[float] = (0.1, 0.05, 0.02, DEFAULT_DT, 0.005, 0.002, 0.001)


def _systems(method: Method, tables: dict[str, dict[str, Any]]) -> str:
    """``[systems.*]`` tables in the order given; ``integrate`` gets the method's scheme."""
    lines = []
    for name, params in tables.items():
        params = dict(params)
        if name == "integrate":
            params["scheme"] = method.scheme
        params.update(method.option(name))
        lines.append(f"[systems.{name}]")
        lines += [f"{k} = {_toml(v)}" for k, v in params.items()]
    return "\n".join(lines)


def _toml(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list | tuple | np.ndarray):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, float):
        return repr(float(v))
    return str(v)


def _header(name: str, method: Method, dt: float, gravity: Sequence[float] = (0.0, -G, 0.0)) -> str:
    return (
        f'[scene]\nname = "{name}"\ndt = {dt!r}\nsubsteps = {method.substeps}\n'
        f"gravity = {_toml(list(gravity))}\n"
    )


# -- case: linear drag ----------------------------------------------------------------------------
LIN_K = 0.5                       # 1/s, k = c/m
LIN_X0 = np.array([0.0, 0.0, 0.0])
LIN_V0 = np.array([12.0, 15.0, 0.0])


def _linear_drag_scene(method: Method, dt: float) -> str:
    # mass 1 kg so that the drag coefficient c (kg/s) equals k (1/s)
    return (
        _header("linear-drag", method, dt)
        + _systems(method, {"gravity": {}, "drag": drag_params(linear=LIN_K), "integrate": {}})
        + "\n[[entities]]\nname = \"stone\"\n[entities.particles]\n"
        + f"position = [{_toml(LIN_X0)}]\nvelocity = [{_toml(LIN_V0)}]\nmass = 1.0\nradius = 0.1\n"
    )


def _linear_drag_eval(scene: Any, steps: int, duration: float) -> Outcome:
    scene.step(steps)
    x = scene.snapshot()["position"][0]
    exact = linear_drag_position(LIN_X0, LIN_V0, np.array([0.0, -G, 0.0]), LIN_K, scene.time)
    scale = float(np.linalg.norm(exact - LIN_X0))
    return Outcome(float(np.linalg.norm(x - exact)) / scale, {"x": x.tolist(), "x_exact": exact.tolist()})


# -- case: quadratic drag -------------------------------------------------------------------------
QUAD_C_OVER_M = 0.04  # 1/m: v_t = sqrt(g m / c) = 15.7 m/s


def _quadratic_drag_scene(method: Method, dt: float) -> str:
    return (
        _header("quadratic-drag", method, dt)
        + _systems(method, {"gravity": {}, "drag": drag_params(quadratic=QUAD_C_OVER_M), "integrate": {}})
        + "\n[[entities]]\nname = \"flake\"\n[entities.particles]\n"
        + "position = [[0.0, 0.0, 0.0]]\nmass = 1.0\nradius = 0.1\n"
    )


def _quadratic_drag_eval(scene: Any, steps: int, duration: float) -> Outcome:
    scene.step(steps)
    v = -float(scene.snapshot()["velocity"][0, 1])
    exact = quadratic_drag_velocity(G, QUAD_C_OVER_M, scene.time)
    vt = math.sqrt(G / QUAD_C_OVER_M)
    return Outcome(abs(v - exact) / vt, {"v": v, "v_exact": exact, "v_terminal": vt})


# -- case: bounce ---------------------------------------------------------------------------------
BOUNCE_H0 = 1.0      # m, drop height of the sphere's bottom above the ground
BOUNCE_E = 0.8
BOUNCE_R = 0.05      # m
BOUNCE_N = 3


def _bounce_scene(method: Method, dt: float) -> str:
    return (
        _header("bounce", method, dt)
        + _systems(method, {"gravity": {}, "integrate": {}, "terrain": terrain_system_params()})
        + "\n" + flat_ground_entity(size=4.0)
        + "\n[[entities]]\nname = \"ball\"\n[entities.particles]\n"
        + f"position = [[0.0, {BOUNCE_H0 + BOUNCE_R!r}, 0.0]]\nradius = {BOUNCE_R!r}\n"
        + f"restitution = {BOUNCE_E!r}\nfriction = 0.0\nmass = 1.0\n"
    )


def _bounce_eval(scene: Any, steps: int, duration: float) -> Outcome:
    """Record the apex height (of the sphere's bottom) of each flight after a ground contact.

    Between two samples the flight is free (gravity only), so the apex lies vy^2 / 2g above
    the first sample after the turn, whatever the step was: y + vy^2 / (2 g).
    """
    apexes: list[float] = []
    prev_vy = 0.0
    rising = False
    for _ in range(steps):
        scene.step(1)
        snap = scene.snapshot()
        y = float(snap["position"][0, 1]) - BOUNCE_R
        vy = float(snap["velocity"][0, 1])
        if prev_vy < 0.0 <= vy:      # bounced: a new flight starts
            rising = True
        elif rising and vy <= 0.0:   # turned over: the apex of this flight
            apexes.append(y + vy * vy / (2.0 * G))
            rising = False
        prev_vy = vy
    exact = bounce_apexes(BOUNCE_H0, BOUNCE_E, BOUNCE_N)
    found = np.array(apexes[:BOUNCE_N] + [0.0] * (BOUNCE_N - len(apexes[:BOUNCE_N])))
    err = float(np.max(np.abs(found - exact) / exact))
    return Outcome(err, {"apexes": found.tolist(), "apexes_exact": exact.tolist()})


# -- case: incline --------------------------------------------------------------------------------
INCLINE_ANGLE = math.radians(30.0)
INCLINE_MU = 0.3
INCLINE_R = 0.05


def _incline_scene(method: Method, dt: float) -> str:
    slope = math.tan(INCLINE_ANGLE)
    # surface y = -slope * x; the ball rests on it at x = 1 m
    x0 = 1.0
    n = (math.sin(INCLINE_ANGLE), math.cos(INCLINE_ANGLE))
    cx, cy = x0 + INCLINE_R * n[0], -slope * x0 + INCLINE_R * n[1]
    return (
        _header("incline", method, dt)
        + _systems(method, {"gravity": {}, "integrate": {}, "terrain": terrain_system_params()})
        + "\n" + incline_entity(INCLINE_ANGLE, size=40.0)
        + "\n[[entities]]\nname = \"ball\"\n[entities.particles]\n"
        + f"position = [[{cx!r}, {cy!r}, 0.0]]\nradius = {INCLINE_R!r}\n"
        + f"restitution = 0.0\nfriction = {INCLINE_MU!r}\nmass = 1.0\n"
    )


def _incline_eval(scene: Any, steps: int, duration: float) -> Outcome:
    x_start = scene.snapshot()["position"][0].copy()
    scene.step(steps)
    x = scene.snapshot()["position"][0]
    s = float(np.linalg.norm(x[:2] - x_start[:2]))
    exact = incline_distance(INCLINE_ANGLE, INCLINE_MU, scene.time)
    return Outcome(abs(s - exact) / exact, {"s": s, "s_exact": exact})


# -- case: runout ---------------------------------------------------------------------------------
RUNOUT_ANGLE = math.radians(25.0)
RUNOUT_MU = 0.2
RUNOUT_H = 4.0   # m
#: m: small, so the sphere's offset from its contact point (O(r) effects at the kink) stays below 1e-3
RUNOUT_R = 0.002


def _runout_scene(method: Method, dt: float) -> str:
    slope = math.tan(RUNOUT_ANGLE)
    foot = RUNOUT_H / slope  # m, x where the slope meets the flat
    n = (math.sin(RUNOUT_ANGLE), math.cos(RUNOUT_ANGLE))
    cx, cy = RUNOUT_R * n[0], RUNOUT_H + RUNOUT_R * n[1]
    return (
        _header("runout", method, dt)
        + _systems(method, {"gravity": {}, "integrate": {}, "terrain": terrain_system_params()})
        + "\n" + slope_runout_entity(height=RUNOUT_H, foot=foot, length=foot + 30.0)
        + "\n[[entities]]\nname = \"ball\"\n[entities.particles]\n"
        + f"position = [[{cx!r}, {cy!r}, 0.0]]\nradius = {RUNOUT_R!r}\n"
        + f"restitution = 0.0\nfriction = {RUNOUT_MU!r}\nmass = 1.0\n"
    )


def _runout_eval(scene: Any, steps: int, duration: float) -> Outcome:
    foot = RUNOUT_H / math.tan(RUNOUT_ANGLE)
    scene.step(steps)
    snap = scene.snapshot()
    x = float(snap["position"][0, 0])
    speed = float(np.linalg.norm(snap["velocity"][0]))
    s = x - foot
    exact = runout_distance(RUNOUT_H, RUNOUT_ANGLE, RUNOUT_MU, sharp_kink=True)
    # drop over horizontal travel: = mu on the energy line (smooth foot); larger here (the kink's loss)
    ratio = RUNOUT_H / x if x > 0 else math.inf
    return Outcome(abs(s - exact) / exact, {
        "runout": s, "runout_exact": exact, "final_speed": speed, "drop_over_travel": ratio,
        "energy_line_runout": runout_distance(RUNOUT_H, RUNOUT_ANGLE, RUNOUT_MU, sharp_kink=False)})


# -- case: two spheres ----------------------------------------------------------------------------
TWO_M = (1.0, 3.0)     # kg
TWO_U = (2.0, -1.0)    # m/s along x
TWO_E = 0.7
TWO_R = 0.1            # m


def _two_spheres_scene(method: Method, dt: float) -> str:
    return (
        _header("two-spheres", method, dt, gravity=(0.0, 0.0, 0.0))
        + _systems(method, {"integrate": {}, "broadphase": {}, "narrowphase": {}})
        + "\n[[entities]]\nname = \"pair\"\n[entities.particles]\n"
        + f"position = [[-0.5, 0.0, 0.0], [0.5, 0.0, 0.0]]\nvelocity = [[{TWO_U[0]!r}, 0.0, 0.0], "
        + f"[{TWO_U[1]!r}, 0.0, 0.0]]\nmass = {_toml(list(TWO_M))}\nradius = {TWO_R!r}\n"
        + f"restitution = {TWO_E!r}\nfriction = 0.0\n"
    )


def _two_spheres_eval(scene: Any, steps: int, duration: float) -> Outcome:
    scene.step(steps)
    snap = scene.snapshot()
    v = snap["velocity"][:, 0]
    m1, m2 = TWO_M
    exact = collision_velocities(m1, m2, TWO_U[0], TWO_U[1], TWO_E)
    urel = abs(TWO_U[0] - TWO_U[1])
    err = max(abs(v[0] - exact[0]), abs(v[1] - exact[1])) / urel
    k0 = 0.5 * (m1 * TWO_U[0] ** 2 + m2 * TWO_U[1] ** 2)
    k1 = 0.5 * (m1 * v[0] ** 2 + m2 * v[1] ** 2)
    lost_exact = 0.5 * m1 * m2 / (m1 + m2) * urel**2 * (1.0 - TWO_E**2)
    return Outcome(float(err), {
        "v": v.tolist(), "v_exact": list(exact),
        "momentum_error": float(abs(m1 * v[0] + m2 * v[1] - (m1 * TWO_U[0] + m2 * TWO_U[1]))),
        "energy_lost": float(k0 - k1), "energy_lost_exact": lost_exact,
    })


# -- adapters to the physics systems' parameters --------------------------------------------------
def drag_params(linear: float = 0.0, quadratic: float = 0.0) -> dict[str, Any]:
    """``[systems.drag]`` for a 1 kg particle: linear c (kg/s) and quadratic c (kg/m)."""
    out: dict[str, Any] = {}
    if linear:
        out["linear"] = linear
    if quadratic:
        out["quadratic"] = quadratic
    return out


def terrain_system_params() -> dict[str, Any]:
    return {}


def flat_ground_entity(size: float, cell: float = 1.0, name: str = "ground") -> str:
    """A flat terrain at y = 0 over [-size/2, size/2]^2 (coefficients: the particles' own)."""
    return (
        f'[[entities]]\nname = "{name}"\n[entities.terrain]\nfunction = "flat"\n'
        f"size = [{size!r}, {size!r}]\ncell = {cell!r}\n"
    )


def incline_entity(angle: float, size: float, cell: float = 1.0) -> str:
    """The plane y = -tan(angle) x (falling towards +x) over [-size/2, size/2]^2."""
    return (
        '[[entities]]\nname = "ground"\n[entities.terrain]\nfunction = "incline"\n'
        f"angle = {math.degrees(angle)!r}\nsize = [{size!r}, {size!r}]\ncell = {cell!r}\n"
    )


_DEM_DIR: list[Path] = []


def _dem_dir() -> Path:
    """A temp folder for generated DEM files, removed when the process exits."""
    if not _DEM_DIR:
        import atexit
        import shutil
        import tempfile

        folder = Path(tempfile.mkdtemp(prefix="lawine-bench-"))
        atexit.register(shutil.rmtree, folder, True)
        _DEM_DIR.append(folder)
    return _DEM_DIR[0]


def heightfield_entity(heights: np.ndarray, cell: float, x0: float, z0: float, name: str = "ground") -> str:
    """A terrain with node heights ``heights[j, i]`` at (x0 + i cell, z0 + j cell), via an ESRI grid file.

    The grid is written as a ``.asc`` DEM (the terrain table's file format);
    ``anchor = "center"`` plus an ``offset`` puts node (0, 0) at (x0, z0).
    """
    heights = np.asarray(heights, dtype=np.float64)
    nz, nx = heights.shape
    import hashlib

    body = "\n".join(" ".join(repr(float(h)) for h in row) for row in heights)
    text = (f"ncols {nx}\nnrows {nz}\nxllcenter 0.0\nyllcenter 0.0\ncellsize {cell!r}\n"
            f"NODATA_value -9999\n{body}\n")
    path = _dem_dir() / f"{hashlib.sha1(text.encode()).hexdigest()[:16]}.asc"
    if not path.exists():
        path.write_text(text)
    ox = x0 + 0.5 * (nx - 1) * cell
    oz = z0 + 0.5 * (nz - 1) * cell
    return (
        f'[[entities]]\nname = "{name}"\n[entities.terrain]\nfile = "{path}"\nanchor = "center"\n'
        f"offset = [{ox!r}, 0.0, {oz!r}]\n"
    )


def slope_runout_entity(height: float, foot: float, length: float) -> str:
    """A plane falling from ``height`` at x = 0 to 0 at x = ``foot``, then flat out to ``length``."""
    # grid lines at x = 0 and x = foot, so the kink lies on a grid line
    cell = foot / 16.0
    nx = math.ceil((length + cell) / cell) + 2
    xs = -cell + cell * np.arange(nx)
    h = np.where(xs < foot, height * (1.0 - xs / foot), 0.0)
    heights = np.repeat(h[None, :], 5, axis=0)
    return heightfield_entity(heights, cell, -cell, -2.0 * cell)


CASES: dict[str, Case] = {
    c.name: c
    for c in (
        Case("linear-drag", "free flight, linear drag", "x(t) closed form", 2.0,
             _linear_drag_scene, _linear_drag_eval, requires=("gravity", "drag", "integrate")),
        Case("quadratic-drag", "quadratic drag from rest", "v(t) = v_t tanh(g t / v_t)", 3.0,
             _quadratic_drag_scene, _quadratic_drag_eval, requires=("gravity", "drag", "integrate"),
             # drag takes the whole substep (implicitly, or by the midpoint rule), so the integrate
             # scheme does not matter: substeps and the drag's own method do
             methods=DRAG_METHODS),
        Case("bounce", "bounce heights, e = 0.8", "h_n = e^(2n) h0, n = 1..3", 2.5,
             _bounce_scene, _bounce_eval, requires=("gravity", "integrate", "terrain")),
        Case("incline", "sliding on a 30 deg incline, mu = 0.3", "s = g (sin a - mu cos a) t^2 / 2", 2.0,
             _incline_scene, _incline_eval, requires=("gravity", "integrate", "terrain")),
        Case("runout", "slope 25 deg onto flat ground, mu = 0.2",
             "runout s = v_b^2 (cos a - mu sin a)^2 / (2 mu g) (energy line less the kink; first order: "
             "the error depends on where the foot falls in a step)", 7.0,
             _runout_scene, _runout_eval, requires=("gravity", "integrate", "terrain")),
        Case("two-spheres", "head-on sphere collision, e = 0.7",
             "v1, v2 from momentum and e (velocities only: a pair may turn round up to the 5 mm margin "
             "before it touches)", 1.0,
             _two_spheres_scene, _two_spheres_eval, requires=("integrate", "broadphase", "narrowphase"),
             methods=CONTACTS, dts=(0.05, 0.02, DEFAULT_DT, 0.005, 0.002, 0.001)),
    )
}


# -- running --------------------------------------------------------------------------------------
def missing_systems(case: Case) -> list[str]:
    """Systems of ``case`` that cannot be loaded yet (their modules are not written or fail to import)."""
    from engine.plugins import PluginError, load_system

    missing = []
    for name in case.requires:
        try:
            load_system(name)
        except (PluginError, ImportError):
            missing.append(name)
    return missing


def run_point(case: Case, method: Method, dt: float, repeats: int = 5) -> dict[str, Any]:
    """One (method, dt) point: median wall time of the run and its error against the closed form."""
    from engine.scene import Scene

    steps = max(1, round(case.duration / dt))
    scene = Scene.from_toml(case.scene(method, dt), path=f"<accuracy:{case.name}>")
    try:
        timing = measure(lambda: scene.step(steps), repeats=repeats, setup=scene.reset)
        scene.reset()
        outcome = case.evaluate(scene, steps, case.duration)
    finally:
        scene.close()
    return {
        "case": case.name, "method": method.label, "scheme": method.scheme, "substeps": method.substeps,
        "dt": dt, "steps": steps, "error": outcome.error,
        "time_ms": timing.median_s * 1e3, "min_ms": timing.min_s * 1e3,
        "first_ms": timing.first_s * 1e3, "compile_ms": timing.compile_s * 1e3,
        "repeats": timing.repeats, "details": outcome.details,
    }


def error_at(case: Case, method: Method, dt: float) -> Outcome:
    """The error of one (method, dt) point, without timing it (what the tests use)."""
    from engine.scene import Scene

    steps = max(1, round(case.duration / dt))
    with Scene.from_toml(case.scene(method, dt), path=f"<accuracy:{case.name}>") as scene:
        return case.evaluate(scene, steps, case.duration)


def run_case(case: Case, *, repeats: int = 5, dts: Sequence[float] | None = None,
             methods: Sequence[Method] | None = None) -> list[dict[str, Any]]:
    rows = []
    for method in methods or case.methods:
        for dt in dts or case.dts:
            say(f"  accuracy {case.name}: {method.label}, dt = {dt:.4g} s", end="\r")
            try:
                rows.append(run_point(case, method, dt, repeats))
            except LawineError as err:  # the scene refused this dt (e.g. v dt > radius): no point
                show(f"accuracy {case.name}: {method.label}, dt {dt:g}: refused: {str(err).splitlines()[0]}")
    return rows


def convergence_order(rows: Sequence[dict[str, Any]]) -> float:
    """Least-squares slope of log(error) against log(dt): the observed order of the method, over the
    points above rounding (a point at 1e-15 says nothing about the order: rounding grows with the
    step count, and fitted in, it would make a first-order method look eighth order)."""
    pts = [(math.log(r["dt"]), math.log(r["error"])) for r in rows
           if math.isfinite(r["error"]) and r["error"] >= ROUNDING]
    if len(pts) < 2:
        return math.nan
    x, y = np.array(pts).T
    return float(np.polyfit(x, y, 1)[0])


def cheapest(rows: Sequence[dict[str, Any]], budget: float) -> dict[str, Any] | None:
    """The fastest row whose error is within ``budget`` and stays within it at every finer dt of its
    method (a coarse point that met the budget by luck, where the error is not monotone in dt, as at
    a kink a step may straddle anywhere, does not count), or None."""
    def holds(r: dict[str, Any]) -> bool:
        finer = [q for q in rows if q["method"] == r["method"] and q["dt"] <= r["dt"]]
        return all(math.isfinite(q["error"]) and q["error"] <= budget for q in finer)

    ok = [r for r in rows if holds(r)]
    return min(ok, key=lambda r: r["time_ms"]) if ok else None


def summarize(case: Case, rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    orders: dict[str, float | None] = {}
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == method]
        # at rounding level there is no order to speak of (errors grow with the step count)
        at_rounding = all(r["error"] < ROUNDING for r in mine)
        orders[method] = None if at_rounding else convergence_order(mine)
    best = {}
    for budget in BUDGETS:
        r = cheapest(rows, budget)
        best[f"{budget:.0e}"] = None if r is None else {
            "method": r["method"], "dt": r["dt"], "time_ms": r["time_ms"], "error": r["error"]}
    default = [r for r in rows if r["method"] == INTEGRATORS[0].label and abs(r["dt"] - DEFAULT_DT) < 1e-12]
    return {"orders": orders, "cheapest": best, "default": default[0] if default else None}


def run(args: Any, out: Path) -> int:
    """``lawine bench accuracy``: every case, then accuracy.json/.csv and work_precision.png.

    The JSON is rewritten after every case (Ctrl-C keeps the finished ones) with ``complete: false``;
    only after the figure is written does it say ``complete: true``, so an interrupted run's table is
    never published next to an older figure (:func:`benchmarks.report.read_results`)."""
    from benchmarks.report import provenance, write_csv, write_json

    t0 = time.perf_counter()
    quick = bool(getattr(args, "quick", False))
    repeats = getattr(args, "repeats", None) or MIN_REPEATS
    results = provenance("accuracy", {"quick": quick, "repeats": repeats})
    results["planned"] = list(CASES)
    results["cases"] = {}
    all_rows: list[dict[str, Any]] = []

    def save() -> None:  # atomic, both files: Ctrl-C keeps the finished cases
        write_json(out / "accuracy.json", results)
        write_csv(out / "accuracy.csv", all_rows, CSV_COLUMNS)

    for case in CASES.values():
        missing = missing_systems(case)
        if missing:
            show(f"accuracy {case.name}: not available yet (needs systems: {', '.join(missing)})")
            results["cases"][case.name] = {"title": case.title, "unavailable": missing}
            results["done"].append(case.name)
            save()
            continue
        dts = case.dts[::2] if quick else None
        methods = case.methods[::2] if quick else None
        try:
            rows = run_case(case, repeats=repeats, dts=dts, methods=methods)
        except Exception as err:  # a broken system must not take the other cases down
            show(f"accuracy {case.name}: FAILED: {type(err).__name__}: {err}")
            results["cases"][case.name] = {"title": case.title, "failed": f"{type(err).__name__}: {err}"}
            results["done"].append(case.name)
            save()
            continue
        summary = summarize(case, rows)
        results["cases"][case.name] = {"title": case.title, "reference": case.reference, "rows": rows, **summary}
        results["done"].append(case.name)
        all_rows += rows
        d = summary["default"]
        line = f"accuracy {case.name}: " + ", ".join(
            f"{m} " + ("exact to rounding" if o is None else f"order {o:.2f}") for m, o in summary["orders"].items())
        if d:
            line += f"; default (exact, dt=1/120): error {d['error']:.2e} in {d['time_ms']:.2f} ms"
        show(line)
        save()
    results["elapsed_s"] = time.perf_counter() - t0
    figure = plot(results, out / "work_precision.png")
    results["figures"] = [figure.name] if figure is not None else []
    results["complete"] = True
    save()
    show(f"wrote {', '.join(str(out / f) for f in ('accuracy.json', 'accuracy.csv', *results['figures']))}")
    return 0


CSV_COLUMNS = ("case", "method", "scheme", "substeps", "dt", "steps", "error", "time_ms", "min_ms",
               "first_ms", "compile_ms", "repeats")


# -- figure and markdown --------------------------------------------------------------------------
def plot(results: dict[str, Any], path: Path) -> Path | None:
    from benchmarks.report import new_figure, save_figure

    cases = [(n, c) for n, c in results["cases"].items() if c.get("rows")]
    if not cases:
        return None
    ncols = 4 if len(cases) > 1 else 2
    nrows = math.ceil(2 * len(cases) / ncols)
    made = new_figure(ncols, nrows, size=(4.0 * ncols, 3.1 * nrows))
    if made is None:
        show("lawine bench: matplotlib not installed (pip install lawine[bench]); no figure")
        return None
    fig, axes = made
    flat = axes.ravel()
    for i, (name, case) in enumerate(cases):
        ax_t, ax_dt = flat[2 * i], flat[2 * i + 1]
        rows = case["rows"]
        for method in dict.fromkeys(r["method"] for r in rows):
            rs = sorted((r for r in rows if r["method"] == method), key=lambda r: r["dt"])
            err = [max(r["error"], ERROR_FLOOR) for r in rs]
            ax_t.loglog([r["time_ms"] for r in rs], err, "o-", ms=3, label=method)
            ax_dt.loglog([r["dt"] for r in rs], err, "o-", ms=3, label=method)
        dts = np.array(sorted({r["dt"] for r in rows}))
        anchor = np.median([max(r["error"], ERROR_FLOOR) for r in rows])
        for order, style in ((1, "k--"), (2, "k:")):
            guide = anchor * (dts / dts[len(dts) // 2]) ** order
            ax_dt.loglog(dts, guide, style, lw=0.8, label=f"slope {order}")
        for budget in BUDGETS:
            ax_t.axhline(budget, color="0.8", lw=0.6)
        # mark the cheapest setting per error budget: what to choose for that error
        notes = []
        for budget in BUDGETS:
            best = cheapest(rows, budget)
            if best is None:
                notes.append(f"{budget:.0e}: not reached")
                continue
            ax_t.plot(best["time_ms"], max(best["error"], ERROR_FLOOR), "k*", ms=8, zorder=5)
            notes.append(f"{budget:.0e}: {best['method']}, dt {best['dt']:.3g} ({best['time_ms']:.2g} ms)")
        # a legend of text only, so matplotlib places it where it hides the fewest points
        from matplotlib.lines import Line2D

        blank = [Line2D([], [], ls="none")] * len(notes)
        ax_t.legend(blank, notes, loc="best", title="cheapest to reach (*)", fontsize=5.5, title_fontsize=6,
                    handlelength=0, handletextpad=0, framealpha=0.85)
        ax_t.set_title(f"{case['title']}", fontsize=9)
        ax_t.set_xlabel("wall time per run, ms (median of >= 5)")
        ax_t.set_ylabel("relative error")
        ax_dt.set_title(f"{name}: error vs dt", fontsize=9)
        ax_dt.set_xlabel("dt, s")
        ax_t.tick_params(labelsize=7)
        ax_dt.tick_params(labelsize=7)
        ax_dt.legend(fontsize=5.5, loc="lower right")
    for ax in flat[2 * len(cases):]:
        ax.axis("off")
    fig.tight_layout(rect=(0, 0.02, 1, 1))
    return save_figure(fig, path, results.get("command", "lawine bench accuracy"), dpi=60)


def markdown(data: dict[str, Any], links: dict[str, str]) -> str:
    from benchmarks.report import fmt, md_table

    lines = ["### Accuracy: error against run time", ""]
    repeats = (data.get("options") or {}).get("repeats", MIN_REPEATS)
    lines.append(f"Produced by `{data['command']}`. Relative error against the closed form; time is the median "
                 f"wall time of one whole run (1 particle, or 2 for the collision), over {repeats} timed runs.")
    lines.append("")
    if "work_precision.png" in links:
        lines += [f"![work-precision diagram]({links['work_precision.png']})", ""]
    head = ["case", "closed form", "default (exact, dt = 1/120 s)", *[f"cheapest to {b:.0e}" for b in BUDGETS],
            "worst point"]
    rows = []
    for name, case in data["cases"].items():
        if "rows" not in case:
            why = case.get("failed") or f"not available yet (needs {', '.join(case.get('unavailable', []))})"
            rows.append([name, "-", why, *["-"] * len(BUDGETS), "-"])
            continue
        d = case.get("default")
        cell = f"{fmt(d['error'])} in {fmt(d['time_ms'])} ms" if d else "-"
        best = []
        for b in BUDGETS:
            r = case["cheapest"].get(f"{b:.0e}")
            best.append("not reached" if r is None else f"{r['method']}, dt {fmt(r['dt'])}: {fmt(r['time_ms'])} ms")
        worst = max(case["rows"], key=lambda r: r["error"] if math.isfinite(r["error"]) else math.inf, default=None)
        worst_cell = "-" if worst is None else f"{fmt(worst['error'])} ({worst['method']}, dt {fmt(worst['dt'])})"
        rows.append([name, case["reference"], cell, *best, worst_cell])
    lines.append(md_table(head, rows))
    lines.append("")
    orders = []
    for name, case in data["cases"].items():
        cells = [f"{method}: " + ("exact to rounding" if o is None else fmt(o, 2))
                 for method, o in (case.get("orders") or {}).items()]
        if cells:
            orders.append([name, "; ".join(cells)])
    if orders:
        lines += ["Observed order (slope of log error against log dt; 'exact to rounding': every error < 1e-12):",
                  "", md_table(["case", "order per method"], orders)]
    return "\n".join(lines)
