"""Gain synthesis: exact gradients, bound-driven search on the known-answer toy, RK4 refusal, the CLI."""

import json
import math

import numpy as np
import pytest

from casmm.cli import main
from casmm.compiled import compile_function, compiler_available
from casmm.lyapunov import closed_loop, condition29
from casmm.control.gains import Gains
from casmm.scenario import Scenario
from casmm.synthesis import (RobotProblem, gains_to_log, pareto_front, tracking_objective, tune_bound,
                             tune_tracking)
from tests.helpers import SEED
from tests.toys import DoubleIntegrator, toy_rho

TOY = DoubleIntegrator(m=1.0, D=0.5, T=8.0)
#: two alpha candidates keep the toy searches short; (1, 2) is the best of the default grid
ALPHAS = [((1.0,) * 3, (2.0,) * 3), ((1.5,) * 3, (0.75,) * 3)]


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


def test_problem_backend_is_validated():
    with pytest.raises(ValueError, match="backend"):
        RobotProblem(backend="gpu")


def test_bound_driven_on_the_toy_satisfies_29_and_the_bound_holds_in_simulation():
    toy = DoubleIntegrator(m=1.0, D=0.5, T=14.0)      # long enough to pass the certificate's transient (~10 s)
    res = tune_bound(toy, "analytic", max_peak_torque=500.0, seed=SEED, alpha_grid=ALPHAS)
    assert res.status == "certified"
    g = res.gains
    rho = toy_rho(g, toy.m)
    assert condition29(g, rho)["satisfied"]
    cert = toy.certify(g, "analytic")
    assert cert.valid and cert.eps3 == pytest.approx(res.objective, rel=1e-12)
    ev = toy.evaluate(g)
    assert not ev["refused"] and ev["peak_tau"] <= 500.0
    t, err = ev["t"], ev["u_err"]
    bound = cert.eps1 * np.exp(-cert.eps2 * t) + cert.eps3
    t_tr = math.log(cert.eps1 / cert.eps3) / cert.eps2
    assert np.all(err[t >= t_tr] <= cert.eps3 * (1 + 1e-9) + cert.eps1 * np.exp(-cert.eps2 * t[t >= t_tr]))
    assert np.all(err <= bound)                # (28) holds at every t, not only after the transient
    assert err[t >= t_tr].max() > 0            # and the check is not vacuous


def test_sdp_synthesis_is_at_least_as_good_as_analytic_on_the_toy():
    a = tune_bound(TOY, "analytic", max_peak_torque=500.0, seed=SEED, alpha_grid=ALPHAS)
    s = tune_bound(TOY, "sdp", max_peak_torque=500.0, seed=SEED, alpha_grid=ALPHAS)
    assert a.status == s.status == "certified"
    assert s.objective <= a.objective * (1 + 1e-9)


def test_budget_too_small_is_reported_infeasible():
    res = tune_bound(TOY, "analytic", max_peak_torque=1.0, seed=SEED, alpha_grid=ALPHAS)
    assert res.status.startswith("infeasible") and "budget" in res.status
    assert math.isinf(res.objective)


def test_rk4_stiffness_is_refused_not_returned():
    stiff = Gains(k=(1e6, 1e6, 1e6), alpha1=(1, 1, 1), alpha2=(2, 2, 2), K_lambda=(1,))
    ev = TOY.evaluate(stiff)
    assert "RK4 unstable" in ev["refused"]
    pb = RobotProblem(scenarios=[Scenario.paper(1)])
    ev = pb.evaluate(Gains(k=(2e4, 2e4, 2e4), alpha1=(1, 1, 1), alpha2=(2, 2, 2), K_lambda=(12250,)))
    assert ev["refused"] and ("RK4" in ev["refused"] or "diverged" in ev["refused"])
    assert "peak_tau" not in ev


def test_pareto_front():
    pts = [{"effort": 1, "eps3": 5}, {"effort": 2, "eps3": 3}, {"effort": 3, "eps3": 4}, {"effort": 4, "eps3": 1},
           {"effort": 5, "eps3": math.inf}]
    front = pareto_front(pts)
    assert [p["effort"] for p in front] == [1, 2, 4]


def test_cli_tune_writes_a_gains_file_verify_accepts(tmp_path, capsys):
    """Bound-driven on the robot: no certificate within a 250 N m budget (tau(0) alone exceeds it), said
    plainly, and the file written is a gains file that verify accepts."""
    out = tmp_path / "sub" / "tuned.json"
    assert main(["tune", "--objective", "bound", "--certificate", "analytic", "--time-limit", "0.1",
                 "--out", str(out), "--json", "--quiet", "--max-peak-torque", "250"]) == 0
    cap = capsys.readouterr()
    rep = json.loads(cap.out)
    assert rep["result"]["status"].startswith("infeasible") and "infeasible" in cap.err
    data = json.loads(out.read_text())
    assert set(data["gains"]) == {"k", "alpha1", "alpha2", "K_lambda"}
    for key in ("objective", "status", "method", "scenarios", "seed", "tool"):
        assert key in data, key
    assert Gains.from_file(out).to_dict() == data["gains"]
    assert main(["verify", "--gains", str(out), "--json", "--quiet", "--samples", "300", "--no-optimize",
                 "--certificates", "analytic"]) == 0
    assert json.loads(capsys.readouterr().out)["gains"] == data["gains"]


def test_cli_tune_errors(tmp_path, capsys):
    assert main(["tune", "--objective", "speed", "--out", str(tmp_path / "g.json")]) == 2
    assert "--objective" in capsys.readouterr().err
    assert main(["tune", "--certificate", "lmi", "--out", str(tmp_path / "g.json")]) == 2
    assert "unknown certificate" in capsys.readouterr().err
    assert main(["tune", "--out", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err
    assert main(["tune", "--out", "/proc/casmm/g.json"]) == 2
    assert "not writable" in capsys.readouterr().err
    assert main(["tune", "--span", "0.5", "--out", str(tmp_path / "g.json")]) == 2
    assert "--span" in capsys.readouterr().err


def test_tracking_search_stays_inside_its_span():
    """span = 2: every gain the SLSQP search returns is within a factor 2 of the start (bounds in log-gains)."""
    pb = RobotProblem(scenarios=[Scenario.paper(1)])
    res = tune_tracking(pb, time_limit=1e9, max_iter=1, baseline=False, span=2.0)["gradient"]
    start, got = gains_to_log(Gains.paper()), gains_to_log(res.gains)
    assert np.all(np.abs(got - start) <= math.log(2.0) + 1e-9)
    assert res.provenance["span"] == 2.0 and res.provenance["objective_backend"] == pb.backend
