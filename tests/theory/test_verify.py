"""casmm verify: the paper's gains are certified by nothing, the report's keys, the CLI and its errors."""

import json

import pytest

from casmm.cli import main
from casmm.control.gains import Gains
from casmm.scenario import Scenario
from casmm.theory import verify
from tests.helpers import SEED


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
