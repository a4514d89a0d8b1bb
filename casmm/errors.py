"""The one exceptions module: every error casmm raises on purpose derives from :class:`CasmmError`.

The CLI catches :class:`CasmmError` once and prints its first line; a library user can do the
same. Each class also derives from the built-in it used to be (``ValueError`` for bad input,
``FloatingPointError`` for a run that blew up, ``RuntimeError`` for a failed compile), so code
written against the built-ins keeps working.
"""

from __future__ import annotations

__all__ = ["CasmmError", "ConfigError", "SingularConfigurationError", "DivergenceError", "EngineDiverged",
           "CompileError", "ExportError", "CliError", "MissingDependencyError", "NearSingularWarning"]


class CasmmError(Exception):
    """Base of every error casmm raises deliberately (one line that names the field or the cause)."""


class ConfigError(CasmmError, ValueError):
    """An input is malformed: wrong shape, unknown name, out of range, not positive definite, NaN."""


class SingularConfigurationError(ConfigError):
    """``J_jt`` loses rank, so eqs. (8)-(14) are undefined at this configuration."""


class DivergenceError(CasmmError, FloatingPointError):
    """A closed-loop run produced NaN/inf or an exploding state; the message says when and why."""


class EngineDiverged(DivergenceError):
    """The engine run blew up or the robot tipped over; ``result`` holds the run up to then."""

    def __init__(self, message, result=None):
        super().__init__(message)
        self.result = result


class CompileError(CasmmError, RuntimeError):
    """The compiled backend could not produce a Function.

    Raised when no C compiler is found, the cache folder is not writable, CasADi cannot generate C
    for the Function, or the compiler fails. The VM backend (the Function itself) works in all of
    these cases.

    Attributes
    ----------
    command : list of str or None
        The compiler command line, when a compiler was run.
    stderr : str
        The compiler's output (elided beyond a few dozen lines).
    """

    def __init__(self, message, command=None, stderr=""):
        super().__init__(message)
        self.command = command
        self.stderr = stderr


class MissingDependencyError(CasmmError, ImportError):
    """An optional dependency is not installed; the message says which extra brings it."""


class ExportError(ConfigError):
    """An export option or the build of an export is wrong (one line, names what)."""


class CliError(CasmmError):
    """A command-line usage error reported as one line on stderr (exit status 2)."""


class NearSingularWarning(UserWarning):
    """``J_jt`` is regular but badly conditioned: task-space terms are huge and lose digits."""
