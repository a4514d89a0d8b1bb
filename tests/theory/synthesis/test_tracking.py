"""The tracking search: exact gradients against finite differences, compiled = VM, the span, the budget."""

import math

import numpy as np
import pytest

from casmm.compiled import compile_function, compiler_available
from casmm.control.gains import Gains
from casmm.scenario import Scenario
from casmm.theory import RobotProblem, closed_loop, gains_to_log, tracking_objective, tune_tracking
from casmm.theory.synthesis.tracking import TimeBudget, gain_entry_names


def test_gradient_of_the_simulated_objective_against_finite_differences():
    loop = closed_loop(Scenario.paper(2))
    J = tracking_objective(loop, n_steps=300)
    th = gains_to_log(Gains.paper())
    out = J(th)
    grad = np.asarray(out[1]).ravel()
    sgrad = np.asarray(out[3]).ravel()
    h = 1e-5                                   # central differences in log-gains: error ~ h^2 |J'''| << 1e-6
    for i in (0, 2, 4, 7, 8):
        e = np.zeros(10)
        e[i] = h
        fd = (float(J(th + e)[0]) - float(J(th - e)[0])) / (2 * h)
        sfd = (float(J(th + e)[2]) - float(J(th - e)[2])) / (2 * h)
        assert grad[i] == pytest.approx(fd, rel=1e-5, abs=1e-9 * abs(float(out[0])))
        assert sgrad[i] == pytest.approx(sfd, rel=1e-5, abs=1e-6)


@pytest.mark.skipif(not compiler_available(), reason="needs a C compiler")
def test_compiled_objective_and_gradient_equal_the_vm():
    """The search's compiled objective is the same expression: generated C reproduces the VM's
    value and reverse-mode gradient to round-off (same operations, possibly reordered by gcc)."""
    J = tracking_objective(closed_loop(Scenario.paper(1)), n_steps=200)
    Jc = compile_function(J, with_derivatives=False)
    th = gains_to_log(Gains.paper()) + 0.1
    vm, c = J(th), Jc(th)
    for a, b in zip(vm, c):
        a, b = np.asarray(a), np.asarray(b)
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12 * np.abs(a).max())


def test_tracking_search_stays_inside_its_span_and_stops_on_its_budget():
    """span = 2: every gain the SLSQP search returns is within a factor 2 of the start (bounds in log-gains).
    time_limit = 0: the budget is spent at the first iteration, which is recorded, and the search ends there
    (without the budget, max_iter = 30 would allow more)."""
    pb = RobotProblem(scenarios=[Scenario.paper(1)])
    res = tune_tracking(pb, time_limit=0.0, max_iter=30, baseline=False, span=2.0)["gradient"]
    start, got = gains_to_log(Gains.paper()), gains_to_log(res.gains)
    assert np.all(np.abs(got - start) <= math.log(2.0) + 1e-9)
    assert res.provenance["span"] == 2.0 and res.provenance["objective_backend"] == pb.backend
    assert len(res.history) == 1


def test_gain_entry_names_are_the_controller_layout():
    from casmm.control import RobustController

    assert tuple(gain_entry_names()) == RobustController().gain_names
    assert gain_entry_names()[-1] == "K_lambda[0]"


def test_time_budget():
    assert not TimeBudget(1e9).spent()
    b = TimeBudget(-1.0)                      # already spent: elapsed() >= 0 > -1
    assert b.spent() and b.elapsed() >= 0.0


def test_each_result_is_handed_over_as_it_exists_and_the_baseline_resumes_alone():
    """A kill during the Nelder-Mead baseline must not lose the gradient run (issue 11): on_result sees
    "gradient" before the baseline starts, and gradient_wall_s runs the baseline only."""
    pb = RobotProblem(scenarios=[Scenario.paper(1)])
    seen = []
    out = tune_tracking(pb, time_limit=0.0, max_iter=1, baseline=True, span=2.0,
                        on_result=lambda name, res: seen.append((name, res)))
    assert [n for n, _ in seen] == ["gradient", "baseline"] and seen[0][1] is out["gradient"]
    seen.clear()
    resumed = tune_tracking(pb, time_limit=0.0, max_iter=1, span=2.0, gradient_wall_s=0.0,
                            on_result=lambda name, res: seen.append(name))
    assert list(resumed) == ["baseline"] and seen == ["baseline"]
    with pytest.raises(ValueError, match="gradient_wall_s"):
        tune_tracking(pb, baseline=False, gradient_wall_s=1.0)
