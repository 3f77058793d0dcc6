"""The ``lfcam`` command line: one subcommand per job. The only module that knows every part.

Each subcommand lives in a module ``lfcam/cmd_*.py`` that defines ``NAME``, ``HELP``,
``configure(parser)`` and ``run(args) -> int``; they are discovered here, so adding a
command touches no other file. Errors of the user's making raise :class:`UserError`
(or one of the format modules' ``…Error`` types): one line on stderr, exit code 2.
"""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

import lfcam
from lfcam import __version__
from lfcam.errors import UserError

# Order in --help; commands not listed here come after, alphabetically.
ORDER = ["demo", "simulate", "capture", "verify", "calibrate", "reconstruct", "evaluate", "train"]


def _command_modules():
    names = [m.name for m in pkgutil.iter_modules(lfcam.__path__) if m.name.startswith("cmd_")]
    mods = [importlib.import_module(f"lfcam.{n}") for n in names]
    rank = {n: i for i, n in enumerate(ORDER)}
    return sorted(mods, key=lambda m: (rank.get(m.NAME, len(ORDER)), m.NAME))


def _user_errors() -> tuple[type[BaseException], ...]:
    from lfio.calibration import CalibrationError
    from lfio.lightfield import LightFieldError
    from lfio.session import SessionError

    return (UserError, LightFieldError, SessionError, CalibrationError)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lfcam",
        description="Light field camera with a colour-coded mask: capture sessions, calibrate the optics, "
                    "reconstruct 5x5-view colour light fields from 1-3 monochrome shots.",
        epilog="Run 'lfcam COMMAND --help' for the options of a command.")
    parser.add_argument("--version", action="version", version=f"lfcam {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in _command_modules():
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=(mod.__doc__ or mod.HELP),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.configure(p)
        p.set_defaults(func=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except _user_errors() as e:
        print(f"lfcam {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"lfcam {args.command}: interrupted (files already written are complete)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
