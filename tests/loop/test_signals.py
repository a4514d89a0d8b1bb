"""The signal table: every loop's logged outputs have the sizes the table says."""

import pytest

from casmm.control import RobustController
from casmm.loop import DESIRED_SIZES, LOOP_OUTPUTS, OUTPUTS, SIGNALS, ClosedLoop, SampledLoop
from casmm.loop.signals import offsets, table, width
from casmm.scenario import DESIRED_OUTPUTS, Scenario, trajectory_function


def test_continuous_step_outputs_have_the_table_sizes():
    step = ClosedLoop(RobustController(), Scenario.paper(1)).step
    assert [step.name_out(i) for i in range(1, step.n_out())] == [f"y_{n}" for n, _ in OUTPUTS]
    assert [step.nnz_out(i) for i in range(1, step.n_out())] == [s for _, s in OUTPUTS]


def test_sampled_step_output_is_the_stacked_table():
    lp = SampledLoop(RobustController(), Scenario.paper(1))
    assert lp.step.nnz_out(1) == width(LOOP_OUTPUTS) == lp.n_y
    off = lp.output_offsets()
    assert list(off) == [n for n, _ in LOOP_OUTPUTS]
    assert off["tau"] == (1, 4) and off["vn_end"] == (lp.n_y - 1, 1)


def test_reference_sizes_are_the_trajectory_outputs():
    f = trajectory_function(Scenario.paper(1).trajectory, Scenario.paper(1).surface)
    assert list(DESIRED_SIZES) == list(DESIRED_OUTPUTS)
    assert [f.nnz_out(i) for i in range(f.n_out())] == list(DESIRED_SIZES.values())


def test_one_meaning_per_name():
    """A name shared by two loops is the same signal with the same size (drawn from one table)."""
    for name, size in OUTPUTS + LOOP_OUTPUTS:
        assert SIGNALS[name] == size
    assert table("t", "q") == (("t", 1), ("q", 5))
    assert offsets(table("tau", "lambda_h", "q")) == {"tau": (0, 4), "lambda_h": (4, 1), "q": (5, 5)}
    with pytest.raises(KeyError):
        table("no_such_signal")
