"""Warm starting: a contact starts each substep from the impulse it ended the last one with.

Independent answer: statics. A column of n equal balls resting on the ground, under gravity g,
needs a normal impulse of k m g h at the k-th contact from the top every substep h. With two
Gauss-Seidel sweeps per substep a cold start cannot build that up through the column (each sweep
passes the load down about one contact), so the column only comes to rest if the impulses carry
over. They must also carry over when the rows of the particles shift (a particle earlier in the
block is killed, or one is spawned, or the rows are permuted, as the broadphase's re-sort does): the
match is by particle, not by row, so the column goes on exactly as the same scene without the change
(a cold start would drop it by g h in one substep).
"""

from __future__ import annotations

import numpy as np
import pytest

COLUMN = """
[scene]
dt = 0.008333333333333333
[systems.gravity]
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
iterations = 2
warm_start = {warm}
[systems.terrain]
[[entities]]
name = "ground"
[entities.terrain]
function = "flat"
size = [8.0, 8.0]
cell = 0.5
[[entities]]
name = "balls"
[entities.particles]
position = {position}
capacity = 1
radius = 0.2
restitution = 0.0
friction = 0.5
"""

SPARES = 3  # resting balls far from the column, in the rows before it
HEIGHT = 8
SETTLE = 480  # substeps: 4 s


def _scene(make_scene, warm: float):
    spares = [[-3.0 + 0.6 * k, 0.2, -3.0] for k in range(SPARES)]
    column = [[0.0, 0.2 + 0.4 * k, 0.0] for k in range(HEIGHT)]
    scene = make_scene(COLUMN.format(warm=warm, position=spares + column))
    return scene, scene.blocks()[0].live("id")[SPARES:].copy()


def _of_column(scene, ids, name: str) -> np.ndarray:
    """Rows of the column's particles (found by id: rows shift), in id order (bottom to top)."""
    block = scene.blocks()[0]
    rows = np.flatnonzero(np.isin(block.live("id"), ids))
    return block.live(name)[rows[np.argsort(block.live("id")[rows])]]


def test_a_column_comes_to_rest_on_two_sweeps_only_with_the_warm_start(make_scene):
    warm, ids = _scene(make_scene, 1.0)
    warm.step(SETTLE)
    cold, _ = _scene(make_scene, 0.0)
    cold.step(SETTLE)
    g, h = 9.81, warm.dt
    assert np.abs(_of_column(warm, ids, "velocity")).max() < 1e-8  # at rest: the static impulses
    assert np.abs(_of_column(cold, ids, "velocity")).max() > g * h  # never stops sagging without


@pytest.mark.parametrize("change", ["kill an earlier row", "spawn a particle", "reverse the rows",
                                    "re-sort into grid order"])
def test_the_warm_start_follows_particles_whose_rows_shift(make_scene, monkeypatch, change):
    reference, ids = _scene(make_scene, 1.0)
    scene, _ = _scene(make_scene, 1.0)
    reference.step(SETTLE)
    scene.step(SETTLE)
    block = scene.blocks()[0]
    if change == "kill an earlier row":
        mask = np.zeros(block.count, dtype=bool)
        mask[0] = True  # a spare ball: every row of the column moves down by one
        block.kill(mask)
    elif change == "spawn a particle":
        block.spawn(position=np.array([[3.0, 0.2, 3.0]]), radius=0.2, mass=1.0)
    elif change == "reverse the rows":
        block.reorder(np.arange(block.count)[::-1])
    else:  # reversed, then the broadphase moves the rows into its grid's order on the next substep
        import systems.broadphase as bp

        block.reorder(np.arange(block.count)[::-1])
        monkeypatch.setattr(bp, "SORT_MIN", 0)
        system = next(e.system for e in scene.schedule.fixed if e.name == "broadphase")
        system.sort_every = 1
        reversed_ids = block.live("id").copy()
        scene.step(1)
        reference.step(1)
        assert system.sorts == 1 and not np.array_equal(block.live("id"), reversed_ids)
    g, h = 9.81, scene.dt
    for steps in (1, 60):
        reference.step(steps)
        scene.step(steps)
        np.testing.assert_allclose(_of_column(scene, ids, "velocity"), _of_column(reference, ids, "velocity"),
                                   rtol=0, atol=1e-6 * g * h)
        np.testing.assert_allclose(_of_column(scene, ids, "position"), _of_column(reference, ids, "position"),
                                   rtol=0, atol=1e-9)



def test_the_friction_part_of_the_warm_start_survives_swapped_rows(make_scene):
    """A ball resting off-centre on another is held by friction (tan 22 deg < mu = 0.5): the contact
    carries a tangential impulse. Swapping the two rows must not flip it (the stored impulse acts
    on the pair's second particle), so the stack goes on exactly as without the swap."""
    text = COLUMN.format(warm=1.0, position=[[0.0, 0.2, 0.0], [0.15, 0.2 + float(np.sqrt(0.4**2 - 0.15**2)), 0.0]])
    reference = make_scene(text)
    scene = make_scene(text, name="swapped.toml")
    reference.step(SETTLE)
    scene.step(SETTLE)
    block = scene.blocks()[0]
    ids = block.live("id").copy()
    assert np.abs(block.live("velocity")).max() < 1e-8  # at rest, friction holding the top ball
    block.reorder(np.array([1, 0]))
    for steps in (1, 60):
        reference.step(steps)
        scene.step(steps)
        for name in ("velocity", "position"):
            mine = scene.blocks()[0].live(name)[np.argsort(scene.blocks()[0].live("id"))]
            np.testing.assert_allclose(mine, reference.blocks()[0].live(name)[np.argsort(ids)], rtol=0, atol=1e-12)


@pytest.mark.parametrize("stored", ["increasing", "permuted", "permuted, sparse ids"])
def test_old_rows_finds_every_particle_under_its_stored_row(stored):
    """Against a brute-force search: the row each id had (-1 for ids not stored), whichever way the
    stored ids lie (in order after kills and spawns, permuted after a re-sort, or far apart)."""
    from systems.contact_memory import old_rows

    rng = np.random.default_rng(4)
    for _ in range(20):
        n = int(rng.integers(1, 400))
        pool = rng.choice(4 * n + 50, n, replace=False)
        row_id = np.sort(pool) if stored == "increasing" else rng.permutation(pool)
        if stored.endswith("sparse ids"):
            row_id = row_id * 100_000  # beyond the id table: the sorted path
        ids = np.concatenate([rng.permutation(row_id)[: n // 2], rng.integers(-3, int(row_id.max()) + 5, 8)])
        want = [int(np.flatnonzero(row_id == k)[0]) if (row_id == k).any() else -1 for k in ids]
        np.testing.assert_array_equal(old_rows(row_id, ids), want)


def _sleeping(text: str, threads: int = 1, keep: bool = True) -> str:
    """The scene with the sleep system (a short rest window), the narrowphase keeping the sleepers'
    impulses (``keep``) and ``threads``."""
    return text.replace("[scene]", f"[scene]\nthreads = {threads}").replace(
        "[systems.terrain]", "[systems.terrain]\n[systems.sleep]\ntime = 1.0").replace(
        "warm_start = ", f"keep_sleeping = {str(keep).lower()}\nwarm_start = ")


@pytest.mark.parametrize("change", ["none", "kill an earlier row", "spawn a particle", "reverse the rows",
                                    "kill a row, and a touching pair spawned awake"])
def test_a_sleeping_column_woken_starts_from_the_impulses_it_fell_asleep_with(make_scene, change):
    """Statics again: the column (two sweeps) rests, falls asleep, and is woken as a whole (sleep
    switched off). The broadphase reported none of its contacts while it slept; they keep their
    impulses all the same (also when rows shift while it sleeps), so it goes on at rest. Started
    cold, every ball would drop by g h in the first substep and the column sag by centimetres. (Kept
    is what each contact had when its particles fell asleep; a lower ball that slept first has since
    taken a little more load from above, hence the small tolerance: 1 % of g h, 0.1 mm.)"""
    spares = [[-3.0 + 0.6 * k, 0.2, -3.0] for k in range(SPARES)]
    column = [[0.0, 0.2 + 0.4 * k, 0.0] for k in range(HEIGHT)]
    scene = make_scene(_sleeping(COLUMN.format(warm=1.0, position=spares + column)))
    ids = scene.blocks()[0].live("id")[SPARES:].copy()
    scene.step(SETTLE)
    block = scene.blocks()[0]
    assert block.live("asleep").all()
    scene.step(30)  # (substeps without any pair: the kept impulses stay kept)
    x0 = _of_column(scene, ids, "position").copy()
    if change == "kill an earlier row":
        mask = np.zeros(block.count, dtype=bool)
        mask[0] = True
        block.kill(mask)
    elif change == "spawn a particle":
        block.spawn(position=np.array([[3.0, 0.2, 3.0]]), radius=0.2, mass=1.0)
    elif change == "reverse the rows":
        block.reorder(np.arange(block.count)[::-1])
    elif change.startswith("kill a row"):  # (pairs exist while the rows have moved: the solve keeps them)
        mask = np.zeros(block.count, dtype=bool)
        mask[0] = True
        block.kill(mask)
        block.spawn(position=np.array([[3.0, 0.2, 3.0], [3.0, 0.2, 3.399]]), radius=0.2, mass=1.0)
    scene.step(2)
    if change.startswith("kill a row"):
        contacts = next(e.system for e in scene.schedule.fixed if e.name == "narrowphase").contacts
        assert contacts == 1 and not block.live("asleep")[-2:].any()  # (the new pair, solved)
    scene.schedule.set_enabled("sleep", False)
    g, h = 9.81, scene.dt
    for steps in (1, 10, 60):
        scene.step(steps)
        assert np.abs(_of_column(scene, ids, "velocity")).max() < 0.01 * g * h
        np.testing.assert_allclose(_of_column(scene, ids, "position"), x0, rtol=0, atol=1e-4)


def test_a_sleeping_friction_stack_woken_after_its_rows_swap_is_still_held(make_scene):
    """The off-centre stack held by friction falls asleep; its two rows are swapped while it sleeps
    (the kept tangential impulse acts on the pair's second particle, so it must change sign); woken,
    friction still holds the top ball where it was."""
    top = [0.15, 0.2 + float(np.sqrt(0.4**2 - 0.15**2)), 0.0]
    scene = make_scene(_sleeping(COLUMN.format(warm=1.0, position=[[0.0, 0.2, 0.0], top])))
    scene.step(SETTLE)
    block = scene.blocks()[0]
    assert block.live("asleep").all()
    x0 = block.live("position")[np.argsort(block.live("id"))].copy()
    block.reorder(np.array([1, 0]))
    scene.step(2)  # (asleep: the table is written anew for the swapped rows, the kept contacts too)
    scene.schedule.set_enabled("sleep", False)
    g, h = 9.81, scene.dt
    for steps in (1, 10, 60):
        scene.step(steps)
        order = np.argsort(block.live("id"))
        assert np.abs(block.live("velocity")).max() < 0.01 * g * h
        np.testing.assert_allclose(block.live("position")[order], x0, rtol=0, atol=1e-4)


def test_kept_sleeping_impulses_are_the_same_bits_with_threads(make_scene, monkeypatch):
    """The threaded store files the kept contacts as the serial one does: a column that sleeps, loses
    a spare row while a touching pair spawned awake is solved (so the kept contacts are remapped in
    the threaded solve), and is then woken gives the same bits with the parallel kernels forced on."""
    import systems.broadphase as bp
    import systems.narrowphase as nph

    monkeypatch.setattr(nph, "PARALLEL_MIN", 0)
    monkeypatch.setattr(bp, "PARALLEL_MIN", 0)
    spares = [[-3.0 + 0.6 * k, 0.2, -3.0] for k in range(SPARES)]
    column = [[0.0, 0.2 + 0.4 * k, 0.05 * k] for k in range(HEIGHT)]  # (leaning: friction too)
    states = []
    for threads in (1, 2):
        scene = make_scene(_sleeping(COLUMN.format(warm=1.0, position=spares + column), threads),
                           name=f"threads{threads}.toml")
        scene.step(SETTLE)
        block = scene.blocks()[0]
        mask = np.zeros(block.count, dtype=bool)
        mask[0] = True
        block.kill(mask)
        block.spawn(position=np.array([[3.0, 0.2, 3.0], [3.0, 0.2, 3.399]]), radius=0.2, mass=1.0)
        scene.step(2)
        scene.schedule.set_enabled("sleep", False)
        scene.step(40)
        states.append(np.concatenate([block.live("position").ravel(), block.live("velocity").ravel()]))
    np.testing.assert_array_equal(states[0], states[1])


def test_without_keep_sleeping_a_woken_column_starts_cold(make_scene):
    """With keep_sleeping off the column woken after sleeping starts cold, and every ball drops by
    about g h in the first substep."""
    spares = [[-3.0 + 0.6 * k, 0.2, -3.0] for k in range(SPARES)]
    column = [[0.0, 0.2 + 0.4 * k, 0.0] for k in range(HEIGHT)]
    scene = make_scene(_sleeping(COLUMN.format(warm=1.0, position=spares + column), keep=False))
    ids = scene.blocks()[0].live("id")[SPARES:].copy()
    scene.step(SETTLE)
    assert scene.blocks()[0].live("asleep").all()
    scene.schedule.set_enabled("sleep", False)
    scene.step(1)
    assert np.abs(_of_column(scene, ids, "velocity")).max() > 0.5 * 9.81 * scene.dt
