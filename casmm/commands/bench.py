"""``casmm bench``: speed benchmarks into results/benchmarks.md (on demand, ``make bench``)."""

from __future__ import annotations

from casmm.commands._common import out_dir, path_arg, print_json, whole
from casmm.commands.reproduce import log_and_progress

#: Most timed repetitions per measurement: each repeats a whole 12 s simulation per backend.
MAX_REPEATS = 100


def add_parser(sub) -> None:
    """Register ``casmm bench`` on the sub-command parsers ``sub``."""
    p = sub.add_parser("bench", help="measure simulation speed per backend, write results/benchmarks.md")
    p.add_argument("--out", default="results", type=path_arg("a folder name"), help="output folder (default: results)")
    p.add_argument("--repeats", type=whole(1, MAX_REPEATS), default=5,
                   help=f"timed repetitions per measurement (median; default 5, at most {MAX_REPEATS})")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (schema casmm-bench-1): the file written and its table rows")
    p.add_argument("--quiet", action="store_true", help="no log or progress")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from casmm.report.bench import write_benchmarks

    path = write_benchmarks(out_dir(args.out), args.repeats,
                            **log_and_progress(write_benchmarks, "bench", args.quiet, args.json))
    text = path.read_text()
    if args.json:
        rows = [line for line in text.splitlines() if line.startswith("|")]
        print_json({"out": str(path), "repeats": args.repeats, "table": rows}, "casmm-bench-1", indent=1)
    else:
        print(text)
    return 0
