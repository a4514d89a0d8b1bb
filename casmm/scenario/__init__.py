"""Scenarios of the paper's simulation study: desired trajectories, disturbances, test conditions.

* :mod:`~casmm.scenario.trajectories`: Table 3 as a piecewise CasADi expression
  with exact derivatives, the reduced-coordinate map ``u_d`` of eq. (12), and a
  continuity report of the published trajectory.
* :mod:`~casmm.scenario.disturbances`: Section 4's ``d_ext(t)``, the perturbed
  "true" parameters and ``d_Δunc`` of Remark 1.
* :mod:`~casmm.scenario.conditions`: :class:`Scenario` and the paper's two test
  conditions (see docs/scenario.md for the reading of "0.5 and 8 times more").
"""

from casmm.scenario.conditions import PAPER_CONDITION_SCALES, SCENARIO_PRESETS, Scenario
from casmm.scenario.disturbances import (D_EXT_AMPLITUDES, PERTURBED_PARAMS, Disturbance, true_plant,
                                         uncertainty_disturbance)
from casmm.scenario.trajectories import (CONTINUITY_SIGNALS, DESIRED_OUTPUTS, PaperTrajectory, continuity_report,
                                         desired, format_continuity_report, lazy_trajectory_function,
                                         trajectory_function)

__all__ = ["PaperTrajectory", "desired", "trajectory_function", "lazy_trajectory_function", "continuity_report", "format_continuity_report",
           "DESIRED_OUTPUTS", "CONTINUITY_SIGNALS", "Disturbance", "true_plant", "uncertainty_disturbance", "D_EXT_AMPLITUDES",
           "PERTURBED_PARAMS", "Scenario", "SCENARIO_PRESETS", "PAPER_CONDITION_SCALES"]
