"""The ``starsmear`` command line: one sub-command per module of ``starsmear.cli``.

Each command module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and
``run(args) -> int``.  A :class:`core.errors.StarsmearError` (or a bad
option) anywhere prints one line ``starsmear: error: ...`` and exits 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import re
import sys

from ..core.errors import Interrupted, StarsmearError

COMMANDS = ("catalog", "render", "extract", "solve", "track", "reproduce", "sweep", "plot", "bench")


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):  # an option is spelled out: no `--exposure 50`
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # one line, exit 2 (argparse would print usage too)
        sys.stderr.write(f"starsmear: error: {message}\n")
        raise SystemExit(2)


def option_names(message: str, parser: argparse.ArgumentParser) -> str:
    """The library names its parameters in backticks (`chunk_frames`); the command line
    says the option (--chunk-frames) where the command has one, else the plain name."""
    options = {o for a in parser._actions for o in a.option_strings}

    def name(m: re.Match) -> str:
        opt = "--" + m.group(1).replace("_", "-")
        return opt if opt in options else m.group(1)

    return re.sub(r"`([a-z][a-z0-9_]*)`", name, message)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; with ``command``, only that sub-command's options are built (the others
    keep their name and help), so that a command does not import what the others need
    (``extract`` lists its methods from the registry, which loads the compiled kernels)."""
    parser = _Parser(prog="starsmear",
                     description="Star-sensor simulator for high-dynamic conditions.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        try:
            mod = importlib.import_module(f"starsmear.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"starsmear.cli.{name}":
                continue  # command not built yet
            raise
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        if command is None or command == mod.NAME:
            mod.add_arguments(p)
        p.set_defaults(_run=mod.run, _parser=p)
    return parser


def _command_of(argv: list[str]) -> str | None:
    """The sub-command named on the command line (the first word that is one), if any."""
    for a in argv:
        if a in COMMANDS:
            return a
        if not a.startswith("-"):
            return None
    return None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_command_of(argv))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except StarsmearError as exc:
        sys.stderr.write(f"starsmear: error: {option_names(str(exc), args._parser)}\n")
        return 2
    except BrokenPipeError:  # e.g. `starsmear catalog ... | head`
        sys.stderr.close()
        return 0
    except Interrupted as exc:
        sys.stderr.write(f"starsmear: interrupted; {option_names(str(exc), args._parser)}\n")
        return 130
    except KeyboardInterrupt:
        sys.stderr.write("starsmear: interrupted\n")
        return 130
    except MemoryError:
        sys.stderr.write("starsmear: error: out of memory\n")
        return 2
    except OSError as exc:  # the library turns the expected ones into StarsmearError
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        sys.stderr.write(f"starsmear: error: cannot access{where}: {exc.strerror or exc}\n")
        return 2

