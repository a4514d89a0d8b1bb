"""``casmm tune``: bound-driven or simulation-driven gain synthesis (:mod:`casmm.theory.synthesis`); writes a gains
file that ``casmm simulate --gains FILE`` and ``casmm verify --gains FILE`` accept."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from casmm.commands._common import (add_null_space_option, gains_from_option, null_space_from_options, out_dir,
                                    progress_printer)
from casmm.errors import CliError
from casmm.modes import PLANTS


def _out_file(path: str) -> Path:
    """The gains file ``--out`` names, its folder created and checked writable."""
    p = Path(path)
    if p.is_dir():
        raise CliError(f"--out {path}: is a folder, expected a file name for the gains JSON")
    out_dir(str(p.parent) if str(p.parent) else ".", option="--out")
    return p


def _run(args) -> int:
    from casmm.theory import CERTIFICATES, OBJECTIVES, RobotProblem, tune_bound, tune_tracking

    if args.objective not in OBJECTIVES:
        raise CliError(f"--objective: expected one of {', '.join(OBJECTIVES)}, got {args.objective!r}")
    if args.certificate is not None and args.certificate not in CERTIFICATES:
        raise CliError(f"--certificate: unknown certificate {args.certificate!r}; expected one of "
                       f"{', '.join(CERTIFICATES)}")
    if not (args.span == 0 or args.span > 1):
        raise CliError(f"--span: expected a factor > 1, or 0 for the global bounds, got {args.span}")
    if args.max_peak_torque is not None and not args.max_peak_torque > 0:
        raise CliError(f"--max-peak-torque: expected a positive number of N m, got {args.max_peak_torque}")
    if not 1 <= args.substeps <= 100:
        raise CliError(f"--substeps: expected an integer in [1, 100], got {args.substeps}")
    out_path = _out_file(args.out)
    x0, _ = gains_from_option(args.start, "robust")
    from casmm.loop import SimOptions
    from casmm.scenario import Scenario

    # the term's psi_d defaults to the heading at t = 0, the same in both test conditions (Table 5)
    null_space, ns_gains = null_space_from_options(args, args.start, Scenario.paper(1))
    progress = progress_printer("tune", args.quiet)
    problem = RobotProblem(options=SimOptions(plant=args.plant, substeps=args.substeps), switch_integrator=False,
                           null_space=null_space, null_space_gains=ns_gains)
    if args.objective == "bound":
        res = tune_bound(problem, args.certificate or "analytic", max_peak_torque=args.max_peak_torque,
                         seed=args.seed, time_limit=args.time_limit, progress=progress)
        report = {"objective": "bound", "result": res.to_dict()}
        best = res
    else:
        weights = json.loads(args.weights) if args.weights else None
        if weights is not None and not isinstance(weights, dict):
            raise CliError("--weights: expected a JSON object such as '{\"rmse_x\": 1, \"tec\": 0.5}'")
        runs = tune_tracking(problem, weights=weights, max_peak_torque=args.max_peak_torque,
                             certificate=args.certificate, x0=x0, method=args.method, time_limit=args.time_limit,
                             max_iter=args.max_iter, baseline=not args.no_baseline, seed=args.seed,
                             span=args.span if args.span > 0 else None, progress=progress)
        best = runs["gradient"]
        report = {"objective": "tracking", **{k: v.to_dict() for k, v in runs.items()}}
    prov = {"objective": args.objective, "status": best.status, "method": best.method,
            "scenarios": [s.name for s in problem.scenarios], "certificate": args.certificate,
            "max_peak_torque": args.max_peak_torque, "seed": args.seed, "objective_value": best.objective,
            "start": args.start, "tool": "casmm tune"}
    if args.plant != "task" or args.substeps != 1:   # (the defaults write the file they always wrote)
        prov.update(plant=args.plant, substeps=args.substeps)
    if null_space != "off":
        from casmm.control.gains import NULL_SPACE_KEY, null_space_to_dict

        prov[NULL_SPACE_KEY] = null_space_to_dict(null_space, ns_gains)
    best.gains.to_file(out_path, **json.loads(json.dumps(prov, default=str)))
    report["out"] = str(out_path)
    if best.status not in ("ok", "certified"):
        print(f"casmm tune: {best.status}", file=sys.stderr)
    if args.json:
        print(json.dumps(report, indent=1, default=str))
    else:
        term = "" if null_space == "off" else f" with the null-space term {null_space} (fixed)"
        print(f"wrote {out_path}: {best.gains.to_dict()}{term} (status: {best.status}, objective {best.objective:.4g})")
    return 0


def add_parser(sub) -> None:
    """Register ``casmm tune`` on the sub-command parsers ``sub``."""
    p = sub.add_parser("tune", help="synthesise gains (bound-driven or simulation-driven) and write a gains file",
                       description="Synthesise the robust law's gains and write a gains file. With --null-space the "
                                   "term is present in every simulation with its gains fixed; the searches move the "
                                   "law's gains, and the file's \"null_space\" section records the term.")
    p.add_argument("--objective", default="tracking", help="bound (minimise a certificate's eps3) or tracking "
                                                           "(weighted RMSE/TV/TEC with exact gradients)")
    p.add_argument("--certificate", default=None, help="analytic, sdp or linear-exact (bound: the certificate "
                                                       "minimised; tracking: required of the result)")
    p.add_argument("--max-peak-torque", type=float, default=None, help="torque budget on the simulated peak |tau| (N m)")
    p.add_argument("--out", required=True, help="gains JSON file to write")
    p.add_argument("--start", default="paper", help="starting gains for tracking: 'paper' or a gains file")
    p.add_argument("--weights", default=None, help="JSON weights of rmse_x, rmse_y, rmse_z, rmse_f, tv, tec")
    p.add_argument("--method", default="slsqp", choices=["slsqp", "ipopt"])
    p.add_argument("--time-limit", type=float, default=300.0, help="seconds (gradient run; the baseline gets the same)")
    p.add_argument("--max-iter", type=int, default=20)
    p.add_argument("--span", type=float, default=100.0,
                   help="tracking: search gains within [start / span, start * span] (0: the global bounds)")
    p.add_argument("--no-baseline", action="store_true", help="skip the derivative-free baseline")
    p.add_argument("--plant", default="task", choices=list(PLANTS),
                   help="plant every simulation of the search runs on: task = the paper's reduced plant (14), "
                        "joint = the joint-space model (6), where the null space is free")
    p.add_argument("--substeps", type=int, default=1, metavar="N",
                   help="RK4 sub-steps per 1 ms step of every simulation (default 1; the joint plant's condition 2 "
                        "needs 2 with the paper's gains)")
    add_null_space_option(p, file_option="--start")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_run)
