"""A sweep of the user's design (docs/sweep.md, "A sweep of your robot"): the design's robot, scenario,
sensor and limits; the spec digest of a spec without a design unchanged; the store and report record
the design; `casmm sweep --design` and `--json`."""

import json
from dataclasses import replace

import numpy as np
import pytest

from casmm.cli import main
from casmm.control import make_controller
from casmm.design import Design, Sensor, read_design, write_template
from casmm.errors import ConfigError
from casmm.loop import ClosedLoop, compute_metrics
from casmm.loop.batch import METRIC_KEYS
from casmm.params import RobotParams
from casmm.scenario import PaperTrajectory
from casmm.sweep import load_spec, preset, replay, run_sweep, spec_from_dict
from casmm.sweep.replay import replay_report
from casmm.sweep.report import load_columns, markdown
from casmm.sweep.store import read_spec_json, same_value
from tests.sweep.conftest import SHORT, small_raw, store_rows

#: The pre-change keys: spec digests of specs WITHOUT a design, computed by the sweep code of commit
#: de35def, before a sweep could take a design. They are the spec half of the store key: keeping them
#: means the stores of those sweeps (build/sweep-robustness-c2 behind results/sweep*.md) resume
#: instead of being refused as another spec. Do not update them to make this test pass.
PRE_DESIGN_DIGESTS = {
    "robustness-c2": "381b5381b5356100d1c63c3b83680807a427442e8081d8081c565ff13e86b2c1",
    "scale-ramp": "62a2e4ee5311d80db03c9cd1620817af0c67c023ec0b1b690066ed46bb050e7b",
    "small_raw": "749597215e9ee4e727e620e57ca467fdaede86886567a2a57892e62e92e2a653",
}

#: A robot that is not the paper's (heavier platform, longer arm), on a 0.3 s Table 3.
HEAVY = RobotParams.paper().replace(m_p=13.741, l_1=0.438, l_2=0.243)


def _heavy(**changes) -> Design:
    d = Design.paper().replace(name="heavy", robot=HEAVY, trajectory=PaperTrajectory(*SHORT))
    return d.replace(**changes) if changes else d


def _spec_raw(**changes) -> dict:
    """Plant-parameter errors and a disturbance scale, no initial errors (the loop's own x0)."""
    raw = {"name": "design-sweep", "seed": 11, "n": 3, "chunk": 2, "backend": "vm",
           "params": {"masses": {"dist": "uniform", "rel": 0.3}, "f_1": {"dist": "normal", "rel": 0.1}},
           "disturbance": {"scale": {"dist": "uniform", "low": 0.5, "high": 8.0}}}
    raw.update(changes)
    return raw


def _write_spec(path, raw):
    path.write_text(json.dumps(raw))
    return path


@pytest.fixture(scope="module")
def heavy_sweep(tmp_path_factory):
    """The heavy design's file next to a spec naming it by a relative path, swept; and the paper's sweep."""
    root = tmp_path_factory.mktemp("design-sweep")
    write_template(root / "robot.toml", _heavy())
    spec_file = _write_spec(root / "spec.json", _spec_raw(design="robot.toml"))
    spec = load_spec(spec_file)
    out = root / "heavy"
    run_sweep(spec, out, workers=1)
    # the paper robot: the same spec (same draws) without a design, on the same 0.3 s horizon
    paper = spec_from_dict(_spec_raw(horizon=SHORT))
    run_sweep(paper, root / "paper", workers=1)
    return root, spec, out, paper


def test_spec_without_design_keeps_its_pre_design_digest():
    for name in ("robustness-c2", "scale-ramp"):
        s = preset(name)
        assert s.design is None and "design" not in s.to_dict()
        assert s.digest() == PRE_DESIGN_DIGESTS[name], name
    assert spec_from_dict(small_raw()).digest() == PRE_DESIGN_DIGESTS["small_raw"]


def test_design_enters_the_digest_and_round_trips(heavy_sweep):
    root, spec, _, paper = heavy_sweep
    assert spec.design == read_design(root / "robot.toml") and spec.nominal == HEAVY
    assert spec.digest() != paper.digest()
    assert preset("robustness-c2", "paper").digest() != PRE_DESIGN_DIGESTS["robustness-c2"]
    assert preset("robustness-c2", "paper").digest() != preset("robustness-c2", _heavy()).digest()
    back = spec_from_dict(spec.to_dict())              # what a worker and spec.json read back
    assert back == spec and back.digest() == spec.digest()
    assert spec.to_dict()["design"] == spec.design.to_dict()


def test_sample_0_equals_a_direct_run_of_the_design(heavy_sweep):
    root, spec, out, _ = heavy_sweep
    rows = store_rows(out)
    design = read_design(root / "robot.toml")
    v = spec.sample(0).values
    ch = {n: getattr(HEAVY, n) * (1.0 + v[f"p.{n}"]) for n in ("m_p", "m_1", "m_2", "m_sensor", "f_1")}
    plant = HEAVY.replace(**ch)
    scenario = replace(design.scenario(spec.condition), name="direct")
    loop = ClosedLoop(make_controller("robust"), scenario, design.continuous_options(), params=design.robot)
    res = loop.run("vm", params_plant=plant, scales=[v["scale"], v["scale"]])
    m = compute_metrics(res)
    assert np.isnan(rows["diverged_at"][0])
    for k in METRIC_KEYS:   # in-Function running sums vs NumPy's sums of the trajectories: round-off
        assert m[k] == pytest.approx(float(rows[k][0]), rel=1e-12, abs=1e-15), k
    # and the replay of the stored sweep gives the row's bits
    assert replay_report(replay(out, 0))["matches_store"] is True


def test_the_design_changes_the_numbers(heavy_sweep):
    _, _, out, _ = heavy_sweep
    mine, theirs = store_rows(out), store_rows(out.parent / "paper")
    for c in ("in.p.m_p", "in.p.f_1", "in.scale"):
        assert np.array_equal(mine[c], theirs[c]), c     # the same draws ...
    for k in ("rmse_x", "rmse_f", "tec", "peak_tau"):
        assert not np.array_equal(mine[k], theirs[k]), k  # ... on another robot


def test_store_and_report_record_the_design(heavy_sweep):
    root, spec, out, paper = heavy_sweep
    doc = read_spec_json(out)
    rec = spec.design.record()
    assert doc["design"] == rec and rec["name"] == "heavy" and rec["source"].endswith("robot.toml")
    assert doc["spec_digest"] == spec.digest()
    cols, s, doc, info = load_columns(out)
    text = markdown(cols, s, doc, info, out)
    assert f"Design `heavy` (digest `{rec['digest']}`" in text and "**not applied**" in text
    # the paper sweep's report names no design (its text is as before designs)
    cols, s, doc, info = load_columns(out.parent / "paper")
    assert "Design `" not in markdown(cols, s, doc, info, out.parent / "paper") and "design" not in doc


def test_a_resume_with_another_design_is_refused(heavy_sweep, tmp_path):
    root, spec, out, _ = heavy_sweep
    s = run_sweep(spec, out, workers=1)                    # the same design: resumes, nothing to do
    assert s.computed == 0 and s.reused == spec.n
    lighter = _heavy(name="lighter", robot=HEAVY.replace(m_p=9.0))
    other = spec_from_dict({**_spec_raw(), "design": lighter})
    with pytest.raises(ConfigError, match="design 'heavy'.*design 'lighter'"):
        run_sweep(other, out, workers=1)
    with pytest.raises(ConfigError, match="design 'heavy'.*no design"):
        run_sweep(spec_from_dict(_spec_raw(horizon=SHORT)), out, workers=1)


def test_paper_design_gives_the_preset_numbers(heavy_sweep, tmp_path):
    # the paper design on the continuous loop is the preset's run (its limits not applied): same bits
    _, _, _, paper = heavy_sweep
    spec = spec_from_dict(_spec_raw(horizon=SHORT, design="paper"))
    assert spec.digest() != paper.digest() and not spec.limits_applied
    run_sweep(spec, tmp_path, workers=1)
    a, b = store_rows(tmp_path), store_rows(heavy_sweep[2].parent / "paper")
    for k in (*METRIC_KEYS, "diverged_at", "index", "in.scale"):
        assert all(same_value(float(x), float(y)) for x, y in zip(a[k], b[k])), k


def test_sampled_design_sensor_noise_and_limits(tmp_path):
    design = _heavy(sensor=Sensor(rate=1000.0, delay=1, filter_tau=0.005, noise_std=0.02, noise_seed=3))
    assert design.limits is not None
    raw = _spec_raw(n=2, design=design, sampled={"delay": 1})
    spec = spec_from_dict(raw)
    assert spec.sampled and spec.limits_applied
    run_sweep(spec, tmp_path, workers=1)
    rows = store_rows(tmp_path)
    assert list(rows["structure"]) == ["sampled:1:1000.0"] * 2
    v = spec.sample(1).values
    ch = {n: getattr(HEAVY, n) * (1.0 + v[f"p.{n}"]) for n in ("m_p", "m_1", "m_2", "m_sensor", "f_1")}
    plant = HEAVY.replace(**ch)
    sl = design.sampled_loop(make_controller("robust"), replace(design.scenario(spec.condition), name="x"))
    res = sl.run("vm", scales=[v["scale"]] * 2, params_plant=plant, x0=sl.initial_state(plant), check=False,
                 noise_std=0.02, seed=[3, spec.seed, 1])
    m = compute_metrics(res)
    for k in METRIC_KEYS:
        assert same_value(m[k], float(rows[k][1])), k
    cols, s, doc, info = load_columns(tmp_path)
    assert "its actuator limits applied" in markdown(cols, s, doc, info, tmp_path)


@pytest.mark.parametrize("design, changes, match", [
    (_heavy(sensor=Sensor(delay=2)), {}, r"add \[sampled\] delay = 2"),
    (_heavy(), {"sampled": {"delay": [0, 1]}}, "actuator limits need a delay >= 1"),
    (_heavy(limits=None, sensor=Sensor(delay=1, noise_std=0.1)), {"sampled": {"delay": [0, 1]}},
     "force noise needs a delay >= 1"),
    (_heavy(), {"dt": 0.002}, "design's control period"),
    (_heavy(), {"condition": 3}, "condition: 3 is not one of the design's conditions"),
    (_heavy(), {"condition": "windy"}, "condition"),
    (_heavy(), {"sampled": {"filter_tau": 0.01}}, "filter_tau"),
])
def test_what_the_loop_cannot_model_is_refused_in_one_line(design, changes, match):
    with pytest.raises(ConfigError, match=match) as exc:
        spec_from_dict({**_spec_raw(design=design), **changes})
    assert "\n" not in str(exc.value)


def test_condition_by_name_and_missing_design_file(tmp_path):
    d = _heavy(conditions=(*_heavy().conditions[:1], replace(_heavy().conditions[0], name="windy", ext_scale=3.0,
                                                               unc_scale=1.0)))
    s = spec_from_dict(_spec_raw(design=d, condition="windy", disturbance={}))
    assert s.condition_scales == (3.0, 1.0)
    from casmm.sweep.run import Evaluator

    assert Evaluator(s).scales({}).tolist() == [3.0, 1.0]
    with pytest.raises(ConfigError, match=r"spec\.json\.design: design file .*nothere\.toml: not found"):
        load_spec(_write_spec(tmp_path / "spec.json", _spec_raw(design="nothere.toml")))


def test_cli_design_override_and_json(heavy_sweep, tmp_path, capsys):
    root, spec, out, _ = heavy_sweep
    # the spec names robot.toml; --design names another file: the override is noted
    write_template(tmp_path / "other.toml", _heavy(name="other", robot=HEAVY.replace(m_1=4.2)))
    code = main(["sweep", str(root / "spec.json"), "--design", str(tmp_path / "other.toml"), "--out",
                 str(tmp_path / "out"), "--quiet", "--no-report", "--json"])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["design"]["name"] == "other" and doc["design"]["digest"] == read_design(tmp_path / "other.toml").digest
    assert doc["loop"] == "continuous" and doc["limits_applied"] is False
    assert any("--design" in n and "overrides the spec's design 'robot.toml'" in n for n in doc["notes"])
    assert read_spec_json(tmp_path / "out")["design"]["name"] == "other"
    # a spec without a design: "design" is null
    _write_spec(tmp_path / "plain.json", _spec_raw(n=1, horizon=SHORT))
    assert main(["sweep", str(tmp_path / "plain.json"), "--out", str(tmp_path / "plain"), "--quiet",
                 "--no-report", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["design"] is None
    # an unreadable --design: one line, exit status 2
    assert main(["sweep", str(root / "spec.json"), "--design", str(tmp_path / "nope.toml"), "--out",
                 str(tmp_path / "x"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "nope.toml" in err and len(err.splitlines()) == 1


def test_the_design_null_space_term_joins_the_law():
    from casmm.control.gains import NullSpaceGains
    from casmm.control.null_space import NullSpaceController
    from casmm.sweep.run import Evaluator

    raw = _spec_raw(n=2, gains={"source": "default", "K_lambda": {"dist": "uniform", "rel": 0.2}})
    with_ns = Evaluator(spec_from_dict({**raw, "design": _heavy(null_space="damp",
                                                                   null_space_gains=NullSpaceGains(k_ns=5.0))}))
    without = Evaluator(spec_from_dict({**raw, "design": _heavy()}))
    assert isinstance(with_ns.controller, NullSpaceController)
    assert len(with_ns.gain_row(with_ns.spec.sample(0).values)) == with_ns.controller.n_g
    a, b = with_ns.evaluate([0, 1]), without.evaluate([0, 1])
    assert np.isfinite(a["rmse_x"]).all() and not np.array_equal(a["rmse_x"], b["rmse_x"])
