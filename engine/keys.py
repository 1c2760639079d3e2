"""Key names: how scene files, ``--keys`` and the player spell keys.

The player receives pyglet key symbols and names them with
``pyglet.window.key.symbol_string``: ``"A"``, ``"F1"``, ``"TAB"``, ``"PERIOD"``,
``"_1"`` (digits). Whatever a user writes is normalised to that spelling
(:func:`key_name`: ``"tab"`` -> ``"TAB"``, ``"."`` -> ``"PERIOD"``, ``"1"`` -> ``"_1"``),
and checked against pyglet's own list of key names (:func:`known_key_names`, read
from pyglet's key table without importing its window machinery, so a scene is
checked on a machine without a display too).
"""

from __future__ import annotations

import importlib.util
import re
from functools import cache
from pathlib import Path

__all__ = ["key_name", "known_key_names", "unknown_key"]

_ALIASES = {".": "PERIOD", "ESC": "ESCAPE", " ": "SPACE", "RETURN": "ENTER", ",": "COMMA"}


def key_name(name: str) -> str:
    """Normalise a key name the way pyglet's ``key.symbol_string`` spells it ("tab" -> "TAB", "." -> "PERIOD",
    "1" -> "_1", "HASH" -> "POUND": a synonym becomes the name pyglet reports for that key)."""
    n = name.strip()
    if len(n) == 1 and n.isdigit():
        n = f"_{n}"  # pyglet's digit keys are _0 .. _9
    n = _ALIASES.get(n.upper(), _ALIASES.get(n, n.upper()))
    return _key_table().get(n, n)


@cache
def _key_table() -> dict[str, str]:
    """Every key name pyglet has -> the name ``symbol_string`` gives its key (synonyms such as HASH
    and POUND are one key, named as pyglet names it: the last one its table defines). Read from
    pyglet's ``pyglet/window/key.py`` constants, modifiers and text motions left out; empty when
    pyglet cannot be found (then no name is refused)."""
    spec = importlib.util.find_spec("pyglet")
    if spec is None or spec.origin is None:
        return {}
    table = Path(spec.origin).parent / "window" / "key.py"
    try:
        text = table.read_text()
    except OSError:
        return {}
    pairs = re.findall(r"^([A-Z_][A-Z0-9_]*)\s*=\s*(0x[0-9a-fA-F]+|\d+)\b", text, re.MULTILINE)
    by_value: dict[int, str] = {}
    names: dict[str, int] = {}
    for name, value in pairs:
        if name.startswith(("MOD_", "MOTION_")):
            continue
        names[name] = int(value, 0)
        by_value[int(value, 0)] = name  # (the last name wins, as in pyglet's own table)
    return {name: by_value[value] for name, value in names.items()}


@cache
def known_key_names() -> frozenset[str]:
    """Every key name pyglet has (synonyms included); empty when pyglet cannot be found."""
    return frozenset(_key_table())


def unknown_key(name: str) -> str | None:
    """Why ``name`` is not a key (one line), or None if it is one."""
    known = known_key_names()
    if not known or key_name(name) in known:
        return None
    return (f"{name!r} is not a key name (pyglet's names: A-Z, 0-9, F1-F24, SPACE, TAB, ENTER, PERIOD, COMMA, "
            "LEFT, RIGHT, UP, DOWN, NUM_0-NUM_9, ...)")
