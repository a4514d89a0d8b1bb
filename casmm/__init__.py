"""casmm: a CasADi workbench for robust position/force control of mobile manipulators.

The package face re-exports the objects most users need; each lives in one
module (see docs/architecture.md).
"""

from casmm.control import ModelBasedController, ModelBasedGains, RobustController
from casmm.model import (Cylinder, MobileManipulator, Plane, ReducedModel, SingularConfigurationError,
                         TiltedPlane)
from casmm.params import PARAM_NAMES, InitialState, RobotParams
from casmm.control.gains import Gains
from casmm.scenario import Disturbance, PaperTrajectory, Scenario
from casmm.loop import ClosedLoop, SimOptions, SimResult, simulate

__version__ = "0.1.0"  # the one place: pyproject.toml reads it ([tool.setuptools.dynamic])

__all__ = ["RobotParams", "InitialState", "Gains", "PARAM_NAMES", "MobileManipulator", "ReducedModel",
           "SingularConfigurationError", "Plane", "TiltedPlane", "Cylinder", "PaperTrajectory", "Disturbance",
           "Scenario", "RobustController", "ModelBasedController", "ModelBasedGains", "ClosedLoop", "SimOptions",
           "SimResult", "simulate", "__version__"]
