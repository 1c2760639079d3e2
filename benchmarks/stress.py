"""The stability suite: long runs, piles, fast particles, bad frame times, big dt, NaN.

``lawine bench stress`` runs each case at full size and prints a table
(case, steps, result, worst figure); ``tests/bench/test_stress.py`` runs the
same functions at a small size. A case *passes* when its invariant holds:

``bounce-drift`` / ``bounce-drift-symplectic`` / ``rest-drift``
    100,000 steps of a perfectly elastic ball bouncing on flat ground (exact
    scheme, then symplectic Euler), and of a ball resting on it (both). Worst
    figure: the largest relative energy drift ``|E - E0| / E0`` (1e-9 passes: rounding is 1e-13).
    The energy compared is the one the integrator keeps: K + U for the exact
    scheme, and for semi-implicit (symplectic) Euler the
    *shadow energy* ``K + U + 1/2 h m (v . g)`` -- with v' = v + g h,
    x' = x + v' h the plain K + U changes by -m |g|^2 h^2 / 2 each flight step
    while this sum is kept exactly, so only that one shows real drift.
``pile``
    10k particles dropped into a bowl (broadphase, narrowphase, terrain and
    sleep, as a scene runs them) and left to settle for 8 s; over the next 2 s
    the kinetic energy per particle must stay below 1e-3 m g r (a pile that
    "boils" fails). Sleepers have no velocity, so the pile is then woken (sleep
    switched off) and watched 2 s more against the same bound: a pile put to
    sleep before it was at rest falls on. (The narrowphase keeps the sleepers'
    impulses here, ``keep_sleeping``, so the woken pile starts from its support
    forces: started cold, a 10k pile sags past the bound.) ``pile-awake``: the same without the
    sleep system, so the contact solver alone has to hold the pile still.
``fast-10x`` / ``fast-100x``
    particles at 10 and 100 times a typical avalanche speed (5 m/s) hitting the
    terrain and each other. At one substep the narrowphase must refuse the
    scene with a message asking for substeps (a particle would move more than
    its radius per substep); with the substeps that message asks for, count how
    many end up in the ground (centre below 0.99 r: sunk into it, or tunnelled
    through) and how many are lost (non-finite, or removed from the scene).
``clock-spikes``
    frame times 0, negative, 10 s, NaN and inf fed to
    :meth:`engine.clock.FixedClock.advance` of a running scene: never more than
    ``max_steps`` steps, bad frames counted, state finite.
``dt-sweep``
    dt grown geometrically up to 1 s (the largest a scene accepts) for every
    integrator scheme on stiff linear drag (k = 20 1/s, closed form) and on a
    ball resting on the ground: the first dt at which each is more than 5 %
    off, and the first at which it is unstable (the error grew). Explicit and
    symplectic Euler must turn unstable at the first dt above k h = 2 (their
    amplification factor is 1 - k h); the exact scheme must never break.
``nan-guard``
    a NaN written into a particle's velocity must make the guard system raise
    :class:`engine.errors.NonFiniteStateError` on the next step.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.accuracy import G, _toml, drag_params, flat_ground_entity, heightfield_entity, linear_drag_position
from benchmarks.timing import say, show

__all__ = ["CASES", "StressResult", "run", "shadow_energy"]

#: m/s, a typical speed of a dense avalanche particle (the 10x / 100x cases scale it)
TYPICAL_SPEED = 5.0


@dataclass
class StressResult:
    case: str
    steps: int
    #: "pass", "fail", or "n/a" (a system it needs does not exist yet)
    result: str
    #: the one figure that decides, as text: "drift 3.1e-12", "2 below terrain"
    worst: str
    details: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def passed(self) -> bool:
        return self.result == "pass"

    def row(self) -> dict[str, Any]:
        return {"case": self.case, "steps": self.steps, "result": self.result, "worst": self.worst,
                "seconds": round(self.seconds, 3)}


def _unavailable(case: str, systems: tuple[str, ...]) -> StressResult | None:
    from engine.plugins import PluginError, load_system

    missing = []
    for name in systems:
        try:
            load_system(name)
        except (PluginError, ImportError):
            missing.append(name)
    if missing:
        return StressResult(case, 0, "n/a", f"not available yet (needs {', '.join(missing)})")
    return None


def _scene(text: str, name: str):
    from engine.scene import Scene

    return Scene.from_toml(text, path=f"<stress:{name}>")


def shadow_energy(scene: Any, scheme: str) -> float:
    """The energy the integrator conserves in uniform gravity, J.

    exact: K + U. symplectic Euler: K + U + 1/2 h m (v . g). explicit Euler:
    K + U - 1/2 h m (v . g). h is the substep, U = -m g . x.
    """
    k, u = scene.energy()
    coef = {"exact": 0.0, "symplectic-euler": 0.5, "euler": -0.5}[scheme]
    if coef == 0.0:
        return k + u
    h = scene.dt / scene.substeps
    term = 0.0
    for block in scene.blocks():
        n = block.count
        term += float(block.mass[:n] @ (block.velocity[:n] @ scene.gravity))
    return k + u + coef * h * term


# -- long runs: energy drift ----------------------------------------------------------------------
BALL_R = 0.1


def _ball_scene(height: float, scheme: str, dt: float, restitution: float = 1.0) -> str:
    return (
        f'[scene]\nname = "drift"\ndt = {dt!r}\n'
        f'[systems.gravity]\n[systems.integrate]\nscheme = "{scheme}"\n[systems.terrain]\n'
        + flat_ground_entity(size=4.0)
        + '[[entities]]\nname = "ball"\n[entities.particles]\n'
        f"position = [[0.0, {height + BALL_R!r}, 0.0]]\nradius = {BALL_R!r}\nmass = 1.0\n"
        f"restitution = {restitution!r}\nfriction = 0.0\n"
    )


def energy_drift(case: str, steps: int, height: float, schemes: tuple[str, ...] = ("exact", "symplectic-euler"),
                 dt: float = 1.0 / 120.0, tolerance: float = 1e-9) -> StressResult:
    """Run ``steps`` steps per scheme sampling the conserved energy; worst relative drift."""
    na = _unavailable(case, ("gravity", "integrate", "terrain"))
    if na:
        return na
    details: dict[str, Any] = {}
    worst = 0.0
    finite = True
    chunk = max(1, steps // 500)  # sample 500 times over the run
    for scheme in schemes:
        scene = _scene(_ball_scene(height, scheme, dt), case)
        try:
            e0 = shadow_energy(scene, scheme)
            drift = 0.0
            done = 0
            while done < steps:
                n = min(chunk, steps - done)
                scene.step(n)
                done += n
                e = shadow_energy(scene, scheme)
                if not math.isfinite(e):
                    finite = False
                    drift = math.inf
                    break
                drift = max(drift, abs(e - e0) / abs(e0))
            y = float(scene.snapshot()["position"][0, 1])
        finally:
            scene.close()
        details[scheme] = {"drift": drift, "final_y": y, "E0": e0}
        worst = max(worst, drift)
    ok = finite and worst <= tolerance
    return StressResult(case, steps, "pass" if ok else "fail", f"energy drift {worst:.2e}", details)


def bounce_drift(steps: int = 100_000, scheme: str = "exact") -> StressResult:
    """An elastic ball (e = 1) bouncing on flat ground from 1 m."""
    case = "bounce-drift" if scheme == "exact" else f"bounce-drift-{scheme.split('-')[0]}"
    return energy_drift(case, steps, height=1.0, schemes=(scheme,))


def rest_drift(steps: int = 100_000) -> StressResult:
    """A ball resting on flat ground: the energy (all potential) must not creep."""
    return energy_drift("rest-drift", steps, height=0.0)


# -- a settled pile -------------------------------------------------------------------------------
def _bowl(radius: float, depth: float, cells: int) -> tuple[np.ndarray, float, float]:
    """Heights (nz, nx) of the bowl y = depth (r / radius)^2 over [-radius, radius]^2."""
    xs = np.linspace(-radius, radius, cells + 1)
    xx, zz = np.meshgrid(xs, xs)
    return depth * (xx**2 + zz**2) / radius**2, float(xs[1] - xs[0]), -radius


def pile_scene(n: int, r: float = 0.1, seed: int = 3, sleep: bool = True) -> str:
    side = math.ceil(n ** (1 / 3) * 1.0)
    spacing = 2.2 * r
    bowl_r = max(2.0, 1.2 * side * spacing)
    heights, cell, origin = _bowl(bowl_r, 0.5 * bowl_r, 32)
    rng = np.random.default_rng(seed)
    i = np.arange(n)
    lattice = np.stack([i % side, i // (side * side), (i // side) % side], axis=1).astype(float)
    pos = (lattice - [(side - 1) / 2, 0.0, (side - 1) / 2]) * spacing
    pos[:, 1] += 0.5 * bowl_r * 0.3 + r
    pos += rng.uniform(-0.05 * r, 0.05 * r, pos.shape)
    rows = ", ".join(_toml([round(float(c), 6) for c in p]) for p in pos)
    return (
        f'[scene]\nname = "pile"\ndt = {1 / 120!r}\nsubsteps = 2\n'
        "[systems.gravity]\n[systems.integrate]\n[systems.broadphase]\n[systems.narrowphase]\n"
        # (keep_sleeping: woken for the second watch, the pile starts from its support forces; cold, it
        # would sag, which says nothing about whether it was at rest when it slept)
        + ("keep_sleeping = true\n" if sleep else "")
        + "[systems.terrain]\n" + ("[systems.sleep]\n" if sleep else "")
        + heightfield_entity(heights, cell, origin, origin)
        + f'[[entities]]\nname = "snow"\n[entities.particles]\nposition = [{rows}]\nradius = {r!r}\n'
        "restitution = 0.1\nfriction = 0.5\n"
    )


def pile(n: int = 10_000, settle_s: float = 6.0, watch_s: float = 2.0, sleep: bool = True) -> StressResult:
    """Drop n particles into a bowl, let them settle, then watch the kinetic energy stay near zero.

    With ``sleep = False`` nothing is put to sleep: the contact solver alone must hold the pile still.
    """
    case = "pile" if sleep else "pile-awake"
    na = _unavailable(case, ("gravity", "integrate", "broadphase", "narrowphase", "terrain"))
    if na:
        return na
    scene = _scene(pile_scene(n, sleep=sleep), case)
    try:
        settle = round(settle_s / scene.dt)
        watch = round(watch_s / scene.dt)
        scene.step(settle)
        r = float(scene.snapshot()["radius"].mean())
        m = float(scene.snapshot()["mass"].mean())
        scale = m * G * r  # J: the energy to lift one particle by its radius
        def watched() -> float:  # the largest KE per particle over the watch, in m g r
            worst = 0.0
            for _ in range(20):
                scene.step(max(1, watch // 20))
                k, _ = scene.energy()
                worst = max(worst, k / (scene.particle_count * scale))
            return worst

        worst = watched()
        woken = None
        if sleep:  # a sleeper's velocity is zero by definition: wake the pile and watch it again, so a
            # pile put to sleep before it was at rest (frozen mid-settle) moves, and fails
            scene.schedule.set_enabled("sleep", False)
            woken = watched()
        snap = scene.snapshot()
        finite = bool(np.isfinite(snap["position"]).all())
    finally:
        scene.close()
    ok = finite and max(worst, woken or 0.0) < 1e-3
    figure = f"KE/particle {worst:.2e} m g r" + ("" if woken is None else f", {woken:.2e} once woken")
    return StressResult(case, settle + watch * (2 if sleep else 1), "pass" if ok else "fail", figure,
                        {"n": n, "ke_per_mgr": worst, "ke_per_mgr_woken": woken, "finite": finite})


# -- fast particles -------------------------------------------------------------------------------
def fast_scene(n: int, speed: float, substeps: int = 1, seed: int = 5) -> str:
    """n particles 1-3 m above a flat 400 m square, aimed down (and so at each other) at ``speed`` m/s."""
    rng = np.random.default_rng(seed)
    pos = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(1.0, 3.0, n), rng.uniform(-5, 5, n)])
    direction = rng.normal(size=(n, 3))
    direction[:, 1] = -np.abs(direction[:, 1]) - 0.5        # all heading down
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    vel = direction * speed
    rows = ", ".join(_toml([round(float(c), 6) for c in p]) for p in pos)
    vrows = ", ".join(_toml([round(float(c), 6) for c in v]) for v in vel)
    return (
        f'[scene]\nname = "fast"\ndt = {1 / 120!r}\nsubsteps = {substeps}\n'
        "[systems.gravity]\n[systems.integrate]\n[systems.broadphase]\n[systems.narrowphase]\n"
        '[systems.terrain]\noutside = "ignore"\n'
        + flat_ground_entity(size=2 * FAST_HALF, cell=4.0)
        + f'[[entities]]\nname = "fast"\n[entities.particles]\nposition = [{rows}]\nvelocity = [{vrows}]\n'
        f"radius = {FAST_R!r}\nrestitution = 0.5\nfriction = 0.3\n"
    )


FAST_R = 0.1  # m
FAST_HALF = 200.0  # m, half the side of the flat ground (outside it particles fly on: outside = "ignore")


def fast(factor: float, n: int = 2000, seconds: float = 1.0) -> StressResult:
    """Fast particles: refused at substeps = 1 with a clear message, then run with the substeps it asks for."""
    case = f"fast-{factor:g}x"
    na = _unavailable(case, ("gravity", "integrate", "broadphase", "narrowphase", "terrain"))
    if na:
        return na
    from engine.errors import SceneError

    speed = factor * TYPICAL_SPEED
    dt = 1 / 120
    # 1. at one substep a particle moves more than its radius per substep: the scene must say so
    refused = ""
    try:
        _scene(fast_scene(n, speed, 1), case).close()
    except SceneError as err:
        refused = str(err).splitlines()[0]
    # 2. with the substeps that keep v h below the radius (5 % margin for gravity's speed-up)
    substeps = max(1, math.ceil(1.05 * speed * dt / FAST_R))
    scene = _scene(fast_scene(n, speed, substeps), case)
    try:
        steps = round(seconds / scene.dt)
        worst_below = 0
        for _ in range(steps):
            scene.step(1)
            now = scene.snapshot()
            x = now["position"]
            # flat ground at y = 0 over |x|, |z| <= 200 m: a centre below it has tunnelled through, and
            # one below r (1 % of it for rounding and the contacts' slop) is in the ground
            over = (np.abs(x[:, 0]) <= FAST_HALF) & (np.abs(x[:, 2]) <= FAST_HALF)
            sunk = x[:, 1] < 0.99 * now["radius"]
            worst_below = max(worst_below, int(np.count_nonzero(over & sunk)))
        snap = scene.snapshot()
        finite = np.isfinite(snap["position"]).all(axis=1) & np.isfinite(snap["velocity"]).all(axis=1)
        lost = (n - scene.particle_count) + int(np.count_nonzero(~finite))
    finally:
        scene.close()
    problems = []
    if worst_below:
        problems.append(f"{worst_below} below terrain")
    if lost:
        problems.append(f"{lost} lost")
    if factor > 1 and "substeps" not in refused:
        problems.append("one substep was not refused with a message naming substeps")
    worst = f"{worst_below} below terrain, {lost} lost (at the {substeps} substeps asked for)"
    return StressResult(case, steps * substeps, "fail" if problems else "pass", worst, {
        "n": n, "speed": speed, "substeps": substeps, "below_terrain_max": worst_below, "lost": lost,
        "refused_at_one_substep": refused})


# -- frame-time spikes ----------------------------------------------------------------------------
SPIKES = (0.0, -1.0, 10.0, float("nan"), float("inf"), -float("inf"), 1e-9, 0.25)


def clock_spikes() -> StressResult:
    """Feed bad frame times to a running scene's FixedClock; the scene must stay sane."""
    case = "clock-spikes"
    scene = _scene(
        '[scene]\nname = "spikes"\ndt = 0.01\n[systems.gravity]\n[systems.integrate]\n'
        '[[entities]]\nname = "b"\n[entities.particles]\nposition = [[0.0, 10.0, 0.0]]\n', case)
    problems = []
    try:
        clock = scene.clock
        per_frame = []
        for elapsed in SPIKES:
            n = clock.advance(elapsed)
            per_frame.append(n)
            if not (0 <= n <= clock.max_steps):
                problems.append(f"advance({elapsed}) paid {n} steps")
            scene.step(n)
            if not (math.isfinite(clock.accumulator) and 0.0 <= clock.accumulator < clock.dt + 1e-12):
                problems.append(f"accumulator {clock.accumulator} after advance({elapsed})")
        bad = sum(1 for e in SPIKES if not math.isfinite(e) or e < 0)
        if clock.bad_frames != bad:
            problems.append(f"bad_frames {clock.bad_frames}, expected {bad}")
        snap = scene.snapshot()
        if not np.isfinite(snap["position"]).all():
            problems.append("state not finite")
        # the simulated time is exactly what the clock paid out
        if not math.isclose(scene.time, clock.sim_time, rel_tol=1e-12, abs_tol=1e-12):
            problems.append(f"scene time {scene.time} != clock sim time {clock.sim_time}")
    finally:
        scene.close()
    return StressResult(case, sum(per_frame), "fail" if problems else "pass",
                        "; ".join(problems) or f"max {max(per_frame)} steps per frame",
                        {"spikes": [str(s) for s in SPIKES], "steps": per_frame})


# -- dt sweep -------------------------------------------------------------------------------------
STIFF_K = 20.0  # 1/s: explicit schemes break at h > 2/k = 0.1 s


def _stiff_scene(scheme: str, dt: float) -> str:
    return (
        f'[scene]\nname = "stiff"\ndt = {dt!r}\n'
        f'[systems.gravity]\n[systems.drag]\n{_drag_lines(STIFF_K)}\n[systems.integrate]\nscheme = "{scheme}"\n'
        '[[entities]]\nname = "b"\n[entities.particles]\nposition = [[0.0, 0.0, 0.0]]\n'
        "velocity = [[30.0, 0.0, 0.0]]\nmass = 1.0\n"
    )


def _drag_lines(k: float) -> str:
    return "\n".join(f"{key} = {_toml(v)}" for key, v in drag_params(linear=k).items())


def stiff_drag_check(scheme: str, dt: float, duration: float = 2.0) -> tuple[bool, bool]:
    """(stable, accurate) of ``scheme`` at ``dt`` on dv/dt = g - k v, from 30 m/s.

    stable: the deviation from the terminal velocity has not grown (finite, |v - v_inf| <= |v0 - v_inf|).
    accurate: v within 5 % of the terminal speed and x within 5 % of the distance travelled, after ``duration``.
    """
    scene = _scene(_stiff_scene(scheme, dt), "dt-sweep")
    try:
        scene.step(max(1, math.ceil(duration / dt)))
        t = scene.time
        x = scene.snapshot()["position"][0]
        v = scene.snapshot()["velocity"][0]
    finally:
        scene.close()
    g = np.array([0.0, -G, 0.0])
    v0 = np.array([30.0, 0.0, 0.0])
    vinf = g / STIFF_K
    v_exact = vinf + (v0 - vinf) * math.exp(-STIFF_K * t)
    x_exact = linear_drag_position(np.zeros(3), v0, g, STIFF_K, t)
    finite = bool(np.isfinite(x).all() and np.isfinite(v).all())
    stable = finite and float(np.linalg.norm(v - vinf)) <= float(np.linalg.norm(v0 - vinf))
    accurate = (finite and float(np.linalg.norm(v - v_exact)) < 0.05 * float(np.linalg.norm(vinf))
                and float(np.linalg.norm(x - x_exact)) < 0.05 * float(np.linalg.norm(x_exact)))
    return stable, accurate


def _resting_steps(dt: float, seconds: float = 5.0) -> tuple[int, int]:
    """(samples, steps between them) of :func:`resting_check`: about ``seconds`` s in 50 samples."""
    steps = max(1, math.ceil(seconds / dt))
    return min(steps, 50), max(1, steps // 50)


def resting_check(scheme: str, dt: float, seconds: float = 5.0) -> tuple[bool, bool]:
    """(stable, accurate) of a ball at rest on the ground: within r of rest / within r/10, never NaN."""
    scene = _scene(_ball_scene(0.0, scheme, dt, restitution=0.0), "dt-sweep")
    try:
        samples, every = _resting_steps(dt, seconds)
        worst = 0.0
        for _ in range(samples):
            scene.step(every)
            y = float(scene.snapshot()["position"][0, 1])
            worst = max(worst, abs(y - BALL_R) if math.isfinite(y) else math.inf)
    finally:
        scene.close()
    return worst <= BALL_R, worst <= 0.1 * BALL_R


def dt_sweep(dts: tuple[float, ...] | None = None) -> StressResult:
    """Per scheme: the first dt where the result is no longer accurate, and where it becomes unstable."""
    case = "dt-sweep"
    dts = dts or tuple(float(x) for x in np.geomspace(1e-3, 1.0, 16))
    schemes = ("exact", "symplectic-euler", "euler")
    details: dict[str, Any] = {"dts": list(dts)}
    problems = []
    summary = []
    checks: list[tuple[str, tuple[str, ...], Callable[[str, float], tuple[bool, bool]]]] = [
        ("stiff-drag", ("gravity", "drag", "integrate"), stiff_drag_check),
        ("resting", ("gravity", "integrate", "terrain"), resting_check),
    ]
    # the steps each check runs at dt (for the table's steps column)
    ran: dict[str, Callable[[float], int]] = {
        "stiff-drag": lambda dt: max(1, math.ceil(2.0 / dt)),
        "resting": lambda dt: math.prod(_resting_steps(dt)),
    }
    steps = 0
    for label, needs, check in checks:
        if _unavailable(case, needs):
            details[label] = "not available yet"
            summary.append(f"{label}: n/a")
            continue
        details[label] = {}
        for scheme in schemes:
            inaccurate = unstable = None
            for dt in dts:
                stable, accurate = check(scheme, dt)
                steps += ran[label](dt)
                if not accurate and inaccurate is None:
                    inaccurate = dt
                if not stable and unstable is None:
                    unstable = dt
            details[label][scheme] = {"inaccurate_from": inaccurate, "unstable_from": unstable}
        verdicts = []
        for scheme, d in details[label].items():
            if d["unstable_from"] is not None:
                verdicts.append(f"{scheme} unstable from {d['unstable_from']:.3g} s")
            elif d["inaccurate_from"] is not None:
                verdicts.append(f"{scheme} >5% off from {d['inaccurate_from']:.3g} s")
            else:
                verdicts.append(f"{scheme} ok to {dts[-1]:.3g} s")
        summary.append(f"{label}: " + ", ".join(verdicts))
        if label == "stiff-drag":
            # must hold: the exact scheme never breaks; the Euler schemes' amplification factor
            # 1 - k h leaves the unit circle at h = 2/k, so they must turn unstable there (one grid step)
            limit = 2.0 / STIFF_K
            if details[label]["exact"]["unstable_from"] or details[label]["exact"]["inaccurate_from"]:
                problems.append("exact scheme broke on stiff drag")
            for scheme in ("symplectic-euler", "euler"):
                u = details[label][scheme]["unstable_from"]
                below = [dt for dt in dts if dt <= limit]
                above = [dt for dt in dts if dt > limit]
                if (above and u != above[0]) or (not above and u is not None) or (u is not None and u in below):
                    problems.append(f"{scheme}: unstable from {u}, expected the first dt above 2/k = {limit:.3g} s")
        elif "exact" in details[label] and details[label]["exact"]["unstable_from"] is not None:
            # the resting contact: the exact scheme must hold it at every dt too (the Euler schemes are
            # reported, not judged: how far they hold is what the sweep finds out)
            problems.append(f"exact scheme broke on {label} from dt = {details[label]['exact']['unstable_from']:.3g} s")
    if all(isinstance(details.get(lbl), str) for lbl, _, _ in checks):
        return StressResult(case, 0, "n/a", "not available yet (needs drag or terrain)", details)
    return StressResult(case, steps, "fail" if problems else "pass", "; ".join(problems or summary), details)


# -- NaN guard ------------------------------------------------------------------------------------
def nan_guard() -> StressResult:
    case = "nan-guard"
    na = _unavailable(case, ("gravity", "integrate", "guard"))
    if na:
        return na
    from engine.errors import NonFiniteStateError

    scene = _scene(
        '[scene]\nname = "nan"\ndt = 0.01\n[systems.gravity]\n[systems.integrate]\n[systems.guard]\n'
        '[[entities]]\nname = "b"\n[entities.particles]\nposition = [[0.0, 1.0, 0.0], [1.0, 1.0, 0.0]]\n', case)
    try:
        scene.step(3)
        scene.blocks()[0].velocity[1, 1] = math.nan
        try:
            scene.step(1)
        except NonFiniteStateError as err:
            return StressResult(case, 4, "pass", f"caught: {str(err).splitlines()[0][:80]}")
        return StressResult(case, 4, "fail", "NaN not caught by the guard")
    finally:
        scene.close()


# -- the suite ------------------------------------------------------------------------------------
#: name -> (full-size call, small-size call for tests)
CASES: dict[str, tuple[Callable[[], StressResult], Callable[[], StressResult]]] = {
    "bounce-drift": (lambda: bounce_drift(100_000), lambda: bounce_drift(3_000)),
    "bounce-drift-symplectic": (lambda: bounce_drift(100_000, "symplectic-euler"),
                                lambda: bounce_drift(3_000, "symplectic-euler")),
    "rest-drift": (lambda: rest_drift(100_000), lambda: rest_drift(3_000)),
    "pile": (lambda: pile(10_000, settle_s=8.0), lambda: pile(300, settle_s=5.0, watch_s=1.0)),
    "pile-awake": (lambda: pile(10_000, settle_s=8.0, sleep=False),
                   lambda: pile(300, settle_s=5.0, watch_s=1.0, sleep=False)),
    "fast-10x": (lambda: fast(10, n=5000), lambda: fast(10, n=300, seconds=0.5)),
    "fast-100x": (lambda: fast(100, n=5000), lambda: fast(100, n=300, seconds=0.5)),
    "clock-spikes": (clock_spikes, clock_spikes),
    "dt-sweep": (dt_sweep, lambda: dt_sweep(tuple(float(x) for x in np.geomspace(1e-2, 1.0, 8)))),
    "nan-guard": (nan_guard, nan_guard),
}


def run_case(name: str, quick: bool = False) -> StressResult:
    full, small = CASES[name]
    t0 = time.perf_counter()
    try:
        result = (small if quick else full)()
    except Exception as err:  # report, and go on with the other cases
        result = StressResult(name, 0, "fail", f"raised {type(err).__name__}: {str(err).splitlines()[0][:100]}")
    result.seconds = time.perf_counter() - t0
    return result


def table(results: list[StressResult]) -> str:
    head = ("case", "steps", "result", "worst figure")
    rows = [(r.case, f"{r.steps:,}", r.result, r.worst) for r in results]
    widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(head)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(c.ljust(w) for c, w in zip(row, widths)) for row in rows]
    return "\n".join(lines)


def run(args: Any, out: Path) -> int:
    """``lawine bench stress``: every case; the table on stdout, stress.json/.csv written as it goes
    (``complete: true`` once the last case is in). Not timed: ``--repeats`` does not apply."""
    from benchmarks.report import provenance, write_csv, write_json

    quick = bool(getattr(args, "quick", False))
    data = provenance("stress", {"quick": quick})
    data["planned"] = list(CASES)
    data["cases"] = []
    results: list[StressResult] = []
    for name in CASES:
        say(f"  stress {name} ...", end="\r")
        r = run_case(name, quick)
        results.append(r)
        data["cases"].append({**r.row(), "details": r.details})
        data["done"].append(name)
        data["complete"] = len(data["done"]) == len(data["planned"])  # (stress draws no figure)
        write_json(out / "stress.json", data)
        write_csv(out / "stress.csv", [x.row() for x in results])
    show(table(results))
    show(f"wrote {out / 'stress.json'}, {out / 'stress.csv'}")
    return 1 if any(r.result == "fail" for r in results) else 0


def markdown(data: dict[str, Any], links: dict[str, str]) -> str:
    from benchmarks.report import md_table

    lines = ["### Stability suite", "", f"Produced by `{data['command']}`.", ""]
    lines.append(md_table(["case", "steps", "result", "worst figure"],
                          [[c["case"], f"{c['steps']:,}", c["result"], c["worst"]] for c in data["cases"]]))
    return "\n".join(lines)
