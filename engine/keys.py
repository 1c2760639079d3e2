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
    """Normalise a key name the way pyglet's ``key.symbol_string`` spells it ("tab" -> "TAB", "." -> "PERIOD")."""
    n = name.strip()
    if len(n) == 1 and n.isdigit():
        return f"_{n}"  # pyglet's digit keys are _0 .. _9
    return _ALIASES.get(n.upper(), _ALIASES.get(n, n.upper()))


@cache
def known_key_names() -> frozenset[str]:
    """Every key name pyglet has (its ``pyglet/window/key.py`` constants, modifiers left out);
    empty when pyglet cannot be found (then no name is refused)."""
    spec = importlib.util.find_spec("pyglet")
    if spec is None or spec.origin is None:
        return frozenset()
    table = Path(spec.origin).parent / "window" / "key.py"
    try:
        text = table.read_text()
    except OSError:
        return frozenset()
    names = re.findall(r"^([A-Z_][A-Z0-9_]*)\s*=\s*0x", text, re.MULTILINE)
    return frozenset(n for n in names if not n.startswith("MOD_"))


def unknown_key(name: str) -> str | None:
    """Why ``name`` is not a key (one line), or None if it is one."""
    known = known_key_names()
    if not known or key_name(name) in known:
        return None
    return (f"{name!r} is not a key name (pyglet's names: A-Z, 0-9, F1-F24, SPACE, TAB, ENTER, PERIOD, COMMA, "
            "LEFT, RIGHT, UP, DOWN, NUM_0-NUM_9, ...)")
