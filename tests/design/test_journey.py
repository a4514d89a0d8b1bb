"""A non-paper design through every command on a short task (issue 23's "Done when"): the CLI alone
takes it from ``casmm init`` to tuned gains, a simulation, Theorem 1's numbers, exported C and a
MuJoCo run, and every number a command reports equals a direct ``ClosedLoop`` / ``SampledLoop`` /
``EngineLoop`` / Python-entry run of that design and differs from the paper robot's.

The design is the issue's new user: 30 % heavier platform, 20 % longer arm, a tilted wall, a 3-sample
filtered force sensor and 4 / 4 / 12 / 12 N m motors, on a 0.3 s Table 3 (contact on [0.1, 0.2) s)."""

import json
from dataclasses import replace

import pytest

from casmm.cli import main
from casmm.control.gains import Gains
from casmm.control.robust import RobustController
from casmm.design import read_design, write_template
from casmm.params import RobotParams
from tests.design.test_design import user_design

#: Horizon of the tuning runs (samples): the search is exercised, not converged.
TUNE_STEPS = 100


@pytest.fixture(scope="module")
def journey(tmp_path_factory):
    """The journey's files: the design (from ``casmm init``, then edited) and the tuned gains."""
    d = tmp_path_factory.mktemp("journey")
    assert main(["init", str(d / "paper.toml")]) == 0
    design_file = write_template(d / "mine.toml", user_design())      # "edit what differs"
    gains_file = d / "gains.json"
    assert main(["tune", "--loop", "sampled", "--design", str(design_file), "--out", str(gains_file),
                 "--horizon", str(TUNE_STEPS), "--max-iter", "2", "--no-baseline", "--no-margin", "--quiet",
                 "--json"]) == 0
    return {"dir": d, "design_file": design_file, "design": read_design(design_file), "gains_file": gains_file}


def _json(capsys, argv):
    assert main(argv) == 0, capsys.readouterr().err
    return json.loads(capsys.readouterr().out)


def test_tune_records_the_design_and_reports_its_own_objective(journey):
    from casmm.theory.synthesis.sampled import SampledProblem, SampledSetup

    d = journey["design"]
    data = json.loads(journey["gains_file"].read_text())
    assert data["design"]["digest"] == d.digest
    assert data["sensor"]["delay"] == 3 and data["limits"]["tau_max"] == [4.0, 4.0, 12.0, 12.0]
    assert data["horizon"] == {"n_steps": TUNE_STEPS, "seconds": pytest.approx(0.1), "whole_task": False}
    gains = Gains.from_dict(data["gains"])
    tf = data["sensor"]["filter_tau"]
    setup = SampledSetup(limits=d.limits, n_steps=TUNE_STEPS)
    ref = data["report"]["gradient"]["provenance"] if "report" in data else None
    problem = SampledProblem(d.scenario_set("train"), setup, params=d.robot, base=d.scenario(1),
                             condition_scales=d.condition_scales,
                             reference=(Gains.from_dict(ref["start"]) if ref and "start" in ref else None) or None)
    direct = problem.robust_value(gains, tf)["J"]
    assert direct == pytest.approx(data["objective_value"], rel=1e-12)
    paper = SampledProblem(d.scenario_set("train"), setup, base=d.scenario(1),
                           condition_scales=d.condition_scales).robust_value(gains, tf)["J"]
    assert paper != direct


def test_simulate_with_the_tuned_gains_is_the_designs_sampled_loop(journey, capsys):
    d = journey["design"]
    out = _json(capsys, ["simulate", "--design", str(journey["design_file"]), "--gains", str(journey["gains_file"]),
                         "--json"])
    gains = Gains.from_dict(json.loads(journey["gains_file"].read_text())["gains"])
    direct = d.sampled_loop(RobustController(gains), d.scenario(1)).run().metrics()
    assert all(out[k] == direct[k] for k in ("rmse_x", "rmse_y", "rmse_z", "rmse_f", "tec"))
    assert out["run"]["design"]["digest"] == d.digest and out["run"]["gains"] == gains.to_dict()


def test_verify_checks_the_designs_robot(journey, capsys):
    from casmm.loop import SimOptions
    from casmm.theory import verify

    d = journey["design"]
    argv = ["verify", "--design", str(journey["design_file"]), "--ideal-sensor", "--samples", "200",
            "--no-optimize", "--certificates", "analytic", "--json", "--quiet"]
    out = _json(capsys, argv)
    assert out["run"]["design"]["digest"] == d.digest
    assert any("--ideal-sensor" in n for n in out["run"]["notes"])
    direct = verify(Gains.paper(), d.scenario(1), certificates=["analytic"], n_samples=200, optimize=False,
                    options=SimOptions(), params=d.robot)
    for k in ("lambda1", "lambda2", "Nd_bar", "k_required_29"):
        assert out[k] == direct[k], k
    paper = verify(Gains.paper(), d.scenario(1), certificates=["analytic"], n_samples=200, optimize=False,
                   options=SimOptions())
    assert out["Nd_bar"] != paper["Nd_bar"]
    # without --ideal-sensor the delayed sensor is refused, not replaced
    assert main(argv[:3] + argv[4:]) == 2
    assert "--ideal-sensor" in capsys.readouterr().err


def test_export_carries_the_designs_sensor_and_limits(journey, capsys):
    d = journey["design"]
    out_dir = journey["dir"] / "export"
    out = _json(capsys, ["export", "--design", str(journey["design_file"]), "--gains", str(journey["gains_file"]),
                         "--out", str(out_dir), "--steps", "200", "--json"])
    assert out["design"]["digest"] == d.digest and out["delay_samples"] == 3 and out["filter_tau"] == 0.01
    manifest = json.loads((out_dir / "casmm_export.json").read_text())
    ref = manifest["closed_loop"]["reference_metrics_python"]
    gains = Gains.from_dict(json.loads(journey["gains_file"].read_text())["gains"])
    direct = d.sampled_loop(RobustController(gains), d.scenario(1)).run(n_steps=200).metrics()
    assert ref["rmse_x"] == pytest.approx(direct["rmse_x"], rel=0, abs=0)


@pytest.mark.engine
def test_engine_runs_the_designs_robot_on_its_wall(journey, capsys):
    pytest.importorskip("mujoco")
    from casmm.engine.loop import EngineLoop

    d = journey["design"]
    gains = Gains.from_dict(json.loads(journey["gains_file"].read_text())["gains"])
    out = _json(capsys, ["engine", "--design", str(journey["design_file"]), "--gains", str(journey["gains_file"]),
                         "--duration", "0.1", "--json"])
    assert out["run"]["design"]["digest"] == d.digest
    assert out["run"]["options"]["force_delay"] == 3 and out["run"]["options"]["torque_limit"] == [4.0, 4.0, 12.0, 12.0]
    opts = d.engine_options("torque", seed=0)
    direct = EngineLoop(RobustController(gains), d.scenario(1), opts, params=d.robot).run(0.1).metrics()
    assert all(out[k] == direct[k] for k in ("rmse_x", "rmse_y", "rmse_z", "tec"))
    paper = EngineLoop(RobustController(gains), d.scenario(1), opts, params=RobotParams.paper()).run(0.1).metrics()
    assert paper["rmse_x"] != direct["rmse_x"]


def test_a_gains_file_of_another_design_warns(journey, capsys):
    f = journey["dir"] / "paper.toml"
    short = read_design(f).replace(trajectory=replace(read_design(f).trajectory, T1=0.1, T2=0.2, T3=0.3))
    other = write_template(journey["dir"] / "short-paper.toml", short)
    assert main(["simulate", "--design", str(other), "--gains", str(journey["gains_file"]), "--json"]) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "was tuned for design 'user'" in err


def test_a_proof_file_for_a_designs_task_is_refused_not_misfiled(journey, capsys, tmp_path):
    """A certificate file names a paper scenario that check-certificate rebuilds; the design's tilted,
    0.3 s task is not one, so writing its proof is refused in one line (nothing written)."""
    out = tmp_path / "cert.json"
    assert main(["verify", "--design", str(journey["design_file"]), "--ideal-sensor", "--samples", "200",
                 "--no-optimize", "--certificates", "analytic", "--quiet", "--certificate-out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--certificate-out" in err and not out.exists()


def test_sampled_tune_refuses_a_designs_null_space_term(tmp_path, capsys):
    """The sampled search moves the robust law's gains only: a design's null-space term is refused, not dropped."""
    from casmm.control.gains import NullSpaceGains

    d = user_design().replace(null_space="damp", null_space_gains=NullSpaceGains())
    f = write_template(tmp_path / "ns.toml", d)
    assert main(["tune", "--loop", "sampled", "--design", str(f), "--out", str(tmp_path / "g.json"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "null-space term (damp)" in err and not (tmp_path / "g.json").exists()
