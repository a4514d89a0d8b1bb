"""Fixtures of the theory tests: the paper gains' run, its region, sampled curves and trajectory check.

Package-scoped: one simulation and one sampling serve every module of tests/theory.
"""

import numpy as np
import pytest

from casmm.control.gains import Gains
from casmm.scenario import Scenario
from casmm.theory import (ConfigurationRegion, bound_curves_sampled, default_s_grid, error_model, gain_inputs,
                          initial_z, reference_run, trajectory_check)
from tests.helpers import SEED


@pytest.fixture(scope="package")
def paper_run():
    sc = Scenario.paper(1)
    g = Gains.paper()
    run = reference_run(g, sc)
    region = ConfigurationRegion.from_result(run, scenario=sc)
    return sc, g, run, region


@pytest.fixture(scope="package")
def paper_model(paper_run):
    """The error model of the paper's condition 1 and the runtime inputs ``(g, p, scales)`` of its gains."""
    sc, g, run, region = paper_run
    return (error_model(sc), *gain_inputs(g, None, sc))


@pytest.fixture(scope="package")
def curves(paper_run):
    sc, g, run, region = paper_run
    z0n = float(np.linalg.norm(initial_z(g, sc)))
    return bound_curves_sampled(g, sc, region, default_s_grid([z0n])[::2], n=1500, seed=SEED)


@pytest.fixture(scope="package")
def check(paper_run, curves):
    sc, g, run, region = paper_run
    return trajectory_check(run, g, sc, curves)
