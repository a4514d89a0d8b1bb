"""``casmm tune``: bound-driven or simulation-driven gain synthesis (:mod:`casmm.theory.synthesis`); writes a gains
file that ``casmm simulate --gains FILE`` and ``casmm verify --gains FILE`` accept."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from casmm.commands._common import (
    EXIT_NEGATIVE,
    EXIT_OK,
    add_null_space_option,
    gains_from_option,
    gains_spec,
    null_space_from_options,
    out_dir,
    path_arg,
    print_json,
    progress_printer,
    real,
    reject_inapplicable,
    whole,
)
from casmm.errors import CliError
from casmm.modes import PLANTS

#: ``--objective`` / ``--certificate`` choices: casmm.theory's OBJECTIVES and CERTIFICATES, written out so
#: that building the parser does not import casmm.theory (~1 s); tests/commands/test_cli_conventions.py
#: checks they are equal.
OBJECTIVE_CHOICES = ("bound", "tracking")
CERTIFICATE_CHOICES = ("analytic", "sdp", "linear-exact")
#: Statuses of a feasible result (casmm.theory.synthesis): anything else is "ran, answer negative".
FEASIBLE = ("ok", "certified")
#: The search's time budget is a wall-clock limit; a day is the longest a command line should ask for.
MAX_TIME_LIMIT_S = 86400.0
#: Tracking-only options (default None/False so that "given" can be told from "default").
TRACKING_ONLY = {"weights": "--weights", "method": "--method", "max_iter": "--max-iter", "span": "--span",
                 "no_baseline": "--no-baseline"}
#: Defaults of the tracking-only options.
TRACKING_DEFAULTS = {"method": "slsqp", "max_iter": 20, "span": 100.0}


def parse_weights(text: str | None) -> dict | None:
    """The ``--weights`` JSON object: keys from SEARCH_METRICS, finite numbers >= 0, not all zero.

    Raises
    ------
    CliError
        Not JSON, not an object, an unknown key, a boolean/string/NaN/inf/negative weight, or all zero.
    """
    from casmm.theory.synthesis.problem import SEARCH_METRICS

    if text is None:
        return None
    form = "a JSON object such as '{\"rmse_x\": 1, \"tec\": 0.5}' with keys from " + ", ".join(SEARCH_METRICS)
    try:
        data = json.loads(text)
    except (ValueError, RecursionError):
        raise CliError(f"--weights: not valid JSON; expected {form}") from None
    if not isinstance(data, dict):
        raise CliError(f"--weights: expected {form}, got a JSON {type(data).__name__}")
    unknown = sorted(set(data) - set(SEARCH_METRICS))
    if unknown:
        raise CliError(f"--weights: unknown key(s) {unknown}; expected keys from {', '.join(SEARCH_METRICS)}")
    for k, v in data.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)) or v < 0:
            raise CliError(f"--weights: {k} = {v!r}; expected a finite number >= 0 (a weight < 0 rewards error)")
    if data and not any(float(v) > 0 for v in data.values()) and set(data) == set(SEARCH_METRICS):
        raise CliError("--weights: every weight is 0; the objective would be constant")
    return {k: float(v) for k, v in data.items()}


def _out_file(path: str) -> Path:
    """The gains file ``--out`` names, its folder created and checked writable."""
    p = Path(path)
    if p.is_dir():
        raise CliError(f"--out {path}: is a folder, expected a file name for the gains JSON")
    out_dir(str(p.parent) if str(p.parent) else ".", option="--out")
    return p


def _run(args) -> int:
    from casmm.theory import RobotProblem, tune_bound, tune_tracking

    if args.objective == "bound":
        reject_inapplicable(args, TRACKING_ONLY, "to --objective bound (tracking only)")
    for dest, value in TRACKING_DEFAULTS.items():
        if getattr(args, dest) is None:
            setattr(args, dest, value)
    if not (args.span == 0 or args.span > 1):
        raise CliError(f"--span: expected a factor > 1, or 0 for the global bounds, got {args.span:g}")
    weights = parse_weights(args.weights)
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
    feasible = best.status in FEASIBLE
    written = feasible or args.write_infeasible
    if written:
        best.gains.to_file(out_path, **prov)
    report.update(out=str(out_path) if written else None, feasible=feasible, status=best.status)
    if not feasible:   # one line, ahead of the answer on stdout; exit status 4
        keep = "written anyway (--write-infeasible)" if written else "not written (add --write-infeasible to keep it)"
        print(f"casmm tune: {best.status.splitlines()[0] if best.status else 'infeasible'}; {out_path} {keep}",
              file=sys.stderr)
    if args.json:
        print_json(report, "casmm-tune-1", indent=1)
    else:
        term = "" if null_space == "off" else f" with the null-space term {null_space} (fixed)"
        head = f"wrote {out_path}" if written else "no gains file written"
        print(f"{head}: {best.gains.to_dict()}{term} (status: {best.status}, objective {best.objective:.4g})")
    return EXIT_OK if feasible else EXIT_NEGATIVE


def add_parser(sub) -> None:
    """Register ``casmm tune`` on the sub-command parsers ``sub``."""
    p = sub.add_parser("tune", help="synthesise gains (bound-driven or simulation-driven) and write a gains file",
                       description="Synthesise the robust law's gains and write a gains file. With --null-space the "
                                   "term is present in every simulation with its gains fixed; the searches move the "
                                   "law's gains, and the file's \"null_space\" section records the term.")
    p.add_argument("--objective", default="tracking", choices=list(OBJECTIVE_CHOICES),
                   help="bound (minimise a certificate's eps3) or tracking (weighted RMSE/TV/TEC with exact gradients)")
    p.add_argument("--certificate", default=None, choices=list(CERTIFICATE_CHOICES),
                   help="bound: the certificate minimised (default analytic); tracking: required of the result")
    p.add_argument("--max-peak-torque", type=real(0, unit="N m"), default=None,
                   help="torque budget on the simulated peak |tau| (N m)")
    p.add_argument("--out", required=True, type=path_arg("a gains JSON file name"),
                   help="gains JSON file to write, only when the result is feasible (status ok/certified)")
    p.add_argument("--write-infeasible", action="store_true",
                   help="write --out also when the result is infeasible (the exit status is 4 all the same)")
    p.add_argument("--start", default="paper", type=gains_spec,
                   help="starting gains for tracking, and the null-space section's default: 'paper' or a gains file")
    p.add_argument("--weights", default=None, help="tracking: JSON weights (>= 0) of rmse_x, rmse_y, rmse_z, "
                                                   "rmse_f, tv, tec (default 1 each)")
    p.add_argument("--method", default=None, choices=["slsqp", "ipopt"], help="tracking: the optimiser (default slsqp)")
    p.add_argument("--time-limit", type=real(0, MAX_TIME_LIMIT_S, unit="seconds"), default=300.0,
                   help="seconds (gradient run; the baseline gets the same; at most a day)")
    p.add_argument("--max-iter", type=whole(1, 10_000), default=None, help="tracking: optimiser iterations (default 20)")
    p.add_argument("--span", type=real(0, low_open=False), default=None,
                   help="tracking: search gains within [start / span, start * span], span > 1 (0: the global "
                        "bounds; default 100)")
    p.add_argument("--no-baseline", action="store_true", help="tracking: skip the derivative-free baseline")
    p.add_argument("--plant", default="task", choices=list(PLANTS),
                   help="plant every simulation of the search runs on: task = the paper's reduced plant (14), "
                        "joint = the joint-space model (6), where the null space is free")
    p.add_argument("--substeps", type=whole(1, 100), default=1, metavar="N",
                   help="RK4 sub-steps per 1 ms step of every simulation (default 1; the joint plant's condition 2 "
                        "needs 2 with the paper's gains)")
    add_null_space_option(p, file_option="--start")
    p.add_argument("--seed", type=whole(0, 2**32 - 1), default=0, help="seed of the random searches (default 0)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object (schema casmm-tune-1)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=_run)
