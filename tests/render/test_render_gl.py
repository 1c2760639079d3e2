"""The player and render systems in an offscreen OpenGL context (headless EGL).

Pixel checks use regions found from first principles (the camera's own
projection of a known point, the shadow's position from the sun's direction),
never a stored golden image. Sizes stay tiny: llvmpipe renders on the CPU.
"""

import numpy as np
import pytest

from engine.gl.camera import transform_points

#: A small scene for the GL tests: a flat terrain (y = 0) and two big flakes held still (no gravity).
#: The geometry is simple enough to say from first principles where each thing lands on screen.
SCENE = """
[scene]
name = "render-test"
dt = 0.01
[systems.integrate]
[systems.shadow]
size = 512
[systems.hud]
enabled = false
[systems.debug_velocity]
key = "V"
enabled = false
[view]
target = [0.0, 0.0, 0.0]
distance = 16.0
yaw = 20.0
pitch = 40.0
sun = [0.3, 0.8, 0.2]
width = 320
height = 180
[[entities]]
name = "ground"
[entities.terrain]
function = "flat"
size = [24.0, 24.0]
cell = 1.0
[[entities]]
name = "flakes"
[entities.particles]
position = [[0.0, 3.0, 0.0], [4.0, 1.5, -3.0]]
velocity = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
radius = [1.0, 0.6]
"""


@pytest.fixture(scope="module")
def player(tmp_path_factory):
    from engine.player import Player

    path = tmp_path_factory.mktemp("scene") / "render_test.toml"
    path.write_text(SCENE)
    p = Player(path, headless=True)
    yield p
    p.close()


def frame(player, n=1):
    for _ in range(n):
        player.frame(1 / 60)
    img = player.rc.read_pixels().astype(np.float64)
    player.window.flip()
    return img


def pixel_of(player, point):
    """Screen pixel (column, row from the top) where the world point lands, by the camera's matrices."""
    rc = player.rc
    ndc = transform_points(rc.projection() @ rc.view(), np.asarray(point, float)[None] - rc.origin)[0]
    w, h = rc.size
    return int((ndc[0] + 1) / 2 * w), int((1 - ndc[1]) / 2 * h)


def patch(img, px, r=2):
    c, row = px
    return img[row - r : row + r + 1, c - r : c + r + 1].reshape(-1, 3).mean(axis=0)


def test_offscreen_window_has_gl_3_3_and_the_asked_size(player):
    from engine.gl.context import check_version

    assert check_version(player.window) >= (3, 3)
    assert player.rc.size == (320, 180)


def test_picture_shows_sky_terrain_and_flakes(player):
    img = frame(player, 2)
    assert img.std() > 10  # not blank
    sky = img[2:10].reshape(-1, 3).mean(axis=0)
    assert sky[2] > sky[0] + 15  # the top rows are blue sky
    ground = patch(img, pixel_of(player, [-4.0, 0.0, 4.0]))  # a bare stretch of terrain near the camera
    assert np.abs(ground - sky).max() > 20 and ground.min() > 80  # bright snow, unlike the sky
    c, r = pixel_of(player, [0.0, 3.0, 0.0])
    window = (slice(r - 12, r + 13), slice(c - 12, c + 13))
    # Move the flakes out of sight: the pixel where the camera says flake 0 is must change.
    block = player.scene.blocks()[0]
    saved = block.position[:2].copy(), block.prev_position[:2].copy()
    block.position[:2] += 500.0
    block.prev_position[:2] += 500.0
    try:
        without = frame(player)
    finally:
        block.position[:2], block.prev_position[:2] = saved
    changed = np.abs(img[window] - without[window]).max(axis=2) > 8
    assert changed.sum() > 40  # the flake's shaded disc, where the camera's projection says it is
    assert np.abs(img - without).max(axis=2)[: r - 40].sum() < np.abs(img - without).max(axis=2)[r - 40 :].sum()


def test_overlay_key_changes_picture_and_enabled_set(player):
    sched = player.scene.schedule
    player.dispatch(_key("SPACE"))  # paused: the picture changes only by what we switch
    before = frame(player, 2)
    assert "debug_bounds" not in sched.enabled_names()
    player.dispatch(_key("F1"))
    assert "debug_bounds" in sched.enabled_names()
    on = frame(player)
    changed = np.abs(on - before).max(axis=2) > 30
    assert changed.sum() > 50
    player.dispatch(_key("TAB"))  # the whole debug set off
    assert sched.set_enabled_flags["debug"] is False
    assert "debug_bounds" not in [e.name for e in sched.entries if sched.is_enabled(e)]
    hidden = frame(player)
    assert np.abs(hidden - before).max() < 2
    # an F-key while Tab hides the set shows the set again with that overlay on (not off, unseen)
    player.dispatch(_key("F1"))
    assert sched.set_enabled_flags["debug"] is True and "debug_bounds" in sched.enabled_names()
    assert np.abs(frame(player) - on).max() < 2
    player.dispatch(_key("F1"))
    assert "debug_bounds" not in sched.enabled_names()
    assert np.abs(frame(player) - before).max() < 2
    player.dispatch(_key("SPACE"))


def test_scene_key_binding_toggles_its_system(player):
    sched = player.scene.schedule
    assert not sched.by_name["debug_velocity"].enabled
    player.dispatch(_key("V"))
    assert sched.by_name["debug_velocity"].enabled
    player.dispatch(_key("V"))
    assert not sched.by_name["debug_velocity"].enabled


def test_pause_stops_the_simulation_clock_and_period_steps_once(player):
    scene = player.scene
    frame(player, 3)
    player.dispatch(_key("SPACE"))
    assert scene.clock.paused
    t, steps, sim = scene.time, scene.steps, scene.clock.sim_time
    frame(player, 5)
    assert (scene.time, scene.steps, scene.clock.sim_time) == (t, steps, sim)
    player.dispatch(_key("PERIOD"))
    assert scene.steps == steps + 1 and scene.time == pytest.approx(t + scene.dt)
    player.dispatch(_key("SPACE"))
    assert not scene.clock.paused
    frame(player, 3)
    assert scene.steps > steps + 1


def test_resuming_draws_on_from_the_state_shown_while_paused_and_owes_no_step(tmp_path):
    """A falling flake, dt (0.05 s) longer than a frame: paused, the latest state is drawn. The first
    frame after resuming must not draw it a step back (from an empty accumulator the interpolation
    started at the state before), and no step is paid that no wall time covers."""
    from engine.player import Player
    from systems.debug_overlay import drawn_flakes

    path = tmp_path / "fall.toml"
    path.write_text('[scene]\ndt = 0.05\n[systems.gravity]\n[systems.integrate]\n[systems.hud]\nenabled = false\n'
                    '[view]\nwidth = 64\nheight = 48\n[[entities]]\nname = "f"\n'
                    'particles = { position = [[0.0, 50.0, 0.0]], velocity = [[0.0, -5.0, 0.0]] }\n')
    p = Player(path, headless=True)
    try:
        frame(p, 7)
        p.dispatch(_key("SPACE"))
        frame(p)
        shown = drawn_flakes(p.scene, p.rc)[0, 1]
        assert shown == pytest.approx(p.scene.snapshot()["position"][0, 1], abs=1e-4)  # (float32 instances)
        steps = p.scene.steps
        p.dispatch(_key("SPACE"))
        frame(p)  # 1/60 s: less than a step
        assert p.scene.steps == steps
        assert drawn_flakes(p.scene, p.rc)[0, 1] == pytest.approx(shown, abs=1e-4)
        frame(p, 3)  # a step paid, and drawn on from there: lower, never above the paused state
        assert p.scene.steps == steps + 1 and drawn_flakes(p.scene, p.rc)[0, 1] < shown
    finally:
        p.close()


def test_camera_drag_and_wheel_move_the_view(player):
    cam = player.rc.camera
    before_img = frame(player, 2)
    view0, d0 = cam.view().copy(), cam.goal.distance
    from engine.player import Event

    player.dispatch(Event(0, "drag", dx=60.0, dy=0.0))
    player.dispatch(Event(0, "scroll", dy=2.0))
    assert cam.goal.distance == pytest.approx(d0 * cam.zoom_step**2)
    after_img = frame(player, 30)  # smoothing: half a second of frames
    assert not np.allclose(cam.view(), view0)
    assert np.abs(after_img - before_img).max(axis=2).mean() > 5
    player.dispatch(Event(0, "drag", dx=-60.0, dy=0.0))
    player.dispatch(Event(0, "scroll", dy=-2.0))
    cam.snap()


def test_shadow_darkens_the_ground_under_a_flake(player):
    scene, rc = player.scene, player.rc
    # Flake 0: centre (0, 3, 0). Its shadow on the plane y = 0 lies along -sun: p - l * (p_y / l_y).
    l = rc.light.direction
    centre = np.array([0.0, 3.0, 0.0])
    ground = centre - l * (centre[1] / l[1])
    px = pixel_of(player, ground)
    lit_with_shadows = patch(frame(player, 2), px).mean()
    scene.schedule.toggle("shadow")
    try:
        without_shadows = patch(frame(player), px).mean()
    finally:
        scene.schedule.toggle("shadow")
    assert lit_with_shadows < without_shadows - 25


def test_render_settings_set_while_the_scene_runs_are_drawn_in_both_passes(player):
    """A flake colour set on the running render system is drawn at once (it was copied once, at setup),
    and so is a radius scale in the shadow pass too (the shadow kept the scale of setup: small flakes
    cast full-size shadows)."""
    scene, rc = player.scene, player.rc
    render = scene.schedule.by_name["render"].system
    l = rc.light.direction
    centre = np.array([0.0, 3.0, 0.0])
    shadow_px = pixel_of(player, centre - l * (centre[1] / l[1]))
    flake_px = pixel_of(player, centre)
    before_flake, before_shadow = patch(frame(player, 2), flake_px), patch(frame(player), shadow_px).mean()
    try:
        render.flake_color = (1.0, 0.0, 0.0)
        red = patch(frame(player), flake_px)
        render.flake_color = None
        render.radius_scale = 0.3
        small_shadow = patch(frame(player), shadow_px).mean()
    finally:
        render.flake_color, render.radius_scale = None, 1.0
    assert red[0] > red[1] + 60 and red[0] > red[2] + 60, (before_flake, red)  # now red, was white
    assert small_shadow > before_shadow + 20, (before_shadow, small_shadow)  # a smaller shadow: more light there


def test_h_shows_the_help_with_the_hud_switched_off_too(player):
    """The HUD draws the help: with the HUD switched off, H switches it on to show the help (H did
    nothing there)."""
    sched, rc = player.scene.schedule, player.rc
    was = sched.is_enabled("hud")
    sched.set_enabled("hud", False)
    try:
        assert player.press("H") == "help"
        assert rc.show_help and sched.is_enabled("hud")
        frame(player)
        player.press("H")
        assert not rc.show_help and sched.is_enabled("hud")  # (hiding the help leaves the HUD as it is)
    finally:
        rc.show_help = False
        sched.set_enabled("hud", was)


def test_the_hud_and_the_help_fit_a_small_window(player):
    """At 320 x 180 the HUD's lines (the frame timings are long) and the help both fit the window's width,
    and the help its height: the type shrinks (the HUD's lines ran off the right edge)."""
    sched, rc = player.scene.schedule, player.rc
    was = sched.is_enabled("hud")
    sched.set_enabled("hud", True)
    rc.show_help = True
    rc.force_hud = True
    try:
        frame(player, 2)
        ui = rc.resource("hud-ui", lambda: None)
        w, h = rc.size
        assert ui.label.content_width + 18 <= w and ui.help.content_width + 24 <= w
        assert ui.help.content_height + 14 <= h
    finally:
        rc.show_help = False
        sched.set_enabled("hud", was)


def test_reset_restarts_the_scene_and_keeps_switches(player):
    scene = player.scene
    frame(player, 10)
    player.dispatch(_key("F3"))
    assert scene.time > 0
    player.dispatch(_key("R"))
    scene = player.scene
    assert scene.time == 0 and scene.steps == 0
    assert scene.schedule.by_name["debug_grid"].enabled
    assert scene.resources["render"] is player.rc
    img = frame(player, 2)
    assert img.std() > 10
    player.dispatch(_key("F3"))


def test_hot_switching_a_physics_system_keeps_the_state(player):
    scene = player.scene
    frame(player, 2)
    block = scene.blocks()[0]
    x1 = block.position[1].copy()
    scene.schedule.toggle("integrate")  # flake 1 moves at 1 m/s in x; without integrate it stops
    frame(player, 6)
    assert np.array_equal(block.position[1], x1)
    scene.schedule.toggle("integrate")
    t0 = scene.time
    frame(player, 6)
    assert block.position[1, 0] == pytest.approx(x1[0] + 1.0 * (scene.time - t0))


def test_every_overlay_draws_or_skips_cleanly(player):
    sched = player.scene.schedule
    overlays = [e.name for e in sched.entries if "debug" in e.sets]
    assert len(overlays) == 8
    for name in overlays:
        sched.set_enabled(name, True)
    try:
        img = frame(player, 2)
    finally:
        for name in overlays:
            sched.set_enabled(name, False)
    assert img.std() > 10
    ran = {e.name for e in sched.entries if e.ran_last}
    assert {"debug_bounds", "debug_grid", "debug_heightmap", "debug_velocity", "debug_contacts"} <= ran
    assert "debug_sleep" not in ran  # nothing sleeps: no work, skipped


def test_hud_draws_text_in_the_top_left(player):
    sched = player.scene.schedule
    plain = frame(player, 2)
    sched.set_enabled("hud", True)
    player.rc.force_hud = True
    try:
        img = frame(player)
    finally:
        sched.set_enabled("hud", False)
        player.rc.force_hud = False
    corner = np.abs(img[:40, :120] - plain[:40, :120]).max(axis=2)
    assert (corner > 40).sum() > 100


def test_screenshot_is_written_atomically(player, tmp_path):
    mpl_image = pytest.importorskip("matplotlib.image")
    frame(player)
    player.frame(1 / 60)
    path = player.screenshot(tmp_path / "shot.png")
    img = mpl_image.imread(path)
    assert img.shape == (180, 320, 3)
    assert [p.name for p in tmp_path.iterdir()] == ["shot.png"]
    player.window.flip()


def _key(name):
    from engine.player import Event

    return Event(0, "key", key=name)


def test_render_only_followers_multiply_the_drawn_flakes(player):
    interp = player.scene.schedule.by_name["interpolate"].system
    frame(player)
    assert player.rc.instance_count == player.rc.particle_count == 2
    interp.followers = 3
    try:
        img = frame(player)
        assert player.rc.instance_count == 8 and player.rc.particle_count == 2
        assert img.std() > 10
    finally:
        interp.followers = 0


def test_a_slow_simulation_is_clamped_and_the_hud_shows_the_slowdown(player, monkeypatch):
    import time

    from systems.hud import hud_lines

    scene = player.scene
    real_step = scene.step

    def slow_step(n=1):  # every step takes at least 30 ms of wall time; dt is 10 ms
        time.sleep(0.03 * n)
        real_step(n)

    monkeypatch.setattr(scene, "step", slow_step)
    scene.clock.start()
    wall0, sim0 = scene.clock.wall_time, scene.clock.sim_time
    for _ in range(6):
        time.sleep(0.012)  # a display's frame interval passes
        player.frame()  # real time, as in the window
        player.window.flip()
    assert scene.clock.max_steps == 1  # at most one 30 ms step fits the 40 ms budget of a frame
    slowdown = (scene.clock.sim_time - sim0) / (scene.clock.wall_time - wall0)
    assert slowdown < 0.5  # 10 ms of simulation per >= 30 ms of wall time
    assert any("slowdown x" in line for line in hud_lines(scene, player.rc))
    scene.clock.max_steps = 5


def test_sleeping_particles_are_tinted_blue(player):
    scene = player.scene
    block = scene.blocks()[0]
    c, r = pixel_of(player, block.position[0])
    window = (slice(r - 4, r + 5), slice(c - 4, c + 5))
    awake = frame(player)[window].reshape(-1, 3).mean(axis=0)
    block.asleep[0] = True
    scene.schedule.set_enabled("debug_sleep", True)
    try:
        img = frame(player)
        assert scene.schedule.by_name["debug_sleep"].ran_last
    finally:
        scene.schedule.set_enabled("debug_sleep", False)
        block.asleep[0] = False
    tinted = img[window].reshape(-1, 3).mean(axis=0)
    # Blue gains on red: (b - r) grows by a clear margin where the sleeping flake is drawn.
    assert (tinted[2] - tinted[0]) > (awake[2] - awake[0]) + 25


def test_a_flake_under_another_along_the_sun_is_shadowed(player):
    scene, rc = player.scene, player.rc
    block = scene.blocks()[0]
    saved = block.position[:2].copy(), block.prev_position[:2].copy()
    l = rc.light.direction
    # Flake 1 (r = 0.6) 2.4 m straight down-sun of flake 0 (r = 1): flake 0 stands between it and the sun.
    block.position[1] = block.prev_position[1] = block.position[0] - 2.4 * l
    pole = block.position[1] + 0.6 * l  # flake 1's sun-facing point
    player.dispatch(_key("SPACE"))
    try:
        shadowed = patch(frame(player, 2), pixel_of(player, pole), 1).mean()
        scene.schedule.toggle("shadow")
        lit = patch(frame(player), pixel_of(player, pole), 1).mean()
        scene.schedule.toggle("shadow")
    finally:
        player.dispatch(_key("SPACE"))
        block.position[:2], block.prev_position[:2] = saved
    assert shadowed < lit - 15


def test_new_terrain_heights_are_drawn(player):
    """Heights are read-only; assigning new ones is how a terrain changes, and the renderer then
    uploads the new mesh (its box moves with it) instead of drawing the old one."""
    from components.terrain import Terrain

    terrain = player.scene.component("ground", Terrain)
    old = terrain.heights
    frame(player)
    top = player.rc.terrain_box[1][1]
    schedule = player.scene.schedule
    entry = schedule.by_name["debug_heightmap"]
    was = (entry.enabled, dict(schedule.set_enabled_flags))
    schedule.set_enabled("debug_heightmap", True)  # the F4 overlay (heightmap points) must follow too
    for name in entry.sets:
        schedule.set_enabled(name, True)
    overlay = entry.system
    try:
        terrain.heights = old + 3.0
        frame(player)
        assert player.rc.terrain_box[1][1] == pytest.approx(top + 3.0)
        assert overlay.__dict__["heightmap-0"][1] is terrain.heights  # its points were uploaded anew
    finally:
        terrain.heights = old
        entry.enabled = was[0]
        schedule.set_enabled_flags.update(was[1])
    frame(player)
    assert player.rc.terrain_box[1][1] == pytest.approx(top)


def test_sleeping_mesh_flakes_are_tinted_blue_as_meshes(tmp_path):
    """With a flake mesh the sleeping flake is tinted as that mesh, turned as the renderer turns it:
    blue gains on red over the flake, and the tinted pixels are the flake's own (a sphere drawn over
    a mesh flake covered pixels the flake leaves free: that is what F7 drew before)."""
    from engine.data import data_root
    from engine.player import Player

    mesh = data_root() / "resources" / "flake.obj"
    text = SCENE.replace("[systems.integrate]", f'[systems.integrate]\n[systems.render]\nflake_mesh = "{mesh}"')
    text = text.replace("[systems.hud]", "[systems.debug_sleep]\nenabled = false\n[systems.hud]")
    text = text.replace("radius = [1.0, 0.6]", "radius = [2.0, 0.6]")
    path = tmp_path / "mesh_sleep.toml"
    path.write_text(text)
    p = Player(path, headless=True)
    try:
        block = p.scene.blocks()[0]
        awake = frame(p, 2)
        block.asleep[0] = True
        p.scene.schedule.set_enabled("debug_sleep", True)
        tinted = frame(p)
        assert p.scene.schedule.by_name["debug_sleep"].ran_last
        changed = np.abs(tinted - awake).max(axis=2) > 8
        bluer = (tinted[..., 2] - tinted[..., 0]) > (awake[..., 2] - awake[..., 0]) + 25
        assert bluer.sum() > 40
        # the flake's own pixels: where it differs from the background (the frame without it)
        block.position[0] = [50.0, 3.0, 50.0]
        block.prev_position[0] = block.position[0]
        block.asleep[0] = False
        empty = frame(p)
        flake = np.abs(awake - empty).max(axis=2) > 8
        near = flake.copy()  # the flake's pixels and two around them (the tint is drawn 6 % larger)
        for axis in (0, 1):
            for shift in (-2, -1, 1, 2):
                near |= np.roll(flake, shift, axis=axis)
        assert (changed & ~near).sum() <= 0.05 * changed.sum(), ((changed & ~near).sum(), changed.sum())
    finally:
        p.close()


def test_mesh_flakes_keep_their_orientation_when_rows_move(tmp_path):
    """Each mesh flake turns by a rotation hashed from its particle id, not from its row: swapping the
    two particles' rows (as a kill or the broadphase's re-sort moves rows) leaves the picture as it was.
    (The two flakes have the same radius, so only their orientations could tell them apart.)"""
    from engine.data import data_root
    from engine.player import Player

    mesh = data_root() / "resources" / "flake.obj"
    text = SCENE.replace("[systems.integrate]", f'[systems.integrate]\n[systems.render]\nflake_mesh = "{mesh}"')
    text = text.replace("radius = [1.0, 0.6]", "radius = 1.2").replace("[1.0, 0.0, 0.0]]", "[0.0, 0.0, 0.0]]")
    path = tmp_path / "mesh.toml"
    path.write_text(text)
    p = Player(path, headless=True)
    try:
        before = frame(p, 2)
        block = p.scene.blocks()[0]
        block.reorder(np.array([1, 0]))
        after = frame(p)
        assert np.abs(after - before).max() <= 1.0  # the same picture
        # ...while swapping only the positions (each flake keeping its id) does change it
        block.position[:2] = block.position[[1, 0]]
        block.prev_position[:2] = block.position[:2]
        swapped = frame(p)
        assert (np.abs(swapped - before).max(axis=2) > 8).sum() > 40
        # a reset loads the mesh file again: the GPU mesh made for it is reused, not made anew each time
        meshes = [k for k in p.rc._cache if k.startswith("flake-mesh-")]
        for _ in range(3):
            p.dispatch(_key("R"))
            frame(p)
        assert [k for k in p.rc._cache if k.startswith("flake-mesh-")] == meshes and len(meshes) == 1
    finally:
        p.close()


def test_the_fps_counts_whole_frames_from_the_first(tmp_path):
    """Frames 50 ms apart run at most at 20 fps: the first frame's gap (the set-up since the player
    began, often a fraction of a millisecond) must not seed the average with thousands."""
    import time

    from engine.player import Player

    path = tmp_path / "fps.toml"
    path.write_text(SCENE)
    p = Player(path, headless=True)
    try:
        p.frame()  # (its gap: the set-up since the player began)
        for _ in range(2):
            p._last = time.perf_counter() - 0.05  # the frame before began 50 ms ago (no waiting on the clock)
            p.frame()
        assert 0.0 < p.rc.fps <= 20.0
    finally:
        p.close()


def test_the_world_grid_shows_over_a_terrain_that_rises_from_its_lowest_corner(tmp_path):
    """F3 on an incline (24 m falling 14 m across): the grid lies at the lowest point of the scene,
    which the terrain stands above almost everywhere; it is drawn through it, so it changes the
    picture across the terrain, not only at its low edge."""
    from engine.player import Player

    path = tmp_path / "incline.toml"
    path.write_text(SCENE.replace('function = "flat"', 'function = "incline"\nangle = 30.0'))
    p = Player(path, headless=True)
    try:
        p.dispatch(_key("SPACE"))
        before = frame(p, 2)
        p.dispatch(_key("F3"))
        after = frame(p)
    finally:
        p.close()
    changed = np.abs(after.astype(int) - before.astype(int)).max(axis=2) > 8
    h = changed.shape[0]
    assert changed[: h // 2].sum() > 200 and changed[h // 2 :].sum() > 200, (changed[: h // 2].sum(),
                                                                              changed[h // 2 :].sum())


def test_an_f_key_switches_its_overlay_under_the_scenes_own_name(tmp_path):
    """[systems.bb] system = "debug_bounds": the player adds no second one, and F1 switches bb."""
    from engine.player import Player

    path = tmp_path / "bb.toml"
    path.write_text(SCENE.replace("[systems.integrate]", '[systems.integrate]\n[systems.bb]\nsystem = "debug_bounds"\n'
                                                         "enabled = false"))
    p = Player(path, headless=True)
    try:
        sched = p.scene.schedule
        assert "debug_bounds" not in sched.by_name and not sched.by_name["bb"].enabled
        p.dispatch(_key("F1"))
        assert sched.by_name["bb"].enabled
    finally:
        p.close()


def test_overlays_follow_the_live_particles_while_interpolate_is_off(tmp_path):
    """Interpolate switched off keeps an older frame's instances; a particle killed since must not break
    F6 (velocities) or F7 (sleepers): they draw the live rows, one per particle."""
    from engine.player import Player
    from systems.debug_overlay import drawn_flakes

    path = tmp_path / "off.toml"
    path.write_text(SCENE.replace("[systems.hud]", "[systems.debug_sleep]\nenabled = false\n[systems.hud]"))
    p = Player(path, headless=True)
    try:
        sched = p.scene.schedule
        frame(p)
        sched.set_enabled("interpolate", False)
        block = p.scene.blocks()[-1]
        block.kill(np.array([True, False]))
        block.asleep[:1] = True
        sched.set_enabled("debug_velocity", True)
        sched.set_enabled("debug_sleep", True)
        frame(p)
        assert {"debug_velocity", "debug_sleep"} <= {e.name for e in sched.entries if e.ran_last}
        rows = drawn_flakes(p.scene, p.rc)
        assert rows.shape == (1, 4)  # the survivor, where it is now
        np.testing.assert_allclose(rows[0], [*block.live("position")[0], 0.6], rtol=1e-6)
    finally:
        p.close()


def test_overlays_follow_moved_rows_of_the_same_count_while_interpolate_is_off(tmp_path):
    """The same count of particles, rows moved (a re-sort) and positions changed since the last
    interpolated frame: the overlays draw each live row where it is now, not an older frame's row
    (the check was the count alone)."""
    from engine.player import Player
    from systems.debug_overlay import drawn_flakes

    path = tmp_path / "moved.toml"
    path.write_text(SCENE)
    p = Player(path, headless=True)
    try:
        frame(p)  # (interpolate on: the overlays draw this frame's interpolated flakes)
        n = p.rc.particle_count
        np.testing.assert_array_equal(drawn_flakes(p.scene, p.rc), p.rc.instances[:n] + np.array([*p.rc.origin, 0.0]))
        p.scene.schedule.set_enabled("interpolate", False)
        frame(p)
        for b in p.scene.blocks():
            b.position[: b.count] += [1.0, 2.0, 3.0]  # (as a move would, without the interpolate system)
        rows = drawn_flakes(p.scene, p.rc)
        np.testing.assert_array_equal(rows[:, :3], np.concatenate([b.live("position") for b in p.scene.blocks()]))
        np.testing.assert_array_equal(rows[:, 3], np.concatenate([b.live("radius") for b in p.scene.blocks()]))
    finally:
        p.close()


#: The far-origin scene: a terrain, flakes resting and sliding on it (one asleep), an emitter still
#: releasing, all moved by ``{d}``.
FAR_SCENE = """
[scene]
name = "far"
dt = 0.01
[systems.emitter]
[systems.gravity]
[systems.integrate]
[systems.broadphase]
[systems.terrain]
outside = "ignore"
[systems.shadow]
size = 512
[systems.hud]
enabled = false
[systems.debug_velocity]
enabled = false
scale = 1.0
[view]
target = {target}
distance = 16.0
yaw = 20.0
pitch = 40.0
sun = [0.3, 0.8, 0.2]
width = 320
height = 180
[[entities]]
name = "ground"
[entities.terrain]
function = "flat"
size = [24.0, 24.0]
cell = 1.0
offset = {offset}
[[entities]]
name = "flakes"
[entities.particles]
position = {flakes}
velocity = [[0.0, 0.0, 0.0], [3.0, 0.0, 2.0], [-2.0, 0.0, 3.0]]
radius = [1.0, 0.6, 0.6]
friction = 0.0
[[entities]]
name = "snow"
[entities.emitter]
count = 40
rate = 100.0
box = {{ min = {lo}, max = {hi} }}
velocity = [0.0, -2.0, 4.0]
radius = 0.2
"""


@pytest.mark.parametrize("axis", [1, 2])
def test_a_scene_far_from_the_world_origin_draws_as_it_does_at_the_origin(tmp_path, axis):
    """A georeferenced DEM lies millions of metres out (a UTM northing of 5.2e6 m, anchor = "file"), or a
    scene's offset lifts it: float32 vertices there are 0.5 m apart, which tore the terrain, its
    shadows and the overlays apart (or hid them). Relative to the render origin the same scene, moved
    by 5.2 million metres (south, or up), must give the same picture (translation invariance): the
    scene itself, and each overlay but the world grid (its axes are the world's x = 0 and z = 0, off
    the picture far away) where it draws: its own pixels, those it changes from the scene without it."""
    from components.particles import ParticleBlock
    from engine.player import Player

    def scene(d):
        def at(*p):
            return str([float(a + b) for a, b in zip(p, d, strict=True)])
        return FAR_SCENE.format(target=at(0, 0, 0), offset=at(0, 0, 0), lo=at(-2, 4, -2), hi=at(2, 6, 2), d=d,
                                flakes=f"[{at(0, 1, 0)}, {at(4, 0.6, -3)}, {at(-3, 0.6, 2)}]")

    shift = [0.0, 0.0, 0.0]
    shift[axis] = 5_200_000.0 * (1 if axis == 1 else -1)
    shots = {}
    for name, text in (("near", scene([0.0, 0.0, 0.0])), ("far", scene(shift))):
        path = tmp_path / f"{name}.toml"
        path.write_text(text)
        p = Player(path, headless=True)
        try:
            frame(p, 4)  # flakes sliding, contacts with the ground, particles emitted
            p.scene.component("flakes", ParticleBlock).asleep[0] = True  # a sleeper for F7
            p.scene.clock.paused = True  # the same state for every picture below
            sched = p.scene.schedule
            overlays = [e.name for e in sched.entries if "debug" in e.sets and e.name != "debug_grid"]
            shots[name, None] = frame(p)
            for overlay in overlays:
                sched.set_enabled(overlay, True)
                shots[name, overlay] = frame(p)
                assert sched.by_name[overlay].ran_last, overlay
                sched.set_enabled(overlay, False)
        finally:
            p.close()
    near = shots["near", None]
    assert near.std() > 10
    assert (np.abs(near - shots["far", None]).max(axis=2) > 8).mean() < 0.002  # the scene itself
    for overlay in overlays:
        own = np.abs(shots["near", overlay] - near).max(axis=2) > 8  # the overlay's pixels
        assert own.sum() > 20, overlay
        differ = (np.abs(shots["near", overlay] - shots["far", overlay]).max(axis=2) > 8)[own].mean()
        assert differ < 0.1, f"{overlay}: {differ:.0%} of its pixels differ"


def test_the_followers_of_a_sleeping_flake_are_tinted_with_it(tmp_path):
    """F7 tints every flake drawn for a sleeper: its own and its render-only followers (the
    interpolate system's followers = 6). Most of the sleeper's footprint (where the frame is brighter
    than one with the particle moved away, followers and all: about two thirds turn bluer, the rest
    lit edges and pixels the tint's blend leaves close) turns bluer; with the followers left white,
    a fifth did."""
    from engine.player import Player

    followers = "[systems.integrate]\n[systems.interpolate]\nfollowers = 6\njitter = 2.5"
    text = SCENE.replace("[systems.integrate]", followers)
    text = text.replace("[systems.hud]", "[systems.debug_sleep]\nenabled = false\n[systems.hud]")
    path = tmp_path / "followers_sleep.toml"
    path.write_text(text)
    p = Player(path, headless=True)
    try:
        block = p.scene.blocks()[0]
        p.scene.schedule.set_enabled("debug_sleep", True)
        awake = frame(p, 2)
        block.asleep[0] = True
        tinted = frame(p)
        assert p.scene.schedule.by_name["debug_sleep"].ran_last
        block.position[0] = [50.0, 3.0, 50.0]
        block.prev_position[0] = block.position[0]
        block.asleep[0] = False
        empty = frame(p)
    finally:
        p.close()
    # (brighter: the white flakes over the ground; where the frame is darker, that is their shadow)
    footprint = (awake - empty).mean(axis=2) > 8
    bluer = (tinted[..., 2] - tinted[..., 0]) > (awake[..., 2] - awake[..., 0]) + 25
    assert footprint.sum() > 200
    assert (bluer & footprint).sum() > 0.5 * footprint.sum()
