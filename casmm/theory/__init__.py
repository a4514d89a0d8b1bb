"""The theory of the paper's Theorem 1, and gain synthesis on it (docs/theory.md).

Layout (each module's docstring says what it owns):

``error_model``       the error dynamics (18)-(19), V (30) and their CasADi Functions
``region``            the admissible configurations Q(t) of every supremum; the error system
``runs``              the cached robust closed loop the theory is checked on
``bounds``            rho, N_d, the M_ST eigenvalues (sampled + IPOPT), sigma, (29), (28), S_D
``trajectory_check``  V, V' along a simulated run against (32), (37), (38)
``sampled_data``      the sampled-data loop on a chip: rate limit, force-loop poles, compliant walls
``null_space``        the null-space term: the self-motion's decay and ISS bound, the term on (14), the joint rate limit
``certificates/``     the contract (base), the registry, ``analytic``, ``sdp``, ``linear-exact`` (funnel)
``verify``            everything ``casmm verify`` reports
``synthesis/``        the synthesis problem, bound-driven and tracking searches

The names below are the public face; import them from ``casmm.theory``.
"""

from casmm.theory.bounds import (CURVE_NAMES, METHODS, BoundCurves, Estimate, bound_curves, bound_curves_optimized,
                                 bound_curves_sampled, condition29, default_s_grid, domain_SD, k_required_29, sigma,
                                 ultimate_bounds)
from casmm.theory.certificates import (CERTIFICATES, Certificate, CertificateInputs, CertificateMethod,
                                       certificate_analytic, certificate_linear_exact, certificate_method,
                                       certificate_sdp, decrease_check, ltv_family, reference_jumps, run_certificate,
                                       sdp_decrease_lmi)
from casmm.theory.error_model import ErrorModel, error_model, gain_inputs, initial_z, u_error_gain
from casmm.theory.null_space import (decay_bound, joint_velocity_loop_path, null_space_function,
                                     null_space_trace, reduced_model_force_function)
from casmm.theory.region import COS_THETA2_MIN, DEFAULT_DELTA, ConfigurationRegion, ErrorSystem
from casmm.theory.runs import closed_loop, reference_run, run_for_region
from casmm.theory.synthesis import (OBJECTIVES, RK4_FACTOR_TOL, RobotProblem, TuneResult, gains_from_log,
                                    gains_from_vector, gains_to_log, pareto_front, tracking_objective, tune_bound,
                                    tune_tracking)
from casmm.theory.trajectory_check import TrajectoryCheck, cross_term_along, trajectory_check
from casmm.theory.verify import verify

__all__ = ["Estimate", "ErrorModel", "ConfigurationRegion", "BoundCurves", "TrajectoryCheck", "ErrorSystem",
           "error_model", "gain_inputs", "closed_loop", "reference_run", "run_for_region", "initial_z",
           "u_error_gain", "bound_curves", "bound_curves_sampled", "bound_curves_optimized", "default_s_grid",
           "sigma", "condition29", "k_required_29", "domain_SD", "ultimate_bounds", "trajectory_check",
           "cross_term_along", "METHODS", "CURVE_NAMES", "DEFAULT_DELTA", "COS_THETA2_MIN",
           "CERTIFICATES", "Certificate", "CertificateInputs", "CertificateMethod", "certificate_method",
           "run_certificate", "decrease_check", "certificate_analytic", "certificate_sdp", "certificate_linear_exact",
           "sdp_decrease_lmi", "ltv_family", "reference_jumps", "verify",
           "RobotProblem", "TuneResult", "tune_bound", "tune_tracking", "pareto_front", "tracking_objective",
           "gains_from_vector", "gains_to_log", "gains_from_log", "OBJECTIVES", "RK4_FACTOR_TOL",
           "null_space_function", "null_space_trace", "decay_bound", "reduced_model_force_function",
           "joint_velocity_loop_path"]
