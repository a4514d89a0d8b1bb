"""``casmm tune --null-space``: the term present in the search with its gains fixed, recorded in the file."""

import json

import numpy as np
import pytest

from casmm.cli import main
from casmm.control.gains import (
    Gains,
    NullSpaceGains,
    null_space_to_dict,
    read_null_space,
)
from casmm.scenario import Scenario

#: The bound-driven search with a 250 N m budget stops at once: tau(0) alone exceeds it (casmm tune's own test);
#: the answer is infeasible (exit status 4), so the file is written only with --write-infeasible.
BOUND_ARGS = ["tune", "--objective", "bound", "--certificate", "analytic", "--time-limit", "0.1", "--quiet",
              "--max-peak-torque", "250", "--write-infeasible"]


def _tune(tmp_path, capsys, *argv):
    out = tmp_path / "tuned.json"
    assert main([*BOUND_ARGS, "--out", str(out), *argv]) == 4
    capsys.readouterr()
    return out, json.loads(out.read_text())


def test_tune_writes_the_null_space_section_simulate_reads_back(tmp_path, capsys):
    out, data = _tune(tmp_path, capsys, "--null-space", "heading", "--k-psi", "7", "--plant", "joint")
    theta0 = Scenario.paper(1).initial.theta
    assert data["null_space"] == null_space_to_dict("heading", NullSpaceGains(k_psi=7.0, psi_d=theta0))
    assert read_null_space(out) == ("heading", NullSpaceGains(k_psi=7.0, psi_d=theta0))
    assert (data["plant"], data["substeps"]) == ("joint", 1)
    assert Gains.from_file(out).to_dict() == data["gains"]     # the base law's gains read as before


def test_tune_without_the_option_writes_the_file_it_always_wrote(tmp_path, capsys):
    _, data = _tune(tmp_path, capsys)
    assert set(data) == {"schema", "casmm_version", "gains", "objective", "status", "method", "scenarios", "certificate", "max_peak_torque",
                         "seed", "objective_value", "start", "tool"}


def test_tune_takes_the_term_from_the_start_file(tmp_path, capsys):
    start = tmp_path / "start.json"
    Gains.paper().to_file(start, null_space=null_space_to_dict("damp", NullSpaceGains(k_ns=2.0)))
    _, data = _tune(tmp_path, capsys, "--start", str(start))
    assert data["null_space"]["mode"] == "damp" and data["null_space"]["k_ns"] == 2.0
    _, data = _tune(tmp_path, capsys, "--start", str(start), "--null-space", "off")
    assert "null_space" not in data


def test_tune_bad_null_space_input_is_one_line(tmp_path, capsys):
    assert main([*BOUND_ARGS, "--out", str(tmp_path / "g.json"), "--k-ns", "3"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--k-ns: the null-space term is off" in err
    assert main([*BOUND_ARGS, "--out", str(tmp_path / "g.json"), "--substeps", "0"]) == 2
    assert "--substeps" in capsys.readouterr().err


def test_tracking_objective_moves_the_base_gains_with_the_term_fixed():
    """The search's objective with the term: theta is the robust law's 10 log-gains, the term's 3 gains
    stay the loop's; its exact gradient agrees with central differences."""
    from casmm.theory import RobotProblem, gains_to_log, tracking_objective

    pb = RobotProblem(scenarios=[Scenario.paper(1)], options=None, null_space="damp", backend="vm")
    loop = pb.loop(Scenario.paper(1))
    assert loop.controller.n_g == 13 and pb.loop(Scenario.paper(1)) is loop     # built once
    J = tracking_objective(loop, n_steps=300)
    th = gains_to_log(Gains.paper())
    out = J(th)
    grad = np.asarray(out[1]).ravel()
    assert grad.size == 10 and np.all(np.isfinite(grad)) and float(out[0]) > 0
    h = 1e-5                                   # central differences in log-gains: error ~ h^2 |J'''|
    for i in (0, 8):
        e = np.zeros(10)
        e[i] = h
        fd = (float(J(th + e)[0]) - float(J(th - e)[0])) / (2 * h)
        assert grad[i] == pytest.approx(fd, rel=1e-5, abs=1e-9 * abs(float(out[0])))
    assert pb.describe()["null_space"]["mode"] == "damp"
    assert "null_space" not in RobotProblem(scenarios=[Scenario.paper(1)], backend="vm").describe()
