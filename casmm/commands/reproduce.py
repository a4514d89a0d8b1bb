"""``casmm reproduce``: regenerate results/ (the main job of ``make reproduce``)."""

from __future__ import annotations

import sys

from casmm.commands._common import out_dir, path_arg, print_json


def add_parser(sub) -> None:
    """Register ``casmm reproduce`` on the sub-command parsers ``sub``."""
    p = sub.add_parser("reproduce", help="regenerate the paper's Section 4 study into results/ (the main job)")
    p.add_argument("--out", default="results", type=path_arg("a folder name"), help="output folder (default: results)")
    p.add_argument("--backend", default=None, choices=["vm", "compiled"],
                   help="simulation backend (default: compiled when a C compiler is available, else vm)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (schema casmm-reproduce-1): the folder, its files, the backend, the "
                        "Table 6 metrics; the log goes to stderr")
    p.add_argument("--quiet", action="store_true", help="no log or progress on stderr/stdout")
    p.set_defaults(func=_run)


def log_and_progress(fn, command: str, quiet: bool, as_json: bool) -> dict:
    """The ``log=``/``progress=`` keywords of a report function ``fn`` for the options ``--quiet``/``--json``.

    ``--quiet`` silences both; ``--json`` sends the log to stderr (stdout holds the one JSON object).
    ``progress`` is passed (as None) only if ``fn`` takes it: the progress lines are records of
    ``fn``'s module logger, which :func:`casmm.cli.command_logging` prints (``--quiet`` raises its level).
    """
    import inspect   # here, not at the top: `casmm --help` builds every parser and must stay light (issue 28)

    def say(msg):
        print(msg, file=sys.stderr if as_json else sys.stdout, flush=True)

    kw = {"log": (lambda msg: None) if quiet else say}
    if "progress" in inspect.signature(fn).parameters:
        kw["progress"] = None
    return kw


def _run(args) -> int:
    from casmm.report.reproduce import reproduce

    out = out_dir(args.out)
    summary = reproduce(out, backend=args.backend, **log_and_progress(reproduce, "reproduce", args.quiet, args.json))
    if args.json:
        table6 = {f"{c}/{k}": v for (c, k), v in summary.get("metrics", {}).items()}
        print_json({"out": str(out), "files": sorted(str(f.relative_to(out)) for f in out.rglob("*") if f.is_file()),
                    "backend": summary.get("backend"), "wall_s": summary.get("wall_s"), "table6": table6},
                   "casmm-reproduce-1", indent=1)
    return 0
