"""What several ``casmm`` sub-commands share: output folders, metric printing, the gains and
condition options, and progress lines on stderr.

Every helper raises :class:`casmm.errors.CliError` (or another :class:`casmm.errors.CasmmError`)
for a user error; :func:`casmm.cli.main` prints it as one line with exit status 2.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from casmm.errors import CliError, ConfigError

__all__ = ["out_dir", "print_metrics", "add_gains_option", "add_condition_option", "gains_from_option",
           "scenario_for_condition", "progress_printer", "CONDITION_CHOICES"]

#: ``--condition`` values: 1 = 0.5x, 2 = 8x the Section 4 disturbance, 0 = none.
CONDITION_CHOICES = ("0", "1", "2")


def out_dir(path: str, option: str = "--out") -> Path:
    """Create ``path`` if needed and check it is writable; raise :class:`CliError` otherwise.

    Parameters
    ----------
    path : str
        The folder.
    option : str
        The option named in the error message.
    """
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".casmm-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise CliError(f"{option} {path}: folder is not writable ({exc.strerror})") from None
    return out


def print_metrics(metrics: dict, keys, as_json: bool) -> None:
    """Print ``metrics[k]`` for ``keys``: one JSON object, or one aligned ``name value`` line each."""
    if as_json:
        print(json.dumps({k: metrics[k] for k in keys}))
    else:
        for k in keys:
            print(f"{k:18s} {metrics[k]:.6g}")


def add_gains_option(p, help: str, default: str | None = None) -> None:
    """Add ``--gains FILE`` (``paper`` or a gains file; read by :func:`gains_from_option`)."""
    p.add_argument("--gains", metavar="FILE", default=default, help=help)


def add_condition_option(p, help: str) -> None:
    """Add ``--condition {0,1,2}`` (default 1; turned into a scenario by :func:`scenario_for_condition`)."""
    p.add_argument("--condition", default="1", choices=list(CONDITION_CHOICES), help=help)


def gains_from_option(spec: str | None, controller: str = "robust"):
    """``(gains, provenance)`` of a ``--gains``/``--start`` value, through the one gains reader.

    ``None`` gives ``(None, {})`` (the controller's default gains); ``"paper"`` the Table 5 gains
    (robust controller only); anything else is a gains file read by
    :func:`casmm.control.gains.read_gains_file`, which honours the file's ``"controller"`` tag.

    Raises
    ------
    CliError
        The first line of the reader's :class:`~casmm.errors.ConfigError`.
    """
    from casmm.control.gains import load_gains, read_gains_file

    if spec is None:
        return None, {}
    try:
        if spec == "paper":
            return load_gains(spec, controller), {"source": "paper (Table 5)"}
        gains, prov = read_gains_file(spec, controller)
    except ConfigError as exc:
        raise CliError(str(exc).strip().splitlines()[0]) from None
    return gains, {"source": spec, **prov}


def scenario_for_condition(condition: str):
    """The scenario of a ``--condition`` value: ``"0"`` nominal, ``"1"``/``"2"`` :meth:`Scenario.paper`."""
    from casmm.scenario import Scenario

    return Scenario.nominal() if condition == "0" else Scenario.paper(int(condition))


def progress_printer(command: str, quiet: bool):
    """A ``progress(msg)`` callback printing ``casmm <command>: msg`` on stderr, or None when ``quiet``."""
    if quiet:
        return None
    return lambda msg: print(f"casmm {command}: {msg}", file=sys.stderr, flush=True)
