"""``casmm bench``: speed benchmarks into results/benchmarks.md (on demand, ``make bench``)."""

from __future__ import annotations

from casmm.commands._common import out_dir, path_arg, print_json, whole
from casmm.commands.reproduce import log_and_progress

#: Fewest timed repetitions per measurement: every ratio is a median of at least this many
#: interleaved repetitions (issue 28; :data:`casmm.report.bench.MIN_REPEATS`, kept equal by a test).
MIN_REPEATS = 5

#: Most timed repetitions per measurement: each repeats a whole 12 s simulation per backend.
MAX_REPEATS = 100

#: Most rounds of the referee's ratios (each round ~50 CPU-s: 2.5 min wall at a load average of 5).
MAX_ROUNDS = 10


def add_parser(sub) -> None:
    """Register ``casmm bench`` on the sub-command parsers ``sub``."""
    p = sub.add_parser("bench", help="measure simulation speed per backend, write results/benchmarks.md")
    p.add_argument("--out", default="results", type=path_arg("a folder name"), help="output folder (default: results)")
    p.add_argument("--repeats", type=whole(MIN_REPEATS, MAX_REPEATS), default=MIN_REPEATS,
                   help=f"interleaved repetitions per measurement (medians; default and least {MIN_REPEATS}, "
                        f"at most {MAX_REPEATS})")
    p.add_argument("--rounds", type=whole(1, MAX_ROUNDS), default=3,
                   help="rounds of the issue-28 ratios, each printed with their spread max/min - 1 "
                        f"(default 3, at most {MAX_ROUNDS}; ~50 CPU-s each)")
    p.add_argument("--callgrind", action="store_true",
                   help="also count x86 instructions per step with valgrind's callgrind (about a minute more)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (schema casmm-bench-1): the file written and its table rows")
    p.add_argument("--quiet", action="store_true", help="no log or progress")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from casmm.report.bench import write_benchmarks

    path = write_benchmarks(out_dir(args.out), args.repeats,
                            **log_and_progress(write_benchmarks, "bench", args.quiet, args.json),
                            rounds=args.rounds, callgrind=args.callgrind)
    text = path.read_text()
    if args.json:
        rows = [line for line in text.splitlines() if line.startswith("|")]
        print_json({"out": str(path), "repeats": args.repeats, "rounds": args.rounds, "table": rows},
                   "casmm-bench-1", indent=1)
    else:
        print(text)
    return 0
