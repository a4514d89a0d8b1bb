"""``casmm export``: the controller, plant and closed loop as a self-contained C folder."""

from __future__ import annotations

from pathlib import Path

from casmm.commands._common import (
    add_condition_option,
    add_gains_option,
    add_null_space_option,
    gains_from_option,
    null_space_from_options,
    out_dir,
    path_arg,
    print_json,
    real,
    scenario_for_condition,
    whole,
)
from casmm.errors import CliError
from casmm.modes import CONTROLLER_NAMES, PLANTS

#: Most samples of the Python reference closed loop: its state and outputs (~70 float64 a sample)
#: are held in memory before data/ is written, so 1e6 samples is ~0.5 GB; 1000 s at 1 kHz.
MAX_STEPS = 1_000_000
#: Bytes a reference sample holds (state + outputs, float64), for the estimate in the refusal.
STEP_BYTES = 70 * 8
_positive_int = whole(1, None, "a whole number of samples")


def check_steps(steps: int | None, rate: float) -> int:
    """The reference loop's sample count (default: the 12 s scenario at ``rate``), refused above :data:`MAX_STEPS`."""
    from casmm.scenario import Scenario

    n = steps if steps is not None else round(Scenario.paper(1).trajectory.T3 * rate)
    if n > MAX_STEPS:
        opt = "--steps" if steps is not None else "--rate (the default --steps is the 12 s scenario at --rate)"
        raise CliError(f"{opt}: {n:.3g} reference samples need ~{n * STEP_BYTES / 2**30:.3g} GiB; at most "
                       f"{MAX_STEPS}, lower --steps or --rate")
    return n


def add_parser(sub) -> None:
    """Register ``casmm export`` on the sub-command parsers ``sub``."""
    p = sub.add_parser(
        "export", help="generate C for the controller, the plant and the closed loop (with harness)",
        description="Write a self-contained C folder: CasADi-generated controller step, plant step and "
                    "closed-loop step, a typed allocation-free API (casmm_export.h), a Makefile/CMakeLists "
                    "for a static library and a test harness, reference data from the Python loop and a JSON "
                    "manifest. The folder is written elsewhere first and renamed into place, so a failure "
                    "leaves nothing behind. See docs/export.md.")
    p.add_argument("--out", required=True, metavar="DIR", type=path_arg("a folder name"),
                   help="destination folder (e.g. build/export); an earlier export there is replaced")
    p.add_argument("--controller", default="robust", choices=list(CONTROLLER_NAMES),
                   help="robust: the paper's eqs. (15)-(25); model-based: the computed-torque comparison law")
    add_gains_option(p, "JSON gains file (as written by Gains.to_file or `casmm tune`); default Table 5 (robust) "
                        "or docs/control.md defaults (model-based)")
    p.add_argument("--plant", default="task", choices=list(PLANTS),
                   help="plant fidelity of the plant step and closed loop (see casmm.loop.plant)")
    add_null_space_option(p)
    p.add_argument("--steps", type=_positive_int, default=None, metavar="N",
                   help="samples of the Python reference closed loop written to DIR/data (default: the whole "
                        "12 s scenario, 12000)")
    p.add_argument("--rate", type=real(0, 1e7, unit="Hz"), default=1000.0, metavar="HZ",
                   help="control rate of the reference closed loop (default 1000; the C takes dt at run time). "
                        "The paper's gains need > 925 Hz on the task plant and ~2 kHz on the joint plant "
                        "(results/embedded_study.md)")
    p.add_argument("--substeps", type=whole(1, 100), default=1, metavar="N",
                   help="plant RK4 sub-steps per control sample (default 1)")
    p.add_argument("--json", action="store_true",
                   help="print a summary as one JSON object (schema casmm-export-1): the folder, files, reference metrics")
    add_condition_option(p, "scenario: 1 = 0.5x, 2 = 8x the Section 4 disturbance, 0 = none (default 1)")
    p.add_argument("--build", action="store_true",
                   help="also run make in the folder before publishing it (fails on any compiler warning)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from casmm.export import export

    check_steps(args.steps, args.rate)
    gains, _ = gains_from_option(args.gains, args.controller)
    out = Path(args.out)
    parent = out.parent if str(out.parent) else Path(".")
    try:
        out_dir(str(parent))
    except CliError as exc:
        reason = str(exc).split("not writable", 1)[-1].strip() or "(not writable)"
        raise CliError(f"--out {args.out}: folder is not writable {reason}") from None
    scenario = scenario_for_condition(args.condition)
    null_space, ns_gains = null_space_from_options(args, args.gains, scenario)
    # an ExportError (a CasmmError) reaches casmm.cli.main, which prints its first line
    res = export(out, controller=args.controller, gains=gains, plant=args.plant, steps=args.steps,
                 scenario=scenario, dt=1.0 / args.rate, substeps=args.substeps, build=args.build,
                 null_space=null_space, null_space_gains=ns_gains)
    if args.json:
        print_json(_summary(res), "casmm-export-1", indent=1)
    else:
        _print_summary(res)
    return 0


def _summary(res) -> dict:
    """What ``--json`` prints: where, what, and the reference loop's key numbers."""
    m = res.manifest
    ref = m["closed_loop"]["reference_metrics_python"] or {}
    return {"out": str(res.path), "controller": m["controller"]["name"],
            "null_space": m["controller"]["null_space"]["mode"], "plant": m["plant"]["fidelity"],
            "dt": m["closed_loop"]["dt"], "files": sorted(m["files_sha256"]) + ["manifest.json"], "built": res.built,
            "reference_metrics_python": ref, "diverged_at_s": ref.get("diverged_at_s"),
            "next": f"make -C {res.path} && make -C {res.path} check"}


def _print_summary(res) -> None:
    m = res.manifest
    ref = m["closed_loop"]["reference_metrics_python"] or {}
    ns = m["controller"]["null_space"]["mode"]
    term = "" if ns == "off" else f" + null-space {ns}"
    print(f"wrote {res.path} ({m['controller']['name']} controller{term}, {m['plant']['fidelity']} plant, "
          f"{len(m['files_sha256']) + 1} files{', built' if res.built else ''})")
    if ref.get("diverged_at_s") is not None:
        print(f"warning: the reference closed loop diverges at t = {ref['diverged_at_s']:.3f} s with these "
              f"gains at {1 / m['closed_loop']['dt']:g} Hz; data/ holds the {ref['steps_written']} samples before "
              f"(see results/embedded_study.md)")
    elif ref:
        print("reference closed loop (Python): " + ", ".join(f"{k}={ref[k]:.4g}" for k in
                                                             ("rmse_x", "rmse_y", "rmse_z", "rmse_f")))
    print(f"next: make -C {res.path} && make -C {res.path} check")
