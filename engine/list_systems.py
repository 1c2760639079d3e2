"""``lawine systems``: every system lawine can load, built-in and plugins alike.

Lists each entry point of the ``lawine.systems`` group with its stage, the
distribution that provides it and the first line of its docstring;
``--verbose`` adds every parameter with its type, default and unit. A
system that fails to load is listed with the reason instead of hiding it, and so is a
name registered more than once (:func:`engine.plugins.conflicts`).
"""

from __future__ import annotations

import argparse

from engine.plugins import PluginError, available_systems, conflicts, load_system
from engine.schema import describe

__all__ = ["configure", "main"]


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--verbose", "-v", action="store_true", help="also list each system's parameters")


def main(args: argparse.Namespace) -> int:
    eps = available_systems()
    if not eps:
        print("no systems registered (is lawine installed? pip install -e .)")
        return 1
    width = max(len(n) for n in eps)
    for name in sorted(eps, key=lambda n: (_stage_index(n), n)):
        ep = eps[name]
        dist = ep.dist.name if ep.dist is not None else "?"
        try:
            cls = load_system(name)
        except PluginError as err:
            print(f"{name:<{width}}  {'?':<11}  [{dist}] cannot load: {err}")
            continue
        sets = f" (sets: {', '.join(cls.sets)})" if cls.sets else ""
        print(f"{name:<{width}}  {cls.stage:<11}  {cls.description()}{sets}  [{dist}]")
        if args.verbose:
            for key, expects, default, doc in describe(cls.params):
                print(f"{'':<{width}}      {key} = {default}  ({expects}) {doc}")
    for name, lines in sorted(conflicts().items()):
        for line in lines:
            print(f"{name:<{width}}  {'!':<11}  {line}")
    return 0


def _stage_index(name: str) -> int:
    from engine.system import STAGES

    try:
        return STAGES.index(load_system(name).stage)
    except (PluginError, ValueError):
        return len(STAGES)
