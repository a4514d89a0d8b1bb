"""Independent physics-engine layer: the robot really rolling in MuJoCo (docs/engine.md).

:mod:`casmm.engine.mjcf` writes the planar MJCF (and the helpers every casmm MJCF uses),
:mod:`casmm.engine.scene` the rolling scene from :class:`~casmm.params.RobotParams`;
:mod:`casmm.engine.checks` reads casmm's coordinates from the engine and measures what the
CasADi model assumes (rolling without slip, its inertia). :mod:`casmm.engine.loop` closes casmm's
controller around the scene in short named stages, with the cascade (:mod:`casmm.engine.cascade`)
and the algebraic force loop (:mod:`casmm.engine.force_loop`); :mod:`casmm.engine.result` is the
run record and :mod:`casmm.engine.validation` the numbers the engine study reports.

MuJoCo is an optional dependency: generating the XML needs nothing, the checks and the loop
import ``mujoco`` when called.
"""

from casmm.engine.cascade import CascadeSettings
from casmm.engine.checks import (WHEEL_SIGN, Probe, casmm_S_v, joint_space_bias, joint_space_inertia,
                                 mass_model_difference, nonholonomic_slip, platform_tilt, set_state, state_from_engine,
                                 tip_sensor_force, velocity_map, wall_contact)
from casmm.engine.loop import (ENGINE_FORCE_MEASUREMENTS, ENGINE_METRIC_KEYS, MODES, EngineLoop, EngineOptions,
                               run_engine)
from casmm.engine.mjcf import planar_mjcf
from casmm.engine.result import EngineResult
from casmm.engine.scene import (CASTER_RADIUS, CASTER_X, MASS_MODELS, NAMES, SCENE_SURFACES, TIP_RADIUS,
                                WHEEL_STANDIN_MASS, SceneNames, contact_damping, platform_masses, rolling_scene_mjcf,
                                wall_geom_mjcf, wall_normal)

__all__ = ["rolling_scene_mjcf", "wall_geom_mjcf", "wall_normal", "SCENE_SURFACES", "platform_masses", "contact_damping", "SceneNames", "NAMES",
           "MASS_MODELS", "TIP_RADIUS", "CASTER_RADIUS", "CASTER_X", "WHEEL_STANDIN_MASS",
           "WHEEL_SIGN", "state_from_engine", "set_state", "velocity_map", "nonholonomic_slip",
           "joint_space_inertia", "joint_space_bias", "mass_model_difference", "platform_tilt",
           "wall_contact", "tip_sensor_force", "casmm_S_v", "Probe", "planar_mjcf",
           "EngineLoop", "EngineOptions", "EngineResult", "CascadeSettings", "run_engine", "MODES",
           "ENGINE_FORCE_MEASUREMENTS", "ENGINE_METRIC_KEYS"]
