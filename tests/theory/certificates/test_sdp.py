"""The sdp certificate: the paper's proof as its P = I point, known answers on the toy."""

from dataclasses import replace

import numpy as np
import pytest

from casmm.control.gains import Gains
from casmm.theory import condition29, k_required_29, sdp_decrease_lmi, sigma
from tests.helpers import SEED
from tests.theory.toys import DoubleIntegrator, toy_rho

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


def test_an_indefinite_solver_answer_fails_the_check_instead_of_raising():
    """A solver's inaccurate P (indefinite; met at k = 1e9 on a proved window) is refused, with no radius."""
    import math

    from casmm.theory.certificates.sdp import _sdp_verified

    g = Gains(k=(200, 200, 200), alpha1=(1, 1, 1), alpha2=(2, 2, 2), K_lambda=(1,))
    P = np.eye(6)
    P[0, 0] = -1e-3
    ok, R = _sdp_verified(P, g, 5.0, 1.0, 1.0, 0.1, 0.01, 0.01, 2.0, np.ones(6), np.ones(3), np.eye(3), 1.0)
    assert ok is False and math.isinf(R)
    ok, R = _sdp_verified(np.eye(6), g, 5.0, 1.0, 1.0, 0.1, 0.01, 0.01, 2.0, np.ones(6), np.ones(3), np.eye(3), 1.0)
    assert math.isfinite(R) and R > 0
