"""The broadphase's re-sort of particle rows into grid order (``sort_every``).

Independent answers: the pairs after a re-sort equal brute force over the particles' new rows;
every particle keeps its own data under its id; and the rows come out in the grid's bucket
order, recomputed here from the cell formula.
"""

from __future__ import annotations

import numpy as np

import systems.broadphase as bp
from systems.broadphase import brute_force_pairs

CLOUD = """
[scene]
dt = 0.01
[systems.broadphase]
sort_every = {every}
[[entities]]
name = "cloud"
[entities.particles]
position = {position}
radius = {radius}
"""


def _cloud(make_scene, monkeypatch, every: int, n: int = 1500):
    monkeypatch.setattr(bp, "SORT_MIN", 0)  # (the default keeps small scenes unsorted)
    rng = np.random.default_rng(11)
    position = rng.uniform(-3.0, 3.0, (n, 3))
    radius = rng.uniform(0.05, 0.15, n)
    scene = make_scene(CLOUD.format(every=every, position=position.tolist(), radius=radius.tolist()))
    return scene, scene.blocks()[0]


def test_a_resort_keeps_each_particle_whole_and_the_pairs_exact(make_scene, monkeypatch):
    scene, block = _cloud(make_scene, monkeypatch, every=1)
    by_id = {name: dict(zip(block.live("id").tolist(), block.live(name).tolist()))
             for name in ("position", "radius")}
    scene.step(1)
    system = next(e.system for e in scene.schedule.fixed if e.name == "broadphase")
    assert system.sorts == 1
    ids = block.live("id")
    assert sorted(ids.tolist()) == sorted(by_id["position"])  # nobody lost or doubled
    for name in ("position", "radius"):
        np.testing.assert_array_equal(block.live(name), np.array([by_id[name][k] for k in ids.tolist()]))
    # the rows are in bucket order: cx + nx (cy + ny cz) (a dense grid over this small box)
    grid = system.grid
    c = np.clip(np.floor((block.live("position") - grid.lo) / grid.h).astype(np.int64), 0, grid.dims - 1)
    bucket = c[:, 0] + grid.dims[0] * (c[:, 1] + grid.dims[1] * c[:, 2])
    assert np.all(np.diff(bucket) >= 0)
    # and the pairs of this substep are the brute-force pairs of the new rows
    pairs = scene.resources["pairs"]
    found = np.stack([pairs.i[: pairs.count], pairs.j[: pairs.count]], axis=1).astype(np.int64)
    found = found[np.lexsort((found[:, 1], found[:, 0]))]
    ref = brute_force_pairs(block.live("position"), block.live("radius"), margin=system.margin)
    ref = ref[np.lexsort((ref[:, 1], ref[:, 0]))]
    assert found.shape[0] > 100
    np.testing.assert_array_equal(found, ref)


def test_rows_are_resorted_every_sort_every_substeps_and_never_with_zero(make_scene, monkeypatch):
    scene, block = _cloud(make_scene, monkeypatch, every=3, n=400)
    system = next(e.system for e in scene.schedule.fixed if e.name == "broadphase")
    scene.step(7)  # substeps 1, 4 and 7
    assert system.sorts == 3
    scene, block = _cloud(make_scene, monkeypatch, every=0, n=400)
    ids = block.live("id").copy()
    scene.step(5)
    assert next(e.system for e in scene.schedule.fixed if e.name == "broadphase").sorts == 0
    np.testing.assert_array_equal(block.live("id"), ids)


def test_a_block_below_the_size_threshold_keeps_its_rows(make_scene):
    scene = make_scene(CLOUD.format(every=1, position=[[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [0.1, 0.0, 0.0]],
                                    radius=0.1))
    ids = scene.blocks()[0].live("id").copy()
    scene.step(3)
    np.testing.assert_array_equal(scene.blocks()[0].live("id"), ids)


TWO_BLOCKS = """
[scene]
dt = 0.01
[systems.broadphase]
sort_every = 1
[[entities]]
name = "small"
[entities.particles]
position = {a}
radius = 0.12
[[entities]]
name = "large"
[entities.particles]
position = {b}
radius = 0.2
"""


def test_several_blocks_are_each_sorted_in_their_own_rows(make_scene, monkeypatch):
    """Two blocks mixed in one cloud: each is put in grid order within its own rows, every particle
    keeps its data under its id, and the pairs (in the collision index space: block 0's rows, then
    block 1's) are the brute-force pairs of the new rows."""
    monkeypatch.setattr(bp, "SORT_MIN", 0)
    rng = np.random.default_rng(5)
    a, b = rng.uniform(-2.0, 2.0, (700, 3)), rng.uniform(-2.0, 2.0, (500, 3))
    scene = make_scene(TWO_BLOCKS.format(a=a.tolist(), b=b.tolist()))
    blocks = scene.blocks()
    before = [dict(zip(blk.live("id").tolist(), blk.live("position").tolist())) for blk in blocks]
    scene.step(1)
    system = next(e.system for e in scene.schedule.fixed if e.name == "broadphase")
    assert system.sorts == 1
    grid = system.grid
    for blk, old in zip(blocks, before):
        assert sorted(blk.live("id").tolist()) == sorted(old)  # nobody changed blocks, nobody lost
        np.testing.assert_array_equal(blk.live("position"), np.array([old[k] for k in blk.live("id").tolist()]))
        c = np.clip(np.floor((blk.live("position") - grid.lo) / grid.h).astype(np.int64), 0, grid.dims - 1)
        assert np.all(np.diff(c[:, 0] + grid.dims[0] * (c[:, 1] + grid.dims[1] * c[:, 2])) >= 0)
    x = np.concatenate([blk.live("position") for blk in blocks])
    r = np.concatenate([blk.live("radius") for blk in blocks])
    pairs = scene.resources["pairs"]
    found = np.stack([pairs.i[: pairs.count], pairs.j[: pairs.count]], axis=1).astype(np.int64)
    found = found[np.lexsort((found[:, 1], found[:, 0]))]
    ref = brute_force_pairs(x, r, margin=system.margin)
    ref = ref[np.lexsort((ref[:, 1], ref[:, 0]))]
    assert found.shape[0] > 100
    np.testing.assert_array_equal(found, ref)


def test_contacts_across_resorted_blocks_conserve_momentum(make_scene, monkeypatch):
    """The narrowphase on two blocks re-sorted every substep (their columns gathered again each time):
    a dense cloud of moving spheres collides with itself and its momentum stays what it was (no
    external force)."""
    monkeypatch.setattr(bp, "SORT_MIN", 0)
    rng = np.random.default_rng(6)
    a, b = rng.uniform(-1.5, 1.5, (400, 3)), rng.uniform(-1.5, 1.5, (300, 3))
    solver = "sort_every = 1\n[systems.integrate]\n[systems.narrowphase]\n"
    scene = make_scene(TWO_BLOCKS.format(a=a.tolist(), b=b.tolist()).replace("sort_every = 1\n", solver))
    blocks = scene.blocks()
    for blk in blocks:
        blk.live("velocity")[:] = rng.normal(0.0, 1.0, (blk.count, 3))

    def momentum():
        return sum((blk.live("mass")[:, None] * blk.live("velocity")).sum(axis=0) for blk in blocks)

    p0 = momentum()
    v0 = np.concatenate([blk.live("velocity") for blk in blocks]).copy()
    scene.step(20)
    assert next(e.system for e in scene.schedule.fixed if e.name == "broadphase").sorts == 20
    total = sum(blk.live("mass").sum() for blk in blocks)
    np.testing.assert_allclose(momentum(), p0, rtol=0, atol=1e-12 * total)
    v1 = np.concatenate([blk.live("velocity") for blk in blocks])
    assert np.abs(np.sort(v1, axis=0) - np.sort(v0, axis=0)).max() > 0.1  # the collisions changed velocities
