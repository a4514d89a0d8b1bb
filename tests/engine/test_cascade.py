"""The cascade of the engine's cascade mode (casmm.engine.cascade), stage by stage.

Known answers: a rate limiter moves by at most limit * dt, the wheel map and the platform map are
inverse, each PID is its textbook formula on chosen numbers, ROS's soft limit bounds the effort,
and the model rate is casmm's joint-space model (6) solved with numpy. Tolerances are round-off
(1e-12 on numbers of order 1-100) unless stated.
"""

import numpy as np
import pytest

from casmm import MobileManipulator, RobotParams
from casmm.engine.cascade import (CascadeSettings, CascadeState, arm_pid, cascade_step, initial_cascade_state,
                                  model_rate_function, platform_command, rate_limit, soft_velocity_limit,
                                  velocity_command, wheel_pid, wheel_rates)
from casmm.errors import ConfigError
from casmm.model.surfaces import Plane
from tests.helpers import random_states

P = RobotParams.paper()
ROUNDOFF = 1e-12


def test_rate_limit_moves_by_at_most_limit_dt():
    assert rate_limit(0.0, 1.0, 2.5, 1e-3) == pytest.approx(2.5e-3, abs=1e-15)
    assert rate_limit(0.0, -1.0, 2.5, 1e-3) == pytest.approx(-2.5e-3, abs=1e-15)
    assert rate_limit(0.3, 0.3001, 2.5, 1e-3) == pytest.approx(0.3001, abs=1e-15)    # within reach


def test_wheel_rates_and_platform_command_are_inverse(rng):
    for v, w in rng.uniform(-1, 1, (5, 2)):
        n = wheel_rates(v, w, P.r_w, P.l)
        assert platform_command(n, P.r_w, P.l, 1.0) == pytest.approx((v, w), abs=ROUNDOFF)
        assert platform_command(n, P.r_w, P.l, 0.5)[0] == pytest.approx(0.5 * v, abs=ROUNDOFF)
    # straight ahead: both wheels at v / r; turning on the spot: opposite rates l w / r
    assert np.allclose(wheel_rates(0.11, 0.0, 0.11, 0.2), [1.0, 1.0])
    assert np.allclose(wheel_rates(0.0, 1.0, 0.11, 0.2), [-0.2 / 0.11, 0.2 / 0.11])


def test_velocity_command_clips_the_arm_only_and_copies():
    nu_cmd = np.array([1.0, 2.0, 19.0, -19.0])
    out = velocity_command(nu_cmd, np.array([100.0, 100.0, 2000.0, -2000.0]), 1e-3, 20.0)
    assert np.allclose(out, [1.1, 2.1, 20.0, -20.0], atol=1e-15)
    assert np.array_equal(nu_cmd, [1.0, 2.0, 19.0, -19.0])      # the state is not changed


def test_pids_are_the_textbook_formulas():
    tau, i, e = wheel_pid((8.0, 80.0, 0.5), np.array([1.0, 2.0]), np.array([0.5, 2.5]), np.array([0.1, 0.0]),
                          np.array([0.4, -0.3]), 1e-3)
    assert np.allclose(e, [0.5, -0.5]) and np.allclose(i, [0.1005, -0.0005])
    assert np.allclose(tau, 8 * e + 80 * i + 0.5 * (e - [0.4, -0.3]) / 1e-3, atol=ROUNDOFF)
    tau, i = arm_pid((100.0, 500.0, 3.0), np.array([0.2, 0.0]), np.array([0.1, 0.1]), np.array([1.0, 0.0]),
                     np.array([0.5, 0.5]), np.array([0.0, 0.01]), 1e-3)
    assert np.allclose(i, [1e-4, 0.01 - 1e-4])
    assert np.allclose(tau, [100 * 0.1 + 500 * 1e-4 + 3 * 0.5, -10 + 500 * (0.01 - 1e-4) - 1.5], atol=ROUNDOFF)


def test_soft_velocity_limit():
    """At the limit w = w_max the effort may only brake: [-k (2 w_max), 0]."""
    k, wmax = 10.0, 20.0
    assert np.array_equal(soft_velocity_limit(np.array([5.0, -5.0]), np.array([20.0, 0.0]), wmax, k), [0.0, -5.0])
    assert soft_velocity_limit(np.array([-1e4]), np.array([20.0]), wmax, k)[0] == -400.0


def test_model_rate_is_casmms_joint_space_model(rng):
    """nudot = M_j^-1 (tau - C_j nu - N_j) off the wall (lam = 0; B_j = I for this robot), numpy."""
    F = model_rate_function(Plane(2.0))
    mm = MobileManipulator(P)
    for q, nu in random_states(rng, 4):
        tau = rng.uniform(-3, 3, 4)
        js = mm.joint_space(q, nu)
        expect = np.linalg.solve(js["M_j"], tau - js["C_j"] @ nu - js["N_j"])
        got = np.array(F(q, nu, tau, 0.0, P.vector()).full()).ravel()
        assert np.allclose(got, expect, rtol=1e-10, atol=1e-10)


def test_cascade_step_limits_and_anti_windup():
    """A huge model acceleration: the platform command moves by the rate limits only, the wheel
    command state is reset to what was commanded (divided by the scale), torques saturate."""
    s = CascadeSettings(linear_command_scale=0.5)
    state = initial_cascade_state(np.zeros(5), np.zeros(4), P.r_w, P.l)
    assert state.v == 0.0 and state.w == 0.0 and np.array_equal(state.i_arm, [0.0, 0.0])
    lim = np.array([3.0, 3.0, 10.0, 10.0])
    dt = 1e-3
    tau, nxt = cascade_step(s, state, np.zeros(5), np.zeros(4), np.array([1e4, 2e4, 1e5, -1e5]), dt, P.r_w, P.l,
                            lim)
    assert isinstance(nxt, CascadeState)
    assert nxt.v == pytest.approx(2.5 * dt) and nxt.w == pytest.approx(3.5 * dt)
    assert np.allclose(nxt.nu_cmd[:2], wheel_rates(nxt.v / 0.5, nxt.w, P.r_w, P.l), atol=ROUNDOFF)
    assert np.array_equal(nxt.nu_cmd[2:], [20.0, -20.0])            # arm command clipped
    assert np.allclose(nxt.th_cmd, [20.0 * dt, -20.0 * dt])
    assert np.all(np.abs(tau) <= lim)
    assert np.array_equal(state.nu_cmd, np.zeros(4))                # the old state is kept


def test_cascade_at_rest_stays_at_rest():
    state = initial_cascade_state(np.zeros(5), np.zeros(4), P.r_w, P.l)
    tau, nxt = cascade_step(CascadeSettings(), state, np.zeros(5), np.zeros(4), np.zeros(4), 1e-3, P.r_w, P.l,
                            np.full(4, np.inf))
    assert np.array_equal(tau, np.zeros(4)) and np.array_equal(nxt.nu_cmd, np.zeros(4))


@pytest.mark.parametrize("kw,match", [({"linear_accel_limit": 0.0}, "linear_accel_limit"),
                                      ({"wheel_pid": (1.0, 2.0)}, "wheel_pid"),
                                      ({"arm_pid": (1.0, -2.0, 0.0)}, "arm_pid"),
                                      ({"soft_limit_gain": float("nan")}, "soft_limit_gain")])
def test_bad_settings_are_rejected(kw, match):
    with pytest.raises(ConfigError, match=match):
        CascadeSettings(**kw)
