"""``casmm simulate``: one closed-loop run, metrics as a table or JSON."""

from __future__ import annotations

ORDER = 20


def add_parser(sub) -> None:
    p = sub.add_parser(
        "simulate", help="run one closed-loop simulation and print its metrics",
        description="Run one 12 s closed-loop simulation of the paper's task and print the Table 6 metrics. "
                    "Defaults reproduce the paper's setting (task plant, scheduled contact, exact force loop).")
    p.add_argument("--controller", default="robust", choices=["robust", "model-based"],
                   help="robust: the paper's eqs. (15)-(25); model-based: the computed-torque comparison law "
                        "(docs/control.md)")
    p.add_argument("--condition", default="1", choices=["0", "1", "2"],
                   help="test condition: 1 = 0.5x, 2 = 8x the Section 4 additive disturbance; 0 = none")
    p.add_argument("--plant", default="task", choices=["task", "joint"],
                   help="task: the paper's reduced-order plant (14); joint: the joint-space model (6) with the "
                        "wall as a constraint, self-motion included")
    p.add_argument("--contact", default="scheduled", choices=["scheduled", "unilateral"],
                   help="scheduled: bilateral contact on [T1, T2) as the paper; unilateral: contact when the tip "
                        "reaches the wall, released when the wall would pull")
    p.add_argument("--force-measurement", default="algebraic", choices=["algebraic", "delayed", "filtered"],
                   help="algebraic: the force loop solved exactly; delayed: one-step-old force; filtered: "
                        "first-order sensor")
    p.add_argument("--gains", metavar="FILE", default=None,
                   help="JSON gains file (as written by `casmm tune` or Gains.to_file); default: Table 5 "
                        "(robust) or docs/control.md defaults (model-based)")
    p.add_argument("--substeps", type=int, default=1, help="RK4 sub-steps per 1 ms step (default 1)")
    p.add_argument("--backend", default="vm", choices=["vm", "compiled"],
                   help="vm: CasADi virtual machine; compiled: generated C (needs a C compiler)")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from casmm.cli import print_metrics
    from casmm.control import load_gains, make_controller
    from casmm.metrics import METRIC_KEYS
    from casmm.scenario import Scenario
    from casmm.simulate import ClosedLoop, SimOptions

    gains = load_gains(args.gains, args.controller) if args.gains else None
    scenario = Scenario.nominal() if args.condition == "0" else Scenario.paper(int(args.condition))
    opts = SimOptions(plant=args.plant, contact=args.contact, force_measurement=args.force_measurement,
                      substeps=args.substeps)
    try:
        res = ClosedLoop(make_controller(args.controller, gains), scenario, opts).run(args.backend)
    except FloatingPointError as exc:
        raise ValueError(str(exc)) from None
    print_metrics(res.metrics(), METRIC_KEYS, args.json)
    return 0
