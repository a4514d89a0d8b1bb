"""The sampled-data analysis of the embedded study, against closed forms and the definitions it encodes."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from casmm.control.gains import Gains
from casmm.model import reduced_functions
from casmm.params import RobotParams
from casmm.scenario import Scenario
from casmm.theory.sampled_data import (CHATTER_TOL, LOADED_CONTACT, filter_beta, fit_growth, force_kick_response,
                                       force_loop_summary, k_lambda_max, local_instability, normal_axis_rho,
                                       path_inertias, rigid_pole, tau_noise_gain, velocity_loop_eigs,
                                       velocity_loop_rate_limit, wall_damping, wall_zoh)

PAPER = Gains.paper()
#: Round-off of a 4 x 4 eigenvalue problem with O(1) entries: ~10 eps, 1e-12 leaves margin.
EIG_TOL = 1e-12


# ---------------------------------------------------------------- the rigid-contact force loop
@pytest.mark.parametrize("delay", [1, 2, 3])
@pytest.mark.parametrize("K", [0.3, 0.9, 1.5, 12250.0])
def test_rigid_pole_is_the_root_of_z_d_plus_K(delay, K):
    """lambda_h(k) = -K lambda_h(k-d) + ...: characteristic z^d + K = 0, every root of modulus K^(1/d)."""
    roots = np.roots(np.r_[1.0, np.zeros(delay - 1), K])
    assert rigid_pole(K, delay) == pytest.approx(np.abs(roots).max(), rel=1e-12)
    assert rigid_pole(K, delay) == pytest.approx(K ** (1 / delay), rel=1e-15)
    assert (rigid_pole(K, delay) < 1) == (K < 1)           # stable iff K < 1, for any delay


def test_rigid_pole_with_a_filter_and_without_delay():
    assert rigid_pole(12250.0, 0) == 0.0                   # the algebraic loop has no pole
    beta = filter_beta(1e-3, 0.020)
    # m(k) = (1 - beta (1 + K)) m(k-1) + ...: one pole, deadbeat at K = 1/beta - 1, limit 2/beta - 1
    assert rigid_pole(1 / beta - 1, 1, beta) == pytest.approx(0.0, abs=1e-12)
    assert rigid_pole(2 / beta - 1, 1, beta) == pytest.approx(1.0, rel=1e-12)
    assert rigid_pole(0.5, 1, beta) == pytest.approx(1 - beta * 1.5, rel=1e-15)


def test_filter_beta():
    assert filter_beta(1e-3, None) == 1.0
    assert filter_beta(1e-3, 0.005) == 1 - math.exp(-0.2)
    assert filter_beta(1e-3, 1e3) == pytest.approx(1e-6, rel=1e-6)     # beta ~ dt / tau for tau >> dt


# ---------------------------------------------------------------- the compliant wall
def test_wall_damping_is_the_damping_ratio_definition():
    # zeta = c / (2 sqrt(k m)): zeta = 1 is critical damping, discriminant c^2 - 4 k m = 0
    c = wall_damping(1e5, 0.3, 1.0)
    assert c ** 2 == pytest.approx(4 * 1e5 * 0.3, rel=1e-15)
    assert wall_damping(1e5, 0.3, 0.1) == pytest.approx(0.1 * c, rel=1e-15)
    assert wall_damping(4e5, 0.3, 0.1) == pytest.approx(2 * wall_damping(1e5, 0.3, 0.1), rel=1e-15)


def test_wall_zoh_of_an_undamped_wall_is_the_closed_form():
    m, k, Ts = 0.3, 1e5, 1e-3
    w = math.sqrt(k / m)
    Phi, Gam = wall_zoh(m, k, 0.0, Ts)
    c, s = math.cos(w * Ts), math.sin(w * Ts)
    # O(1e-13): expm's Pade approximation at |A Ts| ~ 0.6
    assert np.allclose(Phi, [[c, s / w], [-w * s, c]], rtol=0, atol=1e-12)
    assert np.allclose(Gam.ravel(), [(1 - c) / k, s / (m * w)], rtol=0, atol=1e-15)


def test_normal_axis_without_feedback_is_the_wall_and_the_integrator():
    """k3 = K = 0, delay 0: F = 0, so the wall rings freely (|z| = exp(-zeta w Ts) < 1) and e0 integrates
    (eigenvalue 1): the spectral radius is exactly the integrator's."""
    m, k_w = 0.3, 1e5
    c_w = wall_damping(k_w, m, 0.1)
    assert normal_axis_rho(m, 0.0, 3.0, 0.0168, 0.0, k_w, c_w, 1e-3, 0) == pytest.approx(1.0, abs=EIG_TOL)
    Phi, _ = wall_zoh(m, k_w, c_w, 1e-3)
    assert np.abs(np.linalg.eigvals(Phi)).max() == pytest.approx(math.exp(-0.1 * math.sqrt(k_w / m) * 1e-3),
                                                                 rel=1e-12)


def test_normal_axis_delay_states_match_a_direct_simulation():
    """The 3 + 1 + d state matrix against the recursion it encodes, stepped by hand with the same ZOH."""
    m, k3, a, b, K, k_w, Ts = 0.3, 50.0, 3.0056, 0.0168, 0.7, 1e4, 1e-3
    c_w = wall_damping(k_w, m, 0.1)
    Phi, Gam = wall_zoh(m, k_w, c_w, Ts)
    rho = normal_axis_rho(m, k3, a, b, K, k_w, c_w, Ts, 1)
    p, e0, meas, buf = np.array([1e-3, 0.0]), 0.0, 0.0, 0.0
    norms = []
    for _ in range(4000):
        F = k3 * (-p[1] - a * p[0] + b * e0) - K * meas
        wall = k_w * p[0] + c_w * p[1]
        p, e0, meas, buf = Phi @ p + Gam.ravel() * F, e0 - Ts * p[0], buf, wall
        norms.append(math.hypot(p[0] * k_w, p[1]))
    growth = (norms[-1] / norms[-1001]) ** (1 / 1000)
    assert growth == pytest.approx(rho, rel=1e-3)           # the dominant mode over 1000 samples


def test_k_lambda_max_brackets_the_stability_boundary():
    m, k_w = 0.3, 1e5
    c_w = wall_damping(k_w, m, 0.1)
    g = Gains(k=(48.6, 37.8, 50.0), alpha1=PAPER.alpha1, alpha2=PAPER.alpha2, K_lambda=(1.0,))
    K = k_lambda_max(m, g, k_w, c_w, 1e-3, 1)
    a, b = g.alpha1[2] + g.alpha2[2], g.alpha1[2] * g.alpha2[2]
    assert 0 < K < math.inf
    assert normal_axis_rho(m, 50.0, a, b, K, k_w, c_w, 1e-3, 1) < 1
    # 60 geometric bisections of [1e-4, 1e7]: the upper end is within a factor 1 + 1e-15 (say 1e-9)
    assert normal_axis_rho(m, 50.0, a, b, K * (1 + 1e-9), k_w, c_w, 1e-3, 1) >= 1


def test_k_lambda_max_tends_to_the_rigid_limit_on_a_stiff_wall():
    """Delay 1, a small k_3: as k_w grows the sampled wall force is the previous torque's force, the rigid
    recursion lambda(k) = -K lambda(k-1): the limit tends to K < 1."""
    g = Gains(k=(48.6, 37.8, 1.0), alpha1=PAPER.alpha1, alpha2=PAPER.alpha2, K_lambda=(1.0,))
    K = k_lambda_max(1.0, g, 1e10, wall_damping(1e10, 1.0, 0.1), 1e-3, 1)
    assert K == pytest.approx(1.0, abs=1e-3)


def test_k_lambda_max_is_zero_when_unstable_without_force_feedback():
    # the paper's k_3 = 468 N s/m on a 0.05 kg tip at 1 kHz: the velocity loop alone is unstable
    # (Ts k3 / m = 9.4 > 2), whatever K_lambda
    assert k_lambda_max(0.05, PAPER, 1e3, wall_damping(1e3, 0.05, 0.1), 1e-3, 0) == 0.0


# ---------------------------------------------------------------- the velocity loop
def _path(masses, contact, dt=0.02):
    M = np.array([np.diag(m) for m in masses])
    return {"t": dt * np.arange(len(masses)), "M": M, "contact": np.asarray(contact, bool)}


def test_velocity_loop_eigs_of_diagonal_inertias():
    k = (48.6, 37.8, 468.0)
    path = _path([(2.0, 3.0, 0.5), (2.0, 3.0, 0.5), (1.0, 4.0, 0.2)], [False, True, True])
    lam = velocity_loop_eigs(path, k)
    # free: max k_i / m_i over all three axes; in contact: the tangential block only
    assert lam == pytest.approx([468.0 / 0.5, 48.6 / 2.0, 48.6 / 1.0], rel=1e-15)
    assert velocity_loop_rate_limit(path, k) == (pytest.approx(936.0, rel=1e-15), 0.0)


def test_local_instability_counts_the_time_over_the_limit():
    k = (1.0, 1.0, 1.0)
    path = _path([(1e-3,) * 3, (1e-2,) * 3, (1e-3,) * 3, (1.0,) * 3], [False] * 4)     # lam = 1000, 100, 1000, 1
    dur, peak = local_instability(path, k, 400.0)                                     # fails where lam > 800
    assert dur == pytest.approx(2 * 0.02, rel=1e-15)
    assert peak == pytest.approx(1000.0 / 400.0 - 1.0, rel=1e-15)


def test_path_inertias_of_the_nominal_plant_are_the_model_inertias():
    """Without parameter uncertainty the true plant is the nominal one: M is M_ST(q, p) exactly."""
    sc = Scenario.preset("nominal")
    path = path_inertias(sc, every=1000)
    red = reduced_functions(sc.surface)
    p = RobotParams.paper().vector()
    for q, M in zip(path["q"], path["M"]):
        assert np.array_equal(M, np.asarray(red.M_ST(q, p)))
    assert np.allclose(path["m_n"], [1 / np.linalg.inv(M)[2, 2] for M in path["M"]], rtol=1e-15)
    # contact on [T1, T2) = [3, 9) s
    assert path["contact"].tolist() == [3.0 <= t < 9.0 for t in path["t"]]


# ---------------------------------------------------------------- growth of the kick response
@pytest.mark.parametrize("g", [0.5, 0.9, 1.2, 1.7])
@pytest.mark.parametrize("delay", [1, 2])
def test_fit_growth_of_a_geometric_series(g, delay):
    k = np.arange(80)
    dev = 1e-2 * g ** k * (1 + 0.2 * (-1) ** k)          # an oscillation of period 2 on the envelope
    assert fit_growth(dev, delay) == pytest.approx(g, rel=1e-9)


def test_fit_growth_of_a_very_fast_growth_and_of_nothing():
    assert fit_growth(1e-2 * 1e6 ** np.arange(6.0), 1) == pytest.approx(1e6, rel=1e-9)
    assert fit_growth(np.zeros(20), 1) is None
    assert fit_growth(np.full(20, np.nan), 1) is None


def test_force_kick_response_kicks_the_newest_force_sample():
    """The sensor state is [m, b_1 .. b_d] = [lambda(k-1), lambda(k-1), lambda(k-2), ...] behind the plant
    and controller states; the kick goes to b_1. A stand-in loop whose lambda_h reads b_1 returns eps."""
    calls = []

    class Loop:
        n_xp, n_xc = 2, 1

        def run(self, backend, gains, n_steps, t0, x0, check):
            calls.append(x0.copy())
            return SimpleNamespace(lambda_h=np.full(n_steps, x0[self.n_xp + self.n_xc + 1]))

    dev = force_kick_response(Loop(), PAPER, [0.1, 0.2, 0.3], [1.0, 2.0, 3.0, 4.0], 2, 5.0, 7, 1e-2)
    assert calls[0].tolist() == [0.1, 0.2, 0.3, 4.0, 4.0, 3.0]
    assert dev == pytest.approx(np.full(7, 1e-2), rel=1e-12)


# ---------------------------------------------------------------- torque noise gain, run summary
def test_tau_noise_gain_is_proportional_to_K_lambda():
    """tau = B^+ (k r + A_a T' lambda_c), lambda_c = lambda_d + K (lambda_d - lambda_h): d tau / d lambda_h
    = -K B^+ A_a T' in contact, linear in K."""
    sc = Scenario.paper(1)
    q = np.asarray(sc.initial.q0, float)
    one = tau_noise_gain(Gains(K_lambda=(1.0,)), q, sc)
    assert one > 0
    assert tau_noise_gain(Gains(K_lambda=(7.0,)), q, sc) == pytest.approx(7 * one, rel=1e-12)


def test_force_loop_summary_of_a_chattering_contact():
    t = np.arange(0, 12.0, 1e-3)
    lam_d = np.where((t >= 3) & (t < 9), 1.0, 0.0)
    lam_h = lam_d + 0.1 * (-1) ** np.arange(t.size) * ((t >= 3) & (t < 9))
    metrics = {k: 1.0 for k in ("rmse_x", "rmse_y", "rmse_z", "rmse_f", "max_force_err", "tec", "peak_tau",
                                "tv_tauL", "tv_tauR", "tv_tau1", "tv_tau2")}
    metrics["tec"] = float("inf")
    res = SimpleNamespace(t=t, lambda_d=lam_d, lambda_h=lam_h, metrics=lambda: metrics)
    s = force_loop_summary(res)
    assert s["chatter"] == pytest.approx(0.2, rel=1e-12) and s["chatter"] > CHATTER_TOL
    assert s["rmse_f_contact"] == pytest.approx(0.1, rel=1e-12) and s["max_force_err_late"] == pytest.approx(0.1)
    assert s["no_push"] == 0.0 and s["tv_tau"] == 4.0 and s["tec"] is None      # non-finite -> None
    assert LOADED_CONTACT == (3.5, 8.5)
