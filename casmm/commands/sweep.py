"""``casmm sweep``: a Monte-Carlo sweep into a resumable store, then its report (docs/sweep.md)."""

from __future__ import annotations

import re

from casmm.commands._common import (
    add_design_option,
    design_from_options,
    gains_from_option,
    out_dir,
    path_arg,
    print_json,
    whole,
)

#: Names of casmm.sweep.spec's PRESETS, casmm.sweep.executors' EXECUTORS and its DASK_CONNECT_TIMEOUT_S,
#: written out so that building the parser does not import casmm.sweep (CasADi, NumPy, the loop: issue 28,
#: ``casmm --help`` <= 0.1 s); tests/commands/test_lazy_imports.py checks they equal the sources.
PRESET_NAMES = ("robustness-c2", "scale-ramp")
#: See :data:`PRESET_NAMES`.
EXECUTOR_NAMES = ("local", "process", "dask")
#: See :data:`PRESET_NAMES`: the default of ``--connect-timeout`` (seconds), shown in its help.
DASK_CONNECT_TIMEOUT_S = 10.0


def add_parser(sub) -> None:
    """Register ``casmm sweep`` on the sub-command parsers ``sub``."""
    def seconds(text):
        import argparse
        import math

        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected seconds in (0, 3600], got {text[:40]!r}") from None
        if not (math.isfinite(v) and 0 < v <= 3600):
            raise argparse.ArgumentTypeError(f"expected seconds in (0, 3600], got {text[:40]!r}")
        return v

    p = sub.add_parser(
        "sweep", help="run a Monte-Carlo sweep (resumable; local, process-pool or Dask executor)",
        description="Draw the samples of a sweep spec (TOML or JSON file, or a preset), run every sample not yet in "
                    "the store in --out (chunks of one batched call each), write one Parquet part per chunk and a "
                    "report (report.md, sweep.png, cdf.png). A killed sweep resumes where it stopped: rerun the "
                    "same command. docs/sweep.md")
    p.add_argument("spec", metavar="SPEC", type=path_arg("a sweep spec file or preset name"),
                   help=f"a .toml or .json spec file, or a preset: {', '.join(PRESET_NAMES)}")
    p.add_argument("--out", required=True, type=path_arg("an output folder"), help="the sweep folder (the store)")
    p.add_argument("--executor", default="local", choices=list(EXECUTOR_NAMES),
                   help="local: chunks in this process, the runs of a chunk on --workers threads (default); "
                        "process: a pool of --workers processes; dask: a dask.distributed cluster (--address, "
                        "else a LocalCluster of --workers processes)")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="dask scheduler address, e.g. tcp://10.0.0.1:8786 (--executor dask)")
    p.add_argument("--connect-timeout", type=seconds, default=None, metavar="S",
                   help=f"seconds to connect to --address and receive the scheduler's handshake (default "
                        f"{DASK_CONNECT_TIMEOUT_S:g}; at most 3600)")
    p.add_argument("--workers", type=whole(1, 4096), default=None,
                   help="threads (local), processes (process) or LocalCluster workers (dask); default: the CPUs "
                        "this process may use")
    p.add_argument("--n", type=whole(1, 10_000_000), default=None,
                   help="number of samples (overrides the spec's n; the draws of common indices are the same)")
    p.add_argument("--max-chunks", type=whole(1), default=None,
                   help="stop after this many chunks (resume later by rerunning)")
    p.add_argument("--fresh", action="store_true", help="discard the store's results first")
    p.add_argument("--no-report", action="store_true", help="do not write the report")
    p.add_argument("--report-to", default=None, type=path_arg("a folder"),
                   help="also write NAME.md and NAME.png there (--report-name; e.g. results)")
    p.add_argument("--report-name", default="sweep", metavar="NAME",
                   help="file names in --report-to: NAME.md and NAME.png (default sweep, the report `make reproduce` "
                        "regenerates; e.g. sweep_full for the full 10,000-run sweep)")
    add_design_option(p, help="the robot, scenario, sensor and limits to sweep (a casmm design file, `casmm init "
                              "FILE`, or 'paper'); overrides the spec's `design` entry, and the output notes it. "
                              "Default: the spec's design, or the paper preset for a spec without one "
                              "(docs/sweep.md, 'A sweep of your robot')")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.add_argument("--json", action="store_true", help="print a summary as one JSON object (schema casmm-sweep-1; "
                                                       "\"design\": the design's name, digest and source, or null "
                                                       "for a spec without one)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    import sys

    from casmm.errors import CliError
    from casmm.sweep.executors import run_sweep
    from casmm.sweep.report import failure_mask, load_columns, write_report
    from casmm.sweep.spec import load_spec

    # every option checked before any work (docs/cli.md)
    if args.address is not None and args.executor != "dask":
        raise CliError("--address: needs --executor dask")
    if args.connect_timeout is not None and args.address is None:
        raise CliError("--connect-timeout: needs --address (the scheduler it times)")
    if args.no_report and args.report_to is not None:
        raise CliError("--report-to: does not apply with --no-report")
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}", args.report_name):
        raise CliError(f"--report-name: expected letters, digits, '-' or '_' (e.g. sweep_full), got "
                       f"{args.report_name[:40]!r}")
    from casmm.sweep.design import spec_design_entry
    from casmm.sweep.executors import DASK_CONNECT_TIMEOUT_S

    notes = []
    if args.design is not None:
        design, notes = design_from_options(args)
        was = spec_design_entry(args.spec)
        notes.append(f"--design {args.design} overrides the spec's "
                     + (f"design {was!r}" if was is not None else "paper preset (the spec names no design)"))
        spec = load_spec(args.spec, design=design)
    else:
        spec = load_spec(args.spec)
    if spec.design is not None and spec.gains != "default":
        recorded = gains_from_option(spec.gains, spec.controller)[1].get("design")
        if isinstance(recorded, dict) and recorded.get("digest") not in (None, spec.design.digest) and not args.quiet:
            print(f"casmm sweep: warning: {spec.gains} was tuned for design {recorded.get('name')!r} "
                  f"({recorded['digest']}); this sweep uses design {spec.design.name!r} ({spec.design.digest})",
                  file=sys.stderr)
    if args.n is not None:
        spec = spec.with_n(args.n)
    out = out_dir(args.out)
    if args.report_to is not None:
        out_dir(args.report_to, "--report-to")
    # the sweep's progress lines are records of casmm.sweep.executors (casmm.cli.command_logging prints them)
    summary = run_sweep(spec, out, executor=args.executor, address=args.address, workers=args.workers,
                        progress=None, fresh=args.fresh, max_chunks=args.max_chunks,
                        connect_timeout=args.connect_timeout or DASK_CONNECT_TIMEOUT_S)
    doc = summary.to_dict()
    paths = {}
    if not args.no_report:
        paths = write_report(out, args.report_to, summary=doc, name=args.report_name)
    cols, _, _, _ = load_columns(out)
    fail = failure_mask(cols, spec)
    n = int(cols["index"].size)
    doc.update(name=spec.name, stored=n, diverged=int((cols["diverged_at"] == cols["diverged_at"]).sum()),
               failed=int(fail.sum()), failure_probability=float(fail.sum() / n) if n else float("nan"),
               report=paths, design=None if spec.design is None else spec.design.record(),
               loop="sampled" if spec.sampled else "continuous", limits_applied=spec.limits_applied)
    from casmm.sweep.limits import estimate

    doc["estimate"] = estimate(spec).to_dict()   # what the limits were checked on (docs/sweep.md "Limits")
    if spec.design is not None and spec.horizon is not None:
        notes.append(f"the spec's horizon {list(spec.horizon)} s moves the design's Table 3 (T3 = "
                     f"{spec.design.trajectory.T3:g} s)")
    if spec.design is not None and spec.design.limits is not None and not spec.limits_applied:
        notes.append("limits not applied: the continuous loop has ideal actuators (a spec with a [sampled] table "
                     "runs the sampled loop, which applies them)")
    doc["notes"] = notes
    if args.json:
        print_json(doc, "casmm-sweep-1")
    else:
        if spec.design is not None:
            print(spec.design.summary())
        for note in notes:
            print(f"note: {note}")
        print(f"sweep {spec.name}: {n} of {spec.n} samples stored in {out} ({summary.computed} computed now, "
              f"{summary.reused} reused, {summary.wall_s:.1f} s); diverged {doc['diverged']}, failed {doc['failed']}")
        if paths:
            print(f"report: {paths['report']}")
    return 0
