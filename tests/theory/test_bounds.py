"""Bound constants: (29) and k_required_29 by hand, (28) on the toy, the sampled and optimized curves."""

import math

import numpy as np
import pytest

from casmm.control.gains import Gains
from casmm.theory import (bound_curves_optimized, condition29, k_required_29, sigma, u_error_gain,
                          ultimate_bounds)
from tests.helpers import SEED
from tests.theory.toys import DoubleIntegrator, toy_rho


def test_condition29_known_cases():
    g = Gains(k=(40, 40, 40), alpha1=(1, 1, 1), alpha2=(1, 1, 1), K_lambda=(1,))
    # sigma = min(1/2, 1/2, 20) = 1/2; rhs = 2 * 3^2 / (1/2) = 36 <= 40
    c = condition29(g, 3.0)
    assert c["satisfied"] and c["sigma"] == 0.5 and c["rhs"] == pytest.approx(36.0, rel=1e-15)
    assert not condition29(Gains(k=(35, 40, 40), alpha1=(1, 1, 1), alpha2=(1, 1, 1), K_lambda=(1,)), 3.0)["satisfied"]
    # an alpha below 1/2 makes sigma negative: never satisfied, whatever k (the printed inequality
    # would hold vacuously with a negative right-hand side)
    bad = condition29(Gains(k=(1e12,) * 3, alpha1=(0.4, 1, 1), alpha2=(1, 1, 1), K_lambda=(1,)), 1e-6)
    assert not bad["satisfied"] and "alpha1" in bad["reason"]


def test_k_required_29_is_the_threshold():
    # rho >= a: k = 2 rho^2 / a; rho < a: k = 2 rho (the k/2 branch of the min)
    assert k_required_29((1, 1, 1), (1, 1, 1), 3.0) == pytest.approx(36.0, rel=1e-15)
    assert k_required_29((1, 1, 1), (1, 1, 1), 0.2) == pytest.approx(0.4, rel=1e-15)
    assert k_required_29((0.036, 0.036, 3), (28, 71.68, 0.0056), 1.0) == math.inf
    for rho in (0.1, 0.2, 0.5, 3.0, 40.0):
        k = k_required_29((1, 2, 1), (3, 1, 2), rho)
        at = Gains(k=(k,) * 3, alpha1=(1, 2, 1), alpha2=(3, 1, 2), K_lambda=(1,))
        below = Gains(k=(k * (1 - 1e-9),) * 3, alpha1=(1, 2, 1), alpha2=(3, 1, 2), K_lambda=(1,))
        assert condition29(at, rho)["satisfied"] or math.isclose(condition29(at, rho)["rhs"], k, rel_tol=1e-12)
        assert not condition29(below, rho)["satisfied"]


def test_paper_gains_fail_29_because_sigma_is_negative():
    g = Gains.paper()
    assert sigma(g) == pytest.approx(0.0056 - 0.5, rel=1e-15)
    assert not condition29(g, 1.0)["satisfied"]


def test_ultimate_bounds_by_hand_on_the_double_integrator():
    toy = DoubleIntegrator(m=2.0, D=0.5)
    g = Gains(k=(400, 400, 400), alpha1=(1, 1, 1), alpha2=(2, 2, 2), K_lambda=(1,))
    lam1, lam2 = 0.5 * min(1, 2.0), 0.5 * max(1, 2.0)
    V0 = toy.V0(g)
    ub = ultimate_bounds(g, lam1, lam2, toy.D, V0)
    sg = min(1 - 0.5, 2 - 0.5, 200)                       # 0.5
    gamma = sg / (2 * lam2)                               # 0.25
    V_inf = 0.5 ** 2 / (400 * gamma)                      # 0.0025
    cu = math.sqrt(1 + 1 ** 2)
    assert ub["eps2"] == pytest.approx(gamma / 2, rel=1e-15)
    assert ub["eps3"] == pytest.approx(cu * math.sqrt(V_inf / lam1), rel=1e-15)
    assert ub["eps1"] == pytest.approx(cu * math.sqrt(V0 / lam1), rel=1e-15)
    assert u_error_gain(g) == pytest.approx(cu, rel=1e-15)
    # toy rho by hand: (m a1^3, 1 - m(a1^2 + a1 a2 + a2^2), m(a1 + a2)) = (2, -13, 6)
    assert toy_rho(g, 2.0) == pytest.approx(math.sqrt(4 + 169 + 36), rel=1e-15)


def test_toy_rho_is_the_norm_of_its_linear_Ntil():
    """The closed-form rho of the toy against its own z-dynamics (Ntil = M r' + k r + e1 - N_d)."""
    toy = DoubleIntegrator(m=1.5, D=0.0)
    g = Gains(k=(50, 60, 70), alpha1=(1, 2, 0.7), alpha2=(2, 1, 3), K_lambda=(1,))
    rng = np.random.default_rng(SEED)
    z = rng.standard_normal((9, 400))
    zd, M, _ = toy.system(g).dynamics(np.zeros(400), z, None)
    Ntil = 1.5 * zd[6:] + np.asarray(g.k)[:, None] * z[6:] + z[3:6]
    ratio = np.linalg.norm(Ntil, axis=0) / np.linalg.norm(z, axis=0)
    # sampled ratio never exceeds the operator norm (round-off 1e-12) and comes within 20 % of it
    assert ratio.max() <= toy_rho(g, 1.5) * (1 + 1e-12)
    assert ratio.max() >= 0.8 * toy_rho(g, 1.5)


def test_bound_curves_are_monotone_in_s(curves):
    for name in ("rho", "rho_nl", "Nd", "w", "m_hi"):
        assert np.all(np.diff(curves.values[name]) >= 0), name
    assert np.all(np.diff(curves.values["m_lo"]) <= 0)
    # a ball beyond the estimated grid is unknown, not small
    assert curves.rho(curves.s[-1] * 10) == math.inf


def test_optimized_curves_dominate_sampled(curves):
    opt = bound_curves_optimized(curves, names=("rho", "Nd"), n_starts=2, radii=curves.s[[0, 4]])
    assert np.all(opt.values["rho"] >= curves.values["rho"])
    assert np.all(opt.values["Nd"] >= curves.values["Nd"])
    assert opt.method == "optimized" and opt.info["nlp"]["accepted"] > 0
    # IPOPT improves on the best sample somewhere (a sampled sup is a lower estimate)
    assert np.any(opt.values["rho"] > curves.values["rho"] * (1 + 1e-9))


def test_rho_is_huge_and_rho_at_least_the_linear_part(curves):
    assert curves.lin_norm > 1e4                 # measured ~1e5: M_ST (a1^2 + a1 a2 + a2^2) e1 with a2 = 71.7
    assert np.all(curves.values["rho"] >= curves.lin_norm)
    lam1, lam2 = curves.lambdas(0.01)
    assert 0 < lam1 <= 0.5 <= lam2
