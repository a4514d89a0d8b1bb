"""Speed benchmarks (run on demand by ``make bench``, never asserted in tests).

Every ratio the bench prints comes from :func:`interleaved`: both sides (and every other function
of the same section) are called in turn, A B A B ..., at least five times, in the same process,
and the ratio is the median of the per-repetition ratios of their CPU times
(``time.process_time``: the whole process, every thread, so a threaded batch counts all its
work). CPU time is what a call costs; wall time, printed next to it, is what it took on a
machine shared with other jobs. The load average is printed at the start and end of every
section, and the issue-28 ratios are measured in ``rounds`` independent rounds so their spread
(max / min - 1) shows how far a ratio moves with the load.

The compiled paths compared are found in one place, :func:`compiled_paths`: the library
``ClosedLoop.run("compiled")`` calls (``loop.runner`` when the loop has one, else today's
buffered horizon) and the v0.4 baseline (``casmm.loop.continuous.legacy_horizon`` when it
exists, else the same library: an A/A check of the referee). Each is printed with the library
file it loaded and the compiler flags it was built with.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import platform
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from casmm.errors import ConfigError
from casmm.store import atomic_write_text, cache_dir

__all__ = ["MIN_REPEATS", "Timing", "Interleaved", "interleaved", "load_average", "CodePath", "compiled_paths",
           "REFEREE_RATIOS", "bench_referee", "referee_lines", "bench_simulation", "bench_tracking_gradient",
           "bench_sampled_gradient", "sampled_gradient_lines", "bench_speed_levers", "speed_lever_lines",
           "bench_cold_start", "cold_start_lines", "parse_callgrind_annotate", "c_function_names",
           "instruction_profile", "callgrind_instructions", "callgrind_lines", "write_benchmarks"]

logger = logging.getLogger(__name__)

#: Fewest interleaved repetitions a median is taken over (issue 28: "median of >= 5").
MIN_REPEATS = 5


# ----------------------------------------------------------------------------- the referee's clock

def load_average() -> tuple[float, float, float]:
    """``os.getloadavg()`` (1, 5 and 15 min), NaNs where the platform has none."""
    try:
        return tuple(float(v) for v in os.getloadavg())
    except (AttributeError, OSError):
        return (math.nan, math.nan, math.nan)


@dataclass(frozen=True)
class Timing:
    """The seconds per call of one function of an :func:`interleaved` measurement.

    Attributes
    ----------
    name : str
        The function's name (its key in the ``fns`` given to :func:`interleaved`).
    cpu : tuple of float
        CPU seconds per call (process CPU time, all threads), one sample per repetition.
    wall : tuple of float
        Wall seconds per call, the same samples.
    number : int
        Calls per sample (the samples are already divided by it): a short function is called
        several times per sample so that each sample lasts at least ``min_sample_s``.
    """

    name: str
    cpu: tuple[float, ...]
    wall: tuple[float, ...]
    number: int = 1

    @property
    def cpu_s(self) -> float:
        """Median CPU seconds per call."""
        return statistics.median(self.cpu)

    @property
    def wall_s(self) -> float:
        """Median wall seconds per call."""
        return statistics.median(self.wall)

    @property
    def spread(self) -> float:
        """``max / min - 1`` of the CPU samples (0 for identical samples)."""
        lo = min(self.cpu)
        return max(self.cpu) / lo - 1.0 if lo > 0 else math.inf


@dataclass(frozen=True)
class Interleaved:
    """The result of :func:`interleaved`: per-function timings, the call order, the load.

    Attributes
    ----------
    timings : dict of str -> Timing
        One entry per function, in the order given.
    order : tuple of str
        The names of the timed samples in the order they were taken (``A B A B ...``).
    load : tuple of float
        The 1-min load average before the first and after the last call.
    """

    timings: dict
    order: tuple[str, ...]
    load: tuple[float, float]

    def __getitem__(self, name: str) -> Timing:
        return self.timings[name]

    def ratio(self, a: str, b: str, clock: str = "cpu") -> float:
        """Median over the repetitions of ``a``'s time / ``b``'s time in the same repetition.

        Pairing the samples of one repetition (taken seconds apart) cancels a load change
        between repetitions, which a ratio of two medians would not. When ``b`` was also timed
        once more after the last repetition (``bracket=True`` of :func:`interleaved`, ``b`` the
        first function), ``a``'s sample ``i`` is divided by the mean of ``b``'s samples ``i``
        and ``i + 1``, taken just before and just after it: a load that drifts during ``a``'s
        sample hits both sides alike.
        """
        if clock not in ("cpu", "wall"):
            raise ConfigError(f"clock: expected 'cpu' or 'wall', got {clock!r}")
        xa, xb = getattr(self.timings[a], clock), getattr(self.timings[b], clock)
        if len(xb) == len(xa) + 1 and self.order and self.order[0] == b:
            xb = [(u + v) / 2 for u, v in zip(xb, xb[1:])]
        return statistics.median(x / y for x, y in zip(xa, xb))


def interleaved(fns: dict, repeats: int = MIN_REPEATS, *, warmup: int = 1, min_sample_s: float = 0.05,
                bracket: bool = False, cpu_clock: Callable[[], float] = time.process_time,
                wall_clock: Callable[[], float] = time.perf_counter,
                load: Callable[[], tuple] = load_average) -> Interleaved:
    """Time every function of ``fns`` in turn, ``repeats`` times: A B C A B C ...

    Parameters
    ----------
    fns : dict of str -> callable
        Zero-argument functions, timed in this order within each repetition.
    repeats : int
        Timed repetitions (>= :data:`MIN_REPEATS`); the medians are over them.
    warmup : int
        Untimed calls of each function first (a first call may compile, load or allocate). The
        last of them calibrates how many calls make one sample.
    min_sample_s : float
        A sample of a function whose warm-up call took less CPU time than this is
        ``ceil(min_sample_s / t)`` calls (so a 20 ms call and a 1 s call are both measured well
        above the clock's and the scheduler's granularity); 0 makes every sample one call.
    bracket : bool
        Time the first function once more after the last repetition (A B A B ... A B A), so
        every other function's sample lies between two of its samples (:meth:`Interleaved.ratio`).
    cpu_clock, wall_clock : callable
        The clocks (seconds): process CPU time and ``perf_counter`` by default.
    load : callable
        The load average source (its first entry, the 1-min average, is kept).

    Returns
    -------
    Interleaved

    Raises
    ------
    ConfigError
        ``repeats`` below :data:`MIN_REPEATS`, or ``fns`` empty.
    """
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < MIN_REPEATS:
        raise ConfigError(f"repeats: expected an integer >= {MIN_REPEATS} (medians of at least {MIN_REPEATS} "
                          f"interleaved repetitions), got {repeats!r}")
    if not fns:
        raise ConfigError("fns: expected at least one function to time")
    load0 = load()[0]
    number = {}
    for name, fn in fns.items():
        t = 0.0
        for _ in range(max(0, warmup)):
            c0, w0 = cpu_clock(), wall_clock()
            fn()
            t = max(cpu_clock() - c0, 0.0) or max(wall_clock() - w0, 0.0)
        number[name] = max(1, math.ceil(min_sample_s / t)) if (warmup > 0 and t > 0 and min_sample_s > 0) else 1
    cpu = {name: [] for name in fns}
    wall = {name: [] for name in fns}
    order = []
    first = next(iter(fns))
    for rep in range(repeats + (1 if bracket else 0)):
        for name, fn in fns.items():
            if rep == repeats and name != first:
                break
            k = number[name]
            c0, w0 = cpu_clock(), wall_clock()
            for _ in range(k):
                fn()
            w1, c1 = wall_clock(), cpu_clock()
            cpu[name].append((c1 - c0) / k)
            wall[name].append((w1 - w0) / k)
            order.append(name)
    timings = {name: Timing(name, tuple(cpu[name]), tuple(wall[name]), number[name]) for name in fns}
    return Interleaved(timings, tuple(order), (load0, load()[0]))


class _Section:
    """Logs a section's title with the load average at its start and its end (kept for the report)."""

    def __init__(self, log, title: str):
        self.log, self.title = log, title
        self.start = self.end = (math.nan,) * 3

    def __enter__(self):
        self.start = load_average()
        self.log(f"  {self.title}: load average {_fmt_load(self.start)} at the start")
        return self

    def __exit__(self, *exc):
        self.end = load_average()
        self.log(f"  {self.title}: load average {_fmt_load(self.end)} at the end")
        return False


def _fmt_load(v) -> str:
    return ", ".join(f"{x:.2f}" for x in v)


def _fmt_flags(flags) -> str:
    return " ".join(flags) if flags else "(not recorded)"


# ----------------------------------------------------------------------------- what is compared

@dataclass(frozen=True)
class CodePath:
    """One compiled closed-loop path the bench times, with the library it loaded.

    Attributes
    ----------
    label : str
        How the report names it.
    source : str
        Where it comes from (``loop.runner``, ``loop._buffered``, ``legacy_horizon(loop)``).
    library : str or None
        The shared library file it calls (None when it could not be found).
    flags : tuple of str
        The compiler flags that library was built with, as recorded by its builder.
    call : callable
        One 12 s simulation through the library alone (inputs prepared once, outputs preallocated).
    """

    label: str
    source: str
    library: str | None
    flags: tuple[str, ...]
    call: Callable = field(repr=False, compare=False)


def _mapped_libraries() -> set[str]:
    """Shared library files mapped into this process (Linux ``/proc/self/maps``; empty elsewhere)."""
    try:
        with open("/proc/self/maps") as fh:
            return {ln.split(None, 5)[5].strip() for ln in fh if ln.count(" ") >= 5 and ".so" in ln}
    except (OSError, IndexError):
        return set()


@contextlib.contextmanager
def _new_libraries():
    """Yields a list that holds, after the block, the library files the block mapped."""
    before = _mapped_libraries()
    new: list[str] = []
    yield new
    new.extend(sorted(_mapped_libraries() - before))


def _library_named(name: str, new) -> str | None:
    """The file ``lib<name>.so`` among ``new`` (just loaded), else among every mapped one."""
    want = f"lib{name}.so"
    for pool in (new, sorted(_mapped_libraries())):
        hits = [p for p in pool if Path(p).name == want]
        if hits:
            return hits[0]
    return None


def _buffer_call(F, args):
    """``F`` evaluated through ``Function.buffer`` on preallocated arrays: the generated code's own time.

    Each argument is given as a column (or a row for a row input) and repeated along the
    columns when ``F`` takes more (a mapaccum's per-step inputs). Returns the zero-argument
    evaluator; it keeps the buffer and the arrays alive.
    """
    buf, ev = F.buffer()
    ins = []
    for i, a in enumerate(args):
        a = np.asarray(a, dtype=float)
        rows, cols = F.size1_in(i), F.size2_in(i)
        if a.size == rows * cols:
            a = a.reshape(rows, cols)
        elif a.size == rows:
            a = np.repeat(a.reshape(rows, 1), cols, 1)
        else:
            raise ValueError(f"{F.name()}: input {i} takes {rows} x {cols} numbers, got shape {a.shape}")
        ins.append(np.ascontiguousarray(a.T))   # CasADi's column-major layout
    outs = [np.zeros((F.size2_out(i), F.size1_out(i))) for i in range(F.n_out())]
    for i, a in enumerate(ins):
        buf.set_arg(i, memoryview(a))
    for i, o in enumerate(outs):
        buf.set_res(i, memoryview(o))

    def run():
        ev()
        return outs

    run.keep = (buf, ins, outs)
    return run


def _call_of(obj, args, t_row):
    """A zero-argument call of one run through ``obj``: a casadi.Function (buffered) or a runner."""
    import casadi as ca

    if isinstance(obj, ca.Function):
        return _buffer_call(obj, [args[0], t_row, *args[1:]])
    return lambda: obj(*args)


def _library_of(obj, new) -> str | None:
    """The library file behind ``obj``: its ``library`` attribute, else ``lib<name>.so`` of its Function."""
    lib = getattr(obj, "library", None)
    if lib is not None:
        return str(getattr(lib, "path", lib))
    F = obj if hasattr(obj, "name") and callable(obj.name) else getattr(obj, "F", None)
    return _library_named(F.name(), new) if F is not None else None


def compiled_paths(loop) -> tuple[CodePath, CodePath]:
    """``(now, v0.4)``: the library ``ClosedLoop.run("compiled")`` calls, and the v0.4 baseline.

    The one place that knows the loop's compiled API (issue 28 replaced it):

    * now: ``loop.runner`` (its ``library``, ``flags`` and ``__call__(x0, g, p_ctrl, p_plant,
      scales)``: the call ``run()`` makes, output arrays allocated, no divergence test or
      provenance) when the loop has one, else ``loop._buffered`` (casmm 0.4);
    * v0.4: ``casmm.loop.continuous.legacy_horizon(loop)`` (the mapaccum library with the horizon
      and the reference baked in, called the same way) when it exists, else the same library as
      now (the ratio is then an A/A check of the referee's own noise).

    The flags are the ones the object records (``flags``), else the ones
    :mod:`casmm.loop.continuous` passes to the compiler (``EXACT_FLAGS``).
    """
    from casmm.loop import continuous

    inp = loop.inputs()
    args = [inp[k] for k in ("x0", "g", "p_ctrl", "p_plant", "scales")]
    default_flags = tuple(continuous.EXACT_FLAGS)
    with _new_libraries() as new:
        cur = loop.runner if hasattr(type(loop), "runner") else loop._buffered
    src = "loop.runner" if hasattr(type(loop), "runner") else "loop._buffered"
    now = CodePath("run() now", src, _library_of(cur, new), tuple(getattr(cur, "flags", None) or default_flags),
                   _call_of(cur, args, inp["t"]))
    legacy = getattr(continuous, "legacy_horizon", None)
    if legacy is None:
        return now, CodePath("v0.4 code", now.source + " (no legacy_horizon: the same library)", now.library,
                             now.flags, now.call)
    with _new_libraries() as new:
        L = legacy(loop)
    return now, CodePath("v0.4 code", "legacy_horizon(loop)", _library_of(L, new),
                         tuple(getattr(L, "flags", None) or default_flags), _call_of(L, args, inp["t"]))


def _batch_paths(loop, threads: int, n_batch: int):
    """``(now, v0.4, libraries, note, max_rel_diff)``: BatchSimulator on ``n_batch`` runs, and the
    v0.4 batch to divide it by.

    v0.4: ``casmm.loop.batch.legacy_batch_function(loop, flags)`` (casmm 0.4's compiled per-run
    fold, horizon and reference baked in) mapped with ``map(n_batch, "thread", threads)`` as
    casmm 0.4 did, with BatchSimulator's flags, when it exists; else BatchSimulator itself (an
    A/A check of the referee). ``max_rel_diff``: how far their metrics differ.
    """
    from casmm.loop import BatchSimulator, batch

    scales = np.c_[np.linspace(0.0, 8.0, n_batch), np.linspace(0.0, 8.0, n_batch)]
    with _new_libraries() as new:
        bs = BatchSimulator(loop, threads=threads)
        first = bs.run(scales=scales)
    libs = {"now": (_library_of(bs, new), tuple(bs.flags))}

    def now():
        return bs.run(scales=scales)

    legacy = getattr(batch, "legacy_batch_function", None)
    if legacy is None:
        libs["v04"] = libs["now"]
        return now, now, libs, "no legacy_batch_function: BatchSimulator itself (an A/A check)", math.nan
    with _new_libraries() as new:
        fc = legacy(loop, flags=tuple(bs.flags))
    libs["v04"] = (_library_named(fc.name(), new), tuple(bs.flags))
    Fm = fc.map(n_batch, "thread", min(threads, n_batch))
    binp = bs.inputs(scales=scales)
    cols = [binp[k] for k in ("x0", "g", "p_ctrl", "p_plant", "scales")]
    M = np.asarray(Fm(*cols)[0], dtype=float)
    ref = np.vstack([first.metrics[k] for k in batch.METRIC_KEYS])
    ok = np.isfinite(ref) & np.isfinite(M)
    diff = float(np.max(np.abs(M[ok] - ref[ok]) / np.maximum(np.abs(ref[ok]), 1e-300))) if ok.any() else math.nan

    def v04():
        return Fm(*cols)

    return now, v04, libs, "legacy_batch_function(loop), mapped as casmm 0.4 did", diff


# ----------------------------------------------------------------------------- issue 28: the referee

#: The referee's ratios: (key, numerator, denominator, what, target). Numerator and denominator
#: are names of :func:`bench_referee`'s interleaved functions; every ratio is of CPU times.
REFEREE_RATIOS: tuple[tuple[str, str, str, str, str], ...] = (
    ("run/code", "run", "code", "`ClosedLoop.run(\"compiled\")` / its own library on preallocated buffers", "≤ 1.3"),
    ("v0.4/code", "v04", "code", "v0.4 code (the baked-horizon library) / the library `run()` calls, "
     "both on preallocated buffers", ""),
    ("python/run", "python_loop", "run", "Python loop over the step Function / `ClosedLoop.run`", "≥ 50"),
    ("ivp/run", "ivp", "run", "scipy `solve_ivp` (RK45) on the compiled rhs / `ClosedLoop.run`", "≥ 10"),
    ("mujoco/run", "mujoco", "run", "bare MuJoCo (`mj_step` × 12,000) / `ClosedLoop.run`", "≥ 2.5"),
    ("batch/v0.4", "batch", "batch_v04", "`BatchSimulator` CPU per run / v0.4's", "≤ 0.75"),
    ("adjoint/value", "adjoint", "value", "sampled objective: value + adjoint gradient / value", "≤ 3.5"),
)


def _sampled_calls(log):
    """The sampled objective's compiled Functions (value, reverse, adjoint, adjoint_peak) as zero-arg calls."""
    from casmm.compiled import EXACT_FLAGS, compile_function, compiler_available
    from casmm.scenario.sets import ScenarioSet
    from casmm.theory.synthesis.sampled import (HAND_FILTER_TAU, HAND_GAINS, SampledProblem, loop_for,
                                                reverse_mode_objective, sampled_objective, theta_of)

    if not compiler_available():
        return None
    problem = SampledProblem(ScenarioSet.preset("ship-train"))
    member = next(iter(problem.scenarios))
    lp = loop_for(member, problem.setup)
    th = theta_of(HAND_GAINS, HAND_FILTER_TAU)
    args = (th, *problem._args(member), np.ones(6))
    meta = {"scenario": member.name, "steps": problem.n_steps(member), "flags": tuple(EXACT_FLAGS)}
    funs = {"value": lambda: sampled_objective(lp, gradient=False), "reverse": lambda: reverse_mode_objective(lp),
            "adjoint": lambda: sampled_objective(lp, peak_gradient=False), "adjoint_peak": lambda: sampled_objective(lp)}
    calls, res = {}, {}
    for name, make in funs.items():
        log(f"  sampled objective: {name} (compiling, cached afterwards) ...")
        t0 = time.perf_counter()
        with _new_libraries() as new:
            fc = compile_function(make(), flags=EXACT_FLAGS, cache_dir=cache_dir("bench"))
        meta[f"{name}_compile_s"] = time.perf_counter() - t0
        meta[f"{name}_library"] = _library_named(fc.name(), new)
        res[name] = fc(*args)
        calls[name] = (lambda fc=fc: fc(*args))
    ref = np.asarray(res["reverse"][1]).ravel()
    meta["max_rel_diff"] = float(max(np.abs(np.asarray(res[k][1]).ravel() - ref).max()
                                     for k in ("adjoint", "adjoint_peak")) / np.abs(ref).max())
    return calls, meta


def bench_referee(rounds: int = 3, repeats: int = MIN_REPEATS, n_batch: int = 16, log=None,
                  sampled=None, min_sample_s: float = 0.5) -> dict:
    """The issue-28 ratios, each from :func:`interleaved` CPU times, measured in ``rounds`` rounds.

    Compared, in one process: the compiled library ``ClosedLoop.run`` calls (``code``),
    ``ClosedLoop.run("compiled")`` (``run``), the v0.4 code (``v04``), the Python loop over the
    step Function, ``solve_ivp`` (RK45, default tolerances) on the compiled right-hand side, bare
    MuJoCo (``mj_step`` 12,000 times on the rolling scene, zero torques),
    :class:`~casmm.loop.BatchSimulator` (``n_batch`` runs, one thread) and its v0.4 baseline, and
    the sampled objective's value and value + adjoint gradient. Every round times the two sides
    of each ratio of :data:`REFEREE_RATIOS` back to back, denominator first and last
    (:func:`interleaved` with ``bracket=True``; a sample lasts at least ``min_sample_s`` CPU
    seconds).

    Returns
    -------
    dict
        ``rounds``: per round ``{"load": (start, end), "ratios": {key: value}, "timings": {name:
        Timing}}``; ``spread``: per ratio ``max / min - 1`` over the rounds; ``libraries``: the
        compared libraries ``(label, source, file, flags)``; ``batch_max_rel_diff``: how far
        BatchSimulator's metrics are from its baseline's.
    """
    log = log or logger.info
    import casadi as ca
    import mujoco
    from scipy.integrate import solve_ivp

    from casmm.compiled import EXACT_FLAGS, compile_function
    from casmm.control import RobustController
    from casmm.engine.scene import rolling_scene_mjcf
    from casmm.loop import ClosedLoop
    from casmm.params import RobotParams
    from casmm.scenario import Scenario

    if isinstance(rounds, bool) or not isinstance(rounds, int) or rounds < 1:
        raise ConfigError(f"rounds: expected an integer >= 1, got {rounds!r}")
    sc = Scenario.paper(1)
    loop = ClosedLoop(RobustController(), sc)
    log("  referee: loading the compared libraries ...")
    now, v04 = compiled_paths(loop)
    loop.run("compiled")
    inp = loop.inputs()
    step_args = (inp["g"], inp["p_ctrl"], inp["p_plant"], inp["scales"])

    def python_loop():
        x = inp["x0"]
        for t in inp["t"].ravel():
            x = loop.step(x, t, *step_args)[0]
        return x

    x_s, t_s, a_s, c_s, xd = loop._rhs_sx
    rhs = compile_function(ca.Function("casmm_rhs_x", [x_s, t_s, *a_s, c_s], [xd]), flags=EXACT_FLAGS)
    tr = sc.trajectory

    def ivp():
        x = np.asarray(inp["x0"], dtype=float)
        for (ta, tb), c in (((0.0, tr.T1), 0.0), ((tr.T1, tr.T2), 1.0), ((tr.T2, tr.T3), 0.0)):
            sol = solve_ivp(lambda t, y: np.asarray(rhs(y, t, *step_args, c)).ravel(), (ta, tb), x, method="RK45")
            x = sol.y[:, -1]
        return x

    m = mujoco.MjModel.from_xml_string(rolling_scene_mjcf(RobotParams.paper(), timestep=sc.dt))
    d = mujoco.MjData(m)

    def bare_mujoco():
        mujoco.mj_resetData(m, d)
        for _ in range(sc.n_steps):
            mujoco.mj_step(m, d)

    # one thread: the CPU per run does not depend on the threads, and at a high load a 2-thread
    # batch's CPU time moved by 16 % between rounds (threads waiting for a core); the 2-thread
    # throughput is measured in bench_speed_levers
    threads = 1
    batch_now, batch_v04, batch_info, batch_note, batch_diff = _batch_paths(loop, threads, n_batch)
    fns = {"code": now.call, "run": lambda: loop.run("compiled"), "v04": v04.call, "python_loop": python_loop,
           "ivp": ivp, "mujoco": bare_mujoco, "batch": batch_now, "batch_v04": batch_v04}
    sampled = sampled if sampled is not None else _sampled_calls(log)
    if sampled is not None:
        fns["value"], fns["adjoint"] = sampled[0]["value"], sampled[0]["adjoint"]
    out = {"rounds": [], "n_batch": n_batch, "batch_max_rel_diff": batch_diff, "threads": threads,
           "repeats": repeats, "steps": sc.n_steps, "min_sample_s": min_sample_s,
           "libraries": [(now.label, now.source, now.library, now.flags),
                         (v04.label, v04.source, v04.library, v04.flags),
                         ("BatchSimulator now", "BatchSimulator.library", *batch_info["now"]),
                         ("BatchSimulator v0.4", batch_note, *batch_info["v04"]),
                         ("solve_ivp's rhs", "compile_function(casmm_rhs_x)", _library_named("casmm_rhs_x", []),
                          tuple(EXACT_FLAGS))]}
    if sampled is not None:
        for name in ("value", "adjoint"):
            out["libraries"].append((f"sampled objective: {name}", "compile_function",
                                     sampled[1].get(f"{name}_library"), sampled[1]["flags"]))
    pairs = [(key, num, den) for key, num, den, _, _ in REFEREE_RATIOS if num in fns and den in fns]
    for r in range(rounds):
        timings, ratios = {}, {}
        with _Section(log, f"referee round {r + 1} of {rounds}") as sec:
            # one pair at a time, denominator first and last (B A B A ... B): each ratio's two sides
            # are timed back to back, so contention that changes within a round hits both
            for key, num, den in pairs:
                res = interleaved({den: fns[den], num: fns[num]}, repeats, min_sample_s=min_sample_s, bracket=True)
                ratios[key] = res.ratio(num, den)
                timings.setdefault(den, res[den])
                timings.setdefault(num, res[num])
        out["rounds"].append({"load": (sec.start[0], sec.end[0]), "ratios": ratios, "timings": timings})
        log("    " + ", ".join(f"{k} {v:.3g}" for k, v in ratios.items()))
    keys = out["rounds"][0]["ratios"]
    out["spread"] = {k: max(rd["ratios"][k] for rd in out["rounds"]) / min(rd["ratios"][k] for rd in out["rounds"])
                     - 1.0 for k in keys}
    return out


def referee_lines(r: dict) -> list[str]:
    """The report section of :func:`bench_referee`: the libraries and flags, every round's ratios, the spread."""
    n = r["n_batch"]
    L = ["## Referee (issue 28): ratios from interleaved CPU times, in rounds", "",
         f"Robust controller, condition 1, task plant, {r['steps']:,} RK4 steps. Each round times the two sides of "
         f"each ratio back to back in one process, denominator first and last (B A B A … B, {r['repeats']} "
         f"repetitions; calls repeated so a sample lasts ≥ {r.get('min_sample_s', 0.05):g} CPU-s); a ratio is the "
         "median over the repetitions of the numerator's process CPU time (all threads) over the mean of the "
         "denominator's samples just before and after it. Spread = max / min − 1 over the rounds "
         "(issue 28: ≤ 15 %).", "",
         "Compared libraries, with the flags they were built with:", "",
         "| what | from | library | flags |", "|---|---|---|---|"]
    for label, source, lib, flags in r["libraries"]:
        L.append(f"| {label} | {source} | `{lib or 'not found'}` | `{_fmt_flags(flags)}` |")
    L += ["", "The `code` row calls the very object `ClosedLoop.run(\"compiled\")` calls "
          f"(`{r['libraries'][0][1]}`), so both rows time the library file of the first line."]
    if not math.isnan(r.get("batch_max_rel_diff", math.nan)):
        L.append(f"BatchSimulator and its v0.4 baseline return the same metrics to {r['batch_max_rel_diff']:.1e} "
                 "(max relative difference over the batch).")
    keys = list(r["rounds"][0]["ratios"])
    what = {key: (desc, target) for key, _, _, desc, target in REFEREE_RATIOS}
    L += ["", "| ratio (CPU) | " + " | ".join(f"round {i + 1}" for i in range(len(r["rounds"])))
          + " | spread | target |", "|---|" + "---|" * (len(r["rounds"]) + 2)]
    for k in keys:
        L.append(f"| {what[k][0]} | " + " | ".join(f"{rd['ratios'][k]:.3g}" for rd in r["rounds"])
                 + f" | {r['spread'][k] * 100:.1f} % | {what[k][1]} |")
    L.append("| load average (1 min) at start → end | "
             + " | ".join(f"{a:.2f} → {b:.2f}" for a, b in (rd["load"] for rd in r["rounds"])) + " | | |")
    t = r["rounds"][-1]["timings"]
    per = {"batch": n, "batch_v04": n}
    L += ["", "Last round's medians per call (CPU / wall; BatchSimulator: per run of its batch of "
          f"{n} on {r['threads']} thread(s)):", "", "| row | CPU | wall | CPU spread in the round |", "|---|---|---|---|"]
    for name, tm in t.items():
        k = per.get(name, 1)
        L.append(f"| {name} | {tm.cpu_s / k * 1e3:.2f} ms | {tm.wall_s / k * 1e3:.2f} ms | {tm.spread * 100:.1f} % |")
    return L


# ----------------------------------------------------------------------------- the other sections

def bench_simulation(repeats: int = MIN_REPEATS, log=None) -> dict:
    """One 12 s closed-loop simulation per backend, interleaved (robust controller, condition 1, task plant).

    Backends: the naive baseline (a Python loop calling the same one-step Function 12,000 times,
    RK4 inside), the CasADi VM running the whole horizon as one ``mapaccum`` Function, and the
    same Function generated to C and compiled with ``-O1`` and with ``-O2``.

    Returns
    -------
    dict
        ``timings`` (:class:`Interleaved`), ``flags`` per compiled row, ``build_s``, ``steps``,
        ``load`` (start, end) and ``vm_vs_compiled_max_abs``.
    """
    log = log or logger.info
    from casmm.compiled import compile_function, compiler_available
    from casmm.control import RobustController
    from casmm.loop import ClosedLoop
    from casmm.scenario import Scenario

    t0 = time.perf_counter()
    loop = ClosedLoop(RobustController(), Scenario.paper(1))
    build = time.perf_counter() - t0
    inp = loop.inputs()
    args = (inp["g"], inp["p_ctrl"], inp["p_plant"], inp["scales"])
    ts = inp["t"].ravel()

    def python_loop():
        x = inp["x0"]
        for t in ts:
            x = loop.step(x, t, *args)[0]
        return x

    fns = {"python_loop": python_loop, "vm": lambda: loop.run("vm")}
    out = {"build_s": build, "steps": int(ts.size), "flags": {}, "compile_s": {}}
    if compiler_available():
        for flags in (("-O1",), ("-O2",)):
            t0 = time.perf_counter()
            F = compile_function(loop.horizon, flags=flags, cache_dir=cache_dir("bench"))
            key = "compiled" + flags[0]
            out["compile_s"][key] = time.perf_counter() - t0
            out["flags"][key] = flags
            fns[key] = (lambda F=F: F(inp["x0"], inp["t"], *args))
        a = np.asarray(loop.horizon(inp["x0"], inp["t"], *args)[0])
        b = np.asarray(F(inp["x0"], inp["t"], *args)[0])
        out["vm_vs_compiled_max_abs"] = float(np.abs(a - b).max())
    with _Section(log, "one simulation per backend, interleaved") as sec:
        out["timings"] = interleaved(fns, repeats)
    out["load"] = (sec.start, sec.end)
    return out


def bench_tracking_gradient(repeats: int = MIN_REPEATS, log=None) -> dict:
    """One value + exact gradient of the tracking objective (:func:`casmm.theory.tracking_objective`),
    CasADi VM against the same Function compiled to C, interleaved with 20 VM simulations
    (central finite differences in the 10 log-gains: the cost the exact gradient avoids).

    Returns
    -------
    dict
        ``timings`` (:class:`Interleaved`; ``fd_sim`` is one of the 20 simulations), ``flags``,
        ``compile_s``, ``max_rel_diff``, ``load``.
    """
    log = log or logger.info
    from casmm.compiled import compile_function, compiler_available
    from casmm.control.gains import Gains
    from casmm.scenario import Scenario
    from casmm.theory import closed_loop, gains_to_log, tracking_objective

    loop = closed_loop(Scenario.paper(1))
    J = tracking_objective(loop)
    th = gains_to_log(Gains.paper())
    inp = loop.inputs()
    args = (inp["x0"], inp["t"], inp["g"], inp["p_ctrl"], inp["p_plant"], inp["scales"])
    fns = {"vm": lambda: J(th), "fd_sim": lambda: loop.horizon(*args)}
    out = {"n_fd": 2 * th.size}
    if compiler_available():
        flags = ("-O1",)
        t0 = time.perf_counter()
        Jc = compile_function(J, flags=flags, with_derivatives=False, cache_dir=cache_dir("bench"))
        out["compile_s"], out["flags"] = time.perf_counter() - t0, flags
        fns["compiled"] = lambda: Jc(th)
        a, b = J(th), Jc(th)
        out["max_rel_diff"] = float(max(np.abs(np.asarray(x) - np.asarray(y)).max()
                                        / max(np.abs(np.asarray(x)).max(), 1e-300) for x, y in zip(a, b)))
    with _Section(log, "tracking objective and gradient, interleaved") as sec:
        out["timings"] = interleaved(fns, repeats)
    out["load"] = (sec.start, sec.end)
    return out


def bench_sampled_gradient(repeats: int = MIN_REPEATS, log=None, sampled=None) -> dict:
    """The sampled robust objective (issue 13) on one ``ship-train`` scenario, interleaved: value,
    value + gradient by CasADi's reverse mode (the baseline), by the discrete adjoint, and by the
    adjoint with the peak ratio's gradient too; all generated C with ``EXACT_FLAGS``.

    Returns
    -------
    dict
        Empty without a C compiler; else ``timings`` (:class:`Interleaved`), ``scenario``,
        ``steps``, ``flags``, ``max_rel_diff``, ``load``.
    """
    log = log or logger.info
    sampled = sampled if sampled is not None else _sampled_calls(log)
    if sampled is None:
        return {}
    calls, meta = sampled
    out = dict(meta)
    with _Section(log, "sampled objective, interleaved") as sec:
        out["timings"] = interleaved(calls, repeats)
    out["load"] = (sec.start, sec.end)
    return out


def sampled_gradient_lines(g: dict) -> list[str]:
    """The benchmarks.md section of :func:`bench_sampled_gradient` (ratios of interleaved CPU times)."""
    if not g:
        return ["## Sampled objective's exact gradient", "", "Skipped: no C compiler."]
    T = g["timings"]
    rows = [("value only", "value"),
            ("value + gradient, CasADi reverse mode through the nested mapaccum (baseline)", "reverse"),
            ("value + gradient, discrete adjoint (casmm.loop.adjoint)", "adjoint"),
            ("value + gradients of J and the peak ratio, discrete adjoint (2 directions)", "adjoint_peak")]
    L = ["## Sampled objective's exact gradient (the inner cost of `casmm tune --loop sampled`)", "",
         f"One `ship-train` scenario ({g['scenario']}, {g['steps']} samples at 1 kHz, delay 1 + filter, limits); "
         f"generated C with `{_fmt_flags(g['flags'])}`; interleaved, medians of {len(T['value'].cpu)}. "
         "Baseline: the gradient by CasADi's reverse mode.", "",
         "| what | CPU | wall | × a value (CPU) | speed-up vs baseline (CPU) |", "|---|---|---|---|---|"]
    for name, key in rows:
        L.append(f"| {name} | {T[key].cpu_s * 1e3:.1f} ms | {T[key].wall_s * 1e3:.1f} ms | "
                 f"{T.ratio(key, 'value'):.2f} | ×{T.ratio('reverse', key):.2f} |")
    L += ["", f"The adjoint's gradients agree with reverse mode to {g['max_rel_diff']:.1e} (max relative difference; "
          "tests assert <= 1e-12 on a short horizon).", "", _load_line(g["load"])]
    return L


def _load_line(load) -> str:
    return f"Load average (1, 5, 15 min): {_fmt_load(load[0])} at the start, {_fmt_load(load[1])} at the end."


def _child_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _run_child(cmd, env=None) -> tuple[float, float]:
    """(CPU seconds of the child and everything it waited for, wall seconds) of one command."""
    c0, w0 = _child_cpu(), time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, env=env or os.environ.copy())
    return _child_cpu() - c0, time.perf_counter() - w0


def _tune_warm(iterations: int = 3) -> tuple[float, float]:
    """(CPU, wall) of ``casmm tune --objective tracking --max-iter 3 --no-baseline`` on a warm cache.

    Run twice in fresh processes; the second (every library and the keyed objective cached) is
    timed. The environment (``CASMM_CACHE_DIR``) is inherited.
    """
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "casmm", "tune", "--objective", "tracking", "--max-iter", str(iterations),
               "--no-baseline", "--quiet", "--out", str(Path(tmp) / "gains.json")]
        _run_child(cmd)
        return _run_child(cmd)


def bench_speed_levers(repeats: int = MIN_REPEATS, n_batch: int = 32, log=None, tune: bool = True) -> dict:
    """The issue-14 levers: construction, and batched throughput, interleaved (seconds; sims/s).

    * ``build_s`` / ``build_before_s``: ``ClosedLoop`` construction / plus the 12,000-step
      mapaccum that construction used to build (one measurement each: a construction is a
      one-off);
    * batched runs, interleaved: serial ``run`` + ``compute_metrics`` (8 runs), the
      full-trajectory horizon mapped with ``map("thread", 2)`` (8 runs),
      :class:`~casmm.loop.BatchSimulator` (metrics inside, ``n_batch`` runs, threads 1 and 2);
    * ``tune``: ``casmm tune`` (tracking, 3 iterations, no baseline) on a warm cache, (CPU, wall).
    """
    log = log or logger.info
    from casmm.compiled import compile_function
    from casmm.control import RobustController
    from casmm.loop import BatchSimulator, ClosedLoop, compute_metrics
    from casmm.scenario import Scenario

    sc = Scenario.paper(1)
    t0 = time.perf_counter()
    loop = ClosedLoop(RobustController(), sc)
    build = time.perf_counter() - t0
    out = {"build_s": build, "steps": sc.n_steps, "n_batch": n_batch,
           "cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()}
    if hasattr(type(loop), "horizon"):   # on the class: the instance's property would build it
        t0 = time.perf_counter()
        loop.horizon  # noqa: B018 - what construction used to include
        out["build_before_s"] = build + time.perf_counter() - t0
    inp = loop.inputs()
    scales = np.c_[np.linspace(0.0, 8.0, n_batch), np.linspace(0.0, 8.0, n_batch)]
    n_small = min(n_batch, 8)

    def serial():
        for i in range(n_small):
            compute_metrics(loop.run("compiled", scales=scales[i]))

    fns = {"serial": serial}
    out["runs"] = {"serial": n_small}
    if hasattr(type(loop), "horizon_broadcast"):
        Hm = compile_function(loop.horizon_broadcast).map(n_small, "thread", 2)
        cols = [np.repeat(np.reshape(a, (-1, 1)), n_small, 1) for a in (inp["x0"], inp["g"], inp["p_ctrl"],
                                                                        inp["p_plant"])]
        t_cols, sc_m = np.tile(inp["t"], n_small), scales[:n_small].T
        fns["map_thread2"] = lambda: Hm(cols[0], t_cols, cols[1], cols[2], cols[3], sc_m)
        out["runs"]["map_thread2"] = n_small
    for threads in (1, 2):
        bs = BatchSimulator(loop, threads=threads)
        fns[f"batch_threads{threads}"] = (lambda bs=bs: bs.run(scales=scales))
        out["runs"][f"batch_threads{threads}"] = n_batch
    with _Section(log, f"batch: serial runs, the mapped full horizon, BatchSimulator ({n_batch} runs)") as sec:
        out["timings"] = interleaved(fns, repeats)
    out["load"] = (sec.start, sec.end)
    if tune:
        log("  casmm tune, warm cache, 3 iterations ...")
        out["tune"] = _tune_warm(3)
    return out


def speed_lever_lines(r: dict) -> list[str]:
    """The Markdown section of :func:`bench_speed_levers`' numbers (ratios computed here)."""
    T = r["timings"]
    lines = ["## Speed levers (issue 14)", ""]
    rows = ["| measurement | before | now | ratio |", "|---|---|---|---|"]
    if "build_before_s" in r:
        rows.append(f"| ClosedLoop construction (one each) | {r['build_before_s']:.2f} s | {r['build_s']:.2f} s | "
                    f"×{r['build_before_s'] / r['build_s']:.1f} faster |")
    else:
        rows.append(f"| ClosedLoop construction | | {r['build_s']:.2f} s | |")
    if "tune" in r:
        cpu, wall = r["tune"]
        rows.append(f"| `casmm tune` warm, tracking, 3 iterations, no baseline | 14 s (issue 14, another run) | "
                    f"{cpu:.1f} CPU-s, {wall:.1f} s wall | target ≤ 6 s |")
    lines += rows
    names = {"serial": "serial `ClosedLoop.run` + `compute_metrics`",
             "map_thread2": "full-trajectory horizon mapped, `map('thread', 2)`",
             "batch_threads1": "`BatchSimulator` (default flags), metrics inside, 1 thread",
             "batch_threads2": "`BatchSimulator` (default flags), metrics inside, 2 threads"}
    lines += ["", f"Batched runs of 12 s (disturbance scales 0 .. 8), interleaved, medians of {len(T['serial'].cpu)}; "
              "sims/s = runs / wall time; CPU per run = process CPU time (all threads) / runs; "
              "\"vs serial\" = the median of the per-repetition ratios of wall time per run:", "",
              "| how | runs per call | sims/s (wall) | CPU per run | vs serial (wall) | target |",
              "|---|---|---|---|---|---|"]
    for key, name in names.items():
        if key not in T.timings:
            continue
        n = r["runs"][key]
        tm = T[key]
        vs = T.ratio("serial", key, "wall") * n / r["runs"]["serial"]
        target = "≥ 100 on 2 cores" if key == "batch_threads2" else ""
        lines.append(f"| {name} | {n} | {n / tm.wall_s:.1f} | {tm.cpu_s / n * 1e3:.1f} ms | ×{vs:.2f} | {target} |")
    cpu = T["batch_threads2"].cpu_s / r["runs"]["batch_threads2"]
    lines += ["", f"`BatchSimulator` costs {cpu * 1e3:.1f} ms of CPU per run (2 threads, all of them counted): at most "
              f"{r['cpus'] / cpu:.0f} sims/s on this machine's {r['cpus']} CPUs if nothing else runs; the wall-clock "
              "rates above depend on the load (the machine is shared).", "", _load_line(r["load"])]
    return lines


def bench_cold_start(log=None) -> dict:
    """CPU and wall time of first commands, each a fresh process (CPU: the child and what it waited for).

    * ``python -c pass`` and ``casmm --version`` (the floor and the import cost);
    * ``casmm simulate --backend compiled --json`` on an empty cache folder (``CASMM_CACHE_DIR``
      set to a new temporary folder: every library compiled, the compiler's CPU counted), then
      again on the now warm folder.
    """
    log = log or logger.info
    py = [sys.executable]
    out = {}
    with _Section(log, "cold start (fresh processes)") as sec:
        out["python_pass"] = _run_child(py + ["-c", "pass"])
        out["version"] = _run_child(py + ["-m", "casmm", "--version"])
        with tempfile.TemporaryDirectory(prefix="casmm-bench-cold-") as tmp:
            env = {**os.environ, "CASMM_CACHE_DIR": tmp}
            cmd = py + ["-m", "casmm", "simulate", "--backend", "compiled", "--json"]
            log("  casmm simulate --backend compiled on an empty cache (compiles) ...")
            out["simulate_cold"] = _run_child(cmd, env)
            out["simulate_warm"] = _run_child(cmd, env)
    out["load"] = (sec.start, sec.end)
    return out


def cold_start_lines(c: dict) -> list[str]:
    """The report section of :func:`bench_cold_start` (one measurement each: a cold start happens once)."""
    rows = (("`python -c pass`", "python_pass", ""), ("`casmm --version`", "version", "≤ 0.1 s"),
            ("`casmm simulate --backend compiled`, empty cache", "simulate_cold", "≤ 3 CPU-s"),
            ("the same, warm cache", "simulate_warm", ""))
    L = ["## First commands (fresh processes)", "",
         "CPU = user + system time of the process and every process it waited for (the C compiler included); "
         "one measurement each (a cold start is a one-off).", "",
         "| command | CPU | wall | target |", "|---|---|---|---|"]
    for name, key, target in rows:
        cpu, wall = c[key]
        L.append(f"| {name} | {cpu:.2f} s | {wall:.2f} s | {target} |")
    cold, warm = c["simulate_cold"][0], c["simulate_warm"][0]
    L += ["", f"Cold / warm `simulate`: ×{cold / warm:.1f} CPU.", "", _load_line(c["load"])]
    return L


# ----------------------------------------------------------------------------- instructions per step

#: A function line of ``callgrind_annotate --inclusive=no``: ``1,234 ( 5.67%)  file:function [object]``.
_ANNOTATE_LINE = re.compile(r"^\s*([\d,]+)\s+\(\s*[\d.]+%\)\s+(.*?)\s*$")


def parse_callgrind_annotate(text: str) -> tuple[int, dict[str, int]]:
    """``(total, {function: self instructions})`` from ``callgrind_annotate --inclusive=no`` output.

    ``function`` is the text after ``file:`` with the object in brackets kept (``cos [libm.so.6]``),
    so functions of the same name in two objects stay apart.

    Raises
    ------
    ConfigError
        No ``PROGRAM TOTALS`` line (not callgrind_annotate output).
    """
    total = None
    funcs: dict[str, int] = {}
    for line in text.splitlines():
        m = _ANNOTATE_LINE.match(line)
        if not m:
            continue
        count, rest = int(m.group(1).replace(",", "")), m.group(2)
        if rest == "PROGRAM TOTALS":
            total = count
            continue
        where, _, obj = rest.partition(" [")
        _, sep, fn = where.partition(":")   # "file:function"; file is ??? without debug info
        name = (fn if sep else where) + (f" [{Path(obj.rstrip(']')).name}]" if obj else "")
        funcs[name] = funcs.get(name, 0) + count
    if total is None:
        raise ConfigError("callgrind_annotate output: no 'PROGRAM TOTALS' line; expected the text of "
                          "callgrind_annotate --inclusive=no")
    return total, funcs


def c_function_names(c_source: str, prefix: str) -> dict[str, str]:
    """``{"<prefix>_f17": "casmm_stage", ...}``: CasADi's static C functions and the Functions they are.

    CasADi's code generator writes ``/* name:(inputs)->(outputs) */`` above each
    ``static int casadi_fN(...)``, which the library exports as ``<prefix>_fN`` (gcc may add
    ``.constprop.0`` and the like).
    """
    pat = re.compile(r"/\* ([A-Za-z_]\w*):\([^\n]*\*/\s*\n\s*static int casadi_f(\d+)\(")
    names = {f"{prefix}_f{num}": name for name, num in pat.findall(c_source)}
    # CasADi's runtime helpers (casadi_copy, casadi_project, ...) carry the prefix too
    for ident in re.findall(r"#define casadi_(\w+) CASADI_PREFIX\(\1\)", c_source):
        if not re.fullmatch(r"f\d+", ident):
            names[f"{prefix}_{ident}"] = f"casadi_{ident}"
    return names


def _group(name: str, c_names: dict[str, str], library: str | None = None) -> str:
    """The profile group of one function: sin, cos, sincos, the reference, the step, memory, other."""
    fn, _, obj = name.partition(" [")
    base = fn.split(".")[0]
    if "sincos" in base:
        return "sincos (libm)"
    if re.search(r"(^|_)sin($|_)", base):
        return "sin (libm)"
    if re.search(r"(^|_)cos($|_)", base):
        return "cos (libm)"
    if base in c_names:
        inner = c_names[base]
        return "reference (desired_*)" if inner.startswith("desired") else f"step: {inner}"
    if library and obj.rstrip("]") == Path(library).name:
        return f"step: {base}"
    if "memcpy" in base or "memmove" in base or "memset" in base:
        return "memcpy / memset"
    return "other"


def instruction_profile(one: str, two: str, steps: int, c_names: dict[str, str] | None = None,
                        top: int = 12, library: str | None = None) -> dict:
    """Instructions per step from two ``callgrind_annotate`` outputs: one of N steps, one of 2N.

    The two runs differ only in one more N-step simulation, so ``(I_2N - I_N) / N`` is the cost
    of a step with every fixed cost (imports, compiling, loading) cancelled.

    Parameters
    ----------
    one, two : str
        ``callgrind_annotate --inclusive=no`` output of the N-step and 2N-step runs.
    steps : int
        N.
    c_names : dict, optional
        :func:`c_function_names` of the library, so its functions are named by the CasADi
        Function they are (the reference, the stages).
    top : int
        How many functions to list.
    library : str, optional
        The step library's file: its functions that ``c_names`` does not name count as the step.

    Returns
    -------
    dict
        ``per_step``; ``top``: ``[(function, per step, share)]``; ``groups``: ``{group: (per step,
        share)}``.
    """
    c_names = c_names or {}
    t1, f1 = parse_callgrind_annotate(one)
    t2, f2 = parse_callgrind_annotate(two)
    per = (t2 - t1) / steps
    diff = _by_function({k: (f2.get(k, 0) - f1.get(k, 0)) / steps for k in set(f1) | set(f2)})
    ranked = sorted(((k, v) for k, v in diff.items() if v > 0), key=lambda kv: -kv[1])
    groups: dict[str, float] = {}
    for k, v in diff.items():
        g = _group(k, c_names, library)
        groups[g] = groups.get(g, 0.0) + v
    share = (lambda v: v / per) if per > 0 else (lambda v: math.nan)
    return {"per_step": per, "steps": steps,
            "top": [(_rename(k, c_names), v, share(v)) for k, v in ranked[:top]],
            "groups": {g: (v, share(v)) for g, v in sorted(groups.items(), key=lambda kv: -kv[1]) if abs(v) >= 0.5}}


def _by_function(costs: dict[str, float]) -> dict[str, float]:
    """``costs`` summed per function: callgrind_annotate lists code of one function inlined from
    another file (``s_sin.c:__sincos_fma``) on a line of its own, often without the object."""
    objs = {}
    for k in costs:
        fn, _, obj = k.partition(" [")
        if obj:
            objs.setdefault(fn, obj)
    out: dict[str, float] = {}
    for k, v in costs.items():
        fn = k.partition(" [")[0]
        key = f"{fn} [{objs[fn]}" if fn in objs else fn
        out[key] = out.get(key, 0.0) + v
    return out


def _rename(name: str, c_names: dict[str, str]) -> str:
    base = name.split(" [")[0].split(".")[0]
    return f"{name} ({c_names[base]})" if base in c_names else name


#: The script callgrind runs: one warm-up simulation, then ``argv[1]`` more through the code path
#: the referee times (:func:`compiled_paths`), printing the library it called.
_CALLGRIND_SCRIPT = """
import sys
from casmm.control import RobustController
from casmm.loop import ClosedLoop
from casmm.report.bench import compiled_paths
from casmm.scenario import Scenario
loop = ClosedLoop(RobustController(), Scenario.paper(1))
now, _ = compiled_paths(loop)
now.call()
for _ in range(int(sys.argv[1])):
    now.call()
print(now.library)
"""


def callgrind_instructions(log=None, top: int = 12) -> dict:
    """Instructions per closed-loop step of the compiled path ``run()`` calls (valgrind's callgrind).

    Two processes under ``valgrind --tool=callgrind`` (side by side; instruction counts do not
    depend on the load), with one and with two 12,000-step simulations after the same warm-up;
    :func:`instruction_profile` of their difference. Slow (about a minute): ``casmm bench
    --callgrind``, never ``make test``.

    Raises
    ------
    ConfigError
        valgrind or callgrind_annotate is not installed.
    """
    log = log or logger.info
    for tool in ("valgrind", "callgrind_annotate"):
        if shutil.which(tool) is None:
            raise ConfigError(f"--callgrind: {tool} not found on PATH; install valgrind or leave --callgrind out")
    from casmm.scenario import Scenario

    steps = Scenario.paper(1).n_steps
    with tempfile.TemporaryDirectory(prefix="casmm-callgrind-") as tmp:
        script = ["-c", _CALLGRIND_SCRIPT]  # no file to write: the one writer rule (tests/reliability)
        # the same dict layouts in both processes; no idle BLAS threads spinning into the counts
        env = {**os.environ, "PYTHONHASHSEED": "0", "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
        _run_child([sys.executable, *script, "0"], env)   # fills the cache outside valgrind
        log("  callgrind: 1 and 2 simulations in two processes under valgrind (about a minute) ...")
        procs = {k: subprocess.Popen(["valgrind", "--tool=callgrind", f"--callgrind-out-file={tmp}/cg{k}.out",
                                      sys.executable, *script, str(k)], env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True) for k in (1, 2)}
        libs = {k: p.communicate()[0].strip().splitlines()[-1] for k, p in procs.items()}
        for k, p in procs.items():
            if p.returncode != 0:
                raise RuntimeError(f"callgrind run with {k} simulation(s) failed (exit status {p.returncode})")
        texts = {k: subprocess.run(["callgrind_annotate", "--inclusive=no", "--threshold=100", f"{tmp}/cg{k}.out"],
                                   check=True, capture_output=True, text=True).stdout for k in (1, 2)}
    lib = libs[1]
    c_names = {}
    if lib and lib != "None":
        name = Path(lib).name[3:].removesuffix(".so")
        src = Path(lib).with_name(f"{name}.c")
        if src.is_file():
            c_names = c_function_names(src.read_text(), name)
    prof = instruction_profile(texts[1], texts[2], steps, c_names, top, lib if lib != "None" else None)
    prof["library"] = lib
    return prof


def callgrind_lines(p: dict) -> list[str]:
    """The report section of :func:`callgrind_instructions`."""
    L = ["## Instructions per step (callgrind)", "",
         f"`valgrind --tool=callgrind`, two processes: one and two {p['steps']:,}-step simulations through "
         f"`{p['library']}` after the same warm-up; (I(2N) − I(N)) / N = **{p['per_step']:,.0f} x86 instructions "
         "per step** (every instruction of the process: the Python side of one call is spread over the N "
         "steps, in \"other\"). Issue 28: 15,126 before, "
         "target −25 %.", "", "| group | per step | share |", "|---|---|---|"]
    for g, (v, s) in p["groups"].items():
        L.append(f"| {g} | {v:,.0f} | {s * 100:.1f} % |")
    L += ["", "| function | per step | share |", "|---|---|---|"]
    for name, v, s in p["top"]:
        L.append(f"| `{name}` | {v:,.0f} | {s * 100:.1f} % |")
    return L


# ----------------------------------------------------------------------------- the report

def write_benchmarks(out_dir, repeats: int = MIN_REPEATS, log=None, *, rounds: int = 3,
                     callgrind: bool = False) -> Path:
    """Run the benchmarks and write ``benchmarks.md`` (merging sections other studies wrote).

    Parameters
    ----------
    out_dir : path
        Folder of ``benchmarks.md``.
    repeats : int
        Interleaved repetitions per measurement (>= :data:`MIN_REPEATS`).
    log : callable, optional
        Progress lines (default: this module's logger).
    rounds : int
        Rounds of the referee's ratios (their spread is printed).
    callgrind : bool
        Also count instructions per step with callgrind (about a minute more).
    """
    log = log or logger.info
    out_dir = Path(out_dir)
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < MIN_REPEATS:
        raise ConfigError(f"repeats: expected an integer >= {MIN_REPEATS}, got {repeats!r}")
    start = load_average()
    log(f"casmm bench: load average {_fmt_load(start)} at the start")
    lines = ["# Benchmarks", "",
             "Generated by `make bench` (`casmm bench --out results`) on "
             f"{platform.machine()}, Python {platform.python_version()}, "
             f"{len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else os.cpu_count()} CPUs "
             f"(load average {_fmt_load(start)} at the start). Every ratio is the median of per-repetition "
             "ratios of interleaved calls in one process (`casmm.report.bench.interleaved`), of CPU time unless "
             "said; wall time is printed next to it.", ""]
    sampled = _sampled_calls(log)
    lines += referee_lines(bench_referee(rounds, repeats, log=log, sampled=sampled))
    lines += [""] + cold_start_lines(bench_cold_start(log))
    if callgrind:
        lines += [""] + callgrind_lines(callgrind_instructions(log))
    lines += [""] + _simulation_lines(bench_simulation(repeats, log))
    lines += [""] + _tracking_lines(bench_tracking_gradient(repeats, log))
    lines += [""] + sampled_gradient_lines(bench_sampled_gradient(repeats, log, sampled=sampled))
    lines += [""] + speed_lever_lines(bench_speed_levers(repeats, log=log))
    end = load_average()
    log(f"casmm bench: load average {_fmt_load(end)} at the end")
    lines += ["", f"Load average at the end of the bench: {_fmt_load(end)}."]
    for extra in ("benchmarks_export.md", "benchmarks_engine.md"):
        p = out_dir / extra
        if p.exists():
            lines += ["", p.read_text().strip()]
    return atomic_write_text(out_dir / "benchmarks.md", "\n".join(lines) + "\n")


def _simulation_lines(r: dict) -> list[str]:
    T = r["timings"]
    rows = [("naive baseline: Python loop, one step Function call per 1 ms step", "python_loop"),
            ("CasADi VM, whole horizon as one mapaccum Function", "vm")]
    for key, flags in r["flags"].items():
        rows.append((f"generated C (`{_fmt_flags(flags)}`), whole horizon; compile {r['compile_s'][key]:.1f} s "
                     "(cached on disk afterwards)", key))
    L = ["## One 12 s closed-loop simulation per backend (12,000 RK4 steps)", "",
         f"Robust controller, condition 1, task plant, scheduled contact; interleaved, medians of "
         f"{len(T['vm'].cpu)}.", "", "| backend | CPU | wall | CPU per step | speed-up vs baseline (CPU) |",
         "|---|---|---|---|---|"]
    for name, key in rows:
        L.append(f"| {name} | {T[key].cpu_s * 1e3:.1f} ms | {T[key].wall_s * 1e3:.1f} ms | "
                 f"{T[key].cpu_s / r['steps'] * 1e6:.2f} µs | ×{T.ratio('python_loop', key):.1f} |")
    L += ["", f"Building the symbolic step Function: {r['build_s']:.2f} s."]
    if "vm_vs_compiled_max_abs" in r:
        L.append(f"VM and compiled agree on this run to {r['vm_vs_compiled_max_abs']:.1e} (max abs state "
                 "difference; tests assert ≤ 1e-9).")
    return L + ["", _load_line(r["load"])]


def _tracking_lines(g: dict) -> list[str]:
    T = g["timings"]
    L = ["## Tracking objective and its exact gradient (the inner cost of `casmm tune`)", "",
         "Robust controller, condition 1, 12 000 steps; value + reverse-mode gradient in the 10 log-gains; "
         f"interleaved, medians of {len(T['vm'].cpu)}. Baseline: the CasADi VM.", "",
         "| backend | CPU | wall | speed-up vs VM (CPU) |", "|---|---|---|---|",
         f"| CasADi VM, value + exact gradient | {T['vm'].cpu_s * 1e3:.0f} ms | {T['vm'].wall_s * 1e3:.0f} ms | ×1.0 |",
         f"| for comparison: central differences, {g['n_fd']} VM simulations | "
         f"{T['fd_sim'].cpu_s * g['n_fd'] * 1e3:.0f} ms | {T['fd_sim'].wall_s * g['n_fd'] * 1e3:.0f} ms | "
         f"×{T.ratio('vm', 'fd_sim') / g['n_fd']:.2f} |"]
    if "compiled" in T.timings:
        L += [f"| generated C (`{_fmt_flags(g['flags'])}`), value + exact gradient; compile {g['compile_s']:.1f} s "
              f"(cached) | {T['compiled'].cpu_s * 1e3:.0f} ms | {T['compiled'].wall_s * 1e3:.0f} ms | "
              f"×{T.ratio('vm', 'compiled'):.1f} |", "",
              f"Compiled and VM outputs agree to {g['max_rel_diff']:.1e} (max relative difference)."]
    return L + ["", _load_line(g["load"])]
