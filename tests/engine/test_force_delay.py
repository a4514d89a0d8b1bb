"""The engine's delayed force measurement of any delay 1..5 samples (``EngineOptions.force_delay``)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from casmm.control import make_controller
from casmm.control.gains import Gains
from casmm.engine.loop import MAX_FORCE_DELAY, EngineLoop, EngineOptions
from casmm.errors import ConfigError
from casmm.loop.sampled import MAX_DELAY
from casmm.scenario import Scenario

pytestmark = pytest.mark.engine

HAND = replace(Gains.paper(), k=(48.6, 37.8, 200.0), K_lambda=(1.1,))
T_CONTACT = 3.15          # condition 1 touches the wall at ~2.86 s


def _run(**kw):
    opts = EngineOptions(force_measurement="delayed", **kw)
    return EngineLoop(make_controller("robust", HAND), Scenario.paper(1), opts).run(T_CONTACT)


@pytest.fixture(scope="module")
def runs():
    return {d: _run(force_delay=d) for d in (1, 3)}


def test_default_delay_is_one_and_the_record_is_unchanged():
    assert EngineOptions().force_delay == 1 and MAX_FORCE_DELAY == MAX_DELAY
    old = EngineOptions(force_measurement="delayed", filter_tau=0.02)
    assert old == replace(old, force_delay=1)
    assert "force_delay" not in old.describe() and "force_delay" not in EngineOptions().describe()
    assert EngineOptions(force_measurement="delayed", force_delay=3).describe()["force_delay"] == 3


@pytest.mark.parametrize("d", [1, 3])
def test_controller_sees_the_contact_force_d_steps_back(runs, d):
    r = runs[d]
    assert r.failure is None and r.lambda_h.max() > 0.5                 # the tip reached the wall
    assert np.array_equal(r.lambda_meas[:d], np.zeros(d))               # no force before t_0
    assert np.array_equal(r.lambda_meas[d:], r.lambda_h[:-d])           # m(k) = lambda_h(k - d), bit for bit
    assert r.provenance["options"].get("force_delay", 1) == d


def test_delay_changes_the_loop(runs):
    assert not np.array_equal(runs[1].lambda_h, runs[3].lambda_h)


def test_filtered_delay_follows_the_sampled_loop_rule():
    tau_f, d = 0.02, 3
    r = _run(force_delay=d, filter_tau=tau_f)
    beta = 1 - math.exp(-1e-3 / tau_f)
    m = np.zeros_like(r.lambda_h)
    for k in range(1, m.size):
        m[k] = (1 - beta) * m[k - 1] + beta * (r.lambda_h[k - d] if k >= d else 0.0)
    assert r.failure is None and r.lambda_h.max() > 0.5
    assert np.allclose(r.lambda_meas, m, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("bad", [0, 6, -1, 2.0, True, "3", None])
def test_bad_delays_are_refused_in_one_line(bad):
    with pytest.raises(ConfigError, match=r"EngineOptions\.force_delay: expected an integer in \[1, 5\]") as e:
        EngineOptions(force_measurement="delayed", force_delay=bad)
    assert "\n" not in str(e.value)


def test_a_delay_needs_the_delayed_measurement():
    assert EngineOptions(force_delay=1).force_delay == 1               # the default is accepted with algebraic
    with pytest.raises(ConfigError, match="EngineOptions.force_delay: a delay of 2 samples needs") as e:
        EngineOptions(force_delay=2)
    assert "\n" not in str(e.value)
    assert EngineOptions(force_measurement="delayed", force_delay=np.int64(5)).force_delay == 5
