"""The ``lawine`` command line.

::

    lawine run scenes/freefall.toml --duration 2 --out run.npz   # headless run, results to .npz
    lawine validate scenes/*.toml                                 # report every problem in scene files
    lawine systems                                                # every loadable system, its stage and purpose
    lawine play [scene]                                           # open a scene in a window
    lawine bench {accuracy,scaling,stress,render,all}             # benchmarks

Errors in user input print one line per problem (``lawine: error: ...``) and
exit with status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence

from engine.errors import LawineError, SceneError, printable

__all__ = ["main"]

#: Subcommands implemented in other modules: name -> (module, help). Each module has
#: ``configure(parser)`` to add its arguments and ``main(args) -> int`` to run.
EXTERNAL_COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("engine.runner", "run a scene headless and write the results"),
    "validate": ("engine.validate", "check scene files and report every problem"),
    "systems": ("engine.list_systems", "list every system lawine can load"),
    "play": ("engine.player", "play a scene in a window (or render it headless)"),
    "bench": ("benchmarks.cli", "benchmarks: accuracy, scaling, stress, render"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, status 2, like every other input error
        raise SystemExit(_fail(f"{self.prog}: {message} (see {self.prog} --help)"))


def _fail(message: str | LawineError) -> int:
    """Print an error as ``lawine: error: ...`` lines, status 2: one line per problem of a
    :class:`SceneError`, else one line (a newline inside, say in a file name, is escaped like every
    control character, so a line always starts with the file it is about)."""
    lines = [str(p) for p in message.problems] if isinstance(message, SceneError) else [str(message)]
    for line in lines:
        print(f"lawine: error: {printable(line)}", file=sys.stderr)
    return 2


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, Callable[[argparse.Namespace], int]]]:
    parser = _Parser(prog="lawine", description="Snow-avalanche particle simulation.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    runners: dict[str, Callable[[argparse.Namespace], int]] = {}
    for name, (module_name, help_text) in EXTERNAL_COMMANDS.items():
        module = _import_command(module_name)
        doc = (module.__doc__ or help_text) if module else help_text
        p = sub.add_parser(
            name, help=help_text, description=doc, formatter_class=argparse.RawDescriptionHelpFormatter
        )
        if module is None:
            runners[name] = lambda args, m=module_name: _fail(f"command unavailable: {m} is not installed")
            continue
        module.configure(p)
        runners[name] = module.main
    return parser, runners


def _import_command(module_name: str):
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name and module_name.startswith(err.name):
            return None
        raise


def _innermost(parser: argparse.ArgumentParser, argv: list[str], stray: str) -> argparse.ArgumentParser:
    """The parser of the deepest (sub)command named in ``argv`` before the argument ``stray`` (the first
    one nobody took): the command it was given to (``lawine bench render --x``: render's;
    ``lawine bench --x all``: bench's)."""
    for token in argv[: argv.index(stray)] if stray in argv else argv:
        commands = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if commands and token in commands[0].choices:
            parser = commands[0].choices[token]
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        # building the parser imports every command's module (numpy and the engine; numba and pyglet
        # as a command needs them), so a Ctrl-C may land here, before the command runs: an interrupt
        # like any other (importing this module loads no numpy: the engine package is lazy)
        parser, runners = build_parser()
        args, extra = parser.parse_known_args(argv)
        if extra:  # said by the (sub)command's own parser, whose --help lists what it takes
            _innermost(parser, sys.argv[1:] if argv is None else list(argv), extra[0]).error(
                f"unrecognized arguments: {' '.join(extra)}")
        if not args.command:
            parser.print_help()
            return 2
        return int(runners[args.command](args) or 0)
    except LawineError as err:
        return _fail(err)
    except KeyboardInterrupt:
        print("lawine: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
