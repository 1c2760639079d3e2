"""Scene validation: every problem is collected, with file, key path, expected and found."""

from pathlib import Path

import pytest

from engine import Scene, SceneError
from engine.scenefile import parse_scene

GOOD = """
[scene]
name = "ok"
dt = 0.01
[systems.gravity]
[systems.integrate]
[[entities]]
name = "p"
particles = { position = [[0.0, 1.0, 0.0]], radius = 0.1, mass = 1.0 }
"""


def problems(text: str, path: str = "bad.toml") -> list[str]:
    with pytest.raises(SceneError) as err:
        spec = parse_scene(text, path)
        Scene(spec).close()
    return [str(p) for p in err.value.problems]


def test_good_scene_parses():
    spec = parse_scene(GOOD, "good.toml")
    assert spec.settings["dt"] == 0.01 and [s.name for s in spec.systems] == ["gravity", "integrate"]


def test_a_bound_that_allows_inf_says_so():
    """merge.max_radius defaults to inf (no limit): its message must not promise a finite number."""
    (msg,) = problems("[systems.broadphase]\n[systems.merge]\nmax_radius = -1.0\n")
    assert msg == "bad.toml: systems.merge.max_radius: expected a number > 0 (inf allowed), found -1.0"


def test_malformed_toml_names_file_and_position():
    (msg,) = problems("[scene\nname = 1", "broken.toml")
    assert msg.startswith("broken.toml: not valid TOML") and "line 1" in msg


def test_every_problem_is_reported_at_once():
    msgs = problems("""
[scene]
dt = -0.01
substeps = 0
nmae = "typo"
[systems.gravty]
[systems.integrate]
scheme = "rk4"
[[entities]]
name = "p"
particles = { position = [[0.0, 1.0, 0.0]], radius = -1.0, mass = 0.0, restitution = 1.5 }
[[entities]]
name = "q"
spaceship = { warp = 9 }
""")
    text = "\n".join(msgs)
    for key in (
        "scene.dt", "scene.substeps", "scene.nmae", "systems.gravty", "systems.integrate.scheme",
        "entities[0].particles.radius", "entities[0].particles.mass", "entities[0].particles.restitution",
        "entities[1].spaceship",
    ):
        assert f"bad.toml: {key}:" in text, key
    assert len(msgs) == 9
    assert "expected a number > 0 and <= 1, found -0.01" in text
    assert "unknown key" in text and "unknown system 'gravty'" in text


@pytest.mark.parametrize(
    ("snippet", "key", "expected"),
    [
        ("dt = nan", "scene.dt", "found nan"),
        ("dt = inf", "scene.dt", "found inf"),
        ("dt = 0.0", "scene.dt", "> 0"),
        ("dt = 5.0", "scene.dt", "<= 1"),
        ('dt = "fast"', "scene.dt", "found 'fast'"),
        ("gravity = [0.0, nan, 0.0]", "scene.gravity", "list of 3"),
        ("gravity = [0.0, -9.81]", "scene.gravity", "list of 3"),
        ("gravity = [0.0, -1e300, 0.0]", "scene.gravity", "list of 3 numbers >= -1e+06 and <= 1e+06"),
        ("seed = -1", "scene.seed", ">= 0"),
        ("substeps = 1.5", "scene.substeps", "an integer"),
    ],
)
def test_bad_scene_settings(snippet, key, expected):
    msgs = problems(f"[scene]\n{snippet}\n")
    assert any(m.startswith(f"bad.toml: {key}:") and expected in m for m in msgs), msgs


@pytest.mark.parametrize(
    ("particles", "key", "expected"),
    [
        ("position = [[0.0, nan, 0.0]]", "position[0]", "finite"),
        ("position = [[0.0, 1.0]]", "position[0]", "row of 3"),
        ("position = []", "position", "list of"),
        ("position = [[0.0, 0.0, 0.0]], mass = -2.0", "mass", "> 0"),
        # 1/m of a subnormal mass is infinite: refused, not NaN in the first contact
        ("position = [[0.0, 0.0, 0.0]], mass = 1e-320", "mass", "expected a finite mass of at least 1e-20 kg"),
        ("position = [[0.0, 0.0, 0.0]], density = 1e-320", "density", "density and radius give a mass of"),
        # m v^2 / 2 of a mass near the float range is infinite: refused, not energies of inf and NaN later
        ("position = [[0.0, 0.0, 0.0]], mass = 1e308", "mass", "1e+308 kg for 1 particle(s); expected a finite "
                                                               "mass of at least 1e-20 kg and at most 1e+15 kg"),
        ("position = [[0.0, 0.0, 0.0]], radius = 0.5, density = 1e300", "density", "density and radius give a "
                                                                                   "mass of 5.2"),
        ("position = [[0.0, 0.0, 0.0]], radius = 0.0", "radius", "> 0"),
        ("position = [[0.0, 0.0, 0.0]], radius = inf", "radius", "found inf"),
        ("position = [[0.0, 0.0, 0.0]], friction = -0.1", "friction", ">= 0"),
        ("position = [[0.0, 0.0, 0.0]], mass = 1.0, density = 2.0", "mass", "not both"),
        ("position = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], radius = [0.1, 0.2, 0.3]", "radius", "one value per particle"),
        ("position = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], velocity = [[0.0, 0.0, 0.0]] ", None, None),
        ("velocity = [[0.0, 0.0, 0.0]]", "position", "missing"),
    ],
)
def test_bad_particles(particles, key, expected):
    text = f'[scene]\n[[entities]]\nname = "p"\nparticles = {{ {particles} }}\n'
    if key is None:  # a single velocity row broadcasts: valid
        Scene(parse_scene(text, "bad.toml")).close()
        return
    msgs = problems(text)
    assert any(m.startswith(f"bad.toml: entities[0].particles.{key}:") and expected in m for m in msgs), msgs


def test_wrong_table_types():
    msgs = problems('scene = 3\nsystems = "gravity"\nentities = { a = 1 }\nextra = 1\n')
    text = "\n".join(msgs)
    assert "bad.toml: scene: expected a table" in text
    assert "bad.toml: systems: expected a table" in text
    assert "bad.toml: entities: expected an array" in text
    assert "bad.toml: extra: unknown top-level key" in text


def test_duplicate_entity_names_and_empty_entities():
    msgs = problems('[[entities]]\nname = "a"\nparticles = { position = [[0.0,0.0,0.0]] }\n'
                    '[[entities]]\nname = "a"\nparticles = { position = [[0.0,0.0,0.0]] }\n'
                    '[[entities]]\nname = "b"\n')
    text = "\n".join(msgs)
    assert "entities[1].name: duplicate entity name 'a'" in text
    assert "entities[2]: entity 'b' has no component tables" in text


@pytest.mark.parametrize(("entities", "said"), [
    ('{}, { name = "entity0" }', "entities[1].name: duplicate entity name 'entity0': entities[0] has no name and "
                                  "is called 'entity0' by default; name one of them otherwise"),
    ('{ name = "entity1" }, {}', "entities[1].name: no name, and its default 'entity1' is the name of entities[0]: "
                                  "give this entity a name"),
])
def test_a_written_entity_name_that_clashes_with_a_default_says_so(tmp_path, entities, said):
    """An entry without a name is entity<i>: a clash with it says so, not only "duplicate name"."""
    from engine.scenefile import read_scene

    path = tmp_path / "n.toml"
    path.write_text(f"entities = [{entities}]\n")
    with pytest.raises(SceneError) as err:
        read_scene(path)
    assert said in str(err.value)


def test_system_common_keys_are_checked():
    msgs = problems('[systems.gravity]\nenabled = "yes"\nafter = 3\n')
    text = "\n".join(msgs)
    assert "systems.gravity.enabled: expected true or false" in text
    assert "systems.gravity.after: expected a list of strings" in text


@pytest.mark.parametrize(("table", "keys"), [
    ('terrain = { function = "slope", size = [10.0, 10.3], cell = 0.5, wavelength = 0.1, bumpiness = 1.0 }',
     ["terrain.wavelength", "terrain.size"]),
    ("emitter = { count = 10, polygon = [[0, 0], [1, 1], [1, 0], [0, 1]], y = [0, 1], layout = \"lattice\", "
     "spacing = 0.01, radius = 0.2, mass = 1.0, density = 100.0 }",
     ["emitter.polygon", "emitter.mass", "emitter.spacing"]),
])
def test_the_problems_of_one_terrain_or_emitter_table_are_said_together(table, keys):
    # (the first hid the others: each fix revealed the next)
    msgs = problems(f'[[entities]]\nname = "e"\n{table}\n')
    assert [m.split(": ")[1] for m in msgs] == [f"entities[0].{k}" for k in keys], msgs


@pytest.mark.parametrize(("value", "found"), [("5", "5"), ('""', "''")])
@pytest.mark.parametrize("table", ["w", "drag"])
def test_a_bad_system_value_is_its_one_problem(value, found, table):
    # (it also said the table's name was an unknown system, or checked the table's keys against the
    # built-in system of that name, which nobody asked for)
    msgs = problems(f"[systems.{table}]\nsystem = {value}\naccel = 2\n")
    assert msgs == [f"bad.toml: systems.{table}.system: expected a non-empty string, found {found}"], msgs


@pytest.mark.parametrize(
    ("keys", "where", "expected"),
    [
        ({"gravity": "F1"}, "systems.gravity.key", "'F1' is the player's own key (particle bounding boxes)"),
        ({"gravity": "space"}, "systems.gravity.key", "'space' is the player's own key"),
        ({"gravity": "w", "integrate": "W"}, "systems.integrate.key", "'W' already toggles systems.gravity"),
        ({"gravity": "LSHIFT"}, "systems.gravity.key", "'LSHIFT' is the player's own key (pan with the left mouse"),
        ({"gravity": "rshift"}, "systems.gravity.key", "'rshift' is the player's own key"),
        ({"gravity": "HASH", "integrate": "pound"}, "systems.integrate.key",  # (pyglet: one key, two names)
         "'pound' already toggles systems.gravity"),
        ({"gravity": "NOSUCHKEY"}, "systems.gravity.key", "'NOSUCHKEY' is not a key name"),
        ({"gravity": "ctrl+w"}, "systems.gravity.key", "'ctrl+w' is not a key name"),
    ],
)
def test_bad_system_keys(keys, where, expected):
    text = GOOD
    for name, key in keys.items():
        text = text.replace(f"[systems.{name}]", f"[systems.{name}]\nkey = {key!r}".replace("'", '"'))
    msgs = problems(text)
    assert len(msgs) == 1 and msgs[0].startswith(f"bad.toml: {where}: {expected}"), msgs


def test_system_keys_are_spelt_as_the_player_receives_them():
    text = GOOD.replace("[systems.gravity]", '[systems.gravity]\nkey = "g"').replace(
        "[systems.integrate]", '[systems.integrate]\nkey = "1"')
    s = Scene(parse_scene(text, "keys.toml"))
    assert s.key_bindings == {"G": "gravity", "_1": "integrate"}  # pyglet's symbol_string spelling
    s.close()


def test_missing_scene_file(tmp_path):
    with pytest.raises(SceneError, match="scene file not found"):
        Scene.load(tmp_path / "nope.toml")


def test_gravity_vector_and_defaults():
    spec = parse_scene("[scene]\ngravity = [0.0, -1.62, 0.0]\n[systems.gravity]\n", "moon.toml")
    assert list(spec.settings["gravity"]) == [0.0, -1.62, 0.0]
    assert spec.settings["substeps"] == 1 and spec.settings["seed"] == 0


def test_a_byte_order_mark_before_the_scene_is_skipped(tmp_path):
    from engine.scenefile import read_scene

    path = tmp_path / "bom.toml"
    path.write_bytes("\ufeff[scene]\nname = \"bom\"\ndt = 0.01\n[systems.gravity]\n".encode())
    assert read_scene(path).settings["name"] == "bom"


@pytest.mark.parametrize(
    ("text", "key", "expected"),
    [
        # an emitter region near the float range (its random and lattice placement overflowed)
        ('[[entities]]\nname = "e"\nemitter = { count = 5, box = { min = [-1e308, 1.0, -1e308], '
         'max = [1e308, 2.0, 1e308] } }\n', "entities[0].emitter.box.min", "numbers >= -1e+09 and <= 1e+09"),
        ('[[entities]]\nname = "e"\nemitter = { count = 5, layout = "lattice", box = { min = [0.0, 1.0, 0.0], '
         'max = [1e300, 2.0, 1.0] } }\n', "entities[0].emitter.box.max", "numbers >= -1e+09 and <= 1e+09"),
        # terrain heights that would overflow
        ('[[entities]]\nname = "g"\nterrain = { function = "slope", bumpiness = 1e308 }\n',
         "entities[0].terrain.bumpiness", "a number >= 0 and <= 1e+06"),
        ('[[entities]]\nname = "g"\nterrain = { function = "flat", height = 1e308 }\n',
         "entities[0].terrain.height", "a number >= -1e+09 and <= 1e+09"),
        ('[[entities]]\nname = "g"\nterrain = { function = "flat", height = 9e8, offset = [0.0, 4e7, 0.0] }\n',
         None, None),  # (within the bounds: fine)
        # each key within its bounds, the heights together past the bound a DEM's have (1e9 m)
        ('[[entities]]\nname = "g"\nterrain = { function = "flat", height = 9e8, offset = [0.0, 9e8, 0.0] }\n',
         "entities[0].terrain.offset", "the terrain's heights reach 1.8e+09 m, beyond 1e+09 m"),
        # integers too large for a float in the emitter's own kinds
        ('[[entities]]\nname = "e"\nemitter = { count = 5, radius = 1' + "0" * 400 + ', box = { min = [0.0, 0.0, 0.0], '
         'max = [1.0, 1.0, 1.0] } }\n', "entities[0].emitter.radius", "a number > 0 and <= 10000"),
        ('[[entities]]\nname = "e"\nemitter = { count = 5, friction = 1' + "0" * 400 + ', box = { min = [0.0, 0.0, '
         '0.0], max = [1.0, 1.0, 1.0] } }\n', "entities[0].emitter.friction", "a number >= 0"),
        ('[[entities]]\nname = "e"\nemitter = { count = 5, radius = { uniform = [1, 1' + "0" * 400 + '] }, '
         'box = { min = [0.0, 0.0, 0.0], max = [1.0, 1.0, 1.0] } }\n', "entities[0].emitter.radius.uniform",
         "a list of two finite numbers"),
        # drag past the float range, wind faster than anything
        ('[systems.drag]\nquadratic = 1e289\n', "systems.drag.quadratic", "a number >= 0 and <= 1e+12"),
        ('[systems.drag]\nwind = [1e308, 0.0, 0.0]\n', "systems.drag.wind", "numbers >= -100000 and <= 100000"),
        # the coefficients drag derives (c2 = rho Cd pi r^2 / 2, c1 = 6 pi mu r): NaN in step 1 before
        ('[systems.drag]\ncd = 1e300\nair_density = 1e300\n', "systems.drag.cd", "a number >= 0 and <= 1000"),
        ('[systems.drag]\ncd = 0.47\nair_density = 1e300\n', "systems.drag.air_density",
         "a number >= 0 and <= 100000"),
        ('[systems.drag]\nviscosity = 1e300\n', "systems.drag.viscosity", "a number >= 0 and <= 1e+06"),
        # bumps of a wavelength near zero: x / wavelength overflows, the heights are NaN
        ('[[entities]]\nname = "g"\nterrain = { function = "slope", bumpiness = 1.0, wavelength = 1e-310 }\n',
         "entities[0].terrain.wavelength", "a number >= 1e-06 and <= 1e+09"),
        ('[[entities]]\nname = "e"\nemitter = { count = 5, velocity = [9e4, 0.0, 0.0], velocity_jitter = 2e4, '
         'box = { min = [0.0, 0.0, 0.0], max = [1.0, 1.0, 1.0] } }\n', "entities[0].emitter.velocity_jitter",
         "velocity plus velocity_jitter reach 110000 m/s, more than 100000 m/s"),
    ],
)
def test_values_near_the_float_range_are_one_error_naming_the_key(text, key, expected):
    if key is None:
        Scene(parse_scene(text, "bad.toml")).close()
        return
    msgs = problems(text)
    assert any(m.startswith(f"bad.toml: {key}: ") and expected in m for m in msgs), msgs


def test_a_plugin_whose_params_are_not_fields_is_one_error(tmp_path):
    (tmp_path / "badparams.py").write_text(
        "from engine import System\n\nclass Wind(System):\n    name = 'wind'\n    stage = 'forces'\n"
        "    params = {'x': 3}\n")
    scene = tmp_path / "s.toml"
    scene.write_text('[systems.wind]\nsystem = "badparams:Wind"\n')
    from conftest import run_lawine

    r = run_lawine("validate", str(scene))
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "its params must map names to engine.Field" in r.stderr


@pytest.mark.parametrize(("text", "key", "expected"), [
    ('[[entities]]\nname = "g"\nterrain = { function = "flat", size = [1.0, 1.0], cell = 0.3 }\n',
     "entities[0].terrain.size", "is not a whole number of cells of 0.3 m (3.333 x 3.333)"),
    ('[[entities]]\nname = "e"\nemitter = { count = 5, spacing = 0.5, box = { min = [0.0, 0.0, 0.0], '
     'max = [1.0, 1.0, 1.0] } }\n', "entities[0].emitter.spacing", 'spacing is for layout = "lattice"'),
    ('[systems.integrate]\nafter = ["integrate"]\n', "systems.integrate.after",
     "system 'integrate' cannot run after itself"),
])
def test_settings_that_contradict_or_do_nothing_are_refused(text, key, expected):
    msgs = problems(text)
    assert any(m.startswith(f"bad.toml: {key}: ") and expected in m for m in msgs), msgs


@pytest.mark.parametrize("text", ["", "\ufeff", "# nothing here\n", "[scene]\nname = \"alone\"\ndt = 0.01\n"])
def test_an_empty_scene_is_refused(text):
    (msg,) = problems(text, "empty.toml")
    assert msg == ("empty.toml: the scene is empty: no [systems.<name>] table and no [[entities]], nothing to "
                   "simulate (see scenes/ for examples)")


def test_values_nested_too_deeply_for_the_parser_are_one_error():
    (msg,) = problems("[systems.gravity]\n[scene]\ngravity = " + "[" * 1000 + "]" * 1000 + "\n", "deep.toml")
    assert msg == "deep.toml: not valid TOML here: arrays or tables nested too deeply"


def test_a_pipe_a_device_and_a_symbolic_link_loop_are_refused_without_reading(tmp_path):
    import os

    from engine.scenefile import read_scene

    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    loop = tmp_path / "loop.toml"
    loop.symlink_to(tmp_path / "other.toml")
    (tmp_path / "other.toml").symlink_to(loop)
    cases = {fifo: "is not a regular file (a pipe, a socket or a device), not a scene file",
             Path("/dev/null"): "is not a regular file (a pipe, a socket or a device), not a scene file",
             loop: f"is a symbolic link that leads nowhere (to {tmp_path / 'other.toml'}: missing, or a loop)"}
    for path, reason in cases.items():
        with pytest.raises(SceneError) as err:
            read_scene(path)  # (a pipe would wait for a writer for ever)
        assert [str(p) for p in err.value.problems] == [f"{path}: {reason}"]


def test_values_found_are_shown_as_the_file_writes_them():
    """A wrong value is quoted in TOML's spelling (true, not Python's True), and an array of tables
    where one table belongs is called that (not Python's list of dicts)."""
    msgs = problems('[[entities]]\nname = "a"\n[[entities.particles]]\nposition = [[0.0, 1.0, 0.0]]\n'
                    '[[entities]]\nname = "b"\nparticles = { position = [[0.0, 1.0, 0.0]], radius = [true] }\n')
    assert "bad.toml: entities[0].particles: expected a table, found an array of tables" in msgs
    assert any(m.startswith("bad.toml: entities[1].particles.radius:") and m.endswith("found [true]") for m in msgs)


def test_an_exception_without_a_message_is_said_without_an_empty_one():
    from engine.errors import raised_at

    try:
        raise MemoryError
    except MemoryError as err:
        said = raised_at(err)
    assert said.startswith("MemoryError (") and f"{Path(__file__).name}:" in said, said


@pytest.mark.parametrize(("settings", "said", "refused"), [
    ("duration = 0.04\ndt = 0.1", "less than half a step", "0.04 s is less than half a step (dt = 0.1 s): no step "
                                                          "would run"),
    ("duration = 0.004", "less than half a step", "0.004 s is less than half a step (dt = 0.00833333 s): no step "
                                                  "would run"),
    ("duration = 1e7\ndt = 0.01", "more than 100,000,000 steps", "1e+07 s at dt = 0.01 s is 1e+09 steps; that is "
                                                                 "surely a mistake"),
])
def test_a_duration_of_no_step_or_too_many_is_warned_of_and_refused_only_where_used(tmp_path, settings, said,
                                                                                      refused):
    """[scene] duration is the default length of a headless run: one shorter than half a step (here at
    dt = 0.1 s, and at the default 1/120 s) is warned of by validate (it said ok), refused by a run that
    would use it, and no obstacle to a run given its own length. So is one of more than 1e8 steps (it
    was refused outright, though --steps or --duration would not use it)."""
    from conftest import run_lawine

    path = tmp_path / "short.toml"
    path.write_text(f"[scene]\n{settings}\n[systems.gravity]\n[systems.integrate]\n[[entities]]\nname = \"b\"\n"
                    "particles = { position = [[0.0, 1.0, 0.0]] }\n")
    r = run_lawine("validate", str(path))
    assert r.returncode == 0 and "scene.duration: " in r.stderr and said in r.stderr, r.stderr
    r = run_lawine("run", str(path), "--quiet")
    assert r.returncode == 2 and r.stderr.strip() == f"lawine: error: {path}: scene.duration: {refused}", r.stderr
    for length in (("--steps", "3"), ("--duration", "0.5")):
        r = run_lawine("run", str(path), "--quiet", *length)
        assert r.returncode == 0, r.stderr
