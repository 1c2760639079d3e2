"""Determinism: the same scene and seed give bit-identical state (Box2D's determinism test as model).

We hash the exact bytes of the state after N steps, twice in this process and
once in a fresh process, and require equal hashes; a different seed must give
a different hash (so the hash really sees the random part).
"""

import subprocess
import sys

from conftest import ROOT

SCENE = """
[scene]
seed = {seed}
dt = 0.005
substeps = 2
[systems.kick]
system = "probes:Kick"
strength = 3.0
[systems.gravity]
[systems.integrate]
[[entities]]
name = "cloud"
particles = {{ position = [{rows}], radius = 0.05 }}
"""


def scene_text(seed: int) -> str:
    rows = ", ".join(f"[{i % 7}.0, {i // 7}.0, 0.5]" for i in range(49))
    return SCENE.format(seed=seed, rows=rows)


def run_hash(make_scene, seed: int, name: str) -> str:
    s = make_scene(scene_text(seed), name=name)
    s.step(200)
    return s.state_hash()


def test_same_seed_same_bits_in_process(make_scene):
    assert run_hash(make_scene, 7, "a.toml") == run_hash(make_scene, 7, "b.toml")


def test_different_seed_different_bits(make_scene):
    assert run_hash(make_scene, 7, "a.toml") != run_hash(make_scene, 8, "b.toml")


def test_same_bits_in_a_fresh_process(make_scene, tmp_path):
    here = run_hash(make_scene, 11, "c.toml")
    code = (
        "import sys; sys.path.insert(0, 'tests');"
        "from engine import Scene;"
        f"s = Scene.load({str(tmp_path / 'c.toml')!r}); s.step(200); print(s.state_hash())"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == here


def test_reset_returns_to_the_initial_state(make_scene):
    s = make_scene(scene_text(3))
    start = s.state_hash()
    s.step(50)
    after50 = s.state_hash()
    s.reset()
    assert s.state_hash() == start and s.time == 0.0
    s.step(50)
    assert s.state_hash() == after50


def _avalanche_hash(threads: int, steps: int = 40) -> str:
    """The default scene (emitter, drag, grid, contacts, terrain, sleep) with its slab cut to 2000 particles."""
    from tests_support import SCENES

    from engine import Scene
    from engine.scenefile import parse_scene

    path = SCENES / "avalanche.toml"
    text = path.read_text().replace("count = 20000", "count = 2000").replace("[scene]", f"[scene]\nthreads = {threads}")
    with Scene(parse_scene(text, path)) as s:
        s.step(steps)
        return s.state_hash()


def test_collisions_terrain_and_sleep_are_deterministic_and_thread_independent():
    serial = _avalanche_hash(1)
    assert _avalanche_hash(1) == serial
    # the parallel kernels promise the serial result bit for bit
    assert _avalanche_hash(2) == serial
    code = ("import sys; sys.path.insert(0, 'tests'); from test_determinism import _avalanche_hash;"
            "print(_avalanche_hash(2))")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == serial
