"""Plugin code that fails, and scenes a plugin makes ambiguous: one error line each, status 2.

A plugin runs its own code at many points: its parameter kinds convert the scene's values
(``Custom(func)``, a ``Kind`` subclass of its own), and its ``__init__``, ``setup``, ``reset`` and
``close`` run as the scene is built, reset and closed. Whatever raises there (``sys.exit`` too) must
come out as lawine's own errors do: one line naming the file and the system or key, exit status 2,
no traceback; a Ctrl-C stays a Ctrl-C. The plugins here are written into the test's folder, next to
the scene that names them (``system = "failing:Boom"``), as a scene author would.
"""

from __future__ import annotations

import sys
import textwrap

import numpy as np
import pytest
from conftest import run_lawine

from engine import Scene, SceneError
from engine.errors import SystemFailedError
from engine.schema import Context, Custom, Field, Float, Table, parse_table

FAILING = textwrap.dedent('''
    """Plugins that fail in each of the places lawine calls them."""
    import sys

    from components import Velocity
    from engine import Field, Float, System
    from engine.schema import Custom, Kind, Table, Vec


    def boom(value, ctx, key):
        raise TypeError("converter bug")


    def strict(value, ctx, key):
        if value == "bad":
            raise ValueError("converter bug on a scene value")
        return value


    class Broken(Kind):
        expects = "anything"

        def convert(self, value, ctx, key):
            return value.nonexistent


    class DefaultBoom(System):
        name = "default_boom"
        stage = "forces"
        params = {"x": Field(Custom(boom), default=1)}

        def process(self, dt):
            pass


    class ValueBoom(System):
        name = "value_boom"
        stage = "forces"
        params = {"x": Field(Custom(strict), default="ok")}

        def process(self, dt):
            pass


    class KindBoom(System):
        name = "kind_boom"
        stage = "forces"
        params = {"x": Field(Broken())}

        def process(self, dt):
            pass


    class Push(System):
        """Changes its nested default (and its written vector) in place, every step."""
        name = "push"
        stage = "forces"
        params = {"cfg": Field(Table({"v": Field(Vec(3), default=[0.0, 0.0, 0.0]),
                                      "k": Field(Float(), default=1.0)}), default={}),
                  "w": Field(Vec(3), default=[0.0, 0.0, 0.0])}
        seen = []

        def __init__(self, scene, **params):
            super().__init__(scene, **params)
            Push.seen.append((self.cfg["v"].copy(), self.w.copy()))

        def process(self, dt):
            self.cfg["v"][0] += 1.0
            self.w[1] += 1.0


    class BadNested(System):
        name = "bad_nested"
        stage = "forces"
        params = {"cfg": Field(Table({"v": Field(Vec(3), default=[0.0])}), default={})}

        def process(self, dt):
            pass


    class SetupLawineError(System):
        name = "setup_lawine_error"
        stage = "forces"

        def setup(self):
            from engine import LawineError

            raise LawineError("the wind file is missing")

        def process(self, dt):
            pass


    class SetupProblems(System):
        name = "setup_problems"
        stage = "forces"

        def setup(self):
            self.problem("", "not in this scene")

        def process(self, dt):
            pass


    class SetupExit(System):
        name = "setup_exit"
        stage = "forces"

        def setup(self):
            sys.exit(0)

        def process(self, dt):
            pass


    class InitExit(System):
        name = "init_exit"
        stage = "forces"

        def __init__(self, scene, **params):
            sys.exit("init says bye")


    class ResetExit(System):
        name = "reset_exit"
        stage = "forces"

        def process(self, dt):
            pass

        def reset(self):
            sys.exit(0)


    class CloseExit(System):
        name = "close_exit"
        stage = "forces"

        def process(self, dt):
            pass

        def close(self):
            sys.exit(0)


    class SetupInterrupted(System):
        name = "setup_interrupted"
        stage = "forces"

        def setup(self):
            raise KeyboardInterrupt

        def process(self, dt):
            pass


    class Unusual(BaseException):
        """An exception class of a plugin's own, outside the Exception family."""


    class ProcessGeneratorExit(System):
        name = "process_generator_exit"
        stage = "forces"

        def process(self, dt):
            raise GeneratorExit("odd")


    class InitUnusual(System):
        name = "init_unusual"
        stage = "forces"

        def __init__(self, scene, **params):
            raise Unusual("its own kind")


    class ProcessInterrupt(System):
        name = "process_interrupt"
        stage = "forces"

        def process(self, dt):
            raise KeyboardInterrupt


    class NoName(System):
        stage = "forces"

        def process(self, dt):
            pass


    class Glow(System):
        name = "glow"
        stage = "overlay"
        sets = ("glow",)

        def process(self, dt):
            pass
''')

BODY = '\n[systems.integrate]\n[[entities]]\nname = "a"\nparticles = { position = [[0.0, 1.0, 0.0]] }\n'


def _scene(folder, systems: str, name: str = "s.toml", module: str = "failing", code: str = FAILING):
    """A scene file in ``folder`` with the ``[systems...]`` text given (and integrate, one particle),
    the plugin module ``module`` next to it."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{module}.py").write_text(code)
    path = folder / name
    path.write_text(systems + BODY)
    return path


@pytest.fixture(autouse=True)
def _forget_the_modules(tmp_path):
    """Whatever a test imported from its folder under a plain name is forgotten after it, so that
    each test finds its own folder's modules (lawine imports them under names private to the folder)."""
    yield
    for name, module in list(sys.modules.items()):
        if str(getattr(module, "__file__", None) or "").startswith(str(tmp_path)):
            del sys.modules[name]


@pytest.fixture
def loaded(tmp_path):
    """Scenes loaded in this process, closed at teardown (a failing close is the test's business)."""
    made: list[Scene] = []

    def load(path):
        scene = Scene.load(path)
        made.append(scene)
        return scene

    yield load
    for scene in made:
        try:
            scene.close()
        except SystemFailedError:
            pass


def _error_lines(r) -> list[str]:
    assert "Traceback" not in r.stderr, r.stderr
    return [line for line in r.stderr.splitlines() if line.startswith("lawine: error: ")]


# -- 2: a converter that raises ---------------------------------------------------------------------
@pytest.mark.parametrize(("command", "system", "value", "message"), [
    ("validate", "failing:ValueBoom", '"bad"', "ValueError: converter bug on a scene value"),
    ("run", "failing:ValueBoom", '"bad"', "ValueError: converter bug on a scene value"),
    ("validate", "failing:KindBoom", "1", "AttributeError: 'int' object has no attribute 'nonexistent'"),
])
def test_a_converter_that_raises_on_a_scene_value_is_one_error_at_its_key(tmp_path, command, system, value,
                                                                          message):
    path = _scene(tmp_path, f'[systems.b]\nsystem = "{system}"\nx = {value}\n')
    r = run_lawine(command, str(path), cwd=tmp_path)
    (line,) = _error_lines(r)
    assert r.returncode == 2 and r.stdout == ""
    assert line.startswith(f"lawine: error: {path}: systems.b.x: checking the value failed: {message} (")
    assert "failing.py:" in line


def test_a_default_whose_converter_raises_is_refused_at_the_system(tmp_path):
    """As every other fault of a plugin's definition: at the system, naming the param."""
    path = _scene(tmp_path, '[systems.a]\nsystem = "failing:DefaultBoom"\n')
    r = run_lawine("validate", str(path), cwd=tmp_path)
    (line,) = _error_lines(r)
    assert r.returncode == 2
    assert line.startswith(f"lawine: error: {path}: systems.a.system: 'failing:DefaultBoom': checking the "
                           "default of its param 'x' failed: TypeError: converter bug (")


def test_a_raising_converter_inside_a_nested_table_is_a_problem_at_its_key_and_ctrl_c_is_not():
    def boom(value, ctx, key):
        raise SystemExit(3)

    schema = {"t": Field(Table({"k": Field(Custom(boom)), "f": Field(Float())}))}
    ctx = Context("x.toml")
    assert parse_table({"t": {"k": 1, "f": "no"}}, schema, ctx, "systems.p") == {}
    assert [(p.key, p.message.split(" (")[0]) for p in ctx.problems] == [
        ("systems.p.t.k", "checking the value failed: SystemExit: 3"),
        ("systems.p.t.f", "expected a number, found 'no'"),
    ]

    def interrupted(value, ctx, key):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        parse_table({"k": 1}, {"k": Field(Custom(interrupted))}, Context("x.toml"), "p")


# -- 3: defaults nested in a Table, and values changed in place ----------------------------------------
def test_nested_table_defaults_arrive_converted_and_each_build_gets_its_own(tmp_path, loaded):
    """A Vec default inside a Table default is a float64 array, as written values are; a system that
    changes it (or a written vector) in place changes neither the scene after reset() nor another scene."""
    path = _scene(tmp_path, '[systems.push]\nsystem = "failing:Push"\nw = [0.0, 0.0, 0.0]\n')
    scene = loaded(path)
    push = sys.modules[type(scene.schedule.by_name["push"].system).__module__].Push
    system = scene.schedule.by_name["push"].system
    assert isinstance(system.cfg["v"], np.ndarray) and system.cfg["v"].dtype == np.float64
    assert system.cfg["k"] == 1.0
    scene.step(5)
    assert system.cfg["v"].tolist() == [5.0, 0.0, 0.0] and system.w.tolist() == [0.0, 5.0, 0.0]
    scene.reset()
    loaded(path)
    assert [(v.tolist(), w.tolist()) for v, w in push.seen] == [([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])] * 3


def test_a_nested_default_its_kind_refuses_is_refused_when_the_class_is_loaded(tmp_path):
    path = _scene(tmp_path, '[systems.n]\nsystem = "failing:BadNested"\n')
    with pytest.raises(SceneError) as err:
        Scene.load(path)
    (problem,) = err.value.problems
    assert problem.key == "systems.n.system"
    assert "the default of its param 'cfg' is not valid: cfg.v: expected a list of 3 numbers" in problem.message


# -- 4: sys.exit in __init__, setup, reset, close --------------------------------------------------------
@pytest.mark.parametrize(("system", "message"), [
    ("InitExit", "systems.x: cannot start: SystemExit: init says bye"),
    ("SetupExit", "systems.x: setup failed: SystemExit: 0"),
    ("CloseExit", "systems.x: close failed: SystemExit: 0 ("),
])
def test_sys_exit_in_a_plugins_hooks_is_one_error_naming_file_and_system(tmp_path, system, message):
    path = _scene(tmp_path, f'[systems.gravity]\n[systems.x]\nsystem = "failing:{system}"\n')
    r = run_lawine("validate", str(path), cwd=tmp_path)
    (line,) = _error_lines(r)
    assert r.returncode == 2 and "ok" not in r.stdout
    assert line.startswith(f"lawine: error: {path}: {message}")


def test_a_lawine_error_in_a_plugins_setup_names_file_and_system_and_hides_no_other_problem(tmp_path):
    """A plugin's setup raising lawine's own error (as a plugin may, to refuse) is one line at its table,
    beside every other system's problems: it used to come alone, naming neither file nor system."""
    path = _scene(tmp_path, '[systems.gravity]\n[systems.a]\nsystem = "failing:SetupProblems"\n'
                            '[systems.x]\nsystem = "failing:SetupLawineError"\n'
                            '[systems.z]\nsystem = "failing:SetupExit"\n')
    for command in (("validate",), ("run", "--steps", "1")):
        r = run_lawine(*command, str(path), cwd=tmp_path)
        assert r.returncode == 2 and _error_lines(r) == [
            f"lawine: error: {path}: systems.a: not in this scene",
            f"lawine: error: {path}: systems.x: setup failed: the wind file is missing",
            f"lawine: error: {path}: systems.z: setup failed: SystemExit: 0",
        ], r.stderr


def test_sys_exit_in_a_plugins_reset_is_a_system_failure_and_ctrl_c_in_setup_stays_ctrl_c(tmp_path, loaded):
    scene = loaded(_scene(tmp_path, '[systems.x]\nsystem = "failing:ResetExit"\n'))
    with pytest.raises(SystemFailedError, match=r"^systems\.x: reset failed: SystemExit: 0 \(.*failing\.py:\d+\)$"):
        scene.reset()
    with pytest.raises(KeyboardInterrupt):
        Scene.load(_scene(tmp_path, '[systems.x]\nsystem = "failing:SetupInterrupted"\n', name="ki.toml"))


def test_sys_exit_in_a_plugins_reset_stops_play_with_one_error(tmp_path):
    """R (reset) in a headless play: the run stops there, status 2, and no screenshot is written."""
    path = _scene(tmp_path, '[systems.x]\nsystem = "failing:ResetExit"\n')
    shot = tmp_path / "shot.png"
    r = run_lawine("play", "--headless", "--frames", "4", "--keys", "R@2", "--screenshot", str(shot), str(path),
                   cwd=tmp_path, env={"DISPLAY": ""})
    (line,) = _error_lines(r)
    assert r.returncode == 2 and not shot.exists()
    assert line.startswith(f"lawine: error: {path}: systems.x: reset failed: SystemExit: 0 (")


# -- 5: modules of one name next to scenes in two folders ----------------------------------------------
WIND = textwrap.dedent('''
    """Pushes along x by helpers.SIGN m/s^2 (its folder's helpers)."""
    from . import helpers
    from components import Velocity
    from engine import System


    class Wind(System):
        name = "wind"
        stage = "forces"
        query = (Velocity,)

        def process(self, dt):
            for _, (vel,) in self.matches():
                vel.acceleration[:, 0] += helpers.SIGN
''')


def _two_folders(tmp_path):
    """Folders a/ and b/, each a scene with its own mywind.py and helpers.py (pushing +x in a, -x in b)."""
    paths = []
    for folder, sign in (("a", 1.0), ("b", -1.0)):
        path = _scene(tmp_path / folder, '[scene]\ndt = 0.01\n[systems.wind]\nsystem = "mywind:Wind"\n',
                      module="mywind", code=WIND)
        (tmp_path / folder / "helpers.py").write_text(f"SIGN = {sign}\n")
        paths.append(path)
    return paths


def test_scenes_in_two_folders_each_get_the_module_next_to_them(tmp_path):
    _two_folders(tmp_path)
    r = run_lawine("validate", "a/s.toml", "b/s.toml", "a/s.toml", cwd=tmp_path)
    assert r.returncode == 0 and _error_lines(r) == [], r.stderr
    assert r.stdout.splitlines() == [f"{f}/s.toml: ok (2 systems, 1 entity, 1 particle)" for f in "aba"]


def test_scenes_in_two_folders_loaded_in_one_process_each_run_their_own(tmp_path, loaded):
    a, b = _two_folders(tmp_path)
    first, second, again = loaded(a), loaded(b), loaded(a)
    for scene in (first, second, again):
        scene.step(100)  # 1 s at 1 m/s^2: v = +-1 m/s along x
    assert [s.snapshot()["velocity"][0, 0] for s in (first, second, again)] == pytest.approx([1.0, -1.0, 1.0])
    assert type(first.schedule.by_name["wind"].system) is type(again.schedule.by_name["wind"].system)
    # the shadowing check is kept: a module next to the scene named like one on the import path
    # (tests/probes.py) is refused, not silently replaced by the other
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "probes.py").write_text(WIND)
    (tmp_path / "c" / "s.toml").write_text('[systems.wind]\nsystem = "probes:Wind"\n')
    with pytest.raises(SceneError, match=r"systems\.wind\.system: .*the 'probes' next to the scene is shadowed by "
                                         r"the module 'probes' from .*tests/probes\.py: rename one"):
        Scene.load(tmp_path / "c" / "s.toml")


def test_a_sibling_two_folders_import_by_absolute_name_is_refused_in_the_second(tmp_path, loaded):
    """``import helpers`` (absolute) in both folders' mywind.py: one plain name for two modules in one
    process (folder a's module importing it again at run time would get b's: it once did, silently),
    so the second folder's scene is refused, saying to import it relatively; the first runs with its
    own (each alone is fine)."""
    a, b = _two_folders(tmp_path)
    for path in (a, b):
        wind = path.parent / "mywind.py"
        wind.write_text(wind.read_text().replace("from . import helpers\n", "import helpers\n"))
    first = loaded(a)
    for _ in range(2):  # (refused again when loaded again: the refused import leaves nothing behind)
        with pytest.raises(SceneError, match=r"systems\.wind\.system: .*'helpers' is imported by absolute "
                                             r"name \(import helpers\) from this scene's folder and from .*a: .*"
                                             r"\(from \. import helpers\)"):
            loaded(b)
    first.step(100)
    assert first.snapshot()["velocity"][0, 0] == pytest.approx(1.0)
    assert sys.modules["helpers"].SIGN == 1.0  # (the name is still folder a's)


# -- 6: a system named like a set ----------------------------------------------------------------------
@pytest.mark.parametrize(("systems", "whose"), [
    ('[systems.debug]\nsystem = "gravity"\n', "the overlays lawine play adds: debug_bounds, "),
    ('[systems.g1]\nsystem = "failing:Glow"\n[systems.glow]\nsystem = "gravity"\n', "g1"),
])
def test_a_system_named_like_a_set_is_refused_at_its_table(tmp_path, systems, whose):
    with pytest.raises(SceneError) as err:
        Scene.load(_scene(tmp_path, systems))
    (problem,) = err.value.problems
    name = problem.key.removeprefix("systems.")
    assert problem.key in ("systems.debug", "systems.glow")
    assert problem.message.startswith(f"{name!r} is the name of a set ({whose}")
    assert f"give [systems.{name}] another name" in problem.message


def test_the_player_refuses_a_system_named_like_the_debug_set(tmp_path):
    from engine.player import load_spec

    with pytest.raises(SceneError, match=r"systems\.debug: 'debug' is the name of a set \(debug_bounds, "):
        Scene(load_spec(_scene(tmp_path, '[systems.debug]\nsystem = "gravity"\n')))


# -- small ones ----------------------------------------------------------------------------------------
def test_a_system_class_without_a_name_is_refused(tmp_path):
    with pytest.raises(SceneError) as err:
        Scene.load(_scene(tmp_path, '[systems.n]\nsystem = "failing:NoName"\n'))
    (problem,) = err.value.problems
    assert problem.key == "systems.n.system"
    assert problem.message.startswith("'failing:NoName': its name is '': a system class says its name")


# -- 5: exceptions outside the Exception family ----------------------------------------------------------
def test_an_exception_outside_the_exception_family_is_one_error_and_the_results_are_kept(tmp_path):
    """GeneratorExit raised in process: one error line naming the system, exit status 2, the results so
    far written and marked failed; a BaseException class of the plugin's own raised in __init__: one
    error line when the scene is built."""
    path = _scene(tmp_path, '[systems.gravity]\n[systems.x]\nsystem = "failing:ProcessGeneratorExit"\n')
    out = tmp_path / "o.npz"
    r = run_lawine("run", str(path), "--steps", "3", "--out", str(out), cwd=tmp_path)
    line = _error_lines(r)[0]
    assert r.returncode == 2 and line.startswith(f"lawine: error: {path}: systems.x: failed while running: "
                                                 "GeneratorExit: odd (")
    assert str(np.load(out)["failed"]).startswith("systems.x: failed while running: GeneratorExit")
    path = _scene(tmp_path / "b", '[systems.gravity]\n[systems.x]\nsystem = "failing:InitUnusual"\n')
    r = run_lawine("validate", str(path), cwd=tmp_path / "b")
    (line,) = _error_lines(r)
    assert r.returncode == 2
    assert line.startswith(f"lawine: error: {path}: systems.x: cannot start: Unusual: its own kind")


def test_keyboard_interrupt_raised_by_a_system_in_a_run_is_its_failure_and_the_results_are_kept(tmp_path):
    """lawine run reads Ctrl-C as a flag between steps, so a KeyboardInterrupt while stepping was raised
    by a system: one error line naming it, exit status 2 (not 130), the results written, marked failed."""
    path = _scene(tmp_path, '[systems.gravity]\n[systems.x]\nsystem = "failing:ProcessInterrupt"\n')
    out = tmp_path / "o.npz"
    r = run_lawine("run", str(path), "--steps", "3", "--out", str(out), cwd=tmp_path)
    lines = _error_lines(r)
    assert r.returncode == 2, r.stderr
    assert lines == [f"lawine: error: {path}: systems.x: failed while running: raised KeyboardInterrupt (stopped at "
                     f"t = 0 s; the results so far were written: {out}, marked failed)"]
    assert str(np.load(out)["failed"]) == "systems.x: failed while running: raised KeyboardInterrupt"


def test_a_module_named_where_a_class_belongs_is_said_by_its_file(tmp_path):
    """system = "failing:" names the module, not a class: the message shows the module's file, not the
    private name lawine imported it under."""
    path = _scene(tmp_path, '[systems.gravity]\n[systems.x]\nsystem = "failing:"\n')
    r = run_lawine("validate", str(path), cwd=tmp_path)
    (line,) = _error_lines(r)
    assert r.returncode == 2 and f"is module {tmp_path / 'failing.py'}, not a lawine system class" in line, line
    assert "_lawine_scene_" not in line
