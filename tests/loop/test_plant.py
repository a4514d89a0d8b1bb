"""The plant fidelities' interface and the compliant wall law (known answers)."""

import casadi as ca
import pytest

from casmm.errors import ConfigError
from casmm.loop import PLANTS, JointPlant, TaskPlant, compliant_wall_force, make_plant
from casmm.modes import PLANTS as PLANT_NAMES
from casmm.scenario import Scenario


def test_make_plant_by_the_mode_names():
    surface = Scenario.paper(1).surface
    assert tuple(PLANTS) == PLANT_NAMES
    assert isinstance(make_plant("task", surface), TaskPlant) and make_plant("task", surface).n_x == 10
    assert isinstance(make_plant("joint", surface), JointPlant) and make_plant("joint", surface).n_x == 11
    with pytest.raises(ConfigError, match="plant: expected one of 'task', 'joint', got 'rigid'"):
        make_plant("rigid", surface)


@pytest.mark.parametrize("gap,rate,force", [(0.01, 0.0, 1000.0),     # spring: k_w gap
                                            (0.01, 0.5, 1025.0),     # + damper c_w gap'
                                            (0.01, -30.0, 0.0),      # leaving fast: clipped, never pulls
                                            (-0.01, -0.5, 0.0),      # outside: no force
                                            (0.0, 1.0, 0.0)])        # touching: no penetration yet
def test_compliant_wall_force(gap, rate, force):
    f = float(ca.evalf(compliant_wall_force(ca.DM(gap), ca.DM(rate), ca.DM([1e5, 50.0]))))
    assert f == pytest.approx(force, rel=1e-15, abs=0)


@pytest.mark.parametrize("surface_name", ["paper", "tilted", "cylinder"])
def test_task_plant_gap_rate_is_the_generic_one(surface_name, rng):
    """TaskPlant's ``u2'`` is its state's ``u'_2``; the generic form ``T^-1 J J^+ T u'`` gives it to round-off."""
    import numpy as np

    from casmm.loop.plant import Plant
    from casmm.params import RobotParams
    from casmm.scenario.sets import surface_preset

    surface = Scenario.paper(1).surface if surface_name == "paper" else surface_preset(surface_name)
    plant = TaskPlant(surface)
    x, p = ca.SX.sym("x", plant.n_x), ca.SX.sym("p", len(RobotParams.paper().vector()))
    fast = ca.Function("fast", [x, p], list(plant.gap(x, p)))
    generic = ca.Function("generic", [x, p], list(Plant.gap(plant, x, p)))
    pv = RobotParams.paper().vector()
    for _ in range(20):
        xv = np.r_[rng.normal(size=2), rng.uniform(-0.5, 0.5), rng.uniform(0.3, 1.2), rng.uniform(0.3, 1.2),
                   0.0, 0.0, rng.normal(size=3)]
        a, b = [np.asarray(v, dtype=float).ravel() for v in fast(xv, pv)], \
               [np.asarray(v, dtype=float).ravel() for v in generic(xv, pv)]
        assert a[0] == b[0]                                        # the same u2 expression
        np.testing.assert_allclose(a[1], b[1], rtol=1e-12, atol=1e-14)  # J J^+ = I to round-off
