"""``lawine play`` as a user runs it: headless screenshots, the no-display path, and bad input."""

import os

import numpy as np
import pytest
from conftest import ROOT, SCENES, run_lawine

from engine.data import default_scene


def _scene_to_play():
    scene = default_scene()
    return scene if scene.exists() else SCENES / "freefall.toml"


def _no_display_env():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "PYGLET_HEADLESS")}
    env["DISPLAY"] = ""
    return env


def _read_png(path):
    mpl_image = pytest.importorskip("matplotlib.image")
    return (mpl_image.imread(path)[..., :3] * 255).astype(np.float64)


def test_headless_screenshot_of_the_default_scene(tmp_path):
    shot = tmp_path / "out.png"
    r = run_lawine(
        "play", str(_scene_to_play()), "--headless", "--frames", "4", "--size", "320x180", "--samples", "4",
        "--screenshot", str(shot), "--keys", "F3@1,H@2",
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == str(shot)
    img = _read_png(shot)
    assert img.shape == (180, 320, 3) and img.std() > 5


def test_without_a_display_play_says_so_in_one_line_and_writes_a_png(tmp_path):
    r = run_lawine("play", str(_scene_to_play()), "--frames", "2", "--size", "160x90", cwd=tmp_path,
                   env=_no_display_env())
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert "no display" in lines[0] and "headless" in lines[0]
    path = lines[-1]
    assert path.endswith(".png") and os.path.isfile(path)
    assert os.path.dirname(path) == str(tmp_path)
    assert _read_png(path).shape == (90, 160, 3)


def test_bad_play_arguments_are_one_line_errors(tmp_path):
    r = run_lawine("play", str(tmp_path / "missing.toml"), "--headless", "--frames", "1")
    assert r.returncode == 2 and "missing.toml" in r.stderr and "Traceback" not in r.stderr
    r = run_lawine("play", str(SCENES / "freefall.toml"), "--headless", "--keys", "F1@x")
    assert r.returncode == 2 and "--keys" in r.stderr and "Traceback" not in r.stderr
    r = run_lawine("play", str(SCENES / "freefall.toml"), "--headless", "--size", "big")
    assert r.returncode == 2 and "--size" in r.stderr
    # a screenshot that cannot be written is refused before the first frame, naming the flag
    (tmp_path / "afile").write_text("")
    for shot, why in ((tmp_path / "afile" / "x.png", "exists and is not a folder"), (tmp_path, "is a folder"),
                      (tmp_path / ("y" * 300 + ".png"), "File name too long")):
        r = run_lawine("play", str(SCENES / "freefall.toml"), "--headless", "--frames", "1", "--screenshot", str(shot))
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        (line,) = r.stderr.strip().splitlines()
        assert line.startswith("lawine: error: --screenshot ") and why in line, line


def test_without_a_display_bad_input_is_refused_before_any_png_is_promised(tmp_path):
    # the no-display line names a PNG: it comes only once the scene, the flags and the path are good
    for args, expected in (((str(tmp_path / "missing.toml"),), "missing.toml: scene file not found"),
                           ((str(SCENES / "freefall.toml"), "--keys", "F1@500", "--frames", "2"),
                            "--keys: an event at frame 500 comes after the last frame (1)"),
                           ((str(SCENES / "freefall.toml"), "--frames", "100000000"),
                            "--frames must be >= 1 and <= 100000")):
        r = run_lawine("play", *args, cwd=tmp_path, env=_no_display_env())
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert r.stdout == "" and expected in r.stderr, (r.stdout, r.stderr)
        assert not list(tmp_path.iterdir())


def test_a_bad_flag_value_is_one_error_line(tmp_path):
    r = run_lawine("play", "--frames", "abc")
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.splitlines() == ["lawine: error: lawine play: argument --frames: invalid int value: 'abc' "
                                     "(see lawine play --help)"]


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (("--keys", "F1@5", "--frames", "5"), "--keys: an event at frame 5 comes after the last frame (4)"),
        (("--keys", "F1@1,NOSUCH@900", "--frames", "2"), "--keys: 'NOSUCH' is not a key name"),
        (("--screenshot", "shot.jpg", "--frames", "1"), "the screenshot is a PNG image: name it .png"),
    ],
)
def test_play_refuses_events_it_would_never_send_and_non_png_screenshots(tmp_path, args, expected):
    args = tuple(str(tmp_path / a) if a.endswith(".jpg") else a for a in args)
    r = run_lawine("play", str(SCENES / "freefall.toml"), "--headless", "--size", "32x32", *args)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert expected in line, line
    assert not list(tmp_path.iterdir())  # nothing written


def test_a_particle_far_beyond_float32_is_drawn_nowhere_without_warnings(tmp_path):
    """A particle 1e300 m away (finite; a scene file may not place it there, but a plugin may move it
    there) must not turn the camera, the shadow camera or an overlay's float32 vertices into NaN or
    numpy warnings; the view limits are checked."""
    scene = tmp_path / "far.toml"
    scene.write_text("[systems.gravity]\n[systems.integrate]\n[systems.broadphase]\n[systems.narrowphase]\n"
                     "[systems.sleep]\n[systems.far]\nsystem = 'probes:Teleport'\n[[entities]]\nname = 'p'\n"
                     "particles = { position = [[1e9, 0.0, 0.0], [0.0, 0.0, 0.0], [1e8, 1e8, 0.0]], "
                     "velocity = [[1.0, 0.0, 0.0]] }\n")
    keys = ",".join(f"F{k}@1" for k in range(1, 9)) + ",H@1"
    r = run_lawine("play", str(scene), "--headless", "--frames", "3", "--size", "64x48", "--keys", keys,
                   "--screenshot", str(tmp_path / "far.png"),
                   env={"PYTHONWARNINGS": "error", "PYTHONPATH": str(ROOT / "tests")})
    assert r.returncode == 0 and "Warning" not in r.stderr, r.stderr
    for bad, key in (("distance = 1e-300", "view.distance"), ("target = [1e300, 0.0, 0.0]", "view.target")):
        scene.write_text(f"[view]\n{bad}\n")
        r = run_lawine("play", str(scene), "--headless", "--frames", "1")
        assert r.returncode == 2 and f"{key}: expected" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_broken_and_missing_shader_files_name_the_file(tmp_path):
    import pyglet

    pyglet.options["headless"] = True
    from engine.gl.context import open_window
    from engine.gl.shader import Program, ShaderError

    window = open_window(16, 16, headless=True)
    try:
        with pytest.raises(ShaderError, match=r"nothere\.vert"):
            Program(tmp_path / "nothere.vert", tmp_path / "nothere.frag")
        bad = tmp_path / "bad.frag"
        bad.write_text("#version 330 core\nout vec4 f;\nvoid main() { f = vec4(1.0) + ; }\n")
        good = ROOT / "engine" / "gl" / "shaders" / "depth.vert"
        with pytest.raises(ShaderError, match=r"bad\.frag.*does not compile"):
            Program(good, bad)
    finally:
        window.close()


def test_old_gl_versions_are_refused_naming_the_version():
    from engine.gl.context import GLContextError, require_version

    with pytest.raises(GLContextError, match=r"3\.3 or newer.*found 3\.1"):
        require_version((3, 1), "Some Old GPU")
    require_version((4, 5))


MESH_SCENE = """
[scene]
name = "mesh-flakes"
[systems.integrate]
[systems.render]
flake_mesh = "{obj}"
[view]
target = [0.0, 1.5, 0.0]
distance = 9.0
[[entities]]
name = "ground"
[entities.terrain]
function = "flat"
size = [12.0, 12.0]
cell = 1.0
[[entities]]
name = "flakes"
[entities.particles]
position = [[0.0, 2.0, 0.0], [1.5, 1.2, -1.0]]
radius = 0.8
"""


def test_flakes_drawn_as_an_obj_mesh(tmp_path):
    scene = tmp_path / "mesh.toml"
    scene.write_text(MESH_SCENE.format(obj=ROOT / "resources" / "flake.obj"))
    shots = []
    for name, text in (("mesh", scene.read_text()), ("spheres", scene.read_text().replace("flake_mesh", "#"))):
        path = tmp_path / f"{name}.toml"
        path.write_text(text)
        shot = tmp_path / f"{name}.png"
        r = run_lawine("play", str(path), "--headless", "--frames", "2", "--size", "160x90", "--screenshot", str(shot))
        assert r.returncode == 0, r.stderr
        shots.append(_read_png(shot))
    assert np.abs(shots[0] - shots[1]).max(axis=2).sum() > 0  # a flake mesh is not a sphere


def test_a_real_window_under_xvfb_runs_frames_and_closes_on_escape(tmp_path):
    import shutil
    import subprocess
    import sys

    if shutil.which("xvfb-run") is None:
        pytest.skip("xvfb-run is not installed (Debian package xvfb)")
    script = tmp_path / "win.py"
    script.write_text(
        "import pyglet\n"
        "from engine.player import Player\n"
        "from pyglet.window import key\n"
        f"p = Player({str(SCENES / 'freefall.toml')!r}, size=(160, 90))\n"
        "def check(dt):\n"
        "    if p.rc.frames >= 10:\n"
        "        pyglet.clock.unschedule(check)\n"
        "        print('frames', p.rc.frames, 'steps', p.scene.steps)\n"
        "        p.window.dispatch_event('on_key_press', key.ESCAPE, 0)\n"
        "pyglet.clock.schedule_interval(check, 0.02)\n"
        "p.run_window()\n"
        "print('running', p.running)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "PYGLET_HEADLESS"}
    r = subprocess.run(["xvfb-run", "-a", sys.executable, str(script)], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    frames = int(r.stdout.split("frames")[1].split()[0])
    assert frames >= 10 and "running False" in r.stdout


def test_no_display_and_no_egl_says_what_to_install(tmp_path):
    # An unloadable libEGL first on the library path stands in for a machine without Mesa's EGL.
    fake = tmp_path / "lib"
    fake.mkdir()
    for name in ("libEGL.so", "libEGL.so.1"):
        (fake / name).write_bytes(b"")
    env = _no_display_env()
    env["LD_LIBRARY_PATH"] = str(fake)
    r = run_lawine("play", str(SCENES / "freefall.toml"), "--frames", "1", cwd=tmp_path, env=env)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    errors = [line for line in r.stderr.splitlines() if line.startswith("lawine: error:")]
    assert len(errors) == 1 and "libegl1" in errors[0] and "libegl-mesa0" in errors[0]


def test_escape_in_the_events_still_writes_the_screenshot_it_prints(tmp_path):
    shot = tmp_path / "esc.png"
    r = run_lawine("play", str(SCENES / "bounce.toml"), "--headless", "--frames", "30", "--size", "96x64",
                   "--screenshot", str(shot), "--keys", "Escape@3")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == str(shot) and shot.is_file()
    assert _read_png(shot).shape == (64, 96, 3)


@pytest.mark.parametrize(("probe", "said"), [
    ("RaisesAt", "systems.boom: failed while running"),
    # without a guard in the scene play checks the state after each frame's steps, as lawine run does
    # between steps (it played on with NaN: the HUD said "nan J", the exit status was 0)
    ("WritesNaN", "non-finite state: 2 of 2 particles have NaN or inf"),
])
def test_a_system_failing_while_playing_names_the_scene_file(tmp_path, probe, said):
    scene = tmp_path / "fails.toml"
    scene.write_text(f"""
[scene]
dt = 0.01
[systems.gravity]
[systems.integrate]
[systems.boom]
system = "probes:{probe}"
at = 2
[[entities]]
name = "flakes"
particles = {{ position = [[0.0, 1.0, 0.0], [1.0, 1.0, 0.0]] }}
""")
    shot = tmp_path / "never.png"
    r = run_lawine("play", str(scene), "--headless", "--frames", "10", "--size", "64x48", "--screenshot", str(shot),
                   env={"PYTHONPATH": str(ROOT / "tests")})
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith(f"lawine: error: {scene}: {said}")
    assert not shot.exists()


@pytest.mark.parametrize(("plugin", "said"), [("RaisesOnReset", "reset failed: RuntimeError: reset broke"),
                                              ("RaisesOnClose", "close failed: RuntimeError: close broke")])
@pytest.mark.parametrize("command", ["play", "run"])
def test_a_plugin_that_raises_in_reset_or_close_is_one_error_line(tmp_path, plugin, said, command):
    scene = tmp_path / "s.toml"
    scene.write_text(f'[systems.integrate]\n[systems.w]\nsystem = "probes:{plugin}"\n[[entities]]\nname = "p"\n'
                     'particles = { position = [[0.0, 0.0, 0.0]] }\n')
    if command == "play":
        args = ("play", str(scene), "--headless", "--frames", "5", "--size", "64x48", "--keys", "R@2",
                "--screenshot", str(tmp_path / "s.png"))
    else:
        if plugin == "RaisesOnReset":
            return  # (lawine run never resets)
        args = ("run", str(scene), "--steps", "3", "--quiet")
    r = run_lawine(*args, env={"PYTHONPATH": str(ROOT / "tests")})
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith(f"lawine: error: {scene}: systems.w: {said} ("), r.stderr  # (then where it was raised)


@pytest.mark.skipif(not os.path.isdir("/sys/kernel"), reason="needs Linux's /sys, a folder no one can write files in")
def test_a_screenshot_folder_that_refuses_files_is_refused_before_the_first_frame():
    # (os.access says yes to root even there: the check makes a file, as the write will)
    r = run_lawine("play", str(SCENES / "freefall.toml"), "--headless", "--frames", "2", "--size", "64x48",
                   "--screenshot", "/sys/x.png")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip() == "lawine: error: --screenshot /sys/x.png: cannot write: Permission denied"


def test_a_paused_scene_draws_the_same_picture_from_its_first_frame_on(tmp_path):
    """Paused from frame 0, the first frame and the second show the same state, so they are the same
    picture: the shadow pass (which runs before the render pass) once drew frame 0's flakes at radius
    scale 1, with radius_scale = 3 set for the render pass."""
    scene = tmp_path / "scaled.toml"
    scene.write_text("""
[scene]
dt = 0.01
[systems.gravity]
[systems.integrate]
[systems.terrain]
[systems.render]
radius_scale = 3.0
[systems.hud]
enabled = false
[[entities]]
name = "ground"
terrain = { function = "flat", size = [6.0, 6.0], cell = 0.5 }
[[entities]]
name = "flakes"
particles = { position = [[0.0, 0.5, 0.0], [1.0, 0.8, 0.5], [-1.0, 0.4, -0.5]], radius = 0.1 }
""")
    shots = []
    for frames in (1, 2):
        shot = tmp_path / f"frames{frames}.png"
        r = run_lawine("play", str(scene), "--headless", "--frames", str(frames), "--size", "160x90",
                       "--keys", "Space@0", "--screenshot", str(shot))
        assert r.returncode == 0, r.stderr
        shots.append(_read_png(shot))
    assert np.abs(shots[0] - shots[1]).max() == 0.0


def test_headless_without_a_screenshot_flag_writes_the_last_frame_here_and_prints_its_path(tmp_path):
    # (it used to render its frames and write nothing at all)
    r = run_lawine("play", str(SCENES / "freefall.toml"), "--headless", "--frames", "2", "--size", "64x48",
                   cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    shot = tmp_path / "lawine-freefall.png"
    assert r.stdout.strip().splitlines() == [str(shot)]
    assert _read_png(shot).shape == (48, 64, 3)


def test_a_driver_older_than_opengl_3_3_is_said_as_such(tmp_path):
    # Mesa made to claim OpenGL 3.0: pyglet's 3.3 context is refused (it was said as missing packages)
    shot = tmp_path / "old.png"
    r = run_lawine("play", str(SCENES / "bounce.toml"), "--headless", "--frames", "2", "--size", "32x32",
                   "--screenshot", str(shot), env={"MESA_GL_VERSION_OVERRIDE": "3.0"})
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith("lawine: error: cannot create an OpenGL 3.3 context (") and "older OpenGL" in line, line
    assert not shot.exists()
