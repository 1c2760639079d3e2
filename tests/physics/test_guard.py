"""The guard: NaN/inf is caught in the step it appears, naming the system that made it.

A deliberately broken system (``Poison``, named in scenes by dotted path) writes a non-finite value
into one particle at a chosen step; the guard must stop that very step and say who did it.
"""

from __future__ import annotations

import numpy as np
import pytest

from components.particles import ParticleBlock, Velocity
from engine import Choice, Field, Int, LawineError, System
from engine.errors import NonFiniteStateError


class Poison(System):
    """Writes NaN (or inf) into one particle's column at a given step."""

    name = "poison"
    stage = "forces"
    query = (Velocity,)
    params = {
        "at_step": Field(Int(ge=0), default=3),
        "row": Field(Int(ge=0), default=2),
        "column": Field(Choice(("velocity", "acceleration", "position", "mass", "inv_mass", "radius", "restitution",
                                  "friction", "drag")),
                        default="velocity"),
        "value": Field(Choice(("nan", "inf")), default="nan"),
    }

    def process(self, dt):
        if self.scene.steps == self.at_step:
            for _, (vel,) in self.matches():
                column = getattr(vel.block, self.column)
                column[(self.row, 1) if column.ndim == 2 else self.row] = float(self.value)


SCENE = """
[scene]
dt = 0.01
[systems.poison]
system = "physics.test_guard:Poison"
{poison}
[systems.gravity]
[systems.integrate]
[systems.guard]
{guard}
[[entities]]
name = "flakes"
particles = {{ position = [[0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [2.0, 1.0, 0.0], [3.0, 1.0, 0.0]] }}
"""


def _scene(make_scene, poison="", guard=""):
    return make_scene(SCENE.format(poison=poison, guard=guard))


def test_nan_is_caught_in_its_step_and_blamed_on_its_system(make_scene):
    s = _scene(make_scene, "at_step = 3")
    s.step(3)
    with pytest.raises(NonFiniteStateError) as err:
        s.step(1)
    text = str(err.value)
    assert "after system 'poison' (stage forces)" in text
    assert "in step 4" in text
    assert "1 of 4 particles of block 'flakes'" in text
    assert "velocity" in text
    assert s.steps == 3, "the step that produced it did not complete"
    assert isinstance(err.value, LawineError)


def test_inf_acceleration_is_blamed_on_the_force_system_not_integrate(make_scene):
    s = _scene(make_scene, 'at_step = 0\ncolumn = "acceleration"\nvalue = "inf"')
    with pytest.raises(NonFiniteStateError, match=r"after system 'poison' .* in acceleration"):
        s.step(1)


@pytest.mark.parametrize("column", ["mass", "inv_mass", "radius", "restitution", "friction", "drag"])
def test_nan_in_what_the_state_is_computed_with_is_blamed_on_its_system(make_scene, column):
    """A NaN mass, inverse mass or radius is caught in its step too (drag would take a NaN mass for an
    immovable particle, the contacts a NaN radius for a NaN position), and named; so is a NaN in the
    coefficients the contacts and drag read (they make no NaN state, only wrong physics)."""
    s = _scene(make_scene, f'at_step = 0\ncolumn = "{column}"')
    with pytest.raises(NonFiniteStateError, match=rf"after system 'poison' .* 1 of 4 particles .* in {column} "):
        s.step(1)


def test_an_immovable_particles_infinite_mass_is_no_error(make_scene):
    s = _scene(make_scene, "at_step = 99")
    b = s.component("flakes", ParticleBlock)
    b.mass[0], b.inv_mass[0] = np.inf, 0.0  # (what ParticleBlock.add makes of mass = inf)
    s.step(3)
    assert s.steps == 3


def test_once_per_substep_mode_catches_it_in_the_same_step(make_scene):
    s = _scene(make_scene, "at_step = 2", "every_system = false")
    s.step(2)
    with pytest.raises(NonFiniteStateError, match=r"after the fixed stages in step 3 .* 1 of 4 particles"):
        s.step(1)


def test_kill_action_removes_and_counts(make_scene):
    s = _scene(make_scene, "at_step = 1\nrow = 0", 'action = "kill"')
    s.step(10)
    b = s.component("flakes", ParticleBlock)
    assert b.count == 3 and b.killed == {"non-finite": 1}
    assert np.isfinite(b.position[:3]).all()
    assert 0 not in b.id[:3].tolist()
    guard = s.schedule.by_name["guard"].system
    assert guard.events == [("system 'poison' (stage forces)", "flakes", 1)]


def test_without_the_guard_nan_spreads_silently(make_scene):
    s = make_scene(SCENE.replace("[systems.guard]", "").format(poison="at_step = 1", guard=""))
    s.step(5)
    assert np.isnan(s.snapshot()["position"]).any(), "control: nothing else stops it"


def test_switched_off_guard_does_not_check(make_scene):
    s = _scene(make_scene, "at_step = 1")
    s.schedule.set_enabled("guard", False)
    s.step(3)
    assert np.isnan(s.snapshot()["velocity"]).any()


def test_clean_run_is_untouched(make_scene):
    s = _scene(make_scene, "at_step = 1000000")
    s.step(50)
    assert s.particle_count == 4
    np.testing.assert_allclose(s.snapshot()["position"][:, 1], 1.0 - 0.5 * 9.81 * s.time**2, rtol=1e-12)


def test_terrain_does_not_swallow_a_nan_position_as_left_terrain(make_scene):
    s = make_scene("""
[scene]
dt = 0.01
[systems.poison]
system = "physics.test_guard:Poison"
at_step = 2
column = "position"
[systems.gravity]
[systems.integrate]
[systems.terrain]
[systems.guard]
every_system = false
[[entities]]
name = "ground"
terrain = { function = "flat", size = [10.0, 10.0], cell = 1.0 }
[[entities]]
name = "flakes"
particles = { position = [[0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [2.0, 1.0, 0.0], [3.0, 1.0, 0.0]] }
""")
    s.step(2)
    with pytest.raises(NonFiniteStateError, match=r"1 of 4 particles .* in position"):
        s.step(1)
    assert s.component("flakes", ParticleBlock).killed == {}
