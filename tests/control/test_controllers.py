"""Control laws: known answers and the contract the simulator relies on."""

import casadi as ca
import numpy as np
import pytest

from casmm.control import ModelBasedController, ModelBasedGains, RobustController, load_gains, make_controller
from casmm.control.gains import Gains
from casmm.scenario import Scenario
from casmm.loop import ClosedLoop


@pytest.fixture(scope="module")
def robust_loop():
    return ClosedLoop(RobustController(), Scenario.paper(1))


def test_initial_torque_is_jacobian_transpose_of_k_r(robust_loop, mm, q0):
    """tau(0) = B_ST^+ k r(0), r(0) = (alpha1 + alpha2)(u_d(0) - u(0)) since u_d'(0) = u'(0) = e0(0) = 0."""
    g = Gains.paper()
    inp = robust_loop.inputs()
    tau0 = np.asarray(robust_loop.step(inp["x0"], 0.0, inp["g"], inp["p_ctrl"], inp["p_plant"], inp["scales"])[2]).ravel()
    X0 = mm.ee_position(q0)
    u0 = X0 - np.array([0, 0, 2.0])
    ud0 = np.array([-2.0, 0.7, 1.0 - 2.0])
    r0 = (np.array(g.alpha1) + np.array(g.alpha2)) * (ud0 - u0)
    J = np.asarray(mm.fn.J_jt(q0, mm.params.vector()))
    np.testing.assert_allclose(tau0, J.T @ (np.array(g.k) * r0), rtol=1e-12)
    assert tau0[3] == pytest.approx(-125.0, abs=0.5)   # the spike that dominates TV_tau2 (results/README.md)


def test_torque_is_affine_in_measured_force(robust_loop):
    """The algebraic loop solver needs tau = tau0 + tau_lam lambda; tau_lam = B_ST^+ (A_aT)^T K_lambda."""
    st = robust_loop.stage
    assert st.n_in() == 8  # x, t, ref, g, p_ctrl, p_plant, scales, contact (and nothing hidden)
    # build the law directly and differentiate twice
    from casmm.control.base import ControlSignals
    from casmm.model import Plane, model_functions, reduced_functions
    q, nu, lam = ca.SX.sym("q", 5), ca.SX.sym("nu", 4), ca.SX.sym("lam")
    ref = {k: ca.SX.sym(k, 3) for k in ("u_d", "udot_d", "uddot_d")}
    ref["lambda_d"] = ca.SX.sym("ld")
    for ctrl in (RobustController(), ModelBasedController()):
        s = ControlSignals(t=ca.SX.sym("t"), q=q, nu=nu, xc=ca.SX.sym("xc", ctrl.n_xc), lam=lam,
                           contact=ca.SX.sym("c"), ref=ref, g=ca.SX.sym("g", ctrl.n_g), p=ca.SX.sym("p", 25),
                           model=model_functions(), reduced=reduced_functions(Plane()))
        tau = ctrl.law(s).tau
        assert not ca.depends_on(ca.jacobian(tau, lam), lam)


def test_computed_torque_gives_exact_linear_error_dynamics():
    """Known answer: nominal model, no disturbance, free motion -> e'' + K_v e' + K_p e = 0.

    With K_p = 100, K_v = 20 (double pole at -10) and e'(0) = 0 the error is
    e(t) = e(0) (1 + 10 t) exp(-10 t); RK4 at 1 ms leaves ~1e-9 m.
    """
    loop = ClosedLoop(ModelBasedController(), Scenario.nominal())
    res = loop.run()
    k = int(0.8 / loop.scenario.dt)  # well inside the free phase [0, T1)
    e = res.u_d[:k] - res.u[:k]
    t = res.t[:k]
    expected = e[0][None, :] * ((1 + 10 * t) * np.exp(-10 * t))[:, None]
    # u_d is C-infinity on [0, T1) and the plant is the controller's model: only integration error remains
    np.testing.assert_allclose(e, expected, atol=1e-8)


def test_make_and_load_gains(tmp_path):
    with pytest.raises(ValueError, match="controller: expected one of"):
        make_controller("pid")
    p = tmp_path / "g.json"
    Gains(k=(10, 10, 10)).to_file(p, controller="robust")
    assert load_gains(p, "robust").k == (10.0, 10.0, 10.0)
    with pytest.raises(ValueError, match="written for controller 'robust'"):
        load_gains(p, "model-based")
    p.write_text('{"gains": {"k": [1, 2], "alpha1": 1, "alpha2": 1, "K_lambda": 1}}')
    with pytest.raises(ValueError, match=r"Gains.k: expected a scalar, 3 diagonal"):
        load_gains(p, "robust")
    p.write_text('{"K_p": [1, 1, 1], "K_v": 2, "K_f": 1}')
    assert load_gains(p, "model-based") == ModelBasedGains(K_p=1, K_v=2, K_f=1)
    with pytest.raises(ValueError, match="not found"):
        load_gains(tmp_path / "none.json", "robust")
