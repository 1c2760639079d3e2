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
