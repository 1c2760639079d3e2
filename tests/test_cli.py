"""The command line: headless runs, validation, listing, and bad input (one line, exit 2, no file)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, SCENES, run_lawine

G = -9.81


def test_run_writes_final_state_and_time_series(tmp_path):
    out = tmp_path / "results" / "freefall" / "run.npz"  # (folders made, as --maps makes its own)
    r = run_lawine("run", str(SCENES / "freefall.toml"), "--duration", "2", "--out", str(out))
    assert r.returncode == 0, r.stderr
    d = np.load(out)
    for key in ("position", "velocity", "radius", "mass", "id"):
        assert d[key].shape[0] == 3, key
    assert d["position"].shape == (3, 3)
    # first particle dropped from rest at y = 10 m: y(2 s) = 10 + g 2^2 / 2
    assert d["position"][0, 1] == pytest.approx(10 + 0.5 * G * 4, rel=1e-12)
    t, k, u = d["series_t"], d["series_kinetic"], d["series_potential"]
    assert t[0] == 0.0 and t[-1] == pytest.approx(2.0) and np.all(np.diff(t) > 0)
    # free fall conserves K + U (exact integrator: up to rounding)
    np.testing.assert_allclose(k + u, (k + u)[0], rtol=1e-12)
    # momentum changes at rate M g
    m_total = d["mass"].sum()
    np.testing.assert_allclose(np.diff(d["series_momentum"][:, 1]) / np.diff(t), m_total * G, rtol=1e-9)
    assert (d["series_count"] == 3).all()
    assert list(d["system_names"]) == ["gravity", "integrate"]
    assert d["series_system_ms"].shape == (t.size, 2)
    assert not bool(d["interrupted"])
    assert not [p for p in out.parent.iterdir() if p.name.endswith(".tmp")]


def test_validate_reports_every_problem_and_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(
        '[scene]\ndt = -1\n[systems.nope]\n'
        '[[entities]]\nname = "p"\nparticles = { position = [[0.0,0.0,0.0]], mass = -1.0 }\n'
    )
    r = run_lawine("validate", str(bad), str(SCENES / "freefall.toml"))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 3
    assert all(line.startswith(f"lawine: error: {bad}: ") for line in lines)
    assert "scenes/freefall.toml: ok" in r.stdout


def test_systems_lists_stage_and_description():
    r = run_lawine("systems")
    assert r.returncode == 0
    gravity = next(line for line in r.stdout.splitlines() if line.startswith("gravity"))
    assert "forces" in gravity and "gravitational" in gravity.lower()


BAD_INPUTS = {
    "malformed TOML": "[scene\n",
    "unknown system": "[systems.warp_drive]\n",
    "unknown component": '[[entities]]\nname = "x"\nspaceship = { a = 1 }\n',
    "unknown key": "[scene]\ncolour = 1\n",
    "wrong type": '[scene]\ndt = "small"\n',
    "negative mass": '[[entities]]\nname = "x"\nparticles = { position = [[0.0,0.0,0.0]], mass = -1.0 }\n',
    "zero radius": '[[entities]]\nname = "x"\nparticles = { position = [[0.0,0.0,0.0]], radius = 0.0 }\n',
    "zero dt": "[scene]\ndt = 0.0\n",
    "nan": "[scene]\ngravity = [0.0, nan, 0.0]\n",
    "inf": '[[entities]]\nname = "x"\nparticles = { position = [[0.0,inf,0.0]] }\n',
    "cycle": '[systems.a]\nsystem = "gravity"\nafter = ["b"]\n[systems.b]\nsystem = "gravity"\nafter = ["a"]\n',
    "plugin does not import": '[systems.x]\nsystem = "nowhere_pkg.mod:Thing"\n',
    "plugin not a system": '[systems.x]\nsystem = "json:dumps"\n',
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_one_line_exit_2_no_traceback_no_output(tmp_path, case):
    scene = tmp_path / "bad.toml"
    scene.write_text(BAD_INPUTS[case])
    out = tmp_path / "out.npz"
    r = run_lawine("run", str(scene), "--out", str(out))
    assert r.returncode == 2, (case, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"lawine: error: {scene}"), lines[0]
    assert not out.exists() and list(tmp_path.iterdir()) == [scene]


def test_missing_scene_file_and_bad_flags(tmp_path):
    r = run_lawine("run", str(tmp_path / "missing.toml"))
    assert r.returncode == 2 and r.stderr.strip() == f"lawine: error: {tmp_path / 'missing.toml'}: scene file not found"
    r = run_lawine("run", str(SCENES / "freefall.toml"), "--duration", "nan")
    assert r.returncode == 2 and "--duration" in r.stderr and "Traceback" not in r.stderr
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    r = run_lawine("run", str(SCENES / "freefall.toml"), "--out", str(blocker / "dir" / "run.npz"))
    assert r.returncode == 2 and r.stderr.strip() == (
        f"lawine: error: --out {blocker / 'dir' / 'run.npz'}: cannot write: {blocker} is not a writable folder")
    r = run_lawine("run", str(SCENES / "freefall.toml"), "--steps", "ten")
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1].startswith("lawine: error:")
    for every in ("0", "-1"):
        r = run_lawine("run", str(SCENES / "freefall.toml"), "--record-every", every)
        assert r.returncode == 2 and r.stderr.strip() == (
            f"lawine: error: --record-every: expected a number of steps from 1 to 100000000, found {every}")


def test_ctrl_c_stops_cleanly_and_still_writes(tmp_path):
    scene = tmp_path / "long.toml"
    scene.write_text("""
[scene]
dt = 0.001
duration = 100000.0
[systems.gravity]
[systems.integrate]
[[entities]]
name = "p"
particles = { position = [[0.0, 0.0, 0.0]] }
""")
    out = tmp_path / "partial.npz"
    exe = Path(sys.executable).with_name("lawine")
    proc = subprocess.Popen([str(exe), "run", str(scene), "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    started = proc.stderr.readline()  # printed once the scene is built and stepping begins
    assert "running" in started, started
    time.sleep(0.5)  # let some steps happen before the interrupt
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err
    d = np.load(out)
    assert bool(d["interrupted"]) and 0 < float(d["t"]) < 100000.0
    # what was written is consistent: the final state is the state at the last recorded time
    assert float(d["series_t"][-1]) == pytest.approx(float(d["t"]))
    assert d["position"][0, 1] == pytest.approx(0.5 * G * float(d["t"]) ** 2, rel=1e-9)


def test_an_error_mid_run_whose_results_cannot_be_written_is_still_one_line(tmp_path, monkeypatch, capsys):
    """A plugin raising mid-run and --out failing after it (a full disk): one error line that says both,
    and that the maps were written."""
    from engine.cli import main
    from engine.errors import LawineError

    def full(path, arrays, **_):
        raise LawineError(f"{path}: cannot write: No space left on device")

    monkeypatch.setattr("engine.output.write_npz", full)
    monkeypatch.syspath_prepend(str(ROOT / "tests"))
    scene = tmp_path / "fails.toml"
    scene.write_text("""
[scene]
dt = 0.01
[systems.gravity]
[systems.integrate]
[systems.boom]
system = "probes:RaisesAt"
at = 3
[[entities]]
name = "ground"
terrain = { function = "flat", size = [4.0, 4.0], cell = 1.0 }
[[entities]]
name = "flakes"
particles = { position = [[0.0, 1.0, 0.0]] }
""")
    out, maps = tmp_path / "r.npz", tmp_path / "m"
    assert main(["run", str(scene), "--steps", "10", "--quiet", "--out", str(out), "--maps", str(maps)]) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith("lawine:")]
    assert len(lines) == 1 and "failed while running" in lines[0], lines
    assert lines[0].endswith(f"(stopped at t = 0.03 s; the results so far were written: {maps}, marked failed; "
                             f"--out {out}: cannot write: No space left on device)")
    assert (maps / "runout.json").is_file() and not out.exists()


@pytest.mark.parametrize(
    ("system", "expected"),
    [
        ('system = "probes:RaisesAt"\nat = 3', r"systems.boom: failed while running: ValueError: bad plugin state ("),
        ('system = "physics.test_guard:Poison"\nat_step = 3\nrow = 1\n[systems.guard]', "non-finite"),
    ],
)
def test_an_error_mid_run_keeps_the_results_so_far(tmp_path, system, expected):
    """A plugin that raises at step 4, or NaN the guard catches there: one error line (no traceback),
    exit 2, and the run's first three steps are still written, marked failed."""
    scene = tmp_path / "fails.toml"
    scene.write_text(f"""
[scene]
dt = 0.01
[systems.gravity]
[systems.integrate]
[systems.boom]
{system}
[[entities]]
name = "flakes"
particles = {{ position = [[0.0, 1.0, 0.0], [1.0, 1.0, 0.0]] }}
""")
    out = tmp_path / "partial.npz"
    r = run_lawine("run", str(scene), "--steps", "10", "--out", str(out), "--record-every", "1",
                   env={"PYTHONPATH": str(ROOT / "tests")})
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    lines = [line for line in r.stderr.splitlines() if line.startswith("lawine:")]
    # one line: the error, where it stopped, what was kept
    assert len(lines) == 1 and lines[0].startswith(f"lawine: error: {scene}: ") and expected in lines[0], lines
    assert lines[0].endswith(f"(stopped at t = 0.03 s; the results so far were written: {out}, marked failed)")
    d = np.load(out)
    assert lines[0].removeprefix(f"lawine: error: {scene}: ").startswith(str(d["failed"]) + " (stopped at")
    assert not bool(d["interrupted"]) and int(d["failed_step"]) == 4 and float(d["t"]) == pytest.approx(0.03)
    # the time series ends at the last whole step; the state is as step 4 left it
    np.testing.assert_allclose(d["series_t"], [0.0, 0.01, 0.02, 0.03])
    if "RaisesAt" in system:  # (it raises in the post stage: step 4's integration ran, exactly)
        np.testing.assert_allclose(d["position"][:, 1], 1.0 + 0.5 * G * 0.04**2, rtol=1e-12)


def test_no_progress_bar_when_not_a_tty(tmp_path):
    r = run_lawine("run", str(SCENES / "freefall.toml"))
    assert "\r" not in r.stderr and "%" not in r.stderr


def test_python_api_documented_example():
    from engine import Scene

    s = Scene.load(os.path.join(SCENES, "freefall.toml"))
    s.step(100)
    snap = s.snapshot()
    assert set(snap) >= {"position", "velocity", "radius", "mass", "id", "t"}
    assert float(snap["t"]) == pytest.approx(1.0)
    s.close()


TERRAIN_SCENE = '[systems.terrain]\n[[entities]]\nname = "t"\nterrain = {{ file = "{file}" }}\n'
RESOURCE_CASES = {
    "missing DEM": ("nothere.asc", None),
    "DEM header broken": ("broken.asc", "ncols 3\nnrows two\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2 3\n"),
    "DEM ncols nan": ("nan.asc", "ncols nan\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2\n3 4\n"),
    "DEM all NODATA": ("empty.asc", "ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n"
                                    "NODATA_value -9999\n-9999 -9999\n-9999 -9999\n"),
    "OBJ not a surface": ("wall.obj", "v 0 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\n"),
    "OBJ garbage": ("junk.obj", "this is not an obj file\n"),
    # a name the file system will not even look up (longer than NAME_MAX): Path.exists() raises
    "DEM name too long": ("d" * 300 + ".asc", None),
    "OBJ name too long": ("o" * 300 + ".obj", None),
    "home of a user that does not exist": ("~nosuchuser_lawine/x.asc", None),
    "OBJ coordinates absurd": ("far.obj", "v 0 0 0\nv 1e10 0 0\nv 0 0 1e10\nf 1 2 3\n"),
}


@pytest.mark.parametrize("case", sorted(RESOURCE_CASES))
def test_bad_resource_one_line_exit_2(tmp_path, case):
    name, content = RESOURCE_CASES[case]
    if content is not None:
        (tmp_path / name).write_text(content)
    scene = tmp_path / "bad.toml"
    scene.write_text(TERRAIN_SCENE.format(file=name))
    out = tmp_path / "out.npz"
    r = run_lawine("run", str(scene), "--out", str(out))
    assert r.returncode == 2, (case, r.stderr)
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"lawine: error: {scene}: entities[0].terrain.file: "), lines[0]
    assert name in lines[0] and not out.exists()


ABSURD = {
    "integer too large for a float": ("[scene]\ndt = 1" + "0" * 400 + "\n", "scene.dt"),
    "lattice far too fine": ('[[entities]]\nname = "e"\nemitter = { count = 10, layout = "lattice", radius = 0.001, '
                             "box = { min = [0.0, 0.0, 0.0], max = [200.0, 1.0, 200.0] } }\n",
                             "entities[0].emitter.spacing"),
    "mass overflows": ('[[entities]]\nname = "p"\nparticles = { position = [[0.0,0.0,0.0]], radius = 1e4, '
                       "density = 1e300 }\n", "entities[0].particles.density"),
    "count beyond the limit": ('[[entities]]\nname = "e"\nemitter = { count = 1000000000, '
                               "box = { min = [0.0, 0.0, 0.0], max = [1.0, 1.0, 1.0] } }\n",
                               "entities[0].emitter.count"),
    "terrain cell far too small": ('[[entities]]\nname = "t"\nterrain = { function = "flat", cell = 1e-300 }\n',
                                   "entities[0].terrain.cell"),
}


@pytest.mark.parametrize("case", sorted(ABSURD))
def test_absurd_values_one_line_exit_2(tmp_path, case):
    text, key = ABSURD[case]
    scene = tmp_path / "bad.toml"
    scene.write_text(text)
    r = run_lawine("run", str(scene), "--out", str(tmp_path / "out.npz"))
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith(f"lawine: error: {scene}: {key}:"), line


def test_outputs_that_cannot_be_written_are_refused_before_running(tmp_path):
    (tmp_path / "dir.npz").mkdir()
    r = run_lawine("run", str(SCENES / "freefall.toml"), "--out", str(tmp_path / "dir.npz"))
    assert r.returncode == 2 and "is a folder" in r.stderr and "Traceback" not in r.stderr
    (tmp_path / "afile").write_text("")
    out = tmp_path / "m.npz"
    r = run_lawine("run", str(SCENES / "incline.toml"), "--steps", "2", "--out", str(out), "--maps",
                   str(tmp_path / "afile"))
    assert r.returncode == 2 and "not a folder" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()  # refused before the run: nothing half-written
    # a map file's name taken by a folder: found only when writing; one line, no temporary left
    maps = tmp_path / "maps"
    (maps / "deposit_depth.asc").mkdir(parents=True)
    r = run_lawine("run", str(SCENES / "incline.toml"), "--steps", "2", "--quiet", "--maps", str(maps))
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line == f"lawine: error: --maps {maps / 'deposit_depth.asc'}: cannot write: is a folder"
    assert sorted(p.name for p in maps.iterdir()) == ["deposit_depth.asc"]


def test_an_obj_terrain_cell_far_too_small_or_too_large_is_said_at_the_cell_key_in_a_short_line(tmp_path):
    (tmp_path / "hill.obj").write_text("v 0 0 0\nv 10 0 0\nv 0 0 10\nf 1 2 3\n")
    scene = tmp_path / "bad.toml"
    for cell, said in (("1e-5", "1e+06 x 1e+06 nodes"), ("1e-300", "expected a number >= 1e-06"),
                       # wider than the 10 m mesh: the grid would be mostly filled past it (a plateau 10 times the mesh)
                       ("100.0", "the surface (10 x 10 m) is narrower than cell 100 m: set a smaller cell")):
        scene.write_text(f'[[entities]]\nname = "t"\nterrain = {{ file = "hill.obj", cell = {cell} }}\n')
        r = run_lawine("validate", str(scene))
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        (line,) = r.stderr.strip().splitlines()
        assert line.startswith(f"lawine: error: {scene}: entities[0].terrain.cell: ") and len(line) < 300, line
        assert said in line, line


def test_control_characters_in_an_error_are_escaped(tmp_path):
    r = run_lawine("validate", "/tmp/a\x1b[2Jb.toml")
    assert r.returncode == 2 and "\x1b" not in r.stderr and "a\\x1b[2Jb.toml" in r.stderr, r.stderr
    # a newline in a file name: still one line per problem, starting with the (escaped) file
    scene = tmp_path / "x\nb.toml"
    scene.write_text("[systems.gravity]\nbogus = 1\n")
    for command in ("run", "validate"):
        r = run_lawine(command, str(scene))
        assert r.returncode == 2, r.stderr
        (line,) = r.stderr.strip().splitlines()
        assert line.startswith(f"lawine: error: {tmp_path}/x\\nb.toml: systems.gravity.bogus: "), line


def test_speeds_near_the_float_range_are_refused_where_given_with_no_numpy_warning(tmp_path):
    scene = tmp_path / "fast.toml"
    scene.write_text("[systems.gravity]\n[systems.integrate]\n[[entities]]\nname = 'p'\n"
                     "particles = { position = [[0.0, 0.0, 0.0]], velocity = [[1.7e308, 1.7e308, 0.0]] }\n")
    r = run_lawine("run", str(scene), "--steps", "3", "--out", str(tmp_path / "o.npz"),
                   env={"PYTHONWARNINGS": "error"})
    assert r.returncode == 2 and "Warning" not in r.stderr + r.stdout, (r.stdout, r.stderr)
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith(f"lawine: error: {scene}: entities[0].particles.velocity[0]: expected a row of 3 finite "
                           "numbers")
    assert not (tmp_path / "o.npz").exists()


def test_paths_too_long_to_look_up_are_one_line_errors(tmp_path):
    long = "y" * 300  # beyond NAME_MAX: the system refuses to look the name up at all
    r = run_lawine("run", str(tmp_path / f"{long}.toml"))
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    expected = f"lawine: error: {tmp_path / long}.toml: cannot look it up: File name too long"
    assert r.stderr.strip().splitlines() == [expected]
    for flag, target in (("--out", f"{long}.npz"), ("--out", f"{long}/x.npz"), ("--maps", long)):
        r = run_lawine("run", str(SCENES / "incline.toml"), "--steps", "2", flag, str(tmp_path / target))
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        (line,) = r.stderr.strip().splitlines()
        assert line.startswith(f"lawine: error: {flag} {tmp_path / target}: cannot write") and "too long" in line
    assert list(tmp_path.iterdir()) == []


def test_output_files_get_the_usual_permissions(tmp_path):
    import os
    import stat

    out = tmp_path / "run.npz"
    r = run_lawine("run", str(SCENES / "freefall.toml"), "--steps", "3", "--out", str(out))
    assert r.returncode == 0, r.stderr
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(out.stat().st_mode) == 0o666 & ~umask


def test_a_run_that_goes_non_finite_without_a_guard_fails(tmp_path):
    """Explicit Euler under strong linear drag (k h = 5 > 2: the scheme is unstable) without a guard in
    the scene: the velocity grows by |1 - k h| = 4 per step until it overflows. The run must not end
    with exit 0 and NaN written as a result: one error line, exit 2, the file marked failed."""
    scene = tmp_path / "blowup.toml"
    scene.write_text("""
[scene]
dt = 0.05
[systems.gravity]
[systems.drag]
linear = 100.0
[systems.integrate]
scheme = "euler"
[[entities]]
name = "a"
particles = { position = [[0.0, 10.0, 0.0]], mass = 1.0 }
""")
    out = tmp_path / "o.npz"
    r = run_lawine("run", str(scene), "--steps", "1200", "--out", str(out), "--record-every", "10")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    lines = [line for line in r.stderr.splitlines() if line.startswith("lawine:")]
    # warned of at the start (k h >= 2 with that scheme), then the one error line
    assert len(lines) == 2 and lines[0].startswith(f"lawine: warning: {scene}: systems.drag.linear: "), lines
    assert lines[1].startswith(f"lawine: error: {scene}: non-finite state: 1 of 1 particles"), lines
    assert "[systems.guard]" in lines[1]
    d = np.load(out)
    assert str(d["failed"]).startswith("non-finite state") and int(d["failed_step"]) < 1200
    assert int(d["failed_step"]) % 10 == 0 and int(d["steps"]) == int(d["failed_step"])


def test_validate_says_a_failing_close_with_the_file_and_goes_on(tmp_path):
    bad = tmp_path / "bc.toml"
    bad.write_text('[systems.w]\nsystem = "probes:RaisesOnClose"\n')
    r = run_lawine("validate", str(bad), str(SCENES / "freefall.toml"), env={"PYTHONPATH": str(ROOT / "tests")})
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith(f"lawine: error: {bad}: systems.w: close failed: RuntimeError: close broke")
    assert f"{SCENES / 'freefall.toml'}: ok" in r.stdout and f"{bad}: ok" not in r.stdout


def test_ctrl_c_while_the_commands_are_imported_is_an_interrupt_not_a_traceback(monkeypatch, capsys):
    """Building the parser imports the command modules (seconds on a cold start); a Ctrl-C then is
    reported like one during a run: one line, status 130."""
    import engine.cli

    def interrupted(module_name):
        raise KeyboardInterrupt

    monkeypatch.setattr(engine.cli, "_import_command", interrupted)
    assert engine.cli.main(["systems"]) == 130
    assert capsys.readouterr().err == "lawine: interrupted\n"


@pytest.mark.parametrize(("args", "command"), [(["play", "--bogus"], "lawine play"),
                                               (["bench", "render", "--bogus"], "lawine bench render"),
                                               (["--bogus"], "lawine"),
                                               (["--bogus", "play"], "lawine"),  # given to lawine, before play
                                               (["bench", "--bogus", "all"], "lawine bench")])
def test_an_unknown_flag_points_at_the_help_of_the_command_it_was_given_to(args, command):
    r = run_lawine(*args)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.splitlines() == [f"lawine: error: {command}: unrecognized arguments: --bogus "
                                     f"(see {command} --help)"]



def test_the_command_line_module_loads_no_numpy_before_it_can_catch_a_ctrl_c():
    """The console script imports engine.cli outside main()'s handlers: a Ctrl-C during that import is a
    traceback, so it must be quick. numpy, numba and pyglet load inside main (the engine package
    loads its names lazily)."""
    import subprocess
    import sys

    code = "import sys, engine.cli; print(sorted(m for m in ('numpy', 'numba', 'pyglet', 'esper') if m in sys.modules))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "[]", (r.stdout, r.stderr)


def test_the_lazy_engine_package_gives_every_public_name_and_its_submodules():
    import subprocess
    import sys

    # (a fresh interpreter: here the submodules are imported already, and bound on the package)
    code = ("import engine; schema, system = engine.schema, engine.system; "
            "names = [getattr(engine, n) for n in engine.__all__]; "
            "assert schema.Float is engine.Float and system.System is engine.System; "
            "assert not hasattr(engine, 'no_such_name'); print(len(names))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 0 and int(r.stdout) == len(__import__("engine").__all__), (r.stdout, r.stderr)


@pytest.mark.skipif(not os.path.isdir("/sys/kernel"), reason="needs Linux's /sys")
def test_a_maps_folder_that_cannot_be_made_is_refused_before_the_run(tmp_path):
    """A new folder in /sys cannot be made, whoever runs lawine (root included, whom os.access says yes
    to everywhere): refused in one line before the run, with no .npz written and nothing made in /sys."""
    from engine.output import check_writable_folder

    out = tmp_path / "o.npz"
    maps = Path("/sys/lawine-test-maps")
    before = set(os.listdir("/sys"))
    r = run_lawine("run", str(SCENES / "incline.toml"), "--steps", "2", "--maps", str(maps), "--out", str(out))
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith(f"lawine: error: --maps {maps}: cannot write maps: /sys: "), line
    assert not out.exists() and set(os.listdir("/sys")) == before
    # a folder that can be made passes, and the probe leaves nothing behind
    check_writable_folder(tmp_path / "new" / "maps", "maps")
    assert list(tmp_path.iterdir()) == []


def test_a_new_maps_folder_with_a_name_too_long_is_refused_before_the_run(tmp_path):
    """'new/' + 300 bytes: the system says "File name too long" only once new/ exists (a name it looks up
    under a missing folder is just missing), so the check measures the names against PC_NAME_MAX."""
    limit = os.pathconf(tmp_path, "PC_NAME_MAX")
    name = "y" * (limit + 1)
    maps, out = tmp_path / "new" / name, tmp_path / "o.npz"
    r = run_lawine("run", str(SCENES / "incline.toml"), "--steps", "2", "--maps", str(maps), "--out", str(out))
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line == (f"lawine: error: --maps {maps}: cannot write maps: File name too long ({limit + 1} bytes, "
                    f"more than the {limit} a name may have in {tmp_path})"), line
    assert list(tmp_path.iterdir()) == []  # no o.npz, no new/
    # a name of exactly the limit is fine
    r = run_lawine("run", str(SCENES / "incline.toml"), "--steps", "1", "--quiet", "--maps",
                   str(tmp_path / "new" / ("y" * limit)))
    assert r.returncode == 0, r.stderr


FALL_ONTO = """
[scene]
dt = {dt}
[systems.gravity]
[systems.integrate]
[systems.broadphase]
[systems.narrowphase]
[systems.terrain]
[[entities]]
name = "ground"
[entities.terrain]
function = "flat"
size = [10.0, 10.0]
cell = 0.5
[[entities]]
name = "balls"
[entities.particles]
position = [[0.0, 0.1, 0.0], [0.0, 20.0, 0.0]]
radius = 0.1
"""


@pytest.mark.parametrize("dt", [0.1, 0.005])
def test_run_warns_when_particles_move_more_than_their_radius_per_substep(tmp_path, dt):
    """A ball dropped 20 m onto another: at dt = 0.1 s, after 1.9 s of free fall (it lands after 2 s) it
    moves g t h = 1.86 m, 18.6 radii, per substep (the setup check saw it at rest): one warning line.
    At dt = 0.005 s it moves at most sqrt(2 g 19.8) h = 0.099 m, under one radius, per substep: none."""
    scene = tmp_path / "fall.toml"
    scene.write_text(FALL_ONTO.format(dt=dt))
    r = run_lawine("run", str(scene), "--duration", "3", "--quiet")
    assert r.returncode == 0, r.stderr
    warnings = [line for line in r.stderr.splitlines() if "warning" in line]
    if dt == 0.005:
        assert warnings == []
        return
    # (at dt = 0.1 the setup also warns that gravity carries a resting ball 0.049 m, half its radius, into
    # the one under it per substep)
    first, line = warnings
    assert first.startswith(f"lawine: warning: {scene}: scene.dt: gravity carries a particle resting on another")
    assert line.startswith("lawine: warning: in ") and "substeps a particle moved more than its own radius" in line
    most = float(line.split("(up to ")[1].split(" radii")[0])
    assert most >= 9.81 * 1.9 * dt / 0.1  # (in free fall for 1.9 s at least: g t h / r)


@pytest.mark.parametrize("value", ["0", "-1", "two"])
def test_a_bad_numba_thread_count_in_the_environment_is_one_error_line(value):
    r = run_lawine("validate", str(SCENES / "freefall.toml"), env={"NUMBA_NUM_THREADS": value})
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip() == (f"lawine: error: NUMBA_NUM_THREADS={value!r}: expected a whole number >= 1 "
                                "(numba's thread pool size), or leave it unset for one thread per core")


@pytest.mark.parametrize(("text", "key", "said"), [
    # particles and no integration: nothing moves them (it ran and wrote a still scene, silently)
    ("[systems.gravity]\n[[entities]]\nname = 'p'\nparticles = { position = [[0.0, 1.0, 0.0]] }\n",
     "systems", "nothing moves the particles"),
    # a terrain and no terrain system: particles fall through it
    ("[systems.gravity]\n[systems.integrate]\n[[entities]]\nname = 'ground'\n[entities.terrain]\n"
     "function = 'flat'\nsize = [10.0, 10.0]\ncell = 1.0\n[[entities]]\nname = 'p'\n"
     "particles = { position = [[5.0, 1.0, 5.0]] }\n",
     "entities[0].terrain", "particles pass through this terrain"),
    # a drag table with every coefficient at its default 0
    ("[systems.gravity]\n[systems.drag]\n[systems.integrate]\n[[entities]]\nname = 'p'\n"
     "particles = { position = [[0.0, 1.0, 0.0]] }\n",
     "systems.drag", "this drag does nothing"),
])
@pytest.mark.parametrize("command", ["validate", "run"])
def test_a_scene_that_does_less_than_it_says_runs_with_one_warning_line(tmp_path, text, key, said, command):
    scene = tmp_path / "silent.toml"
    scene.write_text(text)
    args = ("validate", str(scene)) if command == "validate" else ("run", str(scene), "--steps", "2", "--quiet")
    r = run_lawine(*args)
    assert r.returncode == 0, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith(f"lawine: warning: {scene}: {key}: ") and said in line, line


def test_a_system_switched_off_in_the_scene_gets_no_warning(tmp_path):
    scene = tmp_path / "off.toml"
    scene.write_text("[systems.gravity]\n[systems.drag]\nenabled = false\n[systems.integrate]\n[[entities]]\n"
                     "name = 'p'\nparticles = { position = [[0.0, 1.0, 0.0]] }\n")
    r = run_lawine("validate", str(scene))
    assert r.returncode == 0 and r.stderr == "", r.stderr


def test_the_shipped_scenes_have_no_warnings():
    r = run_lawine("validate", *(str(p) for p in sorted(SCENES.glob("*.toml"))))
    assert r.returncode == 0 and r.stderr == "", r.stderr


def test_a_drag_with_every_coefficient_zero_does_not_run():
    from engine.scene import Scene

    with Scene.from_toml("[systems.drag]\n[systems.integrate]\n[[entities]]\nname = 'p'\n"
                         "particles = { position = [[0.0, 1.0, 0.0]], velocity = [[3.0, 0.0, 0.0]] }\n") as scene:
        scene.step(3)
        drag = scene.schedule.by_name["drag"]
        assert drag.runs == 0 and drag.skipped > 0
        scene.schedule.by_name["drag"].system.cd = 0.47  # set while the scene runs: it acts from then on
        scene.step(1)
        assert drag.runs == 1 and scene.snapshot()["velocity"][0, 0] < 3.0


def test_scene_warnings_leave_plugins_alone(tmp_path):
    """A drag subclass with a process of its own is never judged idle (it ran nothing and warned, from
    the built-in coefficients alone); a scene with a plugin in a fixed stage (one that may move the
    particles or meet the terrain itself) gets neither the integrate nor the terrain warning."""
    from engine.scene import Scene

    (tmp_path / "own_drag.py").write_text(
        "from systems.drag import Drag\n"
        "class Brake(Drag):\n"
        "    name = 'brake'\n"
        "    def process(self, dt):\n"
        "        for _, (vel, _) in self.matches():\n"
        "            vel.linear[:, 0] -= 1.0 * dt\n"
        "class Mover(__import__('engine').System):\n"
        "    name = 'mover'\n"
        "    stage = 'post'\n"
        "    def process(self, dt):\n"
        "        for b in self.scene.blocks():\n"
        "            b.position[: b.count] += b.velocity[: b.count] * dt\n")
    sys.path.insert(0, str(tmp_path))
    try:
        text = ("[systems.d]\nsystem = 'own_drag:Brake'\n[systems.integrate]\n[[entities]]\nname = 'p'\n"
                "particles = { position = [[0.0, 1.0, 0.0]], velocity = [[3.0, 0.0, 0.0]] }\n")
        with Scene.from_toml(text) as scene:
            assert scene.warnings == []
            scene.step(10)
            assert scene.schedule.by_name["d"].runs == 10
            assert scene.snapshot()["velocity"][0, 0] == pytest.approx(3.0 - 10 * scene.dt)
        text = ("[systems.m]\nsystem = 'own_drag:Mover'\n[[entities]]\nname = 'ground'\n"
                "terrain = { function = 'flat', size = [10.0, 10.0], cell = 1.0 }\n[[entities]]\nname = 'p'\n"
                "particles = { position = [[0.0, 1.0, 0.0]], velocity = [[3.0, 0.0, 0.0]] }\n")
        with Scene.from_toml(text) as scene:
            assert scene.warnings == []
    finally:
        sys.path.remove(str(tmp_path))


def test_a_cd_in_no_air_is_said_at_air_density():
    from engine.scene import Scene

    with Scene.from_toml("[systems.drag]\ncd = 0.47\nair_density = 0.0\n[systems.integrate]\n[[entities]]\n"
                         "name = 'p'\nparticles = { position = [[0.0, 1.0, 0.0]] }\n") as scene:
        (warning,) = scene.warnings
        assert warning.key == "systems.drag.air_density" and "cd = 0.47 has no air to act in" in warning.message


@pytest.mark.skipif(not os.path.isdir("/sys/kernel"), reason="needs Linux's /sys, a folder no one can write files in")
def test_the_default_screenshot_path_does_not_hide_the_scenes_own_error(tmp_path):
    # run from a folder that takes no files: the scene's error comes first (it said only the screenshot's)
    r = run_lawine("play", str(tmp_path / "missing.toml"), "--headless", "--frames", "1", cwd=Path("/sys"))
    assert r.returncode == 2 and r.stderr.strip() == f"lawine: error: {tmp_path / 'missing.toml'}: scene file not found"
    r = run_lawine("play", str(SCENES / "freefall.toml"), "--headless", "--frames", "1", "--size", "32x32",
                   cwd=Path("/sys"))
    assert r.returncode == 2
    assert r.stderr.strip() == "lawine: error: the screenshot /sys/lawine-freefall.png: cannot write: Permission denied"


@pytest.mark.parametrize("env", [{"NUMBA_THREADING_LAYER": "nonsense", "NUMBA_THREADING_LAYER_PRIORITY": None},
                                 {"NUMBA_THREADING_LAYER_PRIORITY": "omp", "NUMBA_THREADING_LAYER": None}])
def test_a_threading_layer_the_environment_asks_for_and_numba_cannot_start_is_one_line(tmp_path, env):
    # (numba's ValueError reached the user as a traceback, exit status 1)
    scene = tmp_path / "threads.toml"
    scene.write_text("[scene]\nthreads = 2\n[systems.integrate]\n[[entities]]\nname = 's'\n"
                     "particles = { position = [[0.0, 10.0, 0.0]] }\n")
    r = run_lawine("run", str(scene), "--steps", "2", "--out", str(tmp_path / "t.npz"), env=env)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    (line,) = r.stderr.strip().splitlines()
    (name, value), = ((k, v) for k, v in env.items() if v is not None)
    assert line.startswith(f"lawine: error: {scene}: scene.threads: 2 threads: numba's threading layer does not start")
    assert line.endswith(f"; check {name}={value!r}")  # (only what the environment set, not lawine's defaults)
    assert not (tmp_path / "t.npz").exists()
    # said with the scene's other problems, not instead of them
    scene.write_text(scene.read_text() + "[[entities]]\nname = 'g'\nterrain = { file = 'missing.asc' }\n")
    r = run_lawine("validate", str(scene), env=env)
    keys = [line.split(": ")[3] for line in r.stderr.strip().splitlines()]
    assert r.returncode == 2 and keys == ["scene.threads", "entities[1].terrain.file"], r.stderr


@pytest.mark.parametrize("command", ["run", "play"])
def test_a_warning_a_system_reports_while_the_scene_runs_is_printed_when_it_ends(tmp_path, command):
    # (kept in Scene.warnings and never printed)
    scene = tmp_path / "late.toml"
    scene.write_text("[systems.integrate]\n[systems.w]\nsystem = 'probes:WarnsAt'\nat = 2\n[[entities]]\nname = 'p'\n"
                     "particles = { position = [[0.0, 1.0, 0.0]] }\n")
    args = (("run", str(scene), "--steps", "5", "--quiet") if command == "run" else
            ("play", str(scene), "--headless", "--frames", "12", "--size", "32x32",
             "--screenshot", str(tmp_path / "late.png")))
    r = run_lawine(*args, env={"PYTHONPATH": str(ROOT / "tests")})
    assert r.returncode == 0, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line == f"lawine: warning: {scene}: systems.w.at: something looked odd from step 2"


def test_a_scene_name_with_control_characters_cannot_forge_output_lines(tmp_path):
    scene = tmp_path / "name.toml"
    scene.write_text('[scene]\nname = "x\\nlawine: error: forged\\u001b[2J"\n[systems.integrate]\n[[entities]]\n'
                     "name = 'p'\nparticles = { position = [[0.0, 1.0, 0.0]] }\n")
    r = run_lawine("run", str(scene), "--steps", "2", "--out", str(tmp_path / "n.npz"))
    assert r.returncode == 0, r.stderr
    out = r.stdout + r.stderr
    assert "\x1b" not in out and not any(line.startswith("lawine: error") for line in out.splitlines()), out
    assert "x\\nlawine: error: forged\\x1b[2J: 2 steps" in r.stdout


def test_an_absurd_follower_scatter_is_refused_at_its_key(tmp_path):
    # (1e308 m was taken: the followers and every shadow left the picture)
    scene = tmp_path / "far.toml"
    scene.write_text("[systems.emitter]\n[[entities]]\nname = 'snow'\n[entities.emitter]\n"
                     "box = { min = [0.0, 1.0, 0.0], max = [1.0, 2.0, 1.0] }\ncount = 3\nfollowers = 4\n"
                     "follower_jitter = 1e308\n")
    r = run_lawine("validate", str(scene))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith(f"lawine: error: {scene}: entities[0].emitter.follower_jitter: "), line
