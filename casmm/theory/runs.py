"""The simulated runs the theory is made of: the robust controller's closed loop on a scenario.

The admissible region Q(t) is a tube around a simulated configuration path, the trajectory
check differentiates V along the simulator's own right-hand side, and the synthesis searches
differentiate through the loop's horizon Function. All of them use the one cached
:class:`casmm.loop.ClosedLoop` of the robust controller per (scenario, options, params) built
here, so the CasADi graph is built once per process and robot.

Every entry takes the robot's nominal parameters ``params`` (a :class:`~casmm.params.RobotParams`,
None: the paper's robot): the loop's controller model, the base of its true plant and its
initial state are that robot's, so a user's robot is never silently replaced by the paper's.
"""

from __future__ import annotations

import functools

from casmm.control.gains import Gains
from casmm.control.robust import RobustController
from casmm.errors import ConfigError
from casmm.loop import ClosedLoop, SimOptions
from casmm.params import RobotParams
from casmm.scenario import Scenario

__all__ = ["closed_loop", "reference_run", "run_for_region"]


@functools.lru_cache(maxsize=8)
def _closed_loop(scenario, options, params):
    # params is part of the key (a frozen, hashable RobotParams; None = the paper's robot), so two
    # robots never share a loop
    return ClosedLoop(RobustController(), scenario, options, params)


def _check_params(params) -> None:
    if params is not None and not isinstance(params, RobotParams):
        raise ConfigError(f"params: expected a RobotParams or None, got {type(params).__name__}")


def closed_loop(scenario: Scenario, options: SimOptions | None = None,
                params: RobotParams | None = None) -> ClosedLoop:
    """The cached :class:`casmm.loop.ClosedLoop` of the robust controller on ``scenario``.

    Parameters
    ----------
    scenario : Scenario
    options : SimOptions, optional
        Default ``SimOptions()``.
    params : RobotParams, optional
        The robot's nominal parameters (default :meth:`RobotParams.paper`).
    """
    _check_params(params)
    return _closed_loop(scenario, options or SimOptions(), params)


def reference_run(gains: Gains, scenario: Scenario, options: SimOptions | None = None, backend: str = "vm",
                  params: RobotParams | None = None):
    """Simulate the robust controller with ``gains`` on ``scenario`` (the loop is built once and cached).

    Parameters
    ----------
    gains : Gains
    scenario : Scenario
    options : SimOptions, optional
    backend : {"vm", "compiled"}
    params : RobotParams, optional
        The robot's nominal parameters (default the paper's).

    Returns
    -------
    SimResult
        Raises ``FloatingPointError`` (:class:`casmm.errors.DivergenceError`) if the run diverges.
    """
    return closed_loop(scenario, options, params).run(backend=backend, gains=gains)


def run_for_region(gains: Gains, scenario: Scenario, options: SimOptions | None = None,
                   params: RobotParams | None = None):
    """The run whose configuration path defines the admissible region Q(t) for ``gains``.

    The gains' own run; if it diverges (e.g. the ``k`` that (29) asks for is too stiff for RK4
    at the scenario's step), the paper gains' run of the same task on the same robot, whose tube
    the constants are then estimated on.

    Parameters
    ----------
    gains : Gains
    scenario : Scenario
    options : SimOptions, optional
    params : RobotParams, optional
        The robot's nominal parameters (default the paper's).

    Returns
    -------
    tuple
        ``(SimResult, diverged)``: ``diverged`` is the first line of the divergence message, or
        ``""`` when the gains' own run is returned.
    """
    try:
        return reference_run(gains, scenario, options, params=params), ""
    except FloatingPointError as exc:
        return reference_run(Gains.paper(), scenario, options, params=params), str(exc).splitlines()[0]
