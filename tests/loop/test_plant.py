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
