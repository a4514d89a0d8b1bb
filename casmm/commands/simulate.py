"""``casmm simulate``: one closed-loop run, metrics as a table or JSON."""

from __future__ import annotations

from casmm.commands._common import (
    add_condition_option,
    add_design_option,
    design_from_options,
    design_provenance,
    format_value,
    print_json,
    add_gains_option,
    add_null_space_option,
    check_preset_condition,
    gains_from_option,
    print_metrics,
    scenario_for_condition,
    whole,
    with_null_space_option,
)
from casmm.errors import DivergenceError
from casmm.modes import BACKENDS, CONTROLLER_NAMES, FORCE_MEASUREMENTS, PLANTS

#: Contact models of the continuous loop (casmm.loop.ClosedLoop has no compliant wall).
SIM_CONTACTS = ("scheduled", "unilateral")

#: ``--backend`` choices: ``auto`` (the default: :func:`resolve_backend`), then the words of
#: :data:`casmm.modes.BACKENDS`.
BACKEND_CHOICES = ("auto", *BACKENDS)


def add_parser(sub) -> None:
    """Register ``casmm simulate`` on the sub-command parsers ``sub``."""
    p = sub.add_parser(
        "simulate", help="run one closed-loop simulation and print its metrics",
        description="Run one 12 s closed-loop simulation of the paper's task and print the Table 6 metrics. "
                    "Defaults reproduce the paper's setting (task plant, scheduled contact, exact force loop).")
    p.add_argument("--controller", default="robust", choices=list(CONTROLLER_NAMES),
                   help="robust: the paper's eqs. (15)-(25); model-based: the computed-torque comparison law "
                        "(docs/control.md)")
    add_condition_option(p, "test condition: 1 = 0.5x, 2 = 8x the Section 4 additive disturbance; 0 = none")
    p.add_argument("--plant", default="task", choices=list(PLANTS),
                   help="task: the paper's reduced-order plant (14); joint: the joint-space model (6) with the "
                        "wall as a constraint, self-motion included")
    p.add_argument("--contact", default="scheduled", choices=list(SIM_CONTACTS),
                   help="scheduled: bilateral contact on [T1, T2) as the paper; unilateral: contact when the tip "
                        "reaches the wall, released when the wall would pull")
    p.add_argument("--force-measurement", default=None, choices=list(FORCE_MEASUREMENTS),
                   help="continuous loop: algebraic = the force loop solved exactly; delayed = one-step-old force; "
                        "filtered = first-order sensor. Default: the design's sensor (the paper: algebraic)")
    p.add_argument("--loop", default=None, choices=["continuous", "sampled"],
                   help="continuous: the paper's loop (ideal sensor and actuators); sampled: ZOH torque, the "
                        "design's sensor delay, filter and noise, and its torque limits. Default: continuous when "
                        "the design's sensor is one it models (delay 0, or 1 without filter, no noise), else sampled")
    add_gains_option(p, "JSON gains file (as written by `casmm tune` or Gains.to_file); default: Table 5 "
                        "(robust) or docs/control.md defaults (model-based)")
    add_null_space_option(p)
    p.add_argument("--substeps", type=whole(1, 100), default=1, help="RK4 sub-steps per 1 ms step (default 1, at most 100)")
    p.add_argument("--backend", default="auto", choices=list(BACKEND_CHOICES),
                   help="auto (default): compiled when a C compiler is found ($CC, else cc, gcc or clang), else vm "
                        "with a note on stderr; vm: CasADi virtual machine; compiled: generated C (needs a C "
                        "compiler)")
    p.add_argument("--surface", default=None, choices=["plane", "tilted", "cylinder"],
                   help="override the design's wall: plane = the paper's x = 2; tilted / cylinder = the model's "
                        "tilted plane and cylinder with the task fitted onto them (casmm.scenario.sets)")
    add_design_option(p)
    p.add_argument("--replay", nargs=2, metavar=("DIR", "ID"), default=None,
                   help="rerun sample ID (its index) of the sweep in DIR exactly as `casmm sweep` ran it (the spec in "
                        "DIR defines the run; any other option but --json is an error) and print the sweep's "
                        "metrics and whether they equal the store's row bit for bit (docs/sweep.md)")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object (the Table 6 keys, "
                                                       "then heading_range and max_null_speed, then \"run\": the "
                                                       "design, gains, scenario, loop, backend and horizon; schema "
                                                       "casmm-simulate-1, docs/cli.md)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    if args.replay is not None:
        return _replay(args)
    import sys

    check_preset_condition(args)   # before anything heavy is imported: an argument error answers at once
    from casmm.control import make_controller
    from casmm.loop import METRIC_KEYS, SELF_MOTION_KEYS

    gains, gprov = gains_from_option(args.gains, args.controller)
    design, notes = design_from_options(args, gprov, warn=lambda m: print(f"casmm simulate: {m}", file=sys.stderr))
    design, more = apply_overrides(design, args)
    notes += more
    scenario = scenario_for_condition(args.condition, design)
    controller = with_null_space_option(make_controller(args.controller, gains), args, args.gains, scenario)
    from casmm.commands._common import _file_null_space

    # the design's term when neither --null-space nor the gains file's "null_space" section says otherwise
    # (the rule of casmm export too)
    if args.null_space is None and _file_null_space(args.gains)[0] == "off" and design.null_space != "off":
        from casmm.control.null_space import with_null_space

        controller = with_null_space(controller, design.null_space, design.null_space_gains)
    loop_kind, run = run_design(design, controller, scenario, args, notes)
    backend = resolve_backend(args.backend)
    try:
        res, backend = _run_on(run, backend, args.backend)
    except FloatingPointError as exc:  # NumPy's as well as casmm's: exit status 3 (casmm.cli.EXIT_CODES)
        raise exc if isinstance(exc, DivergenceError) else DivergenceError(str(exc)) from None
    metrics = res.metrics()
    keys = list(METRIC_KEYS) + list(SELF_MOTION_KEYS)
    record = design_provenance(design, notes, gains=controller.gains.to_dict(), controller=controller.name,
                               scenario=scenario.to_dict(), loop=loop_kind, backend=backend,
                               plant=args.plant, n_steps=scenario.n_steps, horizon_s=scenario.n_steps * scenario.dt,
                               limits_applied=loop_kind == "sampled" and design.limits is not None)
    if args.json:
        print_json({**{k: metrics[k] for k in keys}, "run": record}, "casmm-simulate-1")
        return 0
    print(design.summary())
    print(f"{loop_kind} loop, {args.plant} plant, backend {backend}, scenario {scenario.name}, "
          f"{scenario.n_steps} samples = {scenario.n_steps * scenario.dt:g} s")
    for n in notes:
        print(f"note: {n}")
    print_metrics(metrics, keys, False)
    return 0


def _note(message: str) -> None:
    import sys

    print(f"casmm simulate: note: {message}", file=sys.stderr, flush=True)


def resolve_backend(choice: str, note=_note) -> str:
    """The backend ``--backend choice`` runs on: ``vm`` and ``compiled`` as given; ``auto`` is ``compiled``
    when :func:`casmm.compiled.compiler_available`, else ``vm`` with a one-line note (``note``, default
    stderr) naming the compilers looked for.

    Parameters
    ----------
    choice : str
        ``"auto"`` or a word of :data:`casmm.modes.BACKENDS`.
    note : callable
        Called with the note's text (without ``note: ``) when ``auto`` falls back to the VM.

    Returns
    -------
    str
        ``"vm"`` or ``"compiled"``.
    """
    if choice != "auto":
        return choice
    import os

    from casmm.compiled import DEFAULT_COMPILERS, compiler_available

    if compiler_available():
        return "compiled"
    cc = os.environ.get("CC", "").strip()   # casmm.compiled's rule: $CC, when set, is the only one tried
    looked = f"$CC={cc!r}" if cc else ", ".join(("$CC", *DEFAULT_COMPILERS))
    note(f"no C compiler found ({looked}): using the CasADi VM")
    return "vm"


def _run_on(run, backend: str, choice: str):
    """``(run(backend), backend)``; with ``--backend auto``, a compile that fails is said in a note and the
    run is made on the VM, ``(run("vm"), "vm")`` (what ``auto`` promises: compiled where it can be, the VM
    otherwise, said so)."""
    from casmm.errors import CompileError

    try:
        return run(backend), backend
    except CompileError as exc:
        if choice != "auto" or backend != "compiled":
            raise
        text = str(exc).strip()
        _note(f"compiling failed ({text.splitlines()[0] if text else 'CompileError'}): using the CasADi VM")
        return run("vm"), "vm"


def apply_overrides(design, args):
    """``(design, notes)`` with the command's ``--surface`` applied over the design (the note says so)."""
    notes = []
    if getattr(args, "surface", None) is not None:
        from casmm.design.design import surface_to_dict
        from casmm.scenario.sets import surface_preset

        surf = surface_preset(args.surface)
        if surf != design.surface:
            from dataclasses import replace

            from casmm.design import table3_on
            from casmm.scenario.waypoints import WaypointTrajectory

            tr = design.trajectory
            traj = replace(tr, surface=surf) if isinstance(tr, WaypointTrajectory) else table3_on(surf, tr.T1, tr.T2,
                                                                                                  tr.T3)
            was = surface_to_dict(design.surface)
            notes.append(f"--surface {args.surface} overrides the design's surface {was.pop('kind', '')} "
                         f"({format_value(was)})")
            design = replace(design, surface=surf, trajectory=traj)
    return design, notes


def run_design(design, controller, scenario, args, notes):
    """``(loop kind, run(backend))``: the loop the design and ``--loop`` select (module docstring of
    :mod:`casmm.design.design`, "Which loop models what") and a call that runs it on ``backend``
    (``"vm"`` or ``"compiled"``: :func:`resolve_backend` of ``--backend``)."""
    from casmm.errors import CliError, ConfigError
    from casmm.loop import ClosedLoop

    kind = args.loop or ("continuous" if design.sensor.ideal or args.force_measurement else "sampled")
    if kind == "continuous":
        try:
            opts = design.continuous_options(args.plant, args.contact, args.substeps)
        except ConfigError as exc:
            if args.force_measurement is None:
                raise CliError(f"--loop continuous: {str(exc).splitlines()[0]} (--loop sampled)") from None
            opts = None
        if args.force_measurement is not None:
            from dataclasses import replace as _replace

            from casmm.loop import SimOptions

            base = opts or SimOptions(plant=args.plant, contact=args.contact, substeps=args.substeps)
            if args.force_measurement != base.force_measurement:
                notes.append(f"--force-measurement {args.force_measurement} overrides the design's sensor "
                             f"({base.force_measurement})")
            opts = _replace(base, force_measurement=args.force_measurement)
        if design.limits is not None:
            notes.append("limits not applied: the continuous loop has ideal actuators (the design's limits "
                         "act in --loop sampled, casmm engine and casmm export)")
        loop = ClosedLoop(controller, scenario, opts, params=design.robot)
        return kind, lambda backend: loop.run(backend)
    if args.force_measurement is not None:
        raise CliError("--force-measurement: does not apply to --loop sampled (the design's [sensor] sets it)")
    if args.contact != "scheduled":
        raise CliError(f"--contact {args.contact}: the sampled loop here runs the scheduled contact only")
    try:
        loop = design.sampled_loop(controller, scenario, plant=args.plant, substeps=args.substeps)
    except ConfigError as exc:
        raise CliError(f"--loop sampled: {str(exc).splitlines()[0]}") from None
    return kind, lambda backend: loop.run(backend, **design.sampled_run_kwargs())


def _replay(args) -> int:
    import argparse

    from casmm.commands._common import print_json, quantity_lines
    from casmm.errors import CliError
    from casmm.sweep.replay import replay, replay_report

    # the spec in DIR defines the run: an option that would change it is an error, not ignored (docs/cli.md)
    fresh = argparse.ArgumentParser(add_help=False)
    add_parser(fresh.add_subparsers())
    defaults = vars(fresh.parse_args(["simulate"]))
    given = [k for k, v in vars(args).items() if k in defaults and k not in ("replay", "json", "func")
             and v != defaults[k]]
    if given:
        names = ", ".join(f"--{k.replace('_', '-')}" for k in given)
        raise CliError(f"{names}: {'does' if len(given) == 1 else 'do'} not apply with --replay (the sweep's spec "
                       f"in {args.replay[0]} defines the run); drop {'it' if len(given) == 1 else 'them'}")

    rep = replay_report(replay(*args.replay))
    if args.json:
        print_json(rep, "casmm-simulate-replay-1")
    else:
        t_div = rep["diverged_at"]
        run = "did not diverge" if t_div is None or t_div != t_div else f"diverged at t = {t_div:g} s"
        print(f"sweep {rep['name']} sample {rep['index']} (seed {rep['seed']}, {rep['structure']}): {run}; "
              f"store row matched bit for bit: {'yes' if rep['matches_store'] else 'no'}")
        for line in quantity_lines(rep["metrics"]):
            print(line)
    return 0
