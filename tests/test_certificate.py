"""Certificates: known answers on the toy, the paper's structure (P = I), sampled decrease checks, the robot."""

import json
from dataclasses import replace

import numpy as np
import pytest

from casmm.certificate import (Certificate, certificate_linear_exact, decrease_check, sdp_decrease_lmi, verify,
                               _phi)
from casmm.cli import main
from casmm.lyapunov import ConfigurationRegion, ErrorSystem, condition29, reference_run, sigma
from casmm.control.gains import Gains
from casmm.scenario import Scenario
from tests.helpers import SEED
from tests.toys import DoubleIntegrator, toy_rho

TOY = DoubleIntegrator(m=1.0, D=0.5)
#: alpha = (1, 1, 1), (2, 2, 2): toy rho = ||(1, -6, 3)|| = sqrt(46); k >= 2 * 46 / 0.5 = 184
TOY_GAINS = Gains(k=(200, 200, 200), alpha1=(1, 1, 1), alpha2=(2, 2, 2), K_lambda=(1,))


@pytest.mark.parametrize("seed", range(6))
def test_P_identity_is_feasible_whenever_29_holds(seed):
    """With P = I, tau1 = tau2 = 1/k_min and gamma = sigma / (2 lambda2), the SDP's decrease LMI holds
    exactly when (29) does: the paper's proof is the SDP's certificate with these multipliers."""
    rng = np.random.default_rng(SEED + seed)
    a1, a2 = rng.uniform(0.6, 4, 3), rng.uniform(0.6, 4, 3)
    rho = rng.uniform(0.1, 50)
    m_hi = rng.uniform(0.5, 30)
    lam2 = 0.5 * max(1, m_hi)
    probe = Gains(k=(1, 1, 1), alpha1=tuple(a1), alpha2=tuple(a2), K_lambda=(1,))
    from casmm.lyapunov import k_required_29

    k = k_required_29(a1, a2, rho) * rng.uniform(1.0, 3.0, 3)
    g = replace(probe, k=tuple(k))
    assert condition29(g, rho)["satisfied"]
    sg = sigma(g)
    Phi = sdp_decrease_lmi(np.eye(6), g, rho, m_hi, sg / (2 * lam2), 1 / min(k), 1 / min(k))
    ev = np.linalg.eigvalsh(0.5 * (Phi + Phi.T))
    # exact inequality; round-off relative to the largest entry (k, rho^2 / k)
    assert ev.max() <= 1e-12 * np.abs(Phi).max()


def test_toy_analytic_and_sdp_are_valid_and_sdp_is_tighter():
    c = TOY.curves(TOY_GAINS)
    assert condition29(TOY_GAINS, toy_rho(TOY_GAINS, 1.0))["satisfied"]
    an = TOY.certify(TOY_GAINS, "analytic")
    sd = TOY.certify(TOY_GAINS, "sdp")
    assert an.valid and an.domain_ok and an.radius <= an.s
    assert sd.valid and sd.domain_ok and sd.radius <= sd.s * (1 + 1e-6)
    # P = I with the analytic multipliers is feasible for the SDP, and the SDP measures ||u_d - u||
    # through xi only: never worse than the analytic bound
    assert sd.eps3 <= an.eps3 * (1 + 1e-9)
    assert c.method == "rigorous"


def test_paper_structure_sdp_refuses_when_k_below_rho():
    g = replace(TOY_GAINS, k=(5.0, 5.0, 5.0))            # rho = 6.8 > k: the r-block cannot be negative
    sd = TOY.certify(g, "sdp")
    assert not sd.valid and "k_min" in sd.reason


@pytest.mark.parametrize("name", ["analytic", "sdp"])
def test_valid_certificate_passes_a_sampled_decrease_check(name):
    cert = TOY.certify(TOY_GAINS, name)
    assert cert.valid
    chk = decrease_check(cert, TOY_GAINS, TOY.system(TOY_GAINS), n=4000, seed=SEED)
    assert chk["n_checked"] > 1000 and chk["violations"] == 0


def test_decrease_check_can_fail():
    cert = TOY.certify(TOY_GAINS, "analytic")
    fake = replace(cert, decay=cert.decay * 1e3)          # claims a decay the system does not have
    chk = decrease_check(fake, TOY_GAINS, TOY.system(TOY_GAINS), n=2000, seed=SEED)
    assert chk["violations"] > 0


def test_phi_is_the_linear_part_of_Vdot_on_the_robot():
    """z'Phi z against the exact free-motion V' (even part in the amplitude, which cancels the forcing)."""
    sc = Scenario.paper(1)
    g = Gains(k=(300, 300, 300), alpha1=(1, 1, 1), alpha2=(3, 3, 3), K_lambda=(12250,))
    run = reference_run(g, sc)
    region = ConfigurationRegion.from_result(run, scenario=sc)
    sysm = ErrorSystem(g, sc, region)
    rng = np.random.default_rng(SEED)
    P = np.diag(rng.uniform(0.5, 2, 6))
    t = rng.uniform(0, 12, 20)
    zdir = rng.standard_normal((9, 20))
    eps = 1e-4
    from casmm.certificate import _center_configs

    q, ok = _center_configs(g, sc, region, t, np.zeros((9, 20)), None)
    t, zdir, q = t[ok], zdir[:, ok], q[:, ok]
    em = sysm.em
    L = np.asarray(em.lin.map(t.size)(t[None, :], q, sysm.g, sysm.p, sysm.scales)[0]).reshape(3, t.size, 9)
    L = L.transpose(1, 0, 2)
    M0 = np.asarray(em.lin.map(t.size)(t[None, :], q, sysm.g, sysm.p, sysm.scales)[3]).reshape(3, t.size, 3)
    M0 = M0.transpose(1, 0, 2)
    quad = np.einsum("in,nij,jn->n", zdir, _phi(P, g, L, M0), zdir)
    vd = []
    for s in (eps, -eps):
        z = s * zdir
        zd, M, Md = sysm.dynamics(t, z, q)           # same q: the linear part is taken at fixed q
        xi, r = z[:6], z[6:]
        vd.append(np.einsum("in,ij,jn->n", xi, P, zd[:6]) + np.einsum("in,nij,jn->n", r, M, zd[6:])
                  + 0.5 * np.einsum("in,nij,jn->n", r, Md, r))
    even = 0.5 * (vd[0] + vd[1]) / eps ** 2
    # O(eps^2) relative truncation of the quartic remainder; 1e-3 leaves margin for |Phi| ~ 1e3
    assert np.allclose(even, quad, rtol=1e-3, atol=1e-3 * np.abs(quad).max())


@pytest.fixture(scope="module")
def paper_report():
    return verify(Gains.paper(), Scenario.paper(1), n_samples=800, optimize=False, seed=SEED,
                  linear_exact_kw={"n_t": 13})


def test_paper_gains_are_certified_by_nothing(paper_report):
    out = paper_report
    assert out["condition29_satisfied"] is False and out["k_required_29"] == "inf"
    for name, c in out["certificates"].items():
        assert c["valid"] is False and c["domain_ok"] is False, name
    assert "sigma" in out["certificates"]["analytic"]["reason"]
    assert "k_min" in out["certificates"]["sdp"]["reason"]
    assert "r-block" in out["certificates"]["linear-exact"]["reason"]


def test_verify_report_has_the_issue_keys(paper_report):
    out = paper_report
    for key in ("condition29_satisfied", "k_required_29", "lambda1", "lambda2", "Nd_bar", "rho", "certificates",
                "simulated_ratio_to_eps3", "vdot_violations"):
        assert key in out, key
    assert {"value", "method", "at_norm_z0", "where"} <= set(out["rho"])
    for c in out["certificates"].values():
        assert {"valid", "eps1", "eps2", "eps3", "domain_ok"} <= set(c)
    json.dumps(out)                                          # JSON-able


def test_linear_exact_funnel_runs_and_reports_why():
    sc = Scenario.paper(1)
    g = Gains(k=(300, 300, 300), alpha1=(1, 1, 1), alpha2=(3, 3, 3), K_lambda=(12250,))
    run = reference_run(g, sc)
    region = ConfigurationRegion.from_result(run, scenario=sc)
    from casmm.lyapunov import initial_z

    cert = certificate_linear_exact(g, sc, region, None, initial_z(g, sc), n_t=13, window=1.0, n_levels=10,
                                    n_dir=6, max_level_extensions=0)
    assert isinstance(cert, Certificate)
    assert cert.info["gamma_design"] > 0            # the linear part alone decreases on the LTV grid
    # the 0.15 m initial error puts V0 where the quadratic remainder dominates: the funnel leaves
    assert not cert.valid and "funnel" in cert.reason


def test_cli_verify_json_and_errors(tmp_path, capsys):
    assert main(["verify", "--json", "--quiet", "--samples", "300", "--no-optimize",
                 "--certificates", "analytic,sdp"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["condition29_satisfied"] is False and set(out["certificates"]) == {"analytic", "sdp"}
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["verify", "--gains", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not valid JSON" in err
    bad.write_text(json.dumps({"k": [1, 2, 3]}))
    assert main(["verify", "--gains", str(bad)]) == 2
    assert "missing" in capsys.readouterr().err
    bad.write_text(json.dumps({"gains": {"k": [1, 2, -3], "alpha1": 1, "alpha2": 1, "K_lambda": 1}}))
    assert main(["verify", "--gains", str(bad)]) == 2
    assert "> 0" in capsys.readouterr().err
    assert main(["verify", "--certificates", "analytic,lmi"]) == 2
    assert "unknown certificate" in capsys.readouterr().err
    assert main(["verify", "--gains", str(tmp_path / "missing.json")]) == 2
    assert "not found" in capsys.readouterr().err
