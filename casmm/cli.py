"""The ``casmm`` command line.

Sub-commands live in :mod:`casmm.commands` (one module each, discovered
here). Each validates its options and fails with a one-line error (exit
status 2) instead of a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from pathlib import Path
from casmm.errors import CliError

__all__ = ["main", "build_parser", "CliError", "out_dir"]


def out_dir(path: str, option: str = "--out") -> Path:
    """Create ``path`` if needed and check it is writable; raise :class:`CliError` otherwise."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".casmm-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise CliError(f"{option} {path}: folder is not writable ({exc.strerror})") from None
    return out


def print_metrics(metrics: dict, keys, as_json: bool) -> None:
    """Print ``metrics[k]`` for ``keys``: one JSON object, or one aligned ``name value`` line each."""
    import json

    if as_json:
        print(json.dumps({k: metrics[k] for k in keys}))
    else:
        for k in keys:
            print(f"{k:18s} {metrics[k]:.6g}")


def _command_modules():
    import casmm.commands as pkg

    mods = [importlib.import_module(f"casmm.commands.{m.name}") for m in pkgutil.iter_modules(pkg.__path__)
            if not m.name.startswith("_")]
    return sorted(mods, key=lambda m: (getattr(m, "ORDER", 50), m.__name__))


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit status 2, like every other user error
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="casmm", description="casmm: CasADi workbench for mobile-manipulator "
                                                "position/force control")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for mod in _command_modules():
        mod.add_parser(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (CliError, ValueError, FileNotFoundError) as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"casmm {args.command}: error: {msg}", file=sys.stderr)
        return 2
