"""Flow maps (deposit, peak flow depth, speed, pressure, runout) against brute-force references."""

import json
import math

import numpy as np
import pytest
from conftest import run_lawine

from engine.dem import read_dem
from engine.errors import LawineError
from systems.flow_maps import bin_particles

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


def reference_bins(pos, vel, radius, x0, z0, cell, shape, moving_speed):
    """np.add.at reference for bin_particles: nearest node, volume sums and max speed."""
    i = np.floor((pos[:, 0] - x0) / cell + 0.5).astype(int)
    j = np.floor((pos[:, 2] - z0) / cell + 0.5).astype(int)
    inside = (i >= 0) & (j >= 0) & (i < shape[1]) & (j < shape[0])
    vol = 4 / 3 * np.pi * radius**3
    speed = np.linalg.norm(vel, axis=1)
    total, moving, smax = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    np.add.at(total, (j[inside], i[inside]), vol[inside])
    m = inside & (speed > moving_speed)
    np.add.at(moving, (j[m], i[m]), vol[m])
    np.maximum.at(smax, (j[inside], i[inside]), speed[inside])
    return total, moving, smax


def test_binning_matches_brute_force():
    rng = np.random.default_rng(3)
    n, shape = 5000, (12, 17)
    pos = rng.uniform(-3, 20, (n, 3))
    vel = rng.normal(0, 1, (n, 3))
    radius = rng.uniform(0.05, 0.3, n)
    mass = rng.uniform(1, 2, n)
    vol, mv, mm, smax = (np.zeros(shape) for _ in range(4))
    bin_particles(pos, vel, radius, mass, -1.0, -2.0, 1.25, 0.5, vol, mv, mm, smax)
    ref = reference_bins(pos, vel, radius, -1.0, -2.0, 1.25, shape, 0.5)
    np.testing.assert_allclose(vol, ref[0], rtol=1e-12)
    np.testing.assert_allclose(mv, ref[1], rtol=1e-12)
    np.testing.assert_array_equal(smax, ref[2])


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
    text = SCENE.format(positions=[[-8.0, 0.0, 0.0], [-8.0, 0.0, 0.0]]).replace(
        'function = "flat"', 'function = "incline", angle = 20.0')
    s = make_scene(text)
    t = s.resources["terrain"]
    block = s.blocks()[0]
    ground = float(t.height_at(-8.0, 0.0))
    block.position[:2] = [[-8.0, ground + 5.0, 0.0], [-8.0, ground + 4.0, 0.0]]
    maps_system = s.schedule.by_name["flow_maps"].system
    maps_system.start = maps_system._highest_point()
    block.position[:2] = [[6.0, float(t.height_at(6.0, 0.0)) + 0.2, 0.0],
                          [6.0, float(t.height_at(6.0, 1.0)) + 0.2, 1.0]]
    block.velocity[:2] = [[3.0, 0.0, 0.0], [0.0, 0.0, 4.0]]
    s.step(1)
    r = maps_system.runout()
    drop = 14.0 * math.tan(math.radians(20.0))
    assert r["drop_m"] == pytest.approx(drop, rel=1e-9)
    assert r["alpha_deg"] == pytest.approx(math.degrees(math.atan2(drop, math.hypot(14.0, 1.0))), rel=1e-9)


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
        "[systems.flow_maps]\n", "[systems.gravity]\n[systems.integrate]\n[systems.flow_maps]\n"))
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

    from systems.flow_maps import FlowMaps

    s = make_scene(SCENE.format(positions=[[0.0, 1.0, 0.0]]).replace("[systems.flow_maps]\n",
                   "[systems.gravity]\n[systems.integrate]\n[systems.flow_maps]\n"))
    maps = s.schedule.by_name["flow_maps"].system
    out = tmp_path / "maps"
    first = maps.write(out)
    assert sorted(p.name for p in first) == sorted(FlowMaps.file_names())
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


def test_maps_flag_adds_the_system_and_needs_a_terrain(tmp_path):
    from tests_support import SCENES

    r = run_lawine("run", str(SCENES / "freefall.toml"), "--steps", "2", "--maps", str(tmp_path / "m"))
    assert r.returncode == 2 and "flow maps need a terrain" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "m").exists()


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
