"""Small systems used by the engine tests, named in scenes by dotted path (``probes:Probe``)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from components import Collider, Transform, Velocity
from components.particles import ParticleBlock
from engine import Field, Float, Int, Str, StrList, System, Vec
from engine.schema import Custom

#: (instance name, stage) of every probe run, in order, across all scenes of a test
LOG: list[str] = []


class Probe(System):
    """Records that it ran (for ordering tests)."""

    name = "probe"
    stage = "forces"
    params = {"tag": Field(Str(), default="probe")}

    def process(self, dt):
        LOG.append(self.instance_name)


class PostProbe(Probe):
    """A probe in the post stage."""

    name = "post_probe"
    stage = "post"


class CollideProbe(System):
    """Runs only when a block with a Collider has live particles."""

    name = "collide_probe"
    stage = "collide"
    query = (Transform, Collider)

    def process(self, dt):
        LOG.append(self.instance_name)


class Kick(System):
    """Adds a random velocity kick from the scene's RNG (for determinism tests)."""

    name = "kick"
    stage = "forces"
    query = (Velocity,)
    params = {"strength": Field(Float(ge=0.0), default=1.0, unit="m/s"), "every": Field(Int(ge=1), default=1)}

    def process(self, dt):
        for _, (vel,) in self.matches():
            vel.linear[:] += self.strength * self.scene.rng.standard_normal(vel.linear.shape) * dt


class Teleport(System):
    """Moves particle ``row`` of every block to ``x`` m along x, every substep (a plugin far out of bounds)."""

    name = "teleport"
    stage = "post"
    query = (Transform,)
    params = {"x": Field(Float(), default=1e300, unit="m"), "row": Field(Int(ge=0), default=0)}

    def process(self, dt):
        for _, (tr,) in self.matches():
            if tr.block.count > self.row:
                tr.block.position[self.row, 0] = self.x


class RejectsLargeDt(System):
    """Reports a problem from setup when dt exceeds a limit."""

    name = "picky"
    stage = "post"
    params = {"max_dt": Field(Float(gt=0.0), default=0.001, unit="s")}

    def setup(self):
        if self.scene.dt > self.max_dt:
            self.problem("max_dt", f"scene dt {self.scene.dt} s exceeds {self.max_dt} s")

    def process(self, dt):
        pass


NOT_A_SYSTEM = 42


class NotASystem:
    """Looks like a system but is not a subclass."""

    stage = "forces"


class BrokenInit(System):
    """Raises in its constructor (a buggy plugin)."""

    name = "broken_init"
    stage = "post"

    def __init__(self, scene, **params):
        raise ValueError("bad plugin constructor")


class BrokenSetup(System):
    """Raises in setup (a buggy plugin)."""

    name = "broken_setup"
    stage = "post"

    def setup(self):
        raise KeyError("missing thing")


class RaisesAt(System):
    """Raises in ``process`` at step ``at`` (a buggy plugin, mid-run)."""

    name = "raises_at"
    stage = "post"
    params = {"at": Field(Int(ge=0), default=3)}

    def process(self, dt):
        if self.scene.steps == self.at:
            raise ValueError("bad plugin state")


class WarnsAt(System):
    """Reports a scene warning from ``process`` at step ``at`` (each substep after: recorded once)."""

    name = "warns_at"
    stage = "post"
    params = {"at": Field(Int(ge=0), default=2)}

    def process(self, dt):
        if self.scene.steps >= self.at:
            self.scene_warning("at", f"something looked odd from step {self.at}")


class RaisesOnReset(System):
    """Raises when the scene is reset (a buggy plugin's reset)."""

    name = "raises_on_reset"
    stage = "post"

    def process(self, dt):
        pass

    def reset(self):
        raise RuntimeError("reset broke")


class RaisesOnClose(System):
    """Raises when the scene is closed (a buggy plugin's close)."""

    name = "raises_on_close"
    stage = "post"

    def process(self, dt):
        pass

    def close(self):
        raise RuntimeError("close broke")


class BadStage(System):
    """A system whose stage is not one of lawine's."""

    name = "bad_stage"
    stage = "physics"


class QueryNotATuple(System):
    """A query of one class, not a tuple of them."""

    name = "query_not_a_tuple"
    stage = "forces"
    query = Velocity


class BeforeAString(System):
    """``before = "gravity"`` (a string: it would be read as seven one-letter names)."""

    name = "before_a_string"
    stage = "forces"
    before = "gravity"


class KindNotAKind(System):
    """A param whose kind is not an engine kind."""

    name = "kind_not_a_kind"
    stage = "forces"
    params = {"k": Field(3, default=1)}


class DefaultOutOfBounds(System):
    """A param whose default its own kind refuses."""

    name = "default_out_of_bounds"
    stage = "forces"
    params = {"k": Field(Float(ge=0.0), default=-1.0)}


class ParamHidesProcess(System):
    """A param named like a System method."""

    name = "param_hides_process"
    stage = "forces"
    params = {"process": Field(Float(), default=1.0)}


class VectorDefault(System):
    """A vector param with a list default: handed over as a written one would be (a float64 array)."""

    name = "vector_default"
    stage = "forces"
    params = {"v": Field(Vec(3), default=[0, 0, 1])}
    seen: ClassVar[list] = []

    def process(self, dt):
        type(self).seen.append(self.v)  # (each class its own list)


class AfterALaterStage(System):
    """A forces system whose class asks to run after integrate (a later stage): impossible."""

    name = "after_a_later_stage"
    stage = "forces"
    after = ("integrate",)

    def process(self, dt):
        pass


class BlockProbe(System):
    """Queries the ParticleBlock itself: runs only while the block has live particles."""

    name = "block_probe"
    stage = "forces"
    query = (ParticleBlock,)

    def process(self, dt):
        LOG.append(self.instance_name)


class Exits(System):
    """Calls sys.exit while running."""

    name = "exits"
    stage = "forces"

    def process(self, dt):
        raise SystemExit("plugin quit")


class RaisesLawineError(System):
    """Raises lawine's base error class while running."""

    name = "raises_lawine_error"
    stage = "forces"

    def process(self, dt):
        from engine.errors import LawineError

        raise LawineError("something wrong")


class OverlayProbe(System):
    """A frame-stage overlay (for ordering against the player's frame systems)."""

    name = "overlay_probe"
    stage = "overlay"

    def process(self, dt):
        LOG.append(self.instance_name)


class Doubler(System):
    """Doubles its vector param in place when set up (to see that defaults are not shared)."""

    name = "doubler"
    stage = "forces"
    params = {"v": Field(Vec(3), default=[0, 0, 1])}
    seen: ClassVar[list] = []

    def setup(self):
        self.v *= 2.0
        Doubler.seen.append(self.v)


class VectorChild(VectorDefault):
    """A subclass sharing its parent's params."""

    name = "vector_child"


class TupleDefault(System):
    """A default already in the converted form (a tuple for StrList), as the engine itself writes some."""

    name = "tuple_default"
    stage = "forces"
    params = {"names": Field(StrList(), default=())}


class AfterRender(AfterALaterStage):
    """A forces system whose class asks to run after the renderer (a frame stage): impossible."""

    name = "after_render"
    after = ("render",)


class ShortTupleDefault(System):
    """A Vec(3) param with a 2-tuple default."""

    name = "short_tuple_default"
    stage = "forces"
    params = {"v": Field(Vec(3), default=(1.0, 2.0))}


class TupleVector(VectorDefault):
    """A Vec(3) param with a tuple default: handed over as the float64 array a written list gives."""

    name = "tuple_vector"
    params = {"v": Field(Vec(3), default=(0.0, 1.0, 0.0))}
    seen: ClassVar[list] = []


def _shout(value, ctx, key):
    """A plugin's converter: a name, upper-cased."""
    return value.upper() if isinstance(value, str) else ctx.expected(key, "a name", value)


class ConvertedScalar(VectorDefault):
    """A scalar param of a custom kind with a default: handed over through the converter, as a written
    value is (and an Int default 2 as the int it converts to)."""

    name = "converted_scalar"
    params = {"w": Field(Custom(_shout, expects="a name"), default="ok"), "k": Field(Float(), default=2)}
    seen: ClassVar[list] = []

    def process(self, dt):
        type(self).seen.append((self.w, self.k))


class PlainIntegrator(System):
    """A plugin integrator: the exact scheme's kernel, not lawine's Integrate (nor a subclass)."""

    name = "plain_integrator"
    stage = "integrate"
    unique = True
    query = (Transform, Velocity)

    def process(self, dt):
        from systems.integrate import integrate_exact

        for _, (_, vel) in self.matches():
            b, n = vel.block, vel.block.count
            integrate_exact(b.position[:n], b.velocity[:n], b.acceleration[:n], b.drag_rate[:n], b.asleep[:n],
                            b.inv_mass[:n], dt)


class EulerIntegrator(PlainIntegrator):
    """A plugin integrator saying its scheme: symplectic Euler (lawine's kernel for it)."""

    name = "euler_integrator"
    scheme = "symplectic-euler"

    def process(self, dt):
        from systems.integrate import integrate_euler

        for _, (_, vel) in self.matches():
            b, n = vel.block, vel.block.count
            integrate_euler(b.position[:n], b.velocity[:n], b.acceleration[:n], b.drag_rate[:n], b.asleep[:n],
                            b.inv_mass[:n], dt, True)


class SpeedClamp(System):
    """A helper of the integrate stage that integrates nothing (it clips speeds to 1 km/s) and
    says no scheme; it runs after lawine's integrate."""

    name = "speed_clamp"
    stage = "integrate"
    after = ("integrate",)
    query = (Transform, Velocity)

    def process(self, dt):
        for _, (_, vel) in self.matches():
            np.clip(vel.velocity, -1000.0, 1000.0, out=vel.velocity)


class OddIntegrator(PlainIntegrator):
    """A plugin integrator naming a scheme lawine does not know."""

    name = "odd_integrator"
    scheme = "verlet"


class WritesNaN(System):
    """Writes NaN into every velocity in step ``at`` (a plugin gone wrong, with no guard to catch it)."""

    name = "writes_nan"
    stage = "forces"
    query = (Velocity,)
    params = {"at": Field(Int(ge=0), default=2)}

    def process(self, dt):
        if self.scene.steps == self.at:
            for _, (vel,) in self.matches():
                vel.linear[:] = np.nan


class SinkBetween(System):
    """Kills the particle with id ``target`` at step ``at_step``, between the broadphase and the
    narrowphase (a sink a scene lists in the collide stage)."""

    name = "sink_between"
    stage = "collide"
    query = (Velocity,)
    after = ("broadphase",)
    before = ("narrowphase",)
    params = {"at_step": Field(Int(ge=0), default=10), "target": Field(Int(ge=0), default=0)}

    def process(self, dt):
        if self.scene.steps != self.at_step:
            return
        for _, (vel,) in self.matches():
            b = vel.block
            hit = b.id[: b.count] == self.target
            if hit.any():
                b.kill(hit, "sink")
