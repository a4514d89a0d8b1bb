"""Start-up cost of the ``casmm`` command line (issue 28: ``--version``, ``--help`` and argument errors <= 0.1 s).

Runs each command as a fresh process, interleaved (``pass``, ``--version``, ``--help``, ... then again, so
that a change of load on a shared machine touches every command alike) and prints the median and the
minimum of the wall time and of the CPU time (user + system, ``resource.getrusage(RUSAGE_CHILDREN)``) of
each, with ``python -c pass`` as the floor of any Python process. Usage::

    .venv/bin/python scripts/bench/cli_startup.py [--rounds 21]

``python -m casmm`` imports the casmm of the current folder (``sys.path[0]``): run it from the checkout
to measure; ``--baseline DIR`` adds the same cases run in DIR, a copy of another commit
(``git archive HEAD | tar -x -C /tmp/base``), in the same interleaved rounds.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

#: What each row runs after the interpreter; the console script is what a user types (``casmm``).
CASES = (
    ("python -c pass", ["-c", "pass"]),
    ("casmm --version", ["-m", "casmm", "--version"]),
    ("casmm --help", ["-m", "casmm", "--help"]),
    ("casmm simulate --help", ["-m", "casmm", "simulate", "--help"]),
    ("casmm simulate --condition x", ["-m", "casmm", "simulate", "--condition", "x"]),
    ("casmm nosuchcommand", ["-m", "casmm", "nosuchcommand"]),
)


def _one(args: list[str], cwd: str | None = None, env: dict | None = None) -> tuple[float, float]:
    """(wall s, CPU s) of one child process running ``python args`` in ``cwd``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=cwd, env=env,
                   check=False)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main(argv=None) -> int:
    """Print one row per case: median and minimum wall and CPU seconds over ``--rounds`` interleaved rounds."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=21, help="interleaved repetitions of every case (default 21)")
    ap.add_argument("--baseline", default=None, metavar="DIR",
                    help="also run every casmm case in DIR (a copy of another commit), interleaved with this one")
    ap.add_argument("--no-bytecode", action="store_true",
                    help="keep PYTHONDONTWRITEBYTECODE as it is (every start compiles the sources again)")
    opts = ap.parse_args(argv)
    env = dict(os.environ)
    pycache = None
    if not opts.no_bytecode:   # an installed casmm has its .pyc files; the cache goes to a temporary folder
        pycache = tempfile.mkdtemp(prefix="casmm-pycache-")
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = pycache
    try:
        samples = _measure(opts, env)
    finally:
        if pycache:
            shutil.rmtree(pycache, ignore_errors=True)
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}, {opts.rounds} interleaved rounds, "
          f"python {sys.version.split()[0]}, bytecode {'not cached' if opts.no_bytecode else 'cached'}")
    print(f"{'command':43s} {'wall median':>12s} {'wall min':>9s} {'CPU median':>11s} {'CPU min':>8s}")
    for name, rows in samples.items():
        wall = [w for w, _ in rows]
        cpu = [c for _, c in rows]
        print(f"{name:43s} {statistics.median(wall):11.3f}s {min(wall):8.3f}s {statistics.median(cpu):10.3f}s "
              f"{min(cpu):7.3f}s")
    return 0


def _measure(opts, env: dict) -> dict:
    """``{case name: [(wall s, CPU s), ...]}`` over ``opts.rounds`` interleaved rounds (after one warm-up each)."""
    runs = [(name, args, None) for name, args in CASES]
    if opts.baseline:
        runs += [(f"{name} [baseline]", args, opts.baseline) for name, args in CASES if args[0] == "-m"]
    samples = {name: [] for name, _, _ in runs}
    for name, args, cwd in runs:   # one warm-up each: .pyc files written, the files in the page cache
        _one(args, cwd, env)
    for _ in range(opts.rounds):
        for name, args, cwd in runs:
            samples[name].append(_one(args, cwd, env))
    return samples


if __name__ == "__main__":
    raise SystemExit(main())
