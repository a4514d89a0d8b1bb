"""``casmm engine``: the controller in closed loop with the rolling MuJoCo scene, metrics as JSON."""

from __future__ import annotations

from casmm.commands._common import (add_condition_option, add_gains_option, add_null_space_option, gains_from_option,
                                    print_metrics, scenario_for_condition, with_null_space_option)
from casmm.errors import CliError, EngineDiverged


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
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="simulated seconds (default: the scenario's 12 s)")
    p.add_argument("--force-measurement", default="algebraic", choices=["algebraic", "delayed"],
                   help="algebraic: the force loop solved within each step, as the paper's Simulink model and "
                        "`casmm simulate`; delayed: the controller sees the previous step's contact force "
                        "(a sampled sensor)")
    p.add_argument("--control-rate", type=int, default=1000, metavar="HZ",
                   help="controller rate in Hz, a multiple of 1000 (default 1000; the engine steps at this rate)")
    p.add_argument("--half-linear-command", action="store_true",
                   help="cascade mode: halve the linear velocity command as the paper's Gazebo study did")
    p.add_argument("--noise", type=float, nargs=3, default=None, metavar=("Q", "NU", "F"),
                   help="measurement noise standard deviations: q (m, rad), nu (rad/s), force (N)")
    p.add_argument("--seed", type=int, default=0, help="seed of the measurement noise (default 0)")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object (those of `casmm "
                                                       "simulate` in its order, then max_slip, max_penetration, "
                                                       "heading_range, max_null_speed)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    try:
        import mujoco  # noqa: F401  (optional dependency: fail with one line, not a traceback)
    except ImportError:
        raise CliError("the engine needs MuJoCo, which is not installed: pip install mujoco "
                       "(or `make test`, which installs the test extra)") from None
    from dataclasses import replace

    from casmm.control import make_controller
    from casmm.engine.loop import ENGINE_METRIC_KEYS, EngineLoop, EngineOptions
    from casmm.loop import METRIC_KEYS, SELF_MOTION_KEYS

    if args.duration is not None and not args.duration > 0:
        raise CliError(f"--duration: expected a number of seconds > 0, got {args.duration}")
    if args.control_rate <= 0 or args.control_rate % 1000:
        raise CliError(f"--control-rate: expected a positive multiple of 1000 Hz, got {args.control_rate}")
    gains, _ = gains_from_option(args.gains, "robust")
    scenario = scenario_for_condition(args.condition)
    controller = with_null_space_option(make_controller("robust", gains), args, args.gains, scenario)
    opts = EngineOptions(mode=args.mode, force_measurement=args.force_measurement,
                         control_substeps=args.control_rate // 1000, seed=args.seed)
    if args.noise is not None:
        opts = replace(opts, noise_q=args.noise[0], noise_nu=args.noise[1], noise_force=args.noise[2])
    if args.half_linear_command:
        opts = replace(opts, cascade=replace(opts.cascade, linear_command_scale=0.5))
    try:
        res = EngineLoop(controller, scenario, opts).run(args.duration)
    except EngineDiverged as exc:
        raise CliError(f"{exc} (docs/engine.md, 'Closed loops', explains the failure modes)") from None
    m = res.metrics()
    print_metrics(m, tuple(METRIC_KEYS) + ENGINE_METRIC_KEYS + tuple(SELF_MOTION_KEYS), args.json)
    return 0
