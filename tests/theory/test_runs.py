"""The runs the theory uses: one cached closed loop per scenario, and the paper's run when gains diverge."""

import pytest

from casmm.control.gains import Gains
from casmm.errors import DivergenceError
from casmm.loop import SimOptions
from casmm.params import RobotParams
from casmm.scenario import Scenario
from casmm.theory import closed_loop, run_for_region
from casmm.theory import runs


def test_closed_loop_is_built_once_per_scenario_and_options():
    sc = Scenario.paper(1)
    assert closed_loop(sc) is closed_loop(sc, SimOptions())
    assert closed_loop(sc, SimOptions(substeps=2)) is not closed_loop(sc)


def test_run_for_region_falls_back_to_the_paper_gains(monkeypatch):
    stiff = Gains(k=(1e6, 1e6, 1e6))

    def fake_run(gains, scenario, options=None, backend="vm", params=None):
        if gains == stiff:
            raise DivergenceError("simulation diverged at t = 0.1 s\nmore detail")
        return ("run of", gains, params)

    monkeypatch.setattr(runs, "reference_run", fake_run)
    sc = Scenario.paper(1)
    assert run_for_region(Gains.paper(), sc) == (("run of", Gains.paper(), None), "")
    run, why = run_for_region(stiff, sc)
    assert run == ("run of", Gains.paper(), None) and why == "simulation diverged at t = 0.1 s"
    # the fallback is the paper gains' run of the same robot, not of the paper's robot
    my = RobotParams.paper().replace(l_1=0.4)
    assert run_for_region(stiff, sc, params=my)[0] == ("run of", Gains.paper(), my)


def test_divergence_is_a_floating_point_error():
    # the fallback catches FloatingPointError: the loop's DivergenceError must be one
    assert issubclass(DivergenceError, FloatingPointError)
    with pytest.raises(FloatingPointError):
        raise DivergenceError("x")
