"""The ``casmm`` command line: the parser and the one place user errors become one line.

Each sub-command is a module of :mod:`casmm.commands` with ``add_parser(subparsers)``; they are
listed in :data:`COMMANDS` (in the order ``casmm --help`` shows them). A command raises
:class:`~casmm.errors.CasmmError` (usually :class:`~casmm.errors.CliError`) for a user error;
:func:`main` catches it once and prints ``casmm <cmd>: error: <first line>`` with exit status 2
instead of a traceback.
"""

from __future__ import annotations

import argparse
import sys

from casmm.commands import bench, engine, export, report, reproduce, simulate, tune, verify
from casmm.commands._common import out_dir, print_metrics
from casmm.errors import CasmmError, CliError

__all__ = ["main", "build_parser", "run_reporting_errors", "COMMANDS", "CliError", "out_dir", "print_metrics"]

#: The sub-command modules, in the order of ``casmm --help``.
COMMANDS = (report, reproduce, simulate, engine, export, verify, tune, bench)

#: Errors printed as one line: casmm's own, plus the built-ins third-party code raises for bad input.
USER_ERRORS = (CasmmError, ValueError, OSError)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit status 2, like every other user error
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """The ``casmm`` argument parser with every sub-command of :data:`COMMANDS`."""
    parser = _Parser(prog="casmm", description="casmm: CasADi workbench for mobile-manipulator "
                                                "position/force control")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for mod in COMMANDS:
        mod.add_parser(sub)
    return parser


def main(argv=None) -> int:
    """Run ``casmm`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    return run_reporting_errors(lambda: args.func(args), f"casmm {args.command}")


def run_reporting_errors(fn, prog: str) -> int:
    """``fn()``'s exit status, or 2 with ``<prog>: error: <first line>`` on stderr for a user error.

    The one place a :data:`USER_ERRORS` becomes one line instead of a traceback: the CLI and the
    studies (``python studies/X.py``) use it alike.
    """
    try:
        return fn()
    except USER_ERRORS as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return 2
