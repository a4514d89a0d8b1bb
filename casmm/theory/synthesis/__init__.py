"""Gain synthesis: bound-driven and simulation-driven searches over diagonal k, alpha1, alpha2, K_lambda.

Two searches, one problem contract (:mod:`~casmm.theory.synthesis.problem`: ``evaluate``,
``certify``, ``rho_at_z0``, ``tau0``, ``describe``; :class:`RobotProblem` is the mobile
manipulator on the paper's scenarios):

* bound-driven (:func:`tune_bound`, :mod:`~casmm.theory.synthesis.bound`): minimise a
  certificate's eps3 subject to the certificate being valid with a margin and to a torque
  budget; :func:`pareto_front` exposes the trade-off bound vs effort;
* simulation-driven (:func:`tune_tracking`, :mod:`~casmm.theory.synthesis.tracking`): a weighted
  RMSE_p, RMSE_f, TV_tau, TEC objective over the disturbed scenarios, minimised by SLSQP with
  exact gradients from CasADi's reverse AD through the closed-loop ``mapaccum``, against
  Nelder-Mead at equal wall time.

Everything is seeded and every result carries its provenance (scenarios, method, bounds, seed).
"""

from casmm.theory.synthesis.bound import pareto_front, tune_bound
from casmm.theory.synthesis.problem import (LOG_BOUNDS, RK4_FACTOR_TOL, SEARCH_METRICS, RobotProblem, TuneResult,
                                            gains_from_log, gains_from_vector, gains_to_log, initial_stiffness)
from casmm.theory.synthesis.tracking import TimeBudget, tracking_objective, tune_tracking

__all__ = ["RobotProblem", "TuneResult", "tune_bound", "tune_tracking", "pareto_front", "tracking_objective",
           "gains_from_vector", "gains_to_log", "gains_from_log", "initial_stiffness", "OBJECTIVES", "RK4_FACTOR_TOL",
           "LOG_BOUNDS", "SEARCH_METRICS", "TimeBudget"]

#: Objectives accepted by ``casmm tune``.
OBJECTIVES = ("bound", "tracking")
