"""Every step of ``make reproduce`` as a dependency graph on two workers, with the time of each printed.

    python studies/reproduce_all.py [--jobs 2] [--sweep-n 2000] [--logs build/reproduce] [--only STEP ...]
                                    [--list] [--quiet]

The steps (:data:`STEPS`) are the paper's study (``casmm reproduce``), the six studies of studies/ and
the 2,000-sample sweep, each writing its own files of results/. A step starts once the steps whose
results/ files it reads have finished (``needs``; :data:`STEPS` names the files), so the studies that
do not depend on each other run side by side. Of the steps that are ready, the one heading the
longest remaining chain of measured CPU time starts first (``cost_s``; the chain gain study ->
embedded study and the shipping synthesis are the long ones).

Each step is a child process in its own process group, started from the repository root with the
interpreter running this script. Its output (stdout and stderr) goes line by line, prefixed with the
step's name, to the terminal and to ``LOGS/<step>.log``. The first step that fails stops the run: the
steps still running are terminated (every study writes atomically and resumes from its cache, so a
rerun repeats only what was lost), none is started, and the exit status is the failed step's. At the
end a table gives each step's wall time and CPU time (user + system of its process tree, from
``os.wait4``), the total wall and CPU time and the load average at the start and at the end; it is
also written to ``LOGS/timing.md`` and ``LOGS/timing.json``.
"""

from __future__ import annotations

import argparse
import heapq
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from casmm.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]

#: Default folder of the per-step logs and of the timing table (git-ignored).
LOGS = ROOT / "build" / "reproduce"

#: ``make reproduce``'s sweep size (the full 10,000 is a separate command; see the Makefile).
SWEEP_N = 2000


@dataclass(frozen=True)
class Step:
    """One step of the reproduction: a command, what it needs before it, what it reads and writes.

    Attributes
    ----------
    name : str
        Short name (log file ``<name>.log``, the prefix of its output lines).
    argv : tuple of str
        The command; a first element ``"python"`` is the interpreter running this script.
    needs : tuple of str
        Steps that must have finished successfully before this one starts.
    reads : tuple of str
        Files of results/ written by another step that this one reads (why it ``needs`` that step).
    writes : tuple of str
        Files of results/ this step writes that another step reads.
    cost_s : float
        CPU seconds it took when last measured: only the order in which ready steps start.
    """

    name: str
    argv: tuple
    needs: tuple = ()
    reads: tuple = ()
    writes: tuple = ()
    cost_s: float = 0.0


def default_steps(sweep_n: int = SWEEP_N) -> tuple:
    """The steps of ``make reproduce`` (the dependency graph of module docstring).

    Parameters
    ----------
    sweep_n : int
        Samples of the robustness sweep.

    Returns
    -------
    tuple of Step
    """
    # cost_s: CPU seconds of each step in a fresh run on 2026-12-24 (studies/reproduce_all.py's timing.md, load ~5)
    gain_out = ("tuned_gains.json", "gain_study.csv", "gain_study_tuned.json")
    return (
        Step("reproduce", ("python", "-m", "casmm", "reproduce", "--out", "results"), cost_s=62.0),
        Step("gain_study", ("python", "studies/gain_study.py", "--out", "results"), writes=gain_out, cost_s=740.0),
        Step("proved_bounds", ("python", "studies/proved_bounds.py", "--out", "results"), needs=("gain_study",),
             reads=("gain_study.csv", "gain_study_tuned.json"), cost_s=423.0),
        Step("shipped_gains", ("python", "studies/shipped_gains.py", "--out", "results"),
             writes=("shipped_gains.json",), cost_s=888.0),
        Step("law_front", ("python", "studies/tracking_limit.py", "--law-front", "--out", "results"), cost_s=342.0),
        Step("embedded_study", ("python", "studies/embedded_study.py", "--out", "results",
                                "--gains", "results/tuned_gains.json"), needs=("gain_study", "shipped_gains"),
             reads=("tuned_gains.json", "shipped_gains.json"), cost_s=122.0),
        Step("engine_validation", ("python", "studies/engine_validation.py", "--out", "results"),
             needs=("gain_study",), reads=("tuned_gains.json",), cost_s=118.0),
        Step("sweep", ("python", "-m", "casmm", "sweep", "robustness-c2", "--n", str(sweep_n), "--out",
                       "build/sweep-robustness-c2", "--report-to", "results", "--quiet"), cost_s=48.0),
    )


@dataclass(frozen=True)
class StepResult:
    """How one step ended.

    Attributes
    ----------
    name : str
        The step.
    status : {"ok", "failed", "stopped", "not run"}
        ``stopped``: terminated because another step failed; ``not run``: never started.
    returncode : int or None
        Exit status (negative: killed by that signal); None if not run.
    wall_s, cpu_s : float
        Wall time and CPU time (user + system of the step's process and the children it waited for).
    start_s : float
        Start, seconds after the run's start (NaN if not run).
    log : str or None
        Its log file.
    """

    name: str
    status: str
    returncode: int | None
    wall_s: float
    cpu_s: float
    start_s: float
    log: str | None


def check_graph(steps) -> None:
    """Refuse duplicate names, a ``needs`` naming no step, and a cycle (one line naming the step).

    Raises
    ------
    casmm.errors.ConfigError
    """
    names = [s.name for s in steps]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"steps: the name {dup[0]!r} is used twice; expected unique step names")
    known = set(names)
    for s in steps:
        for n in s.needs:
            if n not in known:
                raise ConfigError(f"step {s.name!r}: needs {n!r}, which is not a step; expected one of {sorted(known)}")
    state, by_name = {}, {s.name: s for s in steps}
    for root in names:                      # iterative depth-first search: 1 = on the stack, 2 = done
        stack = [(root, iter(by_name[root].needs))]
        state.setdefault(root, 1)
        if state[root] == 2:
            continue
        while stack:
            name, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                state[name] = 2
                stack.pop()
            elif state.get(nxt) == 1:
                raise ConfigError(f"step {nxt!r}: its needs form a cycle through {name!r}; expected a graph without cycles")
            elif nxt not in state:
                state[nxt] = 1
                stack.append((nxt, iter(by_name[nxt].needs)))


def chain_costs(steps) -> dict:
    """For each step, its ``cost_s`` plus the longest chain of ``cost_s`` of the steps that need it."""
    check_graph(steps)
    after = {s.name: [t.name for t in steps if s.name in t.needs] for s in steps}
    cost = {s.name: float(s.cost_s) for s in steps}
    memo = {}

    def longest(name):
        if name not in memo:   # depth is the number of steps: a handful
            memo[name] = cost[name] + max((longest(t) for t in after[name]), default=0.0)
        return memo[name]

    return {s.name: longest(s.name) for s in steps}


def _command(step: Step) -> list:
    argv = list(step.argv)
    if argv and argv[0] == "python":
        argv[0] = sys.executable
    return argv


def _cpu(ru) -> float:
    return ru.ru_utime + ru.ru_stime


class _Echo:
    """Lines of every step, prefixed with its name, to one stream (a lock keeps lines whole)."""

    def __init__(self, stream, width: int):
        self.stream, self.width, self.lock = stream, width, threading.Lock()

    def __call__(self, name: str, line: str) -> None:
        if self.stream is None:
            return
        with self.lock:
            self.stream.write(f"{name:<{self.width}} | {line}\n")
            self.stream.flush()


def _run_one(step: Step, log_path: Path, cwd: Path, env: dict, echo, t0: float, started: dict, done: queue.Queue,
             stopping: threading.Event):
    tic = time.perf_counter()
    try:
        with open(log_path, "w", encoding="utf-8") as log:
            log.write(f"$ {' '.join(step.argv)}\n")
            log.flush()
            proc = subprocess.Popen(_command(step), cwd=cwd, env=env, stdin=subprocess.DEVNULL,
                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
            started[step.name] = proc.pid
            if stopping.is_set():   # a step failed while this one was being started
                os.killpg(proc.pid, signal.SIGTERM)
            for raw in iter(proc.stdout.readline, b""):
                line = raw.decode("utf-8", errors="replace").rstrip("\r\n")
                log.write(line + "\n")
                log.flush()
                echo(step.name, line)
            proc.stdout.close()
            # wait4, not Popen.wait: it gives the CPU time of this child and of what it waited for
            _, status, ru = os.wait4(proc.pid, 0)
            proc.returncode = code = os.waitstatus_to_exitcode(status)
            log.write(f"# exit status {code}; wall {time.perf_counter() - tic:.1f} s, CPU {_cpu(ru):.1f} s\n")
        done.put((step.name, code, time.perf_counter() - tic, _cpu(ru), tic - t0))
    except OSError as exc:  # the command could not start (e.g. a missing interpreter): a failed step
        echo(step.name, f"could not start: {exc}")
        done.put((step.name, 127, time.perf_counter() - tic, 0.0, tic - t0))


def run_steps(steps, jobs: int = 2, logs=LOGS, cwd=ROOT, stream=sys.stdout, env: dict | None = None) -> list:
    """Run ``steps`` on ``jobs`` workers in dependency order; stop at the first failure.

    Parameters
    ----------
    steps : sequence of Step
        The graph (:func:`check_graph`).
    jobs : int
        Steps running at the same time (>= 1).
    logs : str or Path
        Folder of the per-step logs (created).
    cwd : str or Path
        Working folder of every step.
    stream : file or None
        Where each step's lines go, prefixed with its name (None: only the logs).
    env : dict, optional
        Environment of the steps (default: this process's); ``PYTHONUNBUFFERED=1`` is added so
        that lines arrive as they are printed.

    Returns
    -------
    list of StepResult
        In the order of ``steps``.
    """
    check_graph(steps)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ConfigError(f"jobs: expected an integer >= 1, got {jobs!r}")
    logs = Path(logs)
    logs.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ if env is None else env, PYTHONUNBUFFERED="1")
    by_name = {s.name: s for s in steps}
    prio = chain_costs(steps)
    order = {s.name: i for i, s in enumerate(steps)}
    echo = _Echo(stream, max(len(s.name) for s in steps) if steps else 0)
    done, started, threads, stopping = queue.Queue(), {}, {}, threading.Event()
    finished, ready = {}, []
    t0 = time.perf_counter()

    def push_ready():
        for s in steps:
            if (s.name not in finished and s.name not in threads and all(finished.get(n, (None,))[0] == 0
                                                                      for n in s.needs)
                    and not any(r[1] == s.name for r in ready)):
                heapq.heappush(ready, (-prio[s.name], s.name, order[s.name]))

    def stop_running(sig):
        stopping.set()
        for name, pid in list(started.items()):
            if name not in finished:
                try:
                    os.killpg(pid, sig)    # the step's own process group (start_new_session)
                except ProcessLookupError:
                    pass

    failed = None
    push_ready()
    try:
        while ready or len(finished) < len(threads):
            while ready and len(threads) - len(finished) < jobs and failed is None:
                _, name, _ = heapq.heappop(ready)
                th = threading.Thread(target=_run_one, args=(by_name[name], logs / f"{name}.log", Path(cwd), env,
                                                             echo, t0, started, done, stopping), daemon=True)
                threads[name] = th
                th.start()
            if len(finished) == len(threads):
                break
            name, code, wall, cpu, start = done.get()
            threads[name].join()
            finished[name] = (code, wall, cpu, start)
            if code != 0 and failed is None:
                failed = name
                ready.clear()
                stop_running(signal.SIGTERM)
            if failed is None:
                push_ready()
    except BaseException:  # Ctrl-C, or SIGTERM (main turns it into SystemExit): no step outlives the run
        stop_running(signal.SIGTERM)
        for th in threads.values():
            th.join()
        raise
    results = []
    for s in steps:
        if s.name not in finished:
            results.append(StepResult(s.name, "not run", None, 0.0, 0.0, float("nan"), None))
            continue
        code, wall, cpu, start = finished[s.name]
        status = "ok" if code == 0 else ("failed" if s.name == failed else "stopped")
        results.append(StepResult(s.name, status, code, wall, cpu, start, str(logs / f"{s.name}.log")))
    return results


def timing_table(results, wall_s: float, load: tuple, jobs: int) -> str:
    """The timing table printed at the end (Markdown): per step, then the total and the load averages.

    Parameters
    ----------
    results : list of StepResult
    wall_s : float
        Wall time of the whole run.
    load : tuple
        ``(start, end)`` 1-minute load averages.
    jobs : int
        Workers.
    """
    lines = ["| step | status | start (s) | wall (s) | CPU (s) |", "|---|---|---|---|---|"]
    for r in results:
        start = "–" if r.status == "not run" else f"{r.start_s:.0f}"
        lines.append(f"| {r.name} | {r.status} | {start} | {r.wall_s:.1f} | {r.cpu_s:.1f} |")
    cpu = sum(r.cpu_s for r in results)
    lines += ["", f"Total: wall {wall_s:.0f} s ({wall_s / 60:.1f} min), CPU {cpu:.0f} s ({cpu / 60:.1f} min) "
                  f"on {jobs} worker(s); load average {load[0]:.2f} at the start, {load[1]:.2f} at the end."]
    return "\n".join(lines)


def main(argv=None) -> int:
    steps_all = default_steps()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2, help="steps run side by side (default 2)")
    ap.add_argument("--sweep-n", type=int, default=SWEEP_N, help=f"samples of the sweep step (default {SWEEP_N})")
    ap.add_argument("--logs", default=str(LOGS), help="folder of the per-step logs and timing.md (default build/reproduce)")
    ap.add_argument("--only", nargs="+", metavar="STEP", choices=[s.name for s in steps_all],
                    help="run these steps only (their needs are assumed done)")
    ap.add_argument("--list", action="store_true", help="print the steps, what each needs and reads, and exit")
    ap.add_argument("--quiet", action="store_true", help="the steps' output to the logs only, not the terminal")
    args = ap.parse_args(argv)
    if args.jobs < 1:
        ap.error(f"--jobs: expected an integer >= 1, got {args.jobs}")
    if args.sweep_n < 1:
        ap.error(f"--sweep-n: expected an integer >= 1, got {args.sweep_n}")
    steps = default_steps(args.sweep_n)
    if args.only:
        steps = tuple(Step(s.name, s.argv, tuple(n for n in s.needs if n in args.only), s.reads, s.writes, s.cost_s)
                      for s in steps if s.name in args.only)
    if args.list:
        for s in steps:
            needs = ", ".join(f"{n}" for n in s.needs) or "-"
            print(f"{s.name:18s} needs {needs:28s} reads {', '.join(s.reads) or '-'}\n{'':18s} $ {' '.join(s.argv)}")
        return 0
    # a SIGTERM (make killed) ends the run through run_steps' cleanup, which terminates the steps
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    load0 = os.getloadavg()[0]
    tic = time.perf_counter()
    print(f"reproduce_all: {len(steps)} steps on {args.jobs} worker(s), logs in {args.logs}/ "
          f"(load average {load0:.2f})", flush=True)
    results = run_steps(steps, jobs=args.jobs, logs=args.logs, stream=None if args.quiet else sys.stdout)
    wall = time.perf_counter() - tic
    table = timing_table(results, wall, (load0, os.getloadavg()[0]), args.jobs)
    logs = Path(args.logs)
    (logs / "timing.md").write_text(table + "\n", encoding="utf-8")
    (logs / "timing.json").write_text(json.dumps({"jobs": args.jobs, "wall_s": wall,
                                                  "steps": [asdict(r) for r in results]}, indent=1) + "\n",
                                      encoding="utf-8")
    print("\n" + table, flush=True)
    bad = next((r for r in results if r.status == "failed"), None)
    if bad is not None:
        others = ", ".join(f"{r.name} ({r.status})" for r in results if r.status in ("stopped", "not run"))
        print(f"reproduce_all: step {bad.name!r} failed with exit status {bad.returncode}; its log: {bad.log}"
              + (f"; {others}" if others else ""), file=sys.stderr, flush=True)
        return bad.returncode if 0 < bad.returncode < 256 else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
