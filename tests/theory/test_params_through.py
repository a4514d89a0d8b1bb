"""A user's own robot reaches every theory entry: no silent paper robot (issue "silently the paper's robot").

``MY`` has longer links and a heavier platform than the paper's robot, on a 0.3 s version of Table 3
(contact on [0.1, 0.2) s). Each entry given ``params=MY`` must give the numbers of a direct
simulation of ``MY`` — not those of the paper's robot, which every one of them used to return.
"""

from dataclasses import replace

import numpy as np
import pytest

from casmm.control import RobustController
from casmm.control.gains import Gains
from casmm.errors import ConfigError
from casmm.loop import ClosedLoop, SampledLoop
from casmm.loop.sampled import ActuatorLimits
from casmm.params import RobotParams
from casmm.scenario import PaperTrajectory, Scenario
from casmm.scenario.sets import SampledScenario, ScenarioSet
from casmm.theory import (ConfigurationRegion, bound_curves_sampled, closed_loop, initial_z, reference_run,
                          run_for_region, trajectory_check, verify)
from casmm.theory.synthesis.limits import LimitOptions, closed_loop_window, limits_for_robot
from casmm.theory.synthesis.problem import SEARCH_METRICS, RobotProblem
from casmm.theory.synthesis.sampled import HAND_FILTER_TAU, HAND_GAINS, SampledProblem, SampledSetup, theta_of
from casmm.theory.verify import METRICS

MY = RobotParams.paper().replace(m_p=1.3 * 10.57, l_1=1.2 * 0.365, l_2=1.2 * 0.2025)
SHORT = replace(Scenario.paper(1), trajectory=PaperTrajectory(T1=0.1, T2=0.2, T3=0.3))
G = Gains.paper()


@pytest.fixture(scope="module")
def my_run():
    """The paper gains on ``MY``, simulated directly (not through casmm.theory)."""
    return ClosedLoop(RobustController(G), SHORT, params=MY).run()


@pytest.fixture(scope="module")
def paper_run():
    return ClosedLoop(RobustController(G), SHORT).run()


def _same_metrics(a: dict, b: dict, keys) -> bool:
    return all(a[k] == b[k] for k in keys)


def test_runs_are_cached_per_robot(my_run, paper_run):
    assert closed_loop(SHORT, params=MY).params == MY and closed_loop(SHORT).params == RobotParams.paper()
    assert closed_loop(SHORT, params=MY) is closed_loop(SHORT, params=MY) is not closed_loop(SHORT)
    assert np.array_equal(reference_run(G, SHORT, params=MY).X_T, my_run.X_T)
    run, diverged = run_for_region(G, SHORT, params=MY)
    assert diverged == "" and np.array_equal(run.q, my_run.q)
    assert np.array_equal(reference_run(G, SHORT).X_T, paper_run.X_T)          # None: the paper robot, as before
    assert not np.allclose(my_run.X_T, paper_run.X_T)
    with pytest.raises(ConfigError, match="params"):
        closed_loop(SHORT, params=MY.vector())


def test_robot_problem_evaluates_its_own_robot(my_run, paper_run):
    keys = ("rmse_x", "rmse_y", "rmse_z", "rmse_f", "tec", "peak_tau")
    ev = RobotProblem(scenarios=[SHORT], params=MY, backend="vm").evaluate(G)
    want = my_run.metrics(self_motion=False)
    assert ev["refused"] == "" and _same_metrics(ev, want, keys)
    assert ev["tv"] == want["tv_tauL"] + want["tv_tauR"] + want["tv_tau1"] + want["tv_tau2"]
    paper = RobotProblem(scenarios=[SHORT], backend="vm").evaluate(G)
    assert _same_metrics(paper, paper_run.metrics(self_motion=False), keys)
    assert ev["rmse_x"] != paper["rmse_x"] and ev["peak_tau"] != paper["peak_tau"] and ev["tau0"] != paper["tau0"]
    assert set(ev) >= set(SEARCH_METRICS)


def test_robot_problem_loops_regions_and_rho_are_its_robots(my_run):
    pr = RobotProblem(scenarios=[SHORT], params=MY, backend="vm", n_samples=200)
    assert pr.loop(SHORT).params == MY and pr.describe()["params"] == MY.to_dict()
    assert "params" not in RobotProblem(scenarios=[SHORT], backend="vm").describe()
    ns = RobotProblem(scenarios=[SHORT], params=MY, backend="vm", null_space="damp")
    assert ns.loop(SHORT).params == MY
    # rho(||z0||) on the tube of MY's paper-gains run, with MY's fibers and constants
    region = ConfigurationRegion.from_result(my_run, scenario=SHORT, params=MY)
    z0n = float(np.linalg.norm(initial_z(G, SHORT, MY)))
    want = bound_curves_sampled(G, SHORT, region, [z0n], n=200, params=MY).rho(z0n)
    assert pr.rho_at_z0(G) == want


def test_region_defaults_to_the_runs_own_robot(my_run):
    a = ConfigurationRegion.from_result(my_run, scenario=SHORT)
    b = ConfigurationRegion.from_result(my_run, scenario=SHORT, params=MY)
    c = ConfigurationRegion.from_result(my_run, scenario=SHORT, params=RobotParams.paper())
    assert a.theta2_range == b.theta2_range != c.theta2_range


def test_verify_checks_its_robots_run(my_run, paper_run):
    kw = dict(certificates=("analytic",), n_samples=300, optimize=False)
    out = verify(G, SHORT, params=MY, **kw)
    assert out["simulation"] == "ok" and out["params"] == MY.to_dict()
    m = my_run.metrics()
    assert all(out["metrics"][k] == m[k] for k in METRICS)
    assert out["norm_z0"] == float(np.linalg.norm(initial_z(G, SHORT, MY)))
    want = closed_loop(SHORT, params=MY).stability(my_run, gains=G)
    assert out["rk4_stability"]["max_rk4_factor"] == want["max_rk4_factor"]
    paper = verify(G, SHORT, **kw)
    assert "params" not in paper and all(paper["metrics"][k] == paper_run.metrics()[k] for k in METRICS)
    assert out["metrics"]["rmse_x"] != paper["metrics"]["rmse_x"]


def test_trajectory_check_refuses_a_run_of_another_robot(my_run):
    region = ConfigurationRegion.from_result(my_run, scenario=SHORT, params=MY)
    z0n = float(np.linalg.norm(initial_z(G, SHORT, MY)))
    curves = bound_curves_sampled(G, SHORT, region, [z0n], n=100, params=MY)
    assert trajectory_check(my_run, G, SHORT, curves, params=MY).summary["n_samples"] == SHORT.n_steps
    with pytest.raises(ConfigError, match="another robot"):
        trajectory_check(my_run, G, SHORT, curves)


def _sampled_problem(params):
    member = SampledScenario(condition=2, draw=3)
    return SampledProblem(ScenarioSet("one", (member,)), SampledSetup(n_steps=300, backend="vm"),
                          params=params), member


def test_sampled_problem_simulates_and_scores_its_robot():
    pr, member = _sampled_problem(MY)
    assert pr.setup.limits == ActuatorLimits.from_params(MY) != ActuatorLimits.from_params()
    # the direct run: the loop of MY (controller model, initial state), a draw around MY, MY's traction
    base = replace(member, condition=1, draw=None, noise_std=0.0).scenario()
    lp = SampledLoop(RobustController(), base, delay=member.delay, filter_tau=HAND_FILTER_TAU,
                     limits=ActuatorLimits.from_params(MY), force_noise=True, filter_input=True, params=MY)
    scales = (member.scenario().disturbance.ext_scale, member.scenario().disturbance.unc_scale)
    want = lp.run(gains=HAND_GAINS, n_steps=300, scales=scales, params_plant=member.plant_params(nominal=MY),
                  seed=member.draw, filter_tau=HAND_FILTER_TAU, check=False)
    got = pr.simulate(member, HAND_GAINS, HAND_FILTER_TAU)
    assert all(np.array_equal(got.data[k], want.data[k], equal_nan=True) for k in want.data)
    ev = pr.evaluate(HAND_GAINS, HAND_FILTER_TAU, margin=False)
    m = want.metrics()
    assert all(ev[k] == m[k] for k in ("rmse_x", "rmse_y", "rmse_z", "rmse_f", "tec", "peak_tau"))
    # the objective's Function runs the same loop: its (unsmoothed) RMSEs are the run's
    out = pr.function(member, False)(theta_of(HAND_GAINS, HAND_FILTER_TAU), *pr._args(member),
                                     np.ones(len(SEARCH_METRICS)))
    rm = np.asarray(out[1]).ravel()[:3]
    assert np.allclose(rm, [m["rmse_x"], m["rmse_y"], m["rmse_z"]], rtol=1e-12, atol=0)
    assert pr.describe()["params"] == MY.to_dict()
    paper, _ = _sampled_problem(None)
    assert paper.setup.limits == ActuatorLimits.from_params() and "params" not in paper.describe()
    assert paper.evaluate(HAND_GAINS, HAND_FILTER_TAU, margin=False)["rmse_x"] != ev["rmse_x"]


def test_limits_are_rederived_only_when_derived_from_the_paper_robot():
    paper = ActuatorLimits.from_params(tau_max=(2.0, 2.0, 8.0, 8.0), mu=0.8)
    assert limits_for_robot(paper, MY) == ActuatorLimits.from_params(MY, tau_max=(2.0, 2.0, 8.0, 8.0), mu=0.8)
    by_hand = ActuatorLimits(normal_load=30.0)
    assert limits_for_robot(by_hand, MY) is by_hand and limits_for_robot(paper, None) is paper
    assert limits_for_robot(None, MY) is None
    assert LimitOptions(params=MY).limits == ActuatorLimits.from_params(MY)
    assert LimitOptions().limits == ActuatorLimits.from_params()


def test_closed_loop_window_runs_its_robot():
    opts = LimitOptions(condition=1, horizon=0.05, params=MY)
    got = closed_loop_window(opts)
    lp = SampledLoop(RobustController(), Scenario.paper(1), plant="joint", delay=1, filter_tau=HAND_FILTER_TAU,
                     limits=ActuatorLimits.from_params(MY), params=MY)
    want = lp.run(gains=HAND_GAINS, n_steps=50)
    assert np.array_equal(got["tau"], want.data["tau"])
    assert not np.array_equal(closed_loop_window(replace(opts, params=None))["tau"], got["tau"])


def test_optimal_tracking_and_its_bounds_take_the_robot():
    from casmm.loop.plant import make_plant
    from casmm.theory.synthesis.limits import optimal_tracking, relaxed_lower_bound, resimulate

    opts = LimitOptions(condition=1, horizon=0.05, n_intervals=5, rk4_steps=1, max_iter=20, params=MY)
    res = optimal_tracking(opts)
    sc = Scenario.paper(1)
    x0 = make_plant("joint", sc.surface).initial_state(sc.initial.q0, np.asarray(sc.initial.nu0), MY.vector())
    assert np.allclose(res.state[0], x0, rtol=0, atol=1e-9)
    assert np.isfinite(list(resimulate(res, dt=0.01).values())).all()
    # the initial tip of MY is 0.12 m higher: another gap to the reference
    assert relaxed_lower_bound(1, 1.0, horizon=0.2, params=MY) != relaxed_lower_bound(1, 1.0, horizon=0.2)


def test_sampled_data_analysis_takes_the_robot(my_run):
    from casmm.theory.sampled_data import path_inertias, tau_noise_gain

    path = path_inertias(SHORT, every=50, params=MY)
    assert np.array_equal(path["q"], my_run.q[::50])
    assert not np.allclose(path["M"], path_inertias(SHORT, every=50)["M"])
    q = my_run.q[150]
    assert tau_noise_gain(G, q, SHORT, MY) != tau_noise_gain(G, q, SHORT)
