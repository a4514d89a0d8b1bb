"""Speed benchmarks (run on demand by ``make bench``, never asserted in tests).

Every number is measured in the same run as its baseline and reported as a
ratio, because absolute times on a shared 2-core machine move with load.
"""

from __future__ import annotations

import platform
import statistics
import time
from pathlib import Path

import numpy as np

from casmm.store import atomic_write_text, cache_dir

__all__ = ["bench_simulation", "bench_tracking_gradient", "write_benchmarks"]


def _median_time(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def bench_simulation(repeats: int = 5, log=print) -> dict:
    """Wall time of one 12 s closed-loop simulation (robust controller, condition 1, task plant).

    Backends: the naive baseline (a Python loop calling the same one-step
    Function 12,000 times, RK4 inside), the CasADi VM running the whole
    horizon as one ``mapaccum`` Function, and the same Function generated to
    C and compiled.
    """
    from casmm.compiled import compile_function, compiler_available
    from casmm.control import RobustController
    from casmm.scenario import Scenario
    from casmm.loop import ClosedLoop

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

    out = {"build_s": build, "steps": int(ts.size)}
    log("  python loop over the step Function ...")
    out["python_loop_s"] = _median_time(python_loop, max(1, repeats // 2))
    log("  VM mapaccum ...")
    out["vm_s"] = _median_time(lambda: loop.run("vm"), repeats)
    if compiler_available():
        for flags in (("-O1",), ("-O2",)):
            t0 = time.perf_counter()
            F = compile_function(loop.horizon, flags=flags, cache_dir=cache_dir("bench"))
            compile_s = time.perf_counter() - t0
            call = lambda: F(inp["x0"], inp["t"], *args)  # noqa: E731
            call()
            key = "compiled_" + flags[0].lstrip("-")
            log(f"  compiled {flags[0]} ...")
            out[key + "_s"] = _median_time(call, repeats * 4)
            out[key + "_compile_s"] = compile_s
        # agreement of the two backends on this run (the tests assert <= 1e-9)
        a = np.asarray(loop.horizon(inp["x0"], inp["t"], *args)[0])
        b = np.asarray(F(inp["x0"], inp["t"], *args)[0])
        out["vm_vs_compiled_max_abs"] = float(np.abs(a - b).max())
    return out


def bench_tracking_gradient(repeats: int = 3, log=print) -> dict:
    """One value + exact gradient of the tracking objective (:func:`casmm.theory.tracking_objective`)
    over the 12 s horizon: CasADi VM (the baseline) against the same Function compiled to C.

    This is the inner cost of ``casmm tune --objective tracking``; central finite differences in the
    10 log-gains (20 VM simulations) are reported alongside, as the cost the exact gradient avoids.
    """
    from casmm.compiled import compile_function, compiler_available
    from casmm.control.gains import Gains
    from casmm.scenario import Scenario
    from casmm.theory import closed_loop, gains_to_log, tracking_objective

    loop = closed_loop(Scenario.paper(1))
    J = tracking_objective(loop)
    th = gains_to_log(Gains.paper())
    out = {}
    log("  tracking objective + gradient, VM ...")
    out["vm_s"] = _median_time(lambda: J(th), repeats)
    inp = loop.inputs()
    args = (inp["x0"], inp["t"], inp["g"], inp["p_ctrl"], inp["p_plant"], inp["scales"])
    out["fd_vm_s"] = 2 * th.size * _median_time(lambda: loop.horizon(*args), repeats)
    if compiler_available():
        t0 = time.perf_counter()
        Jc = compile_function(J, with_derivatives=False, cache_dir=cache_dir("bench"))
        out["compile_s"] = time.perf_counter() - t0
        Jc(th)
        log("  tracking objective + gradient, compiled ...")
        out["compiled_s"] = _median_time(lambda: Jc(th), repeats * 3)
        a, b = J(th), Jc(th)
        out["max_rel_diff"] = float(max(np.abs(np.asarray(x) - np.asarray(y)).max() / max(np.abs(np.asarray(x)).max(), 1e-300)
                                        for x, y in zip(a, b)))
    return out


def write_benchmarks(out_dir, repeats: int = 5, log=print) -> Path:
    """Run the benchmarks and write ``benchmarks.md`` (merging sections other studies wrote)."""
    out_dir = Path(out_dir)
    r = bench_simulation(repeats, log)
    base = r["python_loop_s"]
    rows = [("naive baseline: Python loop, one step Function call per 1 ms step", base)]
    rows.append(("CasADi VM, whole horizon as one mapaccum Function", r["vm_s"]))
    for k in ("O1", "O2"):
        if f"compiled_{k}_s" in r:
            rows.append((f"generated C (gcc -{k}), whole horizon; compile {r[f'compiled_{k}_compile_s']:.1f} s "
                         "(cached on disk afterwards)", r[f"compiled_{k}_s"]))
    lines = ["# Benchmarks", "", "Generated by `make bench` (`casmm bench --out results`). Times are medians on this "
             f"machine ({platform.machine()}, {platform.python_version()}); ratios are against the baseline "
             "measured in the same run.", "", "## One 12 s closed-loop simulation (12,000 RK4 steps)", "",
             "Robust controller, condition 1, task plant, scheduled contact.", "",
             "| backend | wall time | per step | speed-up vs baseline |", "|---|---|---|---|"]
    for name, t in rows:
        lines.append(f"| {name} | {t * 1e3:.1f} ms | {t / r['steps'] * 1e6:.2f} µs | ×{base / t:.1f} |")
    lines += ["", f"Building the symbolic step and horizon Functions: {r['build_s']:.2f} s.",
              "Target: compiled ≤ 50 ms for 12 s of simulated time."]
    if "vm_vs_compiled_max_abs" in r:
        lines.append(f"VM and compiled agree on this run to {r['vm_vs_compiled_max_abs']:.1e} (max abs state "
                     "difference; tests assert ≤ 1e-9).")
    g = bench_tracking_gradient(max(1, repeats // 2), log)
    lines += ["", "## Tracking objective and its exact gradient (the inner cost of `casmm tune`)", "",
              "Robust controller, condition 1, 12 000 steps; value + reverse-mode gradient in the 10 log-gains, "
              "one call. Baseline: the CasADi VM.", "",
              "| backend | wall time | speed-up vs VM |", "|---|---|---|",
              f"| CasADi VM, value + exact gradient | {g['vm_s'] * 1e3:.0f} ms | ×1.0 |",
              f"| for comparison: central differences, 20 VM simulations | {g['fd_vm_s'] * 1e3:.0f} ms | "
              f"×{g['vm_s'] / g['fd_vm_s']:.2f} |"]
    if "compiled_s" in g:
        lines += [f"| generated C (gcc -O1), value + exact gradient; compile {g['compile_s']:.1f} s (cached) | "
                  f"{g['compiled_s'] * 1e3:.0f} ms | ×{g['vm_s'] / g['compiled_s']:.1f} |", "",
                  f"Compiled and VM outputs agree to {g['max_rel_diff']:.1e} (max relative difference)."]
    for extra in ("benchmarks_export.md", "benchmarks_engine.md"):
        p = out_dir / extra
        if p.exists():
            lines += ["", p.read_text().strip()]
    return atomic_write_text(out_dir / "benchmarks.md", "\n".join(lines) + "\n")
