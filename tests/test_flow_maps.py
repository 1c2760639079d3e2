"""Flow maps (deposit, peak flow depth, speed, pressure, runout) against brute-force references."""

import json
import math

import numpy as np
import pytest
from conftest import run_lawine
from tests_support import scene_toml

from components.particles import ParticleBlock
from engine.dem import read_dem
from engine.errors import LawineError, SceneError
from systems.flow_maps import MAP_NAMES, bin_particles

SCENE = """
[scene]
dt = 0.01
[systems.flow_maps]
every = 1
packing = 0.5
moving_speed = 0.1
min_depth = 0.001
[[entities]]
name = "ground"
terrain = {{ function = "flat", size = [20.0, 10.0], cell = 1.0 }}
[[entities]]
name = "snow"
[entities.particles]
position = {positions}
radius = 0.2
density = 400.0
"""


def reference_bins(pos, vel, radius, mass, x0, z0, cell, shape, moving_speed):
    """np.add.at reference for bin_particles: nearest node; volume sums, moving volume, mass, momentum."""
    i = np.floor((pos[:, 0] - x0) / cell + 0.5).astype(int)
    j = np.floor((pos[:, 2] - z0) / cell + 0.5).astype(int)
    inside = (i >= 0) & (j >= 0) & (i < shape[1]) & (j < shape[0])
    vol = 4 / 3 * np.pi * radius**3
    speed = np.linalg.norm(vel, axis=1)
    total, moving, moving_mass, momentum = np.zeros(shape), np.zeros(shape), np.zeros(shape), np.zeros((*shape, 3))
    np.add.at(total, (j[inside], i[inside]), vol[inside])
    m = inside & (speed > moving_speed)
    np.add.at(moving, (j[m], i[m]), vol[m])
    np.add.at(moving_mass, (j[m], i[m]), mass[m])
    np.add.at(momentum, (j[m], i[m]), mass[m, None] * vel[m])
    return total, moving, moving_mass, momentum


def test_binning_matches_brute_force():
    rng = np.random.default_rng(3)
    n, shape = 5000, (12, 17)
    pos = rng.uniform(-3, 20, (n, 3))
    vel = rng.normal(0, 1, (n, 3))
    radius = rng.uniform(0.05, 0.3, n)
    mass = rng.uniform(1, 2, n)
    vol, mv, mm = (np.zeros(shape) for _ in range(3))
    momentum = np.zeros((*shape, 3))
    bin_particles(pos, vel, radius, mass, -1.0, -2.0, 1.25, 0.5, vol, mv, mm, momentum)
    ref = reference_bins(pos, vel, radius, mass, -1.0, -2.0, 1.25, shape, 0.5)
    np.testing.assert_allclose(vol, ref[0], rtol=1e-12)
    np.testing.assert_allclose(mv, ref[1], rtol=1e-12)
    np.testing.assert_allclose(mm, ref[2], rtol=1e-12)
    np.testing.assert_allclose(momentum, ref[3], rtol=1e-12, atol=1e-12)


def test_deposit_volume_and_runout_of_a_known_state(make_scene):
    # Flat ground 20 m x 10 m centred at the origin, 1 m cells; particles released high at x = -8.
    start = [[-8.0, 5.0, 0.0], [-8.0, 4.0, 0.0]]
    s = make_scene(SCENE.format(positions=start))
    maps_system = s.schedule.by_name["flow_maps"].system
    block = s.blocks()[0]
    # The snow "flows" to x = 6 (moving at 3 m/s), is recorded, then stops there.
    block.position[:2] = [[6.0, 0.2, 0.0], [6.0, 0.2, 1.0]]
    block.velocity[:2] = [[3.0, 0.0, 0.0], [0.0, 0.0, 4.0]]
    s.step(1)
    block.velocity[:2] = 0.0
    s.step(1)
    maps = maps_system.maps()
    v = 4 / 3 * math.pi * 0.2**3
    # every particle is on the grid: deposit volume = sum of sphere volumes / packing
    assert maps["deposit_depth"].sum() * 1.0 == pytest.approx(2 * v / 0.5, rel=1e-12)
    assert maps["max_speed"].max() == pytest.approx(4.0)
    # peak flow depth in the cell of the first particle: V / (cell^2 phi)
    assert maps["max_flow_depth"].max() == pytest.approx(v / 0.5, rel=1e-12)
    # dynamic pressure rho_flow v^2 with rho_flow = phi * 400 kg/m^3, in kPa
    assert maps["max_pressure"].max() == pytest.approx(0.5 * 400 * 4.0**2 / 1000, rel=1e-12)
    r = maps_system.runout()
    # start: the ground (y = 0) under the highest released particle (-8, 5, 0), as the alpha angle
    # is measured ground to ground; tip: the affected node farthest away, (6, 0, 1)
    assert r["start"] == [-8.0, 0.0, 0.0]
    assert r["tip"] == [6.0, 0.0, 1.0]
    reach = math.hypot(14.0, 1.0)
    assert r["reach_m"] == pytest.approx(reach)
    assert r["drop_m"] == 0.0 and r["alpha_deg"] == 0.0  # flat ground: no drop, whatever the slab's height


def test_the_travel_angle_is_measured_ground_to_ground_on_a_slope(make_scene):
    """On a plane falling towards +x at 20 degrees, a slab released 5 m above the ground at x = -8 and
    stopping at x = 6: the drop is the ground's, 14 tan 20 m, not the slab's 5 m more."""
    def scene(positions: list, name: str):
        return make_scene(SCENE.format(positions=positions).replace('function = "flat"',
                                                                    'function = "incline", angle = 20.0'), name=name)

    ground = float(scene([[-8.0, 0.0, 0.0], [-8.0, 0.0, 0.0]], "probe.toml").resources["terrain"].height_at(-8.0, 0.0))
    s = scene([[-8.0, ground + 5.0, 0.0], [-8.0, ground + 4.0, 0.0]], "slab.toml")
    t = s.resources["terrain"]
    block = s.blocks()[0]
    maps_system = s.schedule.by_name["flow_maps"].system
    block.position[:2] = [[6.0, float(t.height_at(6.0, 0.0)) + 0.2, 0.0],
                          [6.0, float(t.height_at(6.0, 1.0)) + 0.2, 1.0]]
    block.velocity[:2] = [[3.0, 0.0, 0.0], [0.0, 0.0, 4.0]]
    s.step(1)
    r = maps_system.runout()
    drop = 14.0 * math.tan(math.radians(20.0))
    assert r["drop_m"] == pytest.approx(drop, rel=1e-9)
    assert r["alpha_deg"] == pytest.approx(math.degrees(math.atan2(drop, math.hypot(14.0, 1.0))), rel=1e-9)


@pytest.mark.parametrize("named", [False, True])
def test_a_boulder_lying_higher_that_only_settles_is_not_the_start(make_scene, named):
    """Snow slides from x = -8 at 10 m/s over flat ground (gravity, the terrain system); a boulder of
    radius 1 m lies 1 cm above the ground at the far corner, 3 m higher than the snow, and settles
    (it passes moving_speed on its way down). The start is where the snow was first seen, the ground
    under (-8, 0.2, 0), as without the boulder (it was the boulder: reach 17.5 m instead of 9.1 m).
    With ``blocks = ["snow"]`` the boulder is in no map either, and the reach is the snow's alone;
    without, its settling counts as flowing where it lies, and it is the farthest affected cell."""
    results = []
    for boulder in (False, True):
        text = SCENE.format(positions=[[-8.0, 0.2, 0.0], [-8.0, 0.2, 1.0]]).replace(
            "[systems.flow_maps]", "[systems.gravity]\n[systems.integrate]\n[systems.terrain]\n[systems.flow_maps]"
            + ('\nblocks = ["snow"]' if named else "")).replace("every = 1", "every = 5")
        text += "velocity = [[10.0, 0.0, 0.0], [10.0, 0.0, 0.0]]\n"
        if boulder:
            text += ('[[entities]]\nname = "boulder"\n[entities.particles]\nposition = [[9.0, 1.01, 4.0]]\n'
                     "radius = 1.0\n")
        s = make_scene(text, name=f"boulder_{boulder}_{named}.toml")
        s.step(100)
        r = s.schedule.by_name["flow_maps"].system.runout()
        assert r["start"] == [-8.0, 0.0, 0.0]
        results.append(r)
    tip = results[1]["tip"]
    if named:
        assert results[1]["reach_m"] == results[0]["reach_m"] and results[1]["tip"] == results[0]["tip"]
    else:
        assert [tip[0], tip[2]] == [9.0, 4.0]  # (the boulder's cell)


@pytest.mark.parametrize(("blocks", "said"), [
    ('["snow", "rocks"]', "no colliding particle block named 'rocks' (the colliding blocks: snow)"),
    ("[]", "names no block: leave it out to map every colliding block"),  # (it mapped nothing, silently)
])
def test_flow_maps_blocks_must_name_colliding_blocks(make_scene, blocks, said):
    text = SCENE.format(positions=[[0.0, 0.2, 0.0]]).replace("[systems.flow_maps]",
                                                             f"[systems.flow_maps]\nblocks = {blocks}")
    with pytest.raises(SceneError) as err:
        make_scene(text)
    (problem,) = err.value.problems
    assert problem.key == "systems.flow_maps.blocks"
    assert problem.message == said


def test_maps_of_a_millimetre_scale_run_keep_their_digits(make_scene, tmp_path):
    """A laboratory chute: 2 mm grains on 1 cm cells give flow depths of 0.7 mm; the grids must
    not round them to 0.0000 or 0.0007."""
    text = SCENE.format(positions=[[0.0, 0.002, 0.0]]).replace("size = [20.0, 10.0], cell = 1.0",
                                                              "size = [0.2, 0.1], cell = 0.01")
    s = make_scene(text.replace("radius = 0.2", "radius = 0.002"))
    s.blocks()[0].velocity[0] = [1.0, 0.0, 0.0]
    s.step(1)
    depth = 4 / 3 * math.pi * 0.002**3 / (0.01**2 * 0.5)  # V / (cell^2 phi), m
    maps = s.schedule.by_name["flow_maps"].system
    written = maps.write(tmp_path / "maps", interrupted=True)
    grid = read_dem(tmp_path / "maps" / "max_flow_depth.asc").heights
    assert grid.max() == pytest.approx(depth, rel=1e-3)
    summary = json.loads((tmp_path / "maps" / "runout.json").read_text())
    assert summary["interrupted"] is True and summary["failed"] is None
    assert len(written) >= 5


def test_a_thin_deposit_beside_a_thick_one_keeps_its_digits_in_the_grid(make_scene, tmp_path):
    """A ball of radius 0.2 m and one of 0.015 m resting on 1 m cells: deposit depths
    V / (cell^2 phi) of 0.0335 m and 1.41e-5 m. The grid must hold both to four significant digits
    (with decimals for the largest value only, the thin one was written as 0.0000), so that the
    grid sums to the deposit volume."""
    text = SCENE.format(positions=[[0.0, 0.2, 0.0], [5.0, 0.015, 0.0]]).replace("radius = 0.2",
                                                                             "radius = [0.2, 0.015]")
    s = make_scene(text)
    maps = s.schedule.by_name["flow_maps"].system
    maps.write(tmp_path / "maps")
    grid = read_dem(tmp_path / "maps" / "deposit_depth.asc").heights
    depth = [4 / 3 * math.pi * r**3 / (1.0 * 0.5) for r in (0.2, 0.015)]
    assert grid[5, 10] == pytest.approx(depth[0], rel=5e-4) and grid[5, 15] == pytest.approx(depth[1], rel=5e-4)
    assert grid.sum() == pytest.approx(sum(depth), rel=5e-4)


@pytest.mark.parametrize("every", [1, 5])
def test_a_record_interval_longer_than_a_cell_of_travel_is_warned_about(tmp_path, every):
    """A ball gliding at 30 m/s over 1 m cells, the maps recorded every step (0.3 m of travel between
    records) or every 5 (1.5 m): with 5 the peak maps have gaps along its track (it passes 15 cells
    in 0.5 s and the area counts fewer), which ``sample_travel_m`` and a warning say; with 1 neither."""
    scene = tmp_path / "glide.toml"
    scene.write_text(SCENE.format(positions=[[-8.0, 0.4, 0.0]])
                     .replace("every = 1", f"every = {every}")
                     .replace("[systems.flow_maps]", "[systems.integrate]\n[systems.flow_maps]")
                     .replace("radius = 0.2", "radius = 0.4\nvelocity = [[30.0, 0.0, 0.0]]"))
    r = run_lawine("run", str(scene), "--steps", "50", "--maps", str(tmp_path / "maps"), "--quiet")
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "maps" / "runout.json").read_text())
    assert summary["sample_travel_m"] == pytest.approx(30.0 * every * 0.01, rel=1e-12)
    warned = [line for line in r.stderr.splitlines() if "between two records" in line]
    # the track: cells x = -8 .. 7 (where the ball was at the 51 states), 16 of them
    cells = summary["affected_area_m2"]
    if every == 1:
        assert not warned and cells == 16
    else:
        assert len(warned) == 1 and "every 5 steps" in warned[0] and "1.5 m" in warned[0] and cells < 16


def test_run_writes_maps_as_esri_grids(tmp_path):
    scene = tmp_path / "s.toml"
    scene.write_text(SCENE.format(positions=[[0.0, 1.0, 0.0], [2.0, 1.0, 0.0]]).replace("[systems.flow_maps]\n",
                                                                                         "[systems.gravity]\n"
                                                                                         "[systems.integrate]\n"
                                                                                         "[systems.flow_maps]\n"))
    out = tmp_path / "maps"
    r = run_lawine("run", str(scene), "--steps", "20", "--maps", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    names = sorted(p.name for p in out.iterdir())
    assert names == ["deposit_depth.asc", "maps.png", "max_flow_depth.asc", "max_pressure.asc", "max_speed.asc",
                     "runout.json"]
    assert (out / "maps.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    grid = read_dem(out / "max_speed.asc")
    assert grid.heights.shape == (11, 21)
    # both particles fell freely for 0.2 s: peak speed g t, recorded at the last step
    assert grid.heights.max() == pytest.approx(9.81 * 0.2, abs=1e-3)
    summary = json.loads((out / "runout.json").read_text())
    assert summary["max_speed_m_s"] == pytest.approx(9.81 * 0.2, rel=1e-9)


def _falling_scene(tmp_path):
    scene = tmp_path / "s.toml"
    scene.write_text(SCENE.format(positions=[[0.0, 1.0, 0.0], [2.0, 1.0, 0.0]]).replace(
        "[systems.flow_maps]\n", "[systems.gravity]\n[systems.integrate]\n[systems.terrain]\n[systems.flow_maps]\n"))
    return scene


def test_a_map_file_that_cannot_be_written_is_refused_before_the_run(tmp_path):
    out = tmp_path / "maps"
    (out / "runout.json").mkdir(parents=True)  # a folder where a map file goes
    npz = tmp_path / "run.npz"
    r = run_lawine("run", str(_falling_scene(tmp_path)), "--steps", "20", "--maps", str(out), "--out", str(npz))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "--maps" in r.stderr and "runout.json: cannot write: is a folder" in r.stderr
    assert not npz.exists() and sorted(p.name for p in out.iterdir()) == ["runout.json"]  # nothing ran


def test_maps_are_written_as_one_set_or_not_at_all(make_scene, tmp_path, monkeypatch):
    """A failure while the files are being written (here: the disk is full at the third file) leaves
    the folder with the previous run's files, none of the new ones, and no temporary files."""
    import os


    s = make_scene(SCENE.format(positions=[[0.0, 1.0, 0.0]]).replace("[systems.flow_maps]\n",
                   "[systems.gravity]\n[systems.integrate]\n[systems.flow_maps]\n"))
    maps = s.schedule.by_name["flow_maps"].system
    out = tmp_path / "maps"
    first = maps.write(out)
    assert sorted(p.name for p in first) == sorted(n for n in maps.file_names() if not n.endswith(".prj"))
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    s.step(30)
    real_fsync, calls = os.fsync, []

    def full_disk(fd):
        calls.append(fd)
        if len(calls) == 3:
            raise OSError(28, "No space left on device")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", full_disk)
    with pytest.raises(LawineError, match=r"max_speed\.asc: cannot write: No space left on device"):
        maps.write(out)
    monkeypatch.setattr(os, "fsync", real_fsync)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    maps.write(out)  # and once the disk has room, the new set replaces the old one
    assert (out / "runout.json").read_bytes() != before["runout.json"]


def test_maps_and_results_that_fail_to_be_written_leave_no_folder_made_for_them(make_scene, tmp_path, monkeypatch):
    """A full disk while the maps (or the npz) are written into folders the write made: those folders
    are removed again, nothing of the failed write is left; a folder that was there stays."""
    import os

    from engine.output import write_npz

    s = make_scene(SCENE.format(positions=[[0.0, 1.0, 0.0]]))
    maps = s.schedule.by_name["flow_maps"].system
    (tmp_path / "kept").mkdir()

    def full_disk(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full_disk)
    with pytest.raises(LawineError, match="No space left on device"):
        maps.write(tmp_path / "kept" / "new" / "maps")
    with pytest.raises(LawineError, match="No space left on device"):
        write_npz(tmp_path / "kept" / "out" / "run.npz", {"x": np.zeros(3)}, make_folder=True)
    assert not list((tmp_path / "kept").iterdir())


def test_maps_flag_adds_the_system_and_needs_a_terrain(tmp_path):
    from tests_support import SCENES

    r = run_lawine("run", str(SCENES / "freefall.toml"), "--steps", "2", "--maps", str(tmp_path / "m"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    # (the file has no systems.flow_maps: the flag added it, and the error is the flag's)
    assert r.stderr.strip() == f"lawine: error: {SCENES / 'freefall.toml'}: --maps: flow maps need a terrain entity " \
                               "to map onto"
    assert not (tmp_path / "m").exists()


def test_the_peaks_take_in_the_last_steps(make_scene):
    """Recorded every 5 steps, a run of 4: the state it ends in is in every peak map (speed, depth and
    pressure alike), not in none of them, nor in the speed map only."""
    s = make_scene(SCENE.format(positions=[[0.0, 0.2, 0.0]]).replace("every = 1", "every = 5"))
    s.blocks()[0].velocity[0] = [2.0, 0.0, 0.0]
    s.step(4)
    maps = s.schedule.by_name["flow_maps"].system.maps()
    v = 4 / 3 * math.pi * 0.2**3
    assert maps["max_speed"].max() == pytest.approx(2.0, rel=1e-12)
    assert maps["max_flow_depth"].max() == pytest.approx(v / 0.5, rel=1e-12)
    assert maps["max_pressure"].max() == pytest.approx(0.5 * 400 * 2.0**2 / 1000, rel=1e-12)


def test_speed_and_pressure_are_the_bulk_flows_not_the_fastest_particles(make_scene):
    """Ten equal particles in one cell, one at 20 m/s and nine at 0.5 m/s, all along +x: the flow moves
    at its centre of mass's speed U = (20 + 9 x 0.5) / 10 = 2.45 m/s, and its pressure is rho_flow U^2
    (rho_flow = phi rho_particle), not rho_flow 20^2 from one stray particle."""
    positions = [[0.1 * k - 0.45, 0.2 + 0.5 * k, 0.0] for k in range(10)]  # (all within the node at x = 0)
    s = make_scene(SCENE.format(positions=positions))
    b = s.blocks()[0]
    b.velocity[:10] = [[20.0, 0.0, 0.0]] + [[0.5, 0.0, 0.0]] * 9
    maps_system = s.schedule.by_name["flow_maps"].system
    maps_system._record()
    u = (20.0 + 9 * 0.5) / 10
    assert maps_system.max_speed.max() == pytest.approx(u, rel=1e-12)
    assert maps_system.max_pressure.max() == pytest.approx(0.5 * 400 * u**2 / 1000, rel=1e-12)


#: three particles at 100 m/s from x = -20 m over a flat 50 m x 10 m terrain (``systems``: the schedule)
FLYING = """
[scene]
dt = 0.01
{systems}
[[entities]]
name = "ground"
terrain = {{ function = "flat", size = [50.0, 10.0], cell = 1.0 }}
[[entities]]
name = "snow"
particles = {{ position = [[-20.0, 0.2, 0.0], [-20.0, 0.2, 1.0], [-20.0, 0.2, -1.0]], velocity = [[100.0, 0.0, 0.0]] }}
"""


def test_snow_leaving_the_terrain_is_counted_and_said(tmp_path):
    """Particles that fly off the DEM's extent are killed there: runout.json says how many, and the run
    warns that the runout is cut off at the edge."""
    scene = tmp_path / "off.toml"
    scene.write_text(FLYING.format(systems="[systems.gravity]\n[systems.integrate]\n[systems.terrain]"))
    r = run_lawine("run", str(scene), "--steps", "100", "--quiet", "--maps", str(tmp_path / "m"))
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "m" / "runout.json").read_text())
    assert summary["left_extent"] == 3
    assert "lawine: warning: 3 particles left the terrain's extent" in r.stderr


def test_left_extent_counts_the_snow_blocks_only(make_scene):
    """With blocks = ["snow"], rocks flying off the terrain beside the snow are not snow lost at the
    edge: left_extent counts the 3 snow particles, not the 2 rocks too."""
    text = FLYING.format(systems='[systems.gravity]\n[systems.integrate]\n[systems.terrain]\n[systems.flow_maps]\n'
                                 'blocks = ["snow"]')
    text += ('[[entities]]\nname = "rocks"\nparticles = { position = [[-20.0, 0.2, 3.0], [-20.0, 0.2, -3.0]], '
             "velocity = [[100.0, 0.0, 0.0]] }\n")
    s = make_scene(text)
    s.step(100)
    assert sum(b.killed.get("left terrain", 0) for b in s.blocks()) == 5
    assert s.schedule.by_name["flow_maps"].system.runout()["left_extent"] == 3


def test_snow_leaving_the_terrain_is_said_and_recorded_without_maps_too(tmp_path):
    """The same flight without --maps: the run warns (once: not the maps' line), and the .npz records
    the removed particles by reason (all three left the 25 m half-width at 100 m/s within 0.5 s)."""
    scene = tmp_path / "off.toml"
    scene.write_text(FLYING.format(systems="[systems.gravity]\n[systems.integrate]\n[systems.terrain]"))
    r = run_lawine("run", str(scene), "--steps", "100", "--quiet", "--out", str(tmp_path / "run.npz"))
    assert r.returncode == 0, r.stderr
    warned = [line for line in r.stderr.splitlines() if "left the terrain's extent" in line]
    assert len(warned) == 1 and warned[0].startswith("lawine: warning: 3 particles left the terrain's extent")
    with np.load(tmp_path / "run.npz") as data:
        assert dict(zip(data["killed_reasons"].tolist(), data["killed_counts"].tolist(), strict=True)) == {
            "left terrain": 3}
        assert data["series_count"][0] == 3 and data["series_count"][-1] == 0


def test_maps_switch_on_a_flow_maps_system_the_scene_switched_off(tmp_path):
    scene = tmp_path / "off.toml"
    scene.write_text(SCENE.format(positions=[[0.0, 0.2, 0.0]]).replace("[systems.flow_maps]",
                                                                        "[systems.flow_maps]\nenabled = false")
                     + "velocity = [[2.0, 0.0, 0.0]]\n")
    r = run_lawine("run", str(scene), "--steps", "3", "--quiet", "--maps", str(tmp_path / "m"))
    assert r.returncode == 0, r.stderr
    assert "--maps switches on systems.flow_maps" in r.stderr
    assert json.loads((tmp_path / "m" / "runout.json").read_text())["max_speed_m_s"] == pytest.approx(2.0)


def test_maps_beside_a_system_named_flow_maps_of_another_kind(tmp_path):
    """The scene's own [systems.flow_maps] is a gravity: --maps adds its flow maps under another name, and
    only their problems are said as --maps's."""
    scene = tmp_path / "named.toml"
    scene.write_text('[systems.flow_maps]\nsystem = "gravity"\n[systems.integrate]\n[[entities]]\nname = "g"\n'
                     'terrain = { function = "flat", size = [4.0, 4.0], cell = 0.5 }\n[[entities]]\nname = "p"\n'
                     "particles = { position = [[0.0, 1.0, 0.0]] }\n")
    r = run_lawine("run", str(scene), "--steps", "3", "--quiet", "--maps", str(tmp_path / "m"))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "m" / "runout.json").exists()


def test_maps_where_the_npz_goes_or_at_a_dangling_link_are_refused_before_the_run(tmp_path):
    from tests_support import SCENES

    same = tmp_path / "o.npz"
    r = run_lawine("run", str(SCENES / "incline.toml"), "--steps", "2", "--maps", str(same), "--out", str(same))
    assert r.returncode == 2 and "is the file --out writes" in r.stderr and not same.exists(), r.stderr
    link = tmp_path / "broken"
    link.symlink_to(tmp_path / "nowhere")
    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    # the --out file, a folder inside it, a dangling link or one above the folder, a link loop
    for maps, out, said in ((same, same, "is the file --out writes"),
                            (tmp_path / "x.npz" / "m", tmp_path / "x.npz", "x.npz is the file --out writes"),
                            (link, None, "a symbolic link to nothing"),
                            (link / "sub", None, "broken is a symbolic link to nothing"),
                            (loop, tmp_path / "y.npz", "cannot write maps")):
        args = ("--out", str(out)) if out is not None else ()
        r = run_lawine("run", str(SCENES / "incline.toml"), "--steps", "2", "--maps", str(maps), *args)
        assert r.returncode == 2 and "Traceback" not in r.stderr and "running" not in r.stderr, r.stderr
        (line,) = r.stderr.strip().splitlines()
        assert line.startswith(f"lawine: error: --maps {maps}: ") and said in line, line
        assert out is None or not out.exists()


@pytest.mark.parametrize(("anchor", "offset"), [("center", [0.0, -1400.0, 0.0]), ("file", [5.0, 0.0, -3.0])])
def test_maps_keep_the_dem_georeference(tmp_path, anchor, offset):
    """Whatever anchor and offset place the DEM in the world, the maps lie where the DEM lies on the map."""
    from tests_support import ROOT

    dem = ROOT / "resources" / "slope.asc"
    scene = tmp_path / "geo.toml"
    scene.write_text(f"""
[systems.flow_maps]
[[entities]]
name = "mountain"
terrain = {{ file = "{dem}", anchor = "{anchor}", offset = {offset} }}
[[entities]]
name = "p"
particles = {{ position = [[0.0, 2000.0, 0.0]] }}
""")
    out = tmp_path / "maps"
    r = run_lawine("run", str(scene), "--steps", "1", "--maps", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    source, written = read_dem(dem), read_dem(out / "deposit_depth.asc")
    assert written.heights.shape == source.heights.shape
    assert (written.east0, written.north0, written.cellsize) == pytest.approx(
        (source.east0, source.north0, source.cellsize), abs=1e-6)


def test_maps_copy_the_dem_origin_lines_and_its_projection(tmp_path):
    """The maps' header carries the DEM's origin lines as its file writes them (an xllcenter stays one;
    1200000.3 is not recomputed into 1200000.2999999998), and the DEM's .prj (its coordinate system)
    lies beside each grid; a later run on a DEM without one removes the earlier run's .prj files."""
    rows = "\n".join(" ".join(["10.0"] * 12) for _ in range(10))
    header = "ncols 12\nnrows 10\nxllcenter 123456.789\nyllcorner 1200000.3\ncellsize 0.3\n"
    (tmp_path / "geo.asc").write_text(header + rows + "\n")
    wkt = b'PROJCS["ETRS89 / UTM zone 32N",GEOGCS["ETRS89"]]'
    (tmp_path / "geo.prj").write_bytes(wkt)
    (tmp_path / "bare.asc").write_text(header + rows + "\n")

    def run(dem):
        scene = tmp_path / f"{dem}.toml"
        scene.write_text(f"""
[systems.flow_maps]
[[entities]]
name = "ground"
terrain = {{ file = "{dem}.asc" }}
[[entities]]
name = "p"
particles = {{ position = [[0.0, 12.0, 0.0]], radius = 0.1 }}
""")
        r = run_lawine("run", str(scene), "--steps", "1", "--maps", str(tmp_path / "maps"), "--quiet")
        assert r.returncode == 0, r.stderr

    run("geo")
    for name in MAP_NAMES:
        lines = (tmp_path / "maps" / f"{name}.asc").read_text().splitlines()
        assert lines[2:5] == ["xllcenter 123456.789", "yllcorner 1200000.3", "cellsize 0.3"]
        assert (tmp_path / "maps" / f"{name}.prj").read_bytes() == wkt
    run("bare")
    assert not list((tmp_path / "maps").glob("*.prj"))
    assert (tmp_path / "maps" / "deposit_depth.asc").read_text().splitlines()[2] == "xllcenter 123456.789"


def test_maps_that_would_overwrite_the_scenes_dem_are_refused_before_the_run(tmp_path):
    """A DEM named like a map (deposit_depth.asc) in the --maps folder, or the scene file itself where
    a map goes, is the user's input: refused in one line before the run, the file left as it was."""
    rows = "\n".join(" ".join(["10.0"] * 12) for _ in range(10))
    dem = tmp_path / "deposit_depth.asc"
    dem.write_bytes(f"ncols 12\nnrows 10\nxllcorner 0\nyllcorner 0\ncellsize 0.5\n{rows}\n".encode())
    before = dem.read_bytes()
    scene = tmp_path / "runout.json"  # (a scene file may have any name)
    scene.write_text('[systems.gravity]\n[systems.integrate]\n[[entities]]\nname = "ground"\n'
                     'terrain = { file = "deposit_depth.asc" }\n[[entities]]\nname = "p"\n'
                     "particles = { position = [[0.0, 12.0, 0.0]], radius = 0.1 }\n")
    npz = tmp_path / "run.npz"
    r = run_lawine("run", str(scene), "--steps", "5", "--maps", str(tmp_path), "--out", str(npz))
    assert r.returncode == 2 and "Traceback" not in r.stderr and "running" not in r.stderr, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line == f"lawine: error: --maps {dem}: would overwrite an input of terrain 'ground': write it elsewhere"
    assert dem.read_bytes() == before and not npz.exists()
    dem.rename(tmp_path / "dem.asc")
    scene.write_text(scene.read_text().replace("deposit_depth.asc", "dem.asc"))
    r = run_lawine("run", str(scene), "--steps", "5", "--maps", str(tmp_path))
    (line,) = r.stderr.strip().splitlines()
    assert r.returncode == 2 and line.endswith(f"{scene}: would overwrite the scene file: write it elsewhere"), line


def test_a_link_named_like_a_map_is_replaced_not_written_through_unless_the_scene_reads_by_it(tmp_path):
    """A write replaces a link in the maps folder (it does not write through it): a link there to the
    scene's DEM is no clash, and the DEM stays as it was; but a scene that names its DEM by that link
    would read the map next time: refused."""
    rows = "\n".join(" ".join(["10.0"] * 12) for _ in range(10))
    dem = tmp_path / "dem.asc"
    dem.write_text(f"ncols 12\nnrows 10\nxllcorner 0\nyllcorner 0\ncellsize 0.5\n{rows}\n")
    before = dem.read_bytes()
    maps = tmp_path / "maps"
    maps.mkdir()
    (maps / "deposit_depth.asc").symlink_to(dem)
    body = ('[systems.gravity]\n[systems.integrate]\n[[entities]]\nname = "ground"\nterrain = {{ file = "{}" }}\n'
            '[[entities]]\nname = "p"\nparticles = {{ position = [[0.0, 12.0, 0.0]], radius = 0.1 }}\n')
    scene = tmp_path / "s.toml"
    scene.write_text(body.format("dem.asc"))
    r = run_lawine("run", str(scene), "--steps", "2", "--maps", str(maps), "--quiet")
    assert r.returncode == 0, r.stderr
    assert dem.read_bytes() == before and not (maps / "deposit_depth.asc").is_symlink()
    (maps / "deposit_depth.asc").unlink()
    (maps / "deposit_depth.asc").symlink_to(dem)
    scene.write_text(body.format("maps/deposit_depth.asc"))
    r = run_lawine("run", str(scene), "--steps", "2", "--maps", str(maps), "--quiet")
    assert r.returncode == 2 and "would overwrite an input of terrain 'ground'" in r.stderr, r.stderr


def test_a_prj_beside_a_map_that_cannot_be_written_is_refused_before_the_run(tmp_path):
    """With a DEM that has a .prj, each grid gets one: a folder in the way of one is found before the
    run (as for the grids), not after it, when the maps of the whole run would be lost."""
    rows = "\n".join(" ".join(["10.0"] * 12) for _ in range(10))
    (tmp_path / "geo.asc").write_text(f"ncols 12\nnrows 10\nxllcorner 0\nyllcorner 0\ncellsize 0.5\n{rows}\n")
    (tmp_path / "geo.prj").write_bytes(b'PROJCS["ETRS89 / UTM zone 32N"]')
    scene = tmp_path / "s.toml"
    scene.write_text('[systems.gravity]\n[systems.integrate]\n[[entities]]\nname = "ground"\n'
                     'terrain = { file = "geo.asc" }\n[[entities]]\nname = "p"\n'
                     "particles = { position = [[0.0, 12.0, 0.0]], radius = 0.1 }\n")
    out = tmp_path / "maps"
    (out / "max_speed.prj").mkdir(parents=True)
    npz = tmp_path / "run.npz"
    r = run_lawine("run", str(scene), "--steps", "5", "--maps", str(out), "--out", str(npz))
    assert r.returncode == 2 and "Traceback" not in r.stderr and "running" not in r.stderr, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line == f"lawine: error: --maps {out / 'max_speed.prj'}: cannot write: is a folder"
    assert not npz.exists() and sorted(p.name for p in out.iterdir()) == ["max_speed.prj"]


@pytest.mark.parametrize("option", ["--maps", "--out"])
def test_an_empty_output_name_is_refused_not_read_as_the_current_folder(tmp_path, option):
    from tests_support import SCENES

    r = run_lawine("run", str(SCENES / "incline.toml"), "--steps", "2", option, "", cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert f"argument {option}: expected a" in line and "found an empty string" in line, line
    assert not list(tmp_path.iterdir())


def test_the_picture_draws_the_contours_where_the_terrain_is():
    # a hill at node (row 5, column 8) of an asymmetric grid: the innermost contour ring of the
    # picture's contour lines surrounds x = x0 + 8 cell, z = z0 + 5 cell (rows run south, +z)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from components.terrain import Terrain
    from engine.maps_plot import draw_contours

    rows, cols, cell, x0, z0 = 30, 24, 2.0, -10.0, 40.0
    zz, xx = np.mgrid[0:rows, 0:cols]
    heights = 50.0 * np.exp(-((zz - 5) ** 2 + (xx - 8) ** 2) / 8.0)
    terrain = Terrain(heights=heights, cell=cell, x0=x0, z0=z0)
    fig, ax = plt.subplots()
    ax.set_ylim(z0 + rows * cell, z0)  # the maps' axes: z grows downwards, as in the image panels
    contours = draw_contours(ax, terrain)
    drawn = [np.concatenate(level) for level in contours.allsegs if sum(len(seg) for seg in level)]
    plt.close(fig)
    ring = drawn[-1]  # the highest level drawn
    assert np.mean(ring[:, 0]) == pytest.approx(x0 + 8 * cell, abs=cell)
    assert np.mean(ring[:, 1]) == pytest.approx(z0 + 5 * cell, abs=cell)


@pytest.mark.parametrize("how", ["max", "mean", "any"])
def test_the_pictures_blocks_of_nodes_match_brute_force(how):
    """engine.maps_plot.pooled against a loop over the blocks: 7 x 7 blocks of a 100 x 45 grid (the
    last ones partial), NaN and masked nodes left out, a block of only those NaN (False for any)."""
    from engine.maps_plot import pooled

    rng = np.random.default_rng(4)
    a = rng.uniform(0, 10, (100, 45))
    a[rng.random(a.shape) < 0.2] = np.nan
    a[:7, :7] = np.nan  # a block with no value
    mask = rng.random(a.shape) < 0.1
    grid = np.ma.masked_array(a, mask=mask) if how != "any" else ~np.isnan(a)
    got = pooled(grid, 7, how)
    assert got.shape == (15, 7)
    for bz in range(15):
        for bx in range(7):
            block = grid[7 * bz : 7 * bz + 7, 7 * bx : 7 * bx + 7]
            if how == "any":
                assert got[bz, bx] == block.any()
                continue
            values = [v for v, m in zip(np.ravel(block.data), np.ravel(np.ma.getmaskarray(block)), strict=True)
                      if not m and not np.isnan(v)]
            if not values:
                assert np.isnan(got[bz, bx])
            else:
                assert got[bz, bx] == pytest.approx(max(values) if how == "max" else np.mean(values), rel=1e-12)


def test_a_picture_of_a_grid_larger_than_its_pixels_keeps_a_one_node_track():
    """A 3000 x 40 grid (drawn from blocks of 3 nodes) with a track one node wide: the picture is
    made, and the pooled map it draws keeps the track's peak (a block's largest value)."""
    import matplotlib.image

    from components.terrain import Terrain
    from engine.maps_plot import PICTURE_NODES, pooled, render_maps

    terrain = Terrain(heights=np.linspace(0, 300, 3000)[None, :].repeat(40, axis=0), cell=1.0)
    track = np.zeros((40, 3000))
    track[20, :] = 5.0
    maps = {name: track for name in ("deposit_depth", "max_flow_depth", "max_speed", "max_pressure")}
    k = -(-3000 // PICTURE_NODES)
    assert k == 3 and pooled(track, k, "max")[20 // 3].min() == 5.0
    png = render_maps(terrain, maps, {"reach_m": 0.0, "drop_m": 0.0}, "wide")
    import io

    assert matplotlib.image.imread(io.BytesIO(png)).shape[2] in (3, 4)


@pytest.mark.parametrize("shape", [(2, 1025), (4, 4100), (3000, 3)])
def test_a_picture_of_a_long_narrow_grid_is_drawn(shape):
    """A strip longer than PICTURE_NODES with a few nodes across (an 8 km chute at 2 m): blocks of
    nodes as wide as the strip left one row, which shading and contours cannot draw (a traceback,
    and no maps at all). The picture comes out."""
    import io

    import matplotlib.image

    from components.terrain import Terrain
    from engine.maps_plot import render_maps

    nz, nx = shape
    terrain = Terrain(heights=np.add.outer(np.arange(nz) * 0.5, np.arange(nx) * 0.1), cell=2.0)
    maps = {name: np.ones(shape) for name in ("deposit_depth", "max_flow_depth", "max_speed", "max_pressure")}
    png = render_maps(terrain, maps, {"reach_m": 0.0, "drop_m": 0.0}, "strip")
    assert matplotlib.image.imread(io.BytesIO(png)).ndim == 3


def test_peaks_of_huge_finite_momenta_are_exact_or_left_out_never_inf():
    """A run blowing up has finite speeds whose squares overflow: |p| = 5e200 kg m/s (3e200, 4e200, 0)
    on 1e50 kg is U = 5e150 m/s exactly (the naive sum of squares is inf), and its pressure,
    (phi m / V) U^2 / 1000, overflows: it is left out, the map keeps what it had."""
    from systems.flow_maps import fold_peaks

    volume = np.array([[2.0, 1.0]])
    mass = np.array([[1e50, 3.0]])
    momentum = np.array([[[3e200, 4e200, 0.0], [6.0, 0.0, 8.0]]])
    depth, speed, pressure = np.zeros((1, 2)), np.zeros((1, 2)), np.array([[7.0, 0.0]])
    fold_peaks(volume, mass, momentum, 4.0, 0.5, depth, speed, pressure)
    assert speed[0, 0] == pytest.approx(5e150, rel=1e-15) and pressure[0, 0] == 7.0
    assert depth[0, 0] == 2.0 / (4.0 * 0.5)
    # a finite speed whose |p| alone is near the float range: U = |(1.5e308, 1.5e308, 0)| / 1e10
    fold_peaks(np.ones((1, 1)), np.array([[1e10]]), np.array([[[1.5e308, 1.5e308, 0.0]]]), 4.0, 0.5,
               np.zeros((1, 1)), (big := np.zeros((1, 1))), np.zeros((1, 1)))
    assert big[0, 0] == pytest.approx(1.5e298 * math.sqrt(2.0), rel=1e-15)
    # the ordinary cell: U = 10 / 3 m/s, p = 0.5 * 3 / 1 * U^2 / 1000 kPa
    assert speed[0, 1] == pytest.approx(10.0 / 3.0, rel=1e-15)
    assert pressure[0, 1] == pytest.approx(0.5 * 3.0 * (10.0 / 3.0) ** 2 / 1000.0, rel=1e-15)


def test_the_summary_is_valid_json_whatever_it_holds():
    from systems.flow_maps import _json_safe

    text = json.dumps(_json_safe({"a": math.inf, "b": [1.0, -math.inf, np.float64("nan")], "c": "x", "d": 2}),
                      allow_nan=False)
    assert json.loads(text) == {"a": None, "b": [1.0, None, None], "c": "x", "d": 2}


def test_a_run_the_guard_stops_still_writes_finite_maps_marked_failed(tmp_path):
    """A plugin writes inf into a velocity at step 7 (of 60), the guard stops the run there: the guard's
    error line comes out, exit 2, and the maps hold the records before it (finite, marked failed)."""
    from tests_support import ROOT

    scene = tmp_path / "boom.toml"
    scene.write_text(SCENE.format(positions=[[0.0, 0.2, 0.0], [1.0, 0.2, 0.0]]).replace("every = 1", "every = 5")
                     + 'velocity = [[2.0, 0.0, 0.0]]\n[systems.integrate]\n[systems.poison]\n'
                     'system = "physics.test_guard:Poison"\nat_step = 7\nrow = 0\nvalue = "inf"\n[systems.guard]\n')
    r = run_lawine("run", str(scene), "--steps", "60", "--quiet", "--maps", str(tmp_path / "m"),
                   env={"PYTHONPATH": str(ROOT / "tests")})
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    errors = [line for line in r.stderr.splitlines() if line.startswith("lawine: error:")]
    assert len(errors) == 1 and "non-finite state after system 'poison'" in errors[0], r.stderr
    summary = json.loads((tmp_path / "m" / "runout.json").read_text())
    assert summary["failed"] and summary["max_speed_m_s"] == pytest.approx(2.0)


def test_the_terrain_key_names_the_terrain_mapped(make_scene):
    """With two terrains, flow_maps.terrain picks the one mapped: its grid, and only the snow over it
    (a particle moving at 2 m/s over each terrain: the map of each holds one particle's depth)."""
    two = SCENE.replace('terrain = {{ function = "flat", size = [20.0, 10.0], cell = 1.0 }}',
                        'terrain = {{ function = "flat", size = [20.0, 10.0], cell = 1.0 }}\n[[entities]]\n'
                        'name = "far"\nterrain = {{ function = "flat", size = [6.0, 4.0], cell = 0.5, '
                        'offset = [100.0, 0.0, 0.0] }}')
    v = 4 / 3 * math.pi * 0.2**3
    for name, shape, cell in ((None, (11, 21), 1.0), ("far", (9, 13), 0.5)):
        text = two.format(positions=[[0.0, 0.2, 0.0], [100.0, 0.2, 0.0]])
        if name:
            text = text.replace("min_depth = 0.001", f'min_depth = 0.001\nterrain = "{name}"')
        s = make_scene(text)
        s.blocks()[0].velocity[:2] = [2.0, 0.0, 0.0]
        s.step(1)
        maps = s.schedule.by_name["flow_maps"].system.maps()
        assert maps["max_flow_depth"].shape == shape
        assert maps["max_flow_depth"].sum() == pytest.approx(v / (cell**2 * 0.5), rel=1e-12)
    with pytest.raises(SceneError, match=r"systems\.flow_maps\.terrain: no terrain entity named 'snow' "
                                         r"\(the terrains: ground, far\)"):
        make_scene(two.format(positions=[[0.0, 0.2, 0.0]]).replace("min_depth = 0.001",
                                                                  'min_depth = 0.001\nterrain = "snow"'))


def test_snow_off_the_mapped_grid_is_counted_with_its_volume(make_scene):
    """Flat ground 20 m x 10 m, 1 m cells: nodes x = -10..10, so the last column's cells reach x = 10.5.
    Four equal particles at x = 0, 10.4 (in the last cell), 10.6 and 30 (past it): two are off the
    grid, their volume 2 V / phi outside the deposit, which holds the other 2 V / phi."""
    positions = [[0.0, 0.2, 0.0], [10.4, 0.2, 0.0], [10.6, 0.2, 0.0], [30.0, 0.2, 0.0]]
    s = make_scene(SCENE.format(positions=positions))
    r = s.schedule.by_name["flow_maps"].system.runout()
    v = 4 / 3 * math.pi * 0.2**3
    assert r["off_map_particles"] == 2
    assert r["off_map_volume_m3"] == pytest.approx(2 * v / 0.5, rel=1e-12)
    assert r["deposit_volume_m3"] == pytest.approx(2 * v / 0.5, rel=1e-12)
    assert r["left_extent"] == 0  # (nothing was killed: the terrain system is not in this scene)


def _holey_dem(tmp_path):
    """A 6 x 5 DEM of 1 m cells at height 100 m whose western column is NODATA (anchor "center":
    node columns at x = -2.5 .. 2.5, column 0 the NODATA one; rows at z = -2 .. 2)."""
    rows = [" ".join(["-9999"] + ["100"] * 5)] * 5
    path = tmp_path / "holey.asc"
    path.write_text("ncols 6\nnrows 5\nxllcorner 0\nyllcorner 0\ncellsize 1\nNODATA_value -9999\n"
                    + "\n".join(rows) + "\n")
    return path


def _holey_scene(dem, positions, velocities) -> str:
    """The flow maps every substep over the DEM ``dem``, and snow balls of radius 0.2 m."""
    return scene_toml({"flow_maps": {"every": 1, "packing": 0.5, "min_depth": 0.001}},
                      f'name = "ground"\nterrain = {{ file = "{dem}" }}',
                      f'name = "snow"\n[entities.particles]\nposition = {positions}\nvelocity = {velocities}\n'
                      "radius = 0.2")


def test_snow_over_nodata_nodes_is_counted_off_the_map(make_scene, tmp_path):
    # one particle over the NODATA column (x = -2.5), one over data (x = 0.5): the first is off the map
    s = make_scene(_holey_scene(dem=_holey_dem(tmp_path), positions=[[-2.5, 100.2, 0.0], [0.5, 100.2, 0.0]],
                                      velocities=[[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    t = s.resources["terrain"]
    assert t.x0 == -2.5 and t.nodata[:, 0].all() and not t.nodata[:, 1:].any()
    r = s.schedule.by_name["flow_maps"].system.runout()
    v = 4 / 3 * math.pi * 0.2**3
    assert r["off_map_particles"] == 1
    assert r["off_map_volume_m3"] == pytest.approx(v / 0.5, rel=1e-12)
    assert r["deposit_volume_m3"] == pytest.approx(v / 0.5, rel=1e-12)


def test_a_start_over_nodata_is_not_on_the_ground(make_scene, tmp_path):
    """The highest particle (the runout's start) lies over the NODATA column: the height there was
    only filled in for the physics, so the start is the particle's centre (y = 101), not "ground",
    and the drop to the tip (a data node at 100 m) is 1 m."""
    s = make_scene(_holey_scene(dem=_holey_dem(tmp_path), positions=[[-2.5, 101.0, 0.0], [0.5, 100.2, 0.0]],
                                      velocities=[[0.0, -1.0, 0.0], [5.0, 0.0, 0.0]]))
    r = s.schedule.by_name["flow_maps"].system.runout()
    assert r["start_on_ground"] is False
    assert r["start"] == [-2.5, 101.0, 0.0]
    # on the map: column 0's centre is xllcorner + 0.5 east; z = 0 is row 2 of 5, (5 - 1 - 2) + 0.5
    # north of yllcorner; the grid's centre (x = z = 0) at (3, 2.5)
    assert r["start_map"] == [0.5, 2.5]
    assert r["tip_map"] == [r["tip"][0] + 3.0, 2.5 - r["tip"][2]]
    assert r["drop_m"] == pytest.approx(1.0, rel=1e-12)


def test_particles_with_a_non_finite_velocity_count_in_no_sum(make_scene, tmp_path):
    """A failed run's particle (finite position, NaN or inf velocity) is skipped by the binning, so it
    is in neither the deposit nor the off-map count; the finite one over data is in the deposit."""
    s = make_scene(_holey_scene(dem=_holey_dem(tmp_path),
                                      positions=[[0.5, 100.2, 0.0], [1.5, 100.2, 0.0], [-2.5, 100.2, 0.0]],
                                      velocities=[[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    block = s.component("snow", ParticleBlock)
    block.velocity[1, 0] = math.nan
    block.velocity[2, 1] = math.inf
    r = s.schedule.by_name["flow_maps"].system.runout()
    v = 4 / 3 * math.pi * 0.2**3
    assert r["deposit_volume_m3"] == pytest.approx(v / 0.5, rel=1e-12)
    assert r["off_map_particles"] == 0 and r["off_map_volume_m3"] == 0.0


def test_snow_flying_past_the_terrain_is_reported_and_warned_of(tmp_path):
    """With outside = "ignore" nothing is killed: three particles at 100 m/s from x = -20 over a 50 m
    terrain are at x = 80 after 1 s, off the map. runout.json counts them and their volume
    (3 x 4/3 pi 0.1^3 / 0.6, the default radius and packing), and the run warns."""
    scene = tmp_path / "fly.toml"
    scene.write_text(FLYING.format(systems='[systems.integrate]\n[systems.terrain]\noutside = "ignore"'))

    r = run_lawine("run", str(scene), "--steps", "100", "--quiet", "--maps", str(tmp_path / "m"))
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "m" / "runout.json").read_text())
    assert summary["left_extent"] == 0 and summary["deposit_volume_m3"] == 0.0
    assert summary["off_map_particles"] == 3
    assert summary["off_map_volume_m3"] == pytest.approx(3 * 4 / 3 * math.pi * 0.1**3 / 0.6, rel=1e-12)
    off, travel = r.stderr.strip().splitlines()  # (and 100 m/s x 5 steps of 0.01 s: 5 m between records)
    assert off.startswith("lawine: warning: 3 particles (0.02094 m3 of deposit) ended off the mapped grid")
    assert travel.startswith("lawine: warning: the fastest snow moved up to 5 m between two records")


def test_the_picture_leaves_nodata_nodes_blank(make_scene, tmp_path):
    """Snow moving fast over the NODATA column must not show in maps.png, as it does not in the grids:
    the picture with it is the very picture without it (the same image, byte for byte)."""
    pytest.importorskip("matplotlib")
    dem = _holey_dem(tmp_path)
    pictures = []
    # the same snow on data (x = 0.5, at 1 m/s, the highest: the start), with and without a second particle
    # at 5 m/s over the NODATA column (x = -2.5)
    for positions, velocities in (([[0.5, 100.5, 0.0], [-2.5, 100.2, 0.0]], [[1.0, 0.0, 0.0], [5.0, 0.0, 0.0]]),
                                  ([[0.5, 100.5, 0.0]], [[1.0, 0.0, 0.0]])):
        s = make_scene(_holey_scene(dem=dem, positions=positions, velocities=velocities))
        maps = s.schedule.by_name["flow_maps"].system
        out = tmp_path / f"m{len(positions)}"
        maps.write(out)
        assert read_dem(out / "max_speed.asc").heights.max() == pytest.approx(1.0)  # (the grids: NODATA there)
        pictures.append((out / "maps.png").read_bytes())
    assert pictures[0] == pictures[1]


def test_without_matplotlib_an_old_picture_is_removed_with_the_new_set(make_scene, tmp_path, monkeypatch):
    """A maps.png from a run with matplotlib would show that run beside the new grids: a set written
    without matplotlib removes it, and says so (``removed``)."""
    import sys

    pytest.importorskip("matplotlib")
    s = make_scene(SCENE.format(positions=[[0.0, 0.2, 0.0]]))
    maps = s.schedule.by_name["flow_maps"].system
    out = tmp_path / "m"
    maps.write(out)
    assert (out / "maps.png").exists()
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # (importlib finds no matplotlib now)
    written = maps.write(out)
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in written) == [
        "deposit_depth.asc", "max_flow_depth.asc", "max_pressure.asc", "max_speed.asc", "runout.json"]
    assert maps.removed == [out / "maps.png"]


def test_the_run_says_it_removed_an_old_picture(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "m"
    out.mkdir()
    (out / "maps.png").write_bytes(b"an earlier run's picture")
    code = ("import sys; sys.modules['matplotlib'] = None; from engine.cli import main; "
            f"sys.argv = ['lawine', 'run', {str(_falling_scene(tmp_path))!r}, '--steps', '2', '--maps', {str(out)!r}]; "
            "sys.exit(main())")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert not (out / "maps.png").exists()
    (line,) = [x for x in r.stdout.splitlines() if x.startswith("maps: ")]
    assert line.endswith(f"; removed {out / 'maps.png'} of an earlier run (no matplotlib: not drawn anew)")


def test_a_matplotlib_that_fails_to_import_leaves_the_maps_without_a_picture_and_says_why(tmp_path):
    """matplotlib installed but broken (its import raises): the grids and runout.json are written, no
    picture, a one-line warning says why, exit status 0, no traceback."""
    import subprocess
    import sys

    broken = tmp_path / "site" / "matplotlib"
    broken.mkdir(parents=True)
    (broken / "__init__.py").write_text("raise ImportError('libfreetype.so.6: cannot open shared object file')\n")
    out = tmp_path / "m"
    code = (f"import sys; sys.path.insert(0, {str(tmp_path / 'site')!r}); from engine.cli import main; "
            f"sys.argv = ['lawine', 'run', {str(_falling_scene(tmp_path))!r}, '--steps', '2', '--maps', {str(out)!r}]; "
            "sys.exit(main())")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert sorted(p.name for p in out.iterdir()) == [
        "deposit_depth.asc", "max_flow_depth.asc", "max_pressure.asc", "max_speed.asc", "runout.json"]
    assert [line for line in r.stderr.splitlines() if "warning" in line] == [
        "lawine: warning: no maps.png: matplotlib does not import: ImportError: libfreetype.so.6: cannot open "
        "shared object file"]


def test_maps_that_cannot_be_written_after_the_run_say_what_was_kept(tmp_path, monkeypatch, capsys):
    """--out written, then the maps fail (a full disk): the one error line says the results file was
    written (it said only the maps' error, and the complete .npz went unmentioned)."""
    from engine.cli import main
    from engine.errors import LawineError
    from systems.flow_maps import FlowMaps

    def full(self, folder, **_):
        raise LawineError(f"{folder / 'max_speed.asc'}: cannot write: No space left on device")

    monkeypatch.setattr(FlowMaps, "write", full)
    npz, maps = tmp_path / "r.npz", tmp_path / "m"
    rc = main(["run", str(_falling_scene(tmp_path)), "--steps", "3", "--quiet", "--out", str(npz), "--maps", str(maps)])
    assert rc == 2 and npz.is_file()
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line == (f"lawine: error: --maps {maps / 'max_speed.asc'}: cannot write: No space left on device "
                    f"(the results were written: {npz})")


def test_results_that_cannot_be_written_after_the_run_still_leave_the_maps(tmp_path, monkeypatch, capsys):
    """--out fails after the run (a full disk): the maps are written all the same, and the one error line
    names the failed --out and says the maps were written (the maps used to be lost with it)."""
    from engine.cli import main
    from engine.errors import LawineError

    def full(path, arrays, **_):
        raise LawineError(f"{path}: cannot write: No space left on device")

    monkeypatch.setattr("engine.output.write_npz", full)  # (the runner imports it when it writes)
    npz, maps = tmp_path / "r.npz", tmp_path / "m"
    rc = main(["run", str(_falling_scene(tmp_path)), "--steps", "3", "--quiet", "--out", str(npz), "--maps", str(maps)])
    assert rc == 2 and not npz.exists()
    assert (maps / "runout.json").is_file() and (maps / "deposit_depth.asc").is_file()
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line == (f"lawine: error: --out {npz}: cannot write: No space left on device "
                    f"(the maps were written: {maps})")


def test_fold_peaks_keeps_each_cells_largest_depth_speed_and_pressure_against_numpy():
    """The peak kernel against a numpy reference from the definitions: per cell with moving snow,
    depth = V / (cell^2 phi), U = |sum m v| / sum m, p = (phi m / V) U^2 / 1000 kPa, each map keeping
    the larger of what it held and this record's value; cells with no moving mass unchanged."""
    from systems.flow_maps import fold_peaks

    rng = np.random.default_rng(7)
    nz, nx, area, phi = 9, 13, 4.0, 0.6
    mass = np.where(rng.random((nz, nx)) < 0.3, 0.0, rng.uniform(1.0, 500.0, (nz, nx)))  # kg (0: none moving)
    volume = np.where(mass > 0.0, mass / rng.uniform(100.0, 400.0, (nz, nx)), 0.0)  # m^3
    momentum = rng.normal(0.0, 2000.0, (nz, nx, 3)) * (mass > 0.0)[..., None]  # kg m/s
    peaks = [rng.uniform(0.0, 2.0, (nz, nx)) for _ in range(3)]  # what earlier records left
    got = [p.copy() for p in peaks]
    fold_peaks(volume, mass, momentum, area, phi, *got)

    moving = mass > 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = volume / (area * phi)
        speed = np.linalg.norm(momentum, axis=2) / mass
        pressure = phi * mass / volume * speed**2 / 1000.0
    for before, after, record in zip(peaks, got, (depth, speed, pressure), strict=True):
        want = np.where(moving, np.maximum(before, np.where(moving, record, 0.0)), before)
        np.testing.assert_allclose(after, want, rtol=1e-14, atol=0.0)
    assert (got[1][moving] >= speed[moving] * (1 - 1e-14)).all()
