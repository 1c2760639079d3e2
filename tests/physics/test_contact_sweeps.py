"""The narrowphase's coloured sweeps against a plain Gauss-Seidel written out here, contact by contact.

:mod:`systems.contact_sweeps` reorders the contacts by colour and updates each colour in vector
batches. That must be *exactly* Gauss-Seidel in the new order: the reference below applies the
update of the narrowphase docstring (normal impulse clamped at 0, friction clamped to the Coulomb
cone, positions pushed apart by beta (p - slop) capped at max_correction) one contact at a time in
plain Python, and the sweeps must agree with it to rounding. The colouring itself must be a
reordering of the same contacts in which no batch holds a particle twice, and the solve must give
the same bits with one thread and with two.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from systems import contact_sweeps as S

pytestmark = pytest.mark.usefixtures("two_threads")  # the parallel kernels really run in parallel


def _contacts(rng, n: int, m: int, hub: int = 0):
    """m random pairs (i < j) among n particles, sorted by i; ``hub`` extra pairs all on particle 0
    (more than the 63 colours a particle can take: those go to the sequential bin)."""
    i = rng.integers(0, n - 1, m)
    j = np.minimum(i + rng.integers(1, 40, m), n - 1)
    i = np.concatenate([i, np.zeros(hub, np.int64)])
    j = np.concatenate([j, rng.integers(1, n, hub)])
    pairs = np.unique(np.stack([i, j], axis=1), axis=0)  # sorted by (i, j), no duplicates
    pairs = pairs[pairs[:, 0] < pairs[:, 1]]
    return pairs[:, 0].astype(np.int32).copy(), pairs[:, 1].astype(np.int32).copy()


def _three_groups(rng, half: int, m0: int, m1: int, m2: int):
    """Contacts as the narrowphase partitions them: m0 among particles 0..half-1, m1 among
    half..2 half-1 (no particle shared with the first group), m2 straddling anywhere; and the split."""
    ia, ja = _contacts(rng, half, m0)
    ib, jb = _contacts(rng, half, m1)
    ic, jc = _contacts(rng, 2 * half, m2)
    pi = np.concatenate([ia, ib + half, ic])
    pj = np.concatenate([ja, jb + half, jc])
    return pi, pj, np.array([0, ia.shape[0], ia.shape[0] + ib.shape[0]], np.int64)


def _colour(pi, pj, split, n, chunk, parallel=False):
    """Colour (pi, pj) in place (the kernels read a copy and write the colour order back)."""
    m = pi.shape[0]
    bins = np.zeros((3 * S.bins_needed(m, chunk), 3), np.int64)
    gbins = np.zeros((3, 2), np.int64)
    kernel = S.colour_groups_parallel if parallel else S.colour_groups
    kernel(pi.copy(), pj.copy(), split, chunk, np.zeros(n, np.int64), np.zeros(m, np.int64),
           np.zeros((3, S.COLOURS + 2), np.int64), pi, pj, bins, gbins)
    return bins, gbins


@pytest.mark.parametrize("chunk", [64, 4096])
def test_colouring_reorders_the_contacts_and_no_batch_repeats_a_particle(chunk):
    rng = np.random.default_rng(1)
    n = 500
    pi, pj = _contacts(rng, n, 3000, hub=150)
    before = sorted(zip(pi.tolist(), pj.tolist()))
    split = np.array([0, 1200, 2000], np.int64)  # three groups (not disjoint here: only the order is tested)
    bins, gbins = _colour(pi, pj, split, n, chunk)
    assert sorted(zip(pi.tolist(), pj.tolist())) == before  # the same contacts
    ends = [1200, 2000, pi.shape[0]]
    kinds = set()
    covered = []
    for g in range(3):
        for b in range(gbins[g, 0], gbins[g, 1]):
            lo, hi, kind = bins[b]
            assert split[g] <= lo < hi <= ends[g]  # a bin stays inside its group
            assert (lo - split[g]) // chunk == (hi - 1 - split[g]) // chunk  # and inside its chunk
            covered.extend(range(lo, hi))
            kinds.add(int(kind))
            if kind == S.BATCHED:
                particles = np.concatenate([pi[lo:hi], pj[lo:hi]])
                assert np.unique(particles).shape[0] == particles.shape[0]
    assert sorted(covered) == list(range(pi.shape[0]))  # every contact in exactly one bin
    assert kinds == {S.BATCHED, S.SEQUENTIAL}  # the hub's 150 contacts overflow 63 colours


def test_parallel_colouring_equals_the_serial_one():
    rng = np.random.default_rng(2)
    n = 600
    pi, pj, split = _three_groups(rng, 300, 1500, 1400, 200)
    p1, q1 = pi.copy(), pj.copy()
    b1, g1 = _colour(p1, q1, split, n, 256)
    p2, q2 = pi.copy(), pj.copy()
    b2, g2 = _colour(p2, q2, split, n, 256, parallel=True)
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(q1, q2)
    np.testing.assert_array_equal(g1, g2)
    for g in range(3):
        np.testing.assert_array_equal(b1[g1[g, 0]:g1[g, 1]], b2[g2[g, 0]:g2[g, 1]])


def _rows(rng, m):
    C = np.zeros((S.NCOL, m))
    d = rng.normal(size=(m, 3))
    C[[S.N0, S.N1, S.N2]] = (d / np.linalg.norm(d, axis=1, keepdims=True)).T
    C[S.WI] = np.where(rng.random(m) < 0.1, 0.0, rng.uniform(0.2, 2.0, m))
    C[S.WJ] = rng.uniform(0.1, 2.0, m)
    C[S.ME] = 1.0 / (C[S.WI] + C[S.WJ])
    C[S.TG] = rng.uniform(0.0, 1.0, m)
    C[S.FR] = np.where(rng.random(m) < 0.2, 0.0, rng.uniform(0.0, 0.8, m))
    C[S.PN] = np.where(rng.random(m) < 0.5, rng.uniform(0.0, 0.3, m), 0.0)  # some warm-started
    C[S.RS] = rng.uniform(0.5, 1.0, m)
    inactive = rng.random(m) < 0.05
    C[:, inactive] = 0.0
    C[S.RS, inactive] = 1.0
    return C


def _reference_velocity_sweep(pi, pj, v, C):
    """Plain Gauss-Seidel: for each contact in order, the update of the narrowphase docstring."""
    for c in range(pi.shape[0]):
        i, j = pi[c], pj[c]
        me, wi, wj = C[S.ME, c], C[S.WI, c], C[S.WJ, c]
        if me == 0.0:
            continue
        n = C[[S.N0, S.N1, S.N2], c]
        u = v[j] - v[i]
        pn = max(C[S.PN, c] - me * (u @ n - C[S.TG, c]), 0.0)
        dp = pn - C[S.PN, c]
        u = u + (wi + wj) * dp * n
        old_t = C[[S.T0, S.T1, S.T2], c]
        t = old_t - me * (u - (u @ n) * n)
        limit = C[S.FR, c] * pn
        if np.linalg.norm(t) > limit:
            t = t * (limit / np.linalg.norm(t))
        impulse = dp * n + (t - old_t)
        v[i] -= wi * impulse
        v[j] += wj * impulse
        C[S.PN, c] = pn
        C[[S.T0, S.T1, S.T2], c] = t


def _reference_position_sweep(pi, pj, x, C, beta, slop, max_corr):
    for c in range(pi.shape[0]):
        i, j = pi[c], pj[c]
        if C[S.ME, c] == 0.0:
            continue
        d = x[j] - x[i]
        dist = math.sqrt(d @ d)
        pen = C[S.RS, c] - dist
        if pen <= slop:
            continue
        n = d / dist
        corr = min(beta * (pen - slop), max_corr)
        s = corr / (C[S.WI, c] + C[S.WJ, c])
        x[i] -= C[S.WI, c] * s * n
        x[j] += C[S.WJ, c] * s * n


def test_coloured_sweeps_are_gauss_seidel_in_colour_order():
    rng = np.random.default_rng(3)
    n = 400
    pi, pj = _contacts(rng, n, 2500, hub=100)
    split = np.array([0, pi.shape[0], pi.shape[0]], np.int64)
    bins, gbins = _colour(pi, pj, split, n, 512)  # pi, pj now in colour order
    m = pi.shape[0]
    C = _rows(rng, m)
    v = rng.normal(size=(n, 3))
    x = rng.uniform(0.0, 4.0, (n, 3))
    C_ref, v_ref, x_ref = C.copy(), v.copy(), x.copy()
    v_start, x_start = v.copy(), x.copy()
    U = np.zeros(S.STAGE)
    for _ in range(3):
        S.sweep_velocities(pi, pj, v, C, bins, gbins[0, 0], gbins[0, 1], U)
        _reference_velocity_sweep(pi, pj, v_ref, C_ref)
    np.testing.assert_allclose(v, v_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(C, C_ref, rtol=1e-12, atol=1e-12)
    assert np.abs(v - v_start).max() > 0.1  # the sweeps did something
    for _ in range(2):
        S.sweep_positions(pi, pj, x, C, bins, gbins[0, 0], gbins[0, 1], U, 0.5, 0.002, 0.2)
        _reference_position_sweep(pi, pj, x_ref, C_ref, 0.5, 0.002, 0.2)
    np.testing.assert_allclose(x, x_ref, rtol=1e-12, atol=1e-12)
    assert np.abs(x - x_start).max() > 0.01


def test_parallel_solve_equals_the_serial_one_bit_for_bit():
    rng = np.random.default_rng(5)
    n = 800
    pi, pj, split = _three_groups(rng, 400, 2000, 1800, 150)
    bins, gbins = _colour(pi, pj, split, n, 1024)
    C0 = _rows(rng, pi.shape[0])
    v0 = rng.normal(size=(n, 3))
    x0 = rng.uniform(0.0, 6.0, (n, 3))
    rows = np.concatenate([np.arange(0, 400, 7), np.arange(400, n, 7)])  # ground rows of half 0, then half 1
    k = rows.shape[0]
    kg = np.array([0, np.searchsorted(rows, 400), k])
    gnormal = np.tile([0.0, 1.0, 0.0], (k, 1))
    gref = np.zeros((k, 3))  # the ground plane y = 0
    # some impact pairs moved apart (active rows only: an impact has a positive inverse mass)
    moved = (rng.uniform(size=pi.shape[0]) < 0.05) & (C0[S.WI] + C0[S.WJ] > 0.0)
    shift = np.stack([np.where(moved, 0.006, 0.0), np.where(moved, 0.004, 0.0)])
    out = []
    for kernel in (S.solve_serial, S.solve_parallel):
        x, v, C = x0.copy(), v0.copy(), C0.copy()
        gpn, gpt = np.zeros(k), np.zeros((k, 3))
        kernel(pi, pj, x, v, np.full(n, 0.3), C, bins, gbins, np.zeros((2, S.STAGE)), rows, kg, gnormal,
               gref, np.full(k, 0.4), gpn, gpt, 4, 2, 0.5, 0.002, 0.2, v0.copy(), 0.004, np.zeros(n, np.bool_),
               True, False, shift, np.ones(n, np.bool_), 9.81 * 0.008)
        out.append(np.concatenate([x.ravel(), v.ravel(), C.ravel(), gpn, gpt.ravel()]))
    np.testing.assert_array_equal(out[0], out[1])
    assert not np.array_equal(out[0][: 3 * n], x0.ravel())


@pytest.mark.parametrize("terrain_count", [1, 2])
def test_parallel_contact_solve_equals_the_serial_one_over_substeps_with_kills(terrain_count):
    """The whole narrowphase solve (partition, colouring, preparation, warm start recalled and
    stored, ground rows, sweeps) with parallel kernels gives the serial bits, substep after
    substep, also when a kill shifts the rows in between; with two overlapping terrains too
    (ground rows from both, one per particle), impacts under gravity and sleepers waking."""
    from components.particles import ParticleBlock
    from components.terrain import Terrain
    from systems.broadphase import CollisionSet, Grid, Pairs
    from systems.narrowphase import _Scratch, solve_contacts

    rng = np.random.default_rng(9)
    n = 3000
    terrains = [Terrain(rng.uniform(0.0, 0.3, (24, 24)), cell=0.5, x0=-6.0, z0=-6.0, friction=1.0),
                Terrain(rng.uniform(0.0, 0.5, (24, 24)), cell=0.5, x0=2.0, z0=-6.0, friction=0.5)][:terrain_count]
    x = rng.uniform([-5.0, 0.2, -5.0], [5.0, 2.5, 5.0], (n, 3))
    v0 = rng.normal(0.0, 1.0, (n, 3))  # fast enough for impacts (time of impact, separation shifts)
    sleepers = rng.uniform(size=n) < 0.1  # and some sleepers, which the wake test may wake
    runs = []
    for parallel in (False, True):
        block = ParticleBlock(n)
        block.spawn(position=x.copy(), velocity=v0.copy(), radius=0.25, mass=1.0,
                    restitution=0.6, friction=0.4)
        block.live("asleep")[:] = sleepers
        block.live("velocity")[sleepers] = 0.0
        scratch, grid, out, contacts, impacts = _Scratch(), Grid(), [], [], 0
        for step in range(6):
            if step == 3:
                mask = np.zeros(block.count, dtype=bool)
                mask[::97] = True
                block.kill(mask)
            cs = CollisionSet()
            cs.gather([block])
            cs.velocity[:, 1] -= 9.81 * 0.01
            cs.position += cs.velocity * 0.01
            i, j = grid.find(cs.position, cs.radius, cs.asleep, 0.005, parallel)
            contacts.append(solve_contacts(cs, Pairs(i.copy(), j.copy(), 0.005, 0.05, grid.part.copy()), h=0.01,
                                           parallel=parallel, terrains=terrains, gravity=np.array([0.0, -9.81, 0.0]),
                                           ballistic=True, scratch=scratch))
            impacts += int(scratch._arrays["impact"][: cs.count].sum())
            out.append(np.concatenate([block.live("position").ravel(), block.live("velocity").ravel(),
                                       block.live("asleep").ravel()]))
        runs.append(out)
        assert min(contacts) > 500  # a crowded cloud: contacts every substep
        assert impacts > 100  # and impacts, reconstructed from their moment of touch
    for serial, threaded in zip(*runs):
        np.testing.assert_array_equal(serial, threaded)


def _sweep_result(kind, pi, pj, v, x, C, bins, gbins):
    """(particle state, C) after one sweep of ``kind`` on copies."""
    v, x, C, U = v.copy(), x.copy(), C.copy(), np.zeros(S.STAGE)
    b0, b1 = gbins[0, 0], gbins[0, 1]
    if kind == "velocity":
        S.sweep_velocities(pi, pj, v, C, bins, b0, b1, U)
        return v, C
    if kind == "position":
        S.sweep_positions(pi, pj, x, C, bins, b0, b1, U, 0.5, 0.002, 0.2)
        return x, C
    S.sweep_warm(pi, pj, v, C, bins, b0, b1, U)
    return v, C


@pytest.mark.parametrize("kind, reads, writes", [
    ("velocity", S.VELOCITY_READS, S.VELOCITY_WRITES),
    ("position", S.POSITION_READS, ()),
    ("warm", S.WARM_READS, ()),
])
def test_each_sweep_depends_on_exactly_the_rows_it_declares(kind, reads, writes):
    # the roofline benchmark counts these rows as a sweep's memory traffic: a row the result depends
    # on must be listed, and a listed row must matter (changing it changes the result)
    rng = np.random.default_rng(7)
    n = 300
    pi, pj = _contacts(rng, n, 1500)
    split = np.array([0, pi.shape[0], pi.shape[0]], np.int64)
    bins, gbins = _colour(pi, pj, split, n, 512)
    C = _rows(rng, pi.shape[0])
    C[[S.T0, S.T1, S.T2]] = rng.normal(0.0, 0.05, (3, pi.shape[0])) * (C[S.ME] != 0.0)  # warm tangents
    v = rng.normal(size=(n, 3))
    x = rng.uniform(0.0, 3.0, (n, 3))
    state, after = _sweep_result(kind, pi, pj, v, x, C, bins, gbins)
    for row in range(S.NCOL):
        changed = C.copy()
        # another value, and zero for a tenth (zero switches contacts off via ME, cones via FR)
        changed[row] = np.where(rng.random(pi.shape[0]) < 0.1, 0.0, C[row] * 1.3 + 0.01)
        state2, after2 = _sweep_result(kind, pi, pj, v, x, changed, bins, gbins)
        compared = np.arange(S.NCOL) if row in writes else np.delete(np.arange(S.NCOL), row)  # (the row itself differs)
        depends = not (np.array_equal(state, state2) and np.array_equal(after[compared], after2[compared]))
        assert depends == (row in reads), f"{kind} sweep, row {row}"
    written = [r for r in range(S.NCOL) if not np.array_equal(after[r], C[r])]
    assert written == sorted(writes)


def _reference_ground_velocity_sweep(rows, v, gnormal, gmu, gpn, gpt):
    """Ground rows one by one (narrowphase docstring): per unit mass, target normal velocity 0."""
    for k, i in enumerate(rows):
        n = gnormal[k]
        pn = max(gpn[k] - v[i] @ n, 0.0)
        v[i] += (pn - gpn[k]) * n
        gpn[k] = pn
        t = gpt[k] - (v[i] - (v[i] @ n) * n)
        limit = gmu[k] * pn
        if np.linalg.norm(t) > limit:
            t = t * (limit / np.linalg.norm(t)) if limit > 0.0 else np.zeros(3)
        v[i] += t - gpt[k]
        gpt[k] = t


def test_ground_rows_sweep_like_the_plain_loop_and_lift_out_of_the_exact_surface():
    from components.terrain import surface_at

    rng = np.random.default_rng(11)
    n, k = 900, 600
    rows = np.sort(rng.choice(n, k, replace=False)).astype(np.int64)
    # a planar heightfield tilted in x and z: the surface the rows are made on, exactly
    xs = np.arange(12) * 2.0
    heights = 0.3 * xs[None, :] - 0.2 * xs[:, None] + 5.0
    x = np.column_stack([rng.uniform(1.0, 21.0, n), np.zeros(n), rng.uniform(1.0, 21.0, n)])
    r = rng.uniform(0.1, 0.4, n)
    surf = np.array([surface_at(heights, 0.0, 0.0, 2.0, x[i, 0], x[i, 2]) for i in range(n)])
    x[:, 1] = surf[:, 1] + (r - rng.uniform(0.0, 0.05, n)) / surf[:, 3]  # every particle a little into it
    gnormal = surf[rows][:, 2:5].copy()
    gref = np.column_stack([x[rows, 0], surf[rows, 1], x[rows, 2]])
    gmu = np.where(rng.random(k) < 0.2, 0.0, rng.uniform(0.1, 0.8, k))
    gpn = np.where(rng.random(k) < 0.5, rng.uniform(0.0, 0.2, k), 0.0)
    gpt = rng.normal(0.0, 0.02, (k, 3)) * ((gpn > 0.0) & (gmu > 0.0))[:, None]  # no friction, no tangent
    gpt -= (gpt * gnormal).sum(axis=1, keepdims=True) * gnormal  # warm tangents lie in the plane
    v = rng.normal(size=(n, 3))
    v_ref, gpn_ref, gpt_ref = v.copy(), gpn.copy(), gpt.copy()
    for _ in range(3):
        S._ground_velocities(rows, v, gnormal, gmu, gpn, gpt)
        _reference_ground_velocity_sweep(rows, v_ref, gnormal, gmu, gpn_ref, gpt_ref)
    np.testing.assert_allclose(v, v_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(gpn, gpn_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(gpt, gpt_ref, rtol=1e-12, atol=1e-12)
    assert (gpn > 0.0).sum() > k // 4  # rows pushed: the sweep did something
    # one position sweep with beta = 1, slop 0: each row's particle ends exactly touching the surface
    S._ground_positions(rows, x, r, gnormal, gref, 1.0, 0.0, 1.0)
    after = np.array([surface_at(heights, 0.0, 0.0, 2.0, x[i, 0], x[i, 2]) for i in rows])
    gap = (x[rows, 1] - after[:, 1]) * after[:, 3] - r[rows]  # the terrain system's gap, on the exact surface
    np.testing.assert_allclose(gap, 0.0, atol=1e-12)
