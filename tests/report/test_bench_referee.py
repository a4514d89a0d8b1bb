"""casmm.report.bench as a referee (issue 28): interleaving, medians, the flags and the load it prints.

Behaviour only: the clocks are fakes that advance by scripted amounts, so every median and ratio
below is exact; no time is measured or asserted.
"""

import statistics
import types

import pytest

from casmm.errors import ConfigError
from casmm.report import bench
from casmm.report.bench import (CodePath, Interleaved, Timing, c_function_names, instruction_profile, interleaved,
                                parse_callgrind_annotate, referee_lines)


class FakeClock:
    """A CPU and a wall clock that only move when a fake function 'runs' (wall = 2 x CPU: a loaded machine)."""

    def __init__(self):
        self.t = 0.0

    def cpu(self):
        return self.t

    def wall(self):
        return 2 * self.t


def scripted(clock, calls, name, durations):
    """A function that records its call and advances the clock by the next of ``durations``."""
    it = iter(durations)

    def fn():
        calls.append(name)
        clock.t += next(it)
    return fn


def test_calls_alternate_a_b_a_b_after_one_warm_up_each():
    clock, calls = FakeClock(), []
    fns = {"A": scripted(clock, calls, "A", [1.0] * 6), "B": scripted(clock, calls, "B", [2.0] * 6)}
    res = interleaved(fns, 5, cpu_clock=clock.cpu, wall_clock=clock.wall, load=lambda: (0.5, 0, 0))
    assert calls == ["A", "B"] + ["A", "B"] * 5          # warm-ups first, then strictly alternating
    assert res.order == ("A", "B") * 5                   # the timed samples, in the order taken
    assert res["A"].cpu == (1.0,) * 5 and res["B"].wall == (4.0,) * 5   # the warm-up is not a sample


def test_three_functions_interleave_in_the_order_given():
    clock, calls = FakeClock(), []
    fns = {k: scripted(clock, calls, k, [1.0] * 7) for k in "CAB"}
    res = interleaved(fns, 6, warmup=0, cpu_clock=clock.cpu, wall_clock=clock.wall)
    assert calls == list("CAB") * 6 and res.order == tuple("CAB") * 6


def test_medians_and_the_paired_ratio():
    clock, calls = FakeClock(), []
    a = [9.0, 1.0, 2.0, 3.0, 4.0, 5.0]                   # first: the warm-up
    b = [9.0, 1.0, 1.0, 1.0, 1.0, 10.0]
    res = interleaved({"A": scripted(clock, calls, "A", a), "B": scripted(clock, calls, "B", b)}, 5,
                      cpu_clock=clock.cpu, wall_clock=clock.wall, min_sample_s=0)
    assert res["A"].cpu_s == 3.0 and res["B"].cpu_s == 1.0 and res["A"].wall_s == 6.0
    # the median of the per-repetition ratios (1, 2, 3, 4, 0.5) is 2, not median(A) / median(B) = 3:
    # a slow repetition of B (a load spike) hits only that repetition's ratio
    assert res.ratio("A", "B") == 2.0 and res.ratio("A", "B", "wall") == 2.0
    assert res["B"].spread == pytest.approx(9.0)         # max / min - 1


def test_short_functions_are_called_several_times_per_sample():
    clock, calls = FakeClock(), []
    fns = {"short": scripted(clock, calls, "short", [0.01] * 100), "long": scripted(clock, calls, "long", [1.0] * 9)}
    res = interleaved(fns, 5, cpu_clock=clock.cpu, wall_clock=clock.wall, min_sample_s=0.05)
    assert res["short"].number == 5 and res["long"].number == 1
    assert calls.count("short") == 1 + 5 * 5 and calls.count("long") == 1 + 5
    assert res["short"].cpu_s == pytest.approx(0.01)     # the samples are per call


@pytest.mark.parametrize("repeats", [0, 4, 4.5, True])
def test_fewer_than_five_repetitions_is_refused(repeats):
    with pytest.raises(ConfigError) as e:
        interleaved({"A": lambda: None}, repeats)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("repeats: expected an integer >= 5")


def test_the_load_is_read_before_and_after():
    loads = iter([(1.25, 0, 0), (3.5, 0, 0)])
    clock = FakeClock()
    res = interleaved({"A": scripted(clock, [], "A", [1.0] * 6)}, 5, cpu_clock=clock.cpu, wall_clock=clock.wall,
                      load=lambda: next(loads))
    assert res.load == (1.25, 3.5)


def test_a_section_logs_the_load_average_at_its_start_and_end(monkeypatch):
    loads = iter([(0.5, 0.6, 0.7), (2.0, 1.0, 0.9)])
    monkeypatch.setattr(bench, "load_average", lambda: next(loads))
    lines = []
    with bench._Section(lines.append, "referee round 1 of 3") as sec:
        lines.append("work")
    assert lines == ["  referee round 1 of 3: load average 0.50, 0.60, 0.70 at the start", "work",
                     "  referee round 1 of 3: load average 2.00, 1.00, 0.90 at the end"]
    assert sec.start == (0.5, 0.6, 0.7) and sec.end == (2.0, 1.0, 0.9)


def _timings(**cpu):
    return {k: Timing(k, (v,) * 5, (2 * v,) * 5) for k, v in cpu.items()}


def _referee(rounds):
    libs = [("run() now", "loop.runner", "/c/abc/libcasmm_loop.so", ("-O3", "-march=native", "-ffp-contract=off")),
            ("v0.4 code", "legacy_horizon(loop)", "/c/def/libcasmm_horizon_b.so", ("-O2", "-fPIC-test")),
            ("BatchSimulator now", "BatchSimulator.library", None, ())]
    rs = [{"load": load, "ratios": ratios, "timings": _timings(code=0.010, batch=0.32)} for load, ratios in rounds]
    keys = rs[0]["ratios"]
    spread = {k: max(r["ratios"][k] for r in rs) / min(r["ratios"][k] for r in rs) - 1 for k in keys}
    return {"rounds": rs, "spread": spread, "libraries": libs, "n_batch": 32, "threads": 2, "repeats": 5,
            "steps": 12000, "batch_max_rel_diff": 3e-16}


def test_referee_report_prints_the_flags_from_the_records_every_round_and_the_spread():
    text = "\n".join(referee_lines(_referee([((0.4, 0.5), {"run/code": 1.04, "python/run": 60.0}),
                                             ((2.1, 2.3), {"run/code": 1.10, "python/run": 66.0}),
                                             ((1.0, 1.2), {"run/code": 1.06, "python/run": 63.0})])))
    assert "`-O3 -march=native -ffp-contract=off`" in text and "`-O2 -fPIC-test`" in text  # as recorded
    assert "`(not recorded)`" in text and "not found" in text        # a record without flags says so
    assert "gcc -O1" not in text
    assert "| 1.04 | 1.1 | 1.06 | 5.8 % | ≤ 1.3 |" in text             # 1.10 / 1.04 - 1
    assert "| 60 | 66 | 63 | 10.0 % | ≥ 50 |" in text
    assert "| 0.40 → 0.50 | 2.10 → 2.30 | 1.00 → 1.20 |" in text        # the load of every round
    assert "| batch | 10.00 ms | 20.00 ms |" in text                   # CPU and wall per run of a batch of 32
    assert "3.0e-16" in text


def test_compiled_paths_time_the_runner_run_calls(monkeypatch):
    """The code row calls the object run() calls, with its library and the flags it records."""
    from casmm.loop import continuous

    seen = []

    class Runner:
        library, flags = "/cache/x/libcasmm_loop.so", ("-O3", "-march=native")

        def __call__(self, *args):
            seen.append(args)

    class Legacy:
        library, flags = "/cache/y/libcasmm_horizon_b.so", ("-O1",)

        def __call__(self, *args):
            seen.append(("legacy",) + args)

    class Loop:
        runner = Runner()

        def inputs(self):
            return {"x0": 1, "t": 2, "g": 3, "p_ctrl": 4, "p_plant": 5, "scales": 6}

    monkeypatch.setattr(continuous, "legacy_horizon", lambda loop: Legacy(), raising=False)
    now, old = bench.compiled_paths(Loop())
    assert (now.source, now.library, now.flags) == ("loop.runner", Runner.library, Runner.flags)
    assert (old.source, old.library, old.flags) == ("legacy_horizon(loop)", Legacy.library, Legacy.flags)
    now.call()
    old.call()
    assert seen == [(1, 3, 4, 5, 6), ("legacy", 1, 3, 4, 5, 6)]     # x0, g, p_ctrl, p_plant, scales


def test_without_a_legacy_horizon_the_baseline_is_the_same_library(monkeypatch):
    from casmm.loop import continuous

    class Loop:
        runner = types.SimpleNamespace(library="/l/libcasmm_loop.so", flags=("-O3",), __call__=None)

        def inputs(self):
            return {k: 0 for k in ("x0", "t", "g", "p_ctrl", "p_plant", "scales")}

    monkeypatch.delattr(continuous, "legacy_horizon", raising=False)
    now, old = bench.compiled_paths(Loop())
    assert old.library == now.library and "the same library" in old.source


CALLGRIND_1 = """\
--------------------------------------------------------------------------------
Ir
--------------------------------------------------------------------------------
1,000,000 (100.0%)  PROGRAM TOTALS

--------------------------------------------------------------------------------
Ir                    file:function
--------------------------------------------------------------------------------
500,000 (50.00%)  ???:0x000000000029ad80 [/usr/lib/x86_64-linux-gnu/libcrypto.so.3]
200,000 (20.00%)  ???:casmm_loop_f3.constprop.0 [/c/abc/libcasmm_loop.so]
 60,000 ( 6.00%)  ./math/../sysdeps/ieee754/dbl-64/s_sin.c:__sin_fma [/usr/lib/x86_64-linux-gnu/libm.so.6]
 20,000 ( 2.00%)  ./math/../sysdeps/ieee754/dbl-64/s_sin.c:__cos_fma [/usr/lib/x86_64-linux-gnu/libm.so.6]
 10,000 ( 1.00%)  ???:casmm_loop_f1 [/c/abc/libcasmm_loop.so]
  5,000 ( 0.50%)  ???:std::ostream::put(char) [/usr/lib/x86_64-linux-gnu/libstdc++.so.6.0.30]
"""

# one more run of N = 100 steps: 1,000 instructions per step more, of which the stage 600, sin 200,
# cos 100, the reference 50 and a copy 50 (the libcrypto and ostream lines are the same fixed cost)
CALLGRIND_2 = CALLGRIND_1.replace("1,000,000 (100.0%)", "1,100,000 (100.0%)") \
    .replace("200,000 (20.00%)", "260,000 (20.00%)").replace(" 60,000 ( 6.00%)", " 80,000 ( 6.00%)") \
    .replace(" 20,000 ( 2.00%)", " 30,000 ( 2.00%)").replace(" 10,000 ( 1.00%)", " 15,000 ( 1.00%)") \
    + "  5,000 ( 0.50%)  ./string/memmove-vec-unaligned-erms.S:__memcpy_avx_unaligned_erms [/usr/lib/libc.so.6]\n"

# the same with the steps' C loop (not a CasADi Function: named by its library) costing 10 per step
CALLGRIND_3 = CALLGRIND_2.replace("1,100,000 (100.0%)", "1,101,000 (100.0%)") \
    + "  1,000 ( 0.10%)  ???:casmm_drive [/c/abc/libcasmm_loop.so]\n"

C_SOURCE = """\
#define casadi_f1 CASADI_PREFIX(f1)
#define casadi_project CASADI_PREFIX(project)
/* desired_lazy:(t)->(X_d[3],lambda_d) */
static int casadi_f1(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {
}

/* casmm_stage:(x[15],t)->(xdot[15]) */
static int casadi_f3(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {
}
"""


def test_callgrind_annotate_output_is_parsed():
    total, funcs = parse_callgrind_annotate(CALLGRIND_1)
    assert total == 1_000_000
    assert funcs["casmm_loop_f3.constprop.0 [libcasmm_loop.so]"] == 200_000
    assert funcs["__sin_fma [libm.so.6]"] == 60_000 and funcs["std::ostream::put(char) [libstdc++.so.6.0.30]"] == 5000
    with pytest.raises(ConfigError, match="no 'PROGRAM TOTALS' line"):
        parse_callgrind_annotate("not callgrind\n")


def test_casadi_functions_are_named_from_their_generated_comments():
    assert c_function_names(C_SOURCE, "casmm_loop") == {"casmm_loop_f1": "desired_lazy", "casmm_loop_f3": "casmm_stage",
                                                        "casmm_loop_project": "casadi_project"}


def test_instructions_per_step_are_the_difference_of_n_and_2n_steps():
    p = instruction_profile(CALLGRIND_1, CALLGRIND_2, 100, c_function_names(C_SOURCE, "casmm_loop"))
    assert p["per_step"] == 1000.0
    g = p["groups"]
    assert g["step: casmm_stage"] == (600.0, 0.6) and g["sin (libm)"] == (200.0, 0.2)
    assert g["cos (libm)"] == (100.0, 0.1) and g["reference (desired_*)"] == (50.0, 0.05)
    assert g["memcpy / memset"] == (50.0, 0.05) and "other" not in g     # the fixed costs cancel
    assert p["top"][0] == ("casmm_loop_f3.constprop.0 [libcasmm_loop.so] (casmm_stage)", 600.0, 0.6)
    assert sum(v for _, v, _ in p["top"]) == p["per_step"]


def test_lines_of_one_function_are_summed():
    """callgrind_annotate lists a function's code inlined from another file on a line of its own."""
    extra = "  3,000 ( 0.30%)  ./math/../sysdeps/ieee754/dbl-64/s_sin.c:__sin_fma\n"
    two = CALLGRIND_2.replace("1,100,000 (100.0%)", "1,103,000 (100.0%)") + extra
    p = instruction_profile(CALLGRIND_1, two, 100)
    assert ("__sin_fma [libm.so.6]", 230.0, 230.0 / 1030.0) in p["top"]


def test_interleaved_result_is_a_frozen_record():
    res = Interleaved(_timings(a=1.0), ("a",) * 5, (0.1, 0.2))
    with pytest.raises(AttributeError):
        res.order = ()
    with pytest.raises(AttributeError):
        res["a"].cpu = ()
    assert statistics.median(res["a"].cpu) == res["a"].cpu_s
    assert CodePath("x", "y", None, (), print).flags == ()


def test_functions_of_the_step_library_count_as_the_step():
    p = instruction_profile(CALLGRIND_1, CALLGRIND_3, 100, {}, library="/c/abc/libcasmm_loop.so")
    assert p["per_step"] == 1010.0 and p["groups"]["step: casmm_drive"] == (10.0, 10.0 / 1010.0)


def test_a_bracketed_measurement_ends_with_the_first_function_and_divides_by_its_neighbours():
    clock, calls = FakeClock(), []
    den = [9.0, 1.0, 3.0, 1.0, 3.0, 1.0, 3.0]           # warm-up, then 5 repetitions + the closing sample
    num = [9.0, 4.0, 4.0, 4.0, 4.0, 4.0]
    res = interleaved({"B": scripted(clock, calls, "B", den), "A": scripted(clock, calls, "A", num)}, 5,
                      bracket=True, cpu_clock=clock.cpu, wall_clock=clock.wall, min_sample_s=0)
    assert calls == ["B", "A"] + ["B", "A"] * 5 + ["B"] and res.order == ("B", "A") * 5 + ("B",)
    assert len(res["B"].cpu) == 6 and len(res["A"].cpu) == 5
    # every A sample lies between a 1 s and a 3 s sample of B: 4 / mean(1, 3) = 2 each time, whereas
    # pairing with the preceding sample only would give 4 or 4/3
    assert res.ratio("A", "B") == 2.0
