"""``casmm export``: the controller, plant and closed loop as a self-contained C folder."""

from __future__ import annotations

from pathlib import Path

from casmm.commands._common import (
    UNITS,
    add_condition_option,
    add_design_option,
    add_gains_option,
    add_null_space_option,
    check_preset_condition,
    design_from_options,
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


def check_steps(steps: int | None, rate: float, T3: float | None = None) -> int:
    """The reference loop's sample count (default: the task's ``T3`` (default the paper's 12 s) at ``rate``),
    refused above :data:`MAX_STEPS`."""
    if T3 is None:
        from casmm.scenario import Scenario

        T3 = Scenario.paper(1).trajectory.T3
    n = steps if steps is not None else round(T3 * rate)
    if n > MAX_STEPS:
        opt = "--steps" if steps is not None else f"--rate (the default --steps is the {T3:g} s task at the rate)"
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
                        "task, 12000 for the paper's 12 s at 1 kHz)")
    p.add_argument("--rate", type=real(0, 1e7, unit="Hz"), default=None, metavar="HZ",
                   help="control rate of the reference closed loop (default: the design's [sensor] rate, 1000 "
                        "for the paper; given, it overrides the design and the output says so; the C takes dt "
                        "at run time). The paper's gains need > 925 Hz on the task plant and ~2 kHz on the "
                        "joint plant (results/embedded_study.md)")
    p.add_argument("--substeps", type=whole(1, 100), default=1, metavar="N",
                   help="plant RK4 sub-steps per control sample (default 1)")
    p.add_argument("--json", action="store_true",
                   help="print a summary as one JSON object (schema casmm-export-1): the folder, files, reference "
                        "metrics, design, force sensor (delay_samples, filter_tau), limits and notes")
    add_condition_option(p, "scenario: 1 = 0.5x, 2 = 8x the Section 4 disturbance, 0 = none (default 1)")
    add_design_option(p)
    p.add_argument("--build", action="store_true",
                   help="also run make in the folder before publishing it (fails on any compiler warning)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    import sys

    check_preset_condition(args)   # before anything heavy is imported: an argument error answers at once
    from casmm.export import export

    gains, gprov = gains_from_option(args.gains, args.controller)
    design, notes = design_from_options(args, gprov, warn=lambda m: print(f"casmm export: {m}", file=sys.stderr))
    sensor = design.sensor
    rate = sensor.rate
    if args.rate is not None and args.rate != sensor.rate:
        rate = args.rate
        notes.append(f"--rate {args.rate:g} overrides the design's rate ({sensor.rate:g} Hz)")
    check_steps(args.steps, rate, design.trajectory.T3)
    out = Path(args.out)
    parent = out.parent if str(out.parent) else Path(".")
    try:
        out_dir(str(parent))
    except CliError as exc:
        reason = str(exc).split("not writable", 1)[-1].strip() or "(not writable)"
        raise CliError(f"--out {args.out}: folder is not writable {reason}") from None
    from casmm.export.codegen import check_destination

    check_destination(out)   # a link, a file or a foreign folder: refused before any work
    scenario = scenario_for_condition(args.condition, design)
    null_space, ns_gains = _null_space(args, gprov, design, scenario, notes)
    limits = _limits(args, gprov, design, notes)
    if sensor.noise_std > 0:
        notes.append(f"sensor noise not exported: the C closed loop has no noise input, so the reference data "
                     f"are noiseless (the design's noise_std {sensor.noise_std:g} N acts in casmm simulate "
                     f"--loop sampled)")
    # an ExportError (a CasmmError) reaches casmm.cli.main, which prints its first line
    res = export(out, controller=args.controller, gains=gains, plant=args.plant, steps=args.steps,
                 scenario=scenario, params=design.robot, dt=1.0 / rate, substeps=args.substeps,
                 delay=sensor.delay, filter_tau=sensor.filter_tau, limits=limits, build=args.build,
                 null_space=null_space, null_space_gains=ns_gains, design=design.record(), notes=notes)
    if args.json:
        print_json(_summary(res), "casmm-export-1", indent=1)
    else:
        _print_summary(res, design)
    return 0


def _null_space(args, gprov: dict, design, scenario, notes):
    """``(mode, gains)``: ``--null-space`` (with ``--k-ns``/``--k-psi``), else the gains file's ``"null_space"``
    section, else the design's ``[null_space]``."""
    from casmm.control.gains import NULL_SPACE_KEY

    file_has_section = args.gains not in (None, "paper") and _file_has_key(args.gains, NULL_SPACE_KEY)
    if args.null_space is None and not file_has_section and design.null_space != "off":
        if args.k_ns is not None or args.k_psi is not None:
            raise CliError("--k-ns/--k-psi: the null-space term is the design's here; give --null-space "
                           f"{design.null_space} with them to override its gains")
        return design.null_space, design.null_space_gains
    mode, gains = null_space_from_options(args, args.gains, scenario)
    if design.null_space != "off" and (mode, gains) != (design.null_space, design.null_space_gains):
        why = "--null-space" if args.null_space is not None else f"the null_space section of {args.gains}"
        notes.append(f"{why} overrides the design's null space ({design.null_space})")
    return mode, gains


def _file_has_key(path: str, key: str) -> bool:
    """Whether the gains file ``path`` has the section ``key``, read by the one gains reader (which checks
    every section; a ConfigError reaches the CLI as one line)."""
    from casmm.control.gains import read_gains_document

    return key in read_gains_document(path)[1]


def _limits(args, gprov: dict, design, notes):
    """The design's limits, or None; the exact algebraic force loop (delay 0) on the rigid wall cannot clip
    (:class:`~casmm.loop.SampledLoop` refuses it), so limits there are refused with one line, except the paper
    preset's own limits when no --design and no gains-file limits were given (the export's default: the paper's
    setting, ideal actuators), which are left out with a note."""
    lim = design.limits
    if lim is None or design.sensor.delay >= 1:
        return lim
    text = "/".join(f"{v:g}" for v in lim.tau_lim)
    if args.design is None and not isinstance(gprov.get("limits"), dict):
        notes.append(f"limits not exported: the paper preset's limits ({text} N m) need a sampled force sensor, "
                     f"and its sensor is the algebraic force loop (delay 0); pass --design FILE (sensor delay >= 1) "
                     f"or a gains file with a sensor section to export them")
        return None
    where = f"--design {args.design}" if args.design is not None else f"the limits of {gprov.get('source')}"
    raise CliError(f"{where}: torque limits ({text} N m) need a force delay >= 1 (the algebraic force loop, delay 0, "
                   f"on the rigid wall cannot clip); set [sensor] delay >= 1 or remove [limits]")


def _summary(res) -> dict:
    """What ``--json`` prints: where, what, the design, sensor and limits, the notes and the reference loop's
    key numbers."""
    m = res.manifest
    ref = m["closed_loop"]["reference_metrics_python"] or {}
    fm = m["force_measurement"]
    return {"out": str(res.path), "controller": m["controller"]["name"],
            "null_space": m["controller"]["null_space"]["mode"], "plant": m["plant"]["fidelity"],
            "dt": m["closed_loop"]["dt"], "design": m["design"], "delay_samples": fm["delay_samples"],
            "filter_tau": fm["filter_tau"], "limits": m["limits"], "notes": m["notes"],
            "files": _files(res.path), "built": res.built,
            "reference_metrics_python": ref, "diverged_at_s": ref.get("diverged_at_s"),
            "next": f"make -C {res.path} && make -C {res.path} check"}


def _files(folder) -> list:
    """The files in the export folder as written (the manifest included, build products with --build)."""
    return sorted(p.relative_to(folder).as_posix() for p in Path(folder).rglob("*") if p.is_file())


def _print_summary(res, design) -> None:
    m = res.manifest
    ref = m["closed_loop"]["reference_metrics_python"] or {}
    ns = m["controller"]["null_space"]["mode"]
    term = "" if ns == "off" else f" + null-space {ns}"
    print(f"wrote {res.path} ({m['controller']['name']} controller{term}, {m['plant']['fidelity']} plant, "
          f"{len(_files(res.path))} files{', built' if res.built else ''})")
    print(design.summary())
    fm, lim = m["force_measurement"], m["limits"]
    sensor = "algebraic force loop (delay 0, not realisable on hardware)" if fm["delay_samples"] == 0 else \
        f"delay {fm['delay_samples']} sample(s)" + ("" if fm["filter_tau"] is None else
                                                     f", filter_tau {fm['filter_tau']:g} s")
    limits = "none (ideal actuators)" if lim is None else \
        "/".join(f"{v:g}" for v in lim["tau_lim"]) + " N m, clipped in casmm_closed_loop " \
        "(casmm_controller does not clip)"
    print(f"exported at {1 / m['closed_loop']['dt']:g} Hz; force sensor: {sensor}; limits: {limits}")
    for n in m["notes"]:
        print(f"note: {n}")
    if ref.get("diverged_at_s") is not None:
        print(f"warning: the reference closed loop diverges at t = {ref['diverged_at_s']:.3f} s with these "
              f"gains at {1 / m['closed_loop']['dt']:g} Hz; data/ holds the {ref['steps_written']} samples before "
              f"(see results/embedded_study.md)")
    elif ref:
        print("reference closed loop (Python): " + ", ".join(f"{k} {ref[k]:.4g} {UNITS[k]}" for k in
                                                             ("rmse_x", "rmse_y", "rmse_z", "rmse_f")))
    print(f"next: make -C {res.path} && make -C {res.path} check")
