"""The user's design (docs/your-robot.md): one record of robot, surface, trajectory, conditions, sensor,
limits, null space and cascade, read from one versioned file and digested; every command takes it.

* :mod:`~casmm.design.design`: :class:`Design` and its sections, and the records it makes (scenario,
  loop options, engine options).
* :mod:`~casmm.design.io`: the one reader of design files (TOML, JSON) and the template writer of
  ``casmm init``.
"""

from casmm.design.design import DESIGN_SCHEMA, PAPER_LIMITS, Condition, Design, Sensor, table3_on
from casmm.design.io import (DESIGN_PRESETS, design_from_dict, design_template, read_design, resolve_design,
                             write_template)

__all__ = ["DESIGN_SCHEMA", "DESIGN_PRESETS", "PAPER_LIMITS", "Condition", "Design", "Sensor", "design_from_dict",
           "design_template", "read_design", "resolve_design", "table3_on", "write_template"]
