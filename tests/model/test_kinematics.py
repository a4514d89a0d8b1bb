"""Eq. (40) and the Table 5 initial state."""

import numpy as np
import pytest

from casmm import InitialState, MobileManipulator, RobotParams
from casmm.model import SingularConfigurationError
from tests.helpers import random_states


def test_table5_initial_tip(mm, q0):
    # Table 5 lists the tip at (x, y, z) = (0.85, -1.85, 0.85) m with 4-digit
    # state values; 4 digits of the angles give ~1e-4 m, hence 5e-5 m.
    np.testing.assert_allclose(mm.ee_position(q0), InitialState.PAPER_EE0, atol=5e-5)


def test_eq40_reading_puts_tip_5cm_higher(q0):
    tip = MobileManipulator(RobotParams.paper("eq40")).ee_position(q0)
    assert tip[1] == pytest.approx(0.90, abs=5e-5)


def test_ee_position_matches_printed_eq40(mm, rng):
    p = mm.params
    for q, _ in random_states(rng, 20):
        x, y, th, th1, th2 = q
        expected = [y + p.d * np.sin(th) + 2 * p.l_2 * np.cos(th2) * np.sin(th + th1),
                    p.z_cog + p.z_arm + 2 * p.l_1 + 2 * p.l_2 * np.sin(th2),
                    x + p.d * np.cos(th) + 2 * p.l_2 * np.cos(th2) * np.cos(th + th1)]
        np.testing.assert_allclose(mm.ee_position(q), expected, rtol=0, atol=1e-14)


def test_ee_velocity_matches_printed_eq40(mm, rng):
    p = mm.params
    f = mm.fn
    for q, nu in random_states(rng, 20):
        x, y, th, th1, th2 = q
        xd, yd, thd, th1d, th2d = np.asarray(f.S(q, p.vector())) @ nu
        s1, c1, s2, c2 = np.sin(th + th1), np.cos(th + th1), np.sin(th2), np.cos(th2)
        expected = [yd + p.d * thd * np.cos(th) - 2 * p.l_2 * th2d * s2 * s1 + 2 * p.l_2 * (thd + th1d) * c2 * c1,
                    2 * p.l_2 * th2d * c2,
                    xd - p.d * thd * np.sin(th) - 2 * p.l_2 * th2d * s2 * c1 - 2 * p.l_2 * (thd + th1d) * c2 * s1]
        np.testing.assert_allclose(np.asarray(f.Xdot_T(q, nu, p.vector())).ravel(), expected, atol=1e-13)


def test_bad_shapes_and_nan(mm):
    with pytest.raises(ValueError, match=r"q \(expected \[x, y, theta, theta_1, theta_2\]\): expected shape \(5,\)"):
        mm.mass_matrix([0, 0, 0, 0])
    with pytest.raises(ValueError, match="NaN"):
        mm.ee_position([0, 0, np.nan, 0, 0])
    with pytest.raises(ValueError, match="nu"):
        mm.joint_space(np.zeros(5), np.zeros(5))


def test_singular_configuration_is_reported(mm):
    q = np.array([0.0, 0.0, 0.0, 0.0, np.pi / 2])  # arm straight up: tip cannot move radially
    with pytest.raises(SingularConfigurationError, match="J_jt is singular"):
        mm.task_space(q, np.zeros(4))


def test_near_singular_configuration_warns_and_regular_one_does_not(mm):
    """Just above SINGULAR_TOL the task-space terms are huge: the user is told, not left guessing."""
    import warnings

    from casmm.errors import NearSingularWarning
    from casmm.model.robot import NEAR_SINGULAR_TOL, SINGULAR_TOL

    # theta_2 = pi/2 + eps: sigma_min of J_jt is proportional to eps near the straight-up arm
    for eps in (1e-6, 1e-3):
        q = np.array([0.0, 0.0, 0.0, 0.0, np.pi / 2 + eps])
        smin = np.linalg.svd(mm.fn.J_jt(q, mm._pvec).full(), compute_uv=False)[-1]
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            out = mm.task_space(q, np.zeros(4))
        near = [w for w in caught if issubclass(w.category, NearSingularWarning)]
        assert SINGULAR_TOL < smin
        assert bool(near) == (smin < NEAR_SINGULAR_TOL), (eps, smin)
        if near:
            assert "nearly singular" in str(near[0].message)
            assert np.abs(out["M_T"]).max() > 1e6  # what the warning is about
    with warnings.catch_warnings():
        warnings.simplefilter("error", NearSingularWarning)
        mm.task_space(np.array([0.0, 0.0, 0.0, 0.3, 0.4]), np.zeros(4))


def test_raw_parameter_vector_is_checked_like_robot_params(mm):
    """A negative mass in a raw ``p`` would give an indefinite M; it is refused, naming the entry."""
    from casmm import InitialState, RobotParams

    v = RobotParams.paper().vector()
    v[1] = -2.0
    with pytest.raises(ValueError, match=r"p\[1\] \(m_1\): must be > 0"):
        mm.mass_matrix(InitialState.paper().q0, p=v)
    v = RobotParams.paper().vector()
    v[4] = -0.1
    with pytest.raises(ValueError, match=r"I_p_xx\): must be >= 0"):
        mm.mass_matrix(InitialState.paper().q0, p=v)
    with pytest.raises(ValueError, match="25 numbers"):
        mm.mass_matrix(InitialState.paper().q0, p=v[:-1])
    # the checked path returns what the default path returns
    q0 = InitialState.paper().q0
    assert np.array_equal(mm.mass_matrix(q0, p=RobotParams.paper().vector()), mm.mass_matrix(q0))
