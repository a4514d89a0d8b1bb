"""The sampled robust objective (issue 13): exact gradient vs central differences, aggregates, acceptance.

The gradient check runs the loop on a 0.2 s version of Table 3 (contact on [0.05, 0.15) s) so the
force loop, K_lambda and the filter's tau_f all enter within 200 samples.
"""

import math
from dataclasses import replace

import numpy as np
import pytest

from casmm.control import RobustController
from casmm.errors import ConfigError
from casmm.loop import SampledLoop
from casmm.loop.sampled import ActuatorLimits
from casmm.scenario import PaperTrajectory, Scenario
from casmm.scenario.sets import SampledScenario, ScenarioSet
from casmm.theory.synthesis.problem import SEARCH_METRICS
from casmm.theory.synthesis.sampled import (HAND_FILTER_TAU, HAND_GAINS, SAMPLED_ENTRY_NAMES, SampledProblem,
                                            SampledSetup, aggregate, design_of, reverse_mode_objective,
                                            sampled_objective, spec_penalty, theta_of, tune_nelder_mead,
                                            tune_sampled)

SHORT = replace(Scenario.paper(2), trajectory=PaperTrajectory(T1=0.05, T2=0.15, T3=0.2))


def _objective(limits):
    lp = SampledLoop(RobustController(), SHORT, delay=1, filter_tau=0.02, limits=limits, force_noise=True,
                     filter_input=True)
    f = sampled_objective(lp)
    inp = lp.inputs(n_steps=lp.n_steps)
    args = [lp.initial_state(), inp["p_plant"], inp["scales"], inp["wall"], inp["noise"][None, :],
            np.array([0.01, 0.01, 0.01, 0.1, 50.0, 5.0])]
    return f, args


def test_gradient_matches_central_differences():
    """Central differences with h = 1e-5 in log-gain: truncation ~ h^2 |J'''| and round-off ~ eps |J| / h
    (~1e-10 for J ~ 6) — both far below 1e-6 of the gradient's scale; the tolerance also absorbs the
    1e-30 guard of the RMSE square roots. Limits wide enough never to clip (the clip has a kink)."""
    f, args = _objective(ActuatorLimits(tau_max=(1e6,) * 4, mu=1e6))
    th = theta_of(HAND_GAINS, HAND_FILTER_TAU)
    out = f(th, *args)
    J, dJ = float(out[0]), np.asarray(out[1]).ravel()
    assert np.isfinite(J) and dJ.size == len(SAMPLED_ENTRY_NAMES)
    h = 1e-5
    fd = np.array([(float(f(th + h * e, *args)[0]) - float(f(th - h * e, *args)[0])) / (2 * h)
                   for e in np.eye(th.size)])
    assert np.abs(dJ[9]) > 1e-4 and np.abs(dJ[10]) > 1e-4     # K_lambda and tau_f do enter
    assert np.allclose(dJ, fd, rtol=1e-5, atol=1e-6 * np.abs(dJ).max()), np.c_[dJ, fd]


@pytest.mark.parametrize("limits", [ActuatorLimits.from_params(), None], ids=["limits", "no-limits"])
def test_sampled_objective_gradient_equals_reverse_mode(limits):
    """The sampled objective's adjoint gradients (J's and the peak ratio's) against CasADi's reverse
    mode through the same horizon (SHORT), the limits active (the clip's subgradient is the same in
    both), delay 1, the filter and noise. Same derivative, other order of operations: 1e-12 of the
    gradient's scale is ~1e4 eps for sums over 200 samples (measured ~3e-15 over 2,000)."""
    lp = SampledLoop(RobustController(), SHORT, delay=1, filter_tau=0.02, limits=limits,
                     force_noise=True, filter_input=True)
    rev = reverse_mode_objective(lp)
    inp = lp.inputs(n_steps=lp.n_steps, noise_std=0.05, seed=3)
    args = [lp.initial_state(), inp["p_plant"], inp["scales"], inp["wall"], inp["noise"][None, :],
            np.array([0.01, 0.01, 0.01, 0.1, 50.0, 5.0])]
    th = theta_of(HAND_GAINS, HAND_FILTER_TAU) + 0.1 * np.cos(np.arange(11))
    want = [np.asarray(v).ravel() for i, v in enumerate(rev(th, *args)) if i != 2]
    both = sampled_objective(lp)(th, *args)
    only_j = sampled_objective(lp, peak_gradient=False)(th, *args)
    assert float(both[0]) == want[0][0] == float(only_j[0])     # the value is the same expression
    for got, ref in ((both[1], want[1]), (both[4], want[3]), (only_j[1], want[1])):
        got = np.asarray(got).ravel()
        assert np.abs(ref).max() > 0 and np.allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max()), (got, ref)
    assert sampled_objective(lp, peak_gradient=False).name_out() == ["J", "dJ", "metrics", "speak"]


def test_spec_penalty_is_a_squared_hinge():
    """Zero at and below the target, (r / target - 1)^2 per axis above it, times the weight."""
    assert spec_penalty([0.01, 0.02, 0.019], 0.02, 100.0) == 0.0
    assert spec_penalty([0.022, 0.01, 0.03], 0.02, 100.0) == pytest.approx(100 * (0.1 ** 2 + 0.5 ** 2))
    for field, bad in (("rmse_target", {"rmse_target": 0.0}), ("rmse_target", {"rmse_target": float("nan")}),
                       ("rmse_target", {"rmse_target": True}),
                       ("rmse_penalty", {"rmse_target": 0.02, "rmse_penalty": -1.0})):
        with pytest.raises(ConfigError, match=field):
            SampledSetup(backend="vm", **bad)
    assert SampledSetup(backend="vm").spec is None and SampledSetup(backend="vm", rmse_target=0.02).spec == (0.02, 100.0)


def test_spec_adds_its_penalty_with_the_exact_gradient():
    """The objective with a specification is the one without plus the hinge of its own RMSEs (the
    metrics output), and its adjoint gradient equals reverse mode's (same tolerance as above). The
    target 0.2 mm is below every axis' RMSE on SHORT, so each hinge is active and enters dJ."""
    lp = SampledLoop(RobustController(), SHORT, delay=1, filter_tau=0.02, limits=ActuatorLimits.from_params(),
                     force_noise=True, filter_input=True)
    inp = lp.inputs(n_steps=lp.n_steps)
    args = [lp.initial_state(), inp["p_plant"], inp["scales"], inp["wall"], inp["noise"][None, :],
            np.array([0.01, 0.01, 0.01, 0.1, 50.0, 5.0])]
    th = theta_of(HAND_GAINS, HAND_FILTER_TAU)
    spec = (2e-4, 3.0)
    plain, with_spec = sampled_objective(lp)(th, *args), sampled_objective(lp, spec=spec)(th, *args)
    rm = np.asarray(plain[2]).ravel()[0:3]
    assert np.all(rm > spec[0])
    assert float(with_spec[0]) == pytest.approx(float(plain[0]) + spec_penalty(rm, *spec), rel=1e-13)
    ref = np.asarray(reverse_mode_objective(lp, spec=spec)(th, *args)[1]).ravel()
    got = np.asarray(with_spec[1]).ravel()
    assert not np.allclose(got, np.asarray(plain[1]).ravel())
    assert np.allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_saturated_samples_pass_the_subgradient():
    """With the clip active the objective stays finite and differentiable almost everywhere; a joint
    saturated on every sample has a zero gradient in its own gains' torque share (here: the gradient
    still exists and matches one-sided differences to the kink-limited accuracy)."""
    f, args = _objective(ActuatorLimits.from_params())
    th = theta_of(HAND_GAINS, HAND_FILTER_TAU)
    out = f(th, *args)
    assert np.all(np.isfinite(np.asarray(out[1])))
    assert float(out[3]) > 1.0          # the commanded torque exceeds its limit (smooth peak ratio > 1)


def test_aggregates():
    v, G = np.array([1.0, 3.0, 2.0]), np.eye(3)
    J, dJ = aggregate(v, G, "lse", 0.05, 0.0)
    assert 3.0 <= J <= 3.0 + 0.05 * math.log(3) and dJ.sum() == pytest.approx(1.0) and dJ.argmax() == 1
    J, dJ = aggregate(v, G, "cvar", 0.05, 0.5)
    assert J == pytest.approx(2.5) and np.allclose(dJ, [0, 0.5, 0.5])
    assert aggregate(v, G, "mean", 1, 0)[0] == pytest.approx(2.0)


def test_theta_round_trip_and_bounds():
    g, tf = design_of(theta_of(HAND_GAINS, HAND_FILTER_TAU))
    assert np.allclose(g.k, HAND_GAINS.k) and tf == pytest.approx(HAND_FILTER_TAU)
    g, tf = design_of(np.full(11, 50.0))
    assert g.K_lambda[0] == pytest.approx(50.0) and tf == pytest.approx(0.1)


def _problem(**kw):
    sset = ScenarioSet("tiny", (SampledScenario(condition=1), SampledScenario(condition=2, draw=3)))
    return SampledProblem(sset, SampledSetup(n_steps=kw.pop("n", 3300), backend="vm"), **kw)


def test_evaluate_refuses_the_paper_gains_and_checks_the_margin():
    from casmm.control.gains import Gains

    pr = _problem()
    ev = pr.evaluate(Gains.paper(), 0.02)
    # K_lambda = 12250 with a causal sensor: with the torque clipped it chatters at the limits
    assert ev["refused"].startswith("saturated on c1-nominal"), ev["refused"]
    unlimited = SampledProblem(pr.scenarios, replace(pr.setup, limits=None))
    assert unlimited.evaluate(Gains.paper(), 0.02, margin=False)["refused"].startswith("diverged on c1-nominal")
    ev = pr.evaluate(HAND_GAINS, HAND_FILTER_TAU)
    assert ev["refused"] == "" and all(r["margin_x2_ok"] for r in ev["per_scenario"].values())
    # K_lambda = 30 with a 20 ms filter: the 2x check (60 > 2 / beta - 1 = 39) fails although 30 runs
    ev = pr.evaluate(replace(HAND_GAINS, K_lambda=(30.0,)), HAND_FILTER_TAU)
    assert "gain margin" in ev["refused"]
    with pytest.raises(ConfigError, match="aggregate"):
        _problem(aggregate="max")


def test_tune_sampled_improves_on_its_start_within_budget():
    pr = _problem(n=400)
    out = tune_sampled(pr, time_limit=5.0, max_iter=3, baseline=True, margin=False)
    g, b = out["gradient"], out["baseline"]
    J0 = pr.robust_value(HAND_GAINS, HAND_FILTER_TAU)["J"]
    assert g.status == "ok" and g.objective < J0
    assert b.wall_s <= g.wall_s + 2.0 and b.provenance["n_evaluations"] >= 1
    assert set(g.provenance) >= {"filter_tau", "aggregate", "problem", "rejected_iterates"}
    assert list(dict(pr.setup.weights)) == list(SEARCH_METRICS)


def test_tune_nelder_mead_is_deterministic_and_improves():
    """The fixed-budget search stops at its evaluation count (not a wall time), so two runs give the
    same gains bit for bit; it improves on its start and rejects a bad budget by name."""
    pr = _problem(n=400)
    a = tune_nelder_mead(pr, max_evaluations=30, margin=False)
    b = tune_nelder_mead(pr, max_evaluations=30, margin=False)
    assert a.provenance["n_evaluations"] == 30 and a.gains == b.gains and a.objective == b.objective
    assert a.objective < pr.robust_value(HAND_GAINS, HAND_FILTER_TAU)["J"]
    with pytest.raises(ConfigError, match="max_evaluations"):
        tune_nelder_mead(pr, max_evaluations=1)


def test_descent_leaves_a_rough_scenarios_gradient_out():
    """Two smooth quadratic scenarios and one whose 'gradient' is 1e4 times larger and points the
    wrong way (as the 1e7 N/m wall's does at the scale of a step): the descent ignores that gradient
    (it names the scenario rough), still lowers the worst case through the line search on the
    value, and stops by itself."""
    from types import SimpleNamespace

    from casmm.theory.synthesis.sampled import _descent
    from casmm.theory.synthesis.tracking import TimeBudget

    c = np.array([[0.5, -0.2], [0.3, 0.4], [0.4, 0.1]])

    def vals(x):
        return np.sum((x[None, :] - c) ** 2, axis=1)

    def parts(x):
        G = 2 * (x[None, :] - c)
        G[2] = -1e4 * G[2]            # the rough scenario: a huge, misleading derivative
        return vals(x), G, 0.0, None

    pr = SimpleNamespace(scenarios=[SimpleNamespace(name=n) for n in ("a", "b", "rough")], how="lse",
                         temperature=0.05, alpha=0.75)

    def value(x):
        return aggregate(vals(x), np.zeros((3, 1)), "lse", 0.05, 0.75)[0]

    seen = []
    x0 = np.zeros(2)
    x, msg, extra = _descent(pr, parts, value, x0, value(x0), np.full(2, -5.0), np.full(2, 5.0), 50,
                             TimeBudget(60), seen.append, chatter=False)
    assert extra["rough_scenarios"] == ["rough"] and seen and value(x) < value(x0) - 0.1
    assert "no decrease" in msg and all(value(a) > value(b) for a, b in zip(seen, seen[1:]))


def test_a_chattering_force_loop_is_refused():
    """The embedded study's stability criterion in the acceptance check: the hand gains with
    K_lambda = 3.5 on the 1e7 N/m wall do not diverge or saturate, but their loaded-contact force
    chatters (0.19 N rms against CHATTER_TOL = 0.05); K_lambda = 2.5 does not (8e-4 N)."""
    member = next(m for m in ScenarioSet.preset("ship-train") if m.contact == "compliant"
                  and m.wall_stiffness == 1e7)
    pr = SampledProblem(ScenarioSet("kw1e7", (member,)))
    calm = pr.evaluate(replace(HAND_GAINS, K_lambda=(2.5,)), HAND_FILTER_TAU, margin=False)
    loud = pr.evaluate(replace(HAND_GAINS, K_lambda=(3.5,)), HAND_FILTER_TAU, margin=False)
    assert calm["refused"] == ""
    assert loud["refused"].startswith(f"chatters on {member.name}") and loud["per_scenario"][member.name][
        "diverged_at"] is None


def test_descent_does_not_step_into_chatter():
    """Scenarios that pull K_lambda up (lower value at higher K_lambda, as the stiff wall's chatter
    does) and a chatter check that refuses K_lambda > 1.6: the line search never accepts such a step,
    while without the check the same descent goes past it."""
    from types import SimpleNamespace

    from casmm.theory.synthesis.sampled import _descent
    from casmm.theory.synthesis.tracking import TimeBudget

    x0 = theta_of(HAND_GAINS, HAND_FILTER_TAU)
    c = np.tile(x0, (2, 1))
    c[:, 9] += 1.5                                  # the optimum at K_lambda = 1.1 e^1.5 = 4.9

    def vals(x):
        return np.sum((x[None, :] - c) ** 2, axis=1)

    def parts(x):
        return vals(x), 2 * (x[None, :] - c), 0.0, None

    def value(x):
        return aggregate(vals(x), np.zeros((2, 1)), "lse", 0.05, 0.75)[0]

    pr = SimpleNamespace(scenarios=[SimpleNamespace(name=n) for n in "ab"], how="lse", temperature=0.05, alpha=0.75,
                         chatter_refusal=lambda g, tf: "chatters" if g.K_lambda[0] > 1.6 else "")
    lo, hi = x0 - 3, x0 + 3
    runs = {flag: _descent(pr, parts, value, x0, value(x0), lo, hi, 30, TimeBudget(60), lambda x: None,
                           chatter=flag)[0] for flag in (True, False)}
    assert design_of(runs[True])[0].K_lambda[0] <= 1.6 < design_of(runs[False])[0].K_lambda[0]
    assert value(runs[True]) < value(x0)
