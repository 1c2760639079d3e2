"""Where lawine's shipped data (``scenes/``, ``resources/``) lives.

In a source checkout (and an editable install) it is the repository root, the
folder above the ``engine`` package. A wheel installs it under
``<prefix>/share/lawine`` (see ``[tool.setuptools.data-files]`` in pyproject).
"""

from __future__ import annotations

import sys
import sysconfig
from functools import cache
from pathlib import Path

__all__ = ["data_root", "default_scene"]


@cache
def data_root() -> Path:
    checkout = Path(__file__).resolve().parent.parent
    if (checkout / "scenes").is_dir():
        return checkout
    # the install's own data folder first: the nearest share/lawine above the installed package
    # (site-packages sits in <base>/lib/pythonX.Y/ under every POSIX scheme: a venv, pip install
    # --user, a prefix), so another install's older data is never picked; then the running
    # scheme's, the user scheme's and the prefix's (Windows layouts)
    bases = [*map(str, checkout.parents), sysconfig.get_path("data"),
             sysconfig.get_path("data", sysconfig.get_preferred_scheme("user")), sys.prefix]
    for base in bases:
        shared = Path(base) / "share" / "lawine"
        if (shared / "scenes").is_dir():
            return shared
    return checkout


def default_scene() -> Path:
    """The scene ``lawine play`` opens without arguments."""
    return data_root() / "scenes" / "avalanche.toml"
