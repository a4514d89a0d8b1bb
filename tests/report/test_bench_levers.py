"""casmm.report.bench: the report sections compute their ratios from the measured numbers (no times asserted)."""

import pytest

from casmm.report.bench import (Interleaved, Timing, cold_start_lines, sampled_gradient_lines, speed_lever_lines)


def _interleaved(**samples):
    """An Interleaved of CPU samples; wall = 1.5 x CPU."""
    t = {k: Timing(k, tuple(v), tuple(1.5 * x for x in v)) for k, v in samples.items()}
    return Interleaved(t, tuple(samples) * 5, (0.5, 0.7))


def _levers(**over):
    r = {"build_s": 0.1, "build_before_s": 0.6, "steps": 12000, "n_batch": 32, "cpus": 2,
         "runs": {"serial": 8, "batch_threads1": 32, "batch_threads2": 32},
         "timings": _interleaved(serial=[0.16] * 5, batch_threads1=[0.32] * 5, batch_threads2=[0.32] * 5),
         "load": ((0.5, 0.6, 0.7), (1.0, 0.8, 0.7)), "tune": (4.5, 5.5)}
    r.update(over)
    return r


def test_lever_ratios_are_computed_from_the_numbers():
    text = "\n".join(speed_lever_lines(_levers()))
    assert "×6.0 faster" in text                                     # construction 0.6 s -> 0.1 s
    # serial: 8 runs in 0.24 s wall -> 33.3 sims/s, 20 ms CPU a run; batch: 32 runs in 0.48 s wall
    assert "| 8 | 33.3 | 20.0 ms | ×1.00 |" in text
    assert "| 32 | 66.7 | 10.0 ms | ×2.00 | ≥ 100 on 2 cores |" in text
    assert "4.5 CPU-s, 5.5 s wall | target ≤ 6 s" in text
    assert "10.0 ms of CPU per run" in text and "at most 200 sims/s" in text
    assert "1.00, 0.80, 0.70 at the end" in text                     # the load average of the section


def test_tune_and_the_mapped_horizon_rows_are_optional():
    r = _levers()
    del r["tune"], r["build_before_s"]
    text = "\n".join(speed_lever_lines(r))
    assert "casmm tune" not in text and "map('thread', 2)" not in text and "| ClosedLoop construction | |" in text


def test_sampled_section_takes_paired_cpu_ratios():
    g = {"scenario": "c1", "steps": 12000, "flags": ("-O3", "-march=native"), "max_rel_diff": 2e-15,
         "load": ((0.1, 0.2, 0.3), (0.4, 0.5, 0.6)),
         "timings": _interleaved(value=[0.02, 0.03, 0.02, 0.02, 0.02], reverse=[0.3] * 5,
                                 adjoint=[0.07, 0.06, 0.07, 0.07, 0.07], adjoint_peak=[0.1] * 5)}
    text = "\n".join(sampled_gradient_lines(g))
    assert "`-O3 -march=native`" in text
    # adjoint / value per repetition: 3.5, 2.0, 3.5, 3.5, 3.5 -> median 3.5; reverse / adjoint 4.29
    assert "| 70.0 ms | 105.0 ms | 3.50 | ×4.29 |" in text
    assert "0.10, 0.20, 0.30 at the start" in text
    assert sampled_gradient_lines({})[-1] == "Skipped: no C compiler."


def test_cold_start_section():
    c = {"python_pass": (0.02, 0.03), "version": (0.05, 0.06), "simulate_cold": (2.4, 9.0),
         "simulate_warm": (0.6, 0.8), "load": ((1.0, 1.0, 1.0), (2.0, 2.0, 2.0))}
    text = "\n".join(cold_start_lines(c))
    assert "| `casmm simulate --backend compiled`, empty cache | 2.40 s | 9.00 s | ≤ 3 CPU-s |" in text
    assert "×4.0 CPU" in text and "2.00, 2.00, 2.00 at the end" in text


@pytest.mark.parametrize("argv,match", [
    (["bench", "--repeats", "4"], "argument --repeats: expected an integer in [5, 100], got '4'"),
    (["bench", "--rounds", "0"], "argument --rounds: expected an integer in [1, 10], got '0'"),
])
def test_bench_options_are_checked_before_any_work(argv, match, capsys):
    from casmm.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and match in err


def test_bench_command_passes_rounds_and_callgrind(tmp_path, monkeypatch, capsys):
    import casmm.report.bench as bench_mod
    from casmm.cli import main
    from casmm.commands import bench as cmd
    from casmm.store import atomic_write_text

    seen = {}

    def fake(out_dir, repeats, log=None, **options):
        seen.update(options, repeats=repeats)
        return atomic_write_text(tmp_path / "benchmarks.md", "| a | b |\n")

    monkeypatch.setattr(bench_mod, "write_benchmarks", fake)
    assert main(["bench", "--out", str(tmp_path), "--rounds", "2", "--callgrind", "--repeats", "7", "--quiet"]) == 0
    assert seen == {"repeats": 7, "rounds": 2, "callgrind": True}
    assert cmd.MIN_REPEATS == bench_mod.MIN_REPEATS
    assert main(["bench", "--out", str(tmp_path), "--quiet"]) == 0
    assert seen == {"repeats": 5, "rounds": 3, "callgrind": False}
    capsys.readouterr()
