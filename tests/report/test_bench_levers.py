"""casmm.report.bench: the speed-lever section computes its ratios from the measured numbers (no times asserted)."""

from casmm.report.bench import speed_lever_lines


def _numbers(**over):
    r = {"build_s": 0.1, "build_before_s": 0.6, "steps": 12000, "n_batch": 32, "code_s": 0.020,
         "run_before_s": 0.050, "run_s": 0.024, "python_loop_s": 1.2, "ivp_nfev": 13000, "ivp_s": 0.6,
         "mujoco_s": 0.048, "serial_sims_s": 12.0, "map_thread2_sims_s": 40.0, "batch_threads1_sims_s": 45.0,
         "batch_threads2_sims_s": 90.0, "tune_warm_s": 5.5, "batch_threads2_cpu_per_run_s": 0.020,
         "cpus": 2, "load_average": 0.5}
    r.update(over)
    return r


def test_ratios_are_computed_from_the_numbers():
    text = "\n".join(speed_lever_lines(_numbers()))
    assert "| 2.50× (50.0 ms) | 1.20× (24.0 ms) |" in text            # end to end / code time, before and now
    assert "×6.0 faster" in text                                          # construction 0.6 s -> 0.1 s
    assert "| 90.0 | ×7.50 | ≥ 100 on 2 cores |" in text                 # BatchSimulator 2 threads vs serial, target
    assert "×50.0 | ≥ 50× |" in text and "×25.0 | ≥ 10× |" in text and "×2.00 | ≥ 2.5× |" in text
    assert "5.5 s | target ≤ 6 s" in text
    assert "20.0 ms of CPU per run" in text and "at most 100 sims/s" in text


def test_tune_row_is_optional_and_numbers_move_the_text():
    lines = speed_lever_lines({k: v for k, v in _numbers(run_s=0.030).items() if k != "tune_warm_s"})
    text = "\n".join(lines)
    assert "casmm tune" not in text
    assert "| 1.50× (30.0 ms) |" in text and "×40.0 | ≥ 50× |" in text
