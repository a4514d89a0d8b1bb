"""The ``casmm`` command line: the parser, and the one place exceptions become exit statuses.

Each sub-command is a module of :mod:`casmm.commands` with ``add_parser(subparsers)``; they are
listed in :data:`COMMANDS` (in the order ``casmm --help`` shows them). A command raises
:class:`~casmm.errors.CasmmError` (usually :class:`~casmm.errors.CliError`) for a user error;
:func:`run_reporting_errors` catches it once and prints ``casmm <cmd>: error: <first line>``
instead of a traceback. Exit statuses (docs/cli.md, "Exit statuses"), mapped here and only here:

====  ===========================================================================================
0     ok
2     bad input: a CasmmError (ConfigError, CliError, CompileError, ...), an argparse error, an
      unreadable or unwritable file (OSError), a ValueError third-party code raised for bad input
3     a numerical failure: a run diverged (DivergenceError and its EngineDiverged, NumPy's FloatingPointError)
4     ran, answer negative: returned by the command (``tune`` infeasible, ``verify --require-valid``)
130   interrupted (Ctrl-C)
====  ===========================================================================================
"""

from __future__ import annotations

import argparse
import sys

from casmm.commands import (
    bench,
    check_certificate,
    engine,
    export,
    init,
    report,
    reproduce,
    simulate,
    sweep,
    tune,
    verify,
)
from casmm.commands._common import (
    EXIT_BAD_INPUT,
    EXIT_NEGATIVE,
    EXIT_NUMERICAL,
    EXIT_OK,
    out_dir,
    print_metrics,
)
from casmm.errors import CasmmError, CliError, DivergenceError

__all__ = [
    "COMMANDS",
    "EXIT_BAD_INPUT",
    "EXIT_CODES",
    "EXIT_NEGATIVE",
    "EXIT_NUMERICAL",
    "EXIT_OK",
    "CliError",
    "build_parser",
    "command_name",
    "exit_status",
    "main",
    "out_dir",
    "print_metrics",
    "run_reporting_errors",
]

#: The sub-command modules, in the order of ``casmm --help``.
COMMANDS = (init, report, reproduce, simulate, sweep, engine, export, verify, check_certificate, tune, bench)

#: Exception type -> exit status, most specific first (the first match wins). FloatingPointError
#: covers DivergenceError (a CasmmError too, hence before it) and NumPy's errstate errors.
EXIT_CODES = ((DivergenceError, EXIT_NUMERICAL), (FloatingPointError, EXIT_NUMERICAL),
              (CasmmError, EXIT_BAD_INPUT), (ValueError, EXIT_BAD_INPUT), (OSError, EXIT_BAD_INPUT))

#: Errors printed as one line (the types of :data:`EXIT_CODES`); anything else is a bug: a traceback.
USER_ERRORS = tuple(t for t, _ in EXIT_CODES)

#: Exit status after Ctrl-C (128 + SIGINT, the shell convention).
EXIT_INTERRUPTED = 130


def exit_status(exc: BaseException) -> int:
    """The exit status of ``exc`` by :data:`EXIT_CODES` (raises ``TypeError`` for an unmapped type)."""
    for kind, code in EXIT_CODES:
        if isinstance(exc, kind):
            return code
    raise TypeError(f"no exit status for {type(exc).__name__}")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit status 2, like every other user error
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message.splitlines()[0] if message else 'bad usage'}\n")


def command_name(module) -> str:
    """The sub-command a module of :data:`COMMANDS` registers (``check_certificate`` -> ``check-certificate``)."""
    return module.__name__.rsplit(".", 1)[1].replace("_", "-")


def build_parser() -> argparse.ArgumentParser:
    """The ``casmm`` argument parser with every sub-command of :data:`COMMANDS`."""
    from casmm import __version__

    parser = _Parser(prog="casmm", description="casmm: CasADi workbench for mobile-manipulator "
                                                "position/force control",
                     epilog="exit statuses: 0 ok, 2 bad input, 3 numerical failure (a run diverged), 4 ran but "
                            "the answer is negative (tune infeasible, verify --require-valid); see docs/cli.md")
    parser.add_argument("--version", action="version", version=f"casmm {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for mod in COMMANDS:
        mod.add_parser(sub)
    return parser


def main(argv=None) -> int:
    """Run ``casmm`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status.

    Never raises ``SystemExit`` for a parse error, ``--help`` or ``--version``: their status is
    returned, so ``main`` can be called in-process (tests, notebooks) like any function.
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT
    return run_reporting_errors(lambda: args.func(args), f"casmm {args.command}")


def run_reporting_errors(fn, prog: str) -> int:
    """``fn()``'s exit status, or the status of :data:`EXIT_CODES` with ``<prog>: error: <first line>``
    on stderr for a user error (130 and ``<prog>: interrupted`` after Ctrl-C).

    The one place an exception becomes an exit status: the CLI and the studies
    (``python studies/X.py``) use it alike.
    """
    try:
        status = fn()
    except USER_ERRORS as exc:
        text = str(exc).strip()
        msg = text.splitlines()[0] if text else type(exc).__name__
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return exit_status(exc)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    return EXIT_OK if status is None else status
