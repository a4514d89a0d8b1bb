"""Compare a regenerated results/ with a git revision: every metric must be equal, bit for bit.

    python studies/compare_results.py [--ref GITREF] [--results DIR] [--against DIR] [--files F ...] [--rtol R]

Reads each file of casmm.report.compare.FILES from DIR (default results/) and from ``git show
GITREF:results/FILE`` (default HEAD) or the folder given by --against, prints a table of files,
values compared and differences, and exits with 1 on any difference or missing file. What is not
compared (wall times, timestamps, benchmark lines, the wall-time-limited Nelder-Mead baseline) is
listed in casmm/report/compare.py. ``make compare`` runs it after ``make reproduce``.
"""

from __future__ import annotations

import argparse
import sys

from casmm.report.compare import FILES, compare_results, format_report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ref", default="HEAD", help="git revision holding the reference results/ (default HEAD)")
    ap.add_argument("--results", default="results", help="the regenerated folder (default results)")
    ap.add_argument("--repo", default=".", help="the git repository of --ref (default: the current folder)")
    ap.add_argument("--against", default=None, metavar="DIR",
                    help="compare with this folder instead of a git revision")
    ap.add_argument("--files", nargs="+", default=list(FILES), help=f"files to compare (default: {' '.join(FILES)})")
    ap.add_argument("--rtol", type=float, default=0.0,
                    help="relative tolerance of a number (default 0: bit for bit; for results made on another "
                         "machine, whose round-off differs, e.g. 1e-9)")
    args = ap.parse_args(argv)
    if not (0 <= args.rtol < 1):
        print(f"compare_results: error: --rtol: expected a relative tolerance in [0, 1), got {args.rtol}",
              file=sys.stderr)
        return 2
    try:
        comparisons = compare_results(args.results, ref=args.ref, repo=args.repo, files=args.files,
                                      against=args.against, rtol=args.rtol)
    except RuntimeError as exc:
        print(f"compare_results: error: {exc}", file=sys.stderr)
        return 2
    ref = args.against or f"{args.ref}:results/"
    print(f"# {args.results} against {ref}\n")
    print(format_report(comparisons))
    return 0 if all(c.ok for c in comparisons) else 1


if __name__ == "__main__":
    sys.exit(main())
