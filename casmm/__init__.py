"""casmm: a CasADi workbench for robust position/force control of mobile manipulators.

The package face re-exports the objects most users need; each lives in one
module (see docs/architecture.md). They are imported on first use (``casmm.ClosedLoop``,
``from casmm import Scenario``), so ``import casmm`` alone, and the command line's ``--version``
and ``--help``, load neither CasADi nor NumPy.

Messages go through :mod:`logging`: each module that reports has ``logging.getLogger(__name__)``
under the ``casmm`` logger, which has only a ``NullHandler`` (a library configures no output; the
``casmm`` command line installs its own handler, docs/cli.md). To see a library call's progress:
``logging.basicConfig(level=logging.INFO)`` or ``logging.getLogger("casmm").setLevel(logging.INFO)``
with a handler of your own.
"""

import logging

# the standard library convention: without it, Python's last-resort handler would print casmm's
# warnings on stderr in an application that configured no logging
logging.getLogger(__name__).addHandler(logging.NullHandler())

#: The casmm version, PEP 440; every ``--json`` output and gains file records it.
__version__ = "0.4.0"  # the one place: pyproject.toml reads it ([tool.setuptools.dynamic])

__all__ = ["RobotParams", "InitialState", "Gains", "PARAM_NAMES", "MobileManipulator", "ReducedModel",
           "SingularConfigurationError", "Plane", "TiltedPlane", "Cylinder", "PaperTrajectory", "Disturbance",
           "Scenario", "RobustController", "ModelBasedController", "ModelBasedGains", "ClosedLoop", "SimOptions",
           "SimResult", "simulate", "__version__"]

#: The re-exported names, imported on first use (PEP 562): ``import casmm.cli`` for ``casmm --version``
#: must not pay for CasADi, NumPy and the loop (issue 28: <= 0.1 s), while ``casmm.RobotParams`` and
#: ``from casmm import ClosedLoop`` work as before.
_FACE = frozenset(__all__) - {"__version__"}


def __getattr__(name: str):
    """The re-exported object ``name``: the first access imports the whole face at once.

    Raises
    ------
    AttributeError
        ``name`` is not re-exported (so that ``from casmm import <submodule>`` still imports it).
    """
    if name not in _FACE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from casmm.control import ModelBasedController, ModelBasedGains, RobustController
    from casmm.control.gains import Gains
    from casmm.loop import ClosedLoop, SimOptions, SimResult, simulate
    from casmm.model import (Cylinder, MobileManipulator, Plane, ReducedModel, SingularConfigurationError,
                             TiltedPlane)
    from casmm.params import PARAM_NAMES, InitialState, RobotParams
    from casmm.scenario import Disturbance, PaperTrajectory, Scenario

    face = {k: v for k, v in locals().items() if k in _FACE}
    globals().update(face)
    return face[name]


def __dir__():
    return sorted(set(globals()) | _FACE)
