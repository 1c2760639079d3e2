"""ParticleBlock: spawning into free rows, compaction on kill, stable ids, views."""

import numpy as np
import pytest

from components import Collider, IdCounter, Mass, ParticleBlock, Transform, Velocity
from components.particles import COLUMNS


def test_spawn_fills_rows_and_derives_inverse_mass():
    b = ParticleBlock(5)
    ids = b.spawn(position=np.arange(9.0).reshape(3, 3), mass=np.array([1.0, 2.0, 4.0]))
    assert b.count == 3 and b.free == 2
    assert ids.tolist() == [0, 1, 2]
    np.testing.assert_array_equal(b.inv_mass[:3], [1.0, 0.5, 0.25])
    np.testing.assert_array_equal(b.prev_position[:3], b.position[:3])


def test_infinite_mass_is_immovable():
    b = ParticleBlock(1)
    b.spawn(position=np.zeros((1, 3)), mass=np.array([np.inf]))
    assert b.inv_mass[0] == 0.0


def test_spawn_beyond_capacity_is_refused():
    b = ParticleBlock(2)
    with pytest.raises(ValueError, match="full"):
        b.spawn(position=np.zeros((3, 3)))
    assert b.count == 0


def test_kill_compacts_in_order_and_keeps_ids():
    b = ParticleBlock(6)
    b.spawn(position=np.arange(18.0).reshape(6, 3), radius=np.arange(6.0) + 1)
    removed = b.kill(np.array([True, False, True, False, False, True]), reason="out")
    assert removed == 3 and b.count == 3
    assert b.id[:3].tolist() == [1, 3, 4]
    # each surviving row still carries its own data
    np.testing.assert_array_equal(b.radius[:3], [2.0, 4.0, 5.0])
    np.testing.assert_array_equal(b.position[:3, 0], [3.0, 9.0, 12.0])
    assert b.killed == {"out": 3}
    # freed rows are reused, with fresh ids
    new = b.spawn(position=np.zeros((2, 3)))
    assert new.tolist() == [6, 7] and b.count == 5


def test_blocks_sharing_a_counter_get_unique_ids():
    ids = IdCounter()
    a, b = ParticleBlock(3, ids=ids), ParticleBlock(3, ids=ids)
    got = np.concatenate([a.spawn(position=np.zeros((2, 3))), b.spawn(position=np.zeros((3, 3)))])
    assert sorted(got.tolist()) == [0, 1, 2, 3, 4]


def test_components_are_live_views_not_copies():
    b = ParticleBlock(4)
    b.spawn(position=np.zeros((2, 3)))
    t, v, m, c = Transform(b), Velocity(b), Mass(b), Collider(b)
    assert t.position.shape == (2, 3) and v.linear.shape == (2, 3) and m.mass.shape == (2,) and c.radius.shape == (2,)
    v.linear[:, 1] = 5.0
    assert (b.velocity[:2, 1] == 5.0).all()
    b.spawn(position=np.ones((1, 3)))
    assert t.position.shape == (3, 3)  # the view follows the live count


def test_reorder_moves_every_column_with_its_particle():
    b = ParticleBlock(6)
    rng = np.random.default_rng(3)
    b.spawn(position=rng.normal(size=(5, 3)), velocity=rng.normal(size=(5, 3)), mass=rng.uniform(1, 2, 5),
            radius=rng.uniform(0.1, 0.3, 5))
    b.asleep[:5] = [True, False, False, True, False]
    before = {name: getattr(b, name)[:5].copy() for name in COLUMNS}
    order = np.array([3, 0, 4, 1, 2])
    b.reorder(order)
    for name in COLUMNS:  # row k now holds what row order[k] held, in every column
        np.testing.assert_array_equal(getattr(b, name)[:5], before[name][order])
    assert b.count == 5 and b.id[5] == -1  # the free row is untouched


@pytest.mark.parametrize("order", [[0, 1, 1, 2], [0, 1, 2], [0, 1, 2, 4], [0.0, 1.0, 2.0, 3.0]])
def test_reorder_refuses_anything_but_a_permutation_of_the_live_rows(order):
    b = ParticleBlock(5)
    b.spawn(position=np.zeros((4, 3)))
    ids = b.live("id").copy()
    with pytest.raises(ValueError, match="reorder needs"):
        b.reorder(np.array(order))
    np.testing.assert_array_equal(b.live("id"), ids)  # nothing moved


def test_a_block_larger_than_the_memory_available_is_refused_at_its_key(make_scene, monkeypatch):
    """Filling a block's columns touches every page: one larger than the memory there is got the process
    killed part way, with no message. It is refused first, at the table that asked for it."""
    from engine import SceneError

    monkeypatch.setattr("components.particles.available_memory", lambda: 100_000_000)
    with pytest.raises(SceneError) as err:
        make_scene("[[entities]]\nname = 'p'\nparticles = { position = [[0.0, 1.0, 0.0]], capacity = 2000000 }\n")
    (problem,) = err.value.problems
    assert problem.key == "entities[0].particles"
    assert "not enough memory to build it (2,000,001 particle rows of" in problem.message
    assert "more than the 0.1 GB of memory available" in problem.message


def test_the_memory_available_is_the_least_of_the_system_and_the_cgroup(monkeypatch):
    """In a container the cgroup's limit, less what it holds, can be far below MemAvailable (which is
    the host's there): the block check uses the least of them, and ignores a limit that is "max"."""
    import builtins
    import io

    from components import particles

    files = {"/proc/meminfo": "MemTotal: 32000000 kB\nMemAvailable: 16000000 kB\n",
             "/sys/fs/cgroup/memory.max": "4000000000\n", "/sys/fs/cgroup/memory.current": "1000000000\n"}
    real_open = builtins.open

    def fake_open(path, *args, **kwargs):
        if str(path) in files:
            return io.StringIO(files[str(path)])
        if str(path).startswith(("/proc/", "/sys/")):
            raise FileNotFoundError(path)
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", fake_open)
    assert particles.available_memory() == 3_000_000_000
    files["/sys/fs/cgroup/memory.max"] = "max\n"
    assert particles.available_memory() == 16_000_000 * 1024
