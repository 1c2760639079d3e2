"""Narrowphase: sphere-sphere contacts resolved with impulses and position projection.

For every candidate pair from :mod:`systems.broadphase` whose gap
``g = |x_j - x_i| - (r_i + r_j)`` is below the broadphase ``margin``, a contact has

    n = (x_j - x_i) / |x_j - x_i|         unit normal from i to j (y up if the centres coincide)
    w_i, w_j                                inverse masses, 1/kg (0: immovable, or asleep)
    m_eff = 1 / (w_i + w_j)                 effective mass along n, kg
    e = max(e_i, e_j)                       restitution (Box2D's mixing rule)
    mu = sqrt(mu_i mu_j)                    Coulomb friction (Box2D's mixing rule)

**Velocities** (sequential impulses, Gauss-Seidel over the contacts, ``iterations``
sweeps; Catto 2005, Box2D). With the relative velocity ``u = v_j - v_i`` and its
normal part ``u_n = u . n`` (negative when approaching) *before* the solve,

    target = -e u_n    if -u_n > restitution_threshold and the gap closes in this substep
                       (g <= 0, or -u_n h > g), m/s: an impact (reconstructed from the moment
                       of touch, "Impacts" below)
    target = -g / h    else, for a speculative contact (g > 0): it may approach until it touches
    target = 0         else (a resting contact: no bounce)

Each sweep, for each contact:

    normal:    dP = -m_eff (u . n - target);  P_n <- max(P_n + dP, 0)  (accumulated, never pulls)
               v_i -= w_i dP n;  v_j += w_j dP n
    friction:  u_t = u - (u . n) n;  dT = -m_eff u_t;
               T <- T + dT clamped to |T| <= mu P_n  (Coulomb cone);  v_i -= w_i dT;  v_j += w_j dT

Every impulse acts equally and oppositely, so momentum sum(m v) is conserved
to rounding. For an isolated head-on contact one sweep is exact: the final
normal speed is -e u_n and the kinetic energy lost is
``(1 - e^2)/2 m_eff u_n^2``; e = 1 swaps the velocities of equal masses.
Resting contacts (approach below the threshold) get target 0: they do not bounce.
A speculative contact (a hair apart, within the margin) may still close at up to
g/h: it keeps a resting contact alive when rounding lifts it off its support.

**Impacts.** Contacts are found at the end of the substep, so an impact is usually seen
overlapping by ``delta = -g``, with the approach speed ``s = -u_n`` it has *now*. Bouncing at
``e s`` from there, and then pushing the overlap apart, would gain energy: under gravity ``s``
is more than the speed at touch, and the push lifts the particle. So, as the terrain does, the
rebound is reconstructed from the moment of touch (when the substep integrated free flight
exactly, and ``h`` is known). With the closing acceleration along n from gravity,
``A = max(0, (a_i - a_j) g . n)`` (``a_k = 1`` for a particle that fell this substep, one the
wake test has just woken too, which falls from rest first; 0 for an immovable one, a sleeper,
or one resting on the ground in a ground row: A = |g . n| for a ball on an immovable sphere or on a boulder lying on the
ground, 0 for two free ones; the approach speed ``s`` leaves out the gravity kick integration
gave a particle its ground row holds):

    vc = sqrt(s^2 - 2 A delta)               approach speed at first touch, m/s
    tau = (s - vc) / A   (delta / s if A = 0)   time since, s (at most h)
    target = max(e vc - A tau, 0)            the rebound, advanced ballistically for tau
    shift = delta + max(e vc tau - A tau^2 / 2, 0)   separation to add along n, m

The shift is applied after the velocity sweeps, so the position sweeps find nothing left to
push; it goes to the particles free to move (one asleep or resting on the ground is held),
shared by inverse masses. A speculative impact (gap g > 0 that closes within the substep) turns
g above the point of touch; it leaves with the speed a rebound at touch would have up there,
``sqrt(e^2 (s^2 + 2 A g) - 2 A g)``. So a ball bouncing on an immovable sphere, or on a heavy
one lying on the ground, follows ``h_n = e^(2n) h_0`` and never rises above it
(tests/physics/test_narrowphase.py); on a ball of its own mass resting on the ground,
Gauss-Seidel's few sweeps through the ground row leave the first rebound 6 to 10 % low
(``python -m benchmarks.limits``, case rebound). In a
pile the reconstruction is per contact, from the pre-solve velocities: exact for one impact at
a time, an estimate when several meet, and a particle resting on other particles (not on the
ground) counts as falling.

**Warm start.** Each contact starts from the impulses (P_n, T) it ended the
previous substep with (the same two particles: rows, checked against the ids when
particles were killed or spawned since; :mod:`systems.contact_memory`; ``warm_start``
is the fraction used, 1 by default): a stack's support forces carry over and
Gauss-Seidel only corrects them, so tall stacks are stiff with few sweeps.

**Ground.** With a terrain in the scene and the terrain system running (``ground = true``; with
the terrain system switched off nothing collides with the terrain), each particle that
touches it (the terrain system's gap ``(y - s) n_y - r < 0``) and that the terrain
system would not bounce (its own test, :func:`_ground_rows`) becomes a *ground row* in the same sweeps:
an immovable plane with normal and Coulomb friction (``mu_p * terrain.friction``).
With several terrains every one of them gives rows, in the order the scene lists
them, at most one row per particle (where two overlap, the first it touches).
So a pile's weight reaches the ground within the substep instead of being passed
down one layer per substep. Impacts are left to the terrain system (it runs
after this one and bounces them exactly), so whether a particle bounces on the ground does
not depend on contacts elsewhere in the scene; the terrain system finds the resting
rows already resolved. A row keeps the plane of the surface triangle under its particle (normal and a
point), and its position sweeps push out of that plane: the same surface over that triangle,
without a lookup per sweep.

**The substep's motion.** Integration already moved the particles with the
velocities before the contacts. The impulses of resting contacts (touching, a ground row) stand
for contact forces over that substep, holding the particle up against the substep's pull of
gravity ``|g| h`` (and friction, at most mu times that across), so positions move by
``dv h / 2`` too, for the part of dv up to ``|g| h sqrt(1 + mu^2)`` (mu the largest friction of
any contact; :func:`systems.contact_sweeps._finish_substep`). The rest of an impulse stopped motion the
particle had before (a slow arrival), at one instant, as for a particle that bounced or one
whose contacts are all speculative: no share, so a slow arrival ends at its support instead of
half a substep's travel short of it. (Forces other than gravity, a plugin's push or wind, get no
share: a particle they press against a wall settles into it by up to the slop.) A particle resting on a support
ends where it started (no sinking by ``g h^2 / 2`` per substep, no creep).

**Positions** (projection, ``position_iterations`` Gauss-Seidel sweeps after the
velocities; ground rows too): with the current penetration ``p = r_i + r_j - |x_j - x_i|``,

    dx = min(beta (p - slop), max_correction) / (w_i + w_j)   for p > slop
    x_i -= w_i dx n;  x_j += w_j dx n

This moves positions only; velocities are not touched, so separating overlaps
adds no kinetic energy (unlike a Baumgarte velocity bias). The centre of mass
does not move (m_i w_i = m_j w_j = 1).

**Sleep.** Before solving, a sleeping particle touching an awake one that moves faster than
``wake_speed`` (a parameter of this system, 0.05 m/s by default, the sleep system's default
``speed``, but not tied to that setting) wakes up (its rest timer restarts). The awake particle's
speed is the one the last substep left it with (this substep's gravity kick g h taken off), so
resting on a sleeper does not wake it, and motion against it faster than ``wake_speed`` does: a hit,
a push, a support sliding or falling away. Slower motion does not: a particle pressing on a sleeper
at less than ``wake_speed`` (a slow glide, or one starting from rest against it) is held as by a
wall, and stays so. "Touching" here includes the broadphase's ``wake_margin`` (0.05 m by default): a
support that moves away has usually left the contact by the end of its first substep. Remaining
sleepers act as immovable (w = 0) for their awake neighbours: a body resting on a sleeping deposit
is held without disturbing it. An immovable sleeper is static scenery and never wakes. Pairs of two
sleepers never reach the narrowphase.

The pairs the broadphase could not report, of two particles that slept through it, one of them now
woken, join the contacts of the substep (:mod:`systems.wake_spread`): a woken sleeper is held by
the sleepers it touches. With ``keep_sleeping`` (the default) the wake also spreads within the
substep: a woken sleeper wakes the movable sleepers it touches, and those theirs, ``wake_depth``
contact layers deep (3 by default), so a hit on a row of four touching sleepers moves them as if
they were awake, momentum conserved. Without it (``keep_sleeping = false``) only the touched
sleepers wake, and the ones behind them stay immovable for the substep: a hit on a sleeping row or
deposit rebounds as from a wall (a ball into four touching equal sleepers stops or comes back, the
row stays); the spread would wake layers whose contacts start cold, which sag. Sleepers beyond the
woken ones wake in later substeps if those move against them faster than ``wake_speed``. Every
sleeper woken in a substep first falls from rest as integrate would have moved it (``rest_drift``;
gravity only), so the impulses it slept with hold its weight in that very substep. With
``keep_sleeping``, woken sleepers start their contacts from the impulses they fell asleep with
(:mod:`systems.contact_memory`, "Sleepers keep theirs": kept apart, in a table that costs a settled
substep a pass over a flag per particle, so a settled deposit costs about what it costs without;
docs/physics.md), so a pile woken as a whole (sleep switched off, a kill overflow) goes on from its
support forces instead of sagging; without it they start cold. Those are the impulses each contact
had when its particles fell asleep, not all from the same moment, so a woken pile is a little off
balance: most balls move less than a millimetre, and one resting at its friction limit may slip.

**Order, parallel and deterministic.** The broadphase splits the particles into
two halves of its sorted order (row after row of cells: two slabs of space). The contacts come
in three groups: both particles in half 0, both in half 1, straddling (each in the order the
broadphase found them, walking the grid cell by cell; the broadphase reports its pairs so
grouped, ``Pairs.split``, and pairs from elsewhere are partitioned here). Each group
is then coloured in runs of 4096 contacts (:mod:`systems.contact_sweeps`): inside a
colour no particle appears twice, so a colour is updated in vector batches, which is
Gauss-Seidel in colour order exactly. Groups 0 and 1 share no particle: with two
threads they are swept side by side, then the straddling group; with one thread one
after the other. The result is bit-identical for any thread count. Contact
preparation, the colouring and the ground rows are parallel too (each writes only
its own rows, and the preparation sets per-particle flags, ``impact`` and ``touching``, to
True only: chunks that meet on a particle write the same value).

**Cost**: ``python -m benchmarks.kernel_profile`` prints ms per kernel on the dense slope.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from components.particles import Collider, Transform
from components.terrain import Terrain, clear_above, support_at
from engine.jit import njit, prange
from engine.schema import Bool, Field, Float, Int
from engine.system import System
from systems.broadphase import Broadphase, CollisionSet, Pairs
from systems.contact_memory import (
    Dormant,
    old_rows,
    recall_parallel,
    recall_serial,
    store_impulses,
    store_impulses_parallel,
    warm_ground,
)
from systems.contact_sweeps import (
    CHUNK,
    COLOURS,
    FR,
    ME,
    N0,
    N1,
    N2,
    NCOL,
    PN,
    RS,
    STAGE,
    T0,
    T1,
    T2,
    TG,
    WI,
    WJ,
    all_finite,
    bins_needed,
    colour_groups,
    colour_groups_parallel,
    solve_parallel,
    solve_serial,
)
from systems.gravity import acting_gravity
from systems.integrate import integration_scheme
from systems.terrain import bounces, rebound_from_touch, touch_speed
from systems.wake_spread import spread_wake

__all__ = ["Narrowphase", "solve_contacts"]

#: Chunks of the (parallel) contact preparation.
CHUNKS = 32
#: How far each integration scheme moves a particle starting at rest over a substep, in g h^2:
#: exact x + g h^2 / 2, symplectic Euler x + (v + g h) h, explicit Euler x + v h.
REST_DRIFT = {"exact": 0.5, "symplectic-euler": 1.0, "euler": 0.0}
#: Contact layers a wake spreads through in its substep by default, with ``keep_sleeping``
#: (:mod:`systems.wake_spread`): a row of four touching sleepers hit end on moves as if awake.
WAKE_DEPTH = 3
#: A speculative contact (gap > 0) this close, relative to r_i + r_j, is a resting contact that
#: rounding lifted a hair off its support: its impulse is a force over the substep (the dv h / 2
#: share, "The substep's motion"); one farther apart is still closing, and its impulse only
#: shapes the velocity it arrives with.
TOUCH = 1e-6
#: Fewest candidate pairs for which ``threads > 1`` uses the parallel kernels: below, the start of
#: each parallel loop costs more than it saves (dense slope with 2 threads: slower at 7k pairs,
#: faster at 107k; ``python -m benchmarks.dense_slope --n N --threads 1|2``). Same bits either way.
PARALLEL_MIN = 50_000


@njit
def _wake(pi, pj, x, v, w, r, asleep, rest_time, wake_speed, wake_margin, flag, kick):  # pragma: no cover
    """Wake sleepers touching an awake particle that moves faster than wake_speed; return how many woke.

    "Touching" includes the broadphase's wake margin: |x_j - x_i| < r_i + r_j + wake_margin. The
    awake particle's speed is taken without ``kick`` (m/s: this substep's gravity, g h, which
    integrate has just added to every awake movable particle and the solve is about to take off
    again for one that rests): |v - kick| is its speed as the last substep left it. So a particle
    resting on a sleeper (|v - kick| ~ 0) leaves it asleep, while motion against it faster than
    wake_speed, a push, a hit, or a support sliding or falling away, wakes it (a slower push does not).

    An immovable sleeper (inv_mass 0) is static scenery and is never woken.
    """
    m = pi.shape[0]
    w2 = wake_speed * wake_speed
    any_woken = 0
    for c in range(m):
        i = pi[c]
        j = pj[c]
        if asleep[i] == asleep[j]:
            continue
        s = i if asleep[i] else j
        a = j if asleep[i] else i
        if w[s] == 0.0:
            continue
        d0 = x[j, 0] - x[i, 0]
        d1 = x[j, 1] - x[i, 1]
        d2 = x[j, 2] - x[i, 2]
        cut = r[i] + r[j] + wake_margin
        if d0 * d0 + d1 * d1 + d2 * d2 >= cut * cut:
            continue
        k = 1.0 if w[a] > 0.0 else 0.0  # an immovable awake particle did not integrate
        u0 = v[a, 0] - k * kick[0]
        u1 = v[a, 1] - k * kick[1]
        u2 = v[a, 2] - k * kick[2]
        if u0 * u0 + u1 * u1 + u2 * u2 > w2:
            flag[s] = True
            any_woken += 1
    if any_woken:
        for c in range(m):  # apply after the pass: decisions above saw only the pre-contact state
            for s in (pi[c], pj[c]):
                if flag[s]:
                    asleep[s] = False
                    rest_time[s] = 0.0
                    flag[s] = False
    return any_woken


@njit
def h_of(inv_h):  # pragma: no cover - compiled
    """The substep h (s) from 1/h; 0 when unknown (then no contact is speculative)."""
    return 1.0 / inv_h if inv_h > 0.0 else 0.0


@njit(inline="always")
def _fell(k, wk, gx, gy, gz, h, slept, row_of, gnormal):  # pragma: no cover - compiled
    """What gravity did to particle k over the substep: (a_k, kick_k, free_k).

    a_k (m/s^2): g for a particle that fell (a woken one too: it has fallen from rest by now); 0
    for an immovable one or one asleep (``slept``); for one a ground row holds (``row_of[k] >= 0``, the
    plane's normal N in ``gnormal``), g less its part along N, which the ground takes up: it slides
    along the ground. kick_k (m/s): the part of the velocity kick g h integration gave it that its
    ground row takes off again, (g . N) N h (0 for the others). free_k: 1 for a particle nothing
    holds (it fell), else 0.
    """
    if wk == 0.0 or (slept.shape[0] > 0 and slept[k]):
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    r = row_of[k] if row_of.shape[0] > 0 else -1
    if r < 0:
        return gx, gy, gz, 0.0, 0.0, 0.0, 1.0
    m0 = gnormal[r, 0]
    m1 = gnormal[r, 1]
    m2 = gnormal[r, 2]
    gn = gx * m0 + gy * m1 + gz * m2
    return gx - gn * m0, gy - gn * m1, gz - gn * m2, gn * m0 * h, gn * m1 * h, gn * m2 * h, 0.0


@njit
def _prep_range(c0, c1, pi, pj, x, v, w, asleep, r, e, mu, threshold, spec, inv_h, C, impact,
                zero_impulses, gravity, shift, touching, slept, row_of, gnormal):  # pragma: no cover
    """Contact frames for contacts c0..c1-1 (independent rows, flags set to True only: safe in
    parallel), with zero impulses when ``zero_impulses`` (else the active contacts' impulse rows
    are left for :func:`systems.contact_memory.recall_serial`, which writes them all; inactive ones
    are zeroed here).

    A pair is a contact when its gap ``|x_j - x_i| - (r_i + r_j)`` is below ``spec`` (the
    broadphase margin). With a positive gap it is *speculative*: it may still close at up to
    gap/h (target normal velocity -gap/h), so a resting contact that rounding lifts a hair off
    its support keeps its impulse instead of dropping out for a substep.

    An overlapping impact gets its time-of-impact rebound (module docstring, "Impacts") when
    ``gravity`` (the acting gravity, m/s^2) has three entries: its target and its ``shift[:, c]``
    (m, how far i and j move apart along n after the velocity sweeps; 0 for every other contact).
    ``slept`` (bool per particle, or empty: nobody slept) marks those that sat out integration
    and sleep still (a woken one has fallen from rest by now); ``row_of`` (int32 per particle, -1
    for none, or empty) the ground row of a particle resting on the ground, whose plane normal is
    ``gnormal[row]`` (:func:`_fell`).
    With an empty ``gravity`` (no substep known, or integration that is not exact free flight)
    an impact leaves at ``-e u_n`` from where it is.
    """
    toi = gravity.shape[0] == 3
    h = h_of(inv_h)
    gx = gravity[0] if toi else 0.0
    gy = gravity[1] if toi else 0.0
    gz = gravity[2] if toi else 0.0
    kick = math.sqrt(gx * gx + gy * gy + gz * gz) * h  # |g| h, m/s
    for c in range(c0, c1):
        shift[0, c] = 0.0
        shift[1, c] = 0.0
        i = pi[c]
        j = pj[c]
        d0 = x[j, 0] - x[i, 0]
        d1 = x[j, 1] - x[i, 1]
        d2 = x[j, 2] - x[i, 2]
        dist2 = d0 * d0 + d1 * d1 + d2 * d2
        cut = r[i] + r[j]
        wi = 0.0 if asleep[i] else w[i]
        wj = 0.0 if asleep[j] else w[j]
        reach = cut + spec
        if dist2 >= reach * reach or wi + wj == 0.0:
            # too far apart, or both immovable: inactive, a row every sweep leaves unchanged
            for k in (N0, N1, N2, ME, TG, FR, WI, WJ, PN, T0, T1, T2):
                C[k, c] = 0.0
            C[RS, c] = cut
            continue
        if dist2 > 0.0:
            inv = 1.0 / math.sqrt(dist2)
            n0 = d0 * inv
            n1 = d1 * inv
            n2 = d2 * inv
        else:
            n0 = 0.0
            n1 = 1.0
            n2 = 0.0
        C[N0, c] = n0
        C[N1, c] = n1
        C[N2, c] = n2
        C[ME, c] = 1.0 / (wi + wj)
        # u_n = (v_j - v_i) . n before the solve; negative = approaching
        un = (v[j, 0] - v[i, 0]) * n0 + (v[j, 1] - v[i, 1]) * n1 + (v[j, 2] - v[i, 2]) * n2
        gap = math.sqrt(dist2) - cut  # m; < 0 when overlapping
        approach = -un  # m/s
        pull = 0.0
        free_i = free_j = 1.0
        if toi and -un + 2.0 * kick > threshold:  # (the kicks' correction, at most 2 |g| h, makes no other impact)
            # what gravity did to each this substep (module docstring, "Impacts"): a_k its acceleration,
            # k_k the part of its velocity kick that its ground row takes off again
            ai0, ai1, ai2, ki0, ki1, ki2, free_i = _fell(i, wi, gx, gy, gz, h, slept, row_of, gnormal)
            aj0, aj1, aj2, kj0, kj1, kj2, free_j = _fell(j, wj, gx, gy, gz, h, slept, row_of, gnormal)
            pull = max((ai0 - aj0) * n0 + (ai1 - aj1) * n1 + (ai2 - aj2) * n2, 0.0)  # closing, m/s^2
            approach += (kj0 - ki0) * n0 + (kj1 - ki1) * n1 + (kj2 - ki2) * n2
        if approach > threshold and (gap <= 0.0 or approach * h > gap):
            # an impact (touching, or a speculative contact that closes within this substep): bounce
            ee = max(e[i], e[j])
            rebound = ee * approach  # m/s, the leaving speed of an impact seen where it is
            if toi:
                if gap < 0.0:
                    # overlapping: rebound from the moment of first touch (module docstring, "Impacts")
                    delta = -gap
                    vc = touch_speed(approach, delta, pull)  # (approach > threshold >= 0)
                    leaving, beyond = rebound_from_touch(approach, vc, delta, pull, ee, h)
                    rebound = max(leaving, 0.0)
                    total = delta + beyond
                    # shared by inverse masses among the particles that are free to move: one resting
                    # on the ground or asleep is held (the whole separation goes to the other)
                    fi = wi * free_i
                    fj = wj * free_j
                    if fi + fj == 0.0:
                        fi = wi
                        fj = wj
                    shift[0, c] = total * fi / (fi + fj)
                    shift[1, c] = total * fj / (fi + fj)
                else:
                    # about to touch: it turns here, gap above the point of touch, so it leaves with the
                    # speed the rebound there would have up here: out^2 = e^2 (u_n^2 + 2 A gap) - 2 A gap
                    out2 = ee * ee * (approach * approach + 2.0 * pull * gap) - 2.0 * pull * gap
                    rebound = math.sqrt(out2) if out2 > 0.0 else 0.0
            C[TG, c] = rebound
            # (parallel chunks may both write True here: the same value, so the race is harmless)
            impact[i] = True
            impact[j] = True
        elif gap > 0.0:
            C[TG, c] = -gap * inv_h  # speculative: may approach until it touches
            if gap <= TOUCH * cut:  # (a resting contact that rounding lifted a hair)
                touching[i] = True
                touching[j] = True
        else:
            C[TG, c] = 0.0  # resting contact: no bounce
            touching[i] = True
            touching[j] = True
        C[FR, c] = math.sqrt(mu[i] * mu[j])
        C[WI, c] = wi
        C[WJ, c] = wj
        C[RS, c] = cut
        if zero_impulses:
            C[PN, c] = 0.0
            C[T0, c] = 0.0
            C[T1, c] = 0.0
            C[T2, c] = 0.0


@njit
def _prep_serial(bounds, pi, pj, x, v, w, asleep, r, e, mu, threshold, spec, inv_h, C, impact,
                 zero_impulses, gravity, shift, touching, slept, row_of, gnormal):  # pragma: no cover
    for k in range(bounds.shape[0] - 1):
        _prep_range(bounds[k], bounds[k + 1], pi, pj, x, v, w, asleep, r, e, mu, threshold, spec, inv_h, C,
                    impact, zero_impulses, gravity, shift, touching, slept, row_of, gnormal)


@njit(parallel=True)
def _prep_parallel(bounds, pi, pj, x, v, w, asleep, r, e, mu, threshold, spec, inv_h, C, impact,
                   zero_impulses, gravity, shift, touching, slept, row_of, gnormal):  # pragma: no cover
    for k in prange(bounds.shape[0] - 1):
        _prep_range(bounds[k], bounds[k + 1], pi, pj, x, v, w, asleep, r, e, mu, threshold, spec, inv_h, C,
                    impact, zero_impulses, gravity, shift, touching, slept, row_of, gnormal)


@njit
def _ground_rows(x, v, r, w, asleep, mu, e, heights, clearance, x0, z0, cell, mu_fac, rule,
                 rows, gnormal, gref, gmu, gpn, gpt, taken):  # pragma: no cover - compiled
    """Resting particle-terrain contacts: rows of particles touching the surface and not impacting.

    Gap d = (y - s(x, z)) n_y - r as in :mod:`systems.terrain`; a row is made for d < 0 unless
    the terrain system would bounce the particle: ``rule`` = (e_fac, g_x, g_y, g_z, h,
    rest_speed, ballistic), the terrain's restitution factor, the acting gravity, the substep,
    the terrain system's ``rest_speed`` and whether free flight is exact. It bounces when the
    leaving speed ``e vc`` (``vc = sqrt(v_n^2 - 2 A delta)``, the speed at touch, or ``|v_n|``
    without exact free flight; A = max(0, -g.n)) is above ``rest_speed + 2 A h``, exactly its
    own test: those impacts are left to it (it runs after this one and bounces them exactly), so
    whether a particle bounces does not depend on whether it also touches another one. Each row
    keeps the surface's plane under the particle: its unit normal ``gnormal`` and the point
    ``gref = (x, s(x, z), z)`` on it (the surface is planar over each triangle, so ``(p - gref)
    . n`` is the gap d + r of any point p over that triangle). Returns the number of rows. (A
    particle surely clear of the surface by its cell's bounds,
    :func:`components.terrain.clear_above` with the terrain's ``clearance`` table, is passed
    over without looking the surface up.) ``taken`` (bool per particle, or empty: one terrain):
    a particle already holding a row of an earlier terrain gets none; one that gets a row here
    is marked.
    """
    k = 0
    several = taken.shape[0] > 0
    e_fac, gx, gy, gz, h, rest_speed = rule[0], rule[1], rule[2], rule[3], rule[4], rule[5]
    ballistic = rule[6] != 0.0
    for i in range(x.shape[0]):
        if asleep[i] or w[i] == 0.0:
            continue
        if several and taken[i]:
            continue
        if clear_above(clearance, heights, x0, z0, cell, x[i, 0], x[i, 1], x[i, 2], r[i]):
            continue
        inside, s, n0, n1, n2 = support_at(heights, x0, z0, cell, x[i, 0], x[i, 1], x[i, 2], r[i])
        if not inside:
            continue
        d = (x[i, 1] - s) * n1 - r[i]
        if d >= 0.0:
            continue
        if several:
            taken[i] = True  # its first terrain decides, row or bounce: a later one must not hold it
        vn = v[i, 0] * n0 + v[i, 1] * n1 + v[i, 2] * n2
        if vn < 0.0:  # approaching: the terrain system's impact test (systems.terrain)
            pull = max(-(gx * n0 + gy * n1 + gz * n2), 0.0)
            vc = touch_speed(-vn, -d, pull) if ballistic else -vn
            if bounces(e[i] * e_fac, vc, pull, h, rest_speed):
                continue  # it bounces: the terrain system's
        rows[k] = i
        gnormal[k, 0] = n0
        gnormal[k, 1] = n1
        gnormal[k, 2] = n2
        gref[k, 0] = x[i, 0]
        gref[k, 1] = s
        gref[k, 2] = x[i, 2]
        gmu[k] = mu[i] * mu_fac
        gpn[k] = 0.0
        gpt[k, 0] = gpt[k, 1] = gpt[k, 2] = 0.0
        k += 1
    return k


@njit(parallel=True)
def _ground_rows_parallel(x, v, r, w, asleep, mu, e, heights, clearance, x0, z0, cell, mu_fac, rule,
                          rows, gnormal, gref, gmu, gpn, gpt, taken, found):  # pragma: no cover - compiled
    """:func:`_ground_rows` over threads, same rows in the same order: chunk c of the particles
    writes its rows into its own slice of the outputs (a chunk has at most as many rows as
    particles), then the slices are packed in chunk order. ``found`` is scratch of CHUNKS int64.
    """
    n = x.shape[0]
    several = taken.shape[0] > 0
    for c in prange(CHUNKS):
        lo = c * n // CHUNKS
        hi = (c + 1) * n // CHUNKS
        found[c] = _ground_rows(x[lo:hi], v[lo:hi], r[lo:hi], w[lo:hi], asleep[lo:hi], mu[lo:hi], e[lo:hi], heights,
                                clearance, x0, z0, cell, mu_fac, rule, rows[lo:hi], gnormal[lo:hi], gref[lo:hi],
                                gmu[lo:hi], gpn[lo:hi], gpt[lo:hi], taken[lo:hi] if several else taken)
    k = 0
    for c in range(CHUNKS):  # pack (k <= lo always: moving rows down never overwrites unread ones)
        lo = c * n // CHUNKS
        for q in range(found[c]):
            rows[k] = rows[lo + q] + lo  # chunk-local row -> particle index
            gnormal[k, 0] = gnormal[lo + q, 0]
            gnormal[k, 1] = gnormal[lo + q, 1]
            gnormal[k, 2] = gnormal[lo + q, 2]
            gref[k, 0] = gref[lo + q, 0]
            gref[k, 1] = gref[lo + q, 1]
            gref[k, 2] = gref[lo + q, 2]
            gmu[k] = gmu[lo + q]
            gpn[k] = gpn[lo + q]
            gpt[k, 0] = gpt[lo + q, 0]
            gpt[k, 1] = gpt[lo + q, 1]
            gpt[k, 2] = gpt[lo + q, 2]
            k += 1
    return k


@njit
def _split_by_half(rows, gnormal, gref, gmu, part, trows, tnormal, tref, tmu):  # pragma: no cover - compiled
    """Reorder the ground rows (particle, plane, friction) stably: those of half 0 (``part``) first,
    then half 1, through the scratch ``t*``. Returns how many are in half 0. (Their impulses are
    still zero: the warm start fills them in afterwards.)"""
    k = rows.shape[0]
    k0 = 0
    for q in range(k):
        if part[rows[q]] == 0:
            k0 += 1
    a = 0
    b = k0
    for q in range(k):
        if part[rows[q]] == 0:
            d = a
            a += 1
        else:
            d = b
            b += 1
        trows[d] = rows[q]
        tmu[d] = gmu[q]
        for e in range(3):
            tnormal[d, e] = gnormal[q, e]
            tref[d, e] = gref[q, e]
    for q in range(k):  # (loops, not slice assignments: those cost seconds of compile time)
        rows[q] = trows[q]
        gmu[q] = tmu[q]
        for e in range(3):
            gnormal[q, e] = tnormal[q, e]
            gref[q, e] = tref[q, e]
    return k0


@njit
def _partition(si, sj, part, oi, oj):  # pragma: no cover - compiled
    """Copy pairs (si, sj) into (oi, oj) as three groups: both in half 0, both in half 1,
    straddling; stable, so each group keeps the broadphase's order (spatially coherent: it walks
    the grid cell by cell). Returns the sizes of the first two groups."""
    m = si.shape[0]
    n0 = 0
    n1 = 0
    for c in range(m):
        a = part[si[c]]
        if a == part[sj[c]]:
            if a == 0:
                n0 += 1
            else:
                n1 += 1
    k0 = 0
    k1 = n0
    k2 = n0 + n1
    for c in range(m):
        i = si[c]
        j = sj[c]
        a = part[i]
        if a == part[j]:
            if a == 0:
                k = k0
                k0 += 1
            else:
                k = k1
                k1 += 1
        else:
            k = k2
            k2 += 1
        oi[k] = i
        oj[k] = j
    return n0, n1


class _Stored(NamedTuple):
    """The warm-start table's buffers (:meth:`_Scratch.stored`) and whether its rows moved."""

    row_start: np.ndarray
    row_id: np.ndarray
    entry_part: np.ndarray
    entry_imp: np.ndarray
    prev_gpn: np.ndarray
    prev_gpt: np.ndarray
    moved: bool
    old_row: np.ndarray


class _Scratch:
    """Per-contact and per-ground-row arrays, grown when needed and kept between steps."""

    def __init__(self) -> None:
        self._arrays: dict[str, np.ndarray] = {}
        #: particles and stored contacts of the last solve (whose impulses are kept for warm starting)
        self.prev_n = 0
        self.prev_m = 0
        #: the sleepers' contacts, with ``keep_sleeping`` (:mod:`systems.contact_memory`)
        self.dormant = Dormant()

    def forget(self) -> None:
        """Drop every stored impulse (the next solve starts cold)."""
        self.prev_n = self.prev_m = 0
        self.dormant.clear()

    def stored(self, n: int, m: int, ids: np.ndarray, warm: bool) -> _Stored:
        """The warm-start table of the last solve (:mod:`systems.contact_memory`), its buffers sized for
        ``n`` particles and ``m`` contacts now; with ``warm``, whether rows moved since (kills, spawns,
        a re-sort: the rows no longer hold the stored ids) and then each particle's stored row."""
        rows_n, rows_m = max(n, self.prev_n), max(m, self.prev_m)
        row_id = self.get("row_id", (rows_n,), np.int64)
        moved = warm and not (self.prev_n == n and np.array_equal(row_id[:n], ids))
        return _Stored(self.get("row_start", (rows_n + 1,), np.int32), row_id,
                       self.get("entry_part", (rows_m,), np.int32), self.get("entry_imp", (rows_m, 4)),
                       self.get("prev_gpn", (rows_n,)), self.get("prev_gpt", (rows_n, 3)), moved,
                       old_rows(row_id[: self.prev_n], ids) if moved else _NO_ROWS)

    def get(self, name: str, shape: tuple[int, ...], dtype=np.float64) -> np.ndarray:
        """The first ``shape[0]`` rows of a buffer; growing keeps the old contents (warm-start data)."""
        arr = self._arrays.get(name)
        if arr is None or arr.shape[0] < shape[0]:
            rows = max(shape[0], int(1.5 * (0 if arr is None else arr.shape[0])))
            grown = np.zeros((rows, *shape[1:]), dtype)
            if arr is not None:
                grown[: arr.shape[0]] = arr
            arr = grown
            self._arrays[name] = arr
        return arr[: shape[0]]


_NO_ROWS = np.zeros(0, dtype=np.int64)
_ONE_TERRAIN = np.zeros(0, dtype=np.bool_)  # ground rows' ``taken`` when one terrain gives rows
_NO_GRAVITY = np.zeros(0)  # the preparation's ``gravity`` when impacts are not reconstructed
_NO_SHIFT = np.zeros((2, 0))  # the solve's ``shift`` when no impact pair is moved apart
_NO_SLEEPER = np.zeros(0, dtype=np.bool_)  # the preparation's ``slept`` when nobody slept
_NO_ROW_OF = np.zeros(0, dtype=np.int32)  # its ``row_of`` when nobody rests on the ground


@njit
def most_radii_per_substep(v, r, inv_mass, h):  # pragma: no cover - compiled
    """The largest ``|v_i| h / r_i`` over the movable particles (0 with none): how many of its own
    radii the fastest particle, for its size, moves in the next substep. Above 1, a particle
    crosses more than its radius between two contact passes: contacts can be missed or found deep.
    (A non-finite speed is the guard's business: it gives inf or NaN here, never an error.)"""
    most = 0.0
    for i in range(v.shape[0]):
        if inv_mass[i] == 0.0 or r[i] <= 0.0:
            continue
        s2 = v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2]
        ratio = math.sqrt(s2) * h / r[i]
        if ratio > most:
            most = ratio
    return most


def _speeds(v: np.ndarray) -> np.ndarray:
    """|v| per row (m/s) without overflowing in v . v: finite up to the float range, inf past it, no warning."""
    with np.errstate(over="ignore"):
        return np.hypot.reduce(v, axis=1)


def _share_bound(cs: CollisionSet, terrains: Sequence[Terrain], gravity: np.ndarray, h: float) -> float:
    """The largest velocity change (m/s) a resting contact's force makes over a substep, for the dv h/2
    share: the support's normal force cancels at most the pull |g| h, and friction adds at most mu
    times that across, so |g| h sqrt(1 + mu^2) with the largest friction any contact can have."""
    if cs.count == 0:
        return 0.0
    mu = float(cs.friction.max()) * max([1.0, *(t.friction for t in terrains)])
    return float(np.hypot.reduce(gravity)) * h * math.sqrt(1.0 + mu * mu)


def solve_contacts(cs: CollisionSet, pairs: Pairs, *, h: float = 0.0, iterations: int = 6, position_iterations: int = 2,
                   restitution_threshold: float = 0.5, beta: float = 0.5, slop: float = 0.002,
                   max_correction: float = 0.2, wake_speed: float = 0.05,
                   warm_start: float = 1.0, keep_sleeping: bool = True, wake_depth: int = WAKE_DEPTH,
                   rest_drift: float = 0.5,
                   parallel: bool = False, terrains: Sequence[Terrain] = (),
                   gravity: np.ndarray | None = None, ballistic: bool = False, ground_rest_speed: float = 0.01,
                   scratch: _Scratch | None = None) -> int:
    """Resolve the contacts among ``pairs`` in place on the arrays of ``cs``; return the contact count.

    ``h`` is the substep (s) the contacts end; with ``terrains``, resting particle-ground contacts
    join the sweeps (see the module docstring). ``gravity``: the acceleration the substep
    integrated (m/s^2; None: none); with ``ballistic`` (it integrated free flight exactly) and
    h > 0, impacts rebound from their moment of touch ("Impacts"), else from where they are.
    ``ground_rest_speed``: the terrain system's ``rest_speed`` (m/s): particles it would bounce
    get no ground row. ``rest_drift``: how far the integration scheme moves a particle at rest over
    the substep, in g h^2 (exact 1/2, symplectic Euler 1, explicit Euler 0): a sleeper woken here
    is moved so, and kicked by g h, as integrate would have (gravity alone: integrate discarded its
    forces and drag rate; ``gravity`` None, as when integrate is off, moves nothing).
    """
    m = pairs.count
    scratch = scratch or _Scratch()
    if m == 0:  # (nothing to warm start from next time, but the sleepers' contacts with keep_sleeping)
        if keep_sleeping:
            keep_sleeping_contacts(cs, scratch, warm_start)
        else:
            scratch.forget()
        return 0
    x, v, w, r = cs.position, cs.velocity, cs.inv_mass, cs.radius
    n = cs.count
    asleep = cs.asleep
    ground_gravity = np.zeros(3) if gravity is None else np.asarray(gravity, dtype=np.float64).reshape(3)
    # the contacts in solve order, in scratch (the pair list is left as it is): partitioned into
    # three groups (both in half 0 of space, both in half 1, straddling), each coloured
    split = np.array([0, m, m], dtype=np.int64)  # groups [0, s1), [s1, s2), [s2, m)
    halves = pairs.part is not None and pairs.part.shape[0] >= cs.count  # the broadphase split space in two
    # the colouring reads (oi, oj) and writes its order into (pi, pj)
    if halves and pairs.split is not None:  # the broadphase found them in those groups already
        oi, oj = pairs.i[:m], pairs.j[:m]
        split[1], split[2] = pairs.split
    else:
        oi, oj = scratch.get("oi", (m,), np.int32), scratch.get("oj", (m,), np.int32)
        if halves:
            n0, n1 = _partition(pairs.i[:m], pairs.j[:m], pairs.part, oi, oj)
            split[1], split[2] = n0, n0 + n1
        else:
            oi[:] = pairs.i[:m]
            oj[:] = pairs.j[:m]
    slept = _NO_SLEEPER  # who slept through this substep's integration and sleeps still
    if asleep.any():  # (nobody asleep: nobody to wake, and no pass over the contacts)
        slept = scratch.get("slept", (n,), np.bool_)
        slept[:] = asleep
        if _wake(oi, oj, x, v, w, r, asleep, cs.rest_time, wake_speed, pairs.wake_margin,
                 scratch.get("flags", (n,), np.bool_), ground_gravity * h):
            # the wake spreads through the sleepers they touch; their pairs join the straddling group
            si, sj, _ = spread_wake(x, r, w, asleep, cs.rest_time, slept, wake_depth, pairs.margin,
                                    pairs.wake_margin)
            if si.shape[0]:
                more = m + si.shape[0]
                ai, aj = scratch.get("oi_woken", (more,), np.int32), scratch.get("oj_woken", (more,), np.int32)
                ai[:m], aj[:m], ai[m:], aj[m:] = oi, oj, si, sj
                oi, oj, m = ai, aj, more
            # the woken slept through this substep's integration: they fall from rest now as if they
            # had not (their supports' impulses then hold their weight, and they get their ground rows)
            woken = np.flatnonzero(slept & ~asleep)
            v[woken] += ground_gravity * h
            x[woken] += (rest_drift * h * h) * ground_gravity
            slept[woken] = False
    pi, pj = scratch.get("pi", (m,), np.int32), scratch.get("pj", (m,), np.int32)
    bins = scratch.get("bins", (3 * bins_needed(m, CHUNK), 3), np.int64)
    gbins = np.zeros((3, 2), dtype=np.int64)
    colour = colour_groups_parallel if parallel else colour_groups
    colour(oi, oj, split, CHUNK, scratch.get("mask", (cs.count,), np.int64), scratch.get("colour", (m,), np.int64),
           np.zeros((3, COLOURS + 2), np.int64), pi, pj, bins, gbins)  # from (oi, oj) into (pi, pj)
    C = scratch.get("contacts", (NCOL * m,))[: NCOL * m].reshape(NCOL, m)  # rows: contact_sweeps' columns
    bounds = np.linspace(0, m, min(CHUNKS, m) + 1).astype(np.int64)
    prep = _prep_parallel if parallel else _prep_serial
    spec = pairs.margin if h > 0.0 else 0.0
    impact = scratch.get("impact", (n,), np.bool_)  # particles that bounced this substep
    impact[:] = False
    touching = scratch.get("touching", (n,), np.bool_)  # particles in a resting contact (or ground row)
    touching[:] = False
    # the impulses of the previous substep (stored on the scratch): recalled after preparing
    ids = cs.id
    prev_n = scratch.prev_n
    warm = warm_start > 0.0 and prev_n > 0
    row_start, row_id, entry_part, entry_imp, prev_gpn, prev_gpt, moved, old_row = scratch.stored(n, m, ids, warm)
    toi = ballistic and h > 0.0
    g = ground_gravity if toi else _NO_GRAVITY
    rows = scratch.get("rows", (n,), np.int64)
    gnormal, gref, gpt = scratch.get("gnormal", (n, 3)), scratch.get("gref", (n, 3)), scratch.get("gpt", (n, 3))
    gmu, gpn = scratch.get("gmu", (n,)), scratch.get("gpn", (n,))
    k = 0
    taken = _ONE_TERRAIN
    if len(terrains) > 1:
        taken = scratch.get("ground_taken", (n,), np.bool_)
        taken[:] = False
    for t, terrain in enumerate(terrains):
        # the first terrain's rows go straight into place; a later one's into scratch, then after them
        out = (rows, gnormal, gref, gmu, gpn, gpt) if t == 0 else (
            scratch.get("more_rows", (n,), np.int64), scratch.get("more_gnormal", (n, 3)),
            scratch.get("more_gref", (n, 3)), scratch.get("more_gmu", (n,)), scratch.get("more_gpn", (n,)),
            scratch.get("more_gpt", (n, 3)))
        rule = np.array([terrain.restitution, *ground_gravity, h, ground_rest_speed, 1.0 if ballistic else 0.0])
        ground_args = (x, v, r, w, asleep, cs.friction, cs.restitution, terrain.heights, terrain.clearance(),
                       terrain.x0, terrain.z0, terrain.cell, terrain.friction, rule, *out, taken)
        if parallel:
            found = _ground_rows_parallel(*ground_args, scratch.get("ground_found", (CHUNKS,), np.int64))
        else:
            found = _ground_rows(*ground_args)
        if t > 0:
            for into, made in zip((rows, gnormal, gref, gmu, gpn, gpt), out, strict=True):
                into[k : k + found] = made[:found]
        k += found
    rows, gnormal, gref, gmu, gpn, gpt = rows[:k], gnormal[:k], gref[:k], gmu[:k], gpn[:k], gpt[:k]
    touching[rows] = True  # (a ground row is a resting contact)
    # for the impacts' closing acceleration: who rests on the ground, and on which plane (ground rows)
    row_of = _NO_ROW_OF
    if toi and k:
        row_of = scratch.get("row_of", (n,), np.int32)
        row_of[:] = -1
        row_of[rows] = np.arange(k, dtype=np.int32)
    shift = scratch.get("shift", (2 * m,))[: 2 * m].reshape(2, m)  # impact pairs' separation, m (i, j)
    prep(bounds, pi, pj, x, v, w, asleep, r, cs.restitution, cs.friction, restitution_threshold,
         spec, 1.0 / h if h > 0.0 else 0.0, C, impact, not warm, g, shift, touching,
         slept if toi else _NO_SLEEPER, row_of, gnormal)  # (with a warm start, recall writes the impulses)
    if warm:
        recall = recall_parallel if parallel else recall_serial
        d = scratch.dormant.view
        recall(bounds, pi, pj, C, float(warm_start), prev_n, moved, old_row, row_start, entry_part, entry_imp, d.live,
               d.key_lo, d.key_hi, d.imp, d.stamp, d.valid, d.since, ids)
    # ground rows of half 0 first, then half 1 (each solved with its half's contacts), stable
    kg = np.array([0, k, k], dtype=np.int64)
    if k and halves:
        kg[1] = _split_by_half(rows, gnormal, gref, gmu, pairs.part, scratch.get("rows_tmp", (k,), np.int64),
                               scratch.get("gnormal_tmp", (k, 3)), scratch.get("gref_tmp", (k, 3)),
                               scratch.get("gmu_tmp", (k,)))
    v_before = scratch.get("v_before", (n, 3))
    v_before[:] = v
    if warm:
        d = scratch.dormant.view
        warm_ground(v, warm_start, prev_n, moved, old_row, rows, gnormal, gpn, gpt, prev_gpn, prev_gpt, d.live, d.gpn,
                    d.gpt, d.valid)
    solve = solve_parallel if parallel else solve_serial
    solve(pi, pj, x, v, r, C, bins, gbins, scratch.get("stage", (2, STAGE)), rows, kg, gnormal, gref, gmu, gpn,
          gpt, iterations, position_iterations, beta, slop, max_correction, v_before, 0.5 * h, impact, warm,
          not all_finite(v), shift if toi and impact.any() else _NO_SHIFT, touching, _share_bound(cs, terrains,
                                                                                                   ground_gravity, h))
    # the contacts of two particles still asleep (the broadphase reported none) stay in the dormant table
    if keep_sleeping and warm:
        scratch.dormant.keep(n, prev_n, row_start, entry_part, entry_imp, prev_gpn, prev_gpt, row_id, moved, old_row,
                             asleep, ids)
    else:
        scratch.dormant.clear()
    entry_part = scratch.get("entry_part", (m,), np.int32)
    entry_imp = scratch.get("entry_imp", (m, 4))
    if parallel:
        store_impulses_parallel(pi, pj, ids, n, C, rows, gpn, gpt, row_start, row_id, entry_part, entry_imp,
                                prev_gpn, prev_gpt, split)
    else:
        store_impulses(pi, pj, ids, n, C, rows, gpn, gpt, row_start, row_id, entry_part, entry_imp,
                       prev_gpn, prev_gpt)
    scratch.prev_n, scratch.prev_m = n, m
    return m


_EMPTY_C = np.zeros((NCOL, 0))


def keep_sleeping_contacts(cs: CollisionSet, scratch: _Scratch, warm_start: float) -> None:
    """A substep without pairs: keep the sleepers' contacts and ground impulses in the dormant table,
    drop the rest (:mod:`systems.contact_memory`, "Sleepers keep theirs"): the active table is left
    empty (it already is after such a substep, rows unmoved)."""
    n, prev_n, asleep = cs.count, scratch.prev_n, cs.asleep
    if warm_start <= 0.0 or prev_n == 0 or not asleep.any():
        scratch.forget()
        return
    ids = cs.id
    table = scratch.stored(n, 0, ids, True)
    scratch.dormant.keep(n, prev_n, table.row_start, table.entry_part, table.entry_imp, table.prev_gpn,
                         table.prev_gpt, table.row_id, table.moved, table.old_row, asleep, ids)
    if scratch.prev_m or table.moved:
        no_contact = np.zeros(0, np.int32)
        store_impulses(no_contact, no_contact, ids, n, _EMPTY_C, _NO_ROWS, np.zeros(0), np.zeros((0, 3)),
                       table.row_start, table.row_id, table.entry_part, table.entry_imp, table.prev_gpn,
                       table.prev_gpt)
    scratch.prev_n, scratch.prev_m = n, 0


class Narrowphase(System):
    """Sphere-sphere contacts: restitution, Coulomb friction, non-energetic position projection."""

    name = "narrowphase"
    stage = "collide"
    unique = True
    query = (Transform, Collider)
    after = ("broadphase", "merge")
    before = ("terrain",)
    params = {
        "iterations": Field(Int(ge=1, le=1000), default=6, doc="Gauss-Seidel velocity sweeps per substep"),
        "position_iterations": Field(Int(ge=0, le=1000), default=2, doc="position projection sweeps per substep"),
        "restitution_threshold": Field(
            Float(ge=0.0), default=0.5, unit="m/s",
            doc="approach speed below which contacts do not bounce (resting contacts)",
        ),
        "position_fraction": Field(
            Float(gt=0.0, le=1.0), default=0.5, doc="fraction beta of the penetration removed per sweep",
        ),
        "slop": Field(Float(ge=0.0), default=0.002, unit="m", doc="penetration left alone (keeps contacts steady)"),
        "max_correction": Field(
            Float(gt=0.0), default=0.2, unit="m", doc="largest position push per contact per sweep",
        ),
        "wake_speed": Field(
            Float(gt=0.0), default=0.05, unit="m/s",
            doc="an awake particle faster than this (as the last substep left it, before this substep's gravity) "
                "wakes the sleepers it touches",
        ),
        "wake_depth": Field(
            Int(ge=0, le=64), default=None,
            doc="contact layers of sleepers a wake spreads through within its substep, with keep_sleeping "
                "(default 3; without keep_sleeping 0, and more is refused: the woken layers would start their "
                "contacts cold and sag; 0: only the sleepers the mover touches wake)",
        ),
        "warm_start": Field(
            Float(ge=0.0, le=1.0), default=1.0,
            doc="fraction of last substep's impulse each persisting contact starts from (0: cold start)",
        ),
        "ground": Field(
            Bool(), default=True,
            doc="solve resting particle-terrain contacts together with the particle contacts",
        ),
        "keep_sleeping": Field(
            Bool(), default=True,
            doc="keep the warm-start impulses of contacts between sleepers, so a pile woken later starts "
                "from its support forces instead of sagging, and a wake can spread through it (wake_depth); "
                "they are kept apart, in a table that costs a settled substep a pass over a flag per particle",
        ),
    }

    iterations: int
    position_iterations: int
    restitution_threshold: float
    position_fraction: float
    slop: float
    max_correction: float
    wake_speed: float
    wake_depth: int | None
    warm_start: float
    keep_sleeping: bool
    ground: bool

    def setup(self) -> None:
        self._scratch = _Scratch()
        self.contacts = 0
        #: substeps after which some particle was to move more than its own radius in the next one
        #: (|v| h > r: contacts can be missed or found deep; the setup check sees only the speeds at
        #: the start, not those gravity adds), and the most radii per substep seen; ``lawine run``
        #: warns when not 0
        self.fast_substeps = 0
        self.most_radii = 0.0
        #: contact layers a wake spreads through in its substep (systems.wake_spread)
        self.spread_depth = self._spread_depth()
        #: the terrains whose resting contacts join the solve (every one, in scene order, with
        #: ``ground``; none while no terrain system runs)
        self.terrains: list[Terrain] = []
        self._revision: int | None = None
        self._follow_params()
        #: free flight is integrated exactly, so an impact's moment of touch can be reconstructed
        scheme = integration_scheme(self.scene)
        self._ballistic = scheme == "exact"
        #: how far the scheme moves a particle at rest over a substep, in g h^2 (for the woken)
        self._rest_drift = REST_DRIFT[scheme]
        if not any(isinstance(e.system, Broadphase) for e in self.scene.schedule.entries):
            self.problem("", "needs the broadphase: add [systems.broadphase] to the scene")
        self._check_step()

    def _follow_params(self) -> None:
        """:attr:`terrains` and :attr:`spread_depth` from ``ground``, ``wake_depth`` and
        ``keep_sleeping`` now: again whenever a physics parameter was given a new value
        (``scene.physics_revision``), so a change while the scene runs acts in the next substep. A
        combination :meth:`_spread_depth` refuses is refused then too (the error names the key)."""
        if self._revision == self.scene.physics_revision:
            return
        running = self._revision is not None
        self._revision = self.scene.physics_revision
        self.terrains = [t for _, (t,) in self.scene.components(Terrain)] if self.ground else []
        refusal = self._depth_refusal()
        if running and refusal:
            # (while the scene runs, a refused value stops the step, with the setup's message)
            from engine.errors import SceneError

            raise SceneError.single(self.scene.spec.file, f"systems.{self.instance_name}.wake_depth", refusal)
        self.spread_depth = self._spread_depth()

    def _spread_depth(self) -> int:
        """``wake_depth``, or its default: a wake spreads only where the woken sleepers' contacts
        start from the impulses they slept with (``keep_sleeping``); started cold, a few layers of
        a heap woken at once sag, faster than ``wake_speed`` against the sleepers under them, which
        wake in turn: a nudge would collapse the heap."""
        if self.wake_depth is None:
            return WAKE_DEPTH if self.keep_sleeping else 0
        refusal = self._depth_refusal()
        if refusal:
            self.problem("wake_depth", refusal)
        return self.wake_depth

    def _depth_refusal(self) -> str:
        """Why ``wake_depth`` cannot be had with ``keep_sleeping`` as they are ("" when it can)."""
        if self.wake_depth is None or self.wake_depth <= 0 or self.keep_sleeping:
            return ""
        return (f"wake_depth = {self.wake_depth} needs keep_sleeping = true: without the sleepers' kept impulses "
                "the layers a wake spreads through start their contacts cold and sag, and wake the heap under "
                "them (set keep_sleeping = true, or remove wake_depth)")

    def _check_step(self) -> None:
        """Reject a substep so long that the initial speeds carry particles through each other, and warn
        of one in which gravity carries a resting particle deep into its support (below)."""
        h = self.scene.dt / self.scene.substeps
        smallest = math.inf
        colliding = set()  # (the blocks with a Collider: an emitter's into another block collides with nothing)
        for _, (tr, col) in self.matches():
            b = tr.block
            colliding.add(id(b))
            if b.count == 0:
                continue
            speed = _speeds(b.live("velocity"))
            k = int(np.argmax(speed))
            rmin = float(col.radius.min())
            smallest = min(smallest, rmin)
            if speed[k] * h > rmin:
                self.scene.report_problem(
                    "scene.dt",
                    f"particle {k} of block {b.name!r} moves {speed[k] * h:.4g} m per substep "
                    f"({speed[k]:.4g} m/s x {h:.4g} s), more than the smallest radius {rmin:.4g} m: "
                    f"contacts would be missed; lower dt or raise substeps",
                )
        # particles an emitter releases later must obey the same bound
        from components.emitter import Emitter

        for _, (em,) in self.scene.components(Emitter):
            if em.pending == 0 or id(em.block) not in colliding:
                continue
            rows = slice(em.emitted, em.count)
            speed = _speeds(em.velocity[rows])
            rmin = float(em.radius[rows].min())
            smallest = min(smallest, rmin)
            if speed.max() * h > rmin:
                self.scene.report_problem(
                    "scene.dt",
                    f"emitter {em.block.name!r} releases particles moving {speed.max() * h:.4g} m per substep "
                    f"({speed.max():.4g} m/s x {h:.4g} s), more than its smallest radius {rmin:.4g} m: "
                    f"contacts would be missed; lower dt or raise substeps",
                )
        # Gravity's own travel: each substep's flight carries a particle resting on another some
        # c |g| h^2 into it before the contacts put it back (c = 1/2 exactly integrated, 1 for the
        # Euler schemes: symplectic Euler moves it by its kick at once, explicit Euler a substep
        # later), so resting contacts overlap about that deep. Measured on stacks of 2, 3 and 5 balls
        # of r = 1 m at dt 0.01: exact, 1/2 |g| h^2 = 0.05 r left a 5-stack 0.2 r low, 0.3 r a 2-stack
        # 0.22 r low, and 0.8 r broke a 3-stack; symplectic Euler, 0.6 r let a 2-stack's top ball fall
        # through. Past a quarter of the smallest radius a warning: the speeds at the start were fine,
        # and a study may want to see it.
        if self._switched_off_in_scene():
            return  # (a choice)
        depth = (0.5 if self._ballistic else 1.0) * float(np.linalg.norm(acting_gravity(self.scene))) * h * h
        if depth > 0.25 * smallest:
            self.scene.report_warning(
                "scene.dt", f"gravity carries a particle resting on another {depth:.4g} m into it in each substep "
                            f"of {h:.4g} s, more than a quarter of the smallest radius {smallest:.4g} m: resting "
                            "contacts overlap that deep, and stacks sink or fall through; lower dt or raise substeps")

    def _integrating(self) -> bool:
        """Whether a system of the integrate stage runs (enabled; lawine's own or a plugin's):
        with none, this substep integrated nothing, so there is no gravity kick for the wake test
        to leave out, nor one to give the woken."""
        schedule = self.scene.schedule
        return any(e.system.stage == "integrate" and schedule.is_enabled(e) for e in schedule.entries)

    def _terrain_rest_speed(self) -> float | None:
        """The terrain system's ``rest_speed`` (m/s): the ground rows leave it the particles it would
        bounce. None without an enabled terrain system: then nothing collides with the terrain, so
        there are no ground rows either (a particle falls through the ground whatever else touches
        anywhere in the scene)."""
        from systems.terrain import TerrainCollision

        schedule = self.scene.schedule
        for entry in schedule.entries:
            if isinstance(entry.system, TerrainCollision) and schedule.is_enabled(entry):
                return float(entry.system.rest_speed)
        return None

    def process(self, dt: float) -> None:
        pairs: Pairs | None = self.scene.resources.get("pairs")
        cs: CollisionSet | None = self.scene.resources.get("collision")
        if pairs is None or cs is None or pairs.time != self.scene.time:
            # the broadphase did not run this substep (switched off): nothing to solve, and the warm
            # start is kept for when it runs again (rows that moved meanwhile are matched by id; the
            # impulses are those of the last substep solved), so a pile does not start its contacts
            # cold and sag after the broadphase was off for a moment
            self.contacts = 0
            return
        if not cs.current():
            # rows moved since the broadphase gathered them (a system between the two spawned or
            # killed: a plugin's sink, the guard's kill mode): its pairs and copies are of other rows,
            # and solving them would write one particle's state over another's. Found again.
            finder = self.scene.resources.get("broadphase")
            if finder is None:
                self.contacts = 0
                return
            finder.process(dt)
            pairs, cs = self.scene.resources["pairs"], self.scene.resources["collision"]
        self._follow_params()
        self._watch_speeds(cs, dt)  # (with no pair too: particles that passed through each other find none)
        if pairs.count == 0:  # nothing touches (the sleepers' contacts are kept)
            self.contacts = 0
            if self.keep_sleeping:
                keep_sleeping_contacts(cs, self._scratch, self.warm_start)
            else:
                self._scratch.forget()
            return
        rest_speed = self._terrain_rest_speed()
        self.contacts = solve_contacts(
            cs, pairs, h=dt,
            iterations=self.iterations, position_iterations=self.position_iterations,
            restitution_threshold=self.restitution_threshold, beta=self.position_fraction, slop=self.slop,
            max_correction=self.max_correction, wake_speed=self.wake_speed, wake_depth=self.spread_depth,
            rest_drift=self._rest_drift,
            warm_start=self.warm_start, keep_sleeping=self.keep_sleeping,
            parallel=self.scene.threads > 1 and pairs.count >= PARALLEL_MIN,
            terrains=self.terrains if rest_speed is not None else (),
            gravity=acting_gravity(self.scene) if self._integrating() else None,
            ballistic=self._ballistic,
            ground_rest_speed=math.inf if rest_speed is None else rest_speed, scratch=self._scratch,
        )
        cs.scatter()

    def _watch_speeds(self, cs: CollisionSet, h: float) -> None:
        """Count a substep in which a particle moved more than its own radius (the velocities the
        integration ended the substep with: those that moved it, and will move it next)."""
        most = float(most_radii_per_substep(cs.velocity[: cs.count], cs.radius[: cs.count], cs.inv_mass[: cs.count], h))
        if most > 1.0:
            self.fast_substeps += 1
            self.most_radii = max(self.most_radii, most)
