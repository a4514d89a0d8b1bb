"""The cascade's command model and arm anti-windup (issue 13): ``CascadeSettings.command_torque``,
``CascadeSettings.arm_anti_windup``, the gains file's ``"cascade"`` section and the CLI options.

Known answers: "limited" evaluates the model rate at the clipped torque (the arm command moves by
exactly ``dt * rate(clip(tau_c))``), "commanded" is the old arithmetic bit for bit, the clamp keeps
the angle command within ``torque_limit / Kp`` of the measured angle. One 12 s MuJoCo run checks the
issue's claim for the hand gains in condition 2 (simulated).
"""

import argparse
import json
from dataclasses import replace

import numpy as np
import pytest

from casmm import RobotParams
from casmm.cli import main
from casmm.control import make_controller
from casmm.control.gains import Gains, SensorModel
from casmm.engine.cascade import (
    CASCADE_KEY,
    COMMAND_TORQUES,
    CascadeSettings,
    cascade_step,
    clamp_angle_command,
    initial_cascade_state,
    model_rate_function,
    rate_torque,
)
from casmm.engine.loop import EngineLoop, EngineOptions
from casmm.errors import ConfigError
from casmm.scenario import Scenario

P = RobotParams.paper()
LIM = np.array([3.0, 3.0, 10.0, 10.0])
#: The embedded study's hand gains (casmm.theory.synthesis.sampled.HAND_GAINS) and its 20 ms filter.
HAND = replace(Gains.paper(), k=(Gains.paper().k[0], Gains.paper().k[1], 200.0), K_lambda=(1.1,))
HAND_TAU_F = 0.020


# ----------------------------------------------------------------------------- settings
@pytest.mark.parametrize("kw,match", [({"command_torque": "clipped"},
                                       r"command_torque: expected one of 'commanded', 'limited', got 'clipped'"),
                                      ({"command_torque": None}, "command_torque"),
                                      ({"arm_anti_windup": "yes"}, "arm_anti_windup: expected true or false"),
                                      ({"arm_anti_windup": 1}, "arm_anti_windup")])
def test_bad_command_settings_are_rejected(kw, match):
    with pytest.raises(ConfigError, match=match):
        CascadeSettings(**kw)


def test_default_is_the_original_cascade():
    s = CascadeSettings()
    assert COMMAND_TORQUES == ("commanded", "limited")
    assert s.command_torque == "commanded" and s.arm_anti_windup is False


def test_section_round_trip_and_errors():
    s = CascadeSettings(command_torque="limited", arm_anti_windup=True)
    assert CascadeSettings.from_dict(s.to_dict()) == s
    assert CascadeSettings.from_dict({}) == CascadeSettings()
    assert CascadeSettings.from_dict({"arm_anti_windup": True}) == CascadeSettings(arm_anti_windup=True)
    stiff = CascadeSettings(arm_anti_windup=True, arm_pid=(200.0, 1000.0, 4.24))
    assert CascadeSettings.from_dict(stiff.to_dict()) == stiff and stiff.to_dict()["arm_pid"] == [200.0, 1000.0, 4.24]
    assert CascadeSettings.from_dict({"arm_pid": [200, 1000, 4]}).arm_pid == (200.0, 1000.0, 4.0)
    for bad, match in [([], "cascade: expected a JSON object"), ({"wheel_pid": [1, 2, 3]}, r"unknown key\(s\)"),
                       ({"command_torque": "max"}, "cascade.command_torque: expected one of"),
                       ({"arm_anti_windup": "true"}, "cascade.arm_anti_windup: expected true or false"),
                       ({"arm_pid": [200, 1000]}, r"cascade.arm_pid: expected \[Kp, Ki, Kd\]"),
                       ({"arm_pid": [200, -1, 4]}, "cascade.arm_pid: expected"),
                       ({"arm_pid": [200, "NaN", 4]}, "cascade.arm_pid: expected"),
                       ({"arm_pid": [True, 1, 4]}, "cascade.arm_pid: expected")]:
        with pytest.raises(ConfigError, match=match):
            CascadeSettings.from_dict(bad, CASCADE_KEY)


# ----------------------------------------------------------------------------- pure pieces
def test_rate_torque():
    tau_c = np.array([39.0, -7.0, -78.0, 5.0])
    assert rate_torque(CascadeSettings(), tau_c, LIM) is tau_c              # the same array: arithmetic unchanged
    assert np.array_equal(rate_torque(CascadeSettings(command_torque="limited"), tau_c, LIM), [3.0, -3.0, -10.0, 5.0])


def test_clamp_angle_command():
    th, w = clamp_angle_command(np.array([0.5, 0.02]), np.array([4.0, 1.0]), np.array([0.3, 0.0]),
                                np.array([0.7, 0.2]), np.array([0.1, 0.1]))
    assert np.allclose(th, [0.4, 0.02], atol=1e-15) and np.array_equal(w, [0.7, 1.0])   # joint 1 clamped only


def test_anti_windup_holds_the_angle_command_near_the_joint():
    """A wound-up angle command (1 rad ahead) and a huge model rate: with the clamp the command is
    within 10 N m / Kp = 0.1 rad of the joint and follows its rate; without it, it runs on."""
    state = replace(initial_cascade_state(np.zeros(5), np.zeros(4), P.r_w, P.l), th_cmd=np.array([1.0, -1.0]))
    q, nu = np.zeros(5), np.array([0.0, 0.0, 0.3, -0.3])
    nudot = np.array([0.0, 0.0, 1e5, -1e5])
    _, off = cascade_step(CascadeSettings(), state, q, nu, nudot, 1e-3, P.r_w, P.l, LIM)
    assert np.allclose(off.th_cmd, [1.02, -1.02]) and np.array_equal(off.nu_cmd[2:], [20.0, -20.0])
    tau, on = cascade_step(CascadeSettings(arm_anti_windup=True), state, q, nu, nudot, 1e-3, P.r_w, P.l, LIM)
    assert np.allclose(on.th_cmd, [0.1, -0.1], atol=1e-15) and np.array_equal(on.nu_cmd[2:], nu[2:])
    assert np.all(np.abs(tau) <= LIM)
    # within the band nothing changes
    calm = initial_cascade_state(np.zeros(5), np.zeros(4), P.r_w, P.l)
    small = np.array([0.0, 0.0, 1.0, -2.0])
    for s in (CascadeSettings(), CascadeSettings(arm_anti_windup=True)):
        _, nxt = cascade_step(s, calm, q, nu, small, 1e-3, P.r_w, P.l, LIM)
        assert np.allclose(nxt.th_cmd, [1e-6, -2e-6], rtol=1e-12, atol=0)
    assert np.array_equal(cascade_step(CascadeSettings(), calm, q, nu, small, 1e-3, P.r_w, P.l, LIM)[0],
                          cascade_step(CascadeSettings(arm_anti_windup=True), calm, q, nu, small, 1e-3, P.r_w, P.l,
                                       LIM)[0])


# ----------------------------------------------------------------------------- in the engine loop
def _mujoco():
    return pytest.importorskip("mujoco", reason="the engine loop needs `pip install mujoco` (test extra)")


def _started(opts):
    mujoco = _mujoco()
    loop = EngineLoop(make_controller("robust"), Scenario.paper(1), opts)
    return loop, loop._start(mujoco, np.arange(50) * loop.dt_control, None)


@pytest.mark.engine
def test_limited_feeds_the_clipped_torque_to_the_model_rate():
    """At the paper's start the law asks for ~125 N m; "limited" moves the arm velocity command by
    dt * rate(clip(tau_c)), which differs from dt * rate(tau_c)."""
    mujoco = _mujoco()
    loop, run = _started(EngineOptions(mode="cascade", cascade=CascadeSettings(command_torque="limited")))
    meas = loop._measure(mujoco, run)
    lam, _, split = loop._control(mujoco, run, meas, 0.0, 0.0)
    act = loop._actuate(run, meas, lam, split)
    assert np.any(np.abs(act.tau_ctrl) > run.lim)                       # beyond the limits
    F = model_rate_function(loop.scenario.surface)
    rate = {name: np.array(F(meas.q_meas, meas.nu_meas, tau, lam, P.vector()).full()).ravel()
            for name, tau in (("clipped", np.clip(act.tau_ctrl, -run.lim, run.lim)), ("raw", act.tau_ctrl))}
    change = act.cascade.nu_cmd[2:] - run.cascade.nu_cmd[2:]
    assert np.allclose(change, loop.dt_control * rate["clipped"][2:], rtol=1e-12, atol=1e-15)
    assert not np.allclose(change, loop.dt_control * rate["raw"][2:], rtol=1e-3)
    tau, nxt = cascade_step(loop.options.cascade, run.cascade, meas.q_meas, meas.nu_meas, rate["clipped"],
                            loop.dt_control, P.r_w, P.l, run.lim)
    assert np.allclose(act.tau, tau, atol=1e-9) and np.allclose(act.cascade.nu_cmd, nxt.nu_cmd, atol=1e-12)


class _OldActuate(EngineLoop):
    """The actuate stage as it was before command_torque existed (the model rate at tau_c)."""

    def _actuate(self, run, meas, lam, split):
        from casmm.engine.loop import Actuation

        tau_c, xc_dot = split.at(lam)
        nudot = run.rate(meas.q_meas, meas.nu_meas, tau_c, lam, run.p_nom)[0]
        tau, nxt = cascade_step(self.options.cascade, run.cascade, meas.q_meas, meas.nu_meas, nudot,
                                self.dt_control, self.params.r_w, self.params.l, run.lim)
        return Actuation(tau, tau_c, xc_dot, nxt)


@pytest.mark.engine
def test_commanded_is_the_original_cascade_bit_for_bit():
    _mujoco()
    opts = EngineOptions(mode="cascade")
    new = EngineLoop(make_controller("robust"), Scenario.paper(1), opts).run(0.3)
    old = _OldActuate(make_controller("robust"), Scenario.paper(1), opts).run(0.3)
    for name in ("tau", "tau_ctrl", "nu_cmd", "theta_cmd", "q", "lambda_h"):
        assert np.array_equal(new.data[name], old.data[name], equal_nan=True), name
    assert "command_torque" not in opts.describe()["cascade"]                # the record as before
    assert opts.describe()["cascade"].keys() == CascadeSettings().__dict__.keys() - {"command_torque",
                                                                                     "arm_anti_windup"}
    lim = replace(opts, cascade=CascadeSettings(command_torque="limited", arm_anti_windup=True)).describe()["cascade"]
    assert lim["command_torque"] == "limited" and lim["arm_anti_windup"] is True


@pytest.mark.engine
def test_anti_windup_lets_the_delayed_force_cascade_run_condition_2():
    """Simulated (MuJoCo, 12 s, ~3 s wall): hand gains, delayed force through the 20 ms filter,
    condition 2. The original cascade tips over at 3.6 s (the arm angle command winds up at the
    contact onset); with the arm anti-windup it runs the 12 s and tracks to a few cm (measured
    3.7 / 0.9 / 1.0 cm, RMSE_f 1.1 N)."""
    _mujoco()
    sc = Scenario.paper(2)
    opts = EngineOptions(mode="cascade", force_measurement="delayed", filter_tau=HAND_TAU_F,
                         cascade=CascadeSettings(arm_anti_windup=True))
    res = EngineLoop(make_controller("robust", HAND), sc, opts).run(raise_on_failure=False)
    assert res.failure is None
    m = res.metrics()
    assert max(m["rmse_x"], m["rmse_y"], m["rmse_z"]) < 0.05 and m["rmse_f"] < 2.5


# ----------------------------------------------------------------------------- the command
def _args(*argv):
    from casmm.commands import engine

    p = argparse.ArgumentParser()
    engine.add_parser(p.add_subparsers())
    return engine, p.parse_args(["engine", *argv])


def test_gains_file_section_is_read_and_the_option_wins(tmp_path):
    g = tmp_path / "g.json"
    HAND.to_file(g, sensor=SensorModel(delay=1, filter_tau=0.02).to_dict(),
                 cascade=CascadeSettings(command_torque="limited", arm_anti_windup=True).to_dict())
    engine, args = _args("--mode", "cascade", "--gains", str(g))
    assert engine.cascade_from_options(args) == CascadeSettings(command_torque="limited", arm_anti_windup=True)
    _, args = _args("--mode", "cascade", "--gains", str(g), "--cascade-command", "commanded", "--arm-anti-windup",
                    "off", "--half-linear-command")
    assert engine.cascade_from_options(args) == CascadeSettings(linear_command_scale=0.5)
    _, args = _args("--mode", "cascade", "--arm-anti-windup", "on")          # no file: the option alone
    assert engine.cascade_from_options(args) == CascadeSettings(arm_anti_windup=True)
    _, args = _args("--gains", str(g))                                      # torque mode: the section does not apply
    assert engine.cascade_from_options(args) == CascadeSettings()
    _, args = _args("--mode", "cascade", "--gains", "paper")
    assert engine.cascade_from_options(args) == CascadeSettings()
    # the arm servo travels with the file, and the command options leave it alone
    HAND.to_file(g, cascade=CascadeSettings(arm_anti_windup=True, arm_pid=(200.0, 1000.0, 4.24)).to_dict())
    _, args = _args("--mode", "cascade", "--gains", str(g), "--cascade-command", "limited")
    assert engine.cascade_from_options(args) == CascadeSettings(command_torque="limited", arm_anti_windup=True,
                                                                arm_pid=(200.0, 1000.0, 4.24))


def test_bad_gains_file_section_is_one_line(tmp_path, capsys):
    _mujoco()                                  # the command checks for the engine before it reads the file
    g = tmp_path / "g.json"
    HAND.to_file(g, cascade={"command_torque": "fast"})
    assert main(["engine", "--mode", "cascade", "--gains", str(g), "--duration", "0.01"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cascade.command_torque: expected one of 'commanded', 'limited'" in err
    assert str(g) in err
    data = json.loads(g.read_text())
    assert data[CASCADE_KEY] == {"command_torque": "fast"}


@pytest.mark.parametrize("argv,flag", [(["--cascade-command", "limited"], "--cascade-command"),
                                       (["--arm-anti-windup", "on"], "--arm-anti-windup"),
                                       (["--mode", "torque", "--cascade-command", "commanded"], "--cascade-command")])
def test_cascade_options_are_refused_in_torque_mode(argv, flag, capsys):
    assert main(["engine", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{flag}: does not apply in --mode torque (cascade mode only)" in err
