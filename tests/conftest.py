"""Shared fixtures: scenes built from inline TOML, closed after each test."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import esper
import pytest

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "scenes"


@pytest.fixture(autouse=True)
def _esper_default_world():
    """Every test starts and ends in esper's default world, whatever scenes it built."""
    esper.switch_world("default")
    yield
    esper.switch_world("default")


@pytest.fixture
def two_threads():
    """numba's parallel kernels on 2 threads for the test, then back to what they were."""
    import numba

    from engine.jit import set_threads

    before = numba.get_num_threads()
    set_threads(2)
    yield
    set_threads(before)


@pytest.fixture
def make_scene(tmp_path):
    """Build a Scene from TOML text written to a temp file; closed at teardown."""
    from engine import Scene

    made = []

    def make(text: str, name: str = "scene.toml"):
        path = tmp_path / name
        path.write_text(text)
        scene = Scene.load(path)
        made.append(scene)
        return scene

    yield make
    for scene in made:
        scene.close()


def run_lawine(*args: str, cwd: Path | None = None, env: dict | None = None, timeout: float = 120):
    """Run the real console script in a subprocess; return CompletedProcess with text output. ``env``
    adds variables to this process's environment; one given as None is left out."""
    full_env = dict(os.environ)
    full_env.update(env or {})
    full_env = {k: v for k, v in full_env.items() if v is not None}
    exe = Path(sys.executable).with_name("lawine")
    cmd = [str(exe), *args] if exe.exists() else [sys.executable, "-m", "engine.cli", *args]
    return subprocess.run(cmd, cwd=cwd or ROOT, env=full_env, capture_output=True, text=True, timeout=timeout)
