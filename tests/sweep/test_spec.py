"""SweepSpec: reading (TOML, JSON, presets), validation naming the field, deterministic samples."""

import json

import numpy as np
import pytest

from casmm.errors import ConfigError
from casmm.sweep import PRESETS, load_spec, preset, spec_from_dict
from casmm.sweep.run import Evaluator, initial_configuration, initial_configurations
from casmm.sweep.spec import PARAM_GROUPS
from tests.sweep.conftest import small_raw

TOML = """
name = "from-toml"
seed = 7
n = 24
chunk = 5
condition = 2
horizon = [0.1, 0.2, 0.3]

[params]
masses = { dist = "uniform", rel = 0.3 }
f_1 = { dist = "normal", rel = 0.1 }

[disturbance]
scale = { dist = "uniform", low = 0.5, high = 8.0 }

[initial]
tip = { dist = "uniform", abs = 0.01 }
heading = { dist = "uniform", abs = 0.03 }

[gains]
source = "default"
K_lambda = { dist = "uniform", rel = 0.2 }
"""


def test_toml_json_and_round_trip_agree(tmp_path):
    (tmp_path / "s.toml").write_text(TOML)
    (tmp_path / "s.json").write_text(json.dumps(small_raw(name="from-toml")))
    a, b = load_spec(tmp_path / "s.toml"), load_spec(tmp_path / "s.json")
    assert a == b
    assert spec_from_dict(a.to_dict()) == a
    assert a.digest() == spec_from_dict(json.loads(json.dumps(a.to_dict()))).digest()
    names = dict(a.variables)
    assert {f"p.{n}" for n in PARAM_GROUPS["masses"]} | {"p.f_1", "scale", "tip.x", "tip.y", "tip.z", "heading",
                                                         "g.K_lambda.0"} == set(names)
    assert names["p.m_1"].bounds == (-0.3, 0.3) and names["scale"].bounds == (0.5, 8.0)


def test_samples_are_deterministic_from_seed_and_index(small_spec):
    s = small_spec.sample(11)
    assert s == spec_from_dict(small_raw()).sample(11)          # a new spec object, the same draw
    assert s == small_spec.with_n(5000).sample(11)              # n does not change a draw
    assert s != small_spec.sample(12)
    assert spec_from_dict(small_raw(seed=8)).sample(11) != s
    # a variable added to the spec leaves the others' draws alone (one stream per variable)
    more = spec_from_dict(small_raw(params={"masses": {"dist": "uniform", "rel": 0.3},
                                            "f_1": {"dist": "normal", "rel": 0.1},
                                            "I_1_xx": {"dist": "uniform", "rel": 0.1}})).sample(11)
    assert {k: v for k, v in more.values.items() if k != "p.I_1_xx"} == s.values
    # the draws follow their distributions
    vals = np.array([small_spec.with_n(400).sample(i).values["p.m_1"] for i in range(400)])
    assert vals.min() >= -0.3 and vals.max() <= 0.3 and abs(vals.mean()) < 0.05
    # n and chunk are not part of what the samples depend on; the seed is
    assert small_spec.with_n(99).digest() == small_spec.digest()
    assert spec_from_dict(small_raw(chunk=9)).digest() == small_spec.digest()
    assert spec_from_dict(small_raw(seed=8)).digest() != small_spec.digest()


@pytest.mark.parametrize("change, field", [
    ({"n": 0}, "spec.n"),
    ({"seed": -1}, "spec.seed"),
    ({"controller": "pid"}, "spec.controller"),
    ({"condition": 3}, "spec.condition"),
    ({"colour": 1}, "unknown key"),
    ({"horizon": [0.2, 0.1, 0.3]}, "spec.horizon"),
    ({"params": {"m_q": 0.1}}, "spec.params.m_q"),
    ({"params": {"masses": {"dist": "uniform", "rel": 1.0}}}, "spec.params.masses"),
    ({"params": {"masses": {"dist": "gamma", "rel": 0.1}}}, "spec.params.masses.dist"),
    ({"params": {"masses": {"dist": "uniform", "rel": 0.1, "low": 0}}}, "spec.params.masses"),
    ({"disturbance": {"scale": 12.0}}, "spec.disturbance.scale"),
    ({"initial": {"tip": {"dist": "uniform", "abs": 0.9}}}, "spec.initial.tip"),
    ({"gains": "no/such/file.json"}, "spec.gains"),
    ({"gains": {"k": {"dist": "uniform", "rel": 1.5}}}, "spec.gains.k"),
    ({"sampled": {"delay": {"dist": "uniform", "low": 0, "high": 2}}}, "delay"),
    ({"sampled": {"delay": 9}}, "spec.sampled.delay"),
    ({"sampled": {"rate": 333}}, "spec.sampled.rate"),
    ({"sampled": {"wall_damping": 10}}, "spec.sampled.wall_damping"),
    ({"dt": 0.0007}, "spec.dt"),
])
def test_bad_specs_name_the_field(change, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        spec_from_dict(small_raw(**change), "spec")


def test_unreadable_spec_files(tmp_path):
    with pytest.raises(ConfigError, match="neither a file nor a preset"):
        load_spec(tmp_path / "missing.toml")
    (tmp_path / "bad.toml").write_text("name = ")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_spec(tmp_path / "bad.toml")
    with pytest.raises(ConfigError, match="sample index"):
        spec_from_dict(small_raw()).sample(24)


def test_presets():
    for name in PRESETS:
        assert load_spec(name) == preset(name)
    s = preset("robustness-c2")
    assert s.n == 10_000 and s.condition == 2 and not s.sampled and "scale" not in s.var
    assert all(s.var[f"p.{n}"].bounds == (-0.3, 0.3) for g in PARAM_GROUPS.values() for n in g)
    assert s.var["tip.x"].bounds == (-0.02, 0.02)


def test_initial_configuration_places_tip_and_heading(small_spec):
    ev = Evaluator(small_spec)
    p = ev.nominal.vector()
    q0 = ev.scenario.initial.q0
    q = initial_configuration(q0, [0.01, -0.02, 0.015], 0.04, p)
    from casmm.sweep.run import _tip_jacobian

    X0, X = (np.asarray(_tip_jacobian()(v, p)[0]).ravel() for v in (q0, q))
    assert np.allclose(X - X0, [-0.02, 0.015, 0.01], atol=1e-12)   # X_T order (y, z, x)
    assert q[2] == q0[2] + 0.04
    assert np.array_equal(initial_configuration(q0, [0, 0, 0], 0.0, p), q0)


def test_sample_inputs_batch_and_single_agree(small_spec):
    """The batch path's parameter vectors and mapped initial configurations are bit for bit the
    single-sample ones (what replay relies on)."""
    ev = Evaluator(small_spec)
    vals = [small_spec.sample(i).values for i in range(6)]
    for v in vals:
        assert np.array_equal(ev.params_vector(v), ev.params_plant(v).vector())
        assert ev.params_plant(v).m_1 == ev.nominal.m_1 * (1 + v["p.m_1"])
    P = [ev.params_vector(v) for v in vals]
    Q = initial_configurations(ev.scenario.initial.q0, [[v[f"tip.{a}"] for a in "xyz"] for v in vals],
                               [v["heading"] for v in vals], P)
    for j, v in enumerate(vals):
        q = initial_configuration(ev.scenario.initial.q0, [v[f"tip.{a}"] for a in "xyz"], v["heading"], P[j])
        assert np.array_equal(Q[j], q)
    with pytest.raises(ConfigError, match="cannot be reached"):
        initial_configuration(ev.scenario.initial.q0, [0, 0, 5.0], 0.0, P[0])   # 5 m up: out of reach
    g = ev.gains(vals[0])
    assert g.K_lambda[0] == ev.base_gains.K_lambda[0] * (1 + vals[0]["g.K_lambda.0"]) and g.k == ev.base_gains.k
