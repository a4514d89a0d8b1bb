"""``casmm tune``: bound-driven or simulation-driven gain synthesis (:mod:`casmm.theory.synthesis`); writes a gains
file that ``casmm simulate --gains FILE`` and ``casmm verify --gains FILE`` accept."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from casmm.commands._common import gains_from_option, out_dir, progress_printer
from casmm.errors import CliError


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
    out_path = _out_file(args.out)
    x0, _ = gains_from_option(args.start, "robust")
    progress = progress_printer("tune", args.quiet)
    problem = RobotProblem(switch_integrator=False)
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
    best.gains.to_file(out_path, **json.loads(json.dumps(prov, default=str)))
    report["out"] = str(out_path)
    if best.status not in ("ok", "certified"):
        print(f"casmm tune: {best.status}", file=sys.stderr)
    if args.json:
        print(json.dumps(report, indent=1, default=str))
    else:
        print(f"wrote {out_path}: {best.gains.to_dict()} (status: {best.status}, objective {best.objective:.4g})")
    return 0


def add_parser(sub) -> None:
    """Register ``casmm tune`` on the sub-command parsers ``sub``."""
    p = sub.add_parser("tune", help="synthesise gains (bound-driven or simulation-driven) and write a gains file")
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
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_run)
