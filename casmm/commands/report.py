"""``casmm report``: the model report (:func:`casmm.report.model_report`)."""

from __future__ import annotations

from casmm.commands._common import print_json


def add_parser(sub) -> None:
    """Register ``casmm report`` on the sub-command parsers ``sub``."""
    p = sub.add_parser("report", help="print the model report (readings, M(q0), initial tip)")
    p.add_argument("--params", default="paper", choices=["paper", "paper-eq40"],
                   help="parameter preset (default: paper = Table 4 with the Table 5 tip height)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (schema casmm-report-1): the preset, its parameter record and "
                        "the report's lines")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from casmm.params import RobotParams
    from casmm.report.model_report import model_report

    params = RobotParams.preset(args.params)
    text = model_report(params)
    if args.json:
        print_json({"params": args.params, "record": params.to_dict(), "lines": text.splitlines()},
                   "casmm-report-1", indent=1)
    else:
        print(text)
    return 0
