"""Plugins: a real out-of-tree distribution adds a system without touching the engine.

The test writes a throwaway package *and its dist-info* (METADATA and
entry_points.txt, exactly what pip would install) into a temporary folder,
puts that folder on the path of a fresh ``lawine`` process, and runs a scene
that names the plugin's system. importlib.metadata discovers it like any
installed distribution.
"""

import sys

import numpy as np
import pytest
from conftest import ROOT, run_lawine

from engine import SceneError
from engine.plugins import PluginError, load_system, refresh

PLUGIN_CODE = '''
"""A wind plugin: pushes particles along +x with a constant acceleration."""
from components import Velocity
from engine import Field, Float, System


class Wind(System):
    """Constant sideways push (a plugin test system)."""

    name = "wind"
    stage = "forces"
    query = (Velocity,)
    params = {"accel": Field(Float(), default=1.0, unit="m/s^2")}

    def process(self, dt):
        for _, (vel,) in self.matches():
            vel.acceleration[:, 0] += self.accel
'''

SCENE = """
[scene]
dt = 0.01
duration = 1.0
[systems.wind]
accel = 2.0
[systems.integrate]
[[entities]]
name = "p"
particles = { position = [[0.0, 0.0, 0.0]] }
"""


def _install(site, package: str, entry_points: str) -> None:
    """Write package ``package`` (the wind plugin's code) and its dist-info into the folder ``site``."""
    pkg = site / package
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(PLUGIN_CODE)
    dist = site / f"{package}-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {package.replace('_', '-')}\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[lawine.systems]\n{entry_points}\n")
    (dist / "RECORD").write_text("")


@pytest.fixture
def plugin_dir(tmp_path):
    site = tmp_path / "site"
    _install(site, "lawine_wind", "wind = lawine_wind:Wind")
    return site


def test_a_plugin_cannot_take_over_a_built_in_name(tmp_path, make_scene, monkeypatch):
    """A plugin that registers ``gravity`` too: the scene still gets the built-in gravity (whatever
    order the packages are found in), and ``lawine systems`` names the ignored registration."""
    site = tmp_path / "site"
    _install(site, "lawine_wind", "gravity = lawine_wind:Wind")
    r = run_lawine("systems", env={"PYTHONPATH": str(site)})
    assert r.returncode == 0, r.stderr
    gravity = [line for line in r.stdout.splitlines() if line.startswith("gravity")]
    assert len(gravity) == 2 and "[lawine]" in gravity[0]
    assert "lawine-wind also registers 'gravity' (lawine_wind:Wind): ignored" in gravity[1]
    monkeypatch.syspath_prepend(str(site))
    refresh()
    try:
        from systems.gravity import Gravity

        assert load_system("gravity") is Gravity
        s = make_scene("[systems.gravity]\n[systems.integrate]\n[[entities]]\nname = \"p\"\n"
                       "particles = { position = [[0.0, 0.0, 0.0]] }\n")
        assert type(s.schedule.by_name["gravity"].system) is Gravity
    finally:
        monkeypatch.undo()
        sys.modules.pop("lawine_wind", None)
        refresh()


def test_a_name_two_plugins_register_is_refused_naming_both(tmp_path):
    site = tmp_path / "site"
    _install(site, "lawine_wind", "wind = lawine_wind:Wind")
    _install(site, "other_wind", "wind = other_wind:Wind")
    scene = tmp_path / "wind.toml"
    scene.write_text(SCENE)
    r = run_lawine("run", str(scene), env={"PYTHONPATH": str(site)})
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "systems.wind" in r.stderr and "lawine-wind (lawine_wind:Wind)" in r.stderr
    assert "other-wind (other_wind:Wind)" in r.stderr


def test_installed_plugin_runs_from_a_scene(plugin_dir, tmp_path):
    scene = tmp_path / "wind.toml"
    scene.write_text(SCENE)
    out = tmp_path / "run.npz"
    r = run_lawine("run", str(scene), "--out", str(out), env={"PYTHONPATH": str(plugin_dir)})
    assert r.returncode == 0, r.stderr
    x = np.load(out)["position"][0, 0]
    # a = 2 m/s^2 for 1 s from rest: x = a t^2 / 2 = 1 m (integrate is exact)
    assert x == pytest.approx(1.0, rel=1e-12)


def test_plugin_is_listed_with_its_distribution(plugin_dir):
    r = run_lawine("systems", env={"PYTHONPATH": str(plugin_dir)})
    assert r.returncode == 0, r.stderr
    line = next(line for line in r.stdout.splitlines() if line.startswith("wind"))
    assert "forces" in line and "Constant sideways push" in line and "[lawine-wind]" in line


def test_plugin_in_process_via_entry_point(plugin_dir, make_scene, monkeypatch):
    monkeypatch.syspath_prepend(str(plugin_dir))
    refresh()
    try:
        s = make_scene(SCENE)
        s.step(100)
        assert s.snapshot()["position"][0, 0] == pytest.approx(1.0, rel=1e-12)
    finally:
        monkeypatch.undo()
        sys.modules.pop("lawine_wind", None)
        refresh()


def test_dotted_path_names_a_class_without_an_entry_point(make_scene):
    s = make_scene("""
[systems.k]
system = "probes:Kick"
strength = 0.0
[[entities]]
name = "p"
particles = { position = [[0.0, 0.0, 0.0]] }
""")
    assert type(s.schedule.by_name["k"].system).__name__ == "Kick"


@pytest.mark.parametrize(
    ("target", "message"),
    [
        ("probes:NOT_A_SYSTEM", "not a lawine system class"),
        ("probes:NotASystem", "not a lawine system class"),
        ("no_such_module_xyz:Thing", "cannot import system"),
        ("probes:Missing", "cannot import system"),
        ("probes:BadStage", "'probes:BadStage': its stage 'physics' is not one of lawine's (spawn, forces,"),
        ("probes:QueryNotATuple", "its query must be a tuple of component classes"),
        ("probes:BeforeAString", "its before must be a tuple of system or set names"),
        ("probes:KindNotAKind", "its param 'k' has kind 3, not an engine kind"),
        ("probes:DefaultOutOfBounds", "the default of its param 'k' is not valid: expected a number >= 0"),
        ("probes:ParamHidesProcess", "its param 'process' would hide the System attribute of that name"),
    ],
)
def test_bad_plugin_paths_are_refused(make_scene, target, message):
    with pytest.raises(SceneError) as err:
        make_scene(f'[systems.x]\nsystem = "{target}"\n')
    (problem,) = err.value.problems
    assert problem.key == "systems.x.system" and message in problem.message


def test_a_module_next_to_the_scene_can_be_named_without_packaging(tmp_path):
    """``system = "mywind:Wind"`` with mywind.py beside the scene file, run from another folder."""
    (tmp_path / "mywind.py").write_text(PLUGIN_CODE)
    scene = tmp_path / "wind.toml"
    scene.write_text(SCENE.replace("[systems.wind]", '[systems.wind]\nsystem = "mywind:Wind"'))
    out = tmp_path / "run.npz"
    r = run_lawine("run", str(scene), "--out", str(out), cwd=tmp_path.parent)
    assert r.returncode == 0, r.stderr
    assert np.load(out)["position"][0, 0] == pytest.approx(1.0, rel=1e-12)  # x = a t^2 / 2, a = 2, t = 1


def test_a_module_next_to_the_scene_shadowed_by_another_of_its_name_is_refused(tmp_path):
    (tmp_path / "probes.py").write_text(PLUGIN_CODE)  # tests/probes.py is on the import path too
    scene = tmp_path / "wind.toml"
    scene.write_text(SCENE.replace("[systems.wind]", '[systems.wind]\nsystem = "probes:Wind"'))
    r = run_lawine("run", str(scene), env={"PYTHONPATH": str(ROOT / "tests")})
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "the 'probes' next to the scene is shadowed by the module 'probes' from" in r.stderr


def test_unknown_registered_name_lists_known_ones():
    with pytest.raises(PluginError, match=r"unknown system 'warp'.*gravity"):
        load_system("warp")


def test_plugin_that_raises_on_import_is_a_clear_error(tmp_path, monkeypatch, make_scene):
    (tmp_path / "explodes.py").write_text("raise RuntimeError('boom')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(SceneError, match="importing system 'explodes:X' failed: RuntimeError: boom"):
        make_scene('[systems.x]\nsystem = "explodes:X"\n')


def test_builtin_systems_are_registered_through_the_same_group():
    import importlib.metadata

    names = {ep.name for ep in importlib.metadata.entry_points(group="lawine.systems") if ep.dist.name == "lawine"}
    assert {"gravity", "integrate"} <= names



@pytest.mark.parametrize(
    ("target", "message"),
    [("probes:BrokenInit", "cannot start: ValueError: bad plugin constructor"),
     ("probes:BrokenSetup", "setup failed: KeyError: 'missing thing'")],
)
def test_plugin_that_raises_while_building_is_a_scene_error_and_leaves_no_world(make_scene, target, message):
    import esper

    worlds = set(esper.list_worlds())
    with pytest.raises(SceneError) as err:
        make_scene(f'[systems.x]\nsystem = "{target}"\n')
    (problem,) = err.value.problems
    assert problem.key == "systems.x" and problem.message == message
    assert set(esper.list_worlds()) == worlds and esper.current_world == "default"


def test_a_closed_scene_refuses_to_run(make_scene):
    s = make_scene('[[entities]]\nname = "p"\nparticles = { position = [[0.0, 0.0, 0.0]] }\n')
    s.close()
    with pytest.raises(RuntimeError, match="closed"):
        s.step()


def test_a_list_default_is_handed_over_as_a_written_value_would_be(make_scene):
    """Vec(3) gives a float64 array for a value written in the scene; its default must be one too."""
    import probes

    probes.VectorDefault.seen.clear()
    s = make_scene('[systems.x]\nsystem = "probes:VectorDefault"\n[systems.y]\nsystem = "probes:VectorDefault"\n'
                   'v = [0.0, 0.0, 2.0]\n')
    s.step(1)
    given, written = probes.VectorDefault.seen
    assert isinstance(given, np.ndarray) and given.dtype == np.float64 and given.tolist() == [0.0, 0.0, 1.0]
    assert isinstance(written, np.ndarray) and written.tolist() == [0.0, 0.0, 2.0]


def test_a_class_ordering_that_contradicts_the_stages_is_refused(make_scene):
    """In a scene that has the system the class names (the class's constraints are about what is there)."""
    make_scene('[systems.x]\nsystem = "probes:AfterALaterStage"\n')
    with pytest.raises(SceneError, match=r"'x' \(stage forces\): its class AfterALaterStage asks to run after "
                                         r"'integrate' \(stage integrate\), against the stage order"):
        make_scene('[systems.x]\nsystem = "probes:AfterALaterStage"\n[systems.integrate]\n')


def test_a_converted_default_is_each_scenes_own(make_scene):
    """A system doubling its Vec default in place: each instance, in each scene, starts from [0, 0, 1]."""
    import probes

    probes.Doubler.seen.clear()
    for name in ("a.toml", "b.toml"):
        make_scene('[systems.x]\nsystem = "probes:Doubler"\n[systems.y]\nsystem = "probes:Doubler"\n', name=name)
    assert [v.tolist() for v in probes.Doubler.seen] == [[0.0, 0.0, 2.0]] * 4


def test_a_subclass_of_a_loaded_plugin_loads_and_tuple_defaults_are_accepted(make_scene):
    make_scene('[systems.x]\nsystem = "probes:VectorDefault"\n[systems.y]\nsystem = "probes:VectorChild"\n')
    make_scene('[systems.y]\nsystem = "probes:VectorChild"\n[systems.x]\nsystem = "probes:VectorDefault"\n',
               name="other.toml")
    make_scene('[systems.t]\nsystem = "probes:TupleDefault"\n', name="tuple.toml")


def test_a_class_ordering_against_the_players_frame_systems_is_refused_as_play_refuses_it(make_scene):
    """A forces class asking to run after render: validate and run refuse it as play does, though
    render is absent there."""
    with pytest.raises(SceneError, match=r"'x' \(stage forces\): its class AfterRender asks to run after 'render' "
                                         r"\(stage render, added by lawine play\)"):
        make_scene('[systems.x]\nsystem = "probes:AfterRender"\n')


@pytest.mark.parametrize(("target", "message"), [
    ("probes:ShortTupleDefault", "the default of its param 'v' is not valid: expected a list of 3 numbers"),
])
def test_a_tuple_default_is_checked_as_the_list_it_stands_for(make_scene, target, message):
    with pytest.raises(SceneError, match=message):
        make_scene(f'[systems.x]\nsystem = "{target}"\n')


def test_a_tuple_default_arrives_as_an_array_like_a_written_value(make_scene):
    import probes

    probes.TupleVector.seen.clear()
    s = make_scene('[systems.x]\nsystem = "probes:TupleVector"\n')
    s.step(1)
    (v,) = probes.TupleVector.seen
    assert isinstance(v, np.ndarray) and v.dtype == np.float64 and v.tolist() == [0.0, 1.0, 0.0]


def test_a_scalar_default_goes_through_its_kind_as_a_written_value_does(make_scene):
    """A custom converter upper-cases names: the default "ok" arrives as "OK", as a written "x" arrives
    as "X"; a Float default written as the int 2 arrives as the float 2.0."""
    import probes

    probes.ConvertedScalar.seen.clear()
    s = make_scene('[systems.x]\nsystem = "probes:ConvertedScalar"\n[systems.y]\nsystem = "probes:ConvertedScalar"\n'
                   'w = "x"\n')
    s.step(1)
    (w_default, k_default), (w_written, _) = probes.ConvertedScalar.seen
    assert (w_default, w_written) == ("OK", "X")
    assert isinstance(k_default, float) and k_default == 2.0


def test_a_system_without_a_docstring_of_its_own_has_no_description():
    """`lawine systems` lists each system's own docstring's first line; one without a docstring says so,
    instead of showing its base class's (System's own, for a plugin)."""
    from engine import System

    class Docless(System):
        name = "docless"
        stage = "forces"

        def process(self, dt):
            pass

    class Described(Docless):
        """Pushes things.

        More lines."""

    class Inherits(Described):
        pass

    assert Docless.description() == "(no description)"
    assert Described.description() == "Pushes things."
    assert Inherits.description() == "(no description)"
