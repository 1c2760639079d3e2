"""``lawine validate``: check scene files and report every problem in each.

::

    lawine validate scenes/*.toml

A scene is valid when it parses, every key is known and well-typed, every
system and resource can be loaded, and the scene builds (systems' own checks
included). Each problem is printed as ``file: key.path: what is wrong``;
the exit status is 2 if any file has a problem. A scene that builds but does less
than it says (particles that nothing moves, a terrain that nothing collides with,
a drag with every coefficient 0) is still ok, with a ``lawine: warning:`` line.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from engine.errors import SceneError, SystemFailedError, print_warnings, printable

__all__ = ["configure", "main"]


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenes", type=Path, nargs="+", help="scene files (TOML)")


def main(args: argparse.Namespace) -> int:
    from engine.scene import Scene

    status = 0
    for path in args.scenes:
        try:
            scene = Scene.load(path)
        except SceneError as err:
            for problem in err.problems:
                print(f"lawine: error: {printable(str(problem))}", file=sys.stderr)
            status = 2
            continue
        print_warnings(scene.warnings)
        counts = (
            _plural(len(scene.schedule.entries), "system"),
            _plural(len(scene.entities), "entity", "entities"),
            _plural(scene.particle_count, "particle"),
        )
        try:
            scene.close()
        except SystemFailedError as err:  # a system's close (a plugin's): the file is not ok; go on
            print(f"lawine: error: {printable(str(path))}: {printable(str(err))}", file=sys.stderr)
            status = 2
            continue
        print(f"{path}: ok ({', '.join(counts)})")
    return status


def _plural(n: int, one: str, many: str | None = None) -> str:
    return f"{n} {one if n == 1 else (many or one + 's')}"
