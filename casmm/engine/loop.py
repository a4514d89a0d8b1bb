"""casmm's controller in closed loop with the rolling MuJoCo scene (docs/engine.md, "Closed loops").

The same symbolic law that :class:`~casmm.simulate.ClosedLoop` integrates is wrapped in ONE
``casadi.Function`` by :func:`controller_function`,

    casmm_controller(t, q, nu, xc, lam_meas, contact, g, p) -> (tau, xc_dot),

with the scenario's reference (Table 3, eq. (12)) evaluated inside from ``t``. The engine loop
calls it at the control rate (1 kHz by default) with the state and force measured in MuJoCo.
Nothing of the control law is re-implemented here.

Two ways of closing the loop (:data:`MODES`):

``torque``
    The controller's ``tau`` is applied as wheel and joint torques (``d.ctrl``), held for one
    control period (zero-order hold), saturated at :attr:`EngineOptions.torque_limit`.
``cascade``
    The paper's Section 5 structure. The torque-level controller does not produce a velocity,
    so casmm defines its **velocity command** as the velocity of casmm's joint-space model (6)
    driven by that torque: at every control step

        nu_cmd += dt * M_j^-1 (tau - C_j nu - N_j + J_jt^T A_a^T lam_meas)      (nominal p)

    evaluated at the measured ``(q, nu)`` with the measured force (an admittance: in contact
    the model's acceleration is driven by the force error the torque leaves). The wheel part
    gives the platform command ``v = r (w_R + w_L)/2``, ``omega = r (w_R - w_L)/(2 l)``
    (``v`` optionally scaled, the paper halves it), which goes through the acceleration
    limits (rate limiter, +-2.5 m/s^2 and +-3.5 rad/s^2) and a wheel-velocity PID to wheel
    torques. The arm part, clipped at the joint velocity limit (20 rad/s), is integrated to
    joint-angle commands tracked by a joint-position PID (the paper's effort interface),
    with ROS's soft velocity limit on the effort. :class:`CascadeSettings` holds the numbers.

The controller state (the robust law's ``e0``) is integrated by forward Euler at the control
rate, ``e0_{k+1} = e0_k + dt_c * xc_dot_k``: the rectangle rule a discrete controller
implements (ClosedLoop integrates it with RK4 inside the continuous loop; the difference is
O(dt_c) on a state whose derivative is the position error).

Force measurement (:data:`ENGINE_FORCE_MEASUREMENTS`, the names of ClosedLoop's options):
``delayed`` gives the controller the contact force of the previous engine step (what a sampled
sensor can deliver); ``algebraic`` solves ``lam = Lambda(tau(lam))`` within the step, as the
paper's Simulink model and ClosedLoop's default do: the applied torque is affine in the
measured force and the engine's contact force is a monotone, piecewise-linear function of it,
so Newton steps on the active piece (Brent's method as the fallback) find the fixed point from
the acceleration stage of ``mj_forward`` (typically 4 evaluations per contact step). It
reproduces the idealized setting in the engine; no hardware can do it.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from casmm.control.base import Controller
from casmm.engine.checks import set_state
from casmm.engine.scene import NAMES, TIP_RADIUS, platform_masses, rolling_scene_mjcf
from casmm.model import model_functions, reduced_functions
from casmm.model.surfaces import Plane
from casmm.params import PARAM_NAMES, RobotParams
from casmm.scenario import DESIRED_OUTPUTS, Scenario, trajectory_function
from casmm.simulate import DataFields
from casmm.control.function import controller_function
from casmm.errors import EngineDiverged

__all__ = ["MODES", "ENGINE_FORCE_MEASUREMENTS", "FORCE_SOURCES", "CascadeSettings", "EngineOptions",
           "EngineLoop", "EngineResult", "EngineDiverged", "controller_function", "model_rate_function",
           "inverse_dynamics_function", "ENGINE_METRIC_KEYS", "run_engine"]

MODES = ("torque", "cascade")
ENGINE_FORCE_MEASUREMENTS = ("algebraic", "delayed")
FORCE_SOURCES = ("contact", "sensor")

#: What ``casmm engine --json`` prints on top of :data:`casmm.metrics.METRIC_KEYS`.
ENGINE_METRIC_KEYS = ("max_slip", "max_penetration")

#: Reference signals a control law reads (as ClosedLoop's REF_KEYS).
_REF_KEYS = ("u_d", "udot_d", "uddot_d", "lambda_d")

#: A run is stopped (and reported as diverged) when the platform leaves the floor plane by more
#: than this (m), tilts more than this (rad), or a torque exceeds this (N m).
_MAX_HEIGHT_CHANGE = 0.05
_MAX_TILT = 0.35
_MAX_TORQUE = 1e6


# --------------------------------------------------------------------------- settings
def _check_pos(name, v, allow_zero=False):
    ok = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and math.isfinite(v)
    if not ok or (v < 0 if allow_zero else v <= 0):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name}: expected a finite number {bound}, got {v!r}")


@dataclass(frozen=True)
class CascadeSettings:
    """Low-level loops of ``cascade`` mode (the paper's Gazebo/ROS layer).

    Attributes
    ----------
    linear_accel_limit, angular_accel_limit : float
        Rate limits of the platform command (m/s^2, rad/s^2); the paper's Pioneer: 2.5, 3.5.
    arm_velocity_limit : float
        Arm joint velocity limit (rad/s): clips the arm velocity command and bounds the effort
        by ROS's soft limit ``[-k (w + w_max), -k (w - w_max)]`` (``soft_limit_gain`` = k).
    linear_command_scale : float
        Factor on the linear velocity command (the paper applies 0.5, "half of the linear
        velocity command"; casmm's default 1.0, the effect is reported in the study).
    wheel_pid : (Kp, Ki, Kd)
        Wheel velocity PID, N m s/rad, N m/rad, N m s^2/rad. Kp = 8 on the wheel-reflected
        inertia (M_j's wheel block, ~0.08 kg m^2) is a 10 ms time constant: a first-order lag
        (so the measured acceleration follows the rate-limited command without overshoot)
        that is still 10 sampling periods long (Kp dt / I = 0.1).
    arm_pid : (Kp, Ki, Kd)
        Arm joint position PID, N m/rad, N m/(rad s), N m s/rad. On the arm inertias (~0.03
        kg m^2) Kp = 100, Kd = 3 is omega_n = 58 rad/s with damping ratio 0.9; the integral
        (corner 5 rad/s) holds link 2's 1.1 N m gravity load. Softer or less damped settings
        let the robust law's stiff z axis (k alpha_2 = 2700 N/m) drive the arm into a
        limit cycle (docs/engine.md).
    soft_limit_gain : float
        ROS joint_limits_interface ``k_velocity`` (N m s/rad).
    """

    linear_accel_limit: float = 2.5
    angular_accel_limit: float = 3.5
    arm_velocity_limit: float = 20.0
    linear_command_scale: float = 1.0
    wheel_pid: tuple = (8.0, 80.0, 0.0)
    arm_pid: tuple = (100.0, 500.0, 3.0)
    soft_limit_gain: float = 10.0

    def __post_init__(self):
        for name in ("linear_accel_limit", "angular_accel_limit", "arm_velocity_limit", "linear_command_scale",
                     "soft_limit_gain"):
            _check_pos(f"CascadeSettings.{name}", getattr(self, name))
        for name in ("wheel_pid", "arm_pid"):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 3:
                raise ValueError(f"CascadeSettings.{name}: expected (Kp, Ki, Kd), got {getattr(self, name)!r}")
            for x in v:
                _check_pos(f"CascadeSettings.{name}", x, allow_zero=True)
            object.__setattr__(self, name, v)


@dataclass(frozen=True)
class EngineOptions:
    """How the engine loop is closed (defaults: docs/engine.md, "Closed loops").

    Attributes
    ----------
    mode : {"torque", "cascade"}
    control_substeps : int
        Controller calls per scenario sample (scenario dt = 1 ms: 1 -> 1 kHz, 2 -> 2 kHz).
    engine_substeps : int
        Engine steps per controller call (engine step = dt / (control_substeps * engine_substeps);
        the scene's contact time constant follows it, 4 steps).
    force_measurement : {"algebraic", "delayed"}
        See the module docstring.
    force_source : {"contact", "sensor"}
        ``contact``: the engine's tip/wall contact force (:func:`wall_contact`); ``sensor``: the
        x component of the tip force sensor (:func:`tip_sensor_force`, includes the sensor
        mass's inertia).
    torque_limit : 4 numbers or None
        Actuator saturation (N m) of ``[tau_L, tau_R, tau_1, tau_2]``. The default 3 N m per wheel
        is 65 % of the static traction limit ``mu N r_w = 1.0 * 42 N * 0.11 m = 4.6 N m`` (the
        rest is margin for load transfer); 10 N m on the arm is ~9x link 2's gravity torque and
        keeps the reaction on the platform below its tipping moment. None: no saturation.
    noise_q, noise_nu, noise_force : float
        Standard deviations of white Gaussian measurement noise on q (m, rad), nu (rad/s) and
        the force (N); ``seed`` seeds it.
    disturbance : bool
        Apply the scenario's disturbance: ``d_ext`` as applied forces (``xfrc_applied`` on the
        platform COG, ``qfrc_applied`` on the arm), the perturbed masses and frictions as
        runtime changes of ``body_mass`` and ``dof_damping``.
    mass_model : str
        The scene's mass model (docs/engine.md).
    cascade : CascadeSettings
    scene : tuple of (name, value)
        Further keyword arguments of :func:`rolling_scene_mjcf` (hashable pairs).
    """

    mode: str = "torque"
    control_substeps: int = 1
    engine_substeps: int = 1
    force_measurement: str = "algebraic"
    force_source: str = "contact"
    torque_limit: tuple | None = (3.0, 3.0, 10.0, 10.0)
    noise_q: float = 0.0
    noise_nu: float = 0.0
    noise_force: float = 0.0
    seed: int = 0
    disturbance: bool = True
    mass_model: str = "compensated"
    cascade: CascadeSettings = field(default_factory=CascadeSettings)
    scene: tuple = ()

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"EngineOptions.mode: expected one of {MODES}, got {self.mode!r}")
        if self.force_measurement not in ENGINE_FORCE_MEASUREMENTS:
            raise ValueError(f"EngineOptions.force_measurement: expected one of {ENGINE_FORCE_MEASUREMENTS}, "
                             f"got {self.force_measurement!r}")
        if self.force_source not in FORCE_SOURCES:
            raise ValueError(f"EngineOptions.force_source: expected one of {FORCE_SOURCES}, got {self.force_source!r}")
        for name in ("control_substeps", "engine_substeps"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and 1 <= v <= 100):
                raise ValueError(f"EngineOptions.{name}: expected an integer in [1, 100], got {v!r}")
        if self.torque_limit is not None:
            try:
                lim = tuple(float(x) for x in self.torque_limit)
            except (TypeError, ValueError):
                raise ValueError(f"EngineOptions.torque_limit: expected 4 numbers or None, "
                                 f"got {self.torque_limit!r}") from None
            if len(lim) != 4:
                raise ValueError(f"EngineOptions.torque_limit: expected 4 numbers or None, got {self.torque_limit!r}")
            for x in lim:
                _check_pos("EngineOptions.torque_limit", x)
            object.__setattr__(self, "torque_limit", lim)
        for name in ("noise_q", "noise_nu", "noise_force"):
            _check_pos(f"EngineOptions.{name}", getattr(self, name), allow_zero=True)
        if not isinstance(self.cascade, CascadeSettings):
            raise ValueError(f"EngineOptions.cascade: expected a CascadeSettings, got {self.cascade!r}")
        object.__setattr__(self, "scene", tuple(tuple(kv) for kv in self.scene))

    def describe(self) -> dict:
        out = {k: getattr(self, k) for k in ("mode", "control_substeps", "engine_substeps", "force_measurement",
                                             "force_source", "torque_limit", "noise_q", "noise_nu", "noise_force",
                                             "seed", "disturbance", "mass_model")}
        out["cascade"] = self.cascade.__dict__.copy() if self.mode == "cascade" else None
        out["scene"] = dict(self.scene)
        return out


# --------------------------------------------------------------------------- Functions
@functools.lru_cache(maxsize=None)
def model_rate_function(surface) -> ca.Function:
    """casmm's joint-space model (6) under a torque and a measured wall force:
    ``nudot(q, nu, tau, lam, p) = M_j^-1 (B_j tau - C_j nu - N_j + J_jt^T A_a^T lam)``."""
    f, r = model_functions(), reduced_functions(surface)
    q, nu, tau = ca.SX.sym("q", 5), ca.SX.sym("nu", 4), ca.SX.sym("tau", 4)
    lam, p = ca.SX.sym("lam"), ca.SX.sym("p", len(PARAM_NAMES))
    rhs = f.B_j(q, p) @ tau - f.C_j(q, nu, p) @ nu - f.N_j(q, nu, p) + f.J_jt(q, p).T @ r.A_a(q, p).T @ lam
    return ca.Function("casmm_model_rate", [q, nu, tau, lam, p], [ca.solve(f.M_j(q, p), rhs)],
                       ["q", "nu", "tau", "lam", "p"], ["nudot"], {"cse": True})


@functools.lru_cache(maxsize=None)
def inverse_dynamics_function(surface) -> ca.Function:
    """The torque casmm's model (6) needs for a measured motion (the paper's Fig. 11 check):
    ``tau_model(q, nu, nudot, lam, d, p) = M_j nudot + C_j nu + N_j + d_j - J_jt^T A_a^T lam``
    (``B_j = I``), with ``d`` the additive disturbance of eq. (1) in q order."""
    f, r = model_functions(), reduced_functions(surface)
    q, nu, nud = ca.SX.sym("q", 5), ca.SX.sym("nu", 4), ca.SX.sym("nudot", 4)
    lam, d, p = ca.SX.sym("lam"), ca.SX.sym("d", 5), ca.SX.sym("p", len(PARAM_NAMES))
    tau = (f.M_j(q, p) @ nud + f.C_j(q, nu, p) @ nu + f.N_j(q, nu, p) + f.d_j(q, d, p)
           - f.J_jt(q, p).T @ r.A_a(q, p).T @ lam)
    return ca.Function("casmm_inverse_dynamics", [q, nu, nud, lam, d, p], [tau],
                       ["q", "nu", "nudot", "lam", "d", "p"], ["tau"], {"cse": True})


def _dm(x) -> np.ndarray:
    """A casadi DM as a dense numpy array (without numpy's legacy conversion path)."""
    return np.array(x.full()) if hasattr(x, "full") else np.asarray(x, dtype=float)


def _disturbance_function(scenario: Scenario, p_nom: np.ndarray) -> ca.Function:
    t = ca.SX.sym("t")
    dist = scenario.disturbance
    return ca.Function("casmm_engine_disturbance", [t], [dist.true_params(t, ca.DM(p_nom)), dist.d_ext(t)],
                       ["t"], ["p_true", "d_ext"])


# --------------------------------------------------------------------------- result
#: Logged per control step (besides the SimResult fields): name -> size.
_EXTRA = (("tau_ctrl", 4), ("lambda_meas", 1), ("engine_contact", 1), ("penetration", 1), ("slip_long", 1),
          ("v", 1), ("omega", 1), ("v_cmd", 1), ("omega_cmd", 1), ("nu_cmd", 4), ("theta_cmd", 2),
          ("force_iters", 1), ("p_true", len(PARAM_NAMES)), ("d_ext", 5))
_SIM_FIELDS = (("t", 1), ("tau", 4), ("lambda_h", 1), ("lambda_d", 1), ("X_T", 3), ("X_d", 3), ("u", 3), ("u_d", 3),
               ("q", 5), ("nu", 4), ("e0", 3), ("contact", 1), ("Theta", 1), ("nonholonomic", 1),
               ("gap_before", 1), ("vn_before", 1))


class _MetricView:
    """The SimResult fields of an EngineResult at the scenario sample time (for compute_metrics)."""

    def __init__(self, res, stride):
        self._res, self._stride = res, stride
        self.dt = res.dt * stride
        self.wall_s = res.wall_s

    def __getattr__(self, name):
        return self._res.data[name][::self._stride]


@dataclass
class EngineResult(DataFields):
    """Logs of one engine run, one row per control step at ``t_k = k dt`` (``dt`` = control period).

    Every :data:`casmm.simulate.OUTPUTS` field of a SimResult is present with the same meaning,
    measured in the engine: ``X_T`` is the tip site, ``lambda_h`` the contact force that acted
    during the step, ``q``/``nu`` the engine state at ``t_k`` (θ unwrapped), ``u``/``Theta`` casmm's
    maps of that ``q``, ``nonholonomic`` the lateral slip (39), ``contact`` the scheduled phase
    [T1, T2) (so the metrics are those of the CasADi runs). Extra fields: ``tau_ctrl`` (the
    controller's torque; ``tau`` is what was applied), ``lambda_meas`` (what the controller saw),
    ``engine_contact`` (the tip touches the wall), ``penetration`` (largest over the engine
    steps of the control period), ``slip_long``, ``v``, ``omega``, the cascade commands
    ``v_cmd``, ``omega_cmd``, ``nu_cmd``, ``theta_cmd``, ``force_iters``, ``p_true``, ``d_ext``.
    """

    data: dict
    dt: float
    stride: int
    provenance: dict = field(default_factory=dict)
    wall_s: float = float("nan")
    failure: str | None = None

    @property
    def duration(self) -> float:
        return float(len(self.data["t"]) * self.dt)

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second of the loop."""
        return self.duration / self.wall_s if self.wall_s > 0 else float("nan")

    def metrics(self) -> dict:
        """:func:`casmm.metrics.compute_metrics` at the scenario sample time, plus ``max_slip`` (m/s,
        |(39)| over every control step), ``max_penetration`` (m, every engine step),
        ``max_slip_longitudinal``, ``contact_lost_s`` (time in [T1, T2) without tip/wall contact)
        and ``real_time_factor``."""
        from casmm.metrics import compute_metrics

        m = compute_metrics(_MetricView(self, self.stride))
        sched = self.data["contact"] > 0.5
        m.update(max_slip=float(np.abs(self.data["nonholonomic"]).max()),
                 max_penetration=float(self.data["penetration"].max()),
                 max_slip_longitudinal=float(np.abs(self.data["slip_long"]).max()),
                 contact_lost_s=float(np.sum(sched & (self.data["engine_contact"] < 0.5)) * self.dt),
                 real_time_factor=self.real_time_factor)
        return m

    def platform_accelerations(self, window: int = 1) -> dict:
        """Platform accelerations by differences over ``window`` control steps (m/s^2, rad/s^2).

        ``linear``/``angular`` from the engine's measured forward speed ``v`` and yaw rate
        ``omega``; ``linear_cmd``/``angular_cmd`` from the cascade command after the rate limiter
        (NaN in torque mode). ``t`` is the start of each difference interval.
        """
        w = int(window)
        if w < 1:
            raise ValueError(f"window: expected an integer >= 1, got {window!r}")
        h = w * self.dt

        def diff(x):
            return (x[w:] - x[:-w]) / h

        d = self.data
        return {"t": d["t"][:-w], "linear": diff(d["v"]), "angular": diff(d["omega"]),
                "linear_cmd": diff(d["v_cmd"]), "angular_cmd": diff(d["omega_cmd"])}

    def model_torques(self, surface) -> np.ndarray:
        """casmm's inverse dynamics of the measured motion (Fig. 11 check), one row per step.

        ``tau_model = M_j nudot + C_j nu + N_j + d_j - J_jt^T A_a^T lambda_h`` with the plant's
        true parameters and disturbance of each step and ``nudot`` the forward difference
        ``(nu_{k+1} - nu_k) / dt`` of the engine's velocities: the acceleration the engine applied
        during step k, i.e. under the torque held over that step. The last row repeats.
        """
        nu = self.data["nu"]
        nud = np.diff(nu, axis=0) / self.dt
        nud = np.vstack([nud, nud[-1:]])
        F = inverse_dynamics_function(surface).map(len(nu))
        tau = F(self.data["q"].T, nu.T, nud.T, self.data["lambda_h"][None, :], self.data["d_ext"].T,
                self.data["p_true"].T)
        return _dm(tau).T


# --------------------------------------------------------------------------- the loop
def _mujoco():
    try:
        import mujoco
    except ImportError as exc:
        raise ImportError("the engine loop needs MuJoCo: pip install mujoco (the 'test' extra)") from exc
    return mujoco


class _Fast:
    """A casadi.Function evaluated through its buffer interface on preallocated numpy arrays
    (≈ 1.5 µs per call instead of ≈ 90 µs for the numpy-converting ``__call__``)."""

    def __init__(self, f: ca.Function):
        self.f = f
        self.args = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self.res = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        self._buf, self._eval = f.buffer()
        for i, a in enumerate(self.args):
            self._buf.set_arg(i, memoryview(a))
        for i, r in enumerate(self.res):
            self._buf.set_res(i, memoryview(r))

    def __call__(self, *args):
        for a, v in zip(self.args, args):
            a[:] = v
        self._eval()
        return [r.copy() for r in self.res]


class _Probe:
    """What the loop reads from the engine every step, without the per-call lookups of
    :mod:`casmm.engine.checks` (same formulas; tests/engine/test_loop.py checks they agree)."""

    def __init__(self, m, params: RobotParams):
        from casmm.engine.checks import WHEEL_SIGN, _Addr

        a = _Addr.of(m)
        self.rq, self.rv = a.root_q, a.root_v
        self.jq, self.jv = a.q, a.v
        self.sign = WHEEL_SIGN
        self.P = params
        try:
            self.wall = m.geom(NAMES.wall_geom).id
        except KeyError:
            self.wall = -1
        self.tip = m.geom(NAMES.tip_geom).id
        self.tip_site = m.site(NAMES.tip_site).id
        self._f6 = np.zeros(6)

    def state(self, d):
        """q (θ wrapped), nu, lateral and longitudinal slip, v, omega, tilt, COG height."""
        P = self.P
        w, x, y, z = d.qpos[self.rq + 3:self.rq + 7]
        s = 1.0 / (w * w + x * x + y * y + z * z)
        r00, r10 = 1 - 2 * s * (y * y + z * z), 2 * s * (x * y + w * z)
        r20, r21, r22 = 2 * s * (x * z - w * y), 2 * s * (y * z + w * x), 1 - 2 * s * (x * x + y * y)
        th = math.atan2(r10, r00)
        jq, jv = d.qpos[self.jq], d.qvel[self.jv]
        q = np.array([d.qpos[self.rq], d.qpos[self.rq + 1], th, jq[2], jq[3]])
        nu = np.array([self.sign * jv[0], self.sign * jv[1], jv[2], jv[3]])
        vx, vy = d.qvel[self.rv], d.qvel[self.rv + 1]
        wb = d.qvel[self.rv + 3:self.rv + 6]
        thd = r20 * wb[0] + r21 * wb[1] + r22 * wb[2]
        c, sn = math.cos(th), math.sin(th)
        v = c * vx + sn * vy
        lateral = -vx * sn + vy * c - P.d * thd
        longitudinal = v - P.r_w * (nu[1] + nu[0]) / 2
        tilt = math.acos(max(-1.0, min(1.0, r22)))
        return q, nu, lateral, longitudinal, v, thd, tilt, float(d.qpos[self.rq + 2])

    def wall_contact(self, mj, m, d):
        """(lambda_h, penetration, n_contacts) of the tip/wall pair (as checks.wall_contact)."""
        if self.wall < 0 or d.ncon == 0:
            return 0.0, 0.0, 0
        g1, g2 = d.contact.geom1, d.contact.geom2
        idx = np.flatnonzero(((g1 == self.wall) & (g2 == self.tip)) | ((g1 == self.tip) & (g2 == self.wall)))
        if idx.size == 0:
            return 0.0, 0.0, 0
        fx, pen = 0.0, 0.0
        for i in idx:
            mj.mj_contactForce(m, d, int(i), self._f6)
            frame = d.contact.frame[i].reshape(3, 3)
            f_on_2 = frame.T @ self._f6[:3]
            fx += f_on_2[0] if g2[i] == self.tip else -f_on_2[0]
            pen = max(pen, -float(d.contact.dist[i]))
        return -fx, pen, int(idx.size)


class EngineLoop:
    """casmm's controller driving the rolling MuJoCo scene.

    Parameters
    ----------
    controller : Controller
    scenario : Scenario
        Its surface must be a :class:`~casmm.model.surfaces.Plane` (the scene's wall); the scene
        puts the wall face at ``x_surface + TIP_RADIUS`` so that casmm's gap is zero at contact.
    options : EngineOptions, optional
    params : RobotParams, optional
        Nominal parameters (controller and scene; default :meth:`RobotParams.paper`).
    """

    def __init__(self, controller: Controller, scenario: Scenario, options: EngineOptions | None = None,
                 params: RobotParams | None = None):
        if not isinstance(scenario, Scenario):
            raise ValueError(f"scenario: expected a casmm Scenario, got {type(scenario).__name__}")
        if not isinstance(scenario.surface, Plane):
            raise ValueError(f"scenario.surface: the engine scene has a plane wall only, got {scenario.surface!r}")
        self.controller = controller
        self.scenario = scenario
        self.options = options or EngineOptions()
        self.params = params or RobotParams.paper()
        #: The controller Function the loop calls (``controller_function``).
        self.controller_fn = controller_function(controller, scenario)
        self.model_rate_fn = model_rate_function(scenario.surface)
        self.dt_control = scenario.dt / self.options.control_substeps
        self.timestep = self.dt_control / self.options.engine_substeps
        scene_kw = dict(self.options.scene)
        scene_kw.setdefault("timestep", self.timestep)
        scene_kw.setdefault("mass_model", self.options.mass_model)
        self.xml = rolling_scene_mjcf(self.params, surface_x=scenario.surface.x_surface + TIP_RADIUS, **scene_kw)

    # ------------------------------------------------------------ helpers
    def _reference(self, t_grid):
        F = trajectory_function(self.scenario.trajectory, self.scenario.surface).map(len(t_grid))
        out = dict(zip(DESIRED_OUTPUTS, F(t_grid[None, :])))
        return {k: _dm(v).T for k, v in out.items()}

    def _disturbances(self, t_grid):
        p_nom = self.params.vector()
        if not self.options.disturbance or self.scenario.disturbance.is_zero:
            return np.tile(p_nom, (len(t_grid), 1)), np.zeros((len(t_grid), 5))
        F = _disturbance_function(self.scenario, p_nom).map(len(t_grid))
        p_true, d = F(t_grid[None, :])
        return _dm(p_true).T, _dm(d).T

    def _reduced_logs(self, q, nu):
        red = reduced_functions(self.scenario.surface)
        p = self.params.vector()
        n = len(q)
        u = _dm(red.u.map(n)(q.T, p)).T
        ud = _dm(red.udot.map(n)(q.T, nu.T, p)).T
        th = _dm(red.Theta.map(n)(q.T, p)).ravel()
        return u, ud, th

    # ------------------------------------------------------------ run
    def run(self, duration: float | None = None, gains=None, raise_on_failure: bool = True) -> EngineResult:
        """Run the closed loop for ``duration`` seconds (default: the scenario's T3).

        Raises
        ------
        EngineDiverged
            When the state becomes non-finite, the platform leaves the floor or tips over, or a
            torque explodes (``raise_on_failure``; otherwise the partial result is returned with
            ``failure`` set).
        """
        mj = _mujoco()
        opts, P, sc = self.options, self.params, self.scenario
        cas = opts.cascade
        T = sc.trajectory.T3 if duration is None else duration
        _check_pos("duration", T)
        dtc = self.dt_control
        n = int(round(float(T) / dtc))
        if n < 1:
            raise ValueError(f"duration: shorter than one control period ({dtc:g} s), got {T!r}")
        t_grid = np.arange(n) * dtc
        ref = self._reference(t_grid)
        p_true_all, d_all = self._disturbances(t_grid)
        g = self.controller.gain_vector(gains)
        p_nom = P.vector()
        lim = np.asarray(opts.torque_limit) if opts.torque_limit is not None else np.full(4, np.inf)
        rng = np.random.default_rng(opts.seed)
        ctl = _Fast(self.controller_fn)
        rate = _Fast(self.model_rate_fn)

        m = mj.MjModel.from_xml_string(self.xml)
        d = mj.MjData(m)
        set_state(m, d, P, sc.initial.q0, np.asarray(sc.initial.nu0))
        probe = _Probe(m, P)
        body = {name: m.body(name).id for name in ("platform", "link1", "link2")}
        dof1 = int(m.jnt_dofadr[m.joint(NAMES.arm_joints[0]).id])
        dof2 = int(m.jnt_dofadr[m.joint(NAMES.arm_joints[1]).id])
        chassis0 = platform_masses(P, opts.mass_model)["chassis_mass"]
        parents = np.array(m.body_parentid)
        i_mp, i_m1, i_m2, i_f1, i_f2 = (PARAM_NAMES.index(k) for k in ("m_p", "m_1", "m_2", "f_1", "f_2"))
        arm_damping = dict(opts.scene).get("arm_damping", True)
        perturb = opts.disturbance and sc.disturbance.unc_scale > 0
        push = opts.disturbance and sc.disturbance.ext_scale > 0
        sensor_adr = int(m.sensor_adr[m.sensor(NAMES.force_sensor).id])

        def apply_disturbance(k):
            if perturb:
                pt = p_true_all[k]
                m.body_mass[body["platform"]] = chassis0 + pt[i_mp] - p_nom[i_mp]
                m.body_mass[body["link1"]] = pt[i_m1]
                m.body_mass[body["link2"]] = pt[i_m2]
                sub = np.array(m.body_mass)
                for b in range(m.nbody - 1, 0, -1):
                    sub[parents[b]] += sub[b]
                m.body_subtreemass[:] = sub
                if arm_damping:
                    m.dof_damping[dof1], m.dof_damping[dof2] = pt[i_f1], pt[i_f2]
            if push:
                dk = d_all[k]
                d.xfrc_applied[body["platform"]] = [-dk[0], -dk[1], 0.0, 0.0, 0.0, -dk[2]]
                d.qfrc_applied[dof1], d.qfrc_applied[dof2] = -dk[3], -dk[4]

        def measured_force():
            if opts.force_source == "contact":
                return probe.wall_contact(mj, m, d)[0]
            R = d.site_xmat[probe.tip_site].reshape(3, 3)
            return float(R[0] @ d.sensordata[sensor_adr:sensor_adr + 3])

        # controller and cascade states
        e0 = np.asarray(self.controller.initial_state(), dtype=float)
        r_w, l_half = P.r_w, P.l
        cs = {"nu_cmd": np.asarray(sc.initial.nu0, dtype=float).copy(),
              "th_cmd": np.asarray(sc.initial.q0[3:5], dtype=float).copy(),
              "i_wheel": np.zeros(2), "i_arm": np.zeros(2), "e_wheel": np.zeros(2)}
        cs["v"] = r_w * (cs["nu_cmd"][0] + cs["nu_cmd"][1]) / 2
        cs["w"] = r_w * (cs["nu_cmd"][1] - cs["nu_cmd"][0]) / (2 * l_half)

        def actuate(q, nu, lam_meas, base):
            """Applied torque for a measured force: (tau_applied, tau_ctrl, xc_dot, next cascade state)."""
            tau0, tau1, xd0, xd1 = base
            tau_c = tau0 + (tau1 - tau0) * lam_meas
            xc_dot = xd0 + (xd1 - xd0) * lam_meas
            if opts.mode == "torque":
                return np.clip(tau_c, -lim, lim), tau_c, xc_dot, None
            nud = rate(q, nu, tau_c, lam_meas, p_nom)[0]
            vmax = cas.arm_velocity_limit
            ncmd = cs["nu_cmd"] + dtc * nud
            ncmd[2:] = np.clip(ncmd[2:], -vmax, vmax)
            v_c = cas.linear_command_scale * r_w * (ncmd[0] + ncmd[1]) / 2
            w_c = r_w * (ncmd[1] - ncmd[0]) / (2 * l_half)
            a_v, a_w = cas.linear_accel_limit * dtc, cas.angular_accel_limit * dtc
            vl = cs["v"] + min(max(v_c - cs["v"], -a_v), a_v)
            wl = cs["w"] + min(max(w_c - cs["w"], -a_w), a_w)
            target = np.array([(vl - l_half * wl) / r_w, (vl + l_half * wl) / r_w])
            # anti-windup (back-calculation): the wheel command state is what was commanded
            v_state = vl / cas.linear_command_scale
            ncmd[0:2] = [(v_state - l_half * wl) / r_w, (v_state + l_half * wl) / r_w]
            kp, ki, kd = cas.wheel_pid
            ew = target - nu[0:2]
            iw = cs["i_wheel"] + ew * dtc
            tau_w = kp * ew + ki * iw + kd * (ew - cs["e_wheel"]) / dtc
            thc = cs["th_cmd"] + dtc * ncmd[2:]
            kp, ki, kd = cas.arm_pid
            ea = thc - q[3:5]
            ia = cs["i_arm"] + ea * dtc
            tau_a = kp * ea + ki * ia + kd * (ncmd[2:] - nu[2:])
            ks = cas.soft_limit_gain
            tau_a = np.clip(tau_a, -ks * (nu[2:] + vmax), -ks * (nu[2:] - vmax))
            tau = np.clip(np.r_[tau_w, tau_a], -lim, lim)
            nxt = {"nu_cmd": ncmd, "th_cmd": thc, "i_wheel": iw, "i_arm": ia, "e_wheel": ew, "v": vl, "w": wl,
                   "v_c": v_c, "w_c": w_c}
            return tau, tau_c, xc_dot, nxt

        def solve_force(q, nu, base, guess):
            """Fixed point ``lam = Lambda(applied torque(lam))``; ``Lambda(x)`` is the engine's force under
            the torque computed for a measured force ``x`` (acceleration stage of mj_forward only).

            ``g(x) = x - Lambda(x)`` is increasing (more measured force, less push), so
            ``[0, Lambda(0)]`` brackets the root, and piecewise linear: steep (slope ~ 1 + K_lambda)
            while the tip is pushed, 1 where the contact separates (Lambda = 0) or the torque
            saturates. From the previous step's force, a point in contact is found, then Newton
            steps with a left-sided slope land on the root of the active piece (typically 4
            evaluations); Brent's method on the remaining bracket is the fallback. Returns
            ``(lam, evaluations)``.
            """
            from scipy.optimize import brentq

            count = [0]
            br = [0.0, 0.0]

            def g(x):
                count[0] += 1
                d.ctrl[:] = actuate(q, nu, x, base)[0]
                mj.mj_forwardSkip(m, d, mj.mjtStage.mjSTAGE_VEL, skip_sensor)
                gx = x - measured_force()
                if gx < 0:
                    br[0] = max(br[0], x)
                else:
                    br[1] = min(br[1], x)
                return gx

            g0 = g(0.0)
            if g0 >= 0.0:
                return 0.0, count[0]
            br[1] = -g0
            tol = 1e-8 + 1e-9 * br[1]            # N; MuJoCo's solver resolves the force to ~1e-8 N here
            x = guess if 0.0 < guess < br[1] else 0.5 * br[1]
            gx = g(x)
            step = 1e-3 * max(x, 1e-2)
            while x - gx <= 0.0 and x > br[0] and count[0] < 20:    # Lambda(x) = 0: move into contact
                x = max(br[0], x - step)
                step *= 4.0
                gx = g(x)
            for _ in range(4):
                if abs(gx) <= tol:
                    return x, count[0]
                h = 1e-7 * max(x, 1e-3)
                slope = (gx - g(x - h)) / h
                if not slope > 0:
                    break
                xn = x - gx / slope
                if not br[0] <= xn <= br[1]:
                    break
                x, gx = xn, g(xn)
            if abs(gx) <= tol:
                return x, count[0]
            if not (g(br[0]) < 0.0 <= g(br[1])):
                return None, count[0]            # no sign change (cascade clipping): caller falls back
            x = brentq(g, br[0], br[1], xtol=tol, rtol=1e-15, maxiter=100)
            return x, count[0]

        names = [k for k, _ in _SIM_FIELDS + _EXTRA]
        cols = {name: np.full((n, size), np.nan) for name, size in _SIM_FIELDS + _EXTRA}
        cols["p_true"][:] = p_true_all
        cols["d_ext"][:] = d_all
        cols["t"][:, 0] = t_grid
        cols["lambda_d"][:] = ref["lambda_d"]
        cols["X_d"][:], cols["u_d"][:] = ref["X_d"], ref["u_d"]
        cols["contact"][:] = ref["contact_phase"]
        theta_prev, turns = None, 0.0
        lam_last = 0.0
        failure = None
        algebraic = opts.force_measurement == "algebraic"
        skip_sensor = int(opts.force_source == "contact")
        t_wall = time.perf_counter()
        k = 0
        for k in range(n):
            tk = t_grid[k]
            apply_disturbance(k)
            mj.mj_step1(m, d)                 # kinematics, contacts and inertia at t_k
            lam_w, pen, ncon = probe.wall_contact(mj, m, d)
            q, nu, lat, lon, v, om, tilt, z = probe.state(d)
            if theta_prev is not None:
                turns -= 2 * np.pi * round((q[2] - theta_prev) / (2 * np.pi))
            theta_prev = q[2]
            q[2] += turns
            q_meas, nu_meas = q, nu
            if opts.noise_q:
                q_meas = q + rng.normal(0.0, opts.noise_q, 5)
            if opts.noise_nu:
                nu_meas = nu + rng.normal(0.0, opts.noise_nu, 4)
            cph = ref["contact_phase"][k, 0]
            iters = 0
            if algebraic and ncon:
                tau0, xd0 = ctl(tk, q_meas, nu_meas, e0, 0.0, cph, g, p_nom)
                tau1, xd1 = ctl(tk, q_meas, nu_meas, e0, 1.0, cph, g, p_nom)
                base = (tau0, tau1, xd0, xd1)
                lam_meas, iters = solve_force(q_meas, nu_meas, base, lam_last)
                if lam_meas is None:             # fixed point not bracketed: use the last force
                    lam_meas, iters = lam_last, -iters
                if opts.noise_force:
                    lam_meas += rng.normal(0.0, opts.noise_force)
            else:
                lam_meas = lam_last + (rng.normal(0.0, opts.noise_force) if opts.noise_force else 0.0)
                tau_c, xd = ctl(tk, q_meas, nu_meas, e0, lam_meas, cph, g, p_nom)
                base = (tau_c, tau_c, xd, xd)
            tau, tau_c, xc_dot, nxt = actuate(q_meas, nu_meas, lam_meas, base)
            tip = d.site_xpos[probe.tip_site]
            cols["tau"][k], cols["tau_ctrl"][k] = tau, tau_c
            cols["lambda_meas"][k] = lam_meas
            cols["X_T"][k] = (tip[1], tip[2], tip[0])
            cols["q"][k], cols["nu"][k] = q, nu
            cols["e0"][k] = e0[:3] if e0.size >= 3 else 0.0
            cols["nonholonomic"][k], cols["slip_long"][k] = lat, lon
            cols["v"][k], cols["omega"][k] = v, om
            cols["force_iters"][k] = iters
            if nxt is not None:
                cs.update(nxt)
                cols["v_cmd"][k], cols["omega_cmd"][k] = nxt["v"], nxt["w"]
                cols["nu_cmd"][k], cols["theta_cmd"][k] = nxt["nu_cmd"], nxt["th_cmd"]
            # the engine over the control period with the torque held (zero-order hold)
            d.ctrl[:] = tau
            lam_sum, touching = 0.0, ncon > 0
            for i in range(opts.engine_substeps):
                if i:
                    mj.mj_step1(m, d)
                    _, p_i, n_i = probe.wall_contact(mj, m, d)
                    pen, touching = max(pen, p_i), touching or n_i > 0
                mj.mj_step2(m, d)
                lam_last = measured_force()          # the force that acted during this engine step
                lam_sum += lam_last
            cols["lambda_h"][k] = lam_sum / opts.engine_substeps
            cols["penetration"][k] = pen
            cols["engine_contact"][k] = float(touching)
            e0 = e0 + dtc * xc_dot
            failure = self._check(d, P, tau_c, tilt, z)
            if failure:
                break
        wall = time.perf_counter() - t_wall
        n_done = k + 1
        data = {name: (cols[name][:n_done, 0] if cols[name].shape[1] == 1 else cols[name][:n_done])
                for name in names}
        u, ud, th = self._reduced_logs(data["q"], data["nu"])
        data.update(u=u, Theta=th, gap_before=u[:, 2], vn_before=ud[:, 2])
        prov = {"controller": self.controller.name,
                "gains": (self.controller.gains if gains is None else gains).to_dict(),
                "scenario": sc.name, "options": opts.describe(), "engine_timestep": self.timestep,
                "control_period": dtc, "mujoco": mj.__version__, "duration": float(T)}
        res = EngineResult(data=data, dt=dtc, stride=opts.control_substeps, provenance=prov, wall_s=wall,
                           failure=failure)
        if failure and raise_on_failure:
            raise EngineDiverged(f"engine run failed at t = {n_done * dtc:.3f} s ({opts.mode} mode): {failure}", res)
        return res

    @staticmethod
    def _check(d, P, tau_c, tilt, z):
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            return "non-finite engine state"
        if abs(z - P.z_cog) > _MAX_HEIGHT_CHANGE:
            return f"the platform left the floor (COG height {z:.3f} m)"
        if tilt > _MAX_TILT:
            return f"the robot tipped over (tilt {tilt:.2f} rad)"
        if not np.all(np.abs(tau_c) < _MAX_TORQUE):
            return f"the controller torque exploded (|tau| = {np.abs(tau_c).max():.3g} N m)"
        return None


def run_engine(mode="torque", condition: int | None = 1, *, gains=None, duration=None, options=None,
               controller="robust", params=None, **option_kw) -> EngineResult:
    """Convenience: build an :class:`EngineLoop` for the paper's condition and run it."""
    from casmm.control import make_controller

    ctrl = controller if isinstance(controller, Controller) else make_controller(controller, gains)
    sc = Scenario.nominal() if condition is None else Scenario.paper(condition)
    opts = replace(options or EngineOptions(), mode=mode, **option_kw)
    return EngineLoop(ctrl, sc, opts, params).run(duration, gains=gains)
