"""The grid broadphase finds exactly the pairs brute force finds.

The reference is the O(N^2) check of every pair with numpy
(:func:`systems.broadphase.brute_force_pairs`), which shares no code with the grid.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from systems.broadphase import CollisionSet, Grid, brute_force_pairs, find_pairs


def _same(x, r, asleep=None, margin=0.0, parallel=False, wake_margin=0.0):
    got = find_pairs(x, r, asleep, margin, parallel, wake_margin)
    want = brute_force_pairs(x, r, asleep, margin, wake_margin)
    want = want[np.lexsort((want[:, 1], want[:, 0]))]
    assert got.shape == want.shape
    np.testing.assert_array_equal(got, want)
    return got


@pytest.mark.parametrize("seed", range(4))
def test_random_particles_match_brute_force(seed):
    rng = np.random.default_rng(seed)
    n = 1500
    x = rng.uniform(-6.0, 6.0, (n, 3))
    r = rng.uniform(0.05, 0.5, n)
    pairs = _same(x, r)
    assert len(pairs) > 100  # the test means something


def test_clustered_particles_match_brute_force():
    rng = np.random.default_rng(7)
    centres = rng.uniform(-50, 50, (6, 3))
    x = np.concatenate([c + rng.normal(0, 0.6, (250, 3)) for c in centres])
    r = rng.uniform(0.1, 0.3, x.shape[0])
    assert len(_same(x, r)) > 500


def test_crowded_cells_beyond_the_vector_buffer_match_brute_force():
    # one big sphere sets a 2 m cell; 3000 small ones crowd a few cells, so a cell's candidates
    # outnumber the by-cell kernel's buffer and those cells take the per-particle loop
    from systems.grid_pairs import CELL_CANDIDATES

    rng = np.random.default_rng(11)
    x = np.concatenate([[[10.0, 10.0, 10.0]], rng.uniform(0.0, 0.8, (3000, 3))])  # within 1-8 cells
    r = np.concatenate([[1.0], rng.uniform(0.005, 0.03, 3000)])
    assert 3000 > CELL_CANDIDATES  # the first cell's half stencil reaches all of them
    pairs = _same(x, r)
    assert len(pairs) > 1000
    _same(x, r, parallel=True)
    # with sleepers (the per-particle loop leaves out pairs of two, and reaches wake_margin farther
    # for a sleeper and an awake one)
    asleep = rng.random(3001) < 0.5
    sleeping = _same(x, r, asleep, wake_margin=0.01)
    assert (asleep[sleeping[:, 0]] != asleep[sleeping[:, 1]]).sum() > 100
    _same(x, r, asleep, wake_margin=0.01, parallel=True)


def test_particles_exactly_on_cell_boundaries():
    # Equal radii 0.25: the cell edge is 2 r (1 + 1e-6), so a lattice of spacing 0.5 puts rows
    # of particles right at cell faces. Spacing 0.5 touches exactly (distance == r_i + r_j: no
    # pair, the test is strict); spacing 0.5 - 1e-12 overlaps (a pair).
    for spacing, expect_pairs in ((0.5, False), (0.5 - 1e-12, True)):
        g = np.arange(-4, 4) * spacing
        x = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
        r = np.full(x.shape[0], 0.25)
        pairs = _same(x, r)
        assert (len(pairs) > 0) == expect_pairs
    # Neighbours of every kind (face, edge, corner of a cell) at just under the cutoff.
    r = np.full(27, 0.5)
    offsets = np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij"), -1).reshape(-1, 3)
    x = offsets * (1.0 - 1e-9) / np.sqrt(np.maximum((offsets**2).sum(1), 1))[:, None] - 3.0
    assert len(_same(x, r)) > 26


@pytest.mark.parametrize("layout", [None, "x", "z", "hashed"])
def test_pairs_at_the_rounded_cutoff_match_brute_force_in_either_row_order(layout):
    # With a margin, r_i + r_j + margin rounds differently summed as (r_i + margin) + r_j: one ulp
    # at the cutoff decides the pair. Pairs set exactly at each of the sums, along x (so the
    # distance is the sum, to the bit), and isolated 8 m apart along z; brute force sums
    # (r_i + r_j) + margin. The grid's answer must be the same in both row orders.
    rng = np.random.default_rng(5)
    ra, rb = rng.uniform(0.05, 0.5, 4000), rng.uniform(0.05, 0.5, 4000)
    margin, wake = 0.01, 0.05
    sums = [(ra + rb) + margin, (ra + margin) + rb, (rb + margin) + ra]
    differ = (sums[0] != sums[1]) | (sums[0] != sums[2])
    assert differ.sum() > 100  # the test means something
    ra, rb = ra[differ][:300], rb[differ][:300]
    d = np.concatenate([s[differ][:300] for s in sums])
    ra, rb = np.tile(ra, 3), np.tile(rb, 3)
    z = 8.0 * np.arange(d.shape[0])
    a = np.stack([np.zeros_like(d), np.zeros_like(d), z], 1)
    b = np.stack([d, np.zeros_like(d), z], 1)
    for first, second, r1, r2 in ((a, b, ra, rb), (b, a, rb, ra)):
        x = np.concatenate([first, second])
        r = np.concatenate([r1, r2])
        asleep = np.zeros(x.shape[0], bool)
        asleep[: d.shape[0] // 2] = True  # half of the pairs are sleeper-awake ones, cut (sum) + wake
        for sleeping, wake_margin in ((np.zeros_like(asleep), 0.0), (asleep, wake)):
            want = brute_force_pairs(x, r, sleeping, margin, wake_margin)
            assert 0 < want.shape[0] < d.shape[0]  # some pairs at the cutoff are in, some out
            for parallel in (False, True):
                i, j = Grid(force_layout=layout).find(x, r, sleeping, margin, parallel, wake_margin)
                got = np.stack([i, j], axis=1).astype(np.int64)
                np.testing.assert_array_equal(got[np.lexsort((got[:, 1], got[:, 0]))],
                                              want[np.lexsort((want[:, 1], want[:, 0]))])


def test_negative_coordinates_and_mixed_radii():
    rng = np.random.default_rng(3)
    x = rng.uniform(-1e3 - 4, -1e3 + 4, (800, 3))
    r = np.where(rng.random(800) < 0.1, 1.5, 0.1)  # a few big spheres set the cell size
    _same(x, r)


def test_huge_extents_use_the_hashed_grid():
    rng = np.random.default_rng(11)
    # Two dense clusters a million metres apart: the bounding box would need ~1e18 cells.
    a = rng.uniform(0, 5, (600, 3))
    b = rng.uniform(0, 5, (600, 3)) + 1e6
    x = np.concatenate([a, b, rng.uniform(-1e6, 1e6, (50, 3))])
    r = rng.uniform(0.1, 0.4, x.shape[0])
    grid = Grid()
    grid.find(x, r, np.zeros(x.shape[0], bool))
    assert not grid.dense
    _same(x, r)
    # So wide that an axis would need more than 2^21 cells: the cells grow, the answer stays exact.
    x[:10] = rng.uniform(-1e12, 1e12, (10, 3))
    _same(x, r)


def test_margin_adds_near_pairs():
    rng = np.random.default_rng(5)
    x = rng.uniform(0, 8, (700, 3))
    r = rng.uniform(0.1, 0.3, 700)
    plain = _same(x, r)
    wide = _same(x, r, margin=0.2)
    assert len(wide) > len(plain)


def test_sleeper_pairs_are_left_out():
    rng = np.random.default_rng(9)
    x = rng.uniform(0, 6, (900, 3))
    r = rng.uniform(0.2, 0.4, 900)
    asleep = rng.random(900) < 0.7
    pairs = _same(x, r, asleep)
    assert not (asleep[pairs[:, 0]] & asleep[pairs[:, 1]]).any()
    assert len(find_pairs(x, r, np.ones(900, bool))) == 0
    # sleeper-awake pairs reported a little farther out (so moving supports wake their sleepers)
    wider = _same(x, r, asleep, wake_margin=0.1)
    assert len(wider) > len(pairs)
    _same(x, r, asleep, margin=0.05, wake_margin=0.1, parallel=True)


@pytest.mark.parametrize("seed", range(2))
def test_mostly_asleep_grids_only_the_neighbourhood_of_the_awake(seed):
    rng = np.random.default_rng(seed)
    n = 2500
    x = rng.uniform(0, [40, 2, 40], (n, 3))  # a deposit 2 m deep
    r = rng.uniform(0.2, 0.45, n)
    asleep = rng.random(n) < 0.99
    grid = Grid()
    i, j = grid.find(x, r, asleep, 0.005, False, 0.05)
    assert 0 < grid.subset_size < n / 2  # the short cut was taken
    assert len(i) > 20
    got = np.stack([i, j], 1).astype(np.int64)
    got = got[np.lexsort((got[:, 1], got[:, 0]))]
    np.testing.assert_array_equal(got, brute_force_pairs(x, r, asleep, 0.005, 0.05))


def test_parallel_gives_the_same_pairs_in_the_same_order():
    rng = np.random.default_rng(2)
    x = rng.uniform(0, 10, (3000, 3))
    r = rng.uniform(0.1, 0.4, 3000)
    s = np.zeros(3000, bool)
    i1, j1 = (a.copy() for a in Grid().find(x, r, s, 0.0, False))
    i2, j2 = Grid().find(x, r, s, 0.0, True)
    np.testing.assert_array_equal(i1, i2)
    np.testing.assert_array_equal(j1, j2)


def test_scratch_buffers_survive_growing_and_shrinking():
    rng = np.random.default_rng(4)
    grid = Grid()
    for n in (50, 2000, 10, 3000, 0, 1, 700):
        x = rng.uniform(0, 4, (n, 3))
        r = rng.uniform(0.1, 0.3, n)
        i, j = grid.find(x, r, np.zeros(n, bool))
        got = np.stack([i, j], 1).astype(np.int64)
        got = got[np.lexsort((got[:, 1], got[:, 0]))] if len(got) else got.reshape(0, 2)
        np.testing.assert_array_equal(got, brute_force_pairs(x, r))


@settings(max_examples=30, deadline=None)
@given(
    n=st.integers(2, 120),
    spread=st.sampled_from([0.5, 3.0, 50.0, 1e5]),
    rmax=st.floats(0.01, 1.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_any_cloud_matches_brute_force(n, spread, rmax, seed):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-spread, spread, (n, 3))
    # snap some particles onto a coarse lattice so exact ties and shared cell faces happen
    snap = rng.random(n) < 0.3
    x[snap] = np.round(x[snap] / rmax) * rmax
    r = rng.uniform(0.01, 1.0, n) * rmax
    _same(x, r)


def test_several_blocks_share_one_index_space(make_scene):
    scene = make_scene(
        """
[scene]
gravity = [0.0, 0.0, 0.0]
[systems.broadphase]
[[entities]]
name = "a"
[entities.particles]
position = [[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [5.0, 0.0, 0.0]]
radius = 0.2
[[entities]]
name = "ghosts"
[entities.particles]
position = [[0.1, 0.0, 0.0]]
radius = 0.2
collide = false
[[entities]]
name = "b"
[entities.particles]
position = [[5.2, 0.0, 0.0], [0.0, 0.35, 0.0]]
radius = 0.2
"""
    )
    scene.step()
    cs: CollisionSet = scene.resources["collision"]
    assert cs.count == 5 and cs.copied  # the non-colliding block is not in it
    pairs = scene.resources["pairs"].as_array()
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    x = np.concatenate([b.live("position") for b in cs.blocks])
    r = np.concatenate([b.live("radius") for b in cs.blocks])
    np.testing.assert_array_equal(pairs, brute_force_pairs(x, r))
    block, row = cs.locate(np.array([2, 3, 4]))
    assert block.tolist() == [0, 1, 1] and row.tolist() == [2, 0, 1]


@pytest.mark.parametrize("bad_rows", [0, 1, 3])
def test_box_bounds_cover_the_finite_centres_only(bad_rows):
    from systems.grid_sort import box_bounds

    rng = np.random.default_rng(9 + bad_rows)
    x = rng.uniform(-50.0, 80.0, (1000, 3))
    r = rng.uniform(0.1, 0.9, 1000)
    asleep = rng.random(1000) < 0.3
    x[rng.choice(1000, bad_rows, replace=False), rng.integers(0, 3)] = [np.nan, np.inf, -np.inf][:bad_rows]
    ok = np.isfinite(x).all(axis=1)
    lo, hi, rmax, awake = box_bounds(x, r, asleep)
    np.testing.assert_array_equal(lo, x[ok].min(axis=0))
    np.testing.assert_array_equal(hi, x[ok].max(axis=0))
    assert rmax == r[ok].max() and awake == int((~asleep & ok).sum())


def test_non_finite_centres_pair_with_nothing_and_do_not_blow_up_the_grid():
    rng = np.random.default_rng(8)
    x = rng.uniform(0, 5, (500, 3))
    r = rng.uniform(0.1, 0.3, 500)
    want = brute_force_pairs(x[3:], r[3:]) + 3
    x[0] = np.nan
    x[1] = [np.inf, 0.0, 0.0]
    x[2] = [0.0, -np.inf, 1.0]
    grid = Grid()
    i, j = grid.find(x, r, np.zeros(500, bool))
    assert np.isfinite(grid.h) and grid.h < 1.0  # the cell size came from the finite particles
    got = np.stack([i, j], 1).astype(np.int64)
    np.testing.assert_array_equal(got[np.lexsort((got[:, 1], got[:, 0]))], want)


@pytest.mark.parametrize("tilt", ["along z", "along x", "diagonal"])
def test_a_thin_tilted_layer_uses_a_grid_over_its_occupied_cells_only(tilt):
    # particles on a tilted plane: the bounding box is mostly empty, too many cells for a dense
    # grid over all of it, but each row of cells holds particles over a short stretch only (or
    # not at all); the pairs equal brute force either way
    rng = np.random.default_rng(12)
    n = 4000
    u = rng.uniform(0.0, 60.0, n)
    w = rng.uniform(0.0, 60.0, n)
    height = {"along z": w, "along x": u, "diagonal": 0.5 * (u + w)}[tilt]
    x = np.stack([u, 0.8 * height + rng.uniform(0.0, 0.6, n), w], axis=1)
    r = rng.uniform(0.1, 0.3, n)
    grid = Grid()
    grid.find(x, r, np.zeros(n, dtype=np.bool_))
    cells = int(np.prod(grid.dims))
    assert grid.dense and grid.nbuckets < cells / 8  # a dense grid, over the occupied stretches only
    assert cells > 16 * n + 65536  # (a dense grid over every row would be refused)
    pairs = _same(x, r)
    assert len(pairs) > 500
    _same(x, r, parallel=True)
    asleep = rng.random(n) < 0.5  # sleepers: the per-particle loop, same rows
    _same(x, r, asleep, wake_margin=0.05)


def _cloud(kind: str, rng, n: int) -> np.ndarray:
    u, w = rng.uniform(0.0, 12.0, n), rng.uniform(0.0, 12.0, n)
    if kind == "cube":
        return rng.uniform(0.0, 6.0, (n, 3))
    if kind == "slab":
        return np.stack([u, rng.uniform(0.0, 0.5, n), w], axis=1)
    if kind == "diagonal":
        return np.stack([u, 0.7 * (u - w) + rng.uniform(0.0, 0.5, n), w], axis=1)
    # clumps, some of them on cell faces (coordinates on a 0.5 m lattice)
    centres = rng.uniform(0.0, 12.0, (8, 3)).round() / 2
    return centres[rng.integers(0, 8, n)] + rng.normal(0.0, 0.3, (n, 3)).round(1)


@pytest.mark.parametrize("layout", ["all", "x", "z", "hashed"])
@pytest.mark.parametrize("kind", ["cube", "slab", "diagonal", "clumps"])
def test_every_grid_layout_finds_the_brute_force_pairs(layout, kind):
    rng = np.random.default_rng(10 * "axzh".index(layout[0]) + len(kind))
    n = 900
    x = _cloud(kind, rng, n)
    r = rng.uniform(0.1, 0.25, n)
    want = brute_force_pairs(x, r, None, 0.01)
    want = want[np.lexsort((want[:, 1], want[:, 0]))]
    for asleep_fraction, wake_margin, parallel in ((0.0, 0.0, False), (0.0, 0.0, True), (0.4, 0.05, False),
                                                   (0.9, 0.05, True)):
        asleep = rng.random(n) < asleep_fraction
        grid = Grid(force_layout=layout)
        i, j = grid.find(x, r, asleep, 0.01, parallel, wake_margin)
        got = np.stack([i, j], axis=1).astype(np.int64)
        got = got[np.lexsort((got[:, 1], got[:, 0]))]
        expect = want if asleep_fraction == 0.0 else brute_force_pairs(x, r, asleep, 0.01, wake_margin)
        expect = expect[np.lexsort((expect[:, 1], expect[:, 0]))]
        np.testing.assert_array_equal(got, expect)
        assert grid.dense == (layout != "hashed")
    assert want.shape[0] > 100


@pytest.mark.parametrize("layout", [None, "all", "x", "z", "hashed"])
@pytest.mark.parametrize("sleepers", [0.0, 0.3, 0.9])
def test_pairs_come_grouped_by_half_and_equal_brute_force(layout, sleepers):
    # the narrowphase's three groups straight from the broadphase: both particles in half 0, both
    # in half 1, straddling; every group a set of real pairs, all of them together brute force
    rng = np.random.default_rng(21)
    n = 3000
    x = rng.uniform(0.0, 12.0, (n, 3))
    r = rng.uniform(0.1, 0.45, n)
    asleep = rng.random(n) < sleepers
    grid = Grid(force_layout=layout)
    grid.pairs_per_particle = 0.5  # too small: chunks overflow and are redone
    i, j = grid.find(x, r, asleep, margin=0.01, wake_margin=0.05)
    s0, s1 = grid.split
    part = grid.part
    assert (part[i[:s0]] == 0).all() and (part[j[:s0]] == 0).all()
    assert (part[i[s0:s1]] == 1).all() and (part[j[s0:s1]] == 1).all()
    assert (part[i[s1:]] != part[j[s1:]]).all()
    assert s0 > 0 and s1 > s0 and i.shape[0] > s1  # all three groups are there
    got = np.stack([i, j], 1).astype(np.int64)
    want = brute_force_pairs(x, r, asleep, margin=0.01, wake_margin=0.05)
    np.testing.assert_array_equal(got[np.lexsort((got[:, 1], got[:, 0]))], want)


def test_ungrouped_pairs_come_in_the_grid_walk_order_and_group_into_the_grouped_ones():
    # grouped=False (the merge system's greedy choice must favour no half of space): the pairs in
    # the order found; partitioning those stably by half gives exactly the grouped answer
    rng = np.random.default_rng(22)
    x = rng.uniform(0.0, 10.0, (2500, 3))
    r = rng.uniform(0.1, 0.4, 2500)
    asleep = np.zeros(2500, bool)
    grid = Grid()
    i, j = (a.copy() for a in grid.find(x, r, asleep, margin=0.01))
    s0, s1 = grid.split
    ui, uj = (a.copy() for a in grid.find(x, r, asleep, margin=0.01, grouped=False))
    assert grid.split is None
    part = grid.part
    key = np.where(part[ui] != part[uj], 2, part[ui])  # 0, 1: both in that half; 2: straddling
    by_group = np.argsort(key, kind="stable")
    np.testing.assert_array_equal(ui[by_group], i)
    np.testing.assert_array_equal(uj[by_group], j)
    assert (key[by_group][:s0] == 0).all() and (key[by_group][s1:] == 2).all()
    assert (np.diff(key) != 0).sum() > 2  # the walk order really interleaves the groups
