"""``casmm simulate``: one closed-loop run, metrics as a table or JSON."""

from __future__ import annotations

from casmm.commands._common import (
    add_condition_option,
    add_gains_option,
    add_null_space_option,
    gains_from_option,
    print_metrics,
    scenario_for_condition,
    whole,
    with_null_space_option,
)
from casmm.errors import DivergenceError
from casmm.modes import BACKENDS, CONTROLLER_NAMES, FORCE_MEASUREMENTS, PLANTS

#: Contact models of the continuous loop (casmm.loop.ClosedLoop has no compliant wall).
SIM_CONTACTS = ("scheduled", "unilateral")


def add_parser(sub) -> None:
    """Register ``casmm simulate`` on the sub-command parsers ``sub``."""
    p = sub.add_parser(
        "simulate", help="run one closed-loop simulation and print its metrics",
        description="Run one 12 s closed-loop simulation of the paper's task and print the Table 6 metrics. "
                    "Defaults reproduce the paper's setting (task plant, scheduled contact, exact force loop).")
    p.add_argument("--controller", default="robust", choices=list(CONTROLLER_NAMES),
                   help="robust: the paper's eqs. (15)-(25); model-based: the computed-torque comparison law "
                        "(docs/control.md)")
    add_condition_option(p, "test condition: 1 = 0.5x, 2 = 8x the Section 4 additive disturbance; 0 = none")
    p.add_argument("--plant", default="task", choices=list(PLANTS),
                   help="task: the paper's reduced-order plant (14); joint: the joint-space model (6) with the "
                        "wall as a constraint, self-motion included")
    p.add_argument("--contact", default="scheduled", choices=list(SIM_CONTACTS),
                   help="scheduled: bilateral contact on [T1, T2) as the paper; unilateral: contact when the tip "
                        "reaches the wall, released when the wall would pull")
    p.add_argument("--force-measurement", default="algebraic", choices=list(FORCE_MEASUREMENTS),
                   help="algebraic: the force loop solved exactly; delayed: one-step-old force; filtered: "
                        "first-order sensor")
    add_gains_option(p, "JSON gains file (as written by `casmm tune` or Gains.to_file); default: Table 5 "
                        "(robust) or docs/control.md defaults (model-based)")
    add_null_space_option(p)
    p.add_argument("--substeps", type=whole(1, 100), default=1, help="RK4 sub-steps per 1 ms step (default 1, at most 100)")
    p.add_argument("--backend", default="vm", choices=list(BACKENDS),
                   help="vm: CasADi virtual machine; compiled: generated C (needs a C compiler)")
    p.add_argument("--surface", default="plane", choices=["plane", "tilted", "cylinder"],
                   help="the wall: plane = the paper's x = 2; tilted / cylinder = the model's tilted plane and "
                        "cylinder with Table 3 fitted onto them (casmm.scenario.sets, docs/control.md)")
    p.add_argument("--replay", nargs=2, metavar=("DIR", "ID"), default=None,
                   help="rerun sample ID (its index) of the sweep in DIR exactly as `casmm sweep` ran it (the spec in "
                        "DIR defines the run; the loop options here are ignored) and print the sweep's metrics and "
                        "whether they equal the store's row bit for bit (docs/sweep.md)")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object (the Table 6 keys, "
                                                       "then heading_range and max_null_speed; schema "
                                                       "casmm-simulate-1, docs/cli.md)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    if args.replay is not None:
        return _replay(args)
    from casmm.control import make_controller
    from casmm.loop import METRIC_KEYS, SELF_MOTION_KEYS, ClosedLoop, SimOptions

    gains, _ = gains_from_option(args.gains, args.controller)
    scenario = scenario_for_condition(args.condition)
    if args.surface != "plane":
        from casmm.scenario.sets import scenario_on

        scenario = scenario_on(scenario, args.surface)
    controller = with_null_space_option(make_controller(args.controller, gains), args, args.gains, scenario)
    opts = SimOptions(plant=args.plant, contact=args.contact, force_measurement=args.force_measurement,
                      substeps=args.substeps)
    loop = ClosedLoop(controller, scenario, opts)
    try:
        res = loop.run(args.backend)
    except FloatingPointError as exc:  # NumPy's as well as casmm's: exit status 3 (casmm.cli.EXIT_CODES)
        raise exc if isinstance(exc, DivergenceError) else DivergenceError(str(exc)) from None
    print_metrics(res.metrics(), METRIC_KEYS + SELF_MOTION_KEYS, args.json, schema="casmm-simulate-1")
    return 0


def _replay(args) -> int:
    from casmm.commands._common import print_json
    from casmm.sweep.replay import replay, replay_report

    rep = replay_report(replay(*args.replay))
    if args.json:
        print_json(rep, "casmm-simulate-replay-1")
    else:
        print(f"sweep {rep['name']} sample {rep['index']} (seed {rep['seed']}, {rep['structure']}): "
              f"diverged at {rep['diverged_at']} s; store row matched bit for bit: {rep['matches_store']}")
        for k, v in rep["metrics"].items():
            print(f"{k:22s} {v:.6g}")
    return 0
