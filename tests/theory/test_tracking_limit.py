"""Optimal tracking under the torque limits (casmm.theory.synthesis.limits): a short window, coarse grid.

The optimum must respect the limits, agree with its own 1 ms re-run (the shooting grid is fine
enough), and be no worse than a feasible controller — the robust law in the sampled loop under
the same limits — over the same window (a causal controller is one of the optimiser's candidates, up
to the 20 ms torque grid; the test would catch a solver stuck far from the optimum).
"""

import numpy as np
import pytest

from casmm.errors import ConfigError
from casmm.theory.synthesis.limits import LimitOptions, closed_loop_window, optimal_tracking, resimulate

SHORT = LimitOptions(condition=1, horizon=0.2, n_intervals=10, rk4_steps=2, weights=(1.0, 1.0, 1.0))


@pytest.fixture(scope="module")
def short():
    return optimal_tracking(SHORT)


def test_optimum_respects_the_limits_and_its_rerun(short):
    assert short.status == "optimal"
    lim = SHORT.limits.tau_lim
    assert short.torque.shape == (10, 4)
    assert np.all(np.abs(short.torque) <= lim + 1e-7)
    # the initial 0.15 m error saturates at least one joint: the limits bind
    assert np.any(np.abs(short.torque) >= lim - 1e-4)
    rerun = resimulate(short)
    for a in ("x", "y", "z"):
        # 20 ms trapezoid vs 1 ms samples of the same trajectory: same integral within the grid's error
        assert rerun[a] == pytest.approx(short.window_sq[a], rel=0.25)


def test_optimum_not_worse_than_a_closed_loop_under_the_same_limits(short):
    cl = closed_loop_window(SHORT)
    assert np.all(np.abs(cl["tau"]) <= SHORT.limits.tau_lim + 1e-9)
    rerun = resimulate(short)
    assert sum(rerun.values()) <= sum(cl["sq"].values())


@pytest.mark.parametrize("field, value", [("condition", 3), ("horizon", 4.0), ("n_intervals", 0),
                                          ("weights", (0, 0, 0)), ("hessian", "bfgs")])
def test_bad_options_raise(field, value):
    with pytest.raises(ConfigError, match=field):
        LimitOptions(**{field: value})


def test_relaxation_bound_is_below_the_optimum_and_monotone(short):
    from casmm.theory.synthesis.limits import acceleration_capacity, relaxed_lower_bound
    cap = acceleration_capacity(1, short.t, short.state, "x")
    assert np.all(np.isfinite(cap)) and np.all(cap > 0)
    lb = [relaxed_lower_bound(1, a, horizon=0.2, axis="x") for a in (1e-9, 1.0, float(cap.max()))]
    assert lb[0] > lb[1] > lb[2] >= 0
    # with a_max the capacity along the optimum, the bound holds for the optimum itself
    assert lb[2] <= resimulate(short)["x"]
    with pytest.raises(ConfigError, match="a_max"):
        relaxed_lower_bound(1, 0.0)
