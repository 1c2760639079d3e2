"""The shipped physics scenes: each builds, runs headless, and obeys its law.

bounce:    h_n = e^(2n) h_0 for the first five bounces of each ball, within 0.5% and never higher;
incline:   the mu = 0.8 block on 30 degrees never moves; the mu = 0.3 block slides a t^2 / 2,
           a = g (sin 30 - 0.3 cos 30);
snowfall:  floor(rate t) flakes released, none below the terrain;
avalanche: 20,000 particles resting on the DEM at the start, finite after a few steps.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import SCENES, run_lawine

from components.particles import ParticleBlock
from components.terrain import Terrain
from engine import Scene

G = 9.81
MINE = ("bounce", "incline", "snowfall", "avalanche")


def _gap(terrain: Terrain, p: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Signed distance of each sphere from the triangle plane under its centre, m."""
    return (p[:, 1] - terrain.height_at(p[:, 0], p[:, 2])) * terrain.normal_at(p[:, 0], p[:, 2])[:, 1] - r


def test_bounce_scene_follows_e_squared_law():
    with Scene.load(SCENES / "bounce.toml") as s:
        b = s.component("balls", ParticleBlock)
        e = b.restitution[:3].copy()
        h0 = b.position[:3, 1] - b.radius[:3]
        apexes: list[list[float]] = [[], [], []]
        prev = b.velocity[:3, 1].copy()
        for _ in range(round(s.duration / s.dt)):
            s.step(1)
            vy = b.velocity[:3, 1]
            for i in np.flatnonzero((prev <= 0) & (vy > 0)):
                apexes[i].append(b.position[i, 1] - b.radius[i] + vy[i] ** 2 / (2 * G))
            prev = vy.copy()
        for i in range(3):
            got = np.array(apexes[i][:5])
            law = h0[i] * e[i] ** (2 * np.arange(1, 6))
            assert got.size == 5, f"ball {i} bounced {got.size} times"
            np.testing.assert_allclose(got, law, rtol=5e-3)
            assert (got <= law * (1 + 1e-9)).all()


def test_incline_scene_sticks_and_slides():
    with Scene.load(SCENES / "incline.toml") as s:
        stick, slide = s.component("stick", ParticleBlock), s.component("slide", ParticleBlock)
        p_stick, p_slide = stick.position[0].copy(), slide.position[0].copy()
        s.step(round(s.duration / s.dt))
        t = math.radians(30.0)
        a = G * (math.sin(t) - 0.3 * math.cos(t))
        down = np.array([math.cos(t), -math.sin(t), 0.0])
        assert np.abs(stick.position[0] - p_stick).max() < 1e-9
        assert (slide.position[0] - p_slide) @ down == pytest.approx(0.5 * a * s.time**2, rel=1e-9)


def test_snowfall_scene_releases_at_its_rate_onto_the_obj_hill():
    with Scene.load(SCENES / "snowfall.toml") as s:
        flakes = s.component("flakes", ParticleBlock)
        hill = s.component("hill", Terrain)
        s.step(180)
        assert flakes.count + sum(flakes.killed.values()) == math.floor(400.0 * s.time + 1e-9)
        p = flakes.position[: flakes.count]
        assert np.isfinite(p).all()
        inside = hill.inside(p[:, 0], p[:, 2])
        assert (_gap(hill, p[inside], flakes.radius[: flakes.count][inside]) > -1e-6).all()


def test_avalanche_scene_starts_at_rest_on_the_dem_and_runs():
    with Scene.load(SCENES / "avalanche.toml") as s:
        snow = s.component("snow", ParticleBlock)
        mountain = s.component("mountain", Terrain)
        assert snow.count == 20000
        assert "slope.asc" in mountain.source
        gap = _gap(mountain, snow.position[:20000], snow.radius[:20000])
        assert gap.min() > -1e-9, "nobody starts inside the ground"
        assert gap.min() < 1e-3, "the bottom layer rests on it"
        s.step(5)
        state = s.snapshot()
        assert np.isfinite(state["position"]).all() and np.isfinite(state["velocity"]).all()
        assert snow.killed == {}
        assert {"broadphase", "narrowphase", "terrain", "guard"} <= {e.name for e in s.systems() if e.ran_last}


def test_physics_scenes_validate():
    r = run_lawine("validate", *(str(SCENES / f"{name}.toml") for name in MINE))
    assert r.returncode == 0, r.stderr
