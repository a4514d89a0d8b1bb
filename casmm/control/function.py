"""A controller's law as CasADi Functions: built here, once, for every loop that runs it.

A :class:`~casmm.control.base.Controller` is a symbolic law. Each closed loop needs it in one of
three shapes, and all three are built from :func:`law_output` (the one place that hands the law
its :class:`~casmm.control.base.ControlSignals`):

* inline, for the continuous loop's stage (:func:`law_output` itself, with the reference as
  symbols and the measured force either a symbol or a state entry);
* :func:`controller_function` — ``casmm_controller(t, q, nu, xc, lam_meas, contact, g, p) ->
  (tau, xc_dot)``, the reference evaluated from ``t``; the engine loop calls it;
* :func:`controller_step_function` — ``casmm_ctrl_step(q, nu, lambda_h, t, dt, e0, g, p) ->
  (tau, e0_next, lambda_c)``, one sample with forward-Euler state update and the contact phase of
  the schedule; the sampled loop and the C export use it.

:func:`affine_split` is the one check that the torque is affine in the measured force, which
every loop needs to solve the algebraic force loop exactly.
"""

from __future__ import annotations

import casadi as ca

from casmm.control.base import ControlOutput, Controller, ControlSignals
from casmm.errors import ConfigError
from casmm.model import model_functions, reduced_functions
from casmm.params import PARAM_NAMES
from casmm.scenario import DESIRED_OUTPUTS, Scenario, trajectory_function

__all__ = ["REF_KEYS", "law_output", "affine_split", "controller_function", "controller_step_function",
           "check_controller", "check_scenario"]

#: The reference signals a law reads, in the order of a stage's ``ref`` input: (name, size).
REF_KEYS = (("u_d", 3), ("udot_d", 3), ("uddot_d", 3), ("lambda_d", 1))

_NP = len(PARAM_NAMES)


def check_controller(controller, error=ConfigError) -> None:
    """Raise ``error`` naming the field unless ``controller`` is a casmm Controller."""
    if not isinstance(controller, Controller):
        raise error(f"controller: expected a casmm Controller, got {type(controller).__name__}")


def check_scenario(scenario, error=ConfigError) -> None:
    """Raise ``error`` naming the field unless ``scenario`` is a casmm Scenario."""
    if not isinstance(scenario, Scenario):
        raise error(f"scenario: expected a casmm Scenario, got {type(scenario).__name__}")


def law_output(controller: Controller, surface, *, t, q, nu, xc, lam, contact, ref: dict, g, p) -> ControlOutput:
    """``controller.law`` on these signals with the model Functions of ``surface`` (SX in, SX out).

    ``ref`` maps (at least) the names of :data:`REF_KEYS` to symbols or expressions.
    """
    sig = ControlSignals(t=t, q=q, nu=nu, xc=xc, lam=lam, contact=contact, ref=ref, g=g, p=p,
                         model=model_functions(), reduced=reduced_functions(surface))
    return controller.law(sig)


def affine_split(expr, lam, what: str, controller: Controller):
    """``(expr at lam = 0, d expr / d lam)``, checked to be affine in the measured force ``lam``.

    Raises
    ------
    ConfigError
        If ``expr`` is not affine in ``lam`` (the algebraic force loop could not be solved exactly).
    """
    e0, e_lam = ca.substitute(expr, lam, 0), ca.jacobian(expr, lam)
    if ca.depends_on(e_lam, lam):
        raise ConfigError(f"controller {controller.name}: {what} must be affine in the measured force")
    return e0, e_lam


def controller_function(controller: Controller, scenario: Scenario) -> ca.Function:
    """ONE Function for ``controller.law`` with the scenario's reference evaluated from ``t``.

    ``casmm_controller(t, q, nu, xc, lam_meas, contact, g, p) -> (tau, xc_dot)``. ``p`` is the
    controller's (nominal) parameter vector, ``g`` its gain vector. Both outputs must be affine
    in ``lam_meas`` (the same requirement the continuous loop checks), which the engine loop uses
    to solve the force loop in ``algebraic`` mode.
    """
    check_controller(controller)
    t = ca.SX.sym("t")
    q, nu = ca.SX.sym("q", 5), ca.SX.sym("nu", 4)
    xc = ca.SX.sym("xc", controller.n_xc)
    lam, c = ca.SX.sym("lam_meas"), ca.SX.sym("contact")
    g, p = ca.SX.sym("g", controller.n_g), ca.SX.sym("p", _NP)
    vals = dict(zip(DESIRED_OUTPUTS, trajectory_function(scenario.trajectory, scenario.surface)(t)))
    out = law_output(controller, scenario.surface, t=t, q=q, nu=nu, xc=xc, lam=lam, contact=c,
                     ref={k: vals[k] for k, _ in REF_KEYS}, g=g, p=p)
    xc_dot = out.xc_dot if out.xc_dot.numel() else ca.SX(controller.n_xc, 1)
    for name, e in (("torque", out.tau), ("xc_dot", xc_dot)):
        if ca.depends_on(ca.jacobian(e, lam), lam):
            raise ConfigError(f"controller {controller.name}: {name} must be affine in the measured force")
    return ca.Function("casmm_controller", [t, q, nu, xc, lam, c, g, p], [out.tau, xc_dot],
                       ["t", "q", "nu", "xc", "lam_meas", "contact", "g", "p"], ["tau", "xc_dot"], {"cse": True})


def controller_step_function(controller: Controller, scenario: Scenario) -> ca.Function:
    """``casmm_ctrl_step`` (SX): one sample of ``controller`` on ``scenario``'s trajectory and surface.

    ``(q[5], nu[4], lambda_h, t, dt, e0[n_xc], g[n_g], p[25]) -> (tau[4], e0_next[n_xc], lambda_c)``.
    The reference and the contact phase are computed inside from ``t``; the state rule is forward
    Euler at the sample rate, ``e0(k+1) = e0(k) + dt * xc_dot(k)``: causal, it uses only the
    sample just taken, and ``tau(k)`` uses ``e0(k)`` (docs/export.md). The gains are the runtime
    input ``g``, so the Function depends only on the controller's class, the trajectory and the
    surface (cached on those).
    """
    check_controller(controller)
    check_scenario(scenario)
    key = (controller.cache_key(), controller.n_xc, controller.n_g, scenario.trajectory, scenario.surface)
    if key not in _CTRL_CACHE:
        _CTRL_CACHE[key] = _controller_step(controller, *key[1:])
    return _CTRL_CACHE[key]


# (controller.cache_key(), n_xc, n_g, trajectory, surface) -> Function; the gains are a runtime input
_CTRL_CACHE: dict = {}


def _controller_step(controller, n_xc, n_g, trajectory, surface):
    q, nu, lam, t, dt = ca.SX.sym("q", 5), ca.SX.sym("nu", 4), ca.SX.sym("lambda_h"), ca.SX.sym("t"), ca.SX.sym("dt")
    xc, g, p = ca.SX.sym("e0", n_xc), ca.SX.sym("g", n_g), ca.SX.sym("p", _NP)
    ref = dict(zip(DESIRED_OUTPUTS, trajectory_function(trajectory, surface)(t)))
    out = law_output(controller, surface, t=t, q=q, nu=nu, xc=xc, lam=lam, contact=ref["contact_phase"], ref=ref,
                     g=g, p=p)
    if out.xc_dot.shape != (n_xc, 1) and not (n_xc == 0 and out.xc_dot.numel() == 0):
        raise ConfigError(f"controller {controller.name}: xc_dot has shape {out.xc_dot.shape}, expected ({n_xc}, 1)")
    e0_next = xc + dt * out.xc_dot if n_xc else ca.SX(0, 1)
    lam_c = out.signals.get("lambda_c", ca.SX(0))
    return ca.Function("casmm_ctrl_step", [q, nu, lam, t, dt, xc, g, p],
                       [ca.densify(out.tau), ca.densify(e0_next), ca.densify(lam_c)],
                       ["q", "nu", "lambda_h", "t", "dt", "e0", "g", "p"], ["tau", "e0_next", "lambda_c"],
                       {"cse": True})
