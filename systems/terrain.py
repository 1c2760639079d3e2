"""Terrain collision: spheres against the heightfield, with restitution and Coulomb friction.

Runs in the ``collide`` stage, after integration (and after the sphere-sphere
narrowphase when the scene has one), once per substep of length h.

The surface and its normals are those of :mod:`components.terrain` (two
triangles per cell, fixed diagonal). For a particle of radius r at x:

    gap  d = (y - s(x, z)) n_y - r

where s is the surface height above the centre and n the unit normal of that
triangle. For a plane this is exactly the distance of the sphere's surface
from the plane; on a bumpy heightfield it is the distance to the plane of the
triangle under the centre (neighbouring triangles are met on later substeps,
see *Limits*), except past a convex edge of that triangle, where the plane stands
above the ground: there s and n are those of the plane through the triangle's
nearest point to the centre, square to the line between them, so d is the
distance to the triangle itself (:func:`components.terrain.support_at`). A
particle is in contact when d < 0.

The contact, per particle, as a velocity-level constraint
----------------------------------------------------------
With the normal velocity ``vn = v.n``, the normal part of gravity
``A = max(0, -g.n)`` (m/s^2 pulling into the surface) and the penetration
``delta = -d``:

1. **Time of impact.** Falling the last delta metres under A sped the particle
   up, so its normal speed when it first touched was
   ``vc = sqrt(vn^2 - 2 A delta)`` (0 if the radicand is negative), touched
   ``tau = (|vn| - vc) / A`` seconds ago.
2. **Impact** (``e vc > rest_speed + 2 A h``): the particle leaves with normal
   speed ``e vc`` and we advance it ballistically for the remaining ``tau``:
   normal offset ``e vc tau - A tau^2 / 2`` above the surface, normal velocity
   ``e vc - A tau``. The rebound is therefore exact for a ballistic particle:
   bounce heights follow ``h_n = e^(2n) h_0`` (never higher) at any dt.
   This reconstruction assumes the exact free flight of the ``exact`` scheme.
   With the textbook schemes (``symplectic-euler``, ``euler``) the rebound is
   their own reflection instead: ``vn -> -e vn`` and the particle moved back by
   ``delta + e (|vn| h - delta)``; for e = 1 that is where it was a substep
   earlier, which keeps symplectic Euler's shadow energy exactly.
3. **Resting or sliding contact** (slower approach): the particle is projected
   onto the surface along n and its normal velocity removed, a normal impulse
   per unit mass ``jn = -vn``. For a particle resting on the surface this is
   exactly gravity's normal contribution of the substep, ``A h``.
4. **Coulomb friction** on the tangential velocity ``vt``: the friction impulse
   per unit mass is bounded by ``mu jn``. If ``|vt| <= mu jn`` the particle
   sticks (``vt = 0``), else ``vt -= mu jn vt/|vt|``: friction stops a particle
   but never reverses it. In resting contact the impulse is the integral of a
   constant force over the substep, so the position is corrected by
   ``dv h / 2`` as well; a particle at rest on a plane flatter than its
   friction angle (tan t <= mu) therefore does not move at all (to rounding),
   and one sliding on a plane accelerates at exactly ``g (sin t - mu cos t)``.

Coefficients: ``e = e_particle * terrain.restitution`` and
``mu = mu_particle * terrain.friction`` (the terrain's values are factors,
default 1). Sleeping particles are skipped.

No tunnelling
-------------
A heightfield's solid is everything *below* the surface, so the end position
of a substep is tested against the surface wherever it is: a particle that
ends inside the ground is caught and put back whatever its speed (a particle
hitting at 100 m/s ends above the surface, on the rebound of step 2). To stop
a fast particle flying *through* a ridge within one substep (ending above the
ground on the far side, or inside it past the crest, where the end point's
normal would push it out on the wrong side), the substep's path longer than
cell/2 (``|v| h``) is sampled at spacing <= cell/2 (at most 256 samples: the
spacing holds for paths up to 128 cells). The path is the one integration
followed: the free-flight parabola ``x - v s + g s^2 / 2`` at time s before the
end (the straight chord ``x - v s`` for the textbook schemes). If the centre was
below the surface at a sample (the end point counts as the last one), where it
went in between that sample and the one before is found by bisection, and the
face there is the face it met (at a cliff one cell wide the sample may already
lie on the plateau above); the particle is moved back to that point, *with the
velocity it had there* (``v - g s``: moved back with its
end velocity it would touch too fast and rebound higher than it fell), and the
contact is resolved there, against the face it actually met. Unless that face is
the end point's own, give or take a DEM's rounding (unit normals within
:data:`SAME_FACE` in each component, the point within a tenth of the radius of
the end point's plane), and the surface at every later sample stays under that
plane (no ridge rising in between): then the end point's contact is the same
contact and is resolved where it is, with no time lost (a small ball sliding at
a long substep dips under a planar stretch every substep); should that leave the
centre under the surface (pushed along its face across a crease, under the next
one), the first contact is resolved instead. A particle that began resting on a
face (touching it, and moving into it no faster than gravity's pull along the normal makes in a
substep, plus the bounce threshold ``rest_speed``) dips under that face's plane on a long
substep's path: that dip is its resting contact, and only other faces count as going in (else a
ball sliding over a kink was held there substep after substep while gravity sped it up); one a
hair off a face but driving into it is swept like any other. A path that began
with the centre under the surface already crossed nothing and is not swept. A path that ends outside the
extent is swept too, along its part inside (a wall at the edge of a DEM stops
it). After the contact the position is re-projected up to twice against the
triangle now under it; a centre still under the surface after that is wedged in a
concave crease (:func:`_wedged`: lifted straight up from where the contact began until
clear of every triangle under it, its velocity into them taken off, the lift paid from
its speed, or back to where the substep began, at rest, where the speed cannot pay).

**The sides of the extent.** A particle whose substep began outside the terrain's
x-z extent and whose path crosses into it with its centre lower than the surface there,
by more than the substep's free fall so far (``|g| t_c^2 / 2``), came
in through the terrain's side (a plateau next to lower ground, a terrain flown
round and re-entered, to stay or flying through): the side is a vertical wall at
the edge, unless other terrains continue the ground beyond that edge, flush or
higher (:func:`edge_walls`: tiles of one ground meet at seams, not walls). The
path is the one integration made, even when an earlier terrain of the substep
has moved the particle since, and a wall counts only when the path met it before the earlier
terrain's contact (it then replaces that contact). So is the sweep above: a terrain after one that
moved or turned the particle sweeps the path integration made, and when that path went into it
before the end (through another face than the end point's: a ridge of an overlapping terrain) and
no later than the earlier terrain's contact happened (each terrain records when on the path its
contact was: where the centre went in or crossed a side wall, 0 for the end point's own contact)
resolves the contact there, dropping the earlier terrain's correction, unless that correction
already left the centre a radius or more in front of the face it went in through and not under
this terrain (one ground at a flush seam); otherwise it resolves its contact at the position the
particle has now. A last pass then resolves every terrain's contact at the present position
again, without sweeps or walls, for the particles a terrain moved that lie over two extents (now
or where integration left them), or over one they were not over before
(:func:`collide_terrains`; in a crease between two terrains, at long substeps, a centre can still
end under one). (A ball sliding fast on a valley terrain
meets a dam laid over it in either order of the two; at long substeps, bouncing into such a ridge
still gets through it more often with the valley listed first than on one merged terrain.)
(The allowance lets a ball sliding across a flush seam between two
terrains come in over the top, though its path dips under the seam in mid-substep
when g h^2 / 2 > r. The path's start is the one the integration scheme followed:
explicit Euler moved with the substep's start velocity.) The particle is put back a radius outside it
and its velocity into the wall reversed with restitution, instead of being lifted onto the
surface (which would gain ``m g`` times the height of the step). The wall has the terrain's
Coulomb friction: the normal impulse per unit mass ``(1 + e) |v_n|`` takes up to ``mu`` times
itself off the speed along the wall (stopping it, never reversing it). A path that passed the edge's
top within a radius met the edge's *corner* (:func:`_corner_normal`: a step lower than the centre):
this terrain's contact lifts it onto the top as usual, and then :func:`_corner` applies the corner's
impact (normal from the edge to the centre where the sphere touched it) and the climb over it, paid
from the kinetic energy; without enough of it the particle goes back to where the substep began,
outside, its motion into the side reflected as by the wall.

Threads
-------
With the scene's ``threads > 1`` the particles of a block of at least
:data:`PARALLEL_MIN` are processed in parallel (``prange``); each writes only its
own rows, so the result is bit-identical to the serial kernel (tested).

Leaving the extent
------------------
``outside = "kill"`` (default): a particle whose centre leaves the terrain's
x-z extent is removed and counted in ``block.killed["left terrain"]``.
``outside = "ignore"``: it flies on without terrain contact. Never NaN. (A particle
whose position is already NaN is left alone, for :mod:`systems.guard` to report.)
Movable particles that would *start* under a surface, or off every terrain with ``"kill"``,
are a scene error (:meth:`TerrainCollision._check_starts`). Sleeping and immovable particles
(``inv_mass`` 0: fixed obstacles, a boulder half in the ground) are left alone: the terrain
neither lifts nor kills them.

Limits
------
Only the triangle under the centre is tested each pass, so a sphere touching a
neighbouring triangle first (radius comparable to the cell, a steep crease)
meets it a substep late; radii above the cell size are rejected by
:meth:`TerrainCollision.setup`. The time-of-impact correction uses gravity
only (drag and neighbours' pushes are ignored in it).
"""

from __future__ import annotations

import math

import numpy as np

from components.particles import Collider, Elasticity, Transform, Velocity
from components.terrain import Terrain, clear_above, clear_lift, support_at, surface_at
from engine.jit import njit, prange
from engine.schema import Choice, Field, Float
from engine.system import System
from systems.gravity import acting_gravity
from systems.integrate import integration_scheme, phi_drag

#: most chord samples for the anti-tunnelling sweep per particle and substep
MAX_SWEEP_SAMPLES = 256
#: unit normals of two triangles closer than this in every component (about 0.6 degrees) count as
#: one face for the sweep: a planar stretch read from a DEM (rounded heights) is one plane
SAME_FACE = 1e-2
#: Fewest particles in a block for which ``threads > 1`` uses the parallel kernel (dense slope with
#: 2 threads: slower at 10k, faster at 20k; ``lawine bench scaling``). Same bits either way.
PARALLEL_MIN = 20_000
#: re-projections of a contact against the triangle now under the centre; a centre still under the
#: surface after them is wedged in a concave crease (:func:`_contact`, :func:`_wedged`)
REPROJECTIONS = 2
#: the reason (``block.killed``) a particle that left the terrain's extent is counted under
LEFT_TERRAIN = "left terrain"


@njit(inline="always")
def _back_along(px, py, pz, vx, vy, vz, gx, gy, gz, kr, sigma, h, scheme):  # pragma: no cover - compiled
    """Where the particle was ``sigma`` seconds before the end of the substep ``h``, and how fast, on the
    path integration followed, with the acceleration ``g`` (m/s^2) and linear drag rate ``kr`` (1/s)
    it flew with (``flight_accel``, ``flight_rate``): ``scheme`` 0 (exact) the free flight, for
    ``kr = 0`` the parabola x - v s + g s^2 / 2 and v - g s, else dv/dt = g - kr v solved backwards,

        v(-s) = v e^{kr s} - g E,   x(-s) = x - v E + g s^2 psi(kr s),   E = (e^{kr s} - 1) / kr

    (psi(z) = :func:`systems.integrate.phi_drag` at -z, the flight of
    :func:`systems.integrate.integrate_exact` run backwards; kr s capped at 50, a drag that took e^50
    of the speed off in a substep: the path back is far beyond anything the sweep could use);
    1 (symplectic Euler) the straight chord at the end velocity, x - v s; 2 (explicit Euler) the
    straight chord at the start velocity v - g h, x - (v - g h) s, and v - g s."""
    if scheme == 0 and kr > 0.0:
        z = min(kr * sigma, 50.0)
        grow = math.expm1(z) / kr  # E, s
        pos = sigma * sigma * phi_drag(-z)  # s^2
        up = math.exp(z)
        return (px - vx * grow + gx * pos, py - vy * grow + gy * pos, pz - vz * grow + gz * pos,
                vx * up - gx * grow, vy * up - gy * grow, vz * up - gz * grow)
    if scheme == 0:
        half = 0.5 * sigma * sigma
        return (px - vx * sigma + gx * half, py - vy * sigma + gy * half, pz - vz * sigma + gz * half,
                vx - gx * sigma, vy - gy * sigma, vz - gz * sigma)
    if scheme == 2:
        return (px - (vx - gx * h) * sigma, py - (vy - gy * h) * sigma, pz - (vz - gz * h) * sigma,
                vx - gx * sigma, vy - gy * sigma, vz - gz * sigma)
    return px - vx * sigma, py - vy * sigma, pz - vz * sigma, vx, vy, vz


@njit(inline="always")
def _entry(sx, sz, px, pz, x0, z0, x1, z1):  # pragma: no cover - compiled
    """Where the straight segment from (sx, sz) to (px, pz) enters the rectangle [x0, x1] x [z0, z1]
    (Liang-Barsky): (t, axis, sign) with t in [0, 1] the fraction along it, axis 0 (x) or 2 (z) the
    side it crosses, sign -1 for the low side, +1 for the high one; t = -1 when it does not enter."""
    t_in = 0.0
    t_out = 1.0
    axis = -1
    sign = 0.0
    for ax in (0, 2):
        a = sx if ax == 0 else sz
        b = px if ax == 0 else pz
        lo = x0 if ax == 0 else z0
        hi = x1 if ax == 0 else z1
        d = b - a
        if d == 0.0:
            if a < lo or a > hi:
                return -1.0, 0, 0.0
            continue
        t_lo = (lo - a) / d
        t_hi = (hi - a) / d
        side = -1.0
        if t_lo > t_hi:
            t_lo, t_hi = t_hi, t_lo
            side = 1.0
        if t_lo > t_in:
            t_in, axis, sign = t_lo, ax, side
        t_out = min(t_out, t_hi)
    if axis < 0 or t_in > t_out:
        return -1.0, 0, 0.0  # (axis < 0: it began inside)
    return t_in, axis, sign


@njit(inline="always")
def _side_hit(sx, sy, sz, svy, px, pz, heights, x0, z0, cell, ri, gy, h, scheme, py, ay, kr, vy):  # pragma: no cover
    """A particle whose substep began outside the extent (x-z) at (sx, sy, sz), moving up at ``svy``
    then, and ended at (px, py, pz) (inside, or beyond it having flown through): did it come in
    through the terrain's side, below the surface? Returns (hit, axis, sign, t_c): the side it came
    through (axis 0 for x, 2 for z; sign -1 for the low edge, +1 for the high one).

    Where its x-z path (straight in a substep) crosses the edge, at time t_c into the substep, it
    was at the height of its path there (the parabola, or the chord of the textbook schemes); it came
    through the side when its centre was lower than the surface just inside the edge by more than
    |g_y| t_c^2 / 2, what the substep's free fall took it down before the contact it was in could hold
    it up (a ball sliding across a flush seam between two terrains dips in mid-substep when g h^2 / 2
    is large, and came in over the top). Also returns ``t_c`` (s), the centre's height over the
    edge's top there plus that allowance (m; inf off the surface; the corner's geometry,
    :func:`_corner_normal`), the top's height there (m) and its unit normal's components along the
    crossing axis and y.
    (``ay``, ``kr``: the vertical acceleration and the drag rate of the flight; with drag the height
    on the path is found back from the end, at ``py`` moving at ``vy``: :func:`_back_along`.)"""
    nz, nx = heights.shape
    x1 = x0 + (nx - 1) * cell
    z1 = z0 + (nz - 1) * cell
    t, axis, sign = _entry(sx, sz, px, pz, x0, z0, x1, z1)
    if t < 0.0:
        return False, 0, 0.0, 0.0, math.inf, 0.0, 0.0, 1.0
    inset = 1e-9 * cell
    ex = min(max(sx + t * (px - sx), x0 + inset), x1 - inset)
    ez = min(max(sz + t * (pz - sz), z0 + inset), z1 - inset)
    tc = t * h
    if scheme != 0:
        ey = sy + t * (py - sy)
    elif kr > 0.0:
        _, ey, _, _, _, _ = _back_along(0.0, py, 0.0, 0.0, vy, 0.0, 0.0, ay, 0.0, kr, h - tc, h, 0)
    else:
        ey = sy + svy * tc + 0.5 * ay * tc * tc
    ok, es, enx, eny, enz = surface_at(heights, x0, z0, cell, ex, ez)
    dip = 0.5 * abs(gy) * tc * tc
    above = ey - es if ok else math.inf  # the centre's height over the edge's top where it crossed, m
    return ok and above < -dip, axis, sign, tc, above + dip, es, (enx if axis == 0 else enz), eny


@njit(inline="always")
def _went_in(ok, qx, qy, qz, qs, qnx, qny, qnz, rests, sx, s0, sz, n0x, n0y, n0z, tol):  # pragma: no cover
    """Whether a point q of the substep's path (surface height qs and unit normal qn there, ``ok``:
    inside the extent) is inside the solid, and in a face the particle did not begin resting on
    (``rests``: it began touching the face through (sx, s0, sz) with normal n0; a point under that
    face's plane, within ``tol``, is its resting contact's dip)."""
    if not (ok and qy < qs):
        return False
    if not rests:
        return True
    same = (abs(qnx - n0x) <= SAME_FACE and abs(qny - n0y) <= SAME_FACE and abs(qnz - n0z) <= SAME_FACE
            and abs(qs - (s0 - (n0x * (qx - sx) + n0z * (qz - sz)) / n0y)) <= tol)
    return not same


@njit(inline="always")
def _under_plane(qx, qz, qs, px, s, pz, nx, ny, nz, tol):  # pragma: no cover - compiled
    """Whether the surface point (qx, qs, qz) lies no more than ``tol`` (m) above the plane through
    (px, s, pz) with unit normal n (the end point's triangle), measured vertically."""
    return qs <= s - (nx * (qx - px) + nz * (qz - pz)) / ny + tol


@njit(inline="always")
def _contact(px, py, pz, vx, vy, vz, s, nx, ny, nz, ri, e_i, mu_i, heights, x0, z0, cell, e_fac, mu_fac,
             gx, gy, gz, h, rest_speed, ballistic, kr, began):  # pragma: no cover - compiled
    """The contact of a particle at p (inside the extent) with the triangle under it (height s,
    unit normal n): impact or rest, friction, and the re-projection. Returns (p, v). ``kr``: the
    linear drag rate (1/s) its flight had (the resting friction's share of the substep's motion);
    ``began``: where its substep began (x, y, z), for a wedge (:func:`_wedged`)."""
    d = (py - s) * ny - ri
    if d >= 0.0:
        return px, py, pz, vx, vy, vz
    start = (px, py, pz, vx, vy, vz)  # (for a wedge: see the re-projection below)
    delta = -d
    vn = vx * nx + vy * ny + vz * nz
    pull = -(gx * nx + gy * ny + gz * nz)  # A, m/s^2 into the surface
    if pull < 0.0:
        pull = 0.0
    push = delta  # how far to move along n
    jn = 0.0  # normal velocity change (impulse per unit mass), m/s
    resting = True
    tau = 0.0  # an impact's time since touch (s): friction acted then, not now
    if vn < 0.0 and not ballistic:
        # the textbook schemes' reflection: v_n -> -e v_n, and the normal coordinate moved back by
        # e of the substep's travel, push = delta + e (|v_n| h - delta). For e = 1 this returns the
        # particle to where it was a substep earlier, which keeps symplectic Euler's shadow energy
        # 1/2 v^2 + A y - 1/2 h A v_n exactly over the bounce (the ballistic reconstruction below
        # would lose about 3 % per bounce with that integrator).
        e = e_i * e_fac
        if bounces(e, -vn, pull, h, rest_speed):
            resting = False
            travel = -vn * h
            push = delta + e * (travel - delta) if travel > delta else delta
            jn = -(1.0 + e) * vn
        else:
            jn = -vn
    elif vn < 0.0:
        e = e_i * e_fac
        vc = touch_speed(-vn, delta, pull)
        if bounces(e, vc, pull, h, rest_speed):
            # impact: leave at e*vc, advanced ballistically for the time since first touch
            resting = False
            tau = time_since_touch(-vn, vc, delta, h)
            un, off = rebound_from_touch(-vn, vc, delta, pull, e, h)
            push = delta + off
            jn = un - vn
        else:
            jn = -vn  # resting/sliding: remove the normal velocity
    px += push * nx
    py += push * ny
    pz += push * nz
    vx += jn * nx
    vy += jn * ny
    vz += jn * nz
    # -- Coulomb friction on the tangential velocity --------------------------------------
    if jn > 0.0:
        wn = vx * nx + vy * ny + vz * nz
        tx = vx - wn * nx
        ty = vy - wn * ny
        tz = vz - wn * nz
        if tau > 0.0:
            # an impact: the friction impulse acted at the touch, tau ago, on the tangential velocity
            # the particle had then (gravity's tangential part has changed it since: t - g_t tau),
            # and it has flown on since with the changed velocity (the position below)
            gn = gx * nx + gy * ny + gz * nz
            tx -= (gx - gn * nx) * tau
            ty -= (gy - gn * ny) * tau
            tz -= (gz - gn * nz) * tau
        speed = math.sqrt(tx * tx + ty * ty + tz * tz)
        bound = mu_i * mu_fac * jn
        if speed <= bound:
            dvx, dvy, dvz = -tx, -ty, -tz  # stick: friction stops it, exactly
        else:
            f = bound / speed
            dvx, dvy, dvz = -f * tx, -f * ty, -f * tz
        vx += dvx
        vy += dvy
        vz += dvz
        if tau > 0.0:
            # the flight since the touch went with the velocity friction left: tau times its change
            px += tau * dvx
            py += tau * dvy
            pz += tau * dvz
        elif resting:
            # A constant force over the substep moves the position by what the same dv, as a kick
            # spread over the substep, moved it in the flight: dv h phi(kr h) / G(kr h) (h / 2
            # without drag; phi, G: systems.integrate), so a particle that friction holds on a
            # slope ends where it began, with air drag too.
            z = kr * h
            share = h * phi_drag(z) / (-math.expm1(-z) / z) if z > 0.0 else 0.5 * h  # s
            px += share * dvx
            py += share * dvy
            pz += share * dvz
    # -- re-project against the triangle now under the centre (creases, bumps) ---------------
    first = (nx, ny, nz)  # (the contact's own face)
    ok, s, nx, ny, nz = support_at(heights, x0, z0, cell, px, py, pz, ri)
    if ok and (py - s) * ny - ri < 0.0:
        return _reproject(px, py, pz, vx, vy, vz, first, (s, nx, ny, nz), start, began, heights, x0, z0, cell,
                          ri, gy)
    return px, py, pz, vx, vy, vz


@njit
def _reproject(px, py, pz, vx, vy, vz, first, under, start, began, heights, x0, z0, cell, ri,
               gy):  # pragma: no cover - compiled
    """:func:`_contact`'s re-projection, for a centre its contact left inside the triangle now under it
    (``under``: that triangle's support, ``(s, nx, ny, nz)``): out along that triangle's normal, up to
    :data:`REPROJECTIONS` times, the velocity losing its part into every face met so far, the
    contact's own (``first``) too (:func:`_into_cone`: in a V, taking it off one face at a time left
    the part into the other, and a ball sliding along a steep gully gathered speed down into it); a
    centre still under the surface then is wedged (:func:`_wedged`, from ``start``, where the contact
    began, or ``began``, where the substep did). (Half the resting contacts on a plain slope come here,
    a rounding's depth inside their own face: no array is made, and the cone of one face is its plane.)"""
    faces = (first, first, first)
    met = 1
    s, nx, ny, nz = under
    for k in range(REPROJECTIONS + 1):
        if k > 0:
            ok, s, nx, ny, nz = support_at(heights, x0, z0, cell, px, py, pz, ri)
            if not ok:
                break
        d = (py - s) * ny - ri
        if d >= 0.0:
            break
        if k == REPROJECTIONS:
            if py < surface_at(heights, x0, z0, cell, px, pz)[1]:
                # the centre still under the surface: wedged in a concave crease (a V, a pit) between
                # steep faces that push it across into each other, each push deeper under the next
                return _wedged(start, began, heights, x0, z0, cell, ri, gy)
            break  # (a sphere still overlapping a face, its centre above: the next substep's contact)
        px -= d * nx
        py -= d * ny
        pz -= d * nz
        if met == 1 and abs(nx - first[0]) + abs(ny - first[1]) + abs(nz - first[2]) < 1e-12:
            # (its own face again, or one in its plane, a rounding deep: that plane)
            wn = vx * nx + vy * ny + vz * nz
            if wn < 0.0:
                vx -= wn * nx
                vy -= wn * ny
                vz -= wn * nz
            if k == REPROJECTIONS - 1 and d > -1e-6 * ri:
                break  # (a last push by a rounding cannot leave the centre under the surface)
            continue
        face = (nx, ny, nz)
        faces = (faces[0], face if met == 1 else faces[1], face if met == 2 else faces[2])
        met += 1
        vx, vy, vz = _into_cone(vx, vy, vz, faces, met)
    return px, py, pz, vx, vy, vz


@njit
def _wedged(start, began, heights, x0, z0, cell, ri, gy):  # pragma: no cover - compiled
    """A contact wedged in a concave crease, its centre left under the surface, from where it began
    (``start``: position and velocity): the sphere is lifted straight up, the least that leaves it
    clear of every triangle under it (:func:`components.terrain.clear_lift`; up leaves every face of
    a heightfield), and its velocity loses its part into any triangle it was lifted clear of or
    touches, exactly (:func:`_into_cone`). The lift is not along the faces' normals, so it is paid
    from that speed: ``2 g t`` off ``v^2``. Where the speed cannot pay for it, the particle goes back
    to where its substep began (``began``), at rest, when it was clear there; so it only loses energy
    (no bounce, no friction in a wedge). (Where it was not, set down overlapping a face, it is lifted
    clear at rest: the one case that gains, as pushing out any overlap does.)"""
    px, py, pz, vx, vy, vz = start
    normals = np.empty((18, 3))
    lift, touching = clear_lift(heights, x0, z0, cell, px, py, pz, ri, normals)
    if lift < 0.0:
        return start
    vx, vy, vz = _into_cone(vx, vy, vz, normals, touching)
    if gy >= 0.0:
        return px, py + lift, pz, vx, vy, vz  # (no gravity pulling down: the lift costs nothing)
    speed2 = vx * vx + vy * vy + vz * vz
    left = speed2 + 2.0 * gy * lift  # (g_y < 0: the lift's cost, 2 g t per unit mass in v^2)
    if left < 0.0:
        back, _ = clear_lift(heights, x0, z0, cell, began[0], began[1], began[2], ri, normals)
        if back == 0.0:
            return began[0], began[1], began[2], 0.0, 0.0, 0.0
        # (the substep began inside too, or off this terrain: a particle set down overlapping a face
        # stayed frozen there. Lifted clear at rest, once, like any overlap pushed out)
        return px, py + lift, pz, 0.0, 0.0, 0.0
    scale = math.sqrt(left / speed2) if speed2 > 0.0 else 0.0
    return px, py + lift, pz, vx * scale, vy * scale, vz * scale


@njit(inline="always")
def _feasible(wx, wy, wz, normals, count):  # pragma: no cover - compiled
    """Whether w moves into none of the first ``count`` normals (w . n_k >= 0, to rounding)."""
    scale = 1e-12 * (abs(wx) + abs(wy) + abs(wz))
    for k in range(count):
        n = normals[k]
        if wx * n[0] + wy * n[1] + wz * n[2] < -scale:
            return False
    return True


@njit
def _into_cone(vx, vy, vz, normals, count):  # pragma: no cover - compiled
    """The velocity nearest to v that moves into none of the first ``count`` unit normals n_k (rows of
    ``normals``, an array or a tuple of 3-tuples): the Euclidean projection onto the convex cone
    ``{w : w . n_k >= 0}``. In 3-d it lies on a face of the cone: v itself, v less its part along one
    n_k, its part along the edge ``n_k x n_l`` of two, or 0; each candidate that is in the cone is
    tried and the nearest kept. It is never faster than v (a projection onto a convex set holding 0),
    so a wedged particle only loses energy."""
    if _feasible(vx, vy, vz, normals, count):
        return vx, vy, vz
    bx = by = bz = 0.0
    best = vx * vx + vy * vy + vz * vz  # (w = 0 is always in the cone)
    for k in range(count):
        n = normals[k]
        vn = vx * n[0] + vy * n[1] + vz * n[2]
        if vn >= 0.0:
            continue
        wx, wy, wz = vx - vn * n[0], vy - vn * n[1], vz - vn * n[2]
        cost = vn * vn
        if cost < best and _feasible(wx, wy, wz, normals, count):
            bx, by, bz, best = wx, wy, wz, cost
    for k in range(count):
        for m in range(k + 1, count):
            a = normals[k]
            b = normals[m]
            ux = a[1] * b[2] - a[2] * b[1]
            uy = a[2] * b[0] - a[0] * b[2]
            uz = a[0] * b[1] - a[1] * b[0]
            norm = math.sqrt(ux * ux + uy * uy + uz * uz)
            if norm < 1e-9:
                continue  # (one plane twice)
            ux, uy, uz = ux / norm, uy / norm, uz / norm
            along = vx * ux + vy * uy + vz * uz
            wx, wy, wz = along * ux, along * uy, along * uz
            cost = (vx - wx) ** 2 + (vy - wy) ** 2 + (vz - wz) ** 2
            if cost < best and _feasible(wx, wy, wz, normals, count):
                bx, by, bz, best = wx, wy, wz, cost
    return bx, by, bz


@njit(inline="always")
def _wall(px, py, pz, vx, vy, vz, axis, sign, line, e, mu):  # pragma: no cover - compiled
    """A particle that came in through a terrain's side (axis 0: x, 2: z; ``sign`` -1 the low edge, +1
    the high one): back against the wall (the centre on ``line``, a radius out), the velocity into it
    reflected with ``e``; Coulomb friction takes ``mu`` times the normal impulse per unit mass,
    ``(1 + e) |v_n|``, off the speed along the wall, clamped at zero (it stops the sliding, never
    reverses it). Returns the new (p, v)."""
    jn = 0.0  # normal impulse per unit mass, m/s
    if axis == 0:
        px = line
        if vx * sign < 0.0:
            jn = (1.0 + e) * abs(vx)
            vx = -e * vx
        ta, tb = vy, vz
    else:
        pz = line
        if vz * sign < 0.0:
            jn = (1.0 + e) * abs(vz)
            vz = -e * vz
        ta, tb = vx, vy
    slide = math.sqrt(ta * ta + tb * tb)
    if jn > 0.0 and slide > 0.0:
        keep = max(0.0, 1.0 - mu * jn / slide)
        if axis == 0:
            vy *= keep
            vz *= keep
        else:
            vx *= keep
            vy *= keep
    return px, py, pz, vx, vy, vz


@njit(inline="always")
def _corner_normal(above, svp, svy, top_p, top_y, ri):  # pragma: no cover - compiled
    """Where a particle crossing a walled side touched the edge's corner, in the crossing plane
    (coordinates p, along the crossing axis into the terrain, and y): the corner at p = 0 and the
    top's height s; the centre crossed p = 0 at ``above`` over s (the supported height: see
    :func:`_side_hit`), moving along d = (svp, svy) (the substep's start velocity, in-plane).

    The centre's path passes the corner at ``delta = |d_p| above`` (d normalised); with delta < r
    the sphere touched the corner where its centre was a radius from it, before the closest approach,
    ``sqrt(r^2 - delta^2)`` back along d; the contact normal there, from the corner to the centre, is
    ``n = (m - sqrt(r^2 - delta^2) d) / r`` (m: the corner's perpendicular to the path, towards it).
    The corner is what the sphere meets first while its centre is not over the top's plane there:
    ``n . t <= 0``, t the top's tangent into the terrain (from its normal ``(top_p, top_y)``). (Moving
    down a slope onto a tile a little higher, that touch comes after the centre crossed the edge.)
    Returns (touched, n_p, n_y, delta): touched when delta < r and the touch was the corner's, or, where
    the path says nothing (at rest, moving straight up or down, or over the top's plane), when the
    sphere overlaps the corner as its centre crosses the edge's line (``above < r``): it sits on the
    corner, n straight up (a climb onto the top is then paid from where its centre is)."""
    if not (0.0 <= above < math.inf):
        return False, 0.0, 1.0, ri
    # (a sphere over the edge's line less than a radius above its top overlaps the corner there: when the
    # path does not say where it touched (at rest, moving up or down, or over the top's plane), it
    # sits on the corner, n straight up, and a climb is paid from where its centre is)
    sits = above < ri
    dn = math.sqrt(svp * svp + svy * svy)
    if not (dn > 0.0):
        return sits, 0.0, 1.0, above if sits else ri
    dp, dy = svp / dn, svy / dn
    delta = abs(dp) * above
    if delta >= ri:
        return sits, 0.0, 1.0, above if sits else ri
    # c - k = (0, above): its part across the path, m = (c - k) - ((c - k) . d) d
    along_ck = above * dy
    mp, my = -along_ck * dp, above - along_ck * dy
    back = math.sqrt(ri * ri - delta * delta)
    n_p, n_y = (mp - back * dp) / ri, (my - back * dy) / ri
    if n_p * top_y - n_y * top_p > 0.0:  # (n . t with t = (top_y, -top_p): over the top's plane, not the corner)
        return sits, 0.0, 1.0, above if sits else ri
    return True, n_p, n_y, delta


#: A corner whose bump across the path (r - delta) is less than this share of the radius is a seam:
#: no impact, only the climb is paid for (a tile a millimetre higher is no kerb).
SEAM_BUMP = 0.1


@njit(inline="always")
def _impact(vp, vy, across, n_p, n_y, e, mu):  # pragma: no cover - compiled
    """An impact on the normal n (in the crossing plane) of velocity (vp, vy, across): approaching along
    n, ``v -= (1 + e) (v . n) n``, Coulomb friction taking up to ``mu (1 + e) |v . n|`` off the velocity
    across n (stopping it, never reversing it). Returns the new velocity."""
    vn = vp * n_p + vy * n_y
    if vn >= 0.0:
        return vp, vy, across
    jn = -(1.0 + e) * vn  # normal impulse per unit mass, m/s
    vp += jn * n_p
    vy += jn * n_y
    tn = vp * n_p + vy * n_y
    tp, ty = vp - tn * n_p, vy - tn * n_y
    slide = math.sqrt(tp * tp + ty * ty + across * across)
    if slide > 0.0:
        keep = max(0.0, 1.0 - mu * jn / slide)
        vp, vy = tn * n_p + tp * keep, tn * n_y + ty * keep
        across *= keep
    return vp, vy, across


@njit(inline="always")
def _corner(py1, axis, sign, es, sy, svx, svy, svz, oy, ovx, ovy, ovz, n_p, n_y, delta, ri, e, mu,
            gy):  # pragma: no cover - compiled
    """A particle that came in over a walled side at its corner (a step lower than its path), which this
    terrain's contact then put on the top at height ``y1``: the corner's impact and the climb. Returns
    (climbed, v): the velocity on the top, or, when it does not get up, the velocity the substep began
    with after the corner's impact (the caller puts it back where the substep began, outside).

    In the crossing plane (p into the terrain, y) the sphere touched the corner at height
    ``y_c = s + r n_y`` (:func:`_corner_normal`, normal n). Its energy there is at most what the substep
    began with (height ``sy``, velocity sv) and what integration left it, whichever is less (the
    textbook schemes' two differ), so its in-plane speed at the touch is
    ``V^2 = 2 (E_in / m - G y_c)`` (G = -g_y, the pull down; E_in the in-plane part), along the start's
    direction; the speed along the edge is kept. An approach along n is an impact (:func:`_impact`; a
    bump under ``SEAM_BUMP`` r takes none). It gets up when the velocity the impact left still carries
    it into the terrain (``V_p > 0``: a ball that bounced back off a corner nearly as high as its
    centre does not) and its kinetic energy pays for the rest of the climb, to the height the contact
    put it at: ``u^2 = |V|^2 - 2 G (y1 - y_c) >= 0``; it then goes on in the direction the impact left it,
    at speed u (a bounce off the corner of a cliff flies up, a slide over a kerb goes on over it). So
    it leaves with no more energy than it came with, less the impact's loss."""
    into = -sign
    pull = max(0.0, -gy)
    svp = into * (svx if axis == 0 else svz)  # in-plane, along p
    ovp = into * (ovx if axis == 0 else ovz)
    across = svz if axis == 0 else svx  # along the edge
    seam = ri - delta < SEAM_BUMP * ri  # (a smaller bump across the path: a seam, no impact)
    y_c = es + ri * n_y
    dn = math.sqrt(svp * svp + svy * svy)
    budget = min(0.5 * dn * dn + pull * sy, 0.5 * (ovp * ovp + ovy * ovy) + pull * oy)  # in-plane, J/kg
    speed2 = 2.0 * (budget - pull * y_c)
    if speed2 > 0.0 and dn > 0.0:
        speed = math.sqrt(speed2)
        vp, vy = speed * svp / dn, speed * svy / dn
        if not seam:
            vp, vy, across = _impact(vp, vy, across, n_p, n_y, e, mu)
        u2 = vp * vp + vy * vy - 2.0 * pull * (py1 - y_c)
        if vp > 0.0 and u2 >= 0.0:
            scale = math.sqrt(u2 / (vp * vp + vy * vy)) if vp * vp + vy * vy > 0.0 else 0.0
            return (True, *_from_plane(axis, into * vp * scale, vy * scale, across))
    # it does not get up: the impact acts on the velocity the substep began with (it goes back there)
    across = svz if axis == 0 else svx
    vp, vy = svp, svy
    if not seam:
        vp, vy, across = _impact(vp, vy, across, n_p, n_y, e, mu)
    return (False, *_from_plane(axis, into * vp, vy, across))


@njit(inline="always")
def _from_plane(axis, along, vy, across):  # pragma: no cover - compiled
    """A velocity given in a crossing's plane (``along`` the crossing axis, 0 for x or 2 for z, ``vy``,
    and ``across`` it, along the edge) as (vx, vy, vz)."""
    if axis == 0:
        return along, vy, across
    return across, vy, along


@njit
def _resolve(
    px, py, pz, vx, vy, vz, ri, e_i, mu_i, heights, x0, z0, cell, e_fac, mu_fac, gx, gy, gz, h, rest_speed,
    kill_outside, ballistic, euler, prior, walls, ox, oy, oz, ovx, ovy, ovz, ax, ay, az, kr, settling=False,
    prior_end=-1.0,
):  # pragma: no cover - compiled
    """One particle's terrain contact (centre p, velocity v, radius, restitution, friction), on scalars.

    Returns ``(kill, write, px, py, pz, vx, vy, vz, when, when_end)``: ``kill`` when it left the
    extent (and is to be killed), ``write`` when the new position and velocity are to be stored,
    ``when`` the time before the substep's end at which the contact resolved here happened on the
    path (s: where the centre went in, also for the end point's contact standing for that first
    entry; where the path crossed a side wall; else 0), ``when_end`` where on the path it placed
    the particle (the same, but 0 for the end point's contact). ``prior``, ``prior_end``: those
    times of the contact an earlier terrain of the substep resolved, or -1 when none changed the
    particle (it is *fresh*: the position and velocity are still the ones integration gave, so the
    substep's path can be rebuilt from them for the sweep). ``settling``: :func:`collide_terrains`'
    last pass, the contact at the present position only (no side walls, no sweep). ``walls``:
    which sides of the extent are walls, bits 1, 2, 4, 8 for the low-x, high-x, low-z and high-z
    edges (:func:`edge_walls`). ``o``, ``ov``: the position and velocity integration gave (the same
    as p and v for the first terrain): the side walls judge the substep's path from them, whatever
    an earlier terrain did since; ``a``, ``kr``: the acceleration (m/s^2) and linear drag rate (1/s)
    integration flew it with, which that path is rebuilt from (:func:`_back_along`). (Scalars in and
    out, with the heightfield the only array: a numba call passing several arrays costs far more than
    a resting contact's arithmetic.)
    """
    fresh = prior < 0.0
    corner = False  # the path came in over a walled side at its corner (see below)
    corner_state = (px, py, pz, vx, vy, vz)
    corner_tc = corner_sign = corner_top = corner_np = 0.0
    corner_ny = 1.0
    corner_delta = ri
    corner_axis = 0
    if not (math.isfinite(px) and math.isfinite(pz)):
        return False, False, px, py, pz, vx, vy, vz, 0.0, 0.0  # NaN: the guard's to report, not killed
    inside, s, nx, ny, nz = support_at(heights, x0, z0, cell, px, py, pz, ri)
    # where the substep began (on its path as integration made it)
    scheme = 0 if ballistic else (2 if euler else 1)
    sx, sy, sz, svx, svy, svz = _back_along(ox, oy, oz, ovx, ovy, ovz, ax, ay, az, kr, h, h, scheme)
    began_inside, s0, n0x, n0y, n0z = surface_at(heights, x0, z0, cell, sx, sz)
    # -- side: coming into the extent below the surface (to stay, or through) hits the terrain's side
    if not settling and not began_inside and not fresh and math.isfinite(px) and math.isfinite(pz):
        # an earlier terrain's contact pushed it in across the side (a resting contact's push along a
        # slope's normal, by a hair): the side is judged on the way to where it is now
        now_in, _, _, _, _ = surface_at(heights, x0, z0, cell, px, pz)
        if now_in and not surface_at(heights, x0, z0, cell, ox, oz)[0]:
            ox, oy, oz, ovx, ovy, ovz = px, py, pz, vx, vy, vz
    if not settling and not began_inside and math.isfinite(sx) and math.isfinite(sz):
        hit, axis, sign, tc, above, top, top_n, top_ny = _side_hit(sx, sy, sz, svy, ox, oz, heights, x0, z0, cell,
                                                                   ri, gy, h, scheme, oy, ay, kr, ovy)
        walled = (walls >> ((1 if sign > 0.0 else 0) + (2 if axis == 2 else 0))) & 1
        # not under the edge's top, but its path passed the edge's corner within a radius: the corner
        corner = False
        n_p, n_y, delta = 0.0, 1.0, ri
        if not hit and walled and above < math.inf:
            corner, n_p, n_y, delta = _corner_normal(above, -sign * (svx if axis == 0 else svz), svy, -sign * top_n,
                                                     top_ny, ri)
        # after an earlier terrain's contact, a wall met before it on the path replaces it, from the state
        # integration left; one met after it acts on the state that contact left, when that still lies
        # past the wall (a bounce on the floor, then the terrace's side), and not at all when that
        # contact put the particle back short of it (an earlier wall)
        apply = (hit or corner) and walled
        # where the centre goes: a radius outside the side it came through
        nrows, ncols = heights.shape
        if axis == 0:
            line = (x0 - ri) if sign < 0.0 else (x0 + (ncols - 1) * cell + ri)
        else:
            line = (z0 - ri) if sign < 0.0 else (z0 + (nrows - 1) * cell + ri)
        if apply and not fresh:
            if h - tc > prior:
                px, py, pz, vx, vy, vz = ox, oy, oz, ovx, ovy, ovz
            else:
                apply = ((px if axis == 0 else pz) - line) * sign < 0.0  # still past the wall's line
        if apply and hit:
            px, py, pz, vx, vy, vz = _wall(px, py, pz, vx, vy, vz, axis, sign, line, e_i * e_fac, mu_i * mu_fac)
            return kill_outside, True, px, py, pz, vx, vy, vz, h - tc, h - tc  # (met h - tc before the end)
        if apply:  # the corner: resolved below, once this terrain's contact has lifted it onto the top
            corner_state = (px, py, pz, vx, vy, vz)
            corner_axis, corner_sign, corner_tc = axis, sign, tc
            corner_top, corner_np, corner_ny, corner_delta = top, n_p, n_y, delta
            if not fresh:  # (the contact below works from the path integration made: it starts from there)
                prior = -1.0
                fresh = True
                ox, oy, oz, ovx, ovy, ovz = px, py, pz, vx, vy, vz
        else:
            corner = False
    # -- sweep: a fast particle's centre may have entered the solid earlier on its path, over a
    # ridge, or in the part of the path inside the extent when it ends outside (not when it began
    # under the surface already: then nothing was crossed)
    # A particle an earlier terrain of the substep moved (not ``fresh``) is swept along the path
    # integration made (o, ov), and only a point where that path went into this terrain before its end
    # (through another face than the end point's) is resolved here: else its contact with this terrain
    # is the one at the position it has now. (So a ball sliding fast on one terrain meets the ridge of
    # an overlapping one in either order of the two.)
    cp = (px, py, pz, vx, vy, vz, inside, s, nx, ny, nz)  # the particle as it is now
    if not fresh:
        px, py, pz, vx, vy, vz = ox, oy, oz, ovx, ovy, ovz
        inside, s, nx, ny, nz = support_at(heights, x0, z0, cell, px, py, pz, ri)
    cx = vx * h
    cy = vy * h
    cz = vz * h
    length = math.sqrt(cx * cx + cy * cy + cz * cz)
    shortcut = False  # the end point's contact stands for the first one met on the way
    fx = fy = fz = fvx = fvy = fvz = fs = fnx = fny = fnz = 0.0  # that first point of the path inside
    f_sigma = 0.0  # and its time before the end, s
    dipped = False  # a sample under its resting face's plane was passed over (``rests``): the first such
    dx_ = dy_ = dz_ = dvx_ = dvy_ = dvz_ = ds_ = dnx_ = dny_ = dnz_ = 0.0
    went_in = False  # the path went in before its end, through another face: resolved where it did
    if (not settling and length > 0.5 * cell and not (began_inside and sy < s0) and math.isfinite(px)
            and math.isfinite(pz)):
        k = min(int(length / (0.5 * cell)) + 1, MAX_SWEEP_SAMPLES)
        first = -1  # the first sample inside the solid
        # the end point's own contact stands for the first one when the face it went in through lies on
        # the end point's plane (normals within SAME_FACE, the point within a tenth of the radius: a
        # DEM's rounding) and the surface from there to the end stays under that plane: no ridge,
        # convex (faces turning away) or rising in between, was to be met first
        same = inside
        tol = 0.1 * ri
        # a particle that began resting on a face (touching it, give or take a tenth of its radius) dips
        # under that face's plane on a long substep's free-flight path: that is its resting contact, not
        # something it went into; only other faces count as going in (should the end point's contact
        # then leave the centre under the surface, the first point under any face is resolved instead)
        pull_depth = ri + math.sqrt(gx * gx + gy * gy + gz * gz) * h * h
        # resting means touching the face and not driving into it: the path's velocity into the face at
        # its start no more than gravity's pull along the face normal makes in a substep (plus the
        # bounce threshold); a particle a hair off a face moving into it fast is swept like any other
        _, _, _, bvx, bvy, bvz = _back_along(px, py, pz, vx, vy, vz, ax, ay, az, kr, h, h, scheme)
        into = -(bvx * n0x + bvy * n0y + bvz * n0z)
        pull0 = max(0.0, -(gx * n0x + gy * n0y + gz * n0z))
        rests = began_inside and (sy - s0) * n0y - ri <= tol and into <= pull0 * h + rest_speed
        for q in range(1, k + 1):  # (q = k: the end point itself, when nothing before it was inside)
            sigma = (1.0 - q / k) * h  # time still ahead of the sample, s
            qx, qy, qz, ux, uy, uz = _back_along(px, py, pz, vx, vy, vz, ax, ay, az, kr, sigma, h, scheme)
            ok, qs, qnx, qny, qnz = surface_at(heights, x0, z0, cell, qx, qz)
            if first < 0:
                if not dipped and rests and q < k and ok and qy < qs:
                    dipped = True  # (kept: the fallback below)
                    dx_, dy_, dz_, dvx_, dvy_, dvz_ = qx, qy, qz, ux, uy, uz
                    ds_, dnx_, dny_, dnz_ = qs, qnx, qny, qnz
                if _went_in(ok, qx, qy, qz, qs, qnx, qny, qnz, rests, sx, s0, sz, n0x, n0y, n0z, tol):
                    # centre inside the solid: it went in between this sample and the last
                    if q == k and (s - py) * ny + ri <= pull_depth:
                        # only the end point is inside, no deeper than a substep's pull explains (a resting
                        # or sliding contact, over a kink or a bump): its own contact
                        break
                    first = q
                    # where, to a thousandth of the spacing (bisection): the face it went in through is the
                    # one there (at a cliff one cell wide the sample may already lie on the plateau above)
                    lo_s = (1.0 - (q - 1) / k) * h  # outside the solid (the previous sample)
                    hi_s = sigma  # inside
                    for _ in range(10):
                        mid = 0.5 * (lo_s + hi_s)
                        mx, my, mz, _, _, _ = _back_along(px, py, pz, vx, vy, vz, ax, ay, az, kr, mid, h, scheme)
                        m_ok, ms, mnx, mny, mnz = surface_at(heights, x0, z0, cell, mx, mz)
                        if _went_in(m_ok, mx, my, mz, ms, mnx, mny, mnz, rests, sx, s0, sz, n0x, n0y, n0z, tol):
                            hi_s = mid
                        else:
                            lo_s = mid
                    qx, qy, qz, ux, uy, uz = _back_along(px, py, pz, vx, vy, vz, ax, ay, az, kr, hi_s, h, scheme)
                    ok, qs, qnx, qny, qnz = surface_at(heights, x0, z0, cell, qx, qz)
                    fx, fy, fz, fvx, fvy, fvz = qx, qy, qz, ux, uy, uz
                    fs, fnx, fny, fnz = qs, qnx, qny, qnz
                    f_sigma = hi_s
                    if (abs(qnx - nx) > SAME_FACE or abs(qny - ny) > SAME_FACE or abs(qnz - nz) > SAME_FACE
                            or _under_plane(qx, qz, qs, px, s, pz, nx, ny, nz, -tol)):
                        same = False  # another face, or a parallel one lower down (a step or a cliff below)
                else:
                    continue
            if not same:
                break
            if not ok or not _under_plane(qx, qz, qs, px, s, pz, nx, ny, nz, tol):
                same = False
                break
        if first >= 0 and not same:
            # back to where it went in, with the velocity it had there
            px, py, pz, vx, vy, vz = fx, fy, fz, fvx, fvy, fvz
            s, nx, ny, nz = fs, fnx, fny, fnz
            inside = True
            went_in = True
        shortcut = first >= 0 and same
    if not fresh and went_in:
        # ... only when the path went in here no earlier than where the earlier terrain's contact put the
        # particle on it (``prior_end``: its entry, the crossing of a wall, or the end for a contact
        # at the end point; ``1e-3 h``: the two bisections' resolution, for a flush surface met at the
        # same moment), and then when that contact left the centre under this terrain's surface
        # (it went on into this one: a dam's ridge beyond a bounce on the valley it is laid over) or
        # not a radius or more in front of the face the path went in through (else the two surfaces
        # are one ground there, a flush seam, and that contact stands)
        under = cp[6] and cp[1] < cp[7]
        kept_out = (cp[0] - fx) * fnx + (cp[1] - fs) * fny + (cp[2] - fz) * fnz >= ri
        if f_sigma < prior_end - 1e-3 * h or (kept_out and not under):
            went_in = False
    if not fresh and not went_in:  # this terrain's contact at the particle's present position
        px, py, pz, vx, vy, vz, inside, s, nx, ny, nz = cp
        shortcut = dipped = False
    # when the contact resolved here happened on the path: where the centre went in (or the first point
    # the end point's contact stands for: it is placed at the end, so a side the path crossed after
    # that acts on it there, see above), else at the end, 0; the same measure for every terrain (an
    # impact's time since its sphere touched is another moment)
    when = f_sigma if went_in or shortcut else 0.0
    if not inside:
        return kill_outside, False, px, py, pz, vx, vy, vz, 0.0, 0.0
    px1, py1, pz1, vx1, vy1, vz1 = _contact(px, py, pz, vx, vy, vz, s, nx, ny, nz, ri, e_i, mu_i, heights, x0, z0,
                                            cell, e_fac, mu_fac, gx, gy, gz, h, rest_speed, ballistic, kr,
                                            (sx, sy, sz))
    if shortcut or dipped:
        # the end point's contact stood for the first one met (or for the resting face's dip): unless it
        # left the centre under the surface (pushed along its face across a crease, deep under the next
        # one), then the first one after all
        ok, s1, _, _, _ = surface_at(heights, x0, z0, cell, px1, pz1)
        if ok and py1 < s1:
            if not shortcut:  # (the dip)
                fx, fy, fz, fvx, fvy, fvz = dx_, dy_, dz_, dvx_, dvy_, dvz_
                fs, fnx, fny, fnz = ds_, dnx_, dny_, dnz_
            px1, py1, pz1, vx1, vy1, vz1 = _contact(fx, fy, fz, fvx, fvy, fvz, fs, fnx, fny, fnz, ri, e_i, mu_i,
                                                    heights, x0, z0, cell, e_fac, mu_fac, gx, gy, gz, h,
                                                    rest_speed, ballistic, kr, (sx, sy, sz))
    if corner:
        _, cy0, _, cvx0, cvy0, cvz0 = corner_state
        ok, cvx, cvy, cvz = _corner(py1, corner_axis, corner_sign, corner_top, sy, svx, svy, svz, cy0, cvx0, cvy0,
                                    cvz0, corner_np, corner_ny, corner_delta, ri, e_i * e_fac, mu_i * mu_fac, gy)
        if ok:
            vx1, vy1, vz1 = cvx, cvy, cvz
        else:
            # it does not get up: back where the substep began (outside, a state it had), with what the
            # corner's impact left of the velocity it began with, its motion into the side reflected as
            # by a wall: its energy only falls, and a particle pressing into the corner rests there
            ax_ = sx if corner_axis == 0 else sz
            _, _, _, vx1, vy1, vz1 = _wall(sx, sy, sz, cvx, cvy, cvz, corner_axis, corner_sign, ax_, e_i * e_fac, 0.0)
            return kill_outside, True, sx, sy, sz, vx1, vy1, vz1, h - corner_tc, h - corner_tc
    return False, True, px1, py1, pz1, vx1, vy1, vz1, when, f_sigma if went_in else 0.0


@njit
def _untouched(y, s, ny, r, vx, vy, vz, h, cell):  # pragma: no cover - compiled
    """True when :func:`_resolve` would leave a particle inside the extent exactly as it is:
    a chord too short to sweep (``|v| h <= cell / 2``) and a gap ``d = (y - s) n_y - r >= 0``.

    Most particles of a pile do not touch the ground, so the kernels below test this first, in
    the loop, with the same arithmetic as :func:`_resolve`. (Scalars only: a numba call that
    passes arrays, unless inlined, costs reference counting per
    call, more than this whole test.)
    """
    if _swept(vx, vy, vz, h, cell):
        return False
    return (y - s) * ny - r >= 0.0


@njit(inline="always")
def touch_speed(approach, delta, pull):  # pragma: no cover - compiled
    """The approach speed at first touch (m/s) of a particle seen ``delta`` (m) into what it hit,
    approaching it at ``approach`` (m/s) and pulled towards it at ``pull`` (m/s^2, gravity's part
    along the normal): ``sqrt(s^2 - 2 A delta)``, 0 when the overlap is deeper than free flight
    since the touch explains. (The narrowphase's impacts use it too.)"""
    vc2 = approach * approach - 2.0 * pull * delta
    return math.sqrt(vc2) if vc2 > 0.0 else 0.0


@njit(inline="always")
def bounces(e, vc, pull, h, rest_speed):  # pragma: no cover - compiled
    """The terrain's impact test: a particle touching at ``vc`` (m/s) with restitution ``e`` bounces
    when it would leave faster than ``rest_speed`` plus what the pull takes off over two substeps
    (``2 A h``); slower, it comes to rest. (The narrowphase's ground rows use the same test.)"""
    return e * vc > rest_speed + 2.0 * pull * h


@njit(inline="always")
def time_since_touch(approach, vc, delta, h):  # pragma: no cover - compiled
    """How long ago (s, at most h) a particle now ``delta`` (m) deep, approaching at ``approach``
    (m/s), touched at ``vc`` (:func:`touch_speed`): ``tau = (s - vc) / A``, written
    ``2 delta / (s + vc)`` (no cancellation, and valid for A = 0 too)."""
    return min(2.0 * delta / (approach + vc), h)


@njit(inline="always")
def rebound_from_touch(approach, vc, delta, pull, e, h):  # pragma: no cover - compiled
    """The rebound from the moment of touch (:func:`touch_speed`), of a particle seen ``delta`` (m)
    deep at ``approach`` (m/s): it left at ``e vc`` ``tau = (s - vc) / A`` ago (written
    ``2 delta / (s + vc)``, without the cancellation, and for A = 0 too; at most h) and flew
    ballistically since. Returns (its normal speed now, m/s; how far beyond the point of touch it
    is now, m, at least 0)."""
    tau = time_since_touch(approach, vc, delta, h)
    out = e * vc
    return out - pull * tau, max(out * tau - 0.5 * pull * tau * tau, 0.0)


@njit(inline="always")
def _swept(vx, vy, vz, h, cell):  # pragma: no cover - compiled
    """Whether the substep's chord ``v h`` is longer than half a cell: then :func:`_resolve`
    sweeps it for tunnelling (the same test as there)."""
    cx = vx * h
    cy = vy * h
    cz = vz * h
    return math.sqrt(cx * cx + cy * cy + cz * cz) > 0.5 * cell


@njit(inline="always")
def _flight(fa, fk, i, gx, gy, gz):  # pragma: no cover - compiled
    """Particle i's flight: (acceleration, m/s^2; linear drag rate, 1/s), from the columns, or g and
    no drag without them."""
    if fa is None or fk is None:
        return gx, gy, gz, 0.0
    return fa[i, 0], fa[i, 1], fa[i, 2], fk[i]


@njit(inline="always")
def _untouched_at(heights, x0, z0, cell, px, py, pz, vx, vy, vz, ri, h):  # pragma: no cover - compiled
    """:func:`_untouched` for a particle at p with velocity v, when it is inside the extent."""
    inside, s, _, ny, _ = surface_at(heights, x0, z0, cell, px, pz)
    return inside and _untouched(py, s, ny, ri, vx, vy, vz, h, cell)


@njit(inline="always")
def _clear_path(clearance, heights, x0, z0, cell, path, r, i, h):  # pragma: no cover - compiled
    """Whether particle i, as integration left it (``path`` row: position, velocity), would be left alone
    (:func:`_clear`, :func:`_untouched`): its path is clear of this terrain too."""
    return _clear(clearance, heights, x0, z0, cell, path[:, :3], path[:, 3:], r, i, h) or _untouched_at(
        heights, x0, z0, cell, path[i, 0], path[i, 1], path[i, 2], path[i, 3], path[i, 4], path[i, 5], r[i], h)


@njit(inline="always")
def _clear(clearance, heights, x0, z0, cell, x, v, r, i, h):  # pragma: no cover - compiled
    """Particle i surely untouched (:func:`_untouched` would say so): clear of the surface
    (:func:`components.terrain.clear_above`) and a chord too short to sweep. (In this order: with
    the chord test first the loop ran several times slower, measured.)"""
    if not clear_above(clearance, heights, x0, z0, cell, x[i, 0], x[i, 1], x[i, 2], r[i]):
        return False
    return not _swept(v[i, 0], v[i, 1], v[i, 2], h, cell)


@njit
def collide_terrain(
    x, v, r, e_p, mu_p, asleep, heights, clearance, x0, z0, cell, e_fac, mu_fac, gx, gy, gz, h, rest_speed,
    kill_outside, ballistic=True, euler=False, walls=15, touched=None, path=None, settle=False, ends=None,
    fa=None, fk=None,
):  # pragma: no cover - compiled
    """Resolve every particle's terrain contact in place (serially); return the mask of particles to kill.

    ``walls``: the sides of the extent that are walls (:func:`_resolve`). With several terrains:
    ``touched`` (float64 per particle, -1 for none) is set, for a particle this terrain moved or
    turned, to the time before the substep's end at which the contact happened on its path (the
    earliest of the terrains' so far; :func:`_resolve`'s ``when``), read as its ``prior`` by the
    terrains after it in the substep, ``ends`` likewise where on the path that contact placed it
    (``when_end``), and ``path`` ((n, 6): position and velocity as integration left them) is what the
    side walls and the sweep judge; None for one terrain (the particle's own state is both).
    ``settle``: :func:`collide_terrains`' settling pass (contacts at the present position only).
    ``fa``, ``fk``: each particle's flight (``flight_accel``, m/s^2, and ``flight_rate``, 1/s), which
    its path is rebuilt from; None: ``g`` and no drag (an integrator that does not record its flight).

    With the terrain's ``clearance`` table (:meth:`components.terrain.Terrain.clearance`), a
    particle surely clear of the surface and too slow to sweep is passed over before the surface
    is looked up (:func:`_clear`): the same particles are left alone as by :func:`_untouched`,
    for less arithmetic."""
    n = x.shape[0]
    outside = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        if asleep[i]:
            continue  # (collide engineer) skip sleepers before the call: a settled deposit costs ~0
        # left alone when clear of this terrain as it is now, and, for a particle an earlier terrain
        # moved (its path, not its present velocity, says whether it is swept here), as integration
        # left it too
        if _clear(clearance, heights, x0, z0, cell, x, v, r, i, h) or _untouched_at(
                heights, x0, z0, cell, x[i, 0], x[i, 1], x[i, 2], v[i, 0], v[i, 1], v[i, 2], r[i], h):
            if touched is None or settle or touched[i] < 0.0 or _clear_path(
                    clearance, heights, x0, z0, cell, path, r, i, h):
                continue
        prior = -1.0 if touched is None else touched[i]
        prior_end = -1.0 if ends is None else ends[i]
        if path is None:
            o0, o1, o2, o3, o4, o5 = x[i, 0], x[i, 1], x[i, 2], v[i, 0], v[i, 1], v[i, 2]
        else:
            o0, o1, o2, o3, o4, o5 = path[i, 0], path[i, 1], path[i, 2], path[i, 3], path[i, 4], path[i, 5]
        kill, write, px, py, pz, vx, vy, vz, when, when_end = _resolve(
            x[i, 0], x[i, 1], x[i, 2], v[i, 0], v[i, 1], v[i, 2], r[i], e_p[i], mu_p[i], heights, x0, z0, cell,
            e_fac, mu_fac, gx, gy, gz, h, rest_speed, kill_outside, ballistic, euler, prior, walls,
            o0, o1, o2, o3, o4, o5, *_flight(fa, fk, i, gx, gy, gz), settle, prior_end,
        )
        if write:
            if touched is not None and (px != x[i, 0] or py != x[i, 1] or pz != x[i, 2] or vx != v[i, 0]
                                        or vy != v[i, 1] or vz != v[i, 2]):
                touched[i] = max(prior, when)  # the earliest contact on the path so far
                if ends is not None:
                    ends[i] = max(prior_end, when_end)
            x[i, 0] = px
            x[i, 1] = py
            x[i, 2] = pz
            v[i, 0] = vx
            v[i, 1] = vy
            v[i, 2] = vz
        outside[i] = kill
    return outside


def collide_terrains(x, v, r, e_p, mu_p, skip, terrains, walls, g, h, rest_speed, ballistic=True, euler=False,
                     parallel=False, fa=None, fk=None) -> None:
    """Resolve every particle's contacts with several terrains (in place; leaving the extent is the
    caller's to judge: outside all of them).

    The terrains in the scene's order (:func:`collide_terrain`, each with its side ``walls``), sharing
    ``touched`` (when each particle's contact happened on its path: a later terrain's side wall
    replaces it only when met earlier, :func:`_resolve`), ``ends`` (where on the path that contact
    placed it: a contact standing for the first entry places it at the end, so a later terrain's
    entry is compared with this) and the path integration made. Then a settling pass: a
    particle some terrain moved, over two terrains' extents (now or where integration left it) or over
    one it was not over before, gets each terrain's contact at the position it has now, without sweeps
    or side walls (``settle``), so a contact that replaced an earlier one does not leave the centre
    under the earlier terrain's surface. (One pass, in the scene's order: in a crease between two
    terrains the last one's push can still leave a centre under the first, at long substeps.)"""
    kernel = collide_terrain_parallel if parallel else collide_terrain
    n = x.shape[0]
    touched = np.full(n, -1.0)
    ends = np.full(n, -1.0)  # (when the contact is where it placed the particle: the end, for a shortcut)
    path = np.hstack([x, v])
    for t, w in zip(terrains, walls, strict=True):
        kernel(x, v, r, e_p, mu_p, skip, t.heights, t.clearance(), t.x0, t.z0, t.cell, t.restitution, t.friction,
               g[0], g[1], g[2], h, rest_speed, False, ballistic, euler, w, touched, path, False, ends, fa, fk)
    # (a particle can only be left under a terrain other than the one that moved it where two extents
    # hold it, now or at the integration's end (the overlaps and seams; a side wall put it back over
    # the ground beside), or where a terrain now holds it that did not when its turn came; not inside
    # a tile)
    moved = touched >= 0.0
    if moved.any():
        held = np.zeros(n, dtype=np.int64)
        held_end = np.zeros(n, dtype=np.int64)
        entered = np.zeros(n, dtype=bool)
        for t in terrains:
            now = t.inside(x[:, 0], x[:, 2])
            then = t.inside(path[:, 0], path[:, 2])
            held += now
            held_end += then
            entered |= now & ~then
        moved &= (held >= 2) | (held_end >= 2) | entered
    if moved.any():
        for t in terrains:  # (only the moved particles: the others are as every terrain left them)
            kernel(x, v, r, e_p, mu_p, skip | ~moved, t.heights, t.clearance(), t.x0, t.z0, t.cell, t.restitution,
                   t.friction, g[0], g[1], g[2], h, rest_speed, False, ballistic, euler, 0, touched, path, True,
                   None, fa, fk)


@njit(parallel=True)
def collide_terrain_parallel(
    x, v, r, e_p, mu_p, asleep, heights, clearance, x0, z0, cell, e_fac, mu_fac, gx, gy, gz, h, rest_speed,
    kill_outside, ballistic=True, euler=False, walls=15, touched=None, path=None, settle=False, ends=None,
    fa=None, fk=None,
):  # pragma: no cover - compiled
    """The same over threads: each particle writes only its own rows, so the result is bit-identical.

    (The loop body is :func:`collide_terrain`'s, written out again: moved into one shared
    ``@njit(inline="always")`` function it made the dense slope's terrain system about 3.8 times
    slower at 100k particles, 15 ms against 4 ms, measured side by side on 2026-12-13.)"""
    n = x.shape[0]
    outside = np.zeros(n, dtype=np.bool_)
    for i in prange(n):
        if asleep[i]:
            continue
        # left alone when clear of this terrain as it is now, and, for a particle an earlier terrain
        # moved (its path, not its present velocity, says whether it is swept here), as integration
        # left it too
        if _clear(clearance, heights, x0, z0, cell, x, v, r, i, h) or _untouched_at(
                heights, x0, z0, cell, x[i, 0], x[i, 1], x[i, 2], v[i, 0], v[i, 1], v[i, 2], r[i], h):
            if touched is None or settle or touched[i] < 0.0 or _clear_path(
                    clearance, heights, x0, z0, cell, path, r, i, h):
                continue
        prior = -1.0 if touched is None else touched[i]
        prior_end = -1.0 if ends is None else ends[i]
        if path is None:
            o0, o1, o2, o3, o4, o5 = x[i, 0], x[i, 1], x[i, 2], v[i, 0], v[i, 1], v[i, 2]
        else:
            o0, o1, o2, o3, o4, o5 = path[i, 0], path[i, 1], path[i, 2], path[i, 3], path[i, 4], path[i, 5]
        kill, write, px, py, pz, vx, vy, vz, when, when_end = _resolve(
            x[i, 0], x[i, 1], x[i, 2], v[i, 0], v[i, 1], v[i, 2], r[i], e_p[i], mu_p[i], heights, x0, z0, cell,
            e_fac, mu_fac, gx, gy, gz, h, rest_speed, kill_outside, ballistic, euler, prior, walls,
            o0, o1, o2, o3, o4, o5, *_flight(fa, fk, i, gx, gy, gz), settle, prior_end,
        )
        if write:
            if touched is not None and (px != x[i, 0] or py != x[i, 1] or pz != x[i, 2] or vx != v[i, 0]
                                        or vy != v[i, 1] or vz != v[i, 2]):
                touched[i] = max(prior, when)  # the earliest contact on the path so far
                if ends is not None:
                    ends[i] = max(prior_end, when_end)
            x[i, 0] = px
            x[i, 1] = py
            x[i, 2] = pz
            v[i, 0] = vx
            v[i, 1] = vy
            v[i, 2] = vz
        outside[i] = kill
    return outside


def _table_key(where: str, table: str, k: int | None) -> str:
    """The scene key of a block's particles from ``table`` ("particles": their positions, or
    "emitter"): ``entities[k].<table>``, or ``where`` for a block no entity of the file names."""
    if k is None:
        return where
    return f"{where}.{table}" + (".position" if table == "particles" else "")


def edge_walls(terrain: Terrain, others: list[Terrain], samples: int = 33) -> int:
    """Which sides of ``terrain``'s extent are walls: bits 1, 2, 4, 8 for the low-x, high-x, low-z and
    high-z edges. A side is no wall where other terrains continue the ground beyond it, flush or
    higher: at ``samples`` points along the edge (short of its ends), some other terrain's surface
    just beyond the edge is at least this terrain's surface just inside it, less a thousandth of a
    cell (two DEM tiles side by side meet at a seam, not a wall; a plateau beside lower ground keeps
    its cliff). Heights are read a millionth of a cell inside and beyond the edge, clear of the
    rounding of the extent's own bounds."""
    xmin, xmax, zmin, zmax = terrain.extent
    eps = 1e-6 * terrain.cell
    tol = 1e-3 * terrain.cell
    ts = np.linspace(0.0, 1.0, samples)
    ts = np.clip(ts, 1e-6, 1.0 - 1e-6)
    along_z = zmin + ts * (zmax - zmin)
    along_x = xmin + ts * (xmax - xmin)
    mask = 0
    edges = (  # (x, z on the edge, outward direction)
        (np.full(samples, xmin), along_z, -1.0, 0.0),
        (np.full(samples, xmax), along_z, 1.0, 0.0),
        (along_x, np.full(samples, zmin), 0.0, -1.0),
        (along_x, np.full(samples, zmax), 0.0, 1.0),
    )
    for bit, (ex, ez, dx, dz) in enumerate(edges):
        own = terrain.height_at(ex - dx * eps, ez - dz * eps)
        continued = ~np.isfinite(own)  # (cannot be read: no wall, as without one)
        for other in others:
            beyond = other.height_at(ex + dx * eps, ez + dz * eps)  # (NaN outside the other terrain)
            continued |= np.isfinite(beyond) & (beyond >= own - tol)
        if not continued.all():
            mask |= 1 << bit
    return mask


class TerrainCollision(System):
    """Particles against the heightfield terrain: restitution, Coulomb friction, no tunnelling."""

    name = "terrain"
    stage = "collide"
    unique = True
    query = (Transform, Velocity, Elasticity, Collider)
    after = ("narrowphase",)
    params = {
        "outside": Field(
            Choice(("kill", "ignore")), default="kill", doc="what happens to particles leaving the extent"
        ),
        "rest_speed": Field(
            Float(ge=0.0), default=0.01, unit="m/s",
            doc="rebounds slower than this (plus 2 g_n h) come to rest instead of bouncing",
        ),
    }

    outside: str
    rest_speed: float

    def setup(self) -> None:
        self.terrains: list[Terrain] = [t for _, (t,) in self.scene.components(Terrain)]
        if not self.terrains:
            self.problem("", "the scene has no terrain entity (add an [entities.terrain] table)")
            return
        scheme = integration_scheme(self.scene)
        self.ballistic = scheme == "exact"
        self.euler = scheme == "euler"  # (its path: the start velocity's chord)
        #: per terrain, which sides are walls (not continued, flush or higher, by another terrain),
        #: made from the heights they had then (remade when a terrain gets new heights: :meth:`_walls`)
        self._walls_of: tuple[np.ndarray, ...] = ()
        self.walls = self._walls()
        self._check_starts()
        self._check_radii()

    def _walls(self) -> list[int]:
        """:attr:`walls` for the terrains' heights now (from :func:`edge_walls`, made again only
        when some terrain was given new heights since: ``terrain.heights = new`` keeps a new array)."""
        heights = tuple(t.heights for t in self.terrains)  # (the arrays themselves: an id can be reused)
        if len(heights) != len(self._walls_of) or any(a is not b for a, b in zip(heights, self._walls_of)):
            self._walls_of = heights
            self.walls = [edge_walls(t, [o for o in self.terrains if o is not t]) for t in self.terrains]
        return self.walls

    def _check_starts(self) -> None:
        """Refuse particles (placed, or an emitter's still to come) that start with their centre under a
        terrain's surface (the contact would throw them up onto it: energy from nowhere) or, with
        ``outside = "kill"``, outside every terrain's extent (killed in the first substep, unseen).
        Immovable particles may stand in the ground (a half-buried boulder)."""
        from components.emitter import Emitter

        if self._switched_off_in_scene():
            return  # (nothing collides with the terrain until it is switched on)
        h = self.scene.dt / self.scene.substeps
        g = acting_gravity(self.scene)
        names = [e.name for e in self.scene.spec.entities]
        pending = {id(em.block): em for _, (em,) in self.scene.components(Emitter)}
        for _, (tr, _col) in self.scene.components(Transform, Collider):
            block = tr.block
            em = pending.get(id(block))
            x = block.position[: block.count]
            v = block.velocity[: block.count]
            movable = block.inv_mass[: block.count] > 0.0
            if em is not None and em.pending:
                x = np.concatenate([x, em.position[em.emitted :]])
                v = np.concatenate([v, em.velocity[em.emitted :]])
                movable = np.concatenate([movable, np.ones(em.pending, dtype=np.bool_)])
            if not x.shape[0]:
                continue
            # rows from the particles table (placed), then the emitter's (emitted so far, still to come):
            # each problem is said at the table its particles come from
            placed = np.zeros(x.shape[0], dtype=np.bool_)
            placed[: block.count - (em.emitted if em is not None else 0)] = True
            k = names.index(block.name) if block.name in names else None
            where = f"entities[{k}]" if k is not None else f"entities.{block.name}"
            # where the first substep's free flight ends: what the kill judges
            end = x + v * h + 0.5 * g * h * h
            covered = np.zeros(x.shape[0], dtype=np.bool_)
            for t in self.terrains:
                ground = t.height_at(x[:, 0], x[:, 2])  # (NaN off the terrain)
                # (coming in from off the terrain, it must come in over the surface: through the side it
                # meets the wall and, with "kill", is removed as having started outside)
                over = end[:, 1] >= t.height_at(end[:, 0], end[:, 2])  # (False off the terrain: NaN)
                covered |= np.isfinite(ground) | over
                buried = movable & (x[:, 1] < ground)
                if buried.any():
                    for from_table, rows in (("particles", buried & placed), ("emitter", buried & ~placed)):
                        if rows.any():
                            self.scene.report_problem(
                                _table_key(where, from_table, k),
                                f"{int(rows.sum())} particles start with their centre below the surface of terrain "
                                f"{t.name!r}: the terrain would throw them up onto it (raise them"
                                + (", or list the terrain before the emitter and give the region on_terrain = true"
                                   if from_table == "emitter" else "") + ")")
                    return
            if self.outside == "kill" and not covered.all():
                for from_table, rows in (("particles", ~covered & placed), ("emitter", ~covered & ~placed)):
                    if rows.any():
                        self.scene.report_problem(
                            _table_key(where, from_table, k),
                            f"{int(rows.sum())} particles start outside every terrain's extent, and their first "
                            'substep does not end over a terrain\'s surface: the terrain system (outside = "kill") '
                            'would remove them in it (move them over a terrain, or set [systems.terrain] outside = '
                            '"ignore")')
                return

    def _check_radii(self) -> None:
        """Refuse particles (placed, or an emitter's still to come) larger than the finest terrain cell,
        at the radius key of the entity that has them: the contact takes the one triangle under the
        centre, so a sphere must not reach past the triangles around it."""
        from components.emitter import Emitter

        smallest = min(t.cell for t in self.terrains)
        names = [e.name for e in self.scene.spec.entities]
        emitters = {id(em.block): em for _, (em,) in self.scene.components(Emitter)}
        for _, (col,) in self.scene.components(Collider):
            block = col.block
            placed = float(col.radius.max()) if col.count else 0.0
            em = emitters.get(id(block))
            coming = em.max_radius if em is not None else 0.0
            largest = max(placed, coming)
            if largest <= smallest:
                continue
            table = "emitter" if coming >= placed else "particles"
            k = names.index(block.name) if block.name in names else None
            key = f"entities[{k}].{table}.radius" if k is not None else f"entities.{block.name}"
            self.scene.report_problem(
                key, f"radius {largest:g} m is larger than the terrain cell {smallest:g} m: the terrain's "
                "single-triangle contact needs radius <= cell (use a coarser terrain cell or smaller particles)")

    def has_work(self) -> bool:
        return bool(getattr(self, "terrains", None)) and super().has_work()

    def _flight_recorded(self) -> bool:
        """Whether the particles' ``flight_accel``/``flight_rate`` hold this substep's flight: lawine's
        integrate system is the one running (a plugin integrator does not record them; its
        particles' paths are rebuilt as free flight under the acting gravity, without drag)."""
        from systems.integrate import Integrate

        schedule = self.scene.schedule
        running = [e.system for e in schedule.order.get("integrate", ()) if schedule.is_enabled(e)]
        return len(running) == 1 and isinstance(running[0], Integrate)

    def process(self, dt: float) -> None:
        # the gravity the contact model assumes is the one that acts now (a system may be off)
        g = acting_gravity(self.scene)
        kill = self.outside == "kill"
        self._walls()
        recorded = self._flight_recorded()
        for _, (_, vel, _, _) in self.matches():
            b = vel.block
            parallel = self.scene.threads > 1 and b.count >= PARALLEL_MIN
            kernel = collide_terrain_parallel if parallel else collide_terrain
            n = b.count
            if n == 0:
                continue
            # the kernel leaves sleepers alone, and immovable particles (inv_mass 0: fixed obstacles, a
            # boulder half in the ground) too
            immovable = b.inv_mass[:n] == 0.0
            skip = b.asleep[:n] | immovable if immovable.any() else b.asleep[:n]
            columns = (b.position[:n], b.velocity[:n], b.radius[:n], b.restitution[:n], b.friction[:n], skip)
            # the flight integration gave each particle (with drag its path is no parabola of g)
            fa, fk = (b.flight_accel[:n], b.flight_rate[:n]) if recorded else (None, None)
            if len(self.terrains) > 1:
                collide_terrains(*columns, self.terrains, self.walls, g, dt, self.rest_speed, self.ballistic,
                                 self.euler, parallel, fa, fk)
            else:
                t = self.terrains[0]
                outside = kernel(*columns, t.heights, t.clearance(), t.x0, t.z0, t.cell, t.restitution, t.friction,
                                 g[0], g[1], g[2], dt, self.rest_speed, kill, self.ballistic, self.euler,
                                 self.walls[0], fa=fa, fk=fk)
                if kill and outside.any():
                    b.kill(outside, LEFT_TERRAIN)
            if kill and len(self.terrains) > 1 and b.count:
                # with several terrains a particle is outside when it is outside all of them
                n = b.count
                out = np.ones(n, dtype=bool)
                pos = b.position[:n]
                for t in self.terrains:
                    out &= ~t.inside(pos[:, 0], pos[:, 2])
                out &= np.isfinite(pos).all(axis=1)  # NaN is the guard's to report, not "left terrain"
                if out.any():
                    b.kill(out, LEFT_TERRAIN)
