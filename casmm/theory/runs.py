"""The simulated runs the theory is made of: the robust controller's closed loop on a scenario.

The admissible region Q(t) is a tube around a simulated configuration path, the trajectory
check differentiates V along the simulator's own right-hand side, and the synthesis searches
differentiate through the loop's horizon Function. All of them use the one cached
:class:`casmm.loop.ClosedLoop` of the robust controller per (scenario, options) built here, so
the CasADi graph is built once per process.
"""

from __future__ import annotations

import functools

from casmm.control.gains import Gains
from casmm.control.robust import RobustController
from casmm.loop import ClosedLoop, SimOptions
from casmm.scenario import Scenario

__all__ = ["closed_loop", "reference_run", "run_for_region"]


@functools.lru_cache(maxsize=8)
def _closed_loop(scenario, options):
    return ClosedLoop(RobustController(), scenario, options)


def closed_loop(scenario: Scenario, options: SimOptions | None = None) -> ClosedLoop:
    """The cached :class:`casmm.loop.ClosedLoop` of the robust controller on ``scenario``.

    Parameters
    ----------
    scenario : Scenario
    options : SimOptions, optional
        Default ``SimOptions()``.
    """
    return _closed_loop(scenario, options or SimOptions())


def reference_run(gains: Gains, scenario: Scenario, options: SimOptions | None = None, backend: str = "vm"):
    """Simulate the robust controller with ``gains`` on ``scenario`` (the loop is built once and cached).

    Returns
    -------
    SimResult
        Raises ``FloatingPointError`` (:class:`casmm.errors.DivergenceError`) if the run diverges.
    """
    return closed_loop(scenario, options).run(backend=backend, gains=gains)


def run_for_region(gains: Gains, scenario: Scenario, options: SimOptions | None = None):
    """The run whose configuration path defines the admissible region Q(t) for ``gains``.

    The gains' own run; if it diverges (e.g. the ``k`` that (29) asks for is too stiff for RK4
    at the scenario's step), the paper gains' run of the same task, whose tube the constants are
    then estimated on.

    Returns
    -------
    tuple
        ``(SimResult, diverged)``: ``diverged`` is the first line of the divergence message, or
        ``""`` when the gains' own run is returned.
    """
    try:
        return reference_run(gains, scenario, options), ""
    except FloatingPointError as exc:
        return reference_run(Gains.paper(), scenario, options), str(exc).splitlines()[0]
