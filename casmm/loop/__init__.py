"""The closed loop: plant, integration, the continuous and the sampled-data loop, signals, metrics.

* :mod:`~casmm.loop.plant` — the task plant (14) and the joint plant (6), the wall as a
  constraint, :func:`compliant_wall_force`;
* :mod:`~casmm.loop.integrate` — RK4 sub-steps, the contact-onset projection, RK4's stability
  factor, the divergence test;
* :mod:`~casmm.loop.inputs` — the runtime inputs ``g, p_ctrl, p_plant, scales`` of every loop;
* :mod:`~casmm.loop.signals` — the one table of logged signals (:data:`OUTPUTS`,
  :data:`LOOP_OUTPUTS`, ...);
* :mod:`~casmm.loop.continuous` — :class:`ClosedLoop` (the law re-evaluated at every RK4 stage),
  :class:`SimOptions`, :class:`SimResult`, :func:`simulate`;
* :mod:`~casmm.loop.sampled` — :class:`SampledLoop` (ZOH torque, force-sensor delay and
  filter, compliant wall) and its plant step;
* :mod:`~casmm.loop.metrics` — the metrics of Table 6 and the constraint residuals;
* :mod:`~casmm.loop.batch` — :class:`BatchSimulator`: N runs of one loop in one mapped Function,
  metrics accumulated inside (its own ``METRIC_KEYS``).

Layers above (engine, export, theory, report, commands, studies) import these names from
``casmm.loop``.
"""

from casmm.loop.batch import BatchResult, BatchSimulator
from casmm.loop.continuous import (BACKENDS, CONTACT_MODES, FORCE_MEASUREMENTS, REF_KEYS, ClosedLoop, DataFields,
                                   SimOptions, SimResult, simulate)
from casmm.loop.inputs import INPUT_NAMES, input_symbols, pack_inputs
from casmm.loop.integrate import (DIVERGENCE_LIMIT, RK4_REAL_LIMIT, diverged_rows, first_divergence,
                                  onset_projection, rk4_stability_factor, rk4_substeps)
from casmm.loop.metrics import METRIC_KEYS, PAPER_TABLE6, SELF_MOTION_KEYS, compute_metrics
from casmm.loop.plant import PLANTS, JointPlant, Plant, TaskPlant, compliant_wall_force, make_plant
from casmm.loop.sampled import (CONTACT_MODELS, MAX_DELAY, SampledLoop, plant_measure_function, plant_step_function,
                                result_from_arrays)
from casmm.loop.signals import DESIRED_SIZES, ENGINE_EXTRA, LOOP_OUTPUTS, OUTPUTS, SIGNALS

__all__ = ["ClosedLoop", "BatchSimulator", "BatchResult", "SimOptions", "SimResult", "simulate", "SampledLoop",
           "DataFields", "OUTPUTS",
           "LOOP_OUTPUTS", "ENGINE_EXTRA", "SIGNALS", "DESIRED_SIZES", "REF_KEYS", "CONTACT_MODES", "CONTACT_MODELS",
           "FORCE_MEASUREMENTS", "BACKENDS", "MAX_DELAY", "RK4_REAL_LIMIT", "DIVERGENCE_LIMIT", "rk4_stability_factor",
           "rk4_substeps", "onset_projection", "diverged_rows", "first_divergence", "INPUT_NAMES", "input_symbols",
           "pack_inputs", "compliant_wall_force", "plant_step_function", "plant_measure_function",
           "result_from_arrays", "PLANTS", "Plant", "TaskPlant", "JointPlant", "make_plant", "compute_metrics",
           "METRIC_KEYS", "PAPER_TABLE6", "SELF_MOTION_KEYS"]
