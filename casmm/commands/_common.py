"""What several ``casmm`` sub-commands share: output folders, metric printing, the gains,
condition and null-space options, and progress lines on stderr.

Every helper raises :class:`casmm.errors.CliError` (or another :class:`casmm.errors.CasmmError`)
for a user error; :func:`casmm.cli.main` prints it as one line with exit status 2.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from casmm.errors import CliError, ConfigError

__all__ = ["out_dir", "print_metrics", "add_gains_option", "add_condition_option", "gains_from_option",
           "scenario_for_condition", "progress_printer", "CONDITION_CHOICES", "add_null_space_option",
           "null_space_from_options", "with_null_space_option"]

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


def add_null_space_option(p, file_option: str = "--gains") -> None:
    """Add ``--null-space {off,damp,heading}``, ``--k-ns`` and ``--k-psi`` (read by :func:`null_space_from_options`).

    Parameters
    ----------
    p : argparse.ArgumentParser
    file_option : str
        The option naming the gains file whose ``"null_space"`` section is the default (named in the help).
    """
    from casmm.control.gains import NullSpaceGains
    from casmm.modes import NULL_SPACE_MODES

    d = NullSpaceGains()
    p.add_argument("--null-space", default=None, choices=list(NULL_SPACE_MODES),
                   help="null-space (self-motion) term added to the task-space law (docs/control.md, 'Null "
                        "space'): off = the paper's law; damp = damp the joint motion the task does not see; "
                        "heading = damp plus a spring on the platform heading towards its value at t = 0. "
                        f"Default: the mode of the {file_option} file's \"null_space\" section, else off; "
                        "given explicitly, this option wins over the file")
    p.add_argument("--k-ns", type=float, default=None, metavar="1/S",
                   help=f"null-space damping rate (default: the gains file's, else {d.k_ns:g})")
    p.add_argument("--k-psi", type=float, default=None, metavar="NM/RAD",
                   help=f"heading stiffness of --null-space heading (default: the gains file's, else {d.k_psi:g})")


def _file_null_space(spec: str | None):
    """``(mode, NullSpaceGains | None, keys given)`` of a gains file's ``"null_space"`` section."""
    from casmm.control.gains import NULL_SPACE_KEY, read_null_space

    if spec is None or spec == "paper":
        return "off", None, set()
    try:
        mode, gains = read_null_space(spec)
    except ConfigError as exc:
        raise CliError(str(exc).strip().splitlines()[0]) from None
    section = json.loads(Path(spec).read_text()).get(NULL_SPACE_KEY)  # read_null_space checked it
    return mode, gains, set(section) if isinstance(section, dict) else set()


def null_space_from_options(args, spec: str | None, scenario=None):
    """``(mode, NullSpaceGains | None)`` of the null-space options and the gains file ``spec``.

    The mode is ``--null-space`` if given, else the file's ``"null_space"`` mode, else ``off``.
    The gains are the file's (where the file gives them), then ``--k-ns``/``--k-psi``; the desired
    heading ``psi_d`` is the file's if it has one, else ``scenario.initial.theta`` (the heading at
    t = 0). ``off`` gives ``("off", None)``: the paper's law.

    Raises
    ------
    CliError
        A bad ``null_space`` section (the reader's first line), a gain option that is not a
        finite number in range, or a gain option while the term is off.
    """
    import math
    from dataclasses import replace

    from casmm.control.gains import NullSpaceGains

    file_mode, file_gains, given = _file_null_space(spec)
    mode = args.null_space if args.null_space is not None else file_mode
    overrides = {"k_ns": args.k_ns, "k_psi": args.k_psi}
    for name, value in overrides.items():
        opt = "--" + name.replace("_", "-")
        if value is None:
            continue
        if mode == "off":
            raise CliError(f"{opt}: the null-space term is off; add --null-space damp or heading")
        low_ok = value > 0 if name == "k_ns" else value >= 0
        if not (math.isfinite(value) and low_ok):
            raise CliError(f"{opt}: expected a finite number {'> 0' if name == 'k_ns' else '>= 0'}, got {value:g}")
    if mode == "off":
        return "off", None
    gains = file_gains or NullSpaceGains()
    if "psi_d" not in given and scenario is not None:
        gains = replace(gains, psi_d=float(scenario.initial.theta))
    gains = replace(gains, **{k: v for k, v in overrides.items() if v is not None})
    return mode, gains


def with_null_space_option(controller, args, spec: str | None, scenario=None):
    """``controller`` with the term :func:`null_space_from_options` selects (unchanged when off)."""
    from casmm.control.null_space import with_null_space

    mode, gains = null_space_from_options(args, spec, scenario)
    return with_null_space(controller, mode, gains)
