"""``casmm engine``: the controller in closed loop with the rolling MuJoCo scene, metrics as JSON."""

from __future__ import annotations

from casmm.commands._common import (
    add_design_option,
    design_from_options,
    design_provenance,
    print_json,
    add_condition_option,
    add_gains_option,
    add_null_space_option,
    check_preset_condition,
    gains_from_option,
    print_metrics,
    real,
    reject_inapplicable,
    scenario_for_condition,
    whole,
    with_null_space_option,
)
from casmm.errors import CliError, EngineDiverged

#: Memory the engine's logs may take (bytes): one float64 per logged entry per control step,
#: allocated before the run (casmm.engine.loop), so a refusal costs nothing.
MAX_LOG_BYTES = 1 << 30
#: Wall time of one 1 kHz control step, measured (`casmm engine --duration 2 --json`: 2000 steps in
#: 0.27 s on the 2-core CI machine), used for the estimate in the refusal only.
STEP_WALL_S = 1.4e-4


def add_parser(sub) -> None:
    """Register ``casmm engine`` on the sub-command parsers ``sub``."""
    p = sub.add_parser(
        "engine", help="run the controller against the MuJoCo rolling scene and print its metrics",
        description="Close the loop around the independent MuJoCo scene (wheels rolling on a floor by "
                    "friction, compliant wall) with the same casmm controller Function, and print the "
                    "metrics of `casmm simulate` plus the measured slip of (39) and wall penetration "
                    "(docs/engine.md, 'Closed loops'). Needs the optional dependency mujoco.")
    p.add_argument("--mode", default="torque", choices=["torque", "cascade"],
                   help="torque: the controller's torque applied at the joints; cascade: the paper's Section 5 "
                        "structure (model velocity command, acceleration limits, wheel velocity PID, arm "
                        "position PID with a 20 rad/s velocity limit)")
    add_gains_option(p, "JSON gains file of the robust controller (as written by Gains.to_file); default Table 5")
    add_condition_option(p, "test condition: 1 = 0.5x, 2 = 8x the Section 4 disturbance; 0 = none")
    add_null_space_option(p)
    p.add_argument("--duration", type=real(0, unit="seconds"), default=None, metavar="S",
                   help="simulated seconds (default: the scenario's 12 s); refused when the logs would exceed "
                        f"{MAX_LOG_BYTES >> 30} GiB (~1500 s at 1 kHz)")
    add_design_option(p)
    p.add_argument("--force-measurement", default=None, choices=["algebraic", "delayed"],
                   help="algebraic: the force loop solved within each step, as the paper's Simulink model and "
                        "`casmm simulate`; delayed: the controller sees the previous step's contact force "
                        "(a sampled sensor). Default: the design's sensor (the paper: algebraic)")
    p.add_argument("--filter-tau", type=real(0, 1, unit="s"), default=None, metavar="S",
                   help="delayed: first-order force filter time constant (s) in the controller; default the "
                        "--gains file's \"sensor\" section (casmm tune --loop sampled), else none")
    p.add_argument("--control-rate", type=whole(1000, 100_000), default=None, metavar="HZ",
                   help="controller rate in Hz, a multiple of 1000 (default the design's, 1000 for the paper; the "
                        "engine steps at this rate)")
    p.add_argument("--half-linear-command", action="store_true",
                   help="cascade mode: halve the linear velocity command as the paper's Gazebo study did")
    p.add_argument("--cascade-command", default=None, choices=["commanded", "limited"],
                   help="cascade mode: the torque whose model rate the velocity command integrates: commanded = "
                        "the controller's torque as it is, limited = clipped at the actuator limits (what the "
                        "motors give). Default: the --gains file's \"cascade\" section, else commanded")
    p.add_argument("--arm-anti-windup", default=None, choices=["on", "off"],
                   help="cascade mode: keep the arm angle command within torque limit / Kp of the measured angle "
                        "and reset the arm velocity command where it was clamped (docs/engine.md). Default: the "
                        "--gains file's \"cascade\" section, else off")
    p.add_argument("--noise", type=real(0, low_open=False), nargs=3, default=None, metavar=("Q", "NU", "F"),
                   help="measurement noise standard deviations: q (m, rad), nu (rad/s), force (N)")
    p.add_argument("--seed", type=whole(0, 2**32 - 1), default=0, help="seed of the measurement noise (default 0)")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object (those of `casmm "
                                                       "simulate` in its order, then max_slip, max_penetration, "
                                                       "heading_range, max_null_speed)")
    p.set_defaults(func=_run)


def check_resources(duration: float | None, control_rate: int) -> None:
    """Refuse a run whose logs would exceed :data:`MAX_LOG_BYTES`, before anything is allocated.

    Raises
    ------
    CliError
        One line with the estimated memory and time and the options that lower them.
    """
    from casmm.engine.result import ENGINE_SIGNALS
    from casmm.scenario import Scenario

    T = Scenario.paper(1).trajectory.T3 if duration is None else duration
    steps = T * control_rate
    per_step = 8 * sum(size for _, size in ENGINE_SIGNALS)
    need = steps * per_step
    if need > MAX_LOG_BYTES:
        hours = steps * STEP_WALL_S / 3600
        raise CliError(f"--duration {T:g}: {steps:.3g} control steps need ~{need / 2**30:.3g} GiB of logs "
                       f"(~{hours:.3g} h), over the {MAX_LOG_BYTES >> 30} GiB limit; lower --duration (at most "
                       f"{MAX_LOG_BYTES / per_step / control_rate:.0f} s at {control_rate} Hz) or --control-rate")


def _filter_tau(args):
    """The force filter of a delayed measurement: ``--filter-tau``, else the gains file's sensor model.

    A file's sensor model is used only with ``--force-measurement delayed`` (the algebraic loop has no
    sensor); a note on stderr says when the file assumed another control rate.
    """
    import sys

    from casmm.control.gains import read_sensor
    from casmm.errors import ConfigError

    if args.force_measurement != "delayed":
        if args.filter_tau is not None:
            raise CliError("--filter-tau: needs --force-measurement delayed (the algebraic loop has no sensor)")
        return None
    if args.filter_tau is not None:
        return args.filter_tau
    if args.gains in (None, "paper"):
        return None
    try:
        sensor = read_sensor(args.gains)
    except ConfigError as exc:
        raise CliError(str(exc).splitlines()[0]) from None
    if sensor is None:
        return None
    if sensor.rate != (args.control_rate or 1000):
        print(f"casmm engine: note: {args.gains} assumes a {sensor.rate:g} Hz control rate, running at "
              f"{args.control_rate} Hz", file=sys.stderr)
    return sensor.filter_tau


def cascade_from_options(args, base=None):
    """The :class:`~casmm.engine.cascade.CascadeSettings` of the cascade options and the gains file.

    Each of ``command_torque`` and ``arm_anti_windup`` is the option's if given (the option wins),
    else the ``--gains`` file's ``"cascade"`` section's (:meth:`CascadeSettings.from_dict`), else
    the default (``base``: a design's settings); ``--half-linear-command`` sets ``linear_command_scale = 0.5``. In torque mode the
    options are refused by :func:`_run` and a file's section does not apply (the defaults).

    Raises
    ------
    CliError
        A bad ``"cascade"`` section (one line naming the file and the key).
    """
    from dataclasses import replace

    from casmm.control.gains import read_gains_document
    from casmm.engine.cascade import CASCADE_KEY, CascadeSettings
    from casmm.errors import ConfigError

    settings = CascadeSettings() if base is None else base     # base: a design's [cascade]
    if args.mode != "cascade":
        return settings
    if args.gains not in (None, "paper"):
        data = read_gains_document(args.gains)[1]     # the one gains reader (every section checked)
        if CASCADE_KEY in data:
            try:
                settings = CascadeSettings.from_dict(data[CASCADE_KEY], f"gains file {args.gains}: {CASCADE_KEY}")
            except ConfigError as exc:
                raise CliError(str(exc).strip().splitlines()[0]) from None
    if args.cascade_command is not None:
        settings = replace(settings, command_torque=args.cascade_command)
    if args.arm_anti_windup is not None:
        settings = replace(settings, arm_anti_windup=args.arm_anti_windup == "on")
    if args.half_linear_command:
        settings = replace(settings, linear_command_scale=0.5)
    return settings


def _run(args) -> int:
    check_preset_condition(args)   # before anything heavy is imported: an argument error answers at once
    if args.design is not None:
        return _run_design(args)
    if args.force_measurement is None:
        args.force_measurement = "algebraic"
    if args.control_rate is None:
        args.control_rate = 1000
    if args.control_rate % 1000:
        raise CliError(f"--control-rate: expected a positive multiple of 1000 Hz, got {args.control_rate}")
    if args.mode != "cascade":
        reject_inapplicable(args, {"half_linear_command": "--half-linear-command",
                                   "cascade_command": "--cascade-command", "arm_anti_windup": "--arm-anti-windup"},
                            "in --mode torque (cascade mode only)")
    check_resources(args.duration, args.control_rate)
    try:
        import mujoco  # noqa: F401  (optional dependency: fail with one line, not a traceback)
    except ImportError:
        raise CliError("the engine needs MuJoCo, which is not installed: pip install mujoco "
                       "(or `make test`, which installs the test extra)") from None
    from dataclasses import replace

    from casmm.control import make_controller
    from casmm.engine.loop import ENGINE_METRIC_KEYS, EngineLoop, EngineOptions
    from casmm.loop import METRIC_KEYS, SELF_MOTION_KEYS
    gains, _ = gains_from_option(args.gains, "robust")
    filter_tau = _filter_tau(args)
    cascade = cascade_from_options(args)
    scenario = scenario_for_condition(args.condition)
    controller = with_null_space_option(make_controller("robust", gains), args, args.gains, scenario)
    opts = EngineOptions(mode=args.mode, force_measurement=args.force_measurement,
                         control_substeps=args.control_rate // 1000, seed=args.seed, filter_tau=filter_tau,
                         cascade=cascade)
    if args.noise is not None:
        opts = replace(opts, noise_q=args.noise[0], noise_nu=args.noise[1], noise_force=args.noise[2])
    try:
        res = EngineLoop(controller, scenario, opts).run(args.duration)
    except EngineDiverged as exc:   # a numerical failure: exit status 3 (casmm.cli.EXIT_CODES)
        raise EngineDiverged(f"{exc} (docs/engine.md, 'Closed loops', explains the failure modes)",
                             exc.result) from None
    from casmm.design import Design

    _print(args, res, Design.paper(), [], controller, scenario, opts)
    return 0


def _print(args, res, design, notes, controller, scenario, opts) -> None:
    """The metrics (table or JSON) with what produced them (``"run"``: design, gains, scenario, options)."""
    from casmm.engine.loop import ENGINE_METRIC_KEYS
    from casmm.loop import METRIC_KEYS, SELF_MOTION_KEYS

    m = res.metrics()
    keys = tuple(METRIC_KEYS) + ENGINE_METRIC_KEYS + tuple(SELF_MOTION_KEYS)
    duration = scenario.trajectory.T3 if args.duration is None else args.duration
    record = design_provenance(design, notes, gains=controller.gains.to_dict(), controller=controller.name,
                               scenario=scenario.to_dict(), backend="mujoco", options=opts.describe(),
                               horizon_s=duration)
    if args.json:
        print_json({**{k: m[k] for k in keys}, "run": record}, "casmm-engine-1")
        return
    print(design.summary())
    print(f"MuJoCo {opts.mode} mode, {opts.force_measurement} force, scenario {scenario.name}, {duration:g} s")
    for n in notes:
        print(f"note: {n}")
    print_metrics(m, keys, False)


def _run_design(args) -> int:
    """``casmm engine --design FILE``: the design's robot (scene and controller model), surface, task, sensor,
    limits and cascade settings; the command's options override them (the output says so)."""
    import sys
    from dataclasses import replace

    from casmm.control import make_controller
    from casmm.control.null_space import with_null_space
    from casmm.engine.loop import EngineLoop
    from casmm.errors import ConfigError

    check_resources(args.duration, args.control_rate or 1000)
    try:
        import mujoco  # noqa: F401
    except ImportError:
        raise CliError("the engine needs MuJoCo, which is not installed: pip install mujoco") from None
    gains, gprov = gains_from_option(args.gains, "robust")
    design, notes = design_from_options(args, gprov, warn=lambda m: print(f"casmm engine: {m}", file=sys.stderr))
    if args.control_rate is not None and args.control_rate != design.sensor.rate:
        raise CliError(f"--control-rate {args.control_rate}: the design's control rate is {design.sensor.rate:g} Hz "
                       "(its [sensor] rate); change it there")
    if design.sensor.rate % 1000:
        raise CliError(f"--design: the engine runs at whole kHz; the design's rate is {design.sensor.rate:g} Hz")
    scenario = scenario_for_condition(args.condition, design)
    controller = with_null_space_option(make_controller("robust", gains), args, args.gains, scenario)
    if args.null_space is None and design.null_space != "off" and controller.name == "robust":
        controller = with_null_space(controller, design.null_space, design.null_space_gains)
    try:
        opts = design.engine_options(args.mode, seed=args.seed)
    except ConfigError as exc:
        raise CliError(f"--design: {str(exc).splitlines()[0]}") from None
    if args.force_measurement is not None and args.force_measurement != opts.force_measurement:
        notes.append(f"--force-measurement {args.force_measurement} overrides the design's sensor")
        opts = replace(opts, force_measurement=args.force_measurement,
                       filter_tau=opts.filter_tau if args.force_measurement == "delayed" else None)
    if args.filter_tau is not None:
        notes.append(f"--filter-tau {args.filter_tau:g} overrides the design's filter")
        opts = replace(opts, filter_tau=args.filter_tau)
    if args.mode == "cascade":
        for dest, field in (("cascade_command", "command_torque"), ("arm_anti_windup", "arm_anti_windup")):
            if getattr(args, dest) is not None:
                notes.append(f"--{dest.replace('_', '-')} overrides the design's cascade {field}")
        cascade = cascade_from_options(args, base=design.cascade)
        opts = replace(opts, cascade=cascade)
    else:
        reject_inapplicable(args, {"half_linear_command": "--half-linear-command",
                                   "cascade_command": "--cascade-command", "arm_anti_windup": "--arm-anti-windup"},
                            "in --mode torque (cascade mode only)")
    if args.noise is not None:
        opts = replace(opts, noise_q=args.noise[0], noise_nu=args.noise[1], noise_force=args.noise[2])
    try:
        res = EngineLoop(controller, scenario, opts, params=design.robot).run(args.duration)
    except EngineDiverged as exc:
        raise EngineDiverged(f"{exc} (docs/engine.md, 'Closed loops', explains the failure modes)",
                             exc.result) from None
    _print(args, res, design, notes, controller, scenario, opts)
    return 0
