"""casmm's controller in closed loop with the rolling MuJoCo scene (casmm.engine.loop).

The same controller Function drives both simulators (checked against ClosedLoop's stage), the
torque mode tracks position and force, the cascade mode respects its limits, casmm's inverse
dynamics explains the engine's measured torques, and the CLI reports cleanly. Bounds are
stated next to each assertion with their reason; docs/engine.md ("Closed loops") has the
measured numbers. About 6 s of simulated time in total.
"""

import json
import sys
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from casmm import RobotParams
from casmm.cli import main
from casmm.control import make_controller
from casmm.control.function import controller_function
from casmm.control.gains import Gains
from casmm.engine import mass_model_difference, state_from_engine
from casmm.loop import METRIC_KEYS, SELF_MOTION_KEYS, ClosedLoop, SimOptions
from casmm.model.surfaces import Plane
from casmm.scenario import DESIRED_OUTPUTS, Scenario, trajectory_function
from tests.helpers import random_states

mujoco = pytest.importorskip("mujoco", reason="the engine loop needs `pip install mujoco` (test extra)")

from casmm.engine.cascade import cascade_step, model_rate_function
from casmm.engine.loop import (CascadeSettings, EngineDiverged, EngineLoop, EngineOptions, engine_failure, run_engine,
                               unwrap_heading)

pytestmark = pytest.mark.engine

P = RobotParams.paper()
SURFACE = Plane(2.0)


@pytest.fixture(scope="module")
def torque_run():
    """Torque mode, defaults (1 kHz, algebraic force, actuator limits), condition 1, through contact onset."""
    return run_engine("torque", 1, duration=3.5)


# ----------------------------------------------------------------------------- one controller
@pytest.mark.parametrize("name", ["robust", "model-based"])
def test_controller_function_is_the_one_closed_loop_integrates(name, rng):
    """Same tau (and xc_dot) at the same state: the engine loop's Function against ClosedLoop's stage.

    The stage solves the force loop with its plant; feeding the engine Function the stage's own
    lambda_h and the plant's measured (q, nu) must give the stage's torque to round-off.
    """
    from casmm.scenario.disturbances import disturbance_signals

    ctrl = make_controller(name)
    sc = Scenario.paper(1)
    loop = ClosedLoop(ctrl, sc, SimOptions(plant="task"))
    F = controller_function(ctrl, sc)
    inp = loop.inputs()
    ref_fn = trajectory_function(sc.trajectory, sc.surface)
    for (q, nu), t, contact in zip(random_states(rng, 6), (0.3, 1.7, 3.2, 5.0, 8.9, 10.4), (0, 0, 1, 1, 1, 0)):
        q[4] = np.clip(q[4], -0.8, 0.8)
        xp = loop.plant.initial_state(q, nu, inp["p_plant"])
        xc = rng.uniform(-0.05, 0.05, ctrl.n_xc)
        x = np.r_[xp, xc, 0.0, contact]
        r = dict(zip(DESIRED_OUTPUTS, ref_fn(t)))
        # the stage's reference row: REF_KEYS, then the disturbance's sin(w t) (tabulated with it)
        ref = np.concatenate([r[k].full().ravel() for k in ("u_d", "udot_d", "uddot_d", "lambda_d")]
                             + [np.asarray(disturbance_signals(t)).ravel()])
        xdot, lam, tau = loop.stage(x, t, ref, inp["g"], inp["p_ctrl"], inp["p_plant"], inp["scales"], contact)
        q_m, nu_m = (ca.evalf(v).full().ravel() for v in loop.plant.measure(xp, inp["p_plant"]))
        tau_e, xcd_e = F(t, q_m, nu_m, xc, lam, contact, inp["g"], inp["p_ctrl"])
        scale = max(1.0, float(np.abs(tau.full()).max()))
        assert np.abs(tau_e.full() - tau.full()).max() <= 1e-10 * scale
        npl = loop.plant.n_x
        assert np.allclose(xcd_e.full().ravel(), xdot.full().ravel()[npl:npl + ctrl.n_xc], atol=1e-12)


# ----------------------------------------------------------------------------- the stages of a step
def _started(opts=None, duration=0.05):
    loop = EngineLoop(make_controller("robust"), Scenario.paper(1), opts)
    t_grid = np.arange(int(round(duration / loop.dt_control))) * loop.dt_control
    return loop, loop._start(mujoco, t_grid, None)


@pytest.mark.parametrize("mode", ["torque", "cascade"])
def test_run_is_start_then_steps(mode):
    """run() is _start, _step per control step and _result: the same logs, bit for bit."""
    loop, run = _started(EngineOptions(mode=mode), 0.03)
    for k in range(30):
        assert loop._step(mujoco, run, k) is None
    ref = loop.run(0.03)
    for name, col in run.logs.items():
        if name not in ("u", "Theta", "gap_before", "vn_before"):          # added by _result
            assert np.array_equal(col[:, 0] if col.shape[1] == 1 else col, ref.data[name], equal_nan=True), name


def test_start_places_the_engine_at_the_initial_state():
    loop, run = _started()
    sc = loop.scenario
    q, nu, _ = state_from_engine(run.m, run.d)
    assert np.allclose(q, sc.initial.q0, atol=1e-12) and np.allclose(nu, sc.initial.nu0, atol=1e-12)
    assert np.array_equal(run.logs["t"][:, 0], np.arange(50) * loop.dt_control)
    assert np.isnan(run.logs["tau"]).all()                      # nothing measured yet
    assert np.array_equal(run.e0, np.zeros(3)) and run.lam_last == 0.0


def test_plant_stage_imposes_the_true_plant():
    """Condition 1's perturbed masses and arm damping in the model, d_ext as applied forces."""
    from casmm.params import PARAM_NAMES

    loop, run = _started(duration=0.6)
    k = 500
    run.plant.apply(run.d, k)
    pt, dk, m = run.logs["p_true"][k], run.logs["d_ext"][k], run.m
    i = PARAM_NAMES.index
    assert not np.array_equal(pt, P.vector())                              # perturbed at 0.5 s
    assert m.body_mass[m.body("link1").id] == pt[i("m_1")] and m.body_mass[m.body("link2").id] == pt[i("m_2")]
    assert m.body_subtreemass[0] == pytest.approx(m.body_mass.sum(), rel=1e-14)
    dofs = [int(m.jnt_dofadr[m.joint(j).id]) for j in ("theta_1", "theta_2")]
    assert np.array_equal(m.dof_damping[dofs], pt[[i("f_1"), i("f_2")]])
    assert np.array_equal(run.d.qfrc_applied[dofs], -dk[3:5])
    assert np.array_equal(run.d.xfrc_applied[m.body("platform").id], [-dk[0], -dk[1], 0, 0, 0, -dk[2]])


def test_measure_reads_the_engine_after_step1():
    """The state the controller gets is the engine's at t_k (checks' formulas), noise seeded."""
    loop, run = _started()
    meas = loop._measure(mujoco, run)
    q, nu, _ = state_from_engine(run.m, run.d)
    assert np.allclose(meas.q, q, atol=1e-14) and np.allclose(meas.nu, nu, atol=1e-14)
    assert meas.q_meas is meas.q and meas.n_contacts == 0
    assert np.array_equal(meas.tip, run.d.site_xpos[run.m.site("tip").id])
    noisy = [_started(EngineOptions(noise_q=1e-3, seed=5)) for _ in range(2)]
    m1, m2 = (lp._measure(mujoco, r) for lp, r in noisy)
    assert np.array_equal(m1.q_meas, m2.q_meas) and 0 < np.abs(m1.q_meas - m1.q).max() < 6e-3


def test_heading_unwraps_across_pi():
    th, turns = unwrap_heading(3.1, None, 0.0)
    assert (th, turns) == (3.1, 0.0)
    th, turns = unwrap_heading(-3.1, 3.1, turns)                  # crossed +pi going up
    assert turns == pytest.approx(2 * np.pi) and th == pytest.approx(2 * np.pi - 3.1)
    th, turns = unwrap_heading(3.1, -3.1, turns)                  # and back
    assert turns == pytest.approx(0.0, abs=1e-15) and th == pytest.approx(3.1)


def test_actuate_torque_mode_saturates_and_cascade_mode_is_the_cascade():
    loop, run = _started()
    meas = loop._measure(mujoco, run)
    lam, iters, split = loop._control(mujoco, run, meas, 0.0, 0.0)
    act = loop._actuate(run, meas, lam, split)
    assert iters == 0 and np.abs(act.tau_ctrl).max() > 10          # the paper's start asks for ~125 N m
    assert np.array_equal(act.tau, np.clip(act.tau_ctrl, -run.lim, run.lim)) and act.cascade is None
    loop, run = _started(EngineOptions(mode="cascade"))
    meas = loop._measure(mujoco, run)
    lam, _, split = loop._control(mujoco, run, meas, 0.0, 0.0)
    act = loop._actuate(run, meas, lam, split)
    nudot = np.array(model_rate_function(SURFACE)(meas.q_meas, meas.nu_meas, act.tau_ctrl, lam, P.vector())
                     .full()).ravel()
    tau, nxt = cascade_step(loop.options.cascade, run.cascade, meas.q_meas, meas.nu_meas, nudot, loop.dt_control,
                            P.r_w, P.l, run.lim)
    assert np.allclose(act.tau, tau, atol=1e-9) and np.allclose(act.cascade.nu_cmd, nxt.nu_cmd, atol=1e-12)


def test_hold_runs_the_engine_over_one_control_period():
    loop, run = _started(EngineOptions(engine_substeps=2))
    meas = loop._measure(mujoco, run)
    t0 = run.d.time
    loop._hold(mujoco, run, 0, np.zeros(4), meas)
    assert run.d.time - t0 == pytest.approx(loop.dt_control, abs=1e-15)
    assert np.array_equal(run.d.ctrl, np.zeros(4))
    assert run.logs["lambda_h"][0, 0] == 0.0 and run.logs["engine_contact"][0, 0] == 0.0


def test_algebraic_force_is_the_force_the_engine_then_applies(torque_run):
    """In contact the controller's force is the fixed point: the engine's force under the torque
    computed from it. Bound 1e-7 N: the solve's 1e-8 N tolerance plus the final step re-solving
    the contact from another warm start (measured 1.9e-8 N)."""
    r = torque_run
    solved = r.force_iters > 0
    assert solved.sum() > 100 and np.median(r.force_iters[solved]) <= 6
    assert np.abs(r.lambda_meas[solved] - r.lambda_h[solved]).max() < 1e-7


def test_failure_reasons():
    class D:
        qpos, qvel = np.zeros(3), np.zeros(3)
    assert engine_failure(D, P, np.zeros(4), 0.0, P.z_cog) is None
    assert "left the floor" in engine_failure(D, P, np.zeros(4), 0.0, P.z_cog + 0.06)
    assert "tipped over" in engine_failure(D, P, np.zeros(4), 0.4, P.z_cog)
    assert "exploded" in engine_failure(D, P, np.full(4, 2e6), 0.0, P.z_cog)
    D.qvel = np.array([0.0, np.nan, 0.0])
    assert engine_failure(D, P, np.zeros(4), 0.0, P.z_cog) == "non-finite engine state"


# ----------------------------------------------------------------------------- torque mode
def test_torque_mode_tracks_position_and_force(torque_run):
    """Defaults, through the contact onset at T1 = 3 s.

    * Position: from 1.5 s on, the tip is within 1 cm of the desired point on every axis
      (measured 7.7 mm on Y^w, 2.5 mm on Z^w, 4.5 mm on X^w). The first 1.5 s are the
      saturated response to the 0.15 m initial error (the paper's 39 N m wheel torque is
      above the 4.6 N m traction limit, docs/engine.md), so they are not bounded here.
    * Contact: the tip touches the wall before T1 (the wall is real, the phase is scheduled)
      and stays on it, penetration < 0.2 mm (the compliant wall under a 0.5 N push: ~1e-5 m;
      the approach impact: 9e-5 m).
    * Force: |lambda_h - lambda_d| <= 5 mN in [3, 3.5) s (measured 0.3 mN). The algebraic
      force loop is solved to 1e-8 N; what remains is the 1 ms sampling of lambda_d (at most
      |lambda_d'| dt = 2.6 mN per step) and the wall's compliance, so 5 mN = 1 % of the 0.5 N
      amplitude is the bound.
    """
    r = torque_run
    assert r.failure is None and r.duration == pytest.approx(3.5)
    late = r.t >= 1.5
    err = np.abs(r.X_T - r.X_d)[late]
    assert err.max() < 0.01, err.max(axis=0)
    phase = r.contact > 0.5
    assert phase.any() and np.all(r.engine_contact[phase] > 0.5)
    assert 2.8 < r.t[np.argmax(r.engine_contact > 0.5)] <= 3.0
    assert r.penetration.max() < 2e-4
    assert np.abs(r.lambda_h - r.lambda_d)[phase].max() < 5e-3
    m = r.metrics()
    assert set(METRIC_KEYS) | {"max_slip", "max_penetration"} <= set(m)
    assert m["max_slip"] == pytest.approx(np.abs(r.nonholonomic).max())
    assert 0 < m["max_slip"] < 0.05          # slip happens (saturated start) and stays small


def test_model_torques_explain_the_measured_motion():
    """Fig. 11 check in free motion (1-2 s, after the saturated start).

    With casmm's own mass distribution (``lumped``) casmm's inverse dynamics of the measured
    motion is the applied torque to 2e-3 N m (what is left: floor compliance and the residual
    slip, 8e-4 m/s). With the physical wheels (``compensated``) the difference is the wheels'
    first-moment Coriolis term predicted by ``mass_model_difference`` (to the same 2e-3 N m).
    """
    for mass_model in ("lumped", "compensated"):
        r = run_engine("torque", 1, duration=2.0, mass_model=mass_model)
        resid = (r.tau - r.model_torques(SURFACE))[:-1]
        win = (r.t[:-1] >= 1.0)
        if mass_model == "compensated":
            pred = np.array([mass_model_difference(P, "compensated", nu)["C_j_nu"] for nu in r.nu[:-1][win]])
            assert np.abs(resid[win]).max() > 0.02          # the term is there ...
            resid = resid[win] - pred                        # ... and it is the predicted one
        else:
            resid = resid[win]
        assert np.abs(resid).max() < 2e-3, (mass_model, np.abs(resid).max(axis=0))


def test_paper_torques_without_actuator_limits_throw_the_robot_over():
    """Table 5's gains ask for 39 N m per wheel and -125 N m at joint 2 at t = 0: the wheels spin
    and the robot leaves the floor within 0.3 s (measured: 0.215 s)."""
    with pytest.raises(EngineDiverged, match="left the floor|tipped over") as info:
        run_engine("torque", 1, duration=1.0, torque_limit=None)
    assert info.value.result.duration < 0.3


def test_delayed_force_with_the_paper_force_gain_is_unstable():
    """K_lambda = 12250 on a one-step-old force: the loop pole is -d K_lambda ~ -1e4 (MuJoCo passes
    d ~ 0.95 of a push to the contact force within the step), so the run fails soon after the
    contact onset (measured 3.45 s) while the same settings with the algebraic force do not."""
    with pytest.raises(EngineDiverged) as info:
        run_engine("torque", 1, duration=3.8, force_measurement="delayed")
    r = info.value.result
    assert 2.9 < r.duration < 3.8
    # delayed: what the controller measured is the force of the previous engine step, exactly
    assert np.array_equal(r.lambda_meas[1:], r.lambda_h[:-1]) and r.lambda_h.max() > 1.0


def test_delayed_force_is_stable_with_a_small_force_gain():
    """K_lambda = 0.5 puts the delayed loop's pole at -0.47: the tip stays on the wall through
    [3, 3.6) s and the force stays bounded (< 5 N after the 28 N impact step at 2.92 s). It does
    not track: without the high gain, what the law leaves uncompensated in the wall's direction
    enters the force divided by 1 + K_lambda only (measured error ~2.6 N at 3.6 s; the study's
    table has the full run)."""
    gains = replace(Gains.paper(), K_lambda=(0.5,))
    r = EngineLoop(make_controller("robust", gains), Scenario.paper(1),
                   EngineOptions(force_measurement="delayed")).run(3.6)
    phase = r.contact > 0.5
    assert r.failure is None and np.mean(r.engine_contact[phase] > 0.5) > 0.9
    assert np.all(np.isfinite(r.lambda_h)) and r.lambda_h[phase].max() < 5.0


# ----------------------------------------------------------------------------- cascade mode
def test_cascade_respects_its_limits():
    """Free motion (0-2.5 s), Section 5 limits.

    * The commanded platform accelerations (after the rate limiter) never exceed 2.5 m/s^2 and
      3.5 rad/s^2 (to round-off).
    * The measured arm joint velocities never exceed 20 rad/s (measured 13 rad/s).
    * The measured platform accelerations stay within the limits from 1 s on (measured 0.48 m/s^2
      and 2.0 rad/s^2 at 1 ms differences). Before that they do not, and the test says so: the
      arm's reaction (±10 N m, saturated by the 0.15 m initial error) and the wheel slip act
      on the platform, which a 3 N m wheel servo cannot reject; the limiter bounds what is
      commanded, not what the floor and the arm do (docs/engine.md).
    """
    r = run_engine("cascade", 1, duration=2.5)
    a = r.platform_accelerations()
    assert np.nanmax(np.abs(a["linear_cmd"])) <= 2.5 + 1e-9
    assert np.nanmax(np.abs(a["angular_cmd"])) <= 3.5 + 1e-9
    assert np.abs(r.nu[:, 2:]).max() <= 20.0
    late = a["t"] >= 1.0
    assert np.abs(a["linear"][late]).max() <= 2.5 and np.abs(a["angular"][late]).max() <= 3.5
    assert np.abs(a["angular"][~late]).max() > 3.5          # the transient described above
    err = np.abs(r.X_T - r.X_d)[r.t >= 1.5]
    assert err.max() < 0.02


def test_cascade_arm_velocity_limit_binds():
    """A 3 rad/s arm limit that the task needs to exceed: the command is clipped at 3 rad/s and the
    measured velocity stays within 3 + 2 N m / k_soft = 3.2 rad/s (ROS's soft limit lets the joint
    exceed by |gravity + coupling torque| / k_velocity; measured 3.11 rad/s)."""
    opts = EngineOptions(mode="cascade", cascade=CascadeSettings(arm_velocity_limit=3.0))
    r = EngineLoop(make_controller("robust"), Scenario.paper(1), opts).run(1.0)
    assert np.nanmax(np.abs(r.nu_cmd[:, 2:])) == pytest.approx(3.0)
    assert np.abs(r.nu[:, 2:]).max() <= 3.0 + 2.0 / opts.cascade.soft_limit_gain


def test_half_linear_command_halves_the_platform_command():
    opts = EngineOptions(mode="cascade", cascade=CascadeSettings(linear_command_scale=0.5))
    r = EngineLoop(make_controller("robust"), Scenario.paper(1), opts).run(0.6)
    # the command state (anti-windup) is the limited command divided by the scale
    v_state = P.r_w * (r.nu_cmd[:, 0] + r.nu_cmd[:, 1]) / 2
    assert np.allclose(r.v_cmd, 0.5 * v_state, atol=1e-12)


# ----------------------------------------------------------------------------- options, noise, CLI
def test_noise_is_seeded():
    kw = dict(noise_q=1e-4, noise_nu=1e-3, noise_force=0.0)
    a = run_engine("torque", 1, duration=0.2, seed=3, **kw)
    b = run_engine("torque", 1, duration=0.2, seed=3, **kw)
    c = run_engine("torque", 1, duration=0.2, seed=4, **kw)
    assert np.array_equal(a.tau, b.tau) and not np.array_equal(a.tau, c.tau)


@pytest.mark.parametrize("kw,match", [
    ({"mode": "velocity"}, "EngineOptions.mode"),
    ({"force_measurement": "filtered"}, "EngineOptions.force_measurement"),
    ({"control_substeps": 0}, "EngineOptions.control_substeps"),
    ({"torque_limit": (1, 2, 3)}, "EngineOptions.torque_limit"),
    ({"noise_q": -1.0}, "EngineOptions.noise_q"),
])
def test_bad_options_are_rejected(kw, match):
    with pytest.raises(ValueError, match=match):
        EngineOptions(**kw)


def test_surface_the_scene_cannot_build_is_rejected():
    """Plane, TiltedPlane and Cylinder are walls of the scene (tests/engine/test_surfaces_scene.py); any
    other Surface type is one ConfigError line naming it."""
    from casmm.model.surfaces import Cylinder, Surface

    class Paraboloid(Surface):
        pass

    with pytest.raises(ValueError, match="got Paraboloid$"):
        EngineLoop(make_controller("robust"), replace(Scenario.paper(1), surface=Paraboloid()))
    EngineLoop(make_controller("robust"), replace(Scenario.paper(1), surface=Cylinder()))     # accepted


def test_engine_cli_json_has_the_simulate_keys_plus_slip_and_penetration(capsys):
    assert main(["engine", "--mode", "torque", "--duration", "0.3", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert (data.pop("schema"), data.pop("casmm_version")[:1].isdigit()) == ("casmm-engine-1", True)
    run = data.pop("run")   # what produced the numbers: the design, gains, scenario and options
    assert run["design"]["name"] == "paper" and run["backend"] == "mujoco" and run["horizon_s"] == 0.3
    assert list(data) == list(METRIC_KEYS) + ["max_slip", "max_penetration"] + list(SELF_MOTION_KEYS)
    assert all(np.isfinite(v) for v in data.values())


def test_engine_cli_null_space_option_reaches_the_loop(capsys):
    """--null-space damp changes the run (the term is in the controller Function the engine calls)."""
    runs = {}
    for mode in ("off", "damp"):
        assert main(["engine", "--duration", "0.3", "--json", "--null-space", mode]) == 0
        runs[mode] = json.loads(capsys.readouterr().out)
    assert runs["damp"]["heading_range"] != runs["off"]["heading_range"]


# ----------------------------------------------------------------------------- null space (issue 12)
@pytest.fixture(scope="module")
def task_plant_run():
    """CasADi's task plant (14), condition 1: no null space, so its heading is the one the task asks for."""
    return ClosedLoop(make_controller("robust"), Scenario.paper(1)).run()


def _heading_runs(mode, duration):
    from casmm.control.null_space import with_null_space

    return {ns: EngineLoop(with_null_space(make_controller("robust"), ns), Scenario.paper(1),
                           EngineOptions(mode=mode)).run(duration) for ns in ("off", "damp")}


def test_heading_deviation_measures_the_heading_against_a_reference(task_plant_run):
    from casmm.engine.validation import heading_deviation

    same = heading_deviation(task_plant_run, task_plant_run)
    assert same == {"rms_heading_deviation": 0.0, "max_heading_deviation": 0.0}
    r = run_engine("torque", 1, duration=0.2)
    dev = heading_deviation(r, task_plant_run)
    d = r.q[:200, 2] - task_plant_run.q[:200, 2]
    assert dev["max_heading_deviation"] == pytest.approx(np.abs(d).max(), rel=1e-12)
    assert dev["rms_heading_deviation"] == pytest.approx(np.sqrt(np.mean(d ** 2)), rel=1e-12)


#: The engine's heading does not drift as the joint plant's does (19.6 rad there): without the term its
#: range over 12 s is 3.62 (torque) / 3.47 rad (cascade) against the task plant's 3.38, so the issue's
#: "heading range drops >= 3x" cannot hold in the engine. What the term removes is the heading's excursion
#: from the task plant's heading; measured (12 s): RMS 0.365 -> 0.038 rad torque (9.7x), 0.374 -> 0.057 rad
#: cascade (6.5x); over the first 6 s in torque mode 0.312 -> 0.051 rad (6.1x).
HEADING_EXCURSION_RATIO = 3.0


def test_null_space_term_removes_the_heading_excursion_in_torque_mode(task_plant_run):
    """6 s in torque mode (through contact onset): the RMS of heading minus the task plant's falls >= 3x,
    and the heading range does not grow."""
    from casmm.engine.validation import heading_deviation

    runs = _heading_runs("torque", 6.0)
    dev = {ns: heading_deviation(r, task_plant_run)["rms_heading_deviation"] for ns, r in runs.items()}
    assert dev["off"] >= HEADING_EXCURSION_RATIO * dev["damp"], dev
    m = {ns: r.metrics() for ns, r in runs.items()}
    assert m["damp"]["heading_range"] <= m["off"]["heading_range"]
    assert all(r.failure is None for r in runs.values())


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["torque", "cascade"])
def test_null_space_term_in_the_engine_over_the_whole_run(mode, task_plant_run):
    """Condition 1, 12 s (studies/engine_validation.py has the rows): RMS heading excursion >= 3x smaller,
    heading range within 0.5 % of the task plant's (its tracking lag), position and force still tracked."""
    from casmm.engine.validation import heading_deviation

    runs = _heading_runs(mode, None)
    dev = {ns: heading_deviation(r, task_plant_run)["rms_heading_deviation"] for ns, r in runs.items()}
    assert dev["off"] >= HEADING_EXCURSION_RATIO * dev["damp"], dev
    m = {ns: r.metrics() for ns, r in runs.items()}
    task = task_plant_run.metrics()
    assert m["damp"]["heading_range"] <= min(m["off"]["heading_range"], 1.005 * task["heading_range"])
    for k in ("rmse_x", "rmse_y", "rmse_z"):
        assert m["damp"][k] < 0.05, k          # the engine's tracking without the term: 0.010-0.035 m


def test_engine_cli_help(capsys):
    assert main(["engine", "--help"]) == 0      # main returns the status (docs/cli.md)
    out = capsys.readouterr().out
    assert "--mode {torque,cascade}" in out and "--gains FILE" in out and "--json" in out


@pytest.mark.parametrize("argv,match", [
    (["engine", "--mode", "velocity"], "invalid choice: 'velocity'"),
    (["engine", "--condition", "3"], "--condition 3: 3 is not one of the design's conditions"),
    (["engine", "--duration", "-1"], "--duration"),
    (["engine", "--control-rate", "1500"], "--control-rate"),
    (["engine", "--gains", "/nonexistent/g.json"], "not found"),
    (["engine", "--null-space", "spin"], "invalid choice: 'spin'"),
    (["engine", "--k-psi", "1"], "--k-psi: the null-space term is off"),
])
def test_engine_cli_bad_input_is_one_line_error(argv, match, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and match in err


def test_engine_cli_failure_is_one_line_error(capsys):
    assert main(["engine", "--force-measurement", "delayed", "--duration", "3.8"]) == 3   # numerical failure
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "engine run failed at t =" in err and "docs/engine.md" in err


def test_engine_cli_without_mujoco_is_a_clear_error(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "mujoco", None)       # import mujoco now raises ImportError
    assert main(["engine", "--json"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "needs MuJoCo" in err and "pip install mujoco" in err
