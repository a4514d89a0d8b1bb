"""What several ``casmm`` sub-commands share: output folders, metric printing, the gains,
condition and null-space options, progress lines on stderr, the option types that check a value
before any work starts, the exit statuses and the one JSON writer of the commands.

Every helper raises :class:`casmm.errors.CliError` (or another :class:`casmm.errors.CasmmError`)
for a user error; :func:`casmm.cli.main` prints it as one line with exit status 2 (docs/cli.md).
The option types (:func:`real`, :func:`whole`, :func:`path_arg`, :func:`gains_spec`) raise
``argparse.ArgumentTypeError``, which the parser prints as ``argument --opt: expected ..., got '...'``.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from casmm.errors import CliError, ConfigError

__all__ = [
    "CONDITION_CHOICES",
    "EXIT_BAD_INPUT",
    "EXIT_NEGATIVE",
    "EXIT_NUMERICAL",
    "EXIT_OK",
    "MAX_PATH_COMPONENT",
    "NULL_SPACE_DEFAULTS",
    "PAPER_CONDITION_NAMES",
    "UNITS",
    "add_condition_option",
    "add_design_option",
    "design_from_options",
    "design_provenance",
    "format_value",
    "gains_lines",
    "add_gains_option",
    "add_null_space_option",
    "check_preset_condition",
    "gains_from_option",
    "gains_spec",
    "json_document",
    "null_space_from_options",
    "out_dir",
    "out_file",
    "path_arg",
    "print_json",
    "print_metrics",
    "progress_printer",
    "quantity_lines",
    "real",
    "reject_inapplicable",
    "scenario_for_condition",
    "whole",
    "with_null_space_option",
]

#: Exit statuses of every command (docs/cli.md, "Exit statuses"); :func:`casmm.cli.run_reporting_errors`
#: maps exception types onto them, a command returns :data:`EXIT_NEGATIVE` itself.
EXIT_OK = 0
#: bad input: a CasmmError (ConfigError, CliError, ...), an argparse error, an unreadable file
EXIT_BAD_INPUT = 2
#: a numerical failure: a run diverged (DivergenceError, EngineDiverged)
EXIT_NUMERICAL = 3
#: ran, answer negative: ``tune`` found no feasible gains, ``verify --require-valid`` no valid certificate
EXIT_NEGATIVE = 4

#: Longest file-name component (bytes) of Linux/macOS file systems; longer gives ENAMETOOLONG.
MAX_PATH_COMPONENT = 255

#: ``--condition`` values: 1 = 0.5x, 2 = 8x the Section 4 disturbance, 0 = none.
CONDITION_CHOICES = ("0", "1", "2")

#: The defaults of :class:`casmm.control.gains.NullSpaceGains` that ``--k-ns``/``--k-psi`` show in their
#: help, written out so that building the parser does not import casmm.control (CasADi, NumPy: issue 28,
#: ``casmm --help`` <= 0.1 s); tests/commands/test_lazy_imports.py checks they are the record's defaults.
NULL_SPACE_DEFAULTS = {"k_ns": 5.0, "k_psi": 2.0}

#: The condition names of the paper preset (``casmm.design.Design.paper().conditions``), written out so
#: that a ``--condition`` the preset lacks is refused before CasADi is imported (issue 28: argument errors
#: <= 0.1 s); tests/commands/test_lazy_imports.py checks they are the preset's, and the message the design's.
PAPER_CONDITION_NAMES = ("paper-1", "paper-2")


def out_dir(path: str, option: str = "--out") -> Path:
    """Create the folder ``path`` if needed and check it is writable; raise :class:`CliError` otherwise.

    The check (:func:`casmm._documents.probe_folder`) creates a fresh file under a random name with
    ``O_EXCL | O_NOFOLLOW`` and removes it: nothing already in the folder (a file, or a link to a file
    elsewhere) is opened, truncated or followed. A folder that is itself a link is accepted (the user
    named it); what casmm writes goes inside it, never through a link inside it (docs/cli.md, "Outputs").

    Parameters
    ----------
    path : str
        The folder.
    option : str
        The option named in the error message.
    """
    from casmm._documents import probe_folder

    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise CliError(f"{option} {path}: exists and is not a folder") from None
    except OSError as exc:
        raise CliError(f"{option} {path}: folder is not writable ({exc.strerror})") from None
    try:
        return probe_folder(out, option)
    except ConfigError as exc:
        raise CliError(str(exc).splitlines()[0]) from None


def out_file(path: str, option: str = "--out", what: str = "file") -> Path:
    """The output file ``path`` checked before any work: not a link, not a folder, its folder writable.

    Call it after the command's inputs are read and checked (an input error must leave no folder or
    file behind); the file itself is written later through :func:`casmm.store.atomic_write_text` /
    :func:`casmm._documents.write_text_atomic`, which refuse a link again at that moment.

    Parameters
    ----------
    path : str
        The file.
    option : str
        The option named in the error message.
    what : str
        What the file is, for the folder message (``"the gains JSON"``).

    Raises
    ------
    CliError
        ``path`` is a symbolic link or a folder, or its folder cannot be created or written.
    """
    p = Path(path)
    if p.is_symlink():
        raise CliError(f"{option} {path}: is a symbolic link; casmm does not write through links (name the real "
                       f"file, or remove the link)")
    if p.is_dir():
        raise CliError(f"{option} {path}: is a folder, expected a file name for {what}")
    out_dir(str(p.parent) if str(p.parent) else ".", option=option)
    return p


def json_document(obj: dict, schema: str) -> dict:
    """``obj`` stamped ``{"schema": schema, "casmm_version": ..., **obj}``, non-finite numbers encoded.

    The one encoding of casmm's JSON (docs/cli.md, "JSON"): NaN, +inf and -inf become the strings
    ``"NaN"``, ``"Infinity"``, ``"-Infinity"`` (:func:`casmm.control.gains.encode_nonfinite`).
    """
    from casmm.control.gains import casmm_version, encode_nonfinite

    return encode_nonfinite({"schema": schema, "casmm_version": casmm_version(), **obj})


def print_json(obj: dict, schema: str, indent: int | None = None) -> None:
    """Print :func:`json_document` of ``obj`` as strict JSON (``allow_nan=False``) on stdout."""
    import json   # here: the parser (--version, --help) needs no JSON

    print(json.dumps(json_document(obj, schema), indent=indent, allow_nan=False))


#: The SI unit of each quantity the commands print as text ("" for a pure number or a count): the
#: metrics of :mod:`casmm.loop.metrics` (Table 6: RMSE_p per world axis, RMSE_f, TV_tau, TEC; the
#: checks and peaks), the engine's (:mod:`casmm.engine.result`), and the gains of eqs. (16), (17),
#: (22), (24) (:class:`~casmm.control.gains.Gains`: ``k r`` is a force with ``r`` in m/s) and of the
#: comparison law (:class:`~casmm.control.gains.ModelBasedGains`).
UNITS = {
    "rmse_x": "m", "rmse_y": "m", "rmse_z": "m", "rmse_f": "N",
    "tv_tauL": "N m", "tv_tauR": "N m", "tv_tau1": "N m", "tv_tau2": "N m", "tec": "J",
    "max_force_err": "N", "max_nonholonomic": "m/s", "wall_s": "s",
    "max_theta_contact": "m", "max_penetration_free": "m", "onset_gap": "m", "onset_normal_velocity": "m/s",
    "contact_start": "s", "n_contact_switches": "", "min_lambda_contact": "N",
    "peak_tauL": "N m", "peak_tauR": "N m", "peak_tau1": "N m", "peak_tau2": "N m", "peak_tau": "N m",
    "max_slip": "m/s", "max_penetration": "m", "heading_range": "rad", "max_null_speed": "rad/s",
    "k": "N s/m", "alpha1": "1/s", "alpha2": "1/s", "K_lambda": "N/N", "K_p": "1/s^2", "K_v": "1/s", "K_f": "N/N",
    "tau_f": "s", "x_surface": "m", "point": "m", "x_c": "m", "y_c": "m", "radius": "m",
}


def format_value(value) -> str:
    """``value`` as a human reads it: ``.6g`` for a float, entries joined by ``, `` for a sequence,
    ``name value unit`` entries (:data:`UNITS`) joined by ``; `` for a mapping, ``none`` for None;
    never a Python repr of a container."""
    if value is None:
        return "none"
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):   # NumPy arrays and scalars
        value = value.tolist()
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (list, tuple)):
        return ", ".join(format_value(v) for v in value)
    if isinstance(value, dict):
        return "; ".join(f"{k} {format_value(v)}" + (f" {UNITS[k]}" if UNITS.get(k) else "") for k, v in value.items())
    return str(value)


def quantity_lines(rows, indent: str = "", min_width: int = 18) -> list[str]:
    """Aligned ``name value unit`` lines, the one text layout of a command's numbers.

    Parameters
    ----------
    rows : iterable
        ``(name, value)`` pairs (the unit is ``UNITS.get(name, "")``, see :data:`UNITS`) or
        ``(name, value, unit)`` triples; a mapping is read as its items.
    indent : str
        Put before every line (a section's lines under its heading).
    min_width : int
        Narrowest name column (18 keeps the metric tables of ``simulate`` and ``engine`` as they were).

    Returns
    -------
    list of str
        One line per row, the names and values padded to one column each (no trailing blanks).
    """
    items = rows.items() if isinstance(rows, dict) else rows
    table = [(str(r[0]), format_value(r[1]), r[2] if len(r) > 2 else UNITS.get(r[0], "")) for r in items]
    if not table:
        return []
    wn = max(min_width, max(len(n) for n, _, _ in table))
    wv = max(len(v) for _, v, _ in table)
    return [f"{indent}{n:{wn}s} {v:{wv}s}  {u}".rstrip() if u else f"{indent}{n:{wn}s} {v}" for n, v, u in table]


def gains_lines(gains: dict, indent: str = "  ") -> list[str]:
    """:func:`quantity_lines` of a gains record (``Gains.to_dict()``: name -> diagonal), with units."""
    return quantity_lines(list(gains.items()), indent, min_width=0)


def print_metrics(metrics: dict, keys, as_json: bool, schema: str = "casmm-metrics-1") -> None:
    """Print ``metrics[k]`` for ``keys``: one JSON object (:func:`print_json`, stamped with ``schema``),
    or :func:`quantity_lines`: one aligned ``name value unit`` line each (:data:`UNITS`)."""
    if as_json:
        print_json({k: metrics[k] for k in keys}, schema)
    else:
        for line in quantity_lines([(k, metrics[k]) for k in keys]):
            print(line)


def _got(text) -> str:
    text = str(text)
    return repr(text if len(text) <= 40 else text[:37] + "...")


def real(low: float | None = None, high: float | None = None, *, low_open: bool = True, unit: str = ""):
    """An argparse ``type``: a finite float in ``(low, high]`` (``[low, high]`` with ``low_open=False``).

    NaN, inf, booleans (``true``) and anything ``float`` does not read are refused with one line
    naming the expected form; argparse adds the option's name.
    """
    form = "a finite number" + (f" of {unit}" if unit else "")
    if low is not None:
        form += f" {'>' if low_open else '>='} {low:g}"
    if high is not None:
        form += f"{' and' if low is not None else ''} <= {high:g}"

    def parse(text: str) -> float:
        try:
            v = float(text)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"expected {form}, got {_got(text)}") from None
        if not math.isfinite(v) or (low is not None and (v <= low if low_open else v < low)) \
                or (high is not None and v > high):
            raise argparse.ArgumentTypeError(f"expected {form}, got {_got(text)}")
        return v

    parse.__name__ = "number"
    return parse


def whole(low: int | None = None, high: int | None = None, what: str = "an integer"):
    """An argparse ``type``: an integer in ``[low, high]``; ``1e6`` (an integral float) is read as 1000000.

    Integral floats are accepted so that a resource limit (``--samples 1e9``) answers with the limit
    rather than with "not an integer".
    """
    form = what + (f" >= {low}" if low is not None and high is None else "") \
        + (f" in [{low}, {high}]" if low is not None and high is not None else "")

    def parse(text: str) -> int:
        try:
            v = int(text, 10)
        except (TypeError, ValueError):
            try:
                f = float(text)
            except (TypeError, ValueError):
                f = math.nan
            if not (math.isfinite(f) and f.is_integer()):
                raise argparse.ArgumentTypeError(f"expected {form}, got {_got(text)}") from None
            v = int(f)
        if (low is not None and v < low) or (high is not None and v > high):
            raise argparse.ArgumentTypeError(f"expected {form}, got {_got(text)}")
        return v

    parse.__name__ = "integer"
    return parse


def check_path_text(text: str, what: str = "a path") -> str:
    """``text`` if it can name a file: not empty, no NUL byte, no component over 255 bytes.

    Raises
    ------
    ValueError
        One line saying which of the three (the callers turn it into their error type).
    """
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"expected {what}, got an empty value")
    if "\0" in text:
        raise ValueError(f"expected {what}, got a value with a NUL byte")
    try:
        longest = max(len(os.fsencode(c)) for c in Path(text).parts)
    except UnicodeEncodeError:
        raise ValueError(f"expected {what} the file system can encode, got {_got(text)}") from None
    if longest > MAX_PATH_COMPONENT:
        raise ValueError(f"expected {what} whose components are <= {MAX_PATH_COMPONENT} bytes, got a "
                         f"component of {longest} bytes")
    return text


def path_arg(what: str = "a path"):
    """An argparse ``type`` for a file or folder name: :func:`check_path_text`."""
    def parse(text: str) -> str:
        try:
            return check_path_text(text, what)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parse.__name__ = "path"
    return parse


def gains_spec(text: str) -> str:
    """An argparse ``type`` for ``--gains``/``--start``: ``paper`` or a gains file name (:func:`path_arg`).

    An empty value is an error, never the paper's gains by another name.
    """
    if text == "paper":
        return text
    return path_arg("'paper' or a gains JSON file")(text)


def reject_inapplicable(args, options: dict, why: str) -> None:
    """Raise :class:`CliError` if one of ``options`` (``{dest: "--flag"}``) was given though ``why``.

    An option counts as given when its value is neither None nor False, so the options checked
    here default to None (or False for a flag) and the command fills in the real default.
    """
    for dest, flag in options.items():
        value = getattr(args, dest)
        if value is not None and value is not False:
            raise CliError(f"{flag}: does not apply {why}")


def add_gains_option(p, help: str, default: str | None = None) -> None:
    """Add ``--gains FILE`` (``paper`` or a gains file; read by :func:`gains_from_option`)."""
    p.add_argument("--gains", metavar="FILE", default=default, type=gains_spec, help=help)


def add_condition_option(p, help: str) -> None:
    """Add ``--condition`` (default 1; a condition of the design by number or name, 0 for none; turned
    into a scenario by :func:`scenario_for_condition`)."""
    p.add_argument("--condition", default="1", metavar="C", type=path_arg("a condition number or name"),
                   help=help + " (with --design: the design's conditions by number or name)")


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


def check_preset_condition(args) -> None:
    """Refuse early a ``--condition`` the paper preset does not have, when the run uses the preset.

    The same one line :func:`scenario_for_condition` gives later (:meth:`casmm.design.Design.condition`'s
    rule), but before the gains, the design and CasADi are loaded, so ``casmm simulate --condition x``
    answers at once. With a ``--design`` file nothing is checked here (its conditions are in the file),
    nor a value this check cannot read as the design would: the design's reader decides those.

    Raises
    ------
    CliError
        ``--condition`` is neither ``0``/``nominal``, nor ``1..2``, nor a name of :data:`PAPER_CONDITION_NAMES`.
    """
    if getattr(args, "design", None) not in (None, "paper"):
        return
    condition = args.condition
    text = str(condition).strip()
    names = PAPER_CONDITION_NAMES
    if text in ("0", "nominal") or text in names:
        return
    if text.isdigit():
        try:
            i = int(text)
        except ValueError:   # a Unicode digit int() does not read: the design's reader says what it says
            return
        if 1 <= i <= len(names):
            return
        msg = f"{i} is not one of the design's conditions 1..{len(names)} ({', '.join(names)}) or 0 (none)"
    else:
        msg = f"expected 0, 1..{len(names)} or a name of {list(names)}, got {condition!r}"
    raise CliError(f"--condition {condition}: {msg}")


def scenario_for_condition(condition: str, design=None):
    """The scenario of a ``--condition`` value on ``design`` (default the paper preset): ``"0"`` undisturbed,
    else the design's condition by number or name (:meth:`casmm.design.Design.scenario`); for the
    paper preset ``"1"``/``"2"`` are :meth:`Scenario.paper` itself.

    Raises
    ------
    CliError
        A condition the design does not have (one line listing those it has).
    """
    from casmm.design import Design

    try:
        return (design or Design.paper()).scenario(condition)
    except ConfigError as exc:
        raise CliError(f"--condition {condition}: {str(exc).splitlines()[0].removeprefix('condition: ')}") from None


def add_design_option(p, help: str | None = None) -> None:
    """Add ``--design FILE|paper`` (read by :func:`design_from_options`); ``help`` replaces the default text."""
    p.add_argument("--design", metavar="FILE", default=None, type=path_arg("a design file or 'paper'"),
                   help=help or "the robot, surface, trajectory, conditions, sensor and limits (a casmm design file, "
                        "`casmm init FILE`; docs/your-robot.md) or 'paper'. Default: the paper preset, with "
                        "the --gains file's sensor and limits if it records them. Options given here override "
                        "the file, and the output says so")


def design_from_options(args, gains_provenance: dict | None = None, warn=None):
    """``(design, notes)``: the ``--design`` of ``args`` with what a gains file was tuned for.

    Order (later wins): the paper preset, or the ``--design`` file; without ``--design``, the gains
    file's ``"sensor"`` and ``"limits"`` sections (what the gains were tuned and checked with: a gain
    set used without them would run on another sensor silently); the command's own options (applied
    by the command, which adds its own notes). A gains file that records another design's digest
    prints a one-line warning through ``warn`` (docs/your-robot.md, "Gains and designs"): it is
    allowed, since checking a gain set on another robot is a use, but never silent.

    Raises
    ------
    CliError
        An unreadable design file or bad gains-file section (one line).
    """
    from dataclasses import replace

    from casmm.design import Design, Sensor, resolve_design
    from casmm.loop.sampled import ActuatorLimits

    notes = []
    try:
        design = resolve_design(args.design) if getattr(args, "design", None) else Design.paper()
    except ConfigError as exc:
        raise CliError(str(exc).strip().splitlines()[0]) from None
    if getattr(args, "design", None) is None:
        design = replace(design, source="preset paper (no --design)")
    prov = gains_provenance or {}
    src = prov.get("source", "the gains file")
    recorded = prov.get("design")
    if isinstance(recorded, dict) and recorded.get("digest") and recorded["digest"] != design.digest and warn:
        warn(f"warning: {src} was tuned for design {recorded.get('name')!r} ({recorded['digest']}); this run uses "
             f"design {design.name!r} ({design.digest})")
    if getattr(args, "design", None) is None:
        try:
            if isinstance(prov.get("sensor"), dict):
                from casmm.control.gains import SensorModel

                sm = SensorModel.from_dict(prov["sensor"], f"gains file {src}: sensor")
                design = replace(design, sensor=Sensor(rate=sm.rate, delay=sm.delay, filter_tau=sm.filter_tau,
                                                       noise_std=sm.noise_std), source=design.source)
                notes.append(f"sensor from {src}: {sm.rate:g} Hz, delay {sm.delay}, filter_tau {sm.filter_tau}")
            if isinstance(prov.get("limits"), dict):
                lim = ActuatorLimits.from_dict(prov["limits"])
                design = replace(design, limits=ActuatorLimits.from_params(design.robot, lim.tau_max, lim.mu))
                notes.append(f"limits from {src}: " + "/".join(f"{v:g}" for v in lim.tau_max) + " N m")
        except ConfigError as exc:
            raise CliError(str(exc).strip().splitlines()[0]) from None
    return design, notes


def design_provenance(design, notes=(), **extra) -> dict:
    """What a command's JSON records of its run: the design, the notes (overrides, sources) and ``extra``."""
    return {"design": design.record(), **extra, "notes": list(notes)}


def progress_printer(command: str, quiet: bool):
    """A ``progress(msg)`` callback printing ``casmm <command>: msg`` on stderr, or None when ``quiet``.

    For a script that calls the library's ``progress=`` functions itself; the ``casmm`` commands no
    longer use it: their progress lines are :mod:`logging` records that :func:`casmm.cli.command_logging`
    prints in the same form, with ``--quiet`` and ``-v`` as levels.
    """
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
    from casmm.modes import NULL_SPACE_MODES

    p.add_argument("--null-space", default=None, choices=list(NULL_SPACE_MODES),
                   help="null-space (self-motion) term added to the task-space law (docs/control.md, 'Null "
                        "space'): off = the paper's law; damp = damp the joint motion the task does not see; "
                        "heading = damp plus a spring on the platform heading towards its value at t = 0. "
                        f"Default: the mode of the {file_option} file's \"null_space\" section, else off; "
                        "given explicitly, this option wins over the file")
    p.add_argument("--k-ns", type=real(0), default=None, metavar="1/S",
                   help=f"null-space damping rate (default: the gains file's, else {NULL_SPACE_DEFAULTS['k_ns']:g})")
    p.add_argument("--k-psi", type=real(0, low_open=False), default=None, metavar="NM/RAD",
                   help=f"heading stiffness of --null-space heading (default: the gains file's, else "
                        f"{NULL_SPACE_DEFAULTS['k_psi']:g})")


def _file_null_space(spec: str | None):
    """``(mode, NullSpaceGains | None, keys given)`` of a gains file's ``"null_space"`` section."""
    from casmm.control.gains import NULL_SPACE_KEY, read_gains_document, read_null_space

    if spec is None or spec == "paper":
        return "off", None, set()
    try:
        mode, gains = read_null_space(spec)
    except ConfigError as exc:
        raise CliError(str(exc).strip().splitlines()[0]) from None
    section = read_gains_document(spec)[1].get(NULL_SPACE_KEY)  # the one gains reader (read_null_space's)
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
        if name == "k_psi" and mode == "damp":
            raise CliError(f"{opt}: does not apply to --null-space damp (heading only)")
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
