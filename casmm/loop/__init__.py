"""The closed loop: plant, integration, the continuous and the sampled-data loop, signals, metrics.

(Transitional face: the implementations move here from simulate.py, plant.py, metrics.py and
codegen.py; import these names from ``casmm.loop``.)
"""

from casmm.codegen import (LOOP_OUTPUTS, SampledLoop, compliant_wall_force, plant_measure_function,
                           plant_step_function, result_from_arrays)
from casmm.metrics import METRIC_KEYS, PAPER_TABLE6, compute_metrics
from casmm.plant import PLANTS, make_plant
from casmm.simulate import (BACKENDS, CONTACT_MODES, FORCE_MEASUREMENTS, OUTPUTS, RK4_REAL_LIMIT, ClosedLoop,
                            DataFields, SimOptions, SimResult, rk4_stability_factor, simulate)

__all__ = ["ClosedLoop", "SimOptions", "SimResult", "simulate", "SampledLoop", "DataFields", "OUTPUTS",
           "LOOP_OUTPUTS", "CONTACT_MODES", "FORCE_MEASUREMENTS", "BACKENDS", "RK4_REAL_LIMIT",
           "rk4_stability_factor", "compliant_wall_force", "plant_step_function", "plant_measure_function",
           "result_from_arrays", "PLANTS", "make_plant", "compute_metrics", "METRIC_KEYS", "PAPER_TABLE6"]
