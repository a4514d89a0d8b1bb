"""The ``casmm`` command line: the parser, and the one place exceptions become exit statuses.

Each sub-command is a module of :mod:`casmm.commands` with ``add_parser(subparsers)``; they are
listed in :data:`COMMANDS` (in the order ``casmm --help`` shows them). A command raises
:class:`~casmm.errors.CasmmError` (usually :class:`~casmm.errors.CliError`) for a user error;
:func:`run_reporting_errors` catches it once and prints ``casmm <cmd>: error: <first line>``
instead of a traceback. A command runs inside :func:`command_logging`, the one handler of the
``casmm`` loggers (progress on stderr; ``--quiet`` WARNING, ``-v`` DEBUG). Exit statuses (docs/cli.md, "Exit statuses"), mapped here and only here:

====  ===========================================================================================
0     ok
2     bad input: a CasmmError (ConfigError, CliError, CompileError, ...), an argparse error, an
      unreadable or unwritable file (OSError), a ValueError third-party code raised for bad input
3     a numerical failure: a run diverged (DivergenceError and its EngineDiverged, NumPy's FloatingPointError)
4     ran, answer negative: returned by the command (``tune`` infeasible, ``verify --require-valid``)
130   interrupted (Ctrl-C; also a ``SystemError`` that CasADi raises around an interrupt)
141   stdout was closed before the output was written (``casmm report --json | head``): quietly,
      like any tool killed by SIGPIPE (128 + 13), so ``set -o pipefail`` still sees it
====  ===========================================================================================
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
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
    "EXIT_BROKEN_PIPE",
    "EXIT_CODES",
    "EXIT_INTERRUPTED",
    "EXIT_NEGATIVE",
    "EXIT_NUMERICAL",
    "EXIT_OK",
    "CliError",
    "build_parser",
    "command_logging",
    "command_name",
    "exit_status",
    "log_level",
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
#: Exit status when stdout is a closed pipe (128 + SIGPIPE, what ``cat``/``seq`` give in ``| head``).
EXIT_BROKEN_PIPE = 141


def exit_status(exc: BaseException) -> int:
    """The exit status of ``exc`` by :data:`EXIT_CODES` (raises ``TypeError`` for an unmapped type)."""
    for kind, code in EXIT_CODES:
        if isinstance(exc, kind):
            return code
    raise TypeError(f"no exit status for {type(exc).__name__}")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit status 2, like every other user error
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message.splitlines()[0] if message else 'bad usage'}\n")


class _StderrHandler(logging.StreamHandler):
    """A stream handler on whatever ``sys.stderr`` is when a record comes (a redirected or captured stderr)."""

    def __init__(self):
        super().__init__(sys.stderr)

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):   # StreamHandler.__init__ / setStream assign it; the lookup above wins
        pass


class _CommandFormatter(logging.Formatter):
    """``casmm <command>: message``, with ``warning: ``/``error: ``/``debug: `` before non-INFO messages."""

    def __init__(self, command: str):
        super().__init__("%(message)s")
        self.command = command

    def format(self, record: logging.LogRecord) -> str:
        level = "" if record.levelno == logging.INFO else f"{record.levelname.lower()}: "
        return f"casmm {self.command}: {level}{super().format(record)}"


def log_level(args) -> int:
    """The level of the ``casmm`` logger for a command's options: ``--quiet`` WARNING, ``-v`` DEBUG, else INFO.

    Raises
    ------
    CliError
        Both ``--quiet`` and ``-v/--verbose`` were given.
    """
    quiet, verbose = bool(getattr(args, "quiet", False)), bool(getattr(args, "verbose", False))
    if quiet and verbose:
        raise CliError("-v/--verbose: does not apply with --quiet (choose one)")
    return logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO


@contextlib.contextmanager
def command_logging(command: str, level: int = logging.INFO):
    """Print the ``casmm`` loggers' records of ``level`` and above on stderr as ``casmm <command>: message``
    while the block runs; the logger's level, handlers and propagation are restored afterwards.

    What :func:`main` runs every command in: the progress lines of the library (``progress_reporter``,
    :class:`casmm.store.Progress`) and of the commands are records of the ``casmm.<module>``
    loggers, so ``--quiet`` (WARNING) and ``-v`` (DEBUG) are one setting. The records do not
    propagate to the root logger meanwhile (an application's own handler would print them twice).

    Parameters
    ----------
    command : str
        The sub-command named in each line.
    level : int
        A :mod:`logging` level (:func:`log_level`).
    """
    log = logging.getLogger("casmm")
    handler = _StderrHandler()
    handler.setFormatter(_CommandFormatter(command))
    saved = log.level, log.propagate
    log.addHandler(handler)
    log.setLevel(level)
    log.propagate = False
    try:
        yield handler
    finally:
        log.removeHandler(handler)
        log.setLevel(saved[0])
        log.propagate = saved[1]


def _run_logged(args):
    with command_logging(args.command, log_level(args)):
        return args.func(args)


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
    for p in sub.choices.values():   # every command, so that -v goes where --quiet and --json go
        p.add_argument("-v", "--verbose", action="store_true",
                       help="also debug messages (the casmm loggers at DEBUG: compile cache, ...) on stderr")
    return parser


def main(argv=None) -> int:
    """Run ``casmm`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status.

    Never raises ``SystemExit`` for a parse error, ``--help`` or ``--version``: their status is
    returned, so ``main`` can be called in-process (tests, notebooks) like any function.
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        sys.stdout.flush()
    except SystemExit as exc:
        try:
            sys.stdout.flush()   # --help / --version into a closed pipe
        except BrokenPipeError:
            _silence_stdout()
            return EXIT_BROKEN_PIPE
        return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT
    except BrokenPipeError:
        _silence_stdout()
        return EXIT_BROKEN_PIPE
    with _InterruptRecorder():
        return run_reporting_errors(lambda: _run_logged(args), f"casmm {args.command}")


class _InterruptRecorder:
    """SIGINT handler for the duration of a command: record the Ctrl-C, then raise KeyboardInterrupt as
    Python's default handler does. CasADi polls for Ctrl-C inside long evaluations and may swallow the
    exception; the record survives it (:func:`casmm._documents.check_interrupted`: no output is
    published after it, and the command exits 130)."""

    def __enter__(self):
        import signal   # here: its enums cost ~10 ms to build, which --version and --help need not pay

        from casmm._documents import mark_interrupted

        mark_interrupted(False)
        self.previous = None
        try:
            if signal.getsignal(signal.SIGINT) is signal.default_int_handler:   # (not if a caller set its own)
                self.previous = signal.signal(signal.SIGINT, _on_sigint)
        except ValueError:   # not the main thread: signals are not ours to handle
            pass
        return self

    def __exit__(self, *exc):
        import signal

        from casmm._documents import mark_interrupted

        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)
        mark_interrupted(False)   # the command has answered for it (130); in-process callers go on clean
        return False


def _on_sigint(signum, frame):
    from casmm._documents import mark_interrupted

    mark_interrupted()
    raise KeyboardInterrupt


def _interrupted(exc: BaseException) -> bool:
    """``exc`` is, or was caused by, a Ctrl-C: CasADi's C++ code turns a KeyboardInterrupt raised in a
    callback into ``SystemError: ... returned a result with an exception set`` chained to it."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def _silence_stdout() -> None:
    """Point stdout at /dev/null: the interpreter's final flush of what is buffered would fail again
    (``Exception ignored ... BrokenPipeError``) on the closed pipe."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):
        pass


def run_reporting_errors(fn, prog: str) -> int:
    """``fn()``'s exit status, or the status of :data:`EXIT_CODES` with ``<prog>: error: <first line>``
    on stderr for a user error (130 and ``<prog>: interrupted`` after Ctrl-C, 141 and nothing when
    stdout is a closed pipe).

    The one place an exception becomes an exit status: the CLI and the studies
    (``python studies/X.py``) use it alike.
    """
    from casmm._documents import interrupt_pending

    try:
        status = fn()
        sys.stdout.flush()   # here, so that a closed pipe is seen while it can still be handled
        if interrupt_pending():   # a Ctrl-C native code swallowed: the run did not finish as asked
            return _report_interrupt(prog)
    except BrokenPipeError:
        _silence_stdout()
        return EXIT_BROKEN_PIPE
    except USER_ERRORS as exc:
        if _interrupted(exc):
            return _report_interrupt(prog)
        text = str(exc).strip()
        msg = text.splitlines()[0] if text else type(exc).__name__
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return exit_status(exc)
    except KeyboardInterrupt:
        return _report_interrupt(prog)
    except Exception as exc:   # a SystemError (or RuntimeError) CasADi made of a Ctrl-C; anything else is a bug
        if _interrupted(exc):
            return _report_interrupt(prog)
        raise
    return EXIT_OK if status is None else status


def _report_interrupt(prog: str) -> int:
    try:
        print(f"{prog}: interrupted", file=sys.stderr)
    except OSError:
        pass
    return EXIT_INTERRUPTED
