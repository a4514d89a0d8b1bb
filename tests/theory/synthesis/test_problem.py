"""The robot synthesis problem: backend validation, RK4 refusal, the log-gain maps."""

import numpy as np
import pytest

from casmm.control.gains import Gains
from casmm.scenario import Scenario
from casmm.theory import RobotProblem, gains_from_log, gains_from_vector, gains_to_log
from tests.theory.toys import DoubleIntegrator

TOY = DoubleIntegrator(m=1.0, D=0.5, T=8.0)


def test_problem_backend_is_validated():
    with pytest.raises(ValueError, match="backend"):
        RobotProblem(backend="gpu")


def test_rk4_stiffness_is_refused_not_returned():
    stiff = Gains(k=(1e6, 1e6, 1e6), alpha1=(1, 1, 1), alpha2=(2, 2, 2), K_lambda=(1,))
    ev = TOY.evaluate(stiff)
    assert "RK4 unstable" in ev["refused"]
    pb = RobotProblem(scenarios=[Scenario.paper(1)])
    ev = pb.evaluate(Gains(k=(2e4, 2e4, 2e4), alpha1=(1, 1, 1), alpha2=(2, 2, 2), K_lambda=(12250,)))
    assert ev["refused"] and ("RK4" in ev["refused"] or "diverged" in ev["refused"])
    assert "peak_tau" not in ev


def test_log_gain_maps_round_trip_and_clip():
    g = Gains(k=(1, 2, 3), alpha1=(4, 5, 6), alpha2=(7, 8, 9), K_lambda=(10,))
    assert gains_from_vector(np.arange(1.0, 11.0)) == g
    assert np.array_equal(gains_to_log(g), np.log(np.arange(1.0, 11.0)))
    back = gains_from_log(gains_to_log(g))
    # exp(log(x)) is x to round-off (one ulp of a number <= 10)
    assert np.allclose(gains_to_log(back), gains_to_log(g), rtol=0, atol=1e-15)
    # the search's bounds: gains in [1e-3, 1e7]
    assert gains_from_log(np.full(10, 100.0)).k == pytest.approx((1e7,) * 3, rel=1e-15)   # exp(log 1e7)
    with pytest.raises(ValueError, match="10 entries"):
        gains_from_vector(np.ones(9))
