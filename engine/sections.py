"""Top-level scene tables besides ``[scene]``, ``[systems]`` and ``[[entities]]``.

Each module listed here registers its table with
:func:`engine.scenefile.register_section` when imported. Keep these modules
light: they are imported whenever a scene is read, headless runs included.
"""

from __future__ import annotations

import engine.view_section  # noqa: F401  ([view]: the player's camera and window)
