"""C export of the controller, the plant and the sampled-data closed loop.

Three CasADi Functions are the whole product; the exporter, the embedded
study and the tests use the very same objects:

``casmm_ctrl_step`` — :func:`controller_step_function`
    One sample of a :class:`~casmm.control.base.Controller`, built from its
    ``law`` (never a second derivation)::

        (q[5], nu[4], lambda_h, t, dt, e0[n_xc], g[n_g], p[25]) -> (tau[4], e0_next[n_xc], lambda_c)

    The reference ``u_d, u_d', u_d'', lambda_d`` (Table 3) and the contact
    schedule are computed inside from ``t``. The state rule is forward Euler
    at the sample rate, ``e0(k+1) = e0(k) + dt * e0'(k)`` with the law's
    ``xc_dot`` (for the robust law ``u_d(t_k) - u(q_k)``, eq. (15)): causal,
    it uses only the sample just taken, and ``tau(k)`` uses ``e0(k)``.

    It takes ``(q, nu)``, not ``(X_T, X_T', q)``: the robust law needs
    ``u(q)``, ``u'(q, nu)``, ``B_ST^+(q)`` and ``A_a T(q)``, so ``q`` is needed
    anyway, and ``X_T, X_T'`` are ``X_T(q)``, ``J_jt(q) nu`` — the encoders
    (wheels, joints) and odometry measure ``q, nu``. Asking the caller for
    ``X_T, X_T'`` too would make firmware re-implement the kinematics (a
    second source of truth) and admit inconsistent inputs.

``casmm_plant_step`` — :func:`plant_step_function`
    One zero-order-hold step of the chosen plant fidelity (``task`` or
    ``joint``, :mod:`casmm.plant`)::

        (x[n_x+1], tau[4], t, dt, p[25], scales[2], wall[2]) -> (x_next, lambda_h, gap, gap_rate)

    ``substeps`` RK4 steps of ``dt/substeps`` with ``tau`` held; the true
    plant is ``p`` perturbed as in Section 4 (same expressions as
    :class:`~casmm.simulate.ClosedLoop`). The last state entry is the contact
    flag. ``contact="rigid"``: the paper's schedule, bilateral on ``[T1, T2)``;
    the flag for the next step is set from the schedule at ``t + dt`` (snapped
    to 1 ns so a grid ``k dt`` that misses ``T1`` by an ulp still switches on
    time) and the state is projected onto the wall when contact starts.
    ``contact="compliant"``: no constraint; the wall is the law
    :func:`compliant_wall_force` with ``wall = (k_w, c_w)``. ``lambda_h`` is the
    contact force at the start of the step under the held ``tau``.

``casmm_loop_step`` — :class:`SampledLoop`
    One sample of the sampled-data loop composed of the two above plus a
    force-sensor model (``delay`` samples, optional first-order filter);
    ``SampledLoop.horizon`` maps it over the scenario with ``mapaccum``.

:func:`export` generates C for these (CasADi ``CodeGenerator``), writes the
typed API, harness, build files, reference data and a JSON manifest into a
temporary folder and renames it into place. Policy, API and findings:
docs/export.md.
"""

from __future__ import annotations

import datetime
import functools
import hashlib
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from casmm.control.base import Controller
from casmm.model import model_functions, reduced_functions
from casmm.params import PARAM_NAMES, RobotParams
from casmm.plant import PLANTS, make_plant
from casmm.scenario import DESIRED_OUTPUTS, Disturbance, Scenario, lazy_trajectory_function, trajectory_function
from casmm.simulate import SimResult
from casmm.control.function import controller_step_function
from casmm.errors import ExportError

__all__ = ["controller_step_function", "plant_step_function", "plant_measure_function", "compliant_wall_force",
           "SampledLoop", "LOOP_OUTPUTS", "CONTACT_MODELS", "export", "ExportResult", "ExportError",
           "C_WARN_FLAGS", "C_OPT_FLAGS", "GENERATOR_OPTIONS", "write_rows", "read_rows", "function_sha256",
           "loop_input_row", "result_from_arrays"]

#: Warning flags every hand-written and generated file builds with (issue 5).
C_WARN_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")
#: Optimisation used by the export's Makefile and the benchmarks.
C_OPT_FLAGS = ("-O2",)
#: CasADi CodeGenerator options. ``with_mem=False``: no memory-object entry
#: points (the Functions hold no solver or external that needs one, so
#: CasADi emits ``_checkout`` returning 0 and an empty ``_release``);
#: ``thread_safe=False`` is then moot. No statics are generated except
#: ``static const`` tables (checked by the exporter and by ``nm`` in the tests).
GENERATOR_OPTIONS = {"with_header": True, "with_mem": False, "thread_safe": False, "casadi_real": "double",
                     "casadi_int": "long long int", "verbose": True}

CONTACT_MODELS = ("rigid", "compliant")

#: Per-sample outputs ``y`` of the closed loop, in order (name, size).
LOOP_OUTPUTS = (("t", 1), ("tau", 4), ("lambda_h", 1), ("lambda_meas", 1), ("lambda_c", 1), ("lambda_d", 1),
                ("X_T", 3), ("X_d", 3), ("u", 3), ("u_d", 3), ("q", 5), ("nu", 4), ("e0", 3), ("contact", 1),
                ("Theta", 1), ("nonholonomic", 1), ("gap_end", 1), ("vn_end", 1))

#: Force-measurement delays :class:`SampledLoop` builds (samples).
MAX_DELAY = 5

#: Samples per mapaccum call in SampledLoop.run (bounds its memory to ~200 MB).
RUN_CHUNK = 12_000

#: Controller/plant reference rows written into an export's data/ folder (evenly spaced samples).
REFERENCE_ROWS = 1000

_NP = len(PARAM_NAMES)

# Units of the exported Functions' inputs and outputs, by name, for the manifest.
_UNITS = {"q": "m, m, rad, rad, rad", "nu": "rad/s", "lambda_h": "N", "t": "s", "dt": "s", "e0": "m s",
          "g": "gains (see gain_names)", "p": "RobotParams.vector()", "tau": "N m", "e0_next": "m s",
          "lambda_c": "N", "x": "state (plant: see plant.n_x; loop: closed_loop.n_x)", "x_next": "state, as x",
          "scales": "(ext_scale, unc_scale)", "wall": "(k_w N/m, c_w N s/m)", "gap": "m (> 0 inside the wall)",
          "gap_rate": "m/s", "X_T": "m", "p_ctrl": "RobotParams.vector()", "p_plant": "RobotParams.vector()",
          "y": "LOOP_OUTPUTS"}


# --------------------------------------------------------------------------------------------- pieces

def compliant_wall_force(gap, gap_rate, wall):
    """Normal force of the compliant wall (N), SX: ``max(0, k_w gap + c_w gap')`` inside, 0 outside.

    Kelvin-Voigt spring-damper on the penetration ``gap = u2`` (m, > 0 inside
    the wall, :meth:`casmm.plant.Plant.gap`) with ``wall = (k_w, c_w)``. The
    clip at 0 keeps the wall from pulling when the tip leaves faster than the
    spring relaxes (the damper would otherwise glue it); outside (gap <= 0)
    there is no force, so contact starts and ends by itself.
    """
    k_w, c_w = wall[0], wall[1]
    return ca.if_else(gap > 0, ca.fmax(0, k_w * gap + c_w * gap_rate), 0)


def _true_plant(t, p, scales):
    """True parameters and ``d(t)`` of Section 4 — the expressions of ClosedLoop._closed_loop_rhs."""
    base = Disturbance(1.0, 1.0)
    p_true = p + scales[1] * (base.true_params(t, p) - p)
    d = scales[0] * base.d_ext(t)
    return p_true, d


def _check_controller(controller):
    if not isinstance(controller, Controller):
        raise ExportError(f"controller: expected a casmm Controller, got {type(controller).__name__}")


def _check_scenario(scenario):
    if not isinstance(scenario, Scenario):
        raise ExportError(f"scenario: expected a casmm Scenario, got {type(scenario).__name__}")


def _check_plant(plant, contact, substeps):
    if plant not in PLANTS:
        raise ExportError(f"plant: expected one of {sorted(PLANTS)}, got {plant!r}")
    if contact not in CONTACT_MODELS:
        raise ExportError(f"contact: expected one of {CONTACT_MODELS}, got {contact!r}")
    if not (isinstance(substeps, (int, np.integer)) and not isinstance(substeps, bool) and 1 <= substeps <= 1000):
        raise ExportError(f"substeps: expected an integer in [1, 1000], got {substeps!r}")


@functools.lru_cache(maxsize=None)
def _plant_parts(plant_name, surface, contact, baumgarte):
    """SX pieces of the plant: RK4 stage, force with an affine torque, measurement, projection."""
    plant = make_plant(plant_name, surface)
    n = plant.n_x
    xp, tau0, tau_lam = ca.SX.sym("xp", n), ca.SX.sym("tau0", 4), ca.SX.sym("tau_lam", 4)
    t, p, scales, flag, wall = ca.SX.sym("t"), ca.SX.sym("p", _NP), ca.SX.sym("scales", 2), ca.SX.sym("flag"), \
        ca.SX.sym("wall", 2)
    p_true, d = _true_plant(t, p, scales)
    if contact == "rigid":
        xdot, lam = plant.ode(xp, tau0, tau_lam, flag, p_true, d, baumgarte)
    else:
        gap, vn = plant.gap(xp, p_true)
        xdot, lam = plant.ode(xp, tau0, tau_lam, 0, p_true, d, baumgarte, compliant_wall_force(gap, vn, wall))
    ins, names = [xp, tau0, t, p, scales, flag, wall], ["xp", "tau", "t", "p", "scales", "contact", "wall"]
    stage = ca.Function("casmm_plant_stage", ins, [ca.substitute(xdot, tau_lam, ca.DM.zeros(4)),
                                                    ca.substitute(lam, tau_lam, ca.DM.zeros(4))],
                        names, ["xdot", "lambda_h"], {"cse": True})
    force = ca.Function("casmm_plant_force", [xp, tau0, tau_lam, t, p, scales, flag, wall], [lam],
                        ["xp", "tau0", "tau_lam", "t", "p", "scales", "contact", "wall"], ["lambda_h"], {"cse": True})
    xf = ca.SX.sym("x", n + 1)
    q, nu = plant.measure(xf[0:n], p)
    measure = ca.Function("casmm_plant_measure", [xf, p], [ca.densify(q), ca.densify(nu),
                                                           ca.densify(model_functions().X_T(q, p))],
                          ["x", "p"], ["q", "nu", "X_T"], {"cse": True})
    g_, v_ = plant.gap(xp, p)
    gap_fn = ca.Function("casmm_plant_gap", [xp, p], [g_, v_], ["xp", "p"], ["gap", "gap_rate"], {"cse": True})
    keep = ca.Function("casmm_keep", [xp, p], [xp])
    project = ca.Function("casmm_project", [xp, p], [plant.project(xp, p, bilateral=True)], {"cse": True})
    on_contact = ca.Function.conditional("casmm_onset", [keep], project)
    return plant, stage, force, measure, gap_fn, on_contact


def _snap_ns(t):
    """``t`` rounded to the nearest nanosecond (exact for |t| < 9e6 s)."""
    return ca.floor(t * 1e9 + 0.5) / 1e9


def plant_step_function(plant: str, scenario: Scenario, substeps: int = 1, contact: str = "rigid",
                        baumgarte: float = 20.0) -> ca.Function:
    """``casmm_plant_step`` (MX over SX stages) — see the module docstring.

    Parameters
    ----------
    plant : {"task", "joint"}
    scenario : Scenario
        Its trajectory gives the contact schedule; its surface the wall.
    substeps : int
        RK4 steps per call (``dt / substeps`` each) with the torque held.
    contact : {"rigid", "compliant"}
    baumgarte : float
        Constraint stabilisation rate (1/s), as :class:`~casmm.simulate.SimOptions`.
    """
    _check_plant(plant, contact, substeps)
    _check_scenario(scenario)
    return _plant_step(plant, scenario.trajectory, scenario.surface, int(substeps), contact, float(baumgarte))


@functools.lru_cache(maxsize=None)
def _plant_step(plant_name, trajectory, surface, substeps, contact, baumgarte):
    plant, stage, _, _, gap_fn, on_contact = _plant_parts(plant_name, surface, contact, baumgarte)
    n = plant.n_x
    X, TAU, T, DT = ca.MX.sym("x", n + 1), ca.MX.sym("tau", 4), ca.MX.sym("t"), ca.MX.sym("dt")
    P, SC, W = ca.MX.sym("p", _NP), ca.MX.sym("scales", 2), ca.MX.sym("wall", 2)
    xs, flag = X[0:n], X[n]
    h = DT / substeps
    lam0 = None
    for i in range(substeps):
        ti = T + i * h
        k1, lam_i = stage(xs, TAU, ti, P, SC, flag, W)
        if lam0 is None:
            lam0 = lam_i
        k2 = stage(xs + h / 2 * k1, TAU, ti + h / 2, P, SC, flag, W)[0]
        k3 = stage(xs + h / 2 * k2, TAU, ti + h / 2, P, SC, flag, W)[0]
        k4 = stage(xs + h * k3, TAU, ti + h, P, SC, flag, W)[0]
        xs = xs + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    gap_end, vn_end = gap_fn(xs, P)
    if contact == "rigid":
        phase = trajectory_function(trajectory, surface)(_snap_ns(T + DT))
        new = dict(zip(DESIRED_OUTPUTS, phase))["contact_phase"]
        onset = new * (1 - flag)
        x_next = ca.vertcat(on_contact(onset, xs, P), new)
    else:
        x_next = ca.vertcat(xs, 0)
    return ca.Function("casmm_plant_step", [X, TAU, T, DT, P, SC, W], [x_next, lam0, gap_end, vn_end],
                       ["x", "tau", "t", "dt", "p", "scales", "wall"], ["x_next", "lambda_h", "gap", "gap_rate"])


def plant_measure_function(plant: str, scenario: Scenario, contact: str = "rigid",
                           baumgarte: float = 20.0) -> ca.Function:
    """``casmm_plant_measure(x[n_x+1], p) -> (q, nu, X_T)`` (SX)."""
    _check_plant(plant, contact, 1)
    _check_scenario(scenario)
    return _plant_parts(plant, scenario.surface, contact, float(baumgarte))[3]


# --------------------------------------------------------------------------------------------- loop

class SampledLoop:
    """Sampled-data closed loop: controller step (ZOH torque) + plant step + force-sensor model.

    State ``x = [plant state (n_x), contact flag, e0 (n_xc), sensor]`` with
    ``sensor = [m, b_1 .. b_d]`` for ``delay = d >= 1`` (``m`` the filter
    output, ``b_i = lambda_h(k-i)``) and empty for ``delay = 0``.

    Force measurement seen by the controller at sample k:

    * ``delay = 0``: ``lambda_h(k)`` itself. With rigid contact the force
      depends on the torque being computed, so the loop is solved exactly
      (torque affine in the force, as in ClosedLoop) — the paper's algebraic
      loop, not realisable on hardware. With the compliant wall the force is a
      function of the state only, so this is an ideal instantaneous sensor.
    * ``delay = d``: ``m(k) = (1 - beta) m(k-1) + beta lambda_h(k-d)`` with
      ``beta = 1 - exp(-dt / filter_tau)`` (first-order lag discretised
      exactly for a held input) or ``beta = 1`` without filter (pure delay).

    ``lambda_h(k)`` is the contact force at ``t_k`` under the torque ``tau(k)``
    (the plant step's output).

    Parameters
    ----------
    controller : Controller
    scenario : Scenario
    plant : {"task", "joint"}
    dt : float, optional
        Control period (s), default ``scenario.dt``; ``T3 / dt`` must be an integer.
    substeps : int
        Plant RK4 sub-steps per control period.
    delay : int
        Force measurement delay in samples, 0..MAX_DELAY.
    filter_tau : float, optional
        First-order sensor filter time constant (s); needs ``delay >= 1``.
    contact : {"rigid", "compliant"}
    params : RobotParams, optional
        Nominal parameters (controller's model, base of the true plant).
    """

    def __init__(self, controller: Controller, scenario: Scenario, *, plant: str = "task", dt: float | None = None,
                 substeps: int = 1, delay: int = 0, filter_tau: float | None = None, contact: str = "rigid",
                 params: RobotParams | None = None, baumgarte: float = 20.0):
        _check_controller(controller)
        _check_scenario(scenario)
        _check_plant(plant, contact, substeps)
        if not (isinstance(delay, (int, np.integer)) and not isinstance(delay, bool) and 0 <= delay <= MAX_DELAY):
            raise ExportError(f"delay: expected an integer number of samples in [0, {MAX_DELAY}], got {delay!r}")
        if filter_tau is not None:
            if not (isinstance(filter_tau, (int, float)) and math.isfinite(filter_tau) and filter_tau > 0):
                raise ExportError(f"filter_tau: expected a time constant > 0 (s) or None, got {filter_tau!r}")
            if delay == 0:
                raise ExportError("filter_tau: a sensor filter needs delay >= 1 (a filtered algebraic loop is "
                                  "not modelled)")
        dt = scenario.dt if dt is None else dt
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ExportError(f"dt: expected a sample period > 0 (s), got {dt!r}")
        n = scenario.trajectory.T3 / dt
        if abs(n - round(n)) > 1e-9 * max(1.0, n):
            raise ExportError(f"dt: T3 = {scenario.trajectory.T3} s must be a whole number of samples, got dt = {dt}")
        self.controller, self.scenario, self.plant_name = controller, scenario, plant
        self.dt, self.n_steps, self.substeps = float(dt), int(round(n)), int(substeps)
        self.delay, self.filter_tau, self.contact = int(delay), filter_tau, contact
        self.params = params or RobotParams.paper()
        self.baumgarte = float(baumgarte)
        self.ctrl = controller_step_function(controller, scenario)
        self.plant_step = plant_step_function(plant, scenario, substeps, contact, baumgarte)
        parts = _plant_parts(plant, scenario.surface, contact, self.baumgarte)
        self.plant = parts[0]
        self.measure = parts[3]
        self.n_xp = self.plant.n_x + 1
        self.n_xc = controller.n_xc
        self.n_sensor = 0 if delay == 0 else 1 + delay
        self.n_x = self.n_xp + self.n_xc + self.n_sensor
        self.n_y = sum(s for _, s in LOOP_OUTPUTS)
        self.step = self._build(parts)
        self._horizons = {}

    # ---------------------------------------------------------------- build
    def _ctrl_affine(self):
        """SX ``(tau0, tau_lam)`` of the controller step: torque at lambda = 0 and d tau / d lambda."""
        f = self.ctrl
        s = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
        tau = f(*s)[0]
        lam = s[2]
        tau0, tau_lam = ca.substitute(tau, lam, 0), ca.jacobian(tau, lam)
        if ca.depends_on(tau_lam, lam):
            raise ExportError(f"controller {self.controller.name}: torque must be affine in the measured force")
        ins = [v for i, v in enumerate(s) if i != 2]
        return ca.Function("casmm_ctrl_affine", ins, [tau0, tau_lam], {"cse": True})

    def _build(self, parts) -> ca.Function:
        plant, _, force, measure, gap_fn, _ = parts
        sc, npl = self.scenario, plant.n_x
        nxp, nxc, d = self.n_xp, self.n_xc, self.delay
        X, T, DT = ca.MX.sym("x", self.n_x), ca.MX.sym("t"), ca.MX.sym("dt")
        G, PC = ca.MX.sym("g", self.controller.n_g), ca.MX.sym("p_ctrl", _NP)
        PP, SC, W = ca.MX.sym("p_plant", _NP), ca.MX.sym("scales", 2), ca.MX.sym("wall", 2)
        xpf, e0 = X[0:nxp], X[nxp:nxp + nxc]
        flag = xpf[npl]
        q, nu, X_T = measure(xpf, PP)
        if d == 0:
            tau0, tau_lam = self._ctrl_affine()(q, nu, T, DT, e0, G, PC)
            lam_meas = force(xpf[0:npl], tau0, tau_lam, T, PP, SC, flag, W)
            sensor_next = ca.MX(0, 1)
        else:
            s = X[nxp + nxc:]
            m_prev, buf = s[0], s[1:]
            beta = 1 if self.filter_tau is None else 1 - ca.exp(-DT / self.filter_tau)
            lam_meas = (1 - beta) * m_prev + beta * buf[d - 1]
        tau, e0_next, lam_c = self.ctrl(q, nu, lam_meas, T, DT, e0, G, PC)
        xpf_next, lam_h, gap_end, vn_end = self.plant_step(xpf, tau, T, DT, PP, SC, W)
        if d > 0:
            sensor_next = ca.vertcat(lam_meas, lam_h, *([buf[0:d - 1]] if d > 1 else []))
        ref = dict(zip(DESIRED_OUTPUTS, lazy_trajectory_function(sc.trajectory, sc.surface)(T)))
        red, fm = reduced_functions(sc.surface), model_functions()
        contact = flag if self.contact == "rigid" else ref["contact_phase"]
        outs = {"t": T, "tau": tau, "lambda_h": lam_h, "lambda_meas": lam_meas, "lambda_c": lam_c,
                "lambda_d": ref["lambda_d"], "X_T": X_T, "X_d": ref["X_d"], "u": red.u(q, PP), "u_d": ref["u_d"],
                "q": q, "nu": nu, "e0": e0 if nxc else ca.MX.zeros(3), "contact": contact,
                "Theta": red.Theta(q, PP), "nonholonomic": fm.A_v(q, PP) @ (fm.S(q, PP) @ nu)[0:3],
                "gap_end": gap_end, "vn_end": vn_end}
        y = ca.vertcat(*[outs[k] for k, _ in LOOP_OUTPUTS])
        x_next = ca.vertcat(xpf_next, e0_next, sensor_next)
        return ca.Function("casmm_loop_step", [X, T, DT, G, PC, PP, SC, W], [x_next, y],
                           ["x", "t", "dt", "g", "p_ctrl", "p_plant", "scales", "wall"], ["x_next", "y"])

    # ---------------------------------------------------------------- running
    def initial_state(self, params: RobotParams | None = None) -> np.ndarray:
        """Plant at the scenario's initial state (flag 0), zero controller and sensor state."""
        init = self.scenario.initial
        p = (params or self.params).vector()
        xp0 = self.plant.initial_state(init.q0, np.asarray(init.nu0), p)
        return np.r_[xp0, 0.0, self.controller.initial_state(), np.zeros(self.n_sensor)]

    def inputs(self, gains=None, scales=None, wall=(0.0, 0.0), params_ctrl: RobotParams | None = None,
               params_plant: RobotParams | None = None) -> dict:
        """Numeric inputs of :attr:`step` besides ``x, t`` (defaults: scenario scales, nominal params)."""
        dist = self.scenario.disturbance
        return {"dt": self.dt, "g": self.controller.gain_vector(gains),
                "p_ctrl": (params_ctrl or self.params).vector(), "p_plant": (params_plant or self.params).vector(),
                "scales": np.array([dist.ext_scale, dist.unc_scale]) if scales is None
                else np.asarray(scales, dtype=float).reshape(2),
                "wall": np.asarray(wall, dtype=float).reshape(2)}

    def horizon_function(self, n_steps: int | None = None, backend: str = "vm") -> ca.Function:
        """``step.mapaccum`` over ``n_steps`` (default the scenario); ``compiled`` maps the compiled step."""
        n = self.n_steps if n_steps is None else int(n_steps)
        if backend not in ("vm", "compiled"):
            raise ExportError(f"backend: expected 'vm' or 'compiled', got {backend!r}")
        key = (n, backend)
        if key not in self._horizons:
            if backend == "vm":
                base = self.step
            else:
                from casmm.compiled import compile_function

                base = compile_function(self.step)
            self._horizons[key] = base.mapaccum("casmm_loop_horizon", n)
        return self._horizons[key]

    def run(self, backend: str = "vm", gains=None, scales=None, wall=(0.0, 0.0), n_steps: int | None = None,
            t0: float = 0.0, x0=None, check: bool = True) -> SimResult:
        """Run the loop and return a :class:`~casmm.simulate.SimResult` (metrics as for ClosedLoop).

        ``check=False`` returns diverged runs too (``provenance["diverged_at"]``
        is the first bad sample or None) instead of raising FloatingPointError.
        """
        n = self.n_steps if n_steps is None else int(n_steps)
        inp = self.inputs(gains, scales, wall)
        x0 = self.initial_state() if x0 is None else np.asarray(x0, dtype=float)
        tic = time.perf_counter()
        X, Y = self.simulate(x0, n, inp, t0, backend)
        wall_s = time.perf_counter() - tic
        res = result_from_arrays(X, Y, self.dt, wall_s=wall_s)
        bad = ~np.isfinite(res.x).all(axis=1) | (np.abs(res.x).max(axis=1) > 1e8)
        k = int(np.argmax(bad)) if bad.any() else None
        res.provenance.update(self.describe(), backend=backend, diverged_at=k,
                              gains=(gains or self.controller.gains).to_dict(), scales=inp["scales"].tolist(),
                              wall=inp["wall"].tolist())
        if check and k is not None:
            raise FloatingPointError(f"sampled loop diverged at t = {t0 + k * self.dt:.4f} s "
                                     f"({self.describe_short()})")
        return res

    def simulate(self, x0, n_steps: int, inp: dict, t0: float = 0.0, backend: str = "vm"):
        """States after each sample (n x n_x) and outputs (n x n_y) from ``x0`` at ``t_k = t0 + k dt``.

        Runs in chunks of RUN_CHUNK samples (CasADi's mapaccum keeps per-step buffers, ~17 kB a
        step, 2 GB for 120,000); after a divergence the remaining rows are NaN.
        """
        x = np.asarray(x0, dtype=float)
        Xs, Ys = [], []
        for start in range(0, n_steps, RUN_CHUNK):
            m = min(RUN_CHUNK, n_steps - start)
            t = t0 + (start + np.arange(m))[None, :] * self.dt  # the same doubles as one arange(n) * dt
            Xn, Y = self.horizon_function(m, backend)(x, t, inp["dt"], inp["g"], inp["p_ctrl"], inp["p_plant"],
                                                      inp["scales"], inp["wall"])
            Xs.append(np.asarray(Xn).T)
            Ys.append(np.asarray(Y).T)
            x = Xs[-1][-1]
            if not np.isfinite(x).all() and start + m < n_steps:
                rest = n_steps - start - m
                Xs.append(np.full((rest, self.n_x), np.nan))
                Ys.append(np.full((rest, self.n_y), np.nan))
                break
        return np.vstack(Xs), np.vstack(Ys)

    def describe(self) -> dict:
        return {"controller": self.controller.name, "scenario": self.scenario.name, "plant": self.plant_name,
                "dt": self.dt, "substeps": self.substeps, "delay": self.delay, "filter_tau": self.filter_tau,
                "contact": self.contact, "baumgarte": self.baumgarte}

    def describe_short(self) -> str:
        return (f"{self.controller.name}, {self.plant_name} plant, {1 / self.dt:g} Hz, delay {self.delay}, "
                f"filter {self.filter_tau}, {self.contact} contact")

    def output_offsets(self) -> dict:
        off, out = 0, {}
        for name, size in LOOP_OUTPUTS:
            out[name] = (off, size)
            off += size
        return out


def result_from_arrays(X: np.ndarray, Y: np.ndarray, dt: float, wall_s: float = float("nan")) -> SimResult:
    """A :class:`SimResult` from the loop's states ``X`` (N x n_x) and outputs ``Y`` (N x n_y).

    ``gap_before``/``vn_before`` (the metrics' onset gap) are the previous
    sample's end-of-step gap, i.e. before the onset projection.
    """
    data, off = {}, 0
    for name, size in LOOP_OUTPUTS:
        v = Y[:, off:off + size]
        data[name] = v[:, 0] if size == 1 else v
        off += size
    data["gap_before"] = np.r_[np.nan, data["gap_end"][:-1]]
    data["vn_before"] = np.r_[np.nan, data["vn_end"][:-1]]
    return SimResult(data=data, x=X, dt=dt, provenance={}, wall_s=wall_s)


# --------------------------------------------------------------------------------------------- files

def write_rows(path: Path, rows: np.ndarray, header: str = "") -> None:
    """Harness text file: one row per call, ``%.17g`` (exact round trip), ``#`` header lines."""
    rows = np.atleast_2d(np.asarray(rows, dtype=float))
    with open(path, "w") as fh:
        for line in header.splitlines():
            fh.write(f"# {line}\n")
        np.savetxt(fh, rows, fmt="%.17g")


def read_rows(path: Path, n_cols: int) -> np.ndarray:
    """Rows written by the harness (or :func:`write_rows`) as an (n, n_cols) array."""
    lines = [ln for ln in Path(path).read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    flat = np.array(" ".join(lines).split(), dtype=float)
    if flat.size % n_cols:
        raise ValueError(f"{path}: {flat.size} numbers is not a whole number of rows of {n_cols}")
    return flat.reshape(-1, n_cols)


def _columns(f: ca.Function, outputs: bool = False) -> str:
    n = f.n_out() if outputs else f.n_in()
    name = f.name_out if outputs else f.name_in
    nnz = f.nnz_out if outputs else f.nnz_in
    return " ".join(f"{name(i)}[{nnz(i)}]" for i in range(n))


def loop_input_row(loop: SampledLoop, n_steps: int, t0: float, x0, inp: dict) -> np.ndarray:
    """The single row of ``harness loop``: ``n_steps t0 dt x0 g p_ctrl p_plant scales wall``."""
    return np.r_[n_steps, t0, inp["dt"], x0, inp["g"], inp["p_ctrl"], inp["p_plant"], inp["scales"], inp["wall"]]


def function_sha256(f: ca.Function) -> str:
    """sha256 of ``f.serialize()``: the expression, independent of the Python object."""
    return hashlib.sha256(f.serialize().encode()).hexdigest()


def _sha256_file(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _c_list(values) -> str:
    vals = [float(v) for v in np.ravel(values)]
    return ", ".join(repr(v) if math.isfinite(v) else "0.0" for v in vals) if vals else "0.0"


# --------------------------------------------------------------------------------------------- export

@dataclass(frozen=True)
class ExportResult:
    """What :func:`export` wrote: the folder, its manifest, and the build log if it built."""

    path: Path
    manifest: dict
    built: bool = False
    build_log: str = ""


def _generate(functions: list[ca.Function], folder: Path) -> None:
    cg = ca.CodeGenerator("casmm_gen.c", dict(GENERATOR_OPTIONS))
    for f in functions:
        cg.add(f)
    cg.generate(str(folder) + os.sep)
    src = (folder / "casmm_gen.c").read_text()
    # no writable statics: every `static` at file scope must be const data or a function
    for line in src.splitlines():
        s = line.strip()
        if s.startswith("static ") and not s.startswith("static const ") and "(" not in s.split("=")[0]:
            raise ExportError(f"generated code has a mutable static ({s[:60]}...); refusing to export")
    if "malloc" in src or "calloc" in src:
        raise ExportError("generated code allocates memory; refusing to export")


def _y_offsets() -> str:
    lines, off = [], 0
    for name, size in LOOP_OUTPUTS:
        lines.append(f"#define CASMM_Y_{name.upper():<14s} {off:3d}  /* size {size} */")
        off += size
    return "\n".join(lines) + "\n"


def _state_descriptions(loop: SampledLoop) -> tuple[str, str]:
    plant_state = {"task": "q[5], phi_L, phi_R, u'[3]", "joint": "q[5], phi_L, phi_R, nu[4]"}[loop.plant_name]
    meas = "none (force loop solved exactly)" if loop.delay == 0 else \
        f"filter output m, lambda_h(k-1..k-{loop.delay})"
    return plant_state, meas


def _reference_data(loop: SampledLoop, folder: Path, n_steps: int, inp: dict) -> dict:
    """Run the Python loop (VM) and write harness inputs/expected outputs along it into ``folder/data``."""
    data = folder / "data"
    data.mkdir()
    x0 = loop.initial_state()
    Xn, Y = loop.simulate(x0, n_steps, inp, 0.0, "vm")
    bad = ~np.isfinite(Xn).all(axis=1) | (np.abs(Xn).max(axis=1) > 1e8) | ~np.isfinite(Y).all(axis=1)
    diverged_at = int(np.argmax(bad)) if bad.any() else None
    if diverged_at is not None:
        # the loop is unstable with these gains/options (a finding, not an export error): keep the
        # reference up to the last good sample so the C can still be checked against it
        n_steps = max(diverged_at, 1)
        Xn, Y = Xn[:n_steps], Y[:n_steps]
    Y_full = Y
    write_rows(data / "loop.in", loop_input_row(loop, n_steps, 0.0, x0, inp),
               f"casmm-harness loop input: n_steps t0 dt x0[{loop.n_x}] g[{loop.controller.n_g}] p_ctrl[{_NP}] "
               f"p_plant[{_NP}] scales[2] wall[2]")
    write_rows(data / "loop.expected", np.hstack([Xn, Y]),
               f"casmm-harness loop expected (Python VM): x_next[{loop.n_x}] y[{loop.n_y}]")
    # controller and plant inputs along the run, at most REFERENCE_ROWS evenly spaced samples
    # (with every sample of the first contact onset), so the folder stays small
    off = loop.output_offsets()
    X = np.vstack([x0, Xn[:-1]])
    even = np.linspace(0, n_steps - 1, min(n_steps, REFERENCE_ROWS)).round().astype(int)
    switches = np.flatnonzero(np.diff(Y[:, off["contact"][0]]) != 0)
    onset = switches[0] + np.arange(-2, 4) if switches.size else np.array([], dtype=int)
    rows = np.unique(np.r_[even, onset[(onset >= 0) & (onset < n_steps)]])
    X, Y = X[rows], Y[rows]
    col = lambda name: Y[:, off[name][0]:off[name][0] + off[name][1]]  # noqa: E731
    N = len(rows)
    ctrl_in = np.hstack([col("q"), col("nu"), col("lambda_meas"), col("t"), np.full((N, 1), inp["dt"]),
                         X[:, loop.n_xp:loop.n_xp + loop.n_xc], np.tile(inp["g"], (N, 1)),
                         np.tile(inp["p_ctrl"], (N, 1))])
    ctrl_out = _map_eval(loop.ctrl, ctrl_in)
    write_rows(data / "ctrl_step.in", ctrl_in, f"casmm-harness ctrl_step input: {_columns(loop.ctrl)}")
    write_rows(data / "ctrl_step.expected", ctrl_out,
               f"casmm-harness ctrl_step expected (Python VM): {_columns(loop.ctrl, True)}")
    plant_in = np.hstack([X[:, 0:loop.n_xp], col("tau"), col("t"), np.full((N, 1), inp["dt"]),
                          np.tile(inp["p_plant"], (N, 1)), np.tile(inp["scales"], (N, 1)),
                          np.tile(inp["wall"], (N, 1))])
    plant_out = _map_eval(loop.plant_step, plant_in)
    write_rows(data / "plant_step.in", plant_in, f"casmm-harness plant_step input: {_columns(loop.plant_step)}")
    write_rows(data / "plant_step.expected", plant_out,
               f"casmm-harness plant_step expected (Python VM): {_columns(loop.plant_step, True)}")
    if diverged_at is not None:
        return {"diverged_at_s": diverged_at * loop.dt, "steps_written": n_steps}
    m = result_from_arrays(Xn, Y_full, loop.dt).metrics()
    return {k: m[k] for k in ("rmse_x", "rmse_y", "rmse_z", "rmse_f", "tv_tauL", "tv_tauR", "tv_tau1", "tv_tau2",
                              "tec", "max_force_err")}


def _map_eval(f: ca.Function, rows: np.ndarray) -> np.ndarray:
    """Evaluate ``f`` (VM) on every row of concatenated inputs; rows of concatenated outputs."""
    sizes = [f.nnz_in(i) for i in range(f.n_in())]
    cuts = np.cumsum([0] + sizes)
    if rows.shape[1] != cuts[-1]:
        raise ValueError(f"{f.name()}: rows have {rows.shape[1]} columns, expected {cuts[-1]}")
    fm = f.map(rows.shape[0])
    outs = fm(*[rows[:, cuts[i]:cuts[i + 1]].T for i in range(len(sizes))])
    outs = outs if isinstance(outs, (list, tuple)) else [outs]
    return np.hstack([np.asarray(o).T for o in outs])


def _publish(tmp: Path, out: Path) -> None:
    """Move the finished ``tmp`` folder to ``out``; an earlier export there is replaced, anything else refused."""
    if out.exists():
        if not out.is_dir():
            raise ExportError(f"--out {out}: exists and is not a folder")
        contents = [p for p in out.iterdir() if p.name != ".casmm-write-test"]
        if contents and not (out / "casmm_export.json").is_file():
            raise ExportError(f"--out {out}: folder is not empty and not a casmm export; refusing to replace it")
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
        try:
            os.replace(tmp, out)
        except OSError:
            os.replace(old, out)
            raise
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)


def _build(folder: Path, compiler: str | None) -> str:
    make = shutil.which("make")
    if make is None:
        raise ExportError("build: `make` not found on PATH")
    cmd = [make, "-s", "-C", str(folder)]
    if compiler:
        cmd.append(f"CC={compiler}")
    proc = subprocess.run(cmd, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    log = (proc.stdout + proc.stderr).strip()
    if proc.returncode != 0 or log:
        first = log.splitlines()[0] if log else f"exit status {proc.returncode}"
        raise ExportError(f"build failed or warned ({' '.join(cmd)}): {first}")
    return log


def export(out, *, controller="robust", gains=None, plant: str = "task", steps: int | None = None,
           scenario: Scenario | None = None, params: RobotParams | None = None, dt: float | None = None,
           substeps: int = 1, delay: int = 0, filter_tau: float | None = None, contact: str = "rigid",
           wall=(0.0, 0.0), build: bool = False, compiler: str | None = None,
           reference: bool = True) -> ExportResult:
    """Write a self-contained C export into the folder ``out`` (see docs/export.md).

    Everything is written into a temporary sibling folder and renamed into
    place at the end, so a failure (bad option, generator error, failed
    ``build``) leaves no folder behind; an earlier export at ``out`` is replaced.

    Parameters
    ----------
    out : str or Path
        Destination folder (created; its parent must be writable).
    controller : {"robust", "model-based"} or Controller
    gains : gains record, optional
        Default: the controller's defaults (Table 5 for robust).
    plant : {"task", "joint"}
    steps : int, optional
        Samples of the reference closed loop written to ``data/`` (default the
        scenario's, 12,000 at 1 kHz). The C closed loop takes N at run time.
    scenario : Scenario, optional
        Default :meth:`Scenario.paper` (1).
    dt, substeps, delay, filter_tau, contact
        As :class:`SampledLoop` (``dt``: the sample period of the reference loop and of
        ``CASMM_DT``; the C functions take ``dt`` at run time).
    wall : (k_w, c_w)
        Default compliant-wall values recorded in the header (compliant contact).
    build : bool
        Run ``make`` in the temporary folder first (fails on any warning).
    compiler : str, optional
        ``CC`` for ``build``.
    reference : bool
        Run the Python reference closed loop and write ``data/`` (needed by ``make check``).

    Raises
    ------
    ExportError
        Unknown option, wrong-shaped gains, unwritable or foreign folder, failed build.
    """
    from casmm import __version__
    from casmm.codegen_templates import CMAKELISTS, EXPORT_C, EXPORT_H, HARNESS_C, MAKEFILE, README_MD
    from casmm.control import make_controller

    if isinstance(controller, str):
        try:
            ctrl = make_controller(controller, gains)
        except ValueError as exc:
            raise ExportError(str(exc)) from None
    else:
        _check_controller(controller)
        ctrl = controller if gains is None else type(controller)(gains)
    scenario = scenario or Scenario.paper(1)
    _check_scenario(scenario)
    loop = SampledLoop(ctrl, scenario, plant=plant, dt=dt, substeps=substeps, delay=delay, filter_tau=filter_tau,
                       contact=contact, params=params)
    n_steps = loop.n_steps if steps is None else steps
    if not (isinstance(n_steps, (int, np.integer)) and not isinstance(n_steps, bool) and 1 <= n_steps <= 10_000_000):
        raise ExportError(f"steps: expected an integer in [1, 10000000], got {n_steps!r}")
    wall = np.asarray(wall, dtype=float).reshape(-1)
    if wall.size != 2 or not np.isfinite(wall).all() or (wall < 0).any():
        raise ExportError(f"wall: expected (k_w, c_w) >= 0, got {wall.tolist()}")
    out = Path(out)
    parent = out.parent if str(out.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=parent))
    except OSError as exc:
        raise ExportError(f"--out {out}: folder is not writable ({exc.strerror or exc})") from None
    try:
        functions = [loop.ctrl, loop.plant_step, loop.measure, loop.step]
        _generate(functions, tmp)
        inp = loop.inputs(wall=wall)
        stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
        plant_state, meas_state = _state_descriptions(loop)
        common = {"casmm_version": __version__, "generated_utc": stamp, "controller": ctrl.name, "plant": plant,
                  "contact": contact}
        x0 = loop.initial_state()
        (tmp / "casmm_export.h").write_text(EXPORT_H.substitute(
            common, nxc=ctrl.n_xc, ng=ctrl.n_g, np=_NP, nxp=loop.n_xp, nx=loop.n_x, ny=loop.n_y,
            gain_names=", ".join(ctrl.gain_names), plant_state=plant_state, meas_state=meas_state,
            y_offsets=_y_offsets(), dt=repr(loop.dt), n_steps=int(n_steps), scenario=scenario.name,
            substeps=loop.substeps, delay=loop.delay, filter_tau=repr(float(filter_tau or 0.0))))
        (tmp / "casmm_export.c").write_text(EXPORT_C.substitute(
            common, gains=_c_list(inp["g"]), params=_c_list(inp["p_plant"]), scales=_c_list(inp["scales"]),
            wall=_c_list(inp["wall"]), x0=_c_list(x0)))
        (tmp / "harness.c").write_text(HARNESS_C.substitute(common))
        rtol = {"ctrl_rtol": "1e-12", "loop_rtol": "1e-9"}
        flags = {"warn": " ".join(C_WARN_FLAGS), "opt": " ".join(C_OPT_FLAGS)}
        (tmp / "Makefile").write_text(MAKEFILE.substitute(common, **flags, **rtol))
        (tmp / "CMakeLists.txt").write_text(CMAKELISTS.substitute(common, **flags))
        (tmp / "README.md").write_text(README_MD.substitute(common, **flags))
        ref_metrics = _reference_data(loop, tmp, int(n_steps), inp) if reference else None
        manifest = _manifest(loop, ctrl, scenario, functions, inp, x0, int(n_steps), stamp, ref_metrics, tmp)
        (tmp / "casmm_export.json").write_text(json.dumps(manifest, indent=2, default=str) + "\n")
        log = _build(tmp, compiler) if build else ""
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)  # mkdtemp made it private
        _publish(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return ExportResult(path=out, manifest=manifest, built=build, build_log=log)


def _manifest(loop, ctrl, scenario, functions, inp, x0, n_steps, stamp, ref_metrics, folder) -> dict:
    from casmm import __version__

    fns = {}
    for f in functions:
        sz = f.sz_arg(), f.sz_res(), f.sz_iw(), f.sz_w()
        fns[f.name()] = {
            "inputs": [{"name": f.name_in(i), "size": f.nnz_in(i), "unit": _UNITS.get(f.name_in(i), "")}
                       for i in range(f.n_in())],
            "outputs": [{"name": f.name_out(i), "size": f.nnz_out(i), "unit": _UNITS.get(f.name_out(i), "")}
                        for i in range(f.n_out())],
            "sha256_serialized": function_sha256(f),
            "work": dict(zip(("sz_arg", "sz_res", "sz_iw", "sz_w"), map(int, sz)))}
    files = {p.relative_to(folder).as_posix(): _sha256_file(p) for p in sorted(folder.rglob("*")) if p.is_file()}
    return {
        "format": "casmm-export-1",
        "generated_utc": stamp,
        "casmm_version": __version__,
        "casadi_version": ca.__version__,
        "python": sys.version.split()[0],
        "platform": f"{sys.platform}-{platform.machine()}",
        "controller": {"name": ctrl.name, "class": type(ctrl).__name__, "gains": ctrl.gains.to_dict(),
                       "gain_names": list(ctrl.gain_names), "gain_vector": inp["g"].tolist(), "n_xc": ctrl.n_xc,
                       "state_rule": "forward Euler at the sample rate: e0(k+1) = e0(k) + dt * xc_dot(k) "
                                     "(robust: xc_dot = u_d(t_k) - u(q_k), eq. (15))"},
        "plant": {"fidelity": loop.plant_name, "n_x": loop.plant.n_x, "substeps": loop.substeps,
                  "integrator": "RK4 with the torque held (ZOH)", "contact": loop.contact,
                  "baumgarte": loop.baumgarte},
        "force_measurement": {"delay_samples": loop.delay, "filter_tau": loop.filter_tau},
        "closed_loop": {"n_x": loop.n_x, "n_y": loop.n_y, "outputs": [list(o) for o in LOOP_OUTPUTS],
                        "dt": loop.dt, "reference_steps": n_steps, "x0": x0.tolist(),
                        "reference_metrics_python": ref_metrics},
        "scenario": scenario.to_dict(),
        "params": {"names": list(PARAM_NAMES), "vector": inp["p_plant"].tolist(), "record": loop.params.to_dict()},
        "defaults": {"scales": inp["scales"].tolist(), "wall": inp["wall"].tolist()},
        "functions": fns,
        "generator": {"tool": "casadi.CodeGenerator", "options": dict(GENERATOR_OPTIONS), "file": "casmm_gen.c",
                      "functions_added": [f.name() for f in functions]},
        "build": {"warn_flags": list(C_WARN_FLAGS), "opt_flags": list(C_OPT_FLAGS),
                  "suppressed_in_generated_file_only": ["-Wunused-parameter"],
                  "library": "build/libcasmm_export.a", "harness": "build/harness"},
        "files_sha256": files,
    }
