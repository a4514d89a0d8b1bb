"""``casmm report``: the model report (:func:`casmm.report.model_report`)."""

from __future__ import annotations


def add_parser(sub) -> None:
    """Register ``casmm report`` on the sub-command parsers ``sub``."""
    p = sub.add_parser("report", help="print the model report (readings, M(q0), initial tip)")
    p.add_argument("--params", default="paper", choices=["paper", "paper-eq40"],
                   help="parameter preset (default: paper = Table 4 with the Table 5 tip height)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from casmm.params import RobotParams
    from casmm.report.model_report import model_report

    print(model_report(RobotParams.preset(args.params)))
    return 0
