"""The analytic certificate: (28) from (38) by hand on the double integrator, and its reasons on failure."""

import math
from dataclasses import replace

import pytest

from casmm.control.gains import Gains
from tests.theory.toys import DoubleIntegrator

TOY = DoubleIntegrator(m=1.0, D=0.5)
TOY_GAINS = Gains(k=(200, 200, 200), alpha1=(1, 1, 1), alpha2=(2, 2, 2), K_lambda=(1,))


def test_eps3_by_hand_on_the_toy():
    """m = 1: lambda1 = lambda2 = 1/2, sigma = min(1/2, 3/2, 100) = 1/2, gamma = sigma / (2 lambda2) = 1/2,
    V_inf = D^2 / (k gamma) = 0.0025, c_u = sqrt(2): eps3 = c_u sqrt(V_inf / lambda1) = 0.1."""
    cert = TOY.certify(TOY_GAINS, "analytic")
    assert cert.valid and cert.domain_ok and cert.method == "rigorous"
    assert cert.decay == pytest.approx(0.5, rel=1e-15)
    assert cert.eps2 == pytest.approx(0.25, rel=1e-15)
    assert cert.eps3 == pytest.approx(0.1, rel=1e-12)
    V0 = TOY.V0(TOY_GAINS)
    assert cert.eps1 == pytest.approx(math.sqrt(2) * math.sqrt(V0 / 0.5), rel=1e-12)
    assert cert.radius == pytest.approx(math.sqrt(max(V0, 0.0025) / 0.5), rel=1e-12) and cert.radius <= cert.s
    assert cert.info["paper_condition29"]["satisfied"]


def test_too_small_k_is_invalid_and_names_the_k_it_needs():
    cert = TOY.certify(replace(TOY_GAINS, k=(150.0, 150.0, 150.0)), "analytic")   # (29) asks k >= 184
    assert not cert.valid and not cert.domain_ok and math.isinf(cert.eps3)
    assert "2 rho^2/sigma" in cert.reason
    assert cert.info["k_needed"] == pytest.approx(2 * 46 / 0.5, rel=1e-12)
