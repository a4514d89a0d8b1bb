"""``casmm init FILE``: write a commented design file to start a robot from (docs/your-robot.md)."""

from __future__ import annotations

from casmm.commands._common import path_arg, print_json


def add_parser(sub) -> None:
    """Register ``casmm init`` on the sub-command parsers ``sub``."""
    p = sub.add_parser(
        "init", help="write a commented design file (robot, surface, trajectory, sensor, limits)",
        description="Write a design file every command reads with --design: the robot's parameters (units "
                    "documented), initial state, surface, desired trajectory, test conditions, force sensor and "
                    "control rate, actuator limits, null-space and cascade settings. The paper's values are the "
                    "preset; edit what differs for your robot. docs/your-robot.md walks on from there.")
    p.add_argument("file", metavar="FILE", type=path_arg("a design file name (.toml or .json)"),
                   help="the file to write (.toml: commented; .json: the plain data)")
    p.add_argument("--preset", default="paper", choices=["paper"], help="the values to start from (default paper)")
    p.add_argument("--force", action="store_true", help="replace FILE if it exists")
    p.add_argument("--json", action="store_true", help="print what was written as one JSON object (casmm-init-1)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from casmm.design import Design, write_template
    from casmm.errors import CliError, ConfigError

    design = Design.paper()
    try:
        path = write_template(args.file, design, force=args.force)
    except ConfigError as exc:
        raise CliError(str(exc).splitlines()[0]) from None
    if args.json:
        print_json({"file": str(path), "design": design.record()}, "casmm-init-1")
    else:
        print(f"wrote {path} (preset {args.preset}, digest {design.digest}); edit it, then e.g. "
              f"`casmm simulate --design {path}`")
    return 0
