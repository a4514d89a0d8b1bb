"""The engine's delayed force through the firmware filter (issue 13), and the gains file's sensor model."""

import math
from dataclasses import replace

import numpy as np
import pytest

from casmm.control import make_controller
from casmm.control.gains import Gains, SensorModel
from casmm.engine.loop import EngineLoop, EngineOptions
from casmm.errors import ConfigError
from casmm.scenario import Scenario

HAND = replace(Gains.paper(), k=(48.6, 37.8, 200.0), K_lambda=(1.1,))


def test_filtered_delayed_force_follows_the_filter_rule():
    tau_f = 0.02
    opts = EngineOptions(force_measurement="delayed", filter_tau=tau_f)
    r = EngineLoop(make_controller("robust", HAND), Scenario.paper(1), opts).run(3.15)
    beta = 1 - math.exp(-1e-3 / tau_f)
    m = np.zeros_like(r.lambda_h)
    for k in range(1, m.size):
        m[k] = (1 - beta) * m[k - 1] + beta * r.lambda_h[k - 1]
    assert r.failure is None and r.lambda_h.max() > 0.5             # the tip reached the wall
    assert np.allclose(r.lambda_meas, m, rtol=1e-12, atol=1e-12)
    assert r.provenance["options"]["filter_tau"] == tau_f
    assert "filter_tau" not in EngineOptions().describe()           # off: the record as before


def test_filter_needs_the_delayed_measurement():
    with pytest.raises(ConfigError, match="EngineOptions.filter_tau: a force filter needs"):
        EngineOptions(filter_tau=0.02)
    with pytest.raises(ConfigError, match="EngineOptions.filter_tau"):
        EngineOptions(force_measurement="delayed", filter_tau=-1.0)


def test_engine_command_takes_the_filter_from_the_gains_file(tmp_path, capsys):
    import argparse

    from casmm.commands import engine

    g = tmp_path / "g.json"
    HAND.to_file(g, sensor=SensorModel(delay=1, filter_tau=0.015, rate=2000.0).to_dict())
    p = argparse.ArgumentParser()
    engine.add_parser(p.add_subparsers())
    args = p.parse_args(["engine", "--gains", str(g), "--force-measurement", "delayed"])
    assert engine._filter_tau(args) == 0.015
    assert "assumes a 2000 Hz control rate" in capsys.readouterr().err
    args = p.parse_args(["engine", "--gains", str(g), "--force-measurement", "delayed", "--filter-tau", "0.03"])
    assert engine._filter_tau(args) == 0.03
    args = p.parse_args(["engine", "--gains", str(g)])
    assert engine._filter_tau(args) is None        # algebraic: no sensor
