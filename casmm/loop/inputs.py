"""The runtime inputs every closed-loop Function takes: gains, controller and plant parameters, scales.

A loop's step is one CasADi Function of ``(x, t, ..., g, p_ctrl, p_plant, scales, ...)``: the gain
vector ``g``, the nominal parameters the controller knows ``p_ctrl``, the base of the true plant's
parameters ``p_plant`` (:func:`casmm.scenario.true_plant` perturbs them at ``t``) and the
disturbance scales ``(ext_scale, unc_scale)``. Being inputs, not constants, one Function (and one
compiled library) serves every gain set, parameter set and both test conditions.
:func:`input_symbols` makes their symbols and :func:`pack_inputs` their numeric values, for the
continuous and the sampled loop alike.
"""

from __future__ import annotations

import numpy as np

from casmm.errors import ConfigError
from casmm.params import PARAM_NAMES, RobotParams

__all__ = ["INPUT_NAMES", "input_symbols", "pack_inputs"]

#: Names (and order) of the runtime inputs shared by every loop's step Function.
INPUT_NAMES = ("g", "p_ctrl", "p_plant", "scales")


def input_symbols(sym, n_g: int) -> list:
    """Symbols ``[g, p_ctrl, p_plant, scales]`` made with ``sym`` (``casadi.SX.sym`` or ``casadi.MX.sym``)."""
    return [sym(name, size) for name, size in zip(INPUT_NAMES, (n_g, len(PARAM_NAMES), len(PARAM_NAMES), 2))]


def pack_inputs(controller, scenario, params: RobotParams, gains=None, params_ctrl: RobotParams | None = None,
                params_plant: RobotParams | None = None, scales=None) -> dict:
    """Numeric values of :data:`INPUT_NAMES` as a dict.

    Parameters
    ----------
    controller : Controller
        Gives the gain vector (``controller.gain_vector(gains)``; its own gains when None).
    scenario : Scenario
        Gives the default scales ``(ext_scale, unc_scale)`` of its disturbance.
    params : RobotParams
        The loop's nominal parameters, the default of ``params_ctrl`` and ``params_plant``.
    gains, params_ctrl, params_plant, scales : optional
        Overrides.

    Raises
    ------
    ConfigError
        If ``scales`` does not hold two numbers.
    """
    # the controller's own record; a law with a null-space term also takes its base law's record
    accepted = tuple({type(controller.gains), type(getattr(controller, "base", controller).gains)})
    if gains is not None and not isinstance(gains, accepted):
        raise ConfigError(f"gains: expected a {accepted[0].__name__} record for the {controller.name} controller, "
                          f"got {type(gains).__name__}")
    for name, value in (("params_ctrl", params_ctrl), ("params_plant", params_plant)):
        if value is not None and not isinstance(value, RobotParams):
            raise ConfigError(f"{name}: expected a RobotParams, got {type(value).__name__}")
    dist = scenario.disturbance
    if scales is None:
        sc = np.array([dist.ext_scale, dist.unc_scale])
    else:
        sc = np.asarray(scales, dtype=float)
        if sc.size != 2:
            raise ConfigError(f"scales: expected (ext_scale, unc_scale), got {sc.size} numbers")
        sc = sc.reshape(2)
    return {"g": controller.gain_vector(gains), "p_ctrl": (params_ctrl or params).vector(),
            "p_plant": (params_plant or params).vector(), "scales": sc}
