"""The continuous closed loop: one CasADi Function per step, ``mapaccum`` over the horizon.

The simulator composes a :class:`~casmm.control.base.Controller`, a
:class:`~casmm.loop.plant.Plant` and a :class:`~casmm.scenario.Scenario` into one
symbolic step

    x_{k+1}, outputs_k = step(x_k, t_k, g, p_ctrl, p_plant, scales)

(RK4 at the scenario's dt, :func:`~casmm.loop.integrate.rk4_substeps`, the law re-evaluated at
every stage; contact logic at the start of the step) and maps it over the horizon with
``mapaccum``. Gains ``g``, the controller's nominal parameters ``p_ctrl``, the plant's base
parameters ``p_plant`` and the disturbance scales ``(ext, unc)`` are runtime inputs
(:mod:`casmm.loop.inputs`), so one Function (and one compiled library) serves every gain set and
both test conditions. The logged signals are :data:`~casmm.loop.signals.OUTPUTS`.

Closed-loop state: ``[plant state, controller state, measured force, contact flag]``.

Backends: ``"vm"`` (the CasADi virtual machine) and ``"compiled"``
(generated C, compiled and cached by :mod:`casmm.compiled`).
"""

from __future__ import annotations

import functools
import time
from pathlib import Path
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from casmm import modes
from casmm._validate import as_number
from casmm.compiled import EXACT_FLAGS, compile_keyed, function_key
from casmm.steplib import compile_step_library
from casmm.control import make_controller
from casmm.control.base import Controller
from casmm.control.function import REF_KEYS, affine_split, check_controller, check_scenario, law_output
from casmm.errors import ConfigError, DivergenceError
from casmm.loop.inputs import INPUT_NAMES, input_symbols, pack_inputs
from casmm.loop.integrate import (DIVERGENCE_LIMIT, RK4_REAL_LIMIT, first_divergence, onset_projection,
                                  rk4_stability_factor, rk4_substeps)
from casmm.loop.metrics import compute_metrics
from casmm.loop.plant import make_plant
from casmm.loop.signals import DESIRED_SIZES, OUTPUTS
from casmm.model import model_functions, reduced_functions
from casmm.params import RobotParams
from casmm.scenario import DESIRED_OUTPUTS, Scenario, lazy_trajectory_function, trajectory_function, true_plant
from casmm.scenario.disturbances import DISTURBANCE_FREQUENCIES, disturbance_signals

__all__ = ["SimOptions", "ClosedLoop", "SimResult", "HorizonRunner", "legacy_horizon", "DataFields", "simulate", "CONTACT_MODES",
           "FORCE_MEASUREMENTS", "BACKENDS", "OUTPUTS", "REF_KEYS", "rk4_stability_factor", "RK4_REAL_LIMIT"]

#: Contact models of the continuous loop (a subset of :data:`casmm.modes.CONTACT_MODES`).
CONTACT_MODES = ("scheduled", "unilateral")
#: Force measurements of the continuous loop: all of :data:`casmm.modes.FORCE_MEASUREMENTS`.
FORCE_MEASUREMENTS = modes.FORCE_MEASUREMENTS
#: Backends of the continuous loop: all of :data:`casmm.modes.BACKENDS`.
BACKENDS = modes.BACKENDS


@dataclass(frozen=True)
class SimOptions:
    """How the loop is closed.

    Attributes
    ----------
    plant : {"task", "joint"}
        Plant fidelity (see :mod:`casmm.loop.plant`).
    contact : {"scheduled", "unilateral"}
        ``scheduled``: bilateral contact on [T1, T2) as in the paper, the state
        projected onto the wall at T1. ``unilateral``: contact starts when the
        tip reaches the surface (plastic impact: approaching normal velocity
        removed, tip projected onto the surface) and ends when the wall would
        have to pull (``lambda_h < -release_tol``).
    force_measurement : {"algebraic", "delayed", "filtered"}
        ``algebraic``: the controller sees the current force, the loop is
        solved exactly. ``delayed``: it sees the force of the previous step.
        ``filtered``: a first-order sensor with time constant ``filter_tau``.
    filter_tau : float
        Time constant of the ``filtered`` force sensor [s].
    baumgarte : float
        Rate ``beta`` (1/s) of the constraint stabilisation
        ``u2'' = -2 beta u2' - beta^2 u2``; beta * dt = 0.02 keeps it far
        inside RK4's stability region.
    release_tol : float
        Unilateral release threshold on ``lambda_h`` (N).
    substeps : int
        RK4 sub-steps per output step (dt / substeps each). The paper's
        Delta t = 1 ms is RK4-stable only while every closed-loop eigenvalue
        satisfies ``|lambda| dt < 2.785``; light links under the 8x perturbation
        push the stiffest mode past that on the joint plant (docs/simulation.md).
    """

    plant: str = "task"
    contact: str = "scheduled"
    force_measurement: str = "algebraic"
    filter_tau: float = 0.005
    baumgarte: float = 20.0
    release_tol: float = 1e-9
    substeps: int = 1

    def __post_init__(self):
        modes.check_mode("SimOptions.plant", self.plant, modes.PLANTS)
        modes.check_mode("SimOptions.contact", self.contact, CONTACT_MODES)
        modes.check_mode("SimOptions.force_measurement", self.force_measurement, FORCE_MEASUREMENTS)
        for name in ("filter_tau", "baumgarte"):
            as_number(f"SimOptions.{name}", getattr(self, name), positive=True)
        # a NaN threshold made every step a release (6,118 contact switches in 12 s)
        as_number("SimOptions.release_tol", self.release_tol, nonnegative=True)
        if not (isinstance(self.substeps, (int, np.integer)) and not isinstance(self.substeps, bool)
                and 1 <= self.substeps <= 100):
            raise ConfigError(f"SimOptions.substeps: expected an integer in [1, 100], got {self.substeps!r}")


class DataFields:
    """Expose every entry of ``self.data`` as an attribute (``result.tau``), for run records.

    Shared by :class:`SimResult` and the engine's result so that a study reads both the same way.
    """

    def __getattr__(self, name):
        data = self.__dict__.get("data", {})
        if name in data:
            return data[name]
        raise AttributeError(name)


@dataclass
class SimResult(DataFields):
    """Trajectories of one closed-loop run (arrays with time along axis 0) and provenance.

    Every field of :data:`OUTPUTS` is an attribute (``t, tau, lambda_h, ...``),
    sampled at the start of each step ``t_k = k dt``, ``k = 0 .. N-1``; ``x`` is
    the closed-loop state after each step.

    Attributes
    ----------
    data : dict of str to ndarray
        The :data:`OUTPUTS` by name, shape (N, ...) (SI units: ``t`` [s], ``X_T`` [m],
        ``tau`` [N m], ``lambda_h`` [N], ...; docs/simulation.md lists them).
    x : ndarray, shape (N, n_x)
        Closed-loop state (plant state, then controller state) after each step (SI units).
    dt : float
        Output step [s].
    provenance : dict
        What produced the run (controller, gains, scenario, options, params, casmm version).
    wall_s : float
        Wall-clock time of the run [s]; NaN when not measured.
    """

    data: dict
    x: np.ndarray
    dt: float
    provenance: dict = field(default_factory=dict)
    wall_s: float = float("nan")

    @property
    def thetadot_j(self) -> np.ndarray:
        """Combined joint velocities ``[thL', thR', th1', th2']`` (alias of ``nu``), shape (N, 4) [rad/s]."""
        return self.data["nu"]

    def metrics(self, self_motion: bool = True) -> dict:
        """:func:`casmm.loop.metrics.compute_metrics` of this run (``self_motion``: its keyword)."""
        return compute_metrics(self, self_motion=self_motion)


class ClosedLoop:
    """A controller, a plant fidelity and a scenario composed into step and horizon Functions.

    Parameters
    ----------
    controller : Controller
    scenario : Scenario
    options : SimOptions, optional
    params : RobotParams, optional
        Nominal parameters: what the controller knows, and the base of the
        true plant's time-varying parameters (default :meth:`RobotParams.paper`).

    Attributes
    ----------
    step : casadi.Function
        ``(x, t, g, p_ctrl, p_plant, scales) -> (x_next, *OUTPUTS)``: one output step of
        ``scenario.dt`` [s] (``substeps`` RK4 stages each); ``t`` [s], ``g`` the runtime gains,
        ``p_*`` parameter vectors (SI), ``scales`` the disturbance scales (dimensionless).
    horizon : casadi.Function
        ``step.mapaccum`` over ``scenario.n_steps``.

    Notes
    -----
    The state ``x`` is [plant state (:mod:`casmm.loop.plant`), controller state, measured force
    (N), contact flag]; the outputs are in SI units (``X_T`` [m], ``tau`` [N m], ``lambda_h`` [N]; docs/simulation.md).
    """

    def __init__(self, controller: Controller, scenario: Scenario, options: SimOptions | None = None,
                 params: RobotParams | None = None):
        check_controller(controller)
        check_scenario(scenario)
        self.controller = controller
        self.scenario = scenario
        self.options = options or SimOptions()
        self.params = params or RobotParams.paper()
        self.plant = make_plant(self.options.plant, scenario.surface)
        self.n_x = self.plant.n_x + controller.n_xc + 2
        self._build()

    # ------------------------------------------------------------------ layout
    def _split(self, x):
        npl, nc = self.plant.n_x, self.controller.n_xc
        return x[0:npl], x[npl:npl + nc], x[npl + nc], x[npl + nc + 1]

    def _closed_loop_rhs(self, x, t, ref, g, p_ctrl, p_plant, scales, contact, signals=None):
        """Continuous closed-loop dynamics at fixed contact flag: ``(x_dot, lambda_h, tau)``.

        ``ref`` holds ``u_d, udot_d, uddot_d, lambda_d`` at ``t`` (see :data:`REF_KEYS`);
        ``signals`` the disturbance's :func:`~casmm.scenario.disturbance_signals` at ``t`` when
        tabulated (None: computed from ``t``).
        """
        opts = self.options
        xp, xc, x_meas, _ = self._split(x)
        p_true, d = true_plant(t, p_plant, scales, signals)
        q, nu = self.plant.measure(xp, p_plant)
        lam_sym = ca.SX.sym("lam_meas")
        lam_meas = lam_sym if opts.force_measurement == "algebraic" else x_meas
        out = law_output(self.controller, self.scenario.surface, t=t, q=q, nu=nu, xc=xc, lam=lam_meas,
                         contact=contact, ref=ref, g=g, p=p_ctrl)
        tau0, tau_lam = affine_split(out.tau, lam_sym, "torque", self.controller)
        xp_dot, lam = self.plant.ode(xp, tau0, tau_lam, contact, p_true, d, opts.baumgarte)
        tau = tau0 + tau_lam * lam
        xc_dot = ca.substitute(out.xc_dot, lam_sym, lam)
        meas_dot = (lam - x_meas) / opts.filter_tau if opts.force_measurement == "filtered" else ca.SX(0)
        return ca.vertcat(xp_dot, xc_dot, meas_dot, 0), lam, tau

    def _ref(self, t):
        vals = trajectory_function(self.scenario.trajectory, self.scenario.surface)(t)
        return dict(zip(DESIRED_OUTPUTS, vals))

    @staticmethod
    def _ref_symbols():
        syms = {k: ca.SX.sym(k, n) for k, n in REF_KEYS}
        sig = ca.SX.sym("signals", len(DISTURBANCE_FREQUENCIES))
        return syms, sig, ca.vertcat(*syms.values(), sig)

    def _build(self):
        sc, opts = self.scenario, self.options
        dt = sc.dt
        npl, nc = self.plant.n_x, self.controller.n_xc
        # ---- SX pieces, each one Function (compiled once, called per stage/step)
        x = ca.SX.sym("x", self.n_x)
        t = ca.SX.sym("t")
        args = tuple(input_symbols(ca.SX.sym, self.controller.n_g))
        p_plant = args[2]
        c = ca.SX.sym("contact")
        arg_names = list(INPUT_NAMES)
        ref_s, sig_s, ref_v = self._ref_symbols()
        xd, lam, tau = self._closed_loop_rhs(x, t, ref_s, *args, c, signals=sig_s)
        self.stage = ca.Function("casmm_stage", [x, t, ref_v, *args, c], [xd, lam, tau],
                                 ["x", "t", "ref", *arg_names, "contact"], ["xdot", "lambda_h", "tau"],
                                 {"cse": True})
        self._rhs_sx = (x, t, args, c, self._closed_loop_rhs(x, t, self._ref(t), *args, c)[0])
        # the step's own logic sees the reference at t_k as an input (from the lazy Function)
        sizes = DESIRED_SIZES
        full_ref = {k: ca.SX.sym(k, sizes[k]) for k in DESIRED_OUTPUTS}
        sig0 = ca.SX.sym("signals", len(DISTURBANCE_FREQUENCIES))
        full_ref_v = ca.vertcat(*full_ref.values(), sig0)

        xp, xc, x_meas, prev = self._split(x)
        ref = full_ref
        gap, vn = self.plant.gap(xp, p_plant)
        if opts.contact == "scheduled":
            new = ref["contact_phase"]
        else:
            # plastic impact when the tip reaches the surface; release when the wall would pull
            _, lam_tent, _ = self._closed_loop_rhs(ca.vertcat(xp, xc, x_meas, 1), t, ref, *args, 1, signals=sig0)
            reach = ca.logic_and(gap >= 0, ca.logic_or(vn > 0, gap > 1e-6))
            new = ca.if_else(prev > 0.5, lam_tent >= -opts.release_tol, reach)
        onset = new * (1 - prev)
        contact_fn = ca.Function("casmm_contact", [x, t, full_ref_v, *args], [new, onset, gap, vn],
                                 ["x", "t", "ref", *arg_names], ["new", "onset", "gap", "vn"], {"cse": True})
        # evaluated lazily: the projection runs only at the (one or few) contact onsets
        on_contact = onset_projection(self.plant, bilateral=opts.contact == "scheduled")

        # the step's first RK4 stage also returns the step's outputs: what they share with the
        # stage (q, nu from the plant state, the end-effector kinematics) is then computed once
        # per step instead of again in a separate outputs Function (~270 of ~6,700 ops per step)
        xd0, lam0, tau0 = self._closed_loop_rhs(x, t, {k: full_ref[k] for k, _ in REF_KEYS}, *args, c, signals=sig0)
        q, nu = self.plant.measure(xp, p_plant)
        f_m, red = model_functions(), reduced_functions(sc.surface)
        outs = {"t": t, "tau": tau0, "lambda_h": lam0, "lambda_d": ref["lambda_d"],
                "X_T": f_m.X_T(q, p_plant), "X_d": ref["X_d"], "u": red.u(q, p_plant), "u_d": ref["u_d"],
                "q": q, "nu": nu, "e0": xc if nc else ca.SX.zeros(3),
                "contact": x[-1], "Theta": red.Theta(q, p_plant),
                "nonholonomic": f_m.A_v(q, p_plant) @ (f_m.S(q, p_plant) @ nu)[0:3]}
        out_names = [n for n, _ in OUTPUTS if n in outs]
        stage_first = ca.Function("casmm_stage_first", [x, t, full_ref_v, *args, c],
                                  [xd0, lam0, tau0] + [outs[n] for n in out_names], {"cse": True})

        # ---- the reference of one step, tabulated: the same expressions at the same times as the
        # step would evaluate them, so a table row is bit for bit what the step computed inline
        Tm = ca.MX.sym("t")
        lazy = lazy_trajectory_function(sc.trajectory, sc.surface)
        h = dt / opts.substeps

        def ref_at(tt):  # a stage's row: REF_KEYS and the disturbance's time signals
            d = dict(zip(DESIRED_OUTPUTS, lazy(tt)))
            return ca.vertcat(*[d[k] for k, _ in REF_KEYS], disturbance_signals(tt))

        blocks = [ca.vertcat(*lazy(Tm), disturbance_signals(Tm))]
        for i in range(opts.substeps):
            ti = Tm + i * h  # as rk4_substeps forms it
            blocks += ([ref_at(ti)] if i else []) + [ref_at(ti + h / 2), ref_at(ti + h)]
        self.reference = ca.Function("casmm_reference", [Tm], [ca.vertcat(*blocks)], ["t"], ["ref"])
        n_sig = len(DISTURBANCE_FREQUENCIES)
        n_full, n_ref = sum(sizes[k] for k in DESIRED_OUTPUTS) + n_sig, sum(n for _, n in REF_KEYS) + n_sig
        self.n_ref = self.reference.nnz_out(0)

        # ---- MX step: contact logic, lazy projection, RK4 over the SX stage
        X = ca.MX.sym("x", self.n_x)
        Rm = ca.MX.sym("ref", self.n_ref)
        A = input_symbols(ca.MX.sym, self.controller.n_g)
        R0 = Rm[0:n_full]
        new_m, onset_m, gap_m, vn_m = contact_fn(X, Tm, R0, *A)
        xp_on = on_contact(onset_m, X[0:npl], A[2])
        X0 = ca.vertcat(xp_on, X[npl:npl + nc + 1], new_m)

        offsets = np.cumsum([0] + [sizes[k] for k in DESIRED_OUTPUTS] + [n_sig]).tolist()
        r_start = dict(zip(DESIRED_OUTPUTS + ("signals",), ca.vertsplit(R0, offsets)))
        r0 = ca.vertcat(*[r_start[k] for k, _ in REF_KEYS], r_start["signals"])
        sub = [Rm[j:j + n_ref] for j in range(n_full, self.n_ref, n_ref)]

        def refs(i, ti):  # the tabulated reference at the sub-step's start, mid-point and end
            j = 3 * i - 1 if i else 0  # sub-step i > 0 has its own start row, then mid, end
            return ((r0 if i == 0 else sub[j]),), (sub[j + (1 if i else 0)],), (sub[j + (2 if i else 1)],)

        X1, (lam0_m, tau0_m, *outs_m) = rk4_substeps(
            lambda xs, ti, r: self.stage(xs, ti, r, *A, new_m), X0, Tm, h, opts.substeps, refs,
            first_stage=lambda xs, ti: stage_first(xs, ti, R0, *A, new_m))
        if opts.force_measurement == "delayed":
            i = npl + nc  # the sample taken now is what the next step sees
            X1 = ca.vertcat(X1[0:i], lam0_m, X1[i + 1:])
        o = dict(zip(out_names, outs_m))
        o.update(gap_before=gap_m, vn_before=vn_m)
        out_list = [o[n] for n, _ in OUTPUTS]
        y_names = [f"y_{n}" for n, _ in OUTPUTS]
        self.step_tabulated = ca.Function("casmm_step_r", [X, Tm, Rm, *A], [X1] + out_list,
                                          ["x", "t", "ref", *arg_names], ["x_next"] + y_names)
        # the step with its reference computed inside (the form every caller of ``step`` takes)
        Xs, Ts = ca.MX.sym("x", self.n_x), ca.MX.sym("t")
        As = input_symbols(ca.MX.sym, self.controller.n_g)
        self.step = ca.Function("casmm_step", [Xs, Ts, *As], self.step_tabulated(Xs, Ts, self.reference(Ts), *As),
                                ["x", "t", *arg_names], ["x_next"] + y_names)

    @functools.cached_property
    def horizon(self) -> ca.Function:
        """:attr:`step` mapped over the scenario with ``mapaccum`` (built on first use: ~0.5 s)."""
        return self.step.mapaccum("casmm_horizon", self.scenario.n_steps)

    @functools.cached_property
    def step_key(self) -> str:
        """Cheap identity of :attr:`step` (sha256 of its generated C) for keyed compiled caches."""
        return function_key(self.step)

    @functools.cached_property
    def rhs(self) -> ca.Function:
        """Continuous closed-loop dynamics and its Jacobian, ``(x, t, g, p_ctrl, p_plant, scales, contact) -> (xdot, A)``."""
        x, t, args, c, xd = self._rhs_sx
        return ca.Function("casmm_rhs", [x, t, *args, c], [xd, ca.jacobian(xd, x)],
                           ["x", "t", "g", "p_ctrl", "p_plant", "scales", "contact"], ["xdot", "A"])

    # ------------------------------------------------------------------ running
    def initial_state(self) -> np.ndarray:
        """The closed-loop state at t = 0: the scenario's initial plant state, zero controller state."""
        init = self.scenario.initial
        xp0 = self.plant.initial_state(init.q0, np.asarray(init.nu0), self.params.vector())
        return np.r_[xp0, self.controller.initial_state(), 0.0, 0.0]

    def inputs(self, gains=None, params_ctrl: RobotParams | None = None, params_plant: RobotParams | None = None,
               scales=None) -> dict:
        """Numeric inputs of :attr:`horizon` (defaults: this loop's gains, nominal params, scenario scales)."""
        return {"x0": self.initial_state(),
                "t": np.arange(self.scenario.n_steps)[None, :] * self.scenario.dt,
                **pack_inputs(self.controller, self.scenario, self.params, gains, params_ctrl, params_plant, scales)}

    @functools.cached_property
    def runner(self) -> "HorizonRunner":
        """The compiled horizon :meth:`run` calls: the step library driven ``n`` times from C.

        Compiled on first use (:class:`HorizonRunner`); one library per loop structure, whatever the
        horizon length, the trajectory or the inputs.
        """
        return HorizonRunner(self)

    @functools.cached_property
    def _reference_library(self):
        ref = self.reference
        return compile_step_library(f"casmm_reference-1\0{function_key(ref)}", lambda: [ref], name="casmm_ref",
                                    names=[ref.name()], flags=EXACT_FLAGS)

    def reference_table(self, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
        """``(t, R)`` of a horizon of ``n_steps``: ``t_k = k dt`` and row ``k`` of :attr:`reference` at ``t_k``.

        Computed once per length by the compiled :attr:`reference` (a small library of its own,
        so the step library does not depend on the trajectory) and kept: it depends on time only,
        and every run of this loop reads it (the step read it three times per step, 14 % of its
        instructions, when it was computed inside).
        """
        tables = self.__dict__.setdefault("_tables", {})
        if n_steps not in tables:
            t = np.arange(n_steps) * self.scenario.dt  # = ClosedLoop.inputs' t_k, bit for bit
            R = np.empty((n_steps, self.n_ref))
            self._reference_library.drive("casmm_reference", n_steps, [(t, True)], [R])
            for v in (t, R):
                v.setflags(write=False)  # shared by every run (and thread) of the loop
            if len(tables) >= 4:
                tables.pop(next(iter(tables)))
            tables[n_steps] = (t, R)
        return tables[n_steps]

    @functools.cached_property
    def horizon_broadcast(self) -> ca.Function:
        """:attr:`horizon` with ``g, p_ctrl, p_plant, scales`` as single columns, repeated inside.

        ``(x0, t, g, p_ctrl, p_plant, scales) -> (X, *OUTPUTS)`` with the same arithmetic as
        :attr:`horizon` (the repetition is a copy). The compiled form of casmm 0.4
        (:func:`legacy_horizon`: the horizon length and the reference baked into the code), kept as
        the baseline of ``casmm bench`` and as a second formulation the tests compare with.
        """
        n = self.scenario.n_steps
        h = self.horizon
        x0, t = ca.MX.sym("x0", self.n_x), ca.MX.sym("t", 1, n)
        A = [ca.MX.sym(h.name_in(i), h.size1_in(i)) for i in range(2, h.n_in())]
        return ca.Function("casmm_horizon_b", [x0, t, *A], h(x0, t, *[ca.repmat(a, 1, n) for a in A]),
                           [h.name_in(i) for i in range(h.n_in())], h.name_out())

    def horizon_function(self, backend: str = "vm") -> ca.Function:
        """The horizon as a Function for ``backend``: ``(x0, t, g, p_ctrl, p_plant, scales) -> (X, *OUTPUTS)``.

        ``vm``: :attr:`horizon`. ``compiled``: the compiled step and reference of :attr:`runner`
        mapped in CasADi (no compile per horizon length; :meth:`run` drives the same library from
        C instead, which skips CasADi's per-step call overhead).
        """
        modes.check_mode("backend", backend, BACKENDS)
        return self.horizon if backend == "vm" else self._compiled_horizon_function

    @functools.cached_property
    def _compiled_horizon_function(self) -> ca.Function:
        # built once per loop: the compiled step and reference mapped in CasADi
        step_c = self.runner.step_lib.functions["casmm_step_r"]
        ref_c = self._reference_library.functions["casmm_reference"]
        X, T = ca.MX.sym("x", self.n_x), ca.MX.sym("t")
        A = input_symbols(ca.MX.sym, self.controller.n_g)
        step = ca.Function("casmm_step_c", [X, T, *A], step_c(X, T, ref_c(T), *A), self.step.name_in(),
                           self.step.name_out())
        return step.mapaccum("casmm_horizon", self.scenario.n_steps)

    def run(self, backend: str = "vm", gains=None, params_ctrl=None, params_plant=None, scales=None, *,
            x0=None) -> SimResult:
        """Simulate the whole horizon and return a :class:`SimResult`.

        ``x0`` (optional) replaces :meth:`initial_state` (the closed-loop state at t = 0).

        Raises
        ------
        DivergenceError
            If the simulation produced NaN/inf or an exploding state (e.g. an unstable gain set);
            the message says when it first happened and, if so, that RK4 was unstable there.
            (A ``FloatingPointError``.)
        """
        inp = self.inputs(gains, params_ctrl, params_plant, scales)
        if x0 is not None:
            x0 = np.asarray(x0, dtype=float)
            if x0.shape != (self.n_x,):
                raise ConfigError(f"x0: expected the closed-loop state of {self.n_x} numbers, got shape {x0.shape}")
            inp["x0"] = x0
        return self.simulate_inputs(inp, backend, gains=gains)

    def simulate_inputs(self, inp: dict, backend: str = "vm", *, check: bool = True, gains=None) -> SimResult:
        """Run the horizon on packed inputs ``x0, g, p_ctrl, p_plant, scales`` (numeric vectors).

        ``check``: raise :class:`DivergenceError` for a run that blew up (else return it as is).
        ``gains``: the record for the provenance (default: the controller's own, or the vector ``g``).
        """
        modes.check_mode("backend", backend, BACKENDS)
        args = [inp[k] for k in ("x0", "g", "p_ctrl", "p_plant", "scales")]
        t0 = time.perf_counter()
        if backend == "compiled":
            # the step library driven from C on preallocated arrays (no per-call conversion by CasADi)
            X, outs = self.runner(*args)
            wall = time.perf_counter() - t0
            # kept as the buffer wrote them: (n_steps, rows), C order, no copy (a transposing copy
            # to the VM's former layout cost 2-3 ms of a 20 ms run)
            data = {name: val[:, 0] if size == 1 else val for (name, size), val in zip(OUTPUTS, outs)}
        else:
            t_row = np.arange(self.scenario.n_steps)[None, :] * self.scenario.dt
            res = self.horizon(args[0], t_row, *args[1:])
            wall = time.perf_counter() - t0
            # the compiled path's layout (C order): NumPy's reductions sum in memory order, so equal
            # numbers in another layout could give metrics that differ in the last bit
            X = np.ascontiguousarray(np.asarray(res[0]).T)
            data = {name: np.ascontiguousarray(np.asarray(val).T.squeeze() if size == 1 else np.asarray(val).T)
                    for (name, size), val in zip(OUTPUTS, res[1:])}
        # |X| <= limit everywhere (NaN compares false) is the common case of first_divergence, 5x cheaper
        k = None if np.abs(X).max() <= DIVERGENCE_LIMIT else first_divergence(X)
        if k is not None and check:
            raise DivergenceError(self._divergence_message(X, k, inp))
        if gains is not None:
            g_prov = gains.to_dict()
        elif np.array_equal(np.asarray(inp["g"], dtype=float).ravel(), self.controller.gain_vector()):
            g_prov = self.controller.gains.to_dict()
        else:
            g_prov = {"g": np.asarray(inp["g"], dtype=float).ravel().tolist()}
        prov = {"controller": self.controller.name, "gains": g_prov, "scenario": self.scenario.name,
                "options": self.options.__dict__.copy(), "backend": backend, "dt": self.scenario.dt,
                "scales": np.asarray(inp["scales"], dtype=float).ravel().tolist(),
                # the plant's base parameters: the metrics' J_jt takes the run's own geometry from here
                "params": np.asarray(inp["p_plant"], dtype=float).ravel().tolist()}
        return SimResult(data=data, x=X, dt=self.scenario.dt, provenance=prov, wall_s=wall)

    def _divergence_message(self, X, k, inp) -> str:
        """Why a run blew up: the RK4 amplification of the stiffest mode shortly before."""
        dt = self.scenario.dt / self.options.substeps
        worst, where = 0.0, None
        for j in range(max(0, k - 200), k, 10):
            if not np.isfinite(X[j]).all():
                break
            A = np.asarray(self.rhs(X[j], j * self.scenario.dt, inp["g"], inp["p_ctrl"], inp["p_plant"],
                                    inp["scales"], X[j, -1])[1])
            ev = np.linalg.eigvals(A)
            i = int(np.argmax(rk4_stability_factor(ev * dt)))
            fac = float(rk4_stability_factor(ev[i] * dt))
            if fac > worst:
                worst, where = fac, (j * self.scenario.dt, ev[i])
        msg = (f"simulation diverged: non-finite or exploding state at t = {k * self.scenario.dt:.3f} s "
               f"({self.controller.name}, plant={self.options.plant}, substeps={self.options.substeps})")
        if where is not None and worst > 1.0:
            t_w, ev = where
            msg += (f"; RK4 is unstable there: closed-loop eigenvalue {ev.real:.4g}{ev.imag:+.4g}j 1/s at "
                    f"t = {t_w:.3f} s gives |R(lambda h)| = {worst:.3f} > 1 with h = {dt:g} s; "
                    f"use SimOptions(substeps={2 * self.options.substeps}) (CLI: --substeps {2 * self.options.substeps}) "
                    "or smaller gains")
        return msg

    def stability(self, result: SimResult, every: int = 50, gains=None, scales=None) -> dict:
        """RK4 stability along a run from the eigenvalues of the closed-loop Jacobian.

        Returns
        -------
        dict
            ``max_abs_lambda_h`` (largest ``|lambda| h``, h = dt/substeps),
            ``max_rk4_factor`` (largest ``|R(lambda h)|`` over modes with
            ``Re lambda < 0``: above 1 the integrator amplifies a mode the
            physics damps, i.e. numerical instability), ``margin`` (2.785 /
            max ``|lambda| h`` of the real-axis modes), ``max_real_part``
            (largest ``Re lambda``: a physical, not numerical, growth rate) and
            where the worst factor occurs.
        """
        inp = self.inputs(gains, scales=scales)
        h = self.scenario.dt / self.options.substeps
        worst = {"max_abs_lambda_h": 0.0, "max_rk4_factor": 0.0, "max_real_part": -np.inf, "t": None, "eig": None}
        xs = np.vstack([inp["x0"], result.x[:-1]])
        for k in range(0, len(result.t), every):
            A = np.asarray(self.rhs(xs[k], result.t[k], inp["g"], inp["p_ctrl"], inp["p_plant"], inp["scales"],
                                    result.contact[k])[1])
            ev = np.linalg.eigvals(A)
            worst["max_abs_lambda_h"] = max(worst["max_abs_lambda_h"], float(np.abs(ev).max() * h))
            worst["max_real_part"] = max(worst["max_real_part"], float(ev.real.max()))
            damped = ev[ev.real < 0]
            if damped.size:
                fac = rk4_stability_factor(damped * h)
                i = int(np.argmax(fac))
                if fac[i] > worst["max_rk4_factor"]:
                    worst.update(max_rk4_factor=float(fac[i]), t=float(result.t[k]), eig=complex(damped[i]))
        worst["margin"] = RK4_REAL_LIMIT / worst["max_abs_lambda_h"] if worst["max_abs_lambda_h"] > 0 else np.inf
        return worst


class _BufferedCall:
    """A compiled horizon evaluated through ``Function.buffer`` with preallocated inputs.

    Inputs are copied into arrays owned here, outputs go to fresh arrays (a result must not
    be overwritten by the next run), laid out ``(n_steps, rows)`` so that CasADi's column-major
    ``rows x n_steps`` output is already time along axis 0. The buffer is shared by the calls
    of one loop, so a lock serializes them (a second buffer costs ~1 ms to create).
    """

    def __init__(self, F: ca.Function, n_steps: int, dt: float):
        import threading

        # the buffer reads and writes nonzeros only: the arrays below are laid out for dense ones
        sparse = [F.name_out(i) for i in range(F.n_out()) if F.nnz_out(i) != F.numel_out(i)]
        sparse += [F.name_in(i) for i in range(F.n_in()) if F.nnz_in(i) != F.numel_in(i)]
        if sparse:
            raise ValueError(f"{F.name()}: buffered call needs dense inputs and outputs; sparse: {sparse}")
        self.F = F
        self._lock = threading.Lock()
        self._buf, self._eval = F.buffer()
        t_row = np.arange(n_steps)[None, :] * dt   # the same t_k = k dt as ClosedLoop.inputs
        self._args = [np.zeros(F.nnz_in(0)), np.ascontiguousarray(t_row.ravel())] + \
            [np.zeros(F.nnz_in(i)) for i in range(2, F.n_in())]
        for i, a in enumerate(self._args):
            self._buf.set_arg(i, memoryview(a))
        self._shapes = [(F.size2_out(i), F.size1_out(i)) for i in range(F.n_out())]

    def __call__(self, x0, g, p_ctrl, p_plant, scales):
        outs = [np.empty(s) for s in self._shapes]
        with self._lock:
            for a, v in zip([self._args[0], *self._args[2:]], (x0, g, p_ctrl, p_plant, scales)):
                a[:] = np.asarray(v, dtype=float).ravel()
            for i, o in enumerate(outs):
                self._buf.set_res(i, memoryview(o))
            self._eval()
            ret = self._buf.ret()
        if ret != 0:
            raise RuntimeError(f"{self.F.name()}: evaluation failed (return code {ret})")
        return outs[0], outs[1:]


class HorizonRunner:
    """A loop's compiled horizon with the number of steps a runtime input (issue 28).

    The step library (:func:`casmm.steplib.compile_step_library`) holds
    ``casmm_step_r(x, t, ref, g, p_ctrl, p_plant, scales)`` (:attr:`ClosedLoop.step_tabulated`):
    the step with its reference read from a table (:meth:`ClosedLoop.reference_table`, a library
    of its own), so it depends on neither the horizon length nor the trajectory — one compile per
    loop structure; a run drives it ``n`` times from C.

    Both libraries are built with :data:`casmm.compiled.EXACT_FLAGS`; the numbers equal the VM's
    :attr:`ClosedLoop.horizon` bit for bit (tests/loop/test_continuous.py).
    """

    def __init__(self, loop: ClosedLoop, flags: tuple[str, ...] = EXACT_FLAGS):
        self.loop, self.flags = loop, tuple(flags)
        st = loop.step_tabulated
        self.step_lib = compile_step_library(f"casmm_step_r-1\0{function_key(st)}", lambda: [st], name="casmm_loop",
                                             names=[st.name()], flags=self.flags)
        self._sizes_out = self.step_lib.sizes(st.name())[1]

    @property
    def library(self) -> Path:
        """Path of the step library (what ``casmm bench`` times)."""
        return self.step_lib.path

    def __call__(self, x0, g, p_ctrl, p_plant, scales, n_steps: int | None = None):
        """``(X, outputs)`` of one run: ``X`` (n_steps, n_x) the states after each step, ``outputs``
        one (n_steps, size) array per :data:`OUTPUTS` entry (C order: time along axis 0)."""
        n = self.loop.scenario.n_steps if n_steps is None else n_steps
        t, R = self.loop.reference_table(n)
        X = np.empty((n, self.loop.n_x))
        outs = [np.empty((n, size)) for size in self._sizes_out[1:]]
        vec = [np.ascontiguousarray(np.asarray(v, dtype=float).ravel()) for v in (x0, g, p_ctrl, p_plant, scales)]
        self.step_lib.drive("casmm_step_r", n, [(vec[0], True), (t, True), (R, True)] + [(v, False) for v in vec[1:]],
                            [X, *outs], acc=(0, 0))
        return X, outs


def legacy_horizon(loop: ClosedLoop) -> "_BufferedCall":
    """casmm 0.4's compiled horizon of ``loop``: the length and the reference baked into the code.

    :attr:`ClosedLoop.horizon_broadcast` compiled with :data:`casmm.compiled.EXACT_FLAGS` and called on
    preallocated buffers; ``__call__(x0, g, p_ctrl, p_plant, scales) -> (X, outputs)`` as
    :class:`HorizonRunner`. The baseline ``casmm bench`` divides by, and a second formulation of the
    same arithmetic for the tests; :meth:`ClosedLoop.run` does not use it.
    """
    F = compile_keyed(f"casmm_horizon_b-1\0{loop.step_key}\0{loop.scenario.n_steps}",
                      lambda: loop.horizon_broadcast, name="casmm_horizon_b", flags=EXACT_FLAGS)
    return _BufferedCall(F, loop.scenario.n_steps, loop.scenario.dt)


def simulate(controller="robust", condition: int | None = 1, *, gains=None, plant="task", contact="scheduled",
             force_measurement="algebraic", backend="vm", scenario: Scenario | None = None,
             params: RobotParams | None = None) -> SimResult:
    """Convenience: build a :class:`ClosedLoop` and run it.

    Parameters
    ----------
    controller : str or Controller
        ``"robust"``, ``"model-based"`` or a Controller instance.
    condition : {1, 2, None}
        The paper's test condition (ignored when ``scenario`` is given; None = no disturbance).
    """
    ctrl = controller if isinstance(controller, Controller) else make_controller(controller, gains)
    if scenario is None:
        scenario = Scenario.nominal() if condition is None else Scenario.paper(condition)
    loop = ClosedLoop(ctrl, scenario, SimOptions(plant=plant, contact=contact, force_measurement=force_measurement),
                      params)
    return loop.run(backend)
