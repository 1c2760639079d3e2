"""Schedule: stage order, before/after constraints, cycles, run conditions, switches, timing."""

import numpy as np
import probes
import pytest

from engine.errors import SceneError

HEADER = """
[scene]
dt = 0.01
"""

ONE_PARTICLE = """
[[entities]]
name = "p"
particles = { position = [[0.0, 0.0, 0.0]] }
"""


@pytest.fixture(autouse=True)
def clear_log():
    probes.LOG.clear()


def test_stages_run_in_fixed_order_whatever_the_listing(make_scene):
    s = make_scene(HEADER + """
[systems.late]
system = "probes:PostProbe"
[systems.early]
system = "probes:Probe"
""")
    s.step()
    assert probes.LOG == ["early", "late"]


def test_listing_order_breaks_ties_and_constraints_reorder(make_scene):
    s = make_scene(HEADER + """
[systems.a]
system = "probes:Probe"
[systems.b]
system = "probes:Probe"
[systems.c]
system = "probes:Probe"
before = ["a"]
""")
    s.step()
    assert probes.LOG == ["c", "a", "b"]
    assert s.schedule.names(["forces"]) == ["c", "a", "b"]


def test_cycle_is_an_error_naming_the_systems(make_scene):
    with pytest.raises(SceneError) as err:
        make_scene(HEADER + """
[systems.a]
system = "probes:Probe"
after = ["b"]
[systems.b]
system = "probes:Probe"
after = ["a"]
""")
    msg = str(err.value)
    assert "cycle" in msg and "a" in msg and "b" in msg and "systems" in msg


def test_unknown_name_in_a_scene_constraint_is_an_error(make_scene):
    with pytest.raises(SceneError, match="no system or set of that name"):
        make_scene(HEADER + """
[systems.a]
system = "probes:Probe"
after = ["nonexistent"]
""")


def test_contradicting_stage_order_is_an_error(make_scene):
    with pytest.raises(SceneError, match="cannot run before"):
        make_scene(HEADER + """
[systems.a]
system = "probes:PostProbe"
before = ["b"]
[systems.b]
system = "probes:Probe"
""")


def test_system_without_matching_entities_does_not_run(make_scene):
    s = make_scene(HEADER + """
[systems.col]
system = "probes:CollideProbe"
[[entities]]
name = "ghosts"
particles = { position = [[0.0, 0.0, 0.0]], collide = false }
""")
    s.step(3)
    assert probes.LOG == []
    assert s.schedule.by_name["col"].skipped == 3


def test_system_runs_when_query_matches_live_particles(make_scene):
    s = make_scene(HEADER + ONE_PARTICLE + """
[systems.col]
system = "probes:CollideProbe"
""")
    s.step(2)
    assert probes.LOG == ["col", "col"]
    # a block whose particles all died has nothing to do
    block = s.blocks()[0]
    block.kill(block.live("id") >= 0)
    s.step(1)
    assert probes.LOG == ["col", "col"]


def test_disable_and_reenable_at_runtime_keeps_state(make_scene):
    s = make_scene(HEADER + ONE_PARTICLE + """
[systems.gravity]
[systems.integrate]
""")
    s.step(10)
    y = s.snapshot()["position"][0, 1]
    s.schedule.set_enabled("gravity", False)
    v = s.snapshot()["velocity"][0].copy()
    s.step(10)
    # without gravity the particle keeps its velocity exactly
    assert (s.snapshot()["velocity"][0] == v).all()
    assert s.snapshot()["position"][0, 1] < y
    assert s.schedule.toggle("gravity") is True
    s.step(1)
    assert s.snapshot()["velocity"][0, 1] == pytest.approx(v[1] - 9.81 * s.dt, rel=1e-12)


def test_integrate_switched_off_and_on_applies_one_substep_of_gravity_not_the_backlog(make_scene):
    """Gravity adds g to the acceleration every substep, and integrate clears it as it applies it:
    switched off for 100 steps, integrate must not apply 100 steps of gravity when switched back on
    (dv = g dt in the next step, not 101 g dt)."""
    s = make_scene(HEADER + ONE_PARTICLE + """
[systems.gravity]
[systems.integrate]
""")
    s.step(5)
    s.schedule.set_enabled("integrate", False)
    s.step(100)
    v = s.snapshot()["velocity"][0].copy()
    s.schedule.set_enabled("integrate", True)
    s.step(1)
    assert s.snapshot()["velocity"][0, 1] - v[1] == pytest.approx(-9.81 * s.dt, rel=1e-12)


def test_scene_can_start_a_system_disabled(make_scene):
    s = make_scene(HEADER + """
[systems.a]
system = "probes:Probe"
enabled = false
""")
    s.step()
    assert probes.LOG == [] and "a" not in s.schedule.enabled_names()


def test_timing_recorded_per_system_and_summed_over_substeps(make_scene, monkeypatch):
    """With a clock that advances 1 ms at every reading, each run of a system reads 1 ms: a step of 4
    substeps gives it 4 ms (not the last substep's 1 ms), three steps 12 ms in total, 12 runs."""
    import time as clock_module

    ticks = iter(range(0, 10**12, 1_000_000))
    s = make_scene("""
[scene]
dt = 0.01
substeps = 4
[systems.gravity]
[systems.integrate]
""" + ONE_PARTICLE)
    monkeypatch.setattr(clock_module, "perf_counter_ns", lambda: next(ticks))
    s.step(3)
    e = s.schedule.by_name["gravity"]
    assert e.runs == 12 and e.last_ms == pytest.approx(4.0) and e.total_ms == pytest.approx(12.0)
    assert set(s.schedule.step_ms()) == {"gravity", "integrate"}


def test_sets_switch_all_their_members():
    from engine.schedule import Schedule, SystemEntry
    from engine.system import System

    class Dbg(System):
        name = "dbg"
        stage = "overlay"
        sets = ("debug",)

        def process(self, dt):
            probes.LOG.append("dbg")

    entries = [SystemEntry(Dbg(None), "d1", "overlay", ("debug",)), SystemEntry(Dbg(None), "d2", "overlay", ("debug",))]
    sched = Schedule(entries)
    sched.run_frame(0.0)
    assert probes.LOG == ["dbg", "dbg"]
    assert sched.toggle("debug") is False
    sched.run_frame(0.0)
    assert probes.LOG == ["dbg", "dbg"]
    sched.set_enabled("debug", True)
    sched.set_enabled("d2", False)
    sched.run_frame(0.0)
    assert probes.LOG == ["dbg", "dbg", "dbg"]
    with pytest.raises(KeyError):
        sched.toggle("nope")


def test_setup_problems_are_reported_as_scene_errors(make_scene):
    with pytest.raises(SceneError, match=r"systems\.picky\.max_dt: scene dt 0.01 s exceeds"):
        make_scene(HEADER + """
[systems.picky]
system = "probes:RejectsLargeDt"
""")


def test_a_class_constraint_finds_a_system_listed_under_another_name(make_scene):
    """Drag runs after gravity (its velocity-dependent force is solved with the gravity of the substep):
    with gravity listed after drag and named "g", quadratic drag still reaches the closed-form terminal
    speed sqrt(m g / c2), not above it."""
    import math

    s = make_scene("""
[scene]
dt = 0.01
[systems.drag]
quadratic = 0.1
[systems.g]
system = "gravity"
[systems.integrate]
[[entities]]
name = "p"
particles = { position = [[0.0, 1000.0, 0.0]], mass = 1.0 }
""")
    order = [e.name for e in s.schedule.fixed]
    assert order.index("g") < order.index("drag")
    s.step(2000)
    assert -s.snapshot()["velocity"][0, 1] == pytest.approx(math.sqrt(9.81 / 0.1), rel=1e-9)


@pytest.mark.parametrize("system", ["integrate", "gravity", "terrain", "narrowphase", "debug_bounds"])
def test_a_second_system_of_a_built_in_kind_is_an_error_naming_its_key(make_scene, system):
    with pytest.raises(SceneError, match=rf"systems\.again: a second {system} system \(the first is "
                                         rf"systems\.{system}\): a scene runs one"):
        make_scene(HEADER + f"""
[systems.{system}]
[systems.again]
system = "{system}"
""" + ONE_PARTICLE)


def test_a_plugin_on_a_unique_base_is_unique_with_it_and_one_on_a_shared_base_is_not(make_scene, tmp_path):
    """A subclass of Gravity next to [systems.gravity] would pull twice; two plugin overlays on the shared
    DebugOverlay base are two overlays."""
    (tmp_path / "kinds.py").write_text(
        "from systems.gravity import Gravity\nfrom systems.debug_overlay import DebugOverlay\n\n"
        "class MoreGravity(Gravity):\n    name = 'more_gravity'\n\n"
        "class Marker(DebugOverlay):\n    name = 'marker'\n\n    def draw(self, rc, view_proj):\n        pass\n")
    import sys

    sys.path.insert(0, str(tmp_path))
    try:
        with pytest.raises(SceneError, match=r"systems\.more: a second gravity system \(the first is "
                                             r"systems\.gravity\)"):
            make_scene(HEADER + '[systems.gravity]\n[systems.more]\nsystem = "kinds:MoreGravity"\n' + ONE_PARTICLE)
        s = make_scene(HEADER + '[systems.m1]\nsystem = "kinds:Marker"\n[systems.m2]\nsystem = "kinds:Marker"\n'
                       + ONE_PARTICLE)
        assert {"m1", "m2"} <= set(s.schedule.by_name)
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("kinds", None)


def test_a_system_ordered_after_its_own_kind_alone_is_an_error(make_scene):
    with pytest.raises(SceneError, match=r"system 'a' cannot run after itself"):
        make_scene(HEADER + '[systems.a]\nsystem = "probes:Probe"\nafter = ["probe"]\n' + ONE_PARTICLE)


def test_plugins_may_run_twice(make_scene):
    s = make_scene(HEADER + """
[systems.a]
system = "probes:Probe"
[systems.b]
system = "probes:Probe"
""" + ONE_PARTICLE)
    s.step()
    assert probes.LOG == ["a", "b"]


def test_a_system_ordered_after_a_set_it_alone_is_in_is_accepted(make_scene):
    s = make_scene(HEADER + '[systems.debug_grid]\nafter = ["debug"]\n' + ONE_PARTICLE)
    assert "debug_grid" in s.schedule.by_name


def test_a_subclass_saying_unique_is_still_of_its_bases_kind(make_scene, tmp_path):
    (tmp_path / "kinds2.py").write_text("from systems.gravity import Gravity\n\nclass MoreGravity(Gravity):\n"
                                        "    name = 'more_gravity'\n    unique = True\n")
    import sys

    sys.path.insert(0, str(tmp_path))
    try:
        with pytest.raises(SceneError, match=r"systems\.more: a second gravity system"):
            make_scene(HEADER + '[systems.gravity]\n[systems.more]\nsystem = "kinds2:MoreGravity"\n' + ONE_PARTICLE)
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("kinds2", None)


def test_a_system_querying_the_block_itself_does_not_run_while_it_is_empty(make_scene):
    """The default run condition: a block with live particles. A query of (ParticleBlock,) counts the
    block itself: with every particle killed, the system is skipped."""
    probes.LOG.clear()
    s = make_scene(HEADER + ONE_PARTICLE + '[systems.b]\nsystem = "probes:BlockProbe"\n')
    s.step(2)
    assert probes.LOG == ["b", "b"]
    block = s.blocks()[0]
    block.kill(np.ones(block.count, dtype=bool))
    s.step(3)
    assert probes.LOG == ["b", "b"] and s.schedule.by_name["b"].skipped == 3


@pytest.mark.parametrize(("target", "message"), [
    ("probes:Exits", "systems.x: failed while running: SystemExit: plugin quit"),
    ("probes:RaisesLawineError", "systems.x: something wrong"),
])
def test_a_system_that_exits_or_raises_lawines_error_is_named(make_scene, target, message):
    from engine.errors import SystemFailedError

    s = make_scene(HEADER + ONE_PARTICLE + f'[systems.x]\nsystem = "{target}"\n')
    with pytest.raises(SystemFailedError) as err:
        s.step(1)
    assert message in str(err.value)


@pytest.mark.parametrize("other", ["debug", "render", "interpolate"])
def test_ordering_against_the_players_frame_systems_is_no_error_where_they_are_absent(make_scene, other):
    """lawine play adds render, hud and the debug overlays; a scene ordering its overlay after them
    validates and runs headless too (nothing to order there), while a name nobody has is refused."""
    make_scene(HEADER + f'[systems.o]\nsystem = "probes:OverlayProbe"\nafter = ["{other}"]\n')
    with pytest.raises(SceneError, match="the scene has no system or set of that name"):
        make_scene(HEADER + '[systems.o]\nsystem = "probes:OverlayProbe"\nafter = ["nosuch"]\n')


@pytest.mark.parametrize(("table", "message"), [
    ('[systems.o]\nsystem = "probes:OverlayProbe"\nafter = ["hud"]\n',
     r"'o' \(stage overlay\) cannot run after 'hud' \(stage hud, added by lawine play\)"),
    ('[systems.gravity]\nafter = ["render"]\n',
     r"'gravity' \(stage forces\) cannot run after 'render' \(stage render, added by lawine play\)"),
])
def test_ordering_against_the_players_frame_systems_keeps_the_stage_order(make_scene, table, message):
    """Where play would refuse the order (an overlay after the HUD, a force after the renderer), so do
    validate and run, though those systems are absent there."""
    with pytest.raises(SceneError, match=message):
        make_scene(HEADER + table)


@pytest.mark.parametrize(("table", "message"), [
    ('[systems.gravity]\nafter = ["debug"]\n',
     "systems.gravity.after: system 'gravity' (stage forces) cannot run after 'debug' (stage overlay, added by "
     "lawine play)"),
    ('[systems.gravity]\nafter = ["debug_bounds"]\n',
     "systems.gravity.after: system 'gravity' (stage forces) cannot run after 'debug_bounds' (stage overlay, added "
     "by lawine play)"),
])
def test_a_stage_order_problem_against_the_frame_systems_is_one_line_played_or_not(tmp_path, table, message):
    """Ordering a force after the debug set: one problem, said alike by validate and run (the overlays
    absent) and by play (which adds all eight of them: it said one line per overlay, worded otherwise)."""
    from engine.player import load_spec
    from engine.scene import Scene

    path = tmp_path / "o.toml"
    path.write_text(HEADER + table)
    for build in (lambda: Scene.load(path), lambda: Scene(load_spec(path))):
        with pytest.raises(SceneError) as err:
            build()
        assert [str(p) for p in err.value.problems] == [f"{path}: {message}"]


@pytest.mark.parametrize("table", [
    '[systems.debug_velocity]\nafter = ["debug_grid"]\nbefore = ["debug_grid"]\n',
    '[systems.o]\nsystem = "probes:OverlayProbe"\nafter = ["debug"]\nbefore = ["debug_grid"]\n',
    '[systems.debug_velocity]\nafter = ["debug_grid"]\nbefore = ["debug_bounds"]\n'
    '[systems.debug_bounds]\nbefore = ["debug_grid"]\n',
])
def test_a_cycle_through_a_frame_system_play_adds_is_refused_without_play_too(tmp_path, table):
    """An ordering cycle that closes through an overlay lawine play adds (absent from the scene file):
    play refuses it, and so must validate and run (they said ok, and the scene then failed to play)."""
    from engine.player import load_spec
    from engine.scene import Scene

    path = tmp_path / "c.toml"
    path.write_text(HEADER + table)
    for build in (lambda: Scene.load(path), lambda: Scene(load_spec(path))):
        with pytest.raises(SceneError, match=r"systems: ordering cycle in stage 'overlay': .*debug_grid"):
            build()


@pytest.mark.parametrize(("name", "cls"), [("render", "gravity"), ("debug_bounds", "drag"),
                                           ("hud", "probes:OverlayProbe")])
def test_a_system_named_like_a_frame_system_play_adds_but_of_another_stage_is_refused(make_scene, name, cls):
    """A gravity named render: play adds no render under a name the scene has taken, so the scene played
    with nothing drawn, and no command said why. Refused at the name, as validate, run and play build."""
    with pytest.raises(SceneError, match=rf"systems\.{name}: '{name}' is the name of the \w+-stage system "
                                         rf"lawine play adds .* give \[systems\.{name}\] another name"):
        make_scene(HEADER + f'[systems.{name}]\nsystem = "{cls}"\n' + ONE_PARTICLE)


def test_a_frame_systems_name_is_free_when_the_scene_runs_that_system_under_another(make_scene):
    """The scene runs lawine's Render as my_render: play adds none, so a system named render loses
    nothing (the check is for the system play would leave out)."""
    s = make_scene(HEADER + '[systems.render]\nsystem = "gravity"\n[systems.my_render]\nsystem = "render"\n'
                   + ONE_PARTICLE)
    assert s.schedule.by_name["render"].stage == "forces"
    s.close()


def test_an_overlay_of_ones_own_may_take_the_name_of_one_play_adds(make_scene):
    """A system of that stage under that name stands in for lawine's (play then adds none)."""
    s = make_scene(HEADER + '[systems.debug_bounds]\nsystem = "probes:OverlayProbe"\n' + ONE_PARTICLE)
    assert s.schedule.by_name["debug_bounds"].stage == "overlay"
    s.close()


def test_the_player_orders_an_overlay_after_the_debug_set(tmp_path):
    from engine.player import load_spec
    from engine.scene import Scene

    path = tmp_path / "o.toml"
    path.write_text(HEADER + '[systems.o]\nsystem = "probes:OverlayProbe"\nafter = ["debug"]\n')
    scene = Scene(load_spec(path))
    try:
        names = [e.name for e in scene.schedule.frame]
        assert all(names.index("o") > names.index(n) for n in names if n.startswith("debug_"))
    finally:
        scene.close()


def test_a_kind_name_orders_a_system_after_the_others_of_its_kind(make_scene):
    """w (a probe) after "probe", the kind: it runs after v, the other probe, and is not refused for
    naming its own kind (only a name that stands for itself alone is)."""
    probes.LOG.clear()
    s = make_scene(HEADER + '[systems.w]\nsystem = "probes:Probe"\nafter = ["probe"]\n'
                   '[systems.v]\nsystem = "probes:Probe"\n')
    s.step(1)
    assert probes.LOG == ["v", "w"]
    with pytest.raises(SceneError, match="cannot run after itself"):
        make_scene(HEADER + '[systems.w]\nsystem = "probes:Probe"\nafter = ["probe"]\n')


def test_every_unknown_name_in_the_scenes_constraints_is_reported_at_its_key(make_scene):
    """One problem per name, at the key that wrote it (not one for the whole of [systems])."""
    with pytest.raises(SceneError) as err:
        make_scene(HEADER + '[systems.gravity]\nafter = ["wind"]\n[systems.drag]\nbefore = ["storm", "gravty"]\n'
                   '[systems.integrate]\nafter = ["gravity"]\n' + ONE_PARTICLE)
    assert [(p.key, p.message) for p in err.value.problems] == [
        ("systems.gravity.after", "system 'gravity' wants to run after 'wind', but the scene has no system or set "
                                  "of that name"),
        ("systems.drag.before", "system 'drag' wants to run before 'storm', but the scene has no system or set of "
                                "that name"),
        ("systems.drag.before", "system 'drag' wants to run before 'gravty', but the scene has no system or set of "
                                "that name; did you mean 'gravity'?"),
    ]


def test_a_cycle_says_which_of_its_orders_the_scene_wrote_and_which_a_class_asks_for(make_scene):
    """Drag's class runs it after gravity; the scene asking gravity to run after drag closes a cycle."""
    with pytest.raises(SceneError) as err:
        make_scene(HEADER + '[systems.gravity]\nafter = ["drag"]\n[systems.drag]\n' + ONE_PARTICLE)
    (problem,) = err.value.problems
    assert problem.key == "systems"
    assert problem.message == ("ordering cycle in stage 'forces': gravity -> drag -> gravity (gravity before drag: "
                               "class Drag's own after (systems.drag); drag before gravity: systems.gravity.after)")


def test_a_class_constraint_against_the_stage_order_is_reported_at_its_system(make_scene):
    with pytest.raises(SceneError) as err:
        make_scene(HEADER + '[systems.x]\nsystem = "probes:AfterALaterStage"\n[systems.integrate]\n'
                   '[systems.o]\nsystem = "probes:OverlayProbe"\nafter = ["hud"]\n')
    assert [p.key for p in err.value.problems] == ["systems.x", "systems.o.after"]


def test_set_enabled_takes_a_bool_only(make_scene):
    s = make_scene(HEADER + ONE_PARTICLE + "[systems.gravity]\n[systems.integrate]\n")
    with pytest.raises(TypeError, match=r"set_enabled\('gravity', \.\.\.\): expected True or False, found 'no'"):
        s.schedule.set_enabled("gravity", "no")
    assert s.schedule.by_name["gravity"].enabled is True
    s.schedule.set_enabled("gravity", np.False_)
    assert s.schedule.by_name["gravity"].enabled is False


def test_is_enabled_takes_a_name_as_set_enabled_does(make_scene):
    """By name: a system is on when it and every set it is in are on; a set's name gives its switch."""
    s = make_scene(HEADER + ONE_PARTICLE + "[systems.gravity]\n[systems.integrate]\n[systems.debug_grid]\n")
    assert s.schedule.by_name["debug_grid"].sets == ("debug",)
    assert s.schedule.is_enabled("gravity") and s.schedule.is_enabled("debug_grid") and s.schedule.is_enabled("debug")
    s.schedule.set_enabled("debug", False)
    assert not s.schedule.is_enabled("debug_grid") and not s.schedule.is_enabled("debug")
    assert s.schedule.by_name["debug_grid"].enabled  # (its own switch is still on)
    s.schedule.set_enabled("gravity", False)
    assert not s.schedule.is_enabled("gravity")
    with pytest.raises(KeyError, match="no system or set named 'nope'"):
        s.schedule.is_enabled("nope")
