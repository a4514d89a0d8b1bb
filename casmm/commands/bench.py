"""``casmm bench``: speed benchmarks into results/benchmarks.md (on demand, ``make bench``)."""

from __future__ import annotations

from casmm.commands._common import out_dir
from casmm.errors import CliError


def add_parser(sub) -> None:
    """Register ``casmm bench`` on the sub-command parsers ``sub``."""
    p = sub.add_parser("bench", help="measure simulation speed per backend, write results/benchmarks.md")
    p.add_argument("--out", default="results", help="output folder (default: results)")
    p.add_argument("--repeats", type=int, default=5, help="timed repetitions per measurement (median)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from casmm.report.bench import write_benchmarks

    if args.repeats < 1:
        raise CliError(f"--repeats: expected an integer >= 1, got {args.repeats}")
    path = write_benchmarks(out_dir(args.out), args.repeats)
    print(path.read_text())
    return 0
