"""The engine study's numbers (casmm.engine.validation) against independent computations.

Each quantity is recomputed here from the logs in the most direct way (numpy differences,
means, the wheel kinematics) on a short engine run and a CasADi run, and on synthetic runs with
known answers; equality is exact or round-off.
"""

from types import SimpleNamespace

import numpy as np
import pytest

from casmm import RobotParams
from casmm.control import make_controller
from casmm.engine.validation import (EARLY_END, FREE_MOTION_WINDOW, platform_velocity, torque_residuals,
                                     validation_metrics)
from casmm.loop import ClosedLoop, SimOptions, compute_metrics
from casmm.scenario import Scenario

mujoco = pytest.importorskip("mujoco", reason="the engine study needs `pip install mujoco` (test extra)")

from casmm.engine.loop import run_engine

pytestmark = pytest.mark.engine

P = RobotParams.paper()


@pytest.fixture(scope="module")
def cascade_run():
    """Cascade mode, 3.1 s: free motion, the saturated start and the first contact."""
    return run_engine("cascade", 1, duration=3.1)


def test_engine_row(cascade_run):
    r = cascade_run
    m = validation_metrics(r, None)
    base = r.metrics()
    assert all(m[k] == base[k] for k in base if k not in ("wall_s", "real_time_factor"))
    assert m["completed_s"] == pytest.approx(3.1) and m["failure"] is None
    touch = r.t[r.engine_contact > 0.5]
    assert m["first_contact_s"] == touch[0] and 2.8 < touch[0] < 3.0
    acc = np.diff(r.v) / r.dt
    t0 = r.t[:-1]
    free = (t0 >= FREE_MOTION_WINDOW[0]) & (t0 < FREE_MOTION_WINDOW[1])
    assert m["max_accel"] == np.abs(acc).max() and m["max_accel_free"] == np.abs(acc[free]).max()
    assert m["max_alpha_cmd"] == np.abs(np.diff(r.omega_cmd) / r.dt).max()
    assert m["max_accel_cmd"] <= 2.5 + 1e-9                     # the limiter (test_loop.py)
    err = (r.X_d - r.X_T)[r.t < EARLY_END]
    assert np.allclose(m["rmse_p_0_7"], np.sqrt((err ** 2).mean(axis=0))[[2, 0, 1]], rtol=1e-14)
    assert m["max_arm_velocity"] == np.abs(r.nu[:, 2:]).max()


def test_torque_row_has_no_commanded_acceleration():
    m = validation_metrics(run_engine("torque", 1, duration=1.2), "stopped")
    assert np.isnan(m["max_accel_cmd"]) and np.isnan(m["max_alpha_cmd"]) and m["failure"] == "stopped"
    assert np.isnan(m["first_contact_s"])                        # the tip is far from the wall at 1.2 s


def test_casadi_row():
    res = ClosedLoop(make_controller("robust"), Scenario.paper(1), SimOptions()).run("vm")
    m = validation_metrics(res, None)
    base = compute_metrics(res)
    assert all(m[k] == base[k] for k in base)
    assert m["max_slip"] == np.abs(res.nonholonomic).max() < 1e-12           # (39) by construction
    assert m["max_penetration"] == max(0.0, -res.Theta.min()) > 1e-3         # no wall before T1
    assert m["contact_lost_s"] == 0.0 and m["completed_s"] == pytest.approx(12.0)
    assert "first_contact_s" not in m


def test_platform_velocity_of_wheel_rates():
    """Straight ahead at 1 rad/s per wheel: v = r_w; opposite wheels: omega = r_w / l."""
    res = SimpleNamespace(nu=np.array([[1.0, 1.0, 0.0, 0.0], [-1.0, 1.0, 0.0, 0.0]]))
    v, w = platform_velocity(res, P)
    assert np.allclose(v, [P.r_w, 0.0]) and np.allclose(w, [0.0, P.r_w / P.l])


def test_platform_velocity_of_an_engine_run_is_measured(cascade_run):
    v, w = platform_velocity(cascade_run)
    assert v is cascade_run.v and w is cascade_run.omega


def test_torque_residuals_known_answer():
    """Applied 2 N m against a model of 0 in free motion, 1 N m residual in contact, last step out."""
    t = np.arange(10) * 0.1
    contact = (t >= 0.7).astype(float)
    tau = np.where(contact[:, None] > 0.5, 1.0, 2.0) * np.ones((10, 4))
    res = SimpleNamespace(t=t, contact=contact, tau=tau, model_torques=lambda surface: np.zeros((10, 4)))
    r = torque_residuals(res, None)
    assert r["free"] == [2.0] * 4 and r["contact"] == [1.0] * 4 and r["applied_free"] == [2.0] * 4
    res.contact = np.zeros(10)
    res.t = t * 0.01                                             # all before RESIDUAL_START
    r = torque_residuals(res, None)
    assert all(np.isnan(r["free"])) and all(np.isnan(r["contact"]))
