"""Paths and helpers importable from test modules (conftest fixtures are not importable)."""

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "scenes"
