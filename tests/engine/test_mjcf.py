"""Independent cross-check of the CasADi model against MuJoCo.

MuJoCo computes M (CRBA), the bias C q' + G (RNE) and the tip position
from an MJCF that casmm writes from the same RobotParams, with code nobody
here wrote. Agreement is required to 1e-9 relative; double-precision
round-off in either implementation is ~1e-15, so 1e-9 only leaves room for
the sensor's point-mass stand-in inertia (1e-15 kg m^2).
"""

import numpy as np
import pytest

from casmm import MobileManipulator, RobotParams
from casmm.engine.mjcf import mjcf_numbers, planar_mjcf
from casmm.errors import ConfigError
from tests.helpers import random_states

mujoco = pytest.importorskip("mujoco", reason="the engine cross-check needs `pip install mujoco` (test extra)")

pytestmark = pytest.mark.engine
REL_TOL = 1e-9

# Paper values, and a set with unequal, physically valid link inertias so a
# swapped axis convention between the two descriptions cannot hide.
PARAM_SETS = {
    "paper": RobotParams.paper(),
    "asymmetric": RobotParams.paper().replace(I_1_xx=0.05, I_1_yy=0.045, I_1_zz=0.01, I_2_xx=0.009,
                                              I_2_yy=0.008, I_2_zz=0.002, I_p_xx=0.2, I_p_yy=0.3,
                                              d=0.13, z_arm=0.2, m_sensor=0.2),
}


def _rel(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-12)


def _mj(xml, q, qd):
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = q, qd
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    return M, d.qfrc_bias.copy(), d.site("tip").xpos.copy()


@pytest.mark.parametrize("name", PARAM_SETS)
def test_planar_model_matches_mujoco(name, rng):
    # no wheel coordinates in this description, so no wheel spin energy (I_w_zz = 0)
    params = PARAM_SETS[name].replace(I_w_zz=0.0)
    mm = MobileManipulator(params)
    xml = planar_mjcf(params)
    for q, _ in random_states(rng, 20):
        qd = rng.uniform(-2, 2, 5)  # any velocity: eq. (1) holds off the constraint manifold too
        M_mj, bias_mj, tip_mj = _mj(xml, q, qd)
        assert _rel(mm.mass_matrix(q), M_mj) < REL_TOL
        assert _rel(mm.coriolis(q, qd) @ qd + mm.gravity(q), bias_mj) < REL_TOL
        X = mm.ee_position(q)
        assert _rel(np.array([X[2], X[0], X[1]]), tip_mj) < REL_TOL


def _S7(q, nu, p):
    """q7' = S7 nu for q7 = (x, y, th, phi_L, phi_R, th1, th2), written from the rolling relations."""
    th = q[2]
    def rows(th):
        c, s = np.cos(th), np.sin(th)
        a = p.r_w / 2
        b = p.r_w / (2 * p.l)
        S = np.zeros((7, 4))
        S[0, :2] = [a * c + p.d * b * s, a * c - p.d * b * s]
        S[1, :2] = [a * s - p.d * b * c, a * s + p.d * b * c]
        S[2, :2] = [-b, b]
        S[3, 0] = S[4, 1] = S[5, 2] = S[6, 3] = 1.0
        return S
    S = rows(th)
    thd = S[2] @ nu
    h = 1e-7  # S7 depends on theta only: Sdot = dS/dth * th', central difference
    Sdot = (rows(th + h) - rows(th - h)) / (2 * h) * thd
    return S, Sdot


@pytest.mark.parametrize("name", PARAM_SETS)
def test_wheel_spin_folded_into_M_matches_wheeled_mujoco(name, rng):
    """casmm puts the wheels' spin energy into M(q) through the rolling constraint;
    MuJoCo with real wheel joints, projected by S7, must give the same M_j and bias."""
    params = PARAM_SETS[name].replace(f_1=0.0, f_2=0.0)
    mm = MobileManipulator(params)
    xml = planar_mjcf(params, wheels=True)
    for q, nu in random_states(rng, 20):
        S7, S7dot = _S7(q, nu, params)
        q7 = np.r_[q[:3], rng.uniform(-3, 3, 2), q[3:]]
        M7, bias7, _ = _mj(xml, q7, S7 @ nu)
        js = mm.joint_space(q, nu)
        assert _rel(js["M_j"], S7.T @ M7 @ S7) < REL_TOL
        # Sdot by central differences has ~1e-9 relative error of its own
        assert _rel(js["C_j"] @ nu + js["N_j"], S7.T @ (M7 @ S7dot @ nu + bias7)) < 1e-7


def test_numbers_are_written_at_full_precision():
    """The engine must read the very floats casmm uses: repr, not a rounded format."""
    x = 0.1 + 0.2
    assert mjcf_numbers(x, 1, -2.5e-17) == f"{x!r} 1.0 -2.5e-17"
    assert float(mjcf_numbers(x)) == x


def test_wheeled_description_rejects_wheels_heavier_than_the_platform():
    with pytest.raises(ConfigError, match="RobotParams.m_w"):
        planar_mjcf(RobotParams.paper().replace(m_w=20.0), wheels=True)
