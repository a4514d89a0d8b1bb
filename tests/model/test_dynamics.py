"""Eq. (1) and (6): properties that must hold, energy, constraint residuals."""

import casadi as ca
import numpy as np
import pytest

from casmm import RobotParams
from tests.helpers import FD_STEP, FD_TOL, random_states


def _fd_dir(f, q, dq, h=FD_STEP):
    return (f(q + h * dq) - f(q - h * dq)) / (2 * h)


def test_A_v_S_v_is_zero(mm, rng):
    for q, _ in random_states(rng, 50):
        Sv = mm.S(q)[:3, :2]
        # entries of A_v and S_v are O(1): the product is a few round-offs
        np.testing.assert_allclose(mm.A_v(q) @ Sv, 0.0, atol=1e-15)


def test_S_v_is_rolling_without_slipping(mm, rng):
    p = mm.params
    for q, nu in random_states(rng, 20):
        th = q[2]
        v = p.r_w * (nu[1] + nu[0]) / 2
        w = p.r_w * (nu[1] - nu[0]) / (2 * p.l)
        expected = [v * np.cos(th) - p.d * w * np.sin(th), v * np.sin(th) + p.d * w * np.cos(th), w]
        np.testing.assert_allclose(mm.S(q)[:3, :2] @ nu[:2], expected, atol=1e-14)


@pytest.mark.parametrize("which", ["M", "M_j"])
def test_inertia_symmetric_positive_definite(mm, rng, which):
    pv = mm.params.vector()
    for q, _ in random_states(rng, 100):
        M = np.asarray(mm.fn[which](q, pv))
        assert np.array_equal(M, M.T), "M must be exactly symmetric (upper triangle mirrored)"
        assert np.linalg.eigvalsh(M).min() > 1e-3, f"{which} lost positive definiteness at q={q}"


def test_property2_skew_symmetry(mm, rng):
    pv = mm.params.vector()
    for q, nu in random_states(rng, 30):
        qd = mm.S(q) @ nu + rng.normal(size=5) * 0.5  # off-manifold too: (1) holds for any qd
        Mdot = _fd_dir(lambda z: np.asarray(mm.fn.M(z, pv)), q, qd)
        K = Mdot - 2 * mm.coriolis(q, qd)
        np.testing.assert_allclose(K + K.T, 0.0, atol=FD_TOL * max(1.0, np.abs(K).max()))
        Mjdot = _fd_dir(lambda z: np.asarray(mm.fn.M_j(z, pv)), q, mm.S(q) @ nu)
        Kj = Mjdot - 2 * np.asarray(mm.fn.C_j(q, nu, pv))
        np.testing.assert_allclose(Kj + Kj.T, 0.0, atol=FD_TOL * max(1.0, np.abs(Kj).max()))


def test_joint_space_is_projection_of_eq1(mm, rng):
    """(6) from (1): S^T of the forces of a constrained motion, incl. S' terms."""
    pv = mm.params.vector()
    for q, nu in random_states(rng, 20):
        nud = rng.normal(size=4)
        S = mm.S(q)
        Sdot = np.asarray(mm.fn.Sdot(q, nu, pv))
        qd, qdd = S @ nu, S @ nud + Sdot @ nu
        lhs1 = mm.mass_matrix(q) @ qdd + mm.coriolis(q, qd) @ qd + np.asarray(mm.fn.N(q, qd, pv)).ravel()
        js = mm.joint_space(q, nu)
        lhs6 = js["M_j"] @ nud + js["C_j"] @ nu + js["N_j"]
        np.testing.assert_allclose(S.T @ lhs1, lhs6, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(js["B_j"], np.eye(4), atol=1e-15)


def test_gravity_only_on_pitch(mm, q0):
    p = mm.params
    G = mm.gravity(q0)
    expected = p.g * (p.m_2 * p.l_2 + p.m_sensor * 2 * p.l_2) * np.cos(q0[4])
    np.testing.assert_allclose(G, [0, 0, 0, 0, expected], atol=1e-14)


def _free_motion_energy(mm, params, dt, t_end, tau_scale=0.0):
    """RK4 on (6) with tau = 0; returns energy at start/end and friction work."""
    f = mm.fn
    q, nu, p = ca.MX.sym("q", 5), ca.MX.sym("nu", 4), ca.MX.sym("p", params.vector().size)

    def rhs(x):
        qq, nn = x[0:5], x[5:9]
        nud = ca.solve(f.M_j(qq, p), -f.C_j(qq, nn, p) @ nn - f.N_j(qq, nn, p))
        qd = f.S(qq, p) @ nn
        power = qd[3] * p[15] * qd[3] + qd[4] * p[16] * qd[4]  # f_1 th1'^2 + f_2 th2'^2
        return ca.vertcat(qd, nud, power)

    x = ca.vertcat(q, nu, ca.MX.sym("w"))
    xs = ca.MX.sym("x", 10)
    k1 = rhs(xs); k2 = rhs(xs + dt / 2 * k1); k3 = rhs(xs + dt / 2 * k2); k4 = rhs(xs + dt * k3)
    step = ca.Function("step", [xs, p], [xs + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    n = int(round(t_end / dt))
    run = step.mapaccum(n)
    x0 = np.r_[0.3, -0.2, 0.4, 0.5, -0.3, 2.0, -1.0, 1.5, 2.0, 0.0]
    pv = params.vector()
    traj = np.asarray(run(x0, ca.repmat(pv, 1, n)))
    xe = traj[:, -1]
    E = lambda xx: mm.energy(xx[:5], np.asarray(f.S(xx[:5], pv)) @ xx[5:9], pv)  # noqa: E731
    res = max(abs((np.asarray(f.A_v(traj[:5, i], pv)) @ (np.asarray(f.S(traj[:5, i], pv)) @ traj[5:9, i])[:3]).item())
              for i in range(0, n, max(1, n // 50)))
    return E(x0), E(xe), xe[9], res


def test_energy_conserved_without_friction(mm):
    params = mm.params.replace(f_1=0.0, f_2=0.0)
    E0, E1, _, res = _free_motion_energy(mm, params, dt=0.001, t_end=2.0)
    E0h, E1h, _, _ = _free_motion_energy(mm, params, dt=0.0005, t_end=2.0)
    drift, drift_h = abs(E1 - E0), abs(E1h - E0h)
    # RK4 energy error is O(dt^4): measured 2.7e-7 J of 28 J at dt = 1 ms and
    # ~30x less at dt/2, which shows it is integration error and not a model
    # error (a wrong C would leave an O(1) drift that does not shrink).
    assert drift < 1e-7 * abs(E0)
    assert drift / drift_h > 8.0
    assert res < 1e-14, "nonholonomic residual |A_v q'| must stay at round-off along the run"


def test_energy_lost_equals_friction_work(mm):
    # the paper's f = 0.1; much larger values make theta_1 stiff when link 2
    # hangs near vertical (its yaw inertia drops to I_1zz + I_2zz ~ 1e-4 kg m^2,
    # f/I > 2.8/dt), which is an integrator limit and not what is tested here
    params = mm.params.replace(f_1=0.1, f_2=0.15)
    E0, E1, W, _ = _free_motion_energy(mm, params, dt=0.001, t_end=2.0)
    assert W > 0.1  # friction really dissipated something
    assert abs((E0 - E1) - W) < 1e-7 * abs(E0)  # same RK4 error budget as above


def test_parameter_vector_really_drives_the_model(mm, q0):
    """The same Function with a heavier link 2 gives a larger M[4,4] and G[4]."""
    light, heavy = mm.params.vector(), mm.params.replace(m_2=1.1).vector()
    M_l, M_h = np.asarray(mm.fn.M(q0, light)), np.asarray(mm.fn.M(q0, heavy))
    assert M_h[4, 4] > M_l[4, 4]
    assert float(mm.fn.G(q0, heavy)[4]) > float(mm.fn.G(q0, light)[4])
    # sensitivity dM44/dm_2 is exact: (l_2^2 + I-free part) -> for a rod about its end, l_2^2 + ... > 0
    p = ca.SX.sym("p", light.size)
    dM = ca.Function("dM", [p], [ca.jacobian(mm.fn.M(q0, p)[4, 4], p)])
    from casmm import PARAM_NAMES
    assert float(dM(light)[PARAM_NAMES.index("m_2")]) == pytest.approx(mm.params.l_2 ** 2, rel=1e-12)


def test_C_j_nu_from_the_kinetic_energy_equals_the_christoffel_product(mm, rng):
    """``C_j_nu`` (Euler-Lagrange on KE, the plants' form) is ``C_j nu`` of the Christoffel matrix.

    Two derivations of the same vector: each entry is a sum of O(10) products of O(1) terms,
    so they agree to a few ulps of the largest term (1e-13 absolute on entries of O(1-10)).
    """
    pv = mm.params.vector()
    for q, nu in random_states(rng, 50):
        nu = nu * rng.uniform(0.1, 10.0)  # quadratic in nu: check the scaling too
        ref = (np.asarray(mm.fn.C_j(q, nu, pv)) @ nu).ravel()
        got = np.asarray(mm.fn.C_j_nu(q, nu, pv)).ravel()
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-13 * max(1.0, np.abs(ref).max()))
    f = mm.fn
    cheap = ca.Function("a", f.C_j_nu.sx_in(), [f.C_j_nu(*f.C_j_nu.sx_in())], {"cse": True})
    qs, nus, ps = f.C_j_nu.sx_in()
    full = ca.Function("b", [qs, nus, ps], [f.C_j(qs, nus, ps) @ nus], {"cse": True})
    # the reason for the second form: it must stay clearly cheaper (ops, not time: deterministic)
    assert cheap.n_instructions() < 0.75 * full.n_instructions()
