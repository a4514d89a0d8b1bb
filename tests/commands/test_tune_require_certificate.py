"""``casmm tune --require-certificate``: only a rigorously proved certificate lets a result through."""

import argparse
from types import SimpleNamespace

import pytest

from casmm.control.gains import Gains
from casmm.theory.synthesis.problem import TuneResult


def _result(status="ok"):
    return TuneResult(gains=Gains.paper(), objective=1.0, status=status, method="slsqp", wall_s=0.0)


def _fake_prover(rigorous, calls):
    def prove(gains, name, budget):
        calls.append((name, budget))
        return SimpleNamespace(rigorous=rigorous, valid=True, eps3=0.01,
                               failed=[] if rigorous else ["constant m_hi: unbounded within the budget"])
    return prove


@pytest.mark.parametrize("rigorous", [True, False])
def test_the_gate_passes_only_a_proved_certificate(rigorous, monkeypatch):
    import casmm.theory.rigorous as rig
    from casmm.commands.tune import _proof_gate

    calls = []
    monkeypatch.setattr(rig, "prove_certificate_for_gains", _fake_prover(rigorous, calls))
    best, report = _result(), {}
    # progress None: what progress_printer gives with --quiet
    why = _proof_gate(SimpleNamespace(require_certificate="analytic", proof_budget=50), best, report, None)
    assert calls == [("analytic", 50)]
    assert report["proof"]["rigorous"] is rigorous
    if rigorous:
        assert why == "" and best.status == "ok"
    else:   # a sampled "valid" (valid=True) is not enough; the status says why, naming what failed
        assert "not proved" in why and "m_hi" in why and best.status == why


def test_no_gate_without_the_option(monkeypatch):
    import casmm.theory.rigorous as rig
    from casmm.commands.tune import _proof_gate

    monkeypatch.setattr(rig, "prove_certificate_for_gains", lambda *a, **k: pytest.fail("must not prove"))
    assert _proof_gate(SimpleNamespace(require_certificate=None, proof_budget=200), _result(), {}, print) == ""


def test_the_option_is_parsed_and_checked():
    from casmm.cli import build_parser

    args = build_parser().parse_args(["tune", "--out", "g.json", "--require-certificate", "analytic",
                                      "--proof-budget", "30"])
    assert (args.require_certificate, args.proof_budget) == ("analytic", 30)
    with pytest.raises(SystemExit):
        build_parser().parse_args(["tune", "--out", "g.json", "--require-certificate", "funnel"])
