"""``casmm tune --loop sampled`` on a tiny budget: the gains file's sensor section, the validation gap, bad input."""

import json

from casmm.cli import main
from casmm.control.gains import Gains, SensorModel, read_sensor

TINY = ["tune", "--loop", "sampled", "--horizon", "300", "--time-limit", "2", "--max-iter", "2", "--quiet"]


def _sets(tmp_path):
    (tmp_path / "train.json").write_text(json.dumps({"name": "t", "scenarios": [{"condition": 1},
                                                                                 {"condition": 2, "draw": 4}]}))
    (tmp_path / "val.toml").write_text('name = "v"\n[[scenarios]]\ncondition = 2\ndraw = 40\n')
    return str(tmp_path / "train.json"), str(tmp_path / "val.toml")


def test_tune_sampled_writes_the_sensor_model_and_reports_the_gap(tmp_path, capsys):
    train, val = _sets(tmp_path)
    out = tmp_path / "g.json"
    assert main([*TINY, "--scenarios", train, "--validate-scenarios", val, "--out", str(out), "--json",
                 "--no-baseline"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["loop"] == "sampled" and rep["validation"]["set"] == "v"
    assert rep["validation"]["gap"] == rep["validation"]["J_tuned"] - rep["gradient"]["objective"]
    sensor = read_sensor(out)
    assert sensor == SensorModel(delay=1, filter_tau=rep["gradient"]["provenance"]["filter_tau"], rate=1000.0)
    data = json.loads(out.read_text())
    assert data["sensor"]["schema"] == "casmm-sensor-1" and data["validation_gap"] == rep["validation"]["gap"]
    assert Gains.from_file(out).to_dict() == data["gains"]


def test_rate_and_delay_override_every_scenario(tmp_path, capsys):
    train, _ = _sets(tmp_path)
    out = tmp_path / "g.json"
    assert main([*TINY, "--scenarios", train, "--delay", "2", "--rate", "2000", "--out", str(out),
                 "--no-baseline", "--no-margin"]) == 0
    capsys.readouterr()
    s = read_sensor(out)
    assert (s.delay, s.rate) == (2, 2000.0)


def test_old_gains_files_have_no_sensor_model(tmp_path):
    Gains.paper().to_file(tmp_path / "old.json")
    assert read_sensor(tmp_path / "old.json") is None


def test_bad_sampled_input_is_one_line(tmp_path, capsys):
    out = str(tmp_path / "g.json")
    cases = [(["--scenarios", "nowhere.json"], "--scenarios: scenario set file nowhere.json: not found"),
             (["--certificate", "sdp"], "--certificate: does not apply to --loop sampled"),
             (["--objective", "bound"], "--objective bound: does not apply to --loop sampled"),
             (["--rmse-penalty", "5"], "--rmse-penalty: needs --rmse-target M"),
             (["--rmse-target", "0"], "--rmse-target: expected a finite number of m > 0")]
    for extra, msg in cases:
        assert main([*TINY, "--out", out, *extra]) == 2
        err = capsys.readouterr().err
        assert msg in err and err.count("\n") == 1, err
    assert main(["tune", "--out", out, "--scenarios", "ship-train", "--quiet"]) == 2
    assert "--scenarios: does not apply to --loop continuous" in capsys.readouterr().err
    assert main(["tune", "--out", out, "--rmse-target", "0.02", "--quiet"]) == 2
    assert "--rmse-target: does not apply to --loop continuous" in capsys.readouterr().err
    assert main(["tune", "--out", out, "--method", "descent", "--quiet"]) == 2
    assert "--method descent: --loop sampled only" in capsys.readouterr().err


def test_a_bare_gains_file_may_carry_a_cascade_section(tmp_path):
    """The engine's "cascade" section (casmm.engine.cascade.CASCADE_KEY) is not a gain: a bare file
    (gains at the top level) with it still loads, and the section is left to the engine to read."""
    from casmm.engine.cascade import CASCADE_KEY, CascadeSettings

    doc = {**Gains.paper().to_dict(), CASCADE_KEY: CascadeSettings(arm_anti_windup=True).to_dict()}
    (tmp_path / "bare.json").write_text(json.dumps(doc))
    assert Gains.from_file(tmp_path / "bare.json") == Gains.paper()


def test_rmse_target_reaches_the_problem(tmp_path, capsys):
    """--rmse-target/--rmse-penalty set the problem's tracking specification (its provenance), and the
    start's objective includes the hinge: a 1 mm target is missed on every axis in 0.3 s."""
    train, _ = _sets(tmp_path)
    out = tmp_path / "g.json"
    base = [*TINY, "--scenarios", train, "--out", str(out), "--json", "--no-baseline", "--no-margin"]
    assert main(base) == 0
    plain = json.loads(capsys.readouterr().out)["gradient"]
    assert main([*base, "--rmse-target", "0.001", "--rmse-penalty", "7"]) == 0
    spec = json.loads(capsys.readouterr().out)["gradient"]
    problem = spec["provenance"]["problem"]
    assert (problem["rmse_target"], problem["rmse_penalty"]) == (0.001, 7.0)
    assert plain["provenance"]["problem"]["rmse_target"] is None
    assert spec["provenance"]["J_start"] > plain["provenance"]["J_start"] + 7 * 0.5
