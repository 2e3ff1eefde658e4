"""The ``starsmear`` command line: one sub-command per module of ``starsmear.cli``.

Each command module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and
``run(args) -> int``.  A :class:`sim.errors.StarsmearError` (or a bad
option) anywhere prints one line ``starsmear: error: ...`` and exits 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from starsmear.core.errors import Interrupted, StarsmearError

COMMANDS = ("catalog", "render", "extract", "reproduce", "sweep", "plot", "bench")


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):  # an option is spelled out: no `--exposure 50`
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # one line, exit 2 (argparse would print usage too)
        sys.stderr.write(f"starsmear: error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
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
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except StarsmearError as exc:
        sys.stderr.write(f"starsmear: error: {exc}\n")
        return 2
    except BrokenPipeError:  # e.g. `starsmear catalog ... | head`
        sys.stderr.close()
        return 0
    except Interrupted as exc:
        sys.stderr.write(f"starsmear: interrupted; {exc}\n")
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

