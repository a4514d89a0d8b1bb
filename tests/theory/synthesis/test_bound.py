"""Bound-driven synthesis on the known-answer toy, the Pareto front, and ``casmm tune`` (bound objective, errors)."""

import json
import math

import numpy as np
import pytest

from casmm.cli import main
from casmm.control.gains import Gains
from casmm.theory import condition29, pareto_front, tune_bound
from casmm.theory.synthesis.bound import default_alpha_grid
from tests.helpers import SEED
from tests.theory.toys import DoubleIntegrator, toy_rho

TOY = DoubleIntegrator(m=1.0, D=0.5, T=8.0)
#: two alpha candidates keep the toy searches short; (1, 2) is the best of the default grid
ALPHAS = [((1.0,) * 3, (2.0,) * 3), ((1.5,) * 3, (0.75,) * 3)]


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
                 "--out", str(out), "--json", "--quiet", "--max-peak-torque", "250", "--write-infeasible"]) == 4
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
    assert "invalid choice: 'lmi'" in capsys.readouterr().err
    assert main(["tune", "--out", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err
    assert main(["tune", "--out", "/proc/casmm/g.json"]) == 2
    assert "not writable" in capsys.readouterr().err
    assert main(["tune", "--span", "0.5", "--out", str(tmp_path / "g.json")]) == 2
    assert "--span" in capsys.readouterr().err


def test_default_alpha_grid_is_seeded():
    a = default_alpha_grid(3, np.random.default_rng(SEED))
    b = default_alpha_grid(3, np.random.default_rng(SEED))
    assert a == b and len(a) == 9 + 3
    assert all(0.6 <= x <= 5 for a1, a2 in a[9:] for x in a1 + a2)


def test_unknown_certificate_is_refused_before_any_work():
    with pytest.raises(ValueError, match="expected one of"):
        tune_bound(TOY, "lmi")
