"""The engine loop's fast per-step reads (casmm.engine.checks.Probe) are the checks' formulas.

The checks themselves (state, slip, inertia, contact force) are tested against casmm's model in
test_scene.py; here the Probe, which reads the same quantities with its addresses looked up once,
must agree with them to round-off (1e-14 on states of order 1: a few ulps of the quaternion-to-
rotation arithmetic, which the two write differently).
"""

import numpy as np
import pytest

from casmm import RobotParams
from casmm.engine import (TIP_RADIUS, Probe, nonholonomic_slip, platform_tilt, rolling_scene_mjcf, set_state,
                          state_from_engine, tip_sensor_force, wall_contact)
from tests.helpers import random_states

mujoco = pytest.importorskip("mujoco", reason="the engine checks need `pip install mujoco` (test extra)")

pytestmark = pytest.mark.engine

P = RobotParams.paper()


def test_probe_state_agrees_with_the_checks(rng):
    m = mujoco.MjModel.from_xml_string(rolling_scene_mjcf(P, surface_x=2.0 + TIP_RADIUS))
    d = mujoco.MjData(m)
    probe = Probe(m, P)
    for q, nu in random_states(rng, 3):
        set_state(m, d, P, q, nu)
        d.ctrl[:] = rng.uniform(-2, 2, 4)
        for _ in range(5):
            mujoco.mj_step(m, d)
        mujoco.mj_forward(m, d)
        q_c, nu_c, _ = state_from_engine(m, d)
        s = nonholonomic_slip(m, d, P)
        tilt = platform_tilt(m, d)
        q_p, nu_p, lat, lon, v, om, tilt_p, z_p = probe.state(d)
        assert np.allclose(q_p, q_c, atol=1e-14) and np.allclose(nu_p, nu_c, atol=1e-14)
        assert np.allclose([lat, lon, v, om], [s["lateral"], s["longitudinal"], s["v"], s["omega"]], atol=1e-13)
        assert tilt_p == pytest.approx(tilt["tilt"], abs=1e-12) and z_p == tilt["z"]


def test_probe_contact_and_sensor_force_agree_with_the_checks():
    """A tip pressed 0.2 mm into the wall: the contact force, penetration and the sensor's x force."""
    m0 = mujoco.MjModel.from_xml_string(rolling_scene_mjcf(P, surface_x=2.0 + TIP_RADIUS))
    d0 = mujoco.MjData(m0)
    set_state(m0, d0, P, [1.2, 0.0, 0.0, 0.0, 0.0])
    tip_x = d0.site_xpos[m0.site("tip").id][0]
    m = mujoco.MjModel.from_xml_string(rolling_scene_mjcf(P, surface_x=tip_x + TIP_RADIUS - 2e-4))
    d = mujoco.MjData(m)
    set_state(m, d, P, [1.2, 0.0, 0.0, 0.0, 0.0])
    wc = wall_contact(m, d)
    probe = Probe(m, P)
    lam, pen, n = probe.wall_contact(d)
    assert wc["n_contacts"] == n >= 1 and wc["lambda_h"] > 0
    assert lam == pytest.approx(wc["lambda_h"], rel=1e-12) and pen == pytest.approx(wc["penetration"], rel=1e-12)
    assert probe.sensor_force(d) == pytest.approx(tip_sensor_force(m, d)[0], rel=1e-12, abs=1e-15)
    # away from the wall: no contact
    set_state(m, d, P, [0.0, 0.0, 0.0, 0.0, 0.0])
    assert probe.wall_contact(d) == (0.0, 0.0, 0)


def test_probe_without_a_wall_reports_no_contact():
    m = mujoco.MjModel.from_xml_string(rolling_scene_mjcf(P, surface_x=None))
    d = mujoco.MjData(m)
    set_state(m, d, P, [0.0, 0.0, 0.0, 0.0, 0.0])
    assert Probe(m, P).wall_contact(d) == (0.0, 0.0, 0)
