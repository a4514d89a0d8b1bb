"""Gain synthesis on the loop that ships: the sampled-data loop, robust over a scenario set (issue 13).

All four gain blocks ``k, alpha1, alpha2, K_lambda`` and the sensor filter's ``tau_f`` are free,
in log coordinates ``theta = [log g (10), log tau_f]`` (:data:`SAMPLED_ENTRY_NAMES`) within
:data:`SAMPLED_BOUNDS`. Every simulation is :class:`casmm.loop.SampledLoop` with ZOH torque, the
force sensor delayed and filtered (``beta`` a runtime input, so ``tau_f`` has an exact gradient),
optional seeded noise and the actuator limits (:class:`~casmm.loop.sampled.ActuatorLimits`).

Objective. Per scenario ``s``, ``J_s = sum_m w_m metric_m / ref_m`` with the metrics of
:func:`casmm.theory.synthesis.tracking.tracking_metrics` (the continuous search's definitions,
imported) normalised by those of the reference gains ``x0`` on the same scenario (by default the
embedded study's hand-derived shipping gains, so ``J_s(x0) = sum w``), differentiated exactly by
the sampled loop's discrete adjoint (:mod:`casmm.loop.adjoint`: one run, then one backward sweep
of the step's vector-Jacobian product). Over the set the robust objective is
the log-sum-exp smooth maximum ``T log sum_s exp(J_s / T)`` (an upper bound of ``max_s J_s``
within ``T log S``; ``aggregate="lse"``, default ``T = 0.05``), or the CVaR of the worst
fraction ``1 - alpha`` (``aggregate="cvar"``, a subgradient), or the mean.

Non-smooth parts (docs/control.md, "Shipping gains", has the reasons): saturation is a hard clip
differentiated by its subgradient; divergence is rejection (a non-finite value becomes 1e3 with a
zero gradient, and an iterate becomes the answer only after every scenario has been simulated with
it; with the limits on, a joint at its limit on > 5 % of the samples after 1 s is divergence too);
the stability margin is the K_lambda gain margin x2 verified by simulation; peak torque is within the
limits by construction, ``max_peak_ratio`` optionally bounds the commanded torque.

:func:`tune_sampled` runs normalised steepest descent (default; rough scenarios by value only),
L-BFGS-B or SLSQP (the worst case in epigraph form) with the
exact gradients and, as the baseline, Nelder-Mead on the same objective's value (a value-only
Function, no gradient cost) stopped at the gradient run's wall time
(:class:`~casmm.theory.synthesis.tracking.TimeBudget`).
"""

from __future__ import annotations

import functools
import logging
import math
import time
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np
from scipy.optimize import minimize

from casmm.compiled import EXACT_FLAGS, EXACT_FLAGS_LARGE, compile_function, compiler_available
from casmm.control.gains import Gains, gain_vector
from casmm.control.robust import RobustController
from casmm.errors import ConfigError
from casmm.loop.adjoint import active_rows, horizon_adjoint, interleave_seeds
from casmm.loop.sampled import ActuatorLimits, SampledLoop
from casmm.loop.signals import LOOP_OUTPUTS, offsets
from casmm.params import RobotParams
from casmm.scenario import Scenario
from casmm.scenario.sets import SampledScenario, ScenarioSet
from casmm.store import progress_reporter
from casmm.theory._json import jsonable
from casmm.theory.sampled_data import CHATTER_TOL, loaded_contact_chatter, wall_damping
from casmm.theory.synthesis.limits import limits_for_robot
from casmm.theory.synthesis.problem import SEARCH_METRICS, TuneResult, gains_from_vector
from casmm.theory.synthesis.tracking import TimeBudget, gain_entry_names, smooth_peak, tracking_metrics

__all__ = ["SAMPLED_ENTRY_NAMES", "SAMPLED_BOUNDS", "HAND_GAINS", "HAND_FILTER_TAU", "SampledSetup",
           "SampledProblem", "sampled_objective", "reverse_mode_objective", "spec_penalty", "tune_sampled", "tune_nelder_mead", "theta_of", "design_of",
           "AGGREGATES"]

logger = logging.getLogger(__name__)

#: The searched entries: the robust gain vector (GAIN_LAYOUT order) and the filter time constant.
SAMPLED_ENTRY_NAMES = tuple(gain_entry_names()) + ("tau_f",)
#: Box of the search (natural units, per block): k (N s/m), alpha1, alpha2 (1/s), K_lambda, tau_f (s).
SAMPLED_BOUNDS = {"k": (1.0, 2e3), "alpha1": (1e-3, 100.0), "alpha2": (1e-3, 1e3), "K_lambda": (0.01, 50.0),
                  "tau_f": (1e-3, 0.1)}
#: The embedded study's hand-derived shipping gains (studies/embedded_study.py SHIP_K3, K_lambda) and filter.
HAND_GAINS = replace(Gains.paper(), k=(Gains.paper().k[0], Gains.paper().k[1], 200.0), K_lambda=(1.1,))
#: The force-filter time constant (s) shipped with :data:`HAND_GAINS` by the embedded study.
HAND_FILTER_TAU = 0.020
#: Searches of :func:`tune_sampled` (``descent``: :func:`_descent`).
SAMPLED_METHODS = ("descent", "lbfgsb", "slsqp")
#: A scenario whose exact gradient norm exceeds this multiple of the set's median is rough (:func:`_descent`).
ROUGH_GRADIENT_FACTOR = 20.0
#: Descent steps in log-gain units along the infinity-normalised direction: the first (0.3, x1.35 on
#: the most-changed gain: the scale at which the set's objective has structure, Nelder-Mead's simplex
#: step too), the largest and the smallest tried.
DESCENT_STEP0, DESCENT_MAX_STEP, DESCENT_MIN_STEP = 0.3, 1.0, 1e-3
#: Robust aggregates over the scenarios.
AGGREGATES = ("lse", "cvar", "mean")
#: After SATURATION_GRACE_S (the initial 0.15 m error saturates the wheels at any useful gain) a joint
#: at its limit on more than SATURATION_REFUSE of the samples refuses a run (a limit cycle).
SATURATION_GRACE_S = 1.0
SATURATION_REFUSE = 0.05
#: Largest ``omega h`` of the plant's RK4 sub-step on a compliant wall (:func:`substeps_for`).
COMPLIANT_OMEGA_H = 1.0
#: Median normal tip mass in contact (kg) setting a compliant wall's damping (embedded study's m_ref).
WALL_M_REF = 0.304


def _bounds_vector() -> tuple[np.ndarray, np.ndarray]:
    lo = [math.log(SAMPLED_BOUNDS[n.split("[")[0]][0]) for n in SAMPLED_ENTRY_NAMES]
    hi = [math.log(SAMPLED_BOUNDS[n.split("[")[0]][1]) for n in SAMPLED_ENTRY_NAMES]
    return np.array(lo), np.array(hi)


def theta_of(gains: Gains, filter_tau: float) -> np.ndarray:
    """``[log g, log tau_f]``."""
    return np.r_[np.log(gain_vector(gains)), math.log(filter_tau)]


def design_of(theta) -> tuple[Gains, float]:
    """``(gains, tau_f)`` of ``theta`` (clipped to :data:`SAMPLED_BOUNDS`)."""
    lo, hi = _bounds_vector()
    th = np.clip(np.asarray(theta, float), lo, hi)
    return gains_from_vector(np.exp(th[:-1])), float(np.exp(th[-1]))


@dataclass(frozen=True)
class SampledSetup:
    """What every loop of the search shares: actuator limits, the reference filter, the horizon.

    Parameters
    ----------
    limits : ActuatorLimits or None
        Torque saturation in the loop (default :meth:`ActuatorLimits.from_params`: the paper
        robot's wheel load; a :class:`SampledProblem` with ``params`` re-derives limits derived
        so for its robot, :func:`~casmm.theory.synthesis.limits.limits_for_robot`).
    n_steps : int or None
        Samples simulated per scenario (None: the whole 12 s; fewer for tests).
    weights : tuple of (metric, weight)
        Objective weights (default 1 for each of :data:`SEARCH_METRICS`).
    backend : {"auto", "compiled", "vm"}
    rmse_target : float or None
        A tracking specification (m): each scenario's objective gains the squared hinge
        ``rmse_penalty * sum_a max(0, RMSE_a / rmse_target - 1)^2`` over the axes x, y, z
        (:func:`spec_penalty`; docs/control.md, "A tracking specification"). None: no spec.
    rmse_penalty : float
        The hinge's weight (> 0), in units of the normalised objective (the reference gains score 1
        per weighted metric): the default 100 makes 10 % over the target cost as much as one metric.
    """

    limits: ActuatorLimits | None = ActuatorLimits.from_params()
    n_steps: int | None = None
    weights: tuple = tuple((m, 1.0) for m in SEARCH_METRICS)
    backend: str = "auto"
    rmse_target: float | None = None
    rmse_penalty: float = 100.0

    def __post_init__(self):
        if self.limits is not None and not isinstance(self.limits, ActuatorLimits):
            raise ConfigError(f"limits: expected ActuatorLimits or None, got {self.limits!r}")
        if self.n_steps is not None and (not isinstance(self.n_steps, int) or self.n_steps < 2):
            raise ConfigError(f"n_steps: expected an integer >= 2 or None, got {self.n_steps!r}")
        w = dict(self.weights)
        unknown = set(w) - set(SEARCH_METRICS)
        if unknown or not all(isinstance(v, (int, float)) and v >= 0 for v in w.values()) or not any(w.values()):
            raise ConfigError(f"weights: expected weights >= 0 (not all 0) of {list(SEARCH_METRICS)}, got {w}")
        object.__setattr__(self, "weights", tuple((m, float(w.get(m, 0.0))) for m in SEARCH_METRICS))
        if self.backend not in ("auto", "compiled", "vm"):
            raise ConfigError(f"backend: expected auto, compiled or vm, got {self.backend!r}")
        if self.backend == "compiled" and not compiler_available():
            raise ConfigError("backend: 'compiled' needs a C compiler; use 'vm'")
        if self.backend == "auto":
            object.__setattr__(self, "backend", "compiled" if compiler_available() else "vm")
        for name, v, none_ok in (("rmse_target", self.rmse_target, True), ("rmse_penalty", self.rmse_penalty, False)):
            if v is None and none_ok:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"{name}: expected a finite number > 0" + (" (m) or None" if none_ok else "")
                                  + f", got {v!r}")
            object.__setattr__(self, name, float(v))

    @property
    def spec(self) -> tuple | None:
        """``(rmse_target, rmse_penalty)`` for :func:`sampled_objective`, or None without a target."""
        return None if self.rmse_target is None else (self.rmse_target, self.rmse_penalty)


def substeps_for(member: SampledScenario) -> int:
    """Plant RK4 sub-steps per control period: 1 on the rigid wall; on a compliant one enough that the
    wall's natural frequency ``omega = sqrt(k_w / m_ref)`` gives ``omega h <= 1`` (inside RK4's
    stability limit 2.8; its numerical damping of the wall mode, ~(omega h)^6 / 144 per sub-step, is
    < 7 % of the wall's own at damping ratio 0.1)."""
    if member.contact == "scheduled":
        return 1
    omega = math.sqrt(member.wall_stiffness / WALL_M_REF)
    return max(1, math.ceil(member.dt * omega / COMPLIANT_OMEGA_H))


@functools.lru_cache(maxsize=64)
def _loop(scenario, dt, delay, contact, substeps, limits, params=None) -> SampledLoop:
    # params (a hashable RobotParams, None = the paper's) is part of the key: one loop per robot
    return SampledLoop(RobustController(), scenario, dt=dt, substeps=substeps, delay=delay, filter_tau=HAND_FILTER_TAU,
                       contact=contact, limits=limits, force_noise=True, filter_input=True, params=params)


def loop_for(member: SampledScenario, setup: SampledSetup, params: RobotParams | None = None,
             base: Scenario | None = None) -> SampledLoop:
    """The (cached) sampled loop of one scenario: noise and filter coefficient as runtime inputs.

    Built on condition 1's scenario at the member's rate and surface: the condition only sets the
    disturbance scales, a runtime input (:meth:`SampledProblem._args` passes the member's), so both
    conditions share one loop and one compiled objective.

    Parameters
    ----------
    member : SampledScenario
    setup : SampledSetup
    params : RobotParams, optional
        The nominal robot (default the paper's): the controller's model ``p_ctrl`` and the initial
        state of the loop.
    """
    if base is None:
        base = replace(member, condition=1, draw=None, noise_std=0.0).scenario()
    else:   # a design's task, surface and initial state at the member's rate (the member's surface is unused)
        base = replace(base, dt=member.dt)
    return _loop(base, member.dt, member.delay, member.contact, substeps_for(member), setup.limits, params)


def wall_of(member: SampledScenario) -> tuple[float, float]:
    """``(k_w, c_w)`` of the member's compliant wall (``(0, 0)`` for the scheduled one)."""
    if member.contact == "scheduled":
        return 0.0, 0.0
    return member.wall_stiffness, wall_damping(member.wall_stiffness, WALL_M_REF, member.wall_zeta)


def sampled_objective(loop: SampledLoop, weights: dict | None = None, n_steps: int | None = None,
                      smooth: float = 1e-3, temperature: float = 1.0, gradient: bool = True,
                      peak_gradient: bool = True, spec: tuple | None = None) -> ca.Function:
    """One scenario's normalised objective through ``loop`` (needs ``force_noise`` and ``filter_input``).

    ``(theta[11], x0, p_plant, scales, wall, noise[1 x N], ref[6]) -> (J, dJ, metrics[6], speak, dspeak)``
    with ``theta = [log g, log tau_f]``, ``J = sum_m w_m metric_m / ref_m`` (:func:`tracking_metrics`)
    and ``speak`` the smooth peak of the commanded torque over its limit (:func:`smooth_peak` of
    ``tau_cmd / tau_lim``; of ``tau`` when the loop has no limits). ``gradient=False`` leaves out
    ``dJ`` and ``dspeak`` (the derivative-free baseline's Function); ``peak_gradient=False`` leaves
    out ``dspeak`` only (a search without a peak constraint: the backward sweep then carries one
    adjoint direction instead of two, 40 % less work). ``spec = (rmse_target, rmse_penalty)`` adds
    :func:`spec_penalty` of the three position RMSEs to ``J`` (:class:`SampledSetup`).

    The gradients are the loop's discrete adjoint (:func:`casmm.loop.adjoint.horizon_adjoint`), not
    CasADi's reverse mode through the horizon's nested mapaccum: the same derivative (equal to
    round-off, tests/theory/test_synthesis_sampled.py) at ~2.8 (~3.9 with ``dspeak``) instead of ~12
    times a value's CPU time (one 12 s scenario, compiled; :mod:`casmm.loop.adjoint`).
    """
    if not (loop.force_noise and loop.filter_input):
        raise ConfigError("loop: the sampled objective needs SampledLoop(force_noise=True, filter_input=True)")
    w = {m: 1.0 for m in SEARCH_METRICS} | dict(weights or {})
    N = loop.n_steps if n_steps is None else int(n_steps)
    F = loop.horizon_function(N)
    th = ca.MX.sym("theta", len(SAMPLED_ENTRY_NAMES))
    x0, pp, sc, wall = ca.MX.sym("x0", loop.n_x), ca.MX.sym("p_plant", 25), ca.MX.sym("scales", 2), ca.MX.sym("wall", 2)
    noise, ref = ca.MX.sym("noise", 1, N), ca.MX.sym("ref", len(SEARCH_METRICS))
    g = ca.exp(th[:-1])
    beta = 1 - ca.exp(-loop.dt / ca.exp(th[-1]))
    inp = loop.inputs()
    t = (np.arange(N) * loop.dt)[None, :]
    res = F(x0, t, loop.dt, ca.repmat(g, 1, N), inp["p_ctrl"], pp, sc, wall, noise, beta)
    ins, names = [th, x0, pp, sc, wall, noise, ref], ["theta", "x0", "p_plant", "scales", "wall", "noise", "ref"]
    tau_cmd = res[2] if loop.limits is not None else None     # the step logs tau_cmd only with limits
    if not gradient:
        J, mv, speak = _objective_terms(loop, res[1], tau_cmd, ref, w, N, smooth, temperature, spec)
        return ca.Function("sampled_objective_value", ins, [J, mv, speak], names, ["J", "metrics", "speak"])
    # The gradient by the loop's discrete adjoint (casmm.loop.adjoint): the terms as a Function of the
    # horizon's outputs give the per-sample seeds, one backward sweep carries J's and speak's at once.
    outs = [res[1]] + ([tau_cmd] if tau_cmd is not None else [])
    onames = ["y", "tau_cmd"][:len(outs)]
    # The terms see only the rows they read (16 of y's 38) and the sweep seeds only those the state
    # reaches (12): a third of the seed memory, which keeps the compiled gradient's work vector under
    # glibc's mmap threshold (casmm.loop.adjoint's docstring has the measurement).
    full = [ca.MX.sym(n, o.sparsity()) for n, o in zip(onames, outs)]
    read = [_objective_terms(loop, full[0], full[1] if len(full) > 1 else None, ref, w, N, smooth, temperature,
                             spec)[k] for k in ((0, 2) if peak_gradient else (0,))]
    read_rows = [sorted({c % o.size1() for e in read for c in ca.jacobian_sparsity(e, v).get_col()})
                 for o, v in zip(outs, full)]
    syms = [ca.MX.sym(n, len(rr), N) for n, rr in zip(onames, read_rows)]
    emb = [ca.mtimes(ca.DM(ca.Sparsity.triplet(o.size1(), len(rr), rr, list(range(len(rr)))), 1.0), v)
           for o, rr, v in zip(outs, read_rows, syms)]
    Js, mvs, sps = _objective_terms(loop, emb[0], emb[1] if len(emb) > 1 else None, ref, w, N, smooth,
                                    temperature, spec)
    reach = {n: set(active_rows(loop.step, n, ("g", "beta"))) for n in onames}
    rows = {n: [r for r in rr if r in reach[n]] for n, rr in zip(onames, read_rows)}
    sel = [[rr.index(r) for r in rows[n]] for n, rr in zip(onames, read_rows)]
    objs = [Js] + ([sps] if peak_gradient else [])
    terms = ca.Function("sampled_objective_terms", syms + [ref],
                        [Js, mvs, sps] + [ca.gradient(e, v)[ix, :] for e in objs for v, ix in zip(syms, sel)])
    J, mv, speak, *bars = terms(*[o[rr, :] for o, rr in zip(outs, read_rows)], ref)
    n_dir = len(objs)
    seeds = [interleave_seeds(*[bars[d * len(syms) + i] for d in range(n_dir)]) for i in range(len(syms))]
    back = horizon_adjoint(loop.step, N, ("g", "beta"), n_dir=n_dir,
                           constant=("dt", "g", "p_ctrl", "p_plant", "scales", "wall", "beta"), rows=rows)
    out = back(x0, res[0], t, loop.dt, g, inp["p_ctrl"], pp, sc, wall, noise, beta, *seeds)
    # the sweep sums the constant inputs' adjoints: columns are J's and speak's; theta enters through
    # g = exp(.) and beta
    adj = ca.vertcat(out[1], out[2])
    dJ = ca.jtimes(ca.vertcat(g, beta), th, adj[:, 0], True)
    if not peak_gradient:
        return ca.Function("sampled_objective_j", ins, [J, dJ, mv, speak], names, ["J", "dJ", "metrics", "speak"])
    dsp = ca.jtimes(ca.vertcat(g, beta), th, adj[:, 1], True)
    return ca.Function("sampled_objective", ins, [J, dJ, mv, speak, dsp], names,
                       ["J", "dJ", "metrics", "speak", "dspeak"])


def reverse_mode_objective(loop: SampledLoop, weights: dict | None = None, n_steps: int | None = None,
                           spec: tuple | None = None) -> ca.Function:
    """:func:`sampled_objective`'s outputs with the gradients by CasADi's reverse mode through the
    horizon's mapaccum instead of the discrete adjoint: the baseline the adjoint is tested
    (tests/theory/test_synthesis_sampled.py) and benchmarked (``make bench``) against."""
    fv = sampled_objective(loop, weights, n_steps, gradient=False, spec=spec)
    syms = [ca.MX.sym(fv.name_in(i), fv.sparsity_in(i)) for i in range(fv.n_in())]
    J, mv, sp = fv(*syms)
    return ca.Function("sampled_objective_reverse", syms, [J, ca.gradient(J, syms[0]), mv, sp, ca.gradient(sp, syms[0])],
                       fv.name_in(), ["J", "dJ", "metrics", "speak", "dspeak"])


def spec_penalty(rmse, target: float, penalty: float):
    """The tracking specification's squared hinge ``penalty * sum_a max(0, rmse_a / target - 1)^2``.

    Zero while every axis meets ``target`` (so it leaves a design that meets the spec to the other
    metrics), C1 at the target (the descent's line search and the adjoint need no subgradient), and
    quadratic beyond it: 10 % over costs ``penalty / 100``. Works on numbers and CasADi symbols.
    """
    return penalty * sum(ca.fmax(0, r / target - 1) ** 2 for r in rmse)


def _objective_terms(loop, Y, tau_cmd, ref, w, N, smooth, temperature, spec=None):
    """``(J, metrics, speak)`` of a horizon's outputs ``Y`` (LOOP_OUTPUTS rows) and commanded torque."""
    o = {name: Y[off:off + size, :] for name, (off, size) in offsets(LOOP_OUTPUTS).items()}
    met = tracking_metrics(o, N, loop.dt, smooth)
    J = sum(w[m] * met[m] / ref[i] for i, m in enumerate(SEARCH_METRICS) if w[m])
    if spec is not None:
        J = J + spec_penalty([met["rmse_x"], met["rmse_y"], met["rmse_z"]], *spec)
    if loop.limits is not None:
        lim = ca.DM(loop.limits.tau_lim)
        speak = smooth_peak(tau_cmd / ca.repmat(lim, 1, N), smooth / float(lim.full().min()), temperature / 100.0)
    else:
        speak = smooth_peak(o["tau"], smooth, temperature)
    return J, ca.vertcat(*[met[m] for m in SEARCH_METRICS]), speak


def aggregate(values: np.ndarray, grads: np.ndarray, how: str, temperature: float, alpha: float):
    """The robust aggregate of per-scenario ``values`` (S) and its (sub)gradient from ``grads`` (S x n)."""
    v = np.asarray(values, float)
    if how == "mean":
        return float(v.mean()), grads.mean(axis=0)
    if how == "lse":
        vmax = v.max()
        e = np.exp((v - vmax) / temperature)
        return float(vmax + temperature * math.log(e.sum())), (e / e.sum()) @ grads
    k = max(1, int(math.ceil((1 - alpha) * v.size)))
    worst = np.argsort(v)[::-1][:k]
    return float(v[worst].mean()), grads[worst].mean(axis=0)


class SampledProblem:
    """A scenario set on the sampled loop: the objective's Functions, simulation and acceptance.

    Parameters
    ----------
    scenarios : ScenarioSet
    setup : SampledSetup, optional
    reference : (Gains, float), optional
        Gains and ``tau_f`` whose metrics normalise each scenario's objective (default the hand gains).
    aggregate : {"lse", "cvar", "mean"}
    temperature : float
        Of the log-sum-exp aggregate (objective units).
    alpha : float
        CVaR level (the worst ``1 - alpha`` of the scenarios).
    params : RobotParams, optional
        The nominal robot (default :meth:`RobotParams.paper`, the problem as before bit for bit):
        the loops' controller model ``p_ctrl`` and initial state, the nominal the members' draws
        perturb (:meth:`SampledScenario.plant_params`), and the wheel load of the setup's limits
        when they are derived from the paper robot's masses (:func:`limits_for_robot`; the
        effective setup is :attr:`setup`).
    """

    def __init__(self, scenarios: ScenarioSet, setup: SampledSetup | None = None, reference=None,
                 aggregate: str = "lse", temperature: float = 0.05, alpha: float = 0.75,
                 params: RobotParams | None = None, base: Scenario | None = None, condition_scales=None):
        if not isinstance(scenarios, ScenarioSet):
            raise ConfigError(f"scenarios: expected a ScenarioSet, got {type(scenarios).__name__}")
        if aggregate not in AGGREGATES:
            raise ConfigError(f"aggregate: expected one of {list(AGGREGATES)}, got {aggregate!r}")
        if not (isinstance(temperature, (int, float)) and temperature > 0):
            raise ConfigError(f"temperature: expected a number > 0, got {temperature!r}")
        if not (isinstance(alpha, (int, float)) and 0 <= alpha < 1):
            raise ConfigError(f"alpha: expected a CVaR level in [0, 1), got {alpha!r}")
        if params is not None and not isinstance(params, RobotParams):
            raise ConfigError(f"params: expected a RobotParams or None, got {type(params).__name__}")
        self.params = params
        # a design's problem (casmm.design, ``casmm tune --loop sampled --design``): its scenario is every
        # member's task, surface and initial state, its conditions' (ext, unc) scales the members' by number
        if base is not None and not isinstance(base, Scenario):
            raise ConfigError(f"base: expected a Scenario or None, got {type(base).__name__}")
        self.base = base
        if condition_scales is not None:
            condition_scales = tuple(tuple(float(v) for v in c) for c in condition_scales)
            bad = [m.name for m in scenarios if not 1 <= m.condition <= len(condition_scales)]
            if bad:
                raise ConfigError(f"scenarios: {bad[0]} names condition {bad[0]}, the design has "
                                  f"{len(condition_scales)}")
            if base is not None:
                odd = [m.name for m in scenarios if m.surface != "plane"]
                if odd:
                    raise ConfigError(f"scenarios: {odd[0]} sets a surface; with a design the surface is the "
                                      "design's")
        self.condition_scales = condition_scales
        setup = setup or SampledSetup()
        limits = limits_for_robot(setup.limits, params)
        if limits is not setup.limits:      # the paper robot's derived limits, re-derived for this robot
            setup = replace(setup, limits=limits)
        self.scenarios, self.setup = scenarios, setup
        self.how, self.temperature, self.alpha = aggregate, float(temperature), float(alpha)
        self.reference = reference or (HAND_GAINS, HAND_FILTER_TAU)
        self._funs, self._sim = {}, {}
        self.refs = None

    # ---------------------------------------------------------------- building blocks
    def loop(self, member) -> SampledLoop:
        """The (cached) sampled loop of ``member`` on the problem's robot (:func:`loop_for`)."""
        return loop_for(member, self.setup, self.params, self.base)

    def n_steps(self, member) -> int:
        """Control steps simulated for ``member``: its loop's horizon, cut at ``setup.n_steps`` if set."""
        lp = self.loop(member)
        return lp.n_steps if self.setup.n_steps is None else min(self.setup.n_steps, lp.n_steps)

    def _args(self, member):
        lp = self.loop(member)
        N = self.n_steps(member)
        inp = lp.inputs(params_plant=member.plant_params(nominal=self.params), wall=wall_of(member),
                        noise_std=member.noise_std,
                        seed=member.draw or 0, n_steps=N, scales=self._scales(member))
        return [lp.initial_state(), inp["p_plant"], inp["scales"], inp["wall"], inp["noise"][None, :]]

    def _scales(self, member) -> tuple:
        if self.condition_scales is not None:
            return tuple(self.condition_scales[member.condition - 1])
        d = member.scenario().disturbance
        return (d.ext_scale, d.unc_scale)

    def function(self, member, gradient: bool = True, peak: bool = True) -> ca.Function:
        """The member's objective Function (compiled with the setup's backend; one per loop structure).
        ``peak=False``: without the peak ratio's gradient (:func:`sampled_objective`'s ``peak_gradient``)."""
        lp = self.loop(member)
        peak = bool(peak) and gradient
        key = (id(lp), self.n_steps(member), gradient, peak)
        if key not in self._funs:
            f = sampled_objective(lp, dict(self.setup.weights), self.n_steps(member), gradient=gradient,
                                  peak_gradient=peak, spec=self.setup.spec)
            if self.setup.backend == "compiled":
                # EXACT_FLAGS: -O3 -march=native without FP contraction, bit-identical to -O1 (the
                # loop's own libraries use them too); the adjoint sweep is ~35 % faster with them.
                # A source with a very long function (an unrolled adjoint chunk) compiles at -O1
                # instead, the same numbers: 169 s of gcc at -O2 against 11.6 s for 82,000 lines
                f = compile_function(f, flags=EXACT_FLAGS, large_flags=EXACT_FLAGS_LARGE)
            self._funs[key] = f
        return self._funs[key]

    def per_scenario(self, theta, gradient: bool = True, peak: bool = True):
        """``[(J_s, dJ_s, metrics_s, speak_s, dspeak_s)]`` of every member (normalised by :attr:`refs`);
        ``dspeak_s`` is None without ``gradient`` or ``peak``."""
        if self.refs is None:
            self.refs = {}
            th_ref = theta_of(*self.reference)
            ones = np.ones(len(SEARCH_METRICS))
            for m in self.scenarios:
                out = self.function(m, False)(th_ref, *self._args(m), ones)
                mv = np.asarray(out[1]).ravel()
                if not np.all(np.isfinite(mv)):
                    raise ConfigError(f"reference: the reference gains diverge on scenario {m.name}; choose "
                                      "another --start")
                self.refs[m] = np.maximum(mv, 1e-12)
        rows = []
        for m in self.scenarios:
            out = self.function(m, gradient, peak)(np.asarray(theta, float), *self._args(m), self.refs[m])
            if gradient:
                rows.append((float(out[0]), np.asarray(out[1]).ravel(), np.asarray(out[2]).ravel(), float(out[3]),
                             np.asarray(out[4]).ravel() if peak else None))
            else:
                rows.append((float(out[0]), None, np.asarray(out[1]).ravel(), float(out[2]), None))
        return rows

    def parts(self, theta, gradient: bool = True, peak: bool = True):
        """``(v, G, speak, dspeak)``: per-scenario objectives ``v`` (S) and gradients ``G`` (S x n), the
        largest smooth peak ratio and its gradient (None without ``peak``). Non-finite values (the
        step left the region where the loop is stable) become ``v = 1e3`` with a zero gradient, so a
        line search steps back."""
        rows = self.per_scenario(theta, gradient, peak)
        n = len(SAMPLED_ENTRY_NAMES)
        v = np.array([r[0] for r in rows])
        sp = np.array([r[3] for r in rows])
        G = np.vstack([r[1] for r in rows]) if gradient else np.zeros((len(rows), n))
        Gs = np.vstack([r[4] for r in rows]) if gradient and peak else np.zeros((len(rows), n))
        bad = ~(np.isfinite(v) & np.all(np.isfinite(G), axis=1))
        v[bad], G[bad] = 1e3, 0.0
        if not (np.all(np.isfinite(sp)) and np.all(np.isfinite(Gs))):
            sp, Gs = np.full_like(sp, 1e9), np.zeros_like(Gs)
        i = int(np.argmax(sp))
        return v, G, float(sp[i]), (Gs[i] if gradient and peak else None)

    def objective(self, theta, gradient: bool = True, peak: bool = True):
        """``(J, dJ, speak, dspeak)``: the robust aggregate over the set (:meth:`parts`)."""
        v, G, sp, dsp = self.parts(theta, gradient, peak)
        J, dJ = aggregate(v, G, self.how, self.temperature, self.alpha)
        return J, dJ, sp, dsp

    # ---------------------------------------------------------------- simulation
    def simulate(self, member, gains: Gains, filter_tau: float, n_steps: int | None = None):
        """A :class:`SimResult` of ``gains`` with ``filter_tau`` on ``member`` (``check=False``)."""
        lp = self.loop(member)
        N = self.n_steps(member) if n_steps is None else n_steps
        return lp.run(backend=self.setup.backend, gains=gains, wall=wall_of(member), n_steps=N, check=False,
                      scales=self._scales(member),
                      params_plant=member.plant_params(nominal=self.params), noise_std=member.noise_std,
                      seed=member.draw or 0,
                      filter_tau=filter_tau)

    def saturated(self, member, res) -> tuple[float, int | None]:
        """``(fraction, first)``: the share of samples after :data:`SATURATION_GRACE_S` with a joint at
        its limit, and the first such sample (None without limits or saturation). An unstable loop
        with saturation does not blow up, it chatters between the limits: this is its divergence."""
        lim = self.setup.limits
        if lim is None:
            return 0.0, None
        k0 = int(round(SATURATION_GRACE_S / member.dt))
        at = np.any(np.abs(res.data["tau"][k0:]) >= lim.tau_lim * (1 - 1e-12), axis=1)
        return (float(at.mean()) if at.size else 0.0), (k0 + int(np.argmax(at)) if at.any() else None)

    def _failure(self, member, res, chatter: bool = True) -> str:
        k = res.provenance["diverged_at"]
        if k is not None:
            return f"diverged on {member.name} at t = {k * member.dt:.3f} s"
        frac, first = self.saturated(member, res)
        if frac > SATURATION_REFUSE:
            return (f"saturated on {member.name}: a joint at its torque limit on {100 * frac:.0f} % of the samples "
                    f"after {SATURATION_GRACE_S:g} s (from t = {first * member.dt:.3f} s; a limit cycle)")
        c = loaded_contact_chatter(res) if chatter else None
        if c is not None and c >= CHATTER_TOL:
            # the embedded study's stability criterion: a force loop that chatters in loaded contact is at
            # its limit even though nothing diverges (and a chattering run can score a *lower* objective)
            return (f"chatters on {member.name}: loaded-contact force chatter {c:.3g} N rms >= {CHATTER_TOL:g} "
                    "(casmm.theory.sampled_data.CHATTER_TOL)")
        return ""

    def chatter_refusal(self, gains: Gains, filter_tau: float) -> str:
        """The first compliant-wall member on which ``gains`` chatter (:meth:`_failure`'s message), else
        "": the check the descent's line search makes before it accepts a step (one simulation of
        each compliant member; rigid walls do not chatter at these gains)."""
        for m in self.scenarios:
            if m.contact != "scheduled":
                why = self._failure(m, self.simulate(m, gains, filter_tau))
                if why.startswith("chatters"):
                    return why
        return ""

    def evaluate(self, gains: Gains, filter_tau: float, margin: bool = True, scenarios=None) -> dict:
        """Simulate every member (or ``scenarios``): metrics, saturation, divergence, the x2 K_lambda check.

        ``refused`` names the first failure, else "": divergence, or a joint at its limit on more than
        :data:`SATURATION_REFUSE` of the samples after the initial transient (the saturated loop's
        divergence), or loaded-contact force chatter of :data:`~casmm.theory.sampled_data.CHATTER_TOL`
        or more (the embedded study's stability criterion), with the gains; or, with ``margin``,
        divergence or a limit cycle with ``2 K_lambda``.
        """
        out = {"per_scenario": {}, "refused": ""}
        members = list(scenarios or self.scenarios)
        for m in members:
            res = self.simulate(m, gains, filter_tau)
            k = res.provenance["diverged_at"]
            why = self._failure(m, res)
            row = {"diverged_at": k, "saturated": self.saturated(m, res)[0] if k is None else None}
            if why and not out["refused"]:
                out["refused"] = why
            if k is None:
                met = res.metrics()
                row.update({key: met[key] for key in ("rmse_x", "rmse_y", "rmse_z", "rmse_f", "tec", "peak_tau")})
                row["tv"] = met["tv_tauL"] + met["tv_tauR"] + met["tv_tau1"] + met["tv_tau2"]
                row["tv_tau"] = [met["tv_tauL"], met["tv_tauR"], met["tv_tau1"], met["tv_tau2"]]
            if margin and not why:
                g2 = replace(gains, K_lambda=(2 * gains.K_lambda[0],))
                # the margin asks for no divergence or limit cycle at 2 K_lambda, not for chatter-free contact
                why2 = self._failure(m, self.simulate(m, g2, filter_tau), chatter=False)
                row["margin_x2_ok"] = not why2
                if why2 and not out["refused"]:
                    out["refused"] = f"K_lambda gain margin < 2: with 2 K_lambda, {why2}"
            out["per_scenario"][m.name] = row
        if not out["refused"]:
            per = list(out["per_scenario"].values())
            out["saturated"] = float(np.max([r["saturated"] for r in per]))
            for key in ("rmse_x", "rmse_y", "rmse_z", "rmse_f", "tv", "tec"):
                out[key] = float(np.mean([r[key] for r in per]))
                out[f"worst_{key}"] = float(np.max([r[key] for r in per]))
            out["peak_tau"] = float(np.max([r["peak_tau"] for r in per]))
        return out

    def robust_value(self, gains: Gains, filter_tau: float) -> dict:
        """The objective (value only) of ``gains, tau_f`` on this set: aggregate and per scenario."""
        rows = self.per_scenario(theta_of(gains, filter_tau), gradient=False)
        v = np.array([r[0] for r in rows])
        J = aggregate(v, np.zeros((v.size, 1)), self.how, self.temperature, self.alpha)[0] if np.all(np.isfinite(v)) \
            else math.inf
        return {"J": J, "per_scenario": {m.name: r[0] for m, r in zip(self.scenarios, rows)}}

    def describe(self) -> dict:
        """The problem's settings (a result's provenance)."""
        st = self.setup
        out = {"scenarios": self.scenarios.to_dict(), "limits": st.limits.to_dict() if st.limits else None,
               "n_steps": st.n_steps, "weights": dict(st.weights), "backend": st.backend,
               "rmse_target": st.rmse_target, "rmse_penalty": st.rmse_penalty,
               "aggregate": self.how, "temperature": self.temperature, "alpha": self.alpha,
               "reference": {"gains": self.reference[0].to_dict(), "filter_tau": self.reference[1]}}
        if self.params is not None:   # (None: the paper robot's record, unchanged)
            out["params"] = self.params.to_dict()
        if self.base is not None:     # a design's task (None: the members' paper scenarios, unchanged)
            out["base_scenario"] = self.base.to_dict()
            out["condition_scales"] = [list(c) for c in self.condition_scales or ()]
        return jsonable(out)


# ====================================================================== the searches
def _box(th0, span):
    lo, hi = _bounds_vector()
    if span is not None:
        lo, hi = np.maximum(lo, th0 - math.log(span)), np.minimum(hi, th0 + math.log(span))
    return lo, np.maximum(hi, lo)


def _start(x0, filter_tau0, span):
    """``(x0, tau_f0, theta_start, lo, hi)``: the start (default the hand gains and filter) clipped
    into the search box ``[x0 / span, x0 * span]`` within :data:`SAMPLED_BOUNDS`."""
    x0 = x0 or HAND_GAINS
    tf0 = HAND_FILTER_TAU if filter_tau0 is None else float(filter_tau0)
    th0 = theta_of(x0, tf0)
    lo, hi = _box(th0, span)
    return x0, tf0, np.clip(th0, lo, hi), lo, hi


def _descent(problem, parts, value, th_start, J0, lo, hi, max_iter, budget, callback, chatter: bool = True):
    """Normalised steepest descent on the robust value with a backtracking line search on the value.

    Direction: minus the aggregate's gradient over the scenarios whose exact gradient is
    informative, scaled to an infinity norm of 1 (the step is then the largest log-gain change). A
    scenario whose gradient norm exceeds :data:`ROUGH_GRADIENT_FACTOR` times the set's median is
    *rough*: its objective varies at every scale (the 1e7 N/m wall: central differences of -0.4 to
    126 at h = 0.1 to 1e-5 against an exact 489), so its exact derivative describes it only below any
    useful step; it enters by its value, through the line search, not by its gradient. Step: from
    the last accepted one doubled (at most :data:`DESCENT_MAX_STEP`), halved until the robust value
    decreases without chatter on a compliant wall (:meth:`SampledProblem.chatter_refusal`, with
    ``chatter``), down to :data:`DESCENT_MIN_STEP`; if that fails, once more along the full gradient;
    then stop (tried and not kept: the informative scenarios' mean gradient as a third direction —
    on ``ship-train`` no step along it decreases the value either where the search stops). Every accepted iterate goes through ``callback`` (history, candidates, the budget).
    Returns ``(x_end, message, provenance extras)``.
    """
    x, F, step = th_start.copy(), J0, DESCENT_STEP0
    rough_seen, n_values, message = set(), 0, f"{max_iter} iterations"
    names = [m.name for m in problem.scenarios]
    for _ in range(max_iter):
        v, G, _, _ = parts(x)
        norms = np.linalg.norm(G, axis=1)
        rough = norms > ROUGH_GRADIENT_FACTOR * max(float(np.median(norms)), 1e-300)
        rough_seen.update(names[i] for i in np.flatnonzero(rough))
        G_inf = G.copy()
        G_inf[rough] = 0.0
        dirs = [aggregate(v, G_inf, problem.how, problem.temperature, problem.alpha)[1]]
        if rough.any():
            dirs.append(aggregate(v, G, problem.how, problem.temperature, problem.alpha)[1])
        accepted = False
        for g in dirs:
            if not np.any(g):
                continue
            d, s = -g / np.abs(g).max(), step
            while s >= DESCENT_MIN_STEP and not budget.spent():
                xn = np.clip(x + s * d, lo, hi)
                Fn = value(xn)
                n_values += 1
                # a lower value that chatters on a compliant wall is not progress (the metrics do not
                # see chatter, so the value alone walks into it): shorten the step as for an increase
                if Fn < F and not (chatter and problem.chatter_refusal(*design_of(xn))):
                    x, F, step, accepted = xn, Fn, min(2.0 * s, DESCENT_MAX_STEP), True
                    break
                s /= 2.0
            if accepted:
                break
        if not accepted:
            message = ("wall-time limit" if budget.spent() else
                       f"no decrease along the informative or the full gradient at steps >= {DESCENT_MIN_STEP:g}")
            break
        callback(x)
    return x, message, {"rough_scenarios": sorted(rough_seen), "line_search_values": n_values,
                        "rough_gradient_factor": ROUGH_GRADIENT_FACTOR, "step0": DESCENT_STEP0}


def _accept_best(problem, candidates, margin, say, limit=6):
    """The best candidate ``(J, x)`` that passes :meth:`SampledProblem.evaluate` (tried best first,
    at most ``limit``): ``(J, x, evaluation, refused list)``, or None when none passes."""
    refused = []
    for J, x in sorted(candidates, key=lambda c: c[0])[:limit]:
        ev = problem.evaluate(*design_of(x), margin=margin)
        if not ev["refused"]:
            return J, x, ev, refused
        refused.append({"J": J, "reason": ev["refused"]})
        say(f"  candidate J = {J:.4f} refused: {ev['refused'][:90]}")
    return None


def tune_sampled(problem: SampledProblem, x0: Gains | None = None, filter_tau0: float | None = None,
                 time_limit: float = 120.0, max_iter: int = 30, baseline: bool = True, seed: int = 0,
                 span: float | None = 30.0, max_peak_ratio: float | None = None, margin: bool = True,
                 method: str = "descent", progress=None) -> dict:
    """Exact-gradient search on the robust sampled objective, and Nelder-Mead at equal wall time.

    ``method="descent"`` (default, :func:`_descent`): normalised steepest descent with a
    backtracking line search on the robust value, the gradients of *rough* scenarios (norm > 20x
    the set's median) left out of the direction — they enter by value. On ``ship-train`` it reaches
    5.770 in 27 s where Nelder-Mead at the same time reaches 5.852 (5.771 after 300 evaluations,
    123 s) and L-BFGS-B stalls at 5.95 after 83 s (docs/control.md, "Rough scenarios").
    ``method="lbfgsb"``: L-BFGS-B on the aggregate (log-sum-exp smooth max by default)
    with its exact gradient; its Wolfe line search makes every iterate an improvement, which the
    kinks of the simulated loop (saturation, the worst scenario changing) otherwise defeat.
    ``method="slsqp"``: SLSQP, the worst case in epigraph form (``min t`` s.t. ``J_s <= t``, exact
    constraint gradients) for ``aggregate="lse"``, else the aggregate directly; with
    ``max_peak_ratio`` the smooth peak commanded-torque ratio is an SLSQP constraint (L-BFGS-B
    cannot take constraints, so ``max_peak_ratio`` implies SLSQP).

    Starts from ``x0, filter_tau0`` (default the hand gains and 20 ms). After the search the
    iterates are tried best first: the answer is the best one that passes
    :meth:`SampledProblem.evaluate` on every training scenario (no divergence, no limit cycle, and
    with ``margin`` the x2 K_lambda check), else the start. ``span`` confines the search to
    ``[x0 / span, x0 * span]`` within :data:`SAMPLED_BOUNDS`.

    Returns
    -------
    dict
        ``{"gradient": TuneResult, "baseline": TuneResult}`` (baseline only with ``baseline``); each
        result's ``provenance["filter_tau"]`` is the tuned ``tau_f``.
    """
    if span is not None and not span > 1:
        raise ConfigError(f"span: expected a factor > 1 or None, got {span!r}")
    if method not in SAMPLED_METHODS:
        raise ConfigError(f"method: expected one of {list(SAMPLED_METHODS)}, got {method!r}")
    if max_peak_ratio is not None:
        method = "slsqp"
    say = progress_reporter(logger, progress)
    x0, tf0, th_start, lo, hi = _start(x0, filter_tau0, span)
    say(f"sampled objective: {len(problem.scenarios)} scenarios, backend {problem.setup.backend} "
        "(building and compiling the objective and its gradient)")
    tic = time.perf_counter()
    peak = max_peak_ratio is not None           # the peak ratio's gradient only for its constraint
    problem.per_scenario(th_start, gradient=True, peak=peak)      # build/compile before the clock starts
    problem.per_scenario(th_start, gradient=False)
    say(f"  ready in {time.perf_counter() - tic:.0f} s")
    cache = {}
    n = th_start.size
    epigraph = method == "slsqp" and problem.how == "lse"

    def parts(z):
        key = tuple(np.round(z[:n], 14))
        if key not in cache:
            cache[key] = problem.parts(np.asarray(z[:n], float), gradient=True, peak=peak)
        return cache[key]

    def obj(x):
        v, G, sp, dsp = parts(x)
        return aggregate(v, G, problem.how, problem.temperature, problem.alpha) + (sp, dsp)

    budget = TimeBudget(time_limit)
    J0 = obj(th_start)[0]
    hist = [{"t": 0.0, "J": J0}]
    candidates = [(J0, th_start.copy())]

    def callback(z, *_):
        x = np.array(z[:n], float)
        J, _, sp, _ = obj(x)
        hist.append({"t": budget.elapsed(), "J": J, "speak": sp})
        if max_peak_ratio is None or sp <= max_peak_ratio * (1 + 1e-6):
            candidates.append((J, x))
        say(f"  iter {len(hist) - 1}/{max_iter}: J = {J:.4f}, worst scenario {parts(x)[0].max():.4f} "
            f"(elapsed {budget.elapsed():.0f} s)")
        if budget.spent():
            raise StopIteration

    say(f"gradient search ({method}, exact gradients by the sampled loop's discrete adjoint"
        + (", worst case in epigraph form)" if epigraph else ")"))
    bounds = list(zip(lo, hi))
    extra = {}
    if method == "descent":
        def value(x):
            return aggregate(problem.parts(x, gradient=False)[0], np.zeros((len(problem.scenarios), 1)), problem.how,
                             problem.temperature, problem.alpha)[0]

        try:
            x_end, message, extra = _descent(problem, parts, value, th_start, J0, lo, hi, max_iter, budget, callback)
        except StopIteration:
            x_end, message = candidates[-1][1], "wall-time limit"
        res = type("Res", (), {"message": message})
    elif method == "lbfgsb":
        res = minimize(lambda x: obj(x)[0], th_start, jac=lambda x: obj(x)[1], method="L-BFGS-B", bounds=bounds,
                       callback=callback, options={"maxiter": max_iter})
        x_end = res.x
    else:
        # z = [theta, t] in epigraph form (objective t), else z = theta (objective the aggregate)
        cons = [{"type": "ineq", "fun": lambda z: max_peak_ratio - parts(z)[2],
                 "jac": lambda z: np.r_[-parts(z)[3], np.zeros(len(z) - n)]}] if max_peak_ratio is not None else []
        if epigraph:
            cons.append({"type": "ineq", "fun": lambda z: z[n] - parts(z)[0],
                         "jac": lambda z: np.hstack([-parts(z)[1], np.ones((parts(z)[1].shape[0], 1))])})
        f, df = ((lambda z: z[n]), (lambda z: np.r_[np.zeros(n), 1.0])) if epigraph else \
            ((lambda z: obj(z)[0]), (lambda z: obj(z)[1]))
        z0 = np.r_[th_start, parts(th_start)[0].max()] if epigraph else th_start
        res = minimize(f, z0, jac=df, method="SLSQP", bounds=bounds + [(None, None)] * epigraph, constraints=cons,
                       callback=callback, options={"maxiter": max_iter, "ftol": 1e-7})
        x_end = res.x[:n]
    if not budget.spent() and not any(np.allclose(x_end, c[1]) for c in candidates):
        try:
            callback(x_end)
        except StopIteration:
            pass
    wall_grad = budget.elapsed()
    say("checking the best iterates by simulation (divergence, limit cycles, 2 x K_lambda)")
    got = _accept_best(problem, candidates, margin, say)
    if got is None:
        J_best, x_best, rejected = J0, th_start, []
        ev = problem.evaluate(*design_of(th_start), margin=margin)
        status = f"refused: {ev['refused']}; no iterate passed, returning the start" if ev["refused"] else \
            "ok (no iterate passed the checks; the start)"
    else:
        J_best, x_best, ev, rejected = got
        status = "ok"
    g_best, tf_best = design_of(x_best)
    prov = {"method": method, "aggregate": problem.how, "x0": x0.to_dict(), "filter_tau0": tf0, "span": span,
            "filter_tau": tf_best, "rejected_iterates": rejected, "problem": problem.describe(),
            "max_peak_ratio": max_peak_ratio, "margin_x2": margin, "seed": seed,
            "normalised_by": "per-scenario metrics of the reference gains", "J_start": J0,
            "formulation": "epigraph (min t s.t. J_s <= t)" if epigraph else problem.how, **extra,
            "optimizer_message": str(res.message)}
    out = {"gradient": TuneResult(g_best, float(J_best), status, f"sampled robust ({method}, exact gradients)",
                                  wall_grad, metrics=ev, history=hist, provenance=prov)}
    if baseline:
        say(f"derivative-free baseline (Nelder-Mead) for the same {wall_grad:.0f} s")
        out["baseline"] = _nelder_mead(problem, th_start, lo, hi, wall_grad, seed, max_peak_ratio, margin, x0, tf0,
                                       say)
    return out


def tune_nelder_mead(problem: SampledProblem, x0: Gains | None = None, filter_tau0: float | None = None,
                     max_evaluations: int = 300, seed: int = 0, span: float | None = 30.0, margin: bool = True,
                     progress=None) -> TuneResult:
    """Nelder-Mead on the robust sampled objective with a fixed *evaluation* budget: deterministic.

    The same search as :func:`tune_sampled`'s baseline (seeded simplex of log-gain steps 0.3, the
    value-only compiled objective, the best points checked by :meth:`SampledProblem.evaluate`), but
    stopped after ``max_evaluations`` objective values instead of a wall time, so its result does
    not depend on the machine's speed and can be shipped (studies/shipped_gains.py ships the better
    of this and the gradient search on the training objective).
    """
    if not (isinstance(max_evaluations, int) and max_evaluations >= 2):
        raise ConfigError(f"max_evaluations: expected an integer >= 2, got {max_evaluations!r}")
    if span is not None and not span > 1:
        raise ConfigError(f"span: expected a factor > 1 or None, got {span!r}")
    say = progress_reporter(logger, progress)
    x0, tf0, th_start, lo, hi = _start(x0, filter_tau0, span)
    problem.per_scenario(th_start, gradient=False)
    say(f"derivative-free search (Nelder-Mead, {max_evaluations} evaluations)")
    return _nelder_mead(problem, th_start, lo, hi, math.inf, seed, None, margin, x0, tf0, say,
                        max_evaluations=max_evaluations)


def _nelder_mead(problem, th_start, lo, hi, wall_limit, seed, max_peak_ratio, margin, x0, tf0, say,
                 max_evaluations: int = 100000):
    """Nelder-Mead on the same robust objective's value (penalised peak ratio), seeded simplex,
    stopped once ``wall_limit`` seconds are spent or after ``max_evaluations`` values; its best
    points are then checked as the gradient search's are (:func:`_accept_best`)."""
    budget = TimeBudget(wall_limit)
    hist, best = [], {"J": math.inf}
    candidates = []

    def f(x):
        xc = np.clip(np.asarray(x, float), lo, hi)
        J, _, sp, _ = problem.objective(xc, gradient=False)
        if max_peak_ratio is not None:
            J += 100.0 * max(0.0, sp / max_peak_ratio - 1.0)
        hist.append({"t": budget.elapsed(), "J": J})
        if J < best["J"]:
            best["J"] = J
            candidates.append((J, xc))
        return J

    def stop(x):
        if budget.spent():
            raise StopIteration

    rng = np.random.default_rng(seed)
    simplex = np.vstack([th_start] + [np.clip(th_start + 0.3 * rng.standard_normal(th_start.size), lo, hi)
                                      for _ in range(th_start.size)])
    minimize(f, th_start, method="Nelder-Mead", bounds=list(zip(lo, hi)), callback=stop,
             options={"initial_simplex": simplex, "maxfev": max_evaluations, "xatol": 1e-4, "fatol": 1e-7})
    got = _accept_best(problem, candidates, margin, say)
    if got is None:
        J, x, ev, status = f(th_start), th_start, problem.evaluate(*design_of(th_start), margin=margin), \
            "ok (no point passed the checks; the start)"
        rejected = []
    else:
        J, x, ev, rejected = got
        status = "ok"
    g, tf = design_of(x)
    return TuneResult(g, float(J), status, "sampled robust (Nelder-Mead, derivative-free)", budget.elapsed(),
                      metrics=ev, history=hist,
                      provenance={"method": "nelder-mead", "seed": seed, "wall_limit_s": wall_limit, "filter_tau": tf,
                                  "max_evaluations": max_evaluations,
                                  "x0": x0.to_dict(), "filter_tau0": tf0, "n_evaluations": len(hist),
                                  "rejected_iterates": rejected})
