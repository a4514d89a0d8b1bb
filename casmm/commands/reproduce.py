"""``casmm reproduce``: regenerate results/ (the main job of ``make reproduce``)."""

from __future__ import annotations

from casmm.commands._common import out_dir


def add_parser(sub) -> None:
    """Register ``casmm reproduce`` on the sub-command parsers ``sub``."""
    p = sub.add_parser("reproduce", help="regenerate the paper's Section 4 study into results/ (the main job)")
    p.add_argument("--out", default="results", help="output folder (default: results)")
    p.add_argument("--backend", default=None, choices=["vm", "compiled"],
                   help="simulation backend (default: compiled when a C compiler is available, else vm)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from casmm.report.reproduce import reproduce

    reproduce(out_dir(args.out), backend=args.backend)
    return 0
