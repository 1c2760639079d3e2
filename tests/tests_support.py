"""Paths and helpers importable from test modules (conftest fixtures are not importable)."""

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "scenes"


def scene_toml(systems: dict[str, dict[str, object]], *entities: str, dt: float | None = None, **scene: object) -> str:
    """A scene file's text: the ``[scene]`` table (``dt`` and any other keys given), one
    ``[systems.<name>]`` table per entry of ``systems`` (in order, with its parameters), then the
    ``[[entities]]`` given as TOML text each. Values are written with ``repr`` (numbers, lists) or
    as TOML strings and booleans."""

    def value(v: object) -> str:
        if isinstance(v, bool):
            return str(v).lower()
        if isinstance(v, str):
            return f'"{v}"'
        return repr(v)

    head = {"dt": dt, **scene} if dt is not None else dict(scene)
    lines = ["[scene]", *(f"{k} = {value(v)}" for k, v in head.items())]
    for name, params in systems.items():
        lines += [f"[systems.{name}]", *(f"{k} = {value(v)}" for k, v in params.items())]
    for text in entities:
        lines += ["[[entities]]", text.strip()]
    return "\n".join(lines) + "\n"
