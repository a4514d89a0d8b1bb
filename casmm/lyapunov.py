"""The numbers Theorem 1 is made of, and a check of the theory against simulation.

The paper's Lyapunov argument (Section 3, eqs. (15)-(38); derivation in
docs/theory.md) works with the error state

    z = [e0; e1; r] in R^9,   e0' = u_d - u,  e1 = e0' + a1 e0,  r = e1' + a2 e1,
    V = 1/2 e0'e0 + 1/2 e1'e1 + 1/2 r' M_ST r                                   (30)

and the open-loop r-dynamics (18), which casmm writes (free motion, exact)

    M_ST r' = Ntil + N_d - B_ST tau - (A_a T)' lambda_h - e1 - 1/2 M_ST' r,
    Ntil = M_ST (u_d'' + (a1+a2) e0'' + a1 a2 e0') + C_ST u' + N_ST + d_ST
           + e1 + 1/2 M_ST' r - N_d(t, q),
    N_d(t, q) = M_ST u_d'' + [C_ST u' + N_ST](q, nu_d) + d_ST,   nu_d = J^+ T u_d',

every term evaluated with the *plant's* parameters ``p_true(t)`` and
disturbance ``d_ext(t)`` of the scenario, at the actual configuration ``q``.
``Ntil(t, z=0, q) = 0`` for every ``q``. ``M_ST`` depends on the full
configuration, not on ``u`` alone: given ``(t, z)`` the tip position
``u = u_d(t) - e0'`` fixes three of the five coordinates (x, y, theta_2 on
the paper's robot); the platform heading and the first joint are an internal
state that V does not see. Every supremum below is therefore over

    t in [0, T3],  ||z|| <= s,  q in Q(t) = {q : u(q) = u_d(t) - e0'(z),
                                             |q_j - q_ref,j(t)| <= delta_j (angles)}

with ``q_ref`` a simulated run (:class:`ConfigurationRegion`). The tube is an
assumption taken from simulation, not implied by V.

Every constant is an :class:`Estimate` that records how it was obtained:
``"rigorous"`` (a closed-form or interval bound), ``"sampled"`` (a max over
samples: a *lower* estimate of a supremum) or ``"optimized"`` (multi-start
NLP maximisation with IPOPT and exact CasADi derivatives: a better, still
lower, estimate).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from casmm.control.robust import RobustController, robust_error_signals
from casmm.model import model_functions, reduced_functions
from casmm.params import PARAM_NAMES, RobotParams
from casmm.control.gains import Gains
from casmm.scenario import DESIRED_OUTPUTS, Disturbance, Scenario, trajectory_function

__all__ = ["Estimate", "ErrorModel", "ConfigurationRegion", "BoundCurves", "TrajectoryCheck", "error_model",
           "closed_loop", "reference_run", "initial_z", "u_error_gain", "bound_curves", "bound_curves_sampled",
           "bound_curves_optimized", "default_s_grid", "sigma", "condition29", "k_required_29", "domain_SD",
           "ultimate_bounds", "trajectory_check", "cross_term_along", "ErrorSystem", "METHODS", "CURVE_NAMES"]

#: How a constant was obtained.
METHODS = ("rigorous", "sampled", "optimized")

N_Z, N_G = 9, 10

#: Default tube half-width (rad) around the reference configuration path, on
#: theta, theta_1, theta_2. 0.1 rad is ~3x the largest heading difference
#: between condition 1 and condition 2 runs of the paper's gains (measured
#: 0.03 rad), so the tube holds both disturbed runs.
DEFAULT_DELTA = 0.1

#: Smallest |cos theta_2| admitted in Q(t): J_jt loses rank at cos theta_2 = 0
#: (docs/model.md section 7), where M_ST is unbounded.
COS_THETA2_MIN = 0.05


@dataclass(frozen=True)
class Estimate:
    """A bound constant and how it was obtained.

    Attributes
    ----------
    value : float
    method : {"rigorous", "sampled", "optimized"}
        ``sampled`` and ``optimized`` suprema are lower estimates of the
        true supremum; ``rigorous`` values are guaranteed bounds.
    where : dict
        Where the extremum was attained (``t``, ``q``, ``z`` ...).
    info : dict
        Sample counts, solver statistics, wall time.
    """

    value: float
    method: str
    where: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"Estimate.method: expected one of {METHODS}, got {self.method!r}")

    def to_dict(self) -> dict:
        return {"value": float(self.value), "method": self.method, "where": _jsonable(self.where),
                "info": _jsonable(self.info)}


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else (None if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    return x


def e1dot_of(r, alpha2, e1):
    """``e1' = r - alpha2 e1``, eq. (17) read backwards."""
    return r - alpha2 * e1


# ====================================================================== symbolic error model
class ErrorModel:
    """CasADi Functions of the error dynamics for one scenario (trajectory, surface, disturbance shape).

    Gains ``g`` (order ``[k(3), alpha1(3), alpha2(3), K_lambda]``), nominal
    parameters ``p`` and disturbance scales ``(ext, unc)`` are runtime
    inputs, as in :class:`casmm.simulate.ClosedLoop`, so one model serves
    every gain set and both test conditions.

    Functions (all SX, built once per scenario trajectory/surface):

    ``parts(t, z, q, g, p, scales) -> (Ntil, N_d, M, Mdot, u_target, udot, nu)``
        the quantities of (18)-(19) at ``(t, z, q)``; ``u_target = u_d - e0'``
        is where the fiber constraint ``u(q) = u_target`` puts the tip.
    ``fiber(q, t, z, g, p) -> (res, jac)``
        ``u(q) - u_target`` and its Jacobian in ``q``.
    ``z_of_state(t, q, nu, e0, g, p) -> z``
        the error state from a measured state, through
        :func:`casmm.control.robust_error_signals` (the one definition).
    ``V(t, z, q, p, scales)`` the Lyapunov function (30) with the plant's M_ST.
    ``vdot(t, z, q, g, p, scales) -> (Vdot_free, terms)``: the exact V' of the
        free-motion dynamics, ``-e0'a1e0 - e1'a2e1 + e0'e1 - r'kr + r'Ntil + r'N_d``.
    ``lin(t, q, g, p, scales) -> L``: ``dNtil/dz`` at ``z = 0`` (3 x 9).
    """

    def __init__(self, scenario: Scenario):
        if not isinstance(scenario, Scenario):
            raise ValueError(f"scenario: expected a casmm Scenario, got {type(scenario).__name__}")
        self.scenario = scenario
        self.surface = scenario.surface
        self._build()

    def _build(self):
        sc = self.scenario
        mf, red = model_functions(), reduced_functions(sc.surface)
        traj = trajectory_function(sc.trajectory, sc.surface)
        t = ca.SX.sym("t")
        z = ca.SX.sym("z", N_Z)
        q = ca.SX.sym("q", 5)
        g = ca.SX.sym("g", N_G)
        p = ca.SX.sym("p", len(PARAM_NAMES))
        scales = ca.SX.sym("scales", 2)
        ref = dict(zip(DESIRED_OUTPUTS, traj(t)))
        k, a1, a2, _ = RobustController.split_gains(g)
        e0, e1, r = z[0:3], z[3:6], z[6:9]
        # invert (16)-(17): z -> (e0', e0'') -> (u, u')
        e0d = e1 - a1 * e0
        e0dd = e1dot_of(r, a2, e1) - a1 * e0d
        u_target = ref["u_d"] - e0d
        udot = ref["udot_d"] - e0dd
        # the plant: p_true(t), d_ext(t), exactly as casmm.simulate composes them
        base = Disturbance(1.0, 1.0)
        pt = p + scales[1] * (base.true_params(t, p) - p)
        d = scales[0] * base.d_ext(t)
        Jp, T = mf.J_jt_pinv(q, pt), red.T(q, pt)
        nu = Jp @ T @ udot                       # the task plant's (self-motion free) joint velocity
        nu_d = Jp @ T @ ref["udot_d"]
        M = red.M_ST(q, pt)
        qdot = mf.S(q, pt) @ nu
        tq = ca.vertcat(q, t)
        Mdot = ca.reshape(ca.jtimes(ca.vec(M), tq, ca.vertcat(qdot, 1)), 3, 3)   # d/dt M_ST(q(t), p_true(t))
        dST = red.d_ST(q, d, pt)
        N_d = M @ ref["uddot_d"] + red.C_ST_udot(q, nu_d, pt) + red.N_ST(q, nu_d, pt) + dST
        Ntil = (M @ (ref["uddot_d"] + (a1 + a2) * e0dd + a1 * a2 * e0d) + red.C_ST_udot(q, nu, pt)
                + red.N_ST(q, nu, pt) + dST + e1 + 0.5 * Mdot @ r - N_d)
        ins = [t, z, q, g, p, scales]
        names = ["t", "z", "q", "g", "p", "scales"]
        self.parts = ca.Function("lyap_parts", ins, [Ntil, N_d, M, Mdot, u_target, udot, nu], names,
                                 ["Ntil", "N_d", "M", "Mdot", "u_target", "udot", "nu"], {"cse": True})
        self.ntil = ca.Function("lyap_ntil", ins, [Ntil], names, ["Ntil"], {"cse": True})
        res = red.u(q, p) - u_target
        self.fiber = ca.Function("lyap_fiber", [q, t, z, g, p], [res, ca.jacobian(res, q)],
                                 ["q", "t", "z", "g", "p"], ["res", "jac"], {"cse": True})
        self.V = ca.Function("lyap_V", [t, z, q, p, scales],
                             [0.5 * ca.dot(e0, e0) + 0.5 * ca.dot(e1, e1) + 0.5 * ca.dot(r, M @ r)],
                             ["t", "z", "q", "p", "scales"], ["V"], {"cse": True})
        vdot = (-ca.dot(e0, a1 * e0) - ca.dot(e1, a2 * e1) + ca.dot(e0, e1) - ca.dot(r, k * r)
                + ca.dot(r, Ntil) + ca.dot(r, N_d))
        self.vdot = ca.Function("lyap_vdot", ins, [vdot, ca.norm_2(Ntil), ca.norm_2(N_d)], names,
                                ["Vdot", "norm_Ntil", "norm_N_d"], {"cse": True})
        # closed-loop z-dynamics of free motion (lambda = 0): (16), (17) and (26) solved for r'
        #   M r' = Ntil + N_d - k r - e1 - 1/2 M' r   (tau = B^+ k r, B B^+ = I)
        rdot = ca.solve(M, Ntil + N_d - k * r - e1 - 0.5 * Mdot @ r)
        zdot = ca.vertcat(e0d, e1dot_of(r, a2, e1), rdot)
        z0 = ca.DM.zeros(N_Z)
        A = ca.substitute(ca.jacobian(zdot, z), z, z0)
        f0 = ca.substitute(zdot, z, z0)                      # = M^-1 N_d(t, q)
        fnl = zdot - f0 - A @ z                              # remainder at the same q
        self.zdot = ca.Function("lyap_zdot", ins, [zdot], names, ["zdot"], {"cse": True})
        # the integral action's equilibrium for frozen N_d: r* = k^-1 N_d, e1* = a1 e0*, e0* = (a1 a2)^-1 r*
        # (u_d - u = e1* - a1 e0* = 0 there); its rate along the motion needs N_d' = dN_d/dt (q(t), t)
        Nd_dot = ca.jtimes(N_d, tq, ca.vertcat(qdot, 1))
        self.eq = ca.Function("lyap_eq", ins, [N_d, Nd_dot, Ntil, Mdot, M], names,
                              ["N_d", "Nd_dot", "Ntil", "Mdot", "M"], {"cse": True})
        self.lin = ca.Function("lyap_lin", [t, q, g, p, scales],
                               [ca.substitute(ca.jacobian(Ntil, z), z, z0), A, f0, ca.substitute(M, z, z0)],
                               ["t", "q", "g", "p", "scales"], ["L", "A", "f0", "M"], {"cse": True})
        # measured state -> z through the controller's own definition
        nu_s, e0_s = ca.SX.sym("nu", 4), ca.SX.sym("e0", 3)
        err = robust_error_signals(red.u(q, p), red.udot(q, nu_s, p), e0_s, ref, a1, a2)
        self.z_of_state = ca.Function("lyap_z", [t, q, nu_s, e0_s, g, p],
                                      [ca.vertcat(e0_s, err["e1"], err["r"])],
                                      ["t", "q", "nu", "e0", "g", "p"], ["z"], {"cse": True})
        zz = ca.dot(z, z)
        v = ca.SX.sym("v", 3)
        self._objectives = {"rho": ca.dot(Ntil, Ntil) / zz, "rho_nl": ca.dot(fnl, fnl) / zz,
                            "Nd": ca.dot(N_d, N_d), "w": ca.dot(f0, f0), "m_hi": ca.dot(v, M @ v),
                            "m_lo": -ca.dot(v, M @ v)}
        self._sym = dict(t=t, z=z, q=q, g=g, p=p, scales=scales, res=res, v=v)
        self.traj = traj

    # ------------------------------------------------------------------ numeric helpers
    def reference(self, t) -> dict:
        """Desired trajectory at times ``t`` (array) as numpy arrays keyed by :data:`DESIRED_OUTPUTS`."""
        t = np.atleast_1d(np.asarray(t, float))
        out = self.traj.map(t.size)(t[None, :])
        return {k: np.asarray(v).T.squeeze() for k, v in zip(DESIRED_OUTPUTS, out)}

    def project_to_fiber(self, q, t, z, g, p, iters: int = 8, free=(0, 1, 4)) -> tuple[np.ndarray, np.ndarray]:
        """Newton on ``u(q) = u_d(t) - e0'(z)`` moving only the coordinates ``free``.

        Vectorised over columns: ``q`` (5, N), ``t`` (N,), ``z`` (9, N). On the
        paper's robot the tip position fixes ``x, y`` (platform position) and
        ``theta_2`` (``z_e`` depends on it alone) for a given heading and
        first joint, so ``free = (x, y, theta_2)`` parameterises the fiber
        by ``(theta, theta_1)``. Returns ``(q, residual norm)``.
        """
        q = np.array(q, float, copy=True)
        n = q.shape[1]
        F = self.fiber.map(n)
        gg = g[:, None] if np.ndim(g) == 1 else g
        pp = p[:, None] if np.ndim(p) == 1 else p
        free = list(free)
        for _ in range(iters):
            res, jac = F(q, t[None, :], z, gg, pp)
            J = np.asarray(jac).reshape(3, n, 5).transpose(1, 0, 2)[:, :, free]   # (n, 3, 3)
            step = np.linalg.solve(J, np.asarray(res).T[:, :, None])[:, :, 0]
            q[free, :] -= step.T
        res = np.asarray(F(q, t[None, :], z, gg, pp)[0])
        return q, np.linalg.norm(res, axis=0)


    # ------------------------------------------------------------------ NLP
    @functools.lru_cache(maxsize=None)
    def nlp_solver(self, objective: str):
        """IPOPT maximiser of one :data:`CURVE_NAMES` quantity over the admissible set.

        Decision variables ``w = [z (9), q (5), t]`` (plus ``v (3)`` for the
        inertia bounds); parameters ``[s, g (10), p (25), scales (2)]``;
        constraints ``u(q) = u_d(t) - e0'(z)`` (3), ``||z||^2 / s^2 in
        [1e-6, 1]``, ``cos theta_2`` (bounded below by the caller), the tube
        ``|theta_j - theta_j,ref(t)| <= delta`` with the reference path
        linearised about the start time (parameters ``slope (2)``: rows
        ``theta_j - slope_j t``) and, for the inertia bounds, ``||v||^2 = 1``. Exact gradients and Hessians come from
        CasADi's AD of the same expressions the sampler evaluates.
        """
        if objective not in self._objectives:
            raise ValueError(f"objective: expected one of {sorted(self._objectives)}, got {objective!r}")
        s = self._sym
        sv = ca.SX.sym("s")
        w = [s["z"], s["q"], s["t"]]
        slope = ca.SX.sym("slope", 2)
        cons = [s["res"], ca.dot(s["z"], s["z"]) / sv ** 2, ca.cos(s["q"][4]), s["q"][2:4] - slope * s["t"]]
        if objective in ("m_lo", "m_hi"):
            w.append(s["v"])
            cons.append(ca.dot(s["v"], s["v"]))
        nlp = {"x": ca.vertcat(*w), "p": ca.vertcat(sv, s["g"], s["p"], s["scales"], slope),
               "f": -self._objectives[objective], "g": ca.vertcat(*cons)}
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.max_iter": 200, "ipopt.tol": 1e-9,
                "ipopt.sb": "yes", "error_on_fail": False, "ipopt.bound_relax_factor": 0.0}
        return ca.nlpsol(f"lyap_max_{objective}", "ipopt", nlp, opts)


@functools.lru_cache(maxsize=8)
def _error_model(trajectory, surface) -> ErrorModel:
    return ErrorModel(Scenario(name="lyapunov", trajectory=trajectory, disturbance=Disturbance.none(),
                               surface=surface))


def error_model(scenario: Scenario) -> ErrorModel:
    """The :class:`ErrorModel` of ``scenario``'s trajectory and surface (cached; scales are runtime inputs)."""
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario: expected a casmm Scenario, got {type(scenario).__name__}")
    return _error_model(scenario.trajectory, scenario.surface)


# ====================================================================== the admissible configurations
@dataclass(frozen=True, eq=False)
class ConfigurationRegion:
    """Admissible configurations Q(t) of every supremum (see module docstring).

    The tip position fixes ``x, y, theta_2`` for given ``(theta, theta_1)``
    (the fiber of ``u``); the *internal* coordinates ``theta, theta_1`` —
    the platform heading and the first joint, which V does not see — are
    confined to a tube of half-width ``delta`` around ``q_ref(t)``, a
    simulated configuration path. ``theta_2`` follows from the tip height; it
    must lie in the range the task visits, ``[min theta_2,ref - margin,
    max theta_2,ref + margin]`` (``margin = theta2_margin``, default ``delta``),
    and satisfy ``cos theta_2 >= cos_min`` (regular, on the task's branch).
    A tip position with no admissible configuration is not a state of the
    robot in Q: the suprema skip it and report the fraction they kept
    (``coverage``).

    Attributes
    ----------
    t, q : ndarray
        Reference times (N,) and configurations (N, 5).
    delta : float
        Tube half-width on theta and theta_1 (rad).
    cos_min : float
    theta2_margin : float or None
        Margin of the theta_2 range (rad); None means ``delta``; ``inf`` keeps
        only ``cos theta_2 >= cos_min``.
    source : str
        Provenance of ``q_ref`` (scenario, gains).
    """

    t: np.ndarray
    q: np.ndarray
    delta: float = DEFAULT_DELTA
    cos_min: float = COS_THETA2_MIN
    source: str = ""
    theta2_margin: float | None = None
    theta2_extra: tuple | None = None

    @property
    def theta2_range(self) -> tuple[float, float]:
        m = self.delta if self.theta2_margin is None else self.theta2_margin
        lim = math.acos(self.cos_min)
        lo, hi = float(self.q[:, 4].min()), float(self.q[:, 4].max())
        if self.theta2_extra is not None:
            lo, hi = min(lo, self.theta2_extra[0]), max(hi, self.theta2_extra[1])
        return max(-lim, lo - m), min(lim, hi + m)

    INTERNAL = (2, 3)

    def __post_init__(self):
        if not (np.ndim(self.t) == 1 and np.shape(self.q) == (len(self.t), 5)):
            raise ValueError("ConfigurationRegion: expected t (N,) and q (N, 5)")
        if not (self.delta >= 0 and 0 < self.cos_min < 1):
            raise ValueError("ConfigurationRegion: need delta >= 0 and 0 < cos_min < 1")

    @classmethod
    def from_result(cls, result, delta: float = DEFAULT_DELTA, cos_min: float = COS_THETA2_MIN, source=None,
                    theta2_margin: float | None = None, scenario: Scenario | None = None):
        """The tube around a :class:`~casmm.simulate.SimResult`'s configuration path.

        With ``scenario``, the theta_2 range also covers the desired configurations (the
        fibers of ``u_d(t)`` at the reference internal coordinates), so that ``z = 0`` is
        admissible at every t: the region the *task* visits, not only the run.
        """
        prov = result.provenance
        src = source or f"simulated run: scenario {prov.get('scenario')}, gains {prov.get('gains')}"
        t, q = np.asarray(result.t, float), np.asarray(result.q, float)
        extra = np.zeros((0, 5))
        if scenario is not None:
            em = error_model(scenario)
            tt = t[::10]
            gains = Gains.from_dict(prov["gains"]) if "gains" in prov else Gains.paper()
            g, p, _ = _gp(gains, None, scenario)
            qd, res = em.project_to_fiber(q[::10].T, tt, np.zeros((N_Z, tt.size)), g, p)
            extra = qd[:, res < 1e-9].T
        return cls(t=t, q=q, delta=float(delta), cos_min=float(cos_min), source=src, theta2_margin=theta2_margin,
                   theta2_extra=(float(extra[:, 4].min()), float(extra[:, 4].max())) if len(extra) else None)

    def center(self, t) -> np.ndarray:
        """``q_ref(t)`` by linear interpolation, (5, len(t))."""
        t = np.atleast_1d(t)
        return np.vstack([np.interp(t, self.t, self.q[:, j]) for j in range(5)])

    def sample(self, t, rng, corners: bool = False) -> np.ndarray:
        """Configurations with ``(theta, theta_1)`` uniform in the tube (or at its corners) at ``t``."""
        q = self.center(t)
        n = q.shape[1]
        if corners:
            off = rng.choice([-1.0, 1.0], size=(2, n)) * self.delta
        else:
            off = rng.uniform(-self.delta, self.delta, size=(2, n))
        q[list(self.INTERNAL), :] += off
        return q

    def inside(self, q, t, tol: float = 1e-9) -> np.ndarray:
        """Boolean mask: internal coordinates in the tube and ``cos theta_2 >= cos_min``."""
        c = self.center(t)
        idx = list(self.INTERNAL)
        ok = np.all(np.abs(q[idx, :] - c[idx, :]) <= self.delta + tol, axis=0)
        lo, hi = self.theta2_range
        return ok & (np.cos(q[4]) >= self.cos_min - tol) & (q[4] >= lo - tol) & (q[4] <= hi + tol)

    def bounds(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Box bounds on q at ``t`` for the NLP (x, y free; theta_2 in (-pi/2, pi/2))."""
        c = self.center([t])[:, 0]
        t2lo, t2hi = self.theta2_range
        lo = np.array([-np.inf, -np.inf, c[2] - self.delta, c[3] - self.delta, t2lo])
        hi = np.array([np.inf, np.inf, c[2] + self.delta, c[3] + self.delta, t2hi])
        return lo, hi

    def describe(self) -> dict:
        return {"definition": "Q(t) = {q : u(q) = u_d(t) - e0'(z); |theta - theta_ref(t)| <= delta, "
                              "|theta_1 - theta_1,ref(t)| <= delta; theta_2 in theta2_range, cos(theta_2) >= cos_min}",
                "delta": self.delta, "cos_min": self.cos_min, "source": self.source,
                "theta2_range": list(self.theta2_range),
                "theta_ref_range": [float(self.q[:, 2].min()), float(self.q[:, 2].max())],
                "theta2_ref_range": [float(self.q[:, 4].min()), float(self.q[:, 4].max())]}


@functools.lru_cache(maxsize=8)
def _closed_loop(scenario, options):
    from casmm.simulate import ClosedLoop

    return ClosedLoop(RobustController(), scenario, options)


def closed_loop(scenario: Scenario, options=None):
    """The cached :class:`casmm.simulate.ClosedLoop` of the robust controller on ``scenario``."""
    from casmm.simulate import SimOptions

    return _closed_loop(scenario, options or SimOptions())


def reference_run(gains: Gains, scenario: Scenario, options=None, backend: str = "vm"):
    """Simulate the robust controller with ``gains`` on ``scenario`` (the loop is built once and cached)."""
    return closed_loop(scenario, options).run(backend=backend, gains=gains)


def _gp(gains, params, scenario):
    if not isinstance(gains, Gains):
        raise ValueError(f"gains: expected a casmm Gains, got {type(gains).__name__}")
    g = RobustController().gain_vector(gains)
    p = (params or RobotParams.paper()).vector()
    dist = scenario.disturbance
    return g, p, np.array([dist.ext_scale, dist.unc_scale])


def initial_z(gains: Gains, scenario: Scenario, params: RobotParams | None = None) -> np.ndarray:
    """``z(t0)`` of the scenario's initial state (``e0(0) = 0``)."""
    em = error_model(scenario)
    g, p, _ = _gp(gains, params, scenario)
    init = scenario.initial
    return np.asarray(em.z_of_state(0.0, init.q0, np.asarray(init.nu0), np.zeros(3), g, p)).ravel()


def u_error_gain(gains: Gains) -> float:
    """``c_u = max_i sqrt(1 + alpha1_i^2)``: ``||u_d - u|| = ||e1 - a1 e0|| <= c_u ||z||`` (rigorous)."""
    return float(np.sqrt(1.0 + np.max(np.asarray(gains.alpha1)) ** 2))


# ====================================================================== sampled and optimized suprema
#: Quantities estimated on every ball ||z|| <= s (see :class:`BoundCurves`).
CURVE_NAMES = ("rho", "rho_nl", "Nd", "w", "m_lo", "m_hi")


@dataclass
class BoundCurves:
    """Suprema over the admissible set on a grid of radii ``s`` (monotone in ``s`` by construction).

    For each ``s[i]``, over ``t in [0, T3]``, ``||z|| <= s[i]``, ``q in Q(t)``:

    ============  ==========================================================
    ``rho``       sup ||Ntil|| / ||z||                                   (20)
    ``rho_nl``    sup ||f_nl|| / ||z||, remainder of the z-dynamics after
                  the exact linear part at the same q (linear-exact certificate)
    ``Nd``        sup ||N_d(t, q)||                                      (21)
    ``w``         sup ||M_ST^-1 N_d(t, q)|| (the z-dynamics' forcing)
    ``m_lo``      inf of the smallest eigenvalue of M_ST                (31)
    ``m_hi``      sup of the largest eigenvalue of M_ST                 (31)
    ``coverage``  fraction of sampled (t, z) with an admissible configuration
    ============  ==========================================================

    ``method`` is ``"sampled"`` or ``"optimized"`` (sampling refined by
    multi-start IPOPT); both are lower estimates of the suprema. Beyond the
    largest radius nothing is known: :meth:`at` returns inf (0 for lower
    bounds and coverage). ``points`` keeps admissible ``(t, q)`` samples per
    radius for the LTV grid of the linear-exact certificate.
    """

    s: np.ndarray
    values: dict
    coverage: np.ndarray
    method: str
    where: dict
    info: dict = field(default_factory=dict)
    lin_norm: float = float("nan")
    points: list = field(default_factory=list, repr=False)

    def _index(self, s) -> int | None:
        i = int(np.searchsorted(self.s, s * (1 - 1e-12)))
        return None if i >= len(self.s) else i

    def at(self, name: str, s: float) -> float:
        """``name`` on the smallest grid ball containing ``||z|| <= s`` (inf/0 beyond the grid)."""
        i = self._index(s)
        if name == "coverage":
            return 0.0 if i is None else float(self.coverage[i])
        if i is None:
            return 0.0 if name == "m_lo" else float("inf")
        return float(self.values[name][i])

    def rho(self, s: float) -> float:
        return self.at("rho", s)

    def rho_inverse(self, y: float) -> float:
        """``sup {s in grid : rho(s) <= y}`` (0 if even the smallest ball exceeds ``y``)."""
        ok = np.flatnonzero(self.values["rho"] <= y)
        return float(self.s[ok[-1]]) if ok.size else 0.0

    def lambdas(self, s: float) -> tuple[float, float]:
        """``lambda1 = min(1, m_lo)/2``, ``lambda2 = max(1, m_hi)/2`` of (31) on the ball of radius ``s``."""
        return 0.5 * min(1.0, self.at("m_lo", s)), 0.5 * max(1.0, self.at("m_hi", s))

    def estimate(self, name: str, s: float) -> Estimate:
        i = self._index(s)
        where = self.where.get(name, [{}] * len(self.s))[i] if i is not None else {}
        return Estimate(self.at(name, s), self.method, where, {"s": float(s), "coverage": self.at("coverage", s)})

    def to_dict(self) -> dict:
        return _jsonable({"s": self.s, **self.values, "coverage": self.coverage, "method": self.method,
                          "lin_norm": self.lin_norm, "info": self.info, "where": self.where})


def _sample_ball(rng, n, s_lo, s_hi):
    d = rng.standard_normal((N_Z, n))
    d /= np.linalg.norm(d, axis=0)
    return d * np.exp(rng.uniform(np.log(s_lo), np.log(s_hi), n))


def _evaluate(em, t, z, q, g, p, scales):
    """Per-sample values of every curve quantity (columns)."""
    n = t.size
    Ntil, N_d, M = (np.asarray(v) for v in em.parts.map(n)(t[None, :], z, q, g, p, scales)[:3])
    zd = np.asarray(em.zdot.map(n)(t[None, :], z, q, g, p, scales))
    _, A, f0, _ = (np.asarray(v) for v in em.lin.map(n)(t[None, :], q, g, p, scales))
    A = A.reshape(N_Z, n, N_Z).transpose(1, 0, 2)
    fnl = zd - f0 - np.einsum("nij,jn->in", A, z)
    Ms = M.reshape(3, n, 3).transpose(1, 0, 2)
    eig = np.linalg.eigvalsh(0.5 * (Ms + Ms.transpose(0, 2, 1)))
    nz = np.maximum(np.linalg.norm(z, axis=0), 1e-300)
    zero = np.linalg.norm(z, axis=0) == 0
    vals = {"rho": np.where(zero, 0.0, np.linalg.norm(Ntil, axis=0) / nz),
            "rho_nl": np.where(zero, 0.0, np.linalg.norm(fnl, axis=0) / nz),
            "Nd": np.linalg.norm(N_d, axis=0), "w": np.linalg.norm(f0, axis=0),
            "m_lo": eig[:, 0], "m_hi": eig[:, 2]}
    return vals


def _admissible(em, region, t, z, g, p, rng):
    q, res = em.project_to_fiber(region.sample(t, rng), t, z, g, p)
    ok = np.isfinite(q).all(axis=0) & (np.nan_to_num(res, nan=1.0) < 1e-9)
    ok &= region.inside(np.nan_to_num(q), t)
    return q, ok


def bound_curves_sampled(gains: Gains, scenario: Scenario, region: ConfigurationRegion, s_grid, n: int = 4000,
                         seed: int = 0, params: RobotParams | None = None, t_range=None) -> BoundCurves:
    """Dense sampling of every :class:`BoundCurves` quantity over the admissible set.

    ``n`` random ``(t, z, q)``: ``t`` uniform on ``[0, T3]`` (or ``t_range``),
    ``z`` with uniform direction and log-uniform radius in
    ``[s_min / 100, s_max]``, plus, at ``max(50, n/20)`` points ``(t, q)``,
    ``z = 0`` (where ``N_d``, ``w``, ``M`` are evaluated on the desired
    trajectory) and ``z`` along the top right-singular vector of the linear
    part ``L(t, q)`` at every grid radius (the worst direction for small z);
    ``(theta, theta_1)`` uniform in the tube, ``(x, y, theta_2)`` by Newton on
    the fiber. A sampled supremum is a *lower* estimate of the supremum.
    """
    em = error_model(scenario)
    g, p, scales = _gp(gains, params, scenario)
    s_grid = np.unique(np.asarray(s_grid, float))
    if s_grid.size == 0 or s_grid[0] <= 0:
        raise ValueError("s_grid: expected positive radii")
    rng = np.random.default_rng(seed)
    lo, hi = (0.0, scenario.trajectory.T3) if t_range is None else map(float, t_range)
    t_start = time.perf_counter()
    n_lin = max(50, n // 20)
    tl = rng.uniform(lo, hi, n_lin)
    ql, okl = _admissible(em, region, tl, np.zeros((N_Z, n_lin)), g, p, rng)
    tl, ql = tl[okl], ql[:, okl]
    L = np.asarray(em.lin.map(tl.size)(tl[None, :], ql, g, p, scales)[0]).reshape(3, tl.size, N_Z).transpose(1, 0, 2)
    _, svals, vt = np.linalg.svd(L)
    lin_norm = float(svals[:, 0].max())
    zs, ts = [np.zeros((N_Z, tl.size)), _sample_ball(rng, n, s_grid[0] / 100, s_grid[-1])], \
        [tl, rng.uniform(lo, hi, n)]
    for s in s_grid:
        zs.append(vt[:, 0, :].T * s * rng.choice([-1.0, 1.0], tl.size))
        ts.append(tl)
    z, t = np.hstack(zs), np.concatenate(ts)
    q, ok = _admissible(em, region, t, z, g, p, rng)
    vals = _evaluate(em, t[ok], z[:, ok], q[:, ok], g, p, scales)
    nz_all = np.linalg.norm(z, axis=0)
    nz = nz_all[ok]
    out = {k: [] for k in CURVE_NAMES}
    where = {k: [] for k in CURVE_NAMES}
    coverage, points = [], []
    for s in s_grid:
        inb = nz <= s * (1 + 1e-12)
        allb = nz_all <= s * (1 + 1e-12)
        coverage.append(float(ok[allb].mean()) if allb.any() else 1.0)
        idx = np.flatnonzero(inb)
        points.append({"t": t[ok][idx], "q": q[:, ok][:, idx]})
        for k in CURVE_NAMES:
            v = vals[k][idx]
            i = int(np.argmin(v)) if k == "m_lo" else int(np.argmax(v))
            out[k].append(float(v[i]))
            j = idx[i]
            where[k].append({"t": float(t[ok][j]), "q": q[:, ok][:, j].tolist(), "z": z[:, ok][:, j].tolist(),
                             "norm_z": float(nz[j])})
    values = {}
    for k in CURVE_NAMES:
        a = np.array(out[k])
        values[k] = np.minimum.accumulate(a) if k == "m_lo" else np.maximum.accumulate(a)
    # rho(s) >= ||L(t, q)|| for every s: the ratio tends to ||L z|| / ||z|| as z -> 0
    values["rho"] = np.maximum(values["rho"], lin_norm)
    info = {"n_samples": int(z.shape[1]), "n_admissible": int(ok.sum()), "n_linear_points": int(tl.size),
            "seed": int(seed), "wall_s": time.perf_counter() - t_start, "t_range": [lo, hi],
            "region": region.describe(), "scales": scales.tolist()}
    curves = BoundCurves(s=s_grid, values=values, coverage=np.array(coverage), method="sampled", where=where,
                         info=info, lin_norm=lin_norm, points=points)
    curves._samples = {"t": t[ok], "z": z[:, ok], "q": q[:, ok], "vals": vals, "norm_z": nz,
                       "gains": gains, "scenario": scenario, "region": region, "params": params}
    return curves


def _phase_window(scenario, t, half):
    """``[t - half, t + half]`` clipped to the trajectory phase containing ``t`` (no switch inside)."""
    tr = scenario.trajectory
    edges = [0.0, tr.T1, tr.T2, tr.T3]
    k = int(np.clip(np.searchsorted(edges, t, side="right") - 1, 0, 2))
    return max(edges[k], t - half), min(edges[k + 1] - 1e-9, t + half)


#: Tolerance (rad) of the tube check on an NLP solution: the NLP linearises the reference path
#: over its time window (curvature error ~ |theta_ref''| window^2 / 2 ~ 5 rad/s^2 * (0.01 s)^2 / 2).
_TUBE_TOL = 1e-3


def bound_curves_optimized(sampled: BoundCurves, names=CURVE_NAMES, n_starts: int = 3, window: float = 0.01,
                           radii=None) -> BoundCurves:
    """Refine sampled curves by multi-start NLP maximisation (IPOPT, exact CasADi derivatives).

    For every radius (or those in ``radii``) and quantity, the ``n_starts``
    best admissible samples inside the ball start IPOPT on the problem of
    :meth:`ErrorModel.nlp_solver`, with ``t`` free in a ``window``-second
    interval around the start (clipped to its trajectory phase; the tube is
    centred at the start time). A solution counts only if it satisfies the
    fiber constraint to 1e-8 and lies in the admissible set; its value is
    re-evaluated by the sampler's own code. The result is the max (min for
    ``m_lo``) of sampled and optimized values, re-accumulated to stay
    monotone in ``s``; still a lower estimate of the supremum.
    """
    smp = getattr(sampled, "_samples", None)
    if smp is None:
        raise ValueError("bound_curves_optimized: expected the result of bound_curves_sampled")
    gains, scenario, region, params = smp["gains"], smp["scenario"], smp["region"], smp["params"]
    em = error_model(scenario)
    g, p, scales = _gp(gains, params, scenario)
    t_start = time.perf_counter()
    values = {k: np.array(v, float).copy() for k, v in sampled.values.items()}
    where = {k: list(v) for k, v in sampled.where.items()}
    stats = {"solves": 0, "accepted": 0, "improved": 0, "failed": 0}
    radii = sampled.s if radii is None else np.asarray(radii, float)
    for name in names:
        sign = -1.0 if name == "m_lo" else 1.0
        solver = em.nlp_solver(name)
        for i, s in enumerate(sampled.s):
            if not np.any(np.isclose(radii, s)):
                continue
            inb = np.flatnonzero(smp["norm_z"] <= s * (1 + 1e-12))
            inb = inb[smp["norm_z"][inb] > 0] if name in ("rho", "rho_nl") else inb
            if inb.size == 0:
                continue
            order = inb[np.argsort(-sign * smp["vals"][name][inb])[:n_starts]]
            for j in order:
                tj, zj, qj = float(smp["t"][j]), smp["z"][:, j], smp["q"][:, j]
                if np.linalg.norm(zj) == 0:
                    zj = 1e-3 * s * np.ones(N_Z) / 3
                t_lo, t_hi = _phase_window(scenario, tj, window)
                c_lo, c_hi = region.center([max(t_lo, tj - 1e-3)])[:, 0], region.center([min(t_hi, tj + 1e-3)])[:, 0]
                slope = (c_hi[2:4] - c_lo[2:4]) / max(1e-12, min(t_hi, tj + 1e-3) - max(t_lo, tj - 1e-3))
                c0 = region.center([tj])[2:4, 0] - slope * tj
                x0 = np.r_[zj, qj, tj]
                t2lo, t2hi = region.theta2_range
                lbx = np.r_[-np.inf * np.ones(N_Z + 4), t2lo, t_lo]
                ubx = np.r_[np.inf * np.ones(N_Z + 4), t2hi, t_hi]
                lbg = [0, 0, 0, 1e-6, region.cos_min, *(c0 - region.delta)]
                ubg = [0, 0, 0, 1, 1, *(c0 + region.delta)]
                if name in ("m_lo", "m_hi"):
                    M = np.asarray(em.lin(tj, qj, g, p, scales)[3])
                    ev, evec = np.linalg.eigh(M)
                    x0 = np.r_[x0, evec[:, 0] if name == "m_lo" else evec[:, -1]]
                    lbx, ubx = np.r_[lbx, -2 * np.ones(3)], np.r_[ubx, 2 * np.ones(3)]
                    lbg, ubg = lbg + [1], ubg + [1]
                stats["solves"] += 1
                try:
                    sol = solver(x0=x0, p=np.r_[s, g, p, scales, slope], lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
                except RuntimeError:
                    stats["failed"] += 1
                    continue
                x = np.asarray(sol["x"]).ravel()
                zs, qs, ts = x[:N_Z], x[N_Z:N_Z + 5], float(x[N_Z + 5])
                res = np.asarray(em.fiber(qs, ts, zs, g, p)[0]).ravel()
                nzs = np.linalg.norm(zs)
                if not (np.all(np.isfinite(x)) and np.linalg.norm(res) < 1e-8 and nzs <= s * (1 + 1e-7)
                        and region.inside(qs[:, None], np.array([ts]), tol=_TUBE_TOL)[0]
                        and t_lo - 1e-7 <= ts <= t_hi + 1e-7):
                    stats["failed"] += 1
                    continue
                stats["accepted"] += 1
                val = float(_evaluate(em, np.array([ts]), zs[:, None], qs[:, None], g, p, scales)[name][0])
                if sign * val > sign * values[name][i]:
                    stats["improved"] += 1
                    values[name][i] = val
                    where[name][i] = {"t": ts, "q": qs.tolist(), "z": zs.tolist(), "norm_z": float(nzs),
                                      "by": "ipopt"}
    for k in values:
        values[k] = np.minimum.accumulate(values[k]) if k == "m_lo" else np.maximum.accumulate(values[k])
    values["rho"] = np.maximum(values["rho"], sampled.lin_norm)
    info = dict(sampled.info, nlp=stats, nlp_wall_s=time.perf_counter() - t_start, n_starts=n_starts,
                window_s=window)
    out = BoundCurves(s=sampled.s, values=values, coverage=sampled.coverage, method="optimized", where=where,
                      info=info, lin_norm=sampled.lin_norm, points=sampled.points)
    out._samples = smp
    return out


def bound_curves(gains: Gains, scenario: Scenario, region: ConfigurationRegion, s_grid, n: int = 4000,
                 seed: int = 0, optimize: bool = True, n_starts: int = 4, params=None) -> BoundCurves:
    """:func:`bound_curves_sampled`, refined by :func:`bound_curves_optimized` when ``optimize``."""
    c = bound_curves_sampled(gains, scenario, region, s_grid, n=n, seed=seed, params=params)
    return bound_curves_optimized(c, n_starts=n_starts) if optimize else c


def default_s_grid(extra=()) -> np.ndarray:
    """Radii 1e-3 ... 100 (four per decade) plus ``extra``."""
    return np.unique(np.r_[np.logspace(-3, 2, 21), np.asarray(extra, float).ravel()])


# ====================================================================== the paper's constants
def sigma(gains: Gains) -> float:
    """``sigma = min(alpha1_min - 1/2, alpha2_min - 1/2, k_min / 2)`` of Remark 6 (rigorous)."""
    return float(min(min(gains.alpha1) - 0.5, min(gains.alpha2) - 0.5, min(gains.k) / 2))


def condition29(gains: Gains, rho_value: float) -> dict:
    """The gain condition (29), ``k_min >= 2 rho^2 / sigma``, with ``rho = rho(||z(t0)||)``.

    The proof needs ``sigma > 0`` (the decay rate of (38) is ``sigma / (2 lambda2)``);
    with ``sigma <= 0`` the printed inequality would hold vacuously (negative right
    side), so it is reported as *not* satisfied, with the reason.
    """
    sg = sigma(gains)
    kmin = float(min(gains.k))
    if sg <= 0:
        worst = "alpha1" if min(gains.alpha1) <= min(gains.alpha2) else "alpha2"
        return {"satisfied": False, "sigma": sg, "k_min": kmin, "rhs": float("inf"), "rho": float(rho_value),
                "reason": f"sigma = {sg:.4g} <= 0: {worst}_min = {min(getattr(gains, worst)):.4g} < 1/2, "
                          "so (38) has no decay and (29) cannot be met by any k"}
    rhs = 2 * rho_value ** 2 / sg
    ok = bool(kmin >= rhs)
    return {"satisfied": ok, "sigma": sg, "k_min": kmin, "rhs": float(rhs), "rho": float(rho_value),
            "reason": "k_min >= 2 rho^2 / sigma" if ok else f"k_min = {kmin:.4g} < 2 rho^2/sigma = {rhs:.4g}"}


def k_required_29(alpha1, alpha2, rho_value: float) -> float:
    """Smallest ``k_min`` satisfying (29) for the given alphas (inf if ``min alpha <= 1/2``).

    With ``a = min(alpha1_min, alpha2_min) - 1/2``: (29) reads
    ``k >= 2 rho^2 / min(a, k/2)``. If ``k/2 >= a`` it needs ``k >= 2 rho^2 / a``;
    if ``k/2 < a`` it needs ``k >= 2 rho``. Hence ``k_req = 2 rho`` when
    ``rho < a`` and ``2 rho^2 / a`` otherwise (the two agree at ``rho = a``).
    ``rho`` must be the value at ``||z(t0)||``, which depends on the alphas only.
    """
    a = min(float(np.min(alpha1)), float(np.min(alpha2))) - 0.5
    if a <= 0:
        return float("inf")
    return float(2 * rho_value if rho_value < a else 2 * rho_value ** 2 / a)


def domain_SD(gains: Gains, curves: BoundCurves, s_for_lambdas: float) -> dict:
    """Remark 6: ``S_D = {||z|| <= sqrt(lambda1/lambda2) rho^-1(sqrt(sigma k_min / 2))}``.

    ``rho^-1`` is read off the estimated curve (largest grid radius with
    ``rho(s) <= y``); lambda1, lambda2 on the ball of radius ``s_for_lambdas``.
    """
    sg = sigma(gains)
    lam1, lam2 = curves.lambdas(s_for_lambdas)
    if sg <= 0:
        return {"radius": 0.0, "empty": True, "reason": "sigma <= 0", "lambda1": lam1, "lambda2": lam2}
    y = math.sqrt(sg * min(gains.k) / 2)
    rinv = curves.rho_inverse(y)
    rad = math.sqrt(lam1 / lam2) * rinv
    return {"radius": rad, "empty": rad == 0.0, "rho_inverse_of": y, "rho_inverse": rinv, "lambda1": lam1,
            "lambda2": lam2, "reason": "" if rad > 0 else f"rho(s) > sqrt(sigma k/2) = {y:.4g} on every ball"}


def ultimate_bounds(gains: Gains, lam1: float, lam2: float, Nd: float, V0: float) -> dict:
    """``epsilon_1, epsilon_2, epsilon_3`` of (28) from (38).

    (38): ``V' <= -gamma V + N_d^2 / k_min`` with ``gamma = sigma / (2 lambda2)``, so
    ``V(t) <= V0 e^{-gamma t} + V_inf (1 - e^{-gamma t})``, ``V_inf = N_d^2 / (k_min gamma)``.
    With ``||u_d - u|| <= c_u ||z|| <= c_u sqrt(V / lambda1)`` and
    ``sqrt(a + b) <= sqrt(a) + sqrt(b)``:

        eps1 = c_u sqrt(V0 / lambda1),  eps2 = gamma / 2,  eps3 = c_u sqrt(V_inf / lambda1).

    Only meaningful when sigma > 0 (else eps2 <= 0 and the bound grows).
    """
    sg = sigma(gains)
    kmin = float(min(gains.k))
    cu = u_error_gain(gains)
    gamma = sg / (2 * lam2)
    if gamma <= 0:
        return {"eps1": float("inf"), "eps2": gamma / 2, "eps3": float("inf"), "gamma": gamma, "V_inf": float("inf"),
                "c_u": cu, "valid_premise": False}
    V_inf = Nd ** 2 / (kmin * gamma)
    return {"eps1": cu * math.sqrt(V0 / lam1), "eps2": gamma / 2, "eps3": cu * math.sqrt(V_inf / lam1),
            "gamma": gamma, "V_inf": V_inf, "c_u": cu, "valid_premise": True}


class ErrorSystem:
    """The robot's free-motion error dynamics as the sampler/dynamics pair certificates are checked on.

    ``complete(t, z, rng)``: the admissible configurations of sampled ``(t, z)`` (inadmissible
    states dropped); ``dynamics(t, z, q)``: exact ``z'``,
    ``M_ST`` and ``M_ST'`` from :class:`ErrorModel`. The same contract is implemented by the
    known-answer systems of ``tests/toys.py``.
    """

    def __init__(self, gains: Gains, scenario: Scenario, region: ConfigurationRegion, params=None):
        self.gains, self.scenario, self.region = gains, scenario, region
        self.em = error_model(scenario)
        self.g, self.p, self.scales = _gp(gains, params, scenario)

    @property
    def horizon(self) -> float:
        return self.scenario.trajectory.T3

    def complete(self, t, z, rng):
        """Keep the states with an admissible configuration; return ``(t, z, q)``."""
        q, ok = _admissible(self.em, self.region, t, z, self.g, self.p, rng)
        return t[ok], z[:, ok], q[:, ok]

    def dynamics(self, t, z, q):
        n = t.size
        zd = np.asarray(self.em.zdot.map(n)(t[None, :], z, q, self.g, self.p, self.scales))
        out = self.em.parts.map(n)(t[None, :], z, q, self.g, self.p, self.scales)
        M = np.asarray(out[2]).reshape(3, n, 3).transpose(1, 0, 2)
        Md = np.asarray(out[3]).reshape(3, n, 3).transpose(1, 0, 2)
        return zd, M, Md


# ====================================================================== theory against simulation
@functools.lru_cache(maxsize=8)
def _vdot_function(scenario, options):
    """``(x, t, g, p, scales, contact) -> (V, Vdot, z, udd)``: V of (30) and its exact time derivative
    along the simulator's own closed-loop right-hand side (chain rule through ``ClosedLoop.rhs``)."""
    loop = closed_loop(scenario, options)
    em = error_model(scenario)
    x = ca.SX.sym("x", loop.n_x)
    t = ca.SX.sym("t")
    g = ca.SX.sym("g", N_G)
    p = ca.SX.sym("p", len(PARAM_NAMES))
    scales = ca.SX.sym("scales", 2)
    c = ca.SX.sym("contact")
    npl = loop.plant.n_x
    q, nu = loop.plant.measure(x[0:npl], p)
    e0 = x[npl:npl + 3]
    z = em.z_of_state(t, q, nu, e0, g, p)
    V = em.V(t, z, q, p, scales)
    xdot = loop.rhs(x, t, g, p, p, scales, c)[0]
    Vdot = ca.jtimes(V, x, xdot) + ca.jacobian(V, t)
    udot = reduced_functions(scenario.surface).udot(q, nu, p)
    udd = ca.jtimes(udot, x, xdot)
    return ca.Function("lyap_vdot_exact", [x, t, g, p, scales, c], [V, Vdot, z, udd],
                       ["x", "t", "g", "p", "scales", "contact"], ["V", "Vdot", "z", "uddot"])


def _states_at_samples(loop, result) -> np.ndarray:
    """Closed-loop state at each output sample ``t_k`` (after any contact-onset projection)."""
    xs = np.vstack([loop.initial_state(), result.x[:-1]])
    npl = loop.plant.n_x
    xs[:, 0:5] = result.q
    if loop.plant.fidelity == "task":
        p = loop.params.vector()
        red = reduced_functions(loop.scenario.surface)
        xs[:, 7:10] = np.asarray(red.udot.map(len(result.t))(result.q.T, result.nu.T, p)).T
    else:
        xs[:, 7:11] = result.nu
    xs[:, npl:npl + 3] = result.e0
    xs[:, -1] = result.contact
    return xs


def cross_term_along(result, gains: Gains, scenario: Scenario, z: np.ndarray, params=None) -> np.ndarray:
    """``r' (A_a T)' (lambda_c - lambda_h)`` along a run, ``lambda_c - lambda_h = (1 + K_lambda) e_lambda``."""
    p = (params or RobotParams.paper()).vector()
    red = reduced_functions(scenario.surface)
    n = len(result.t)
    AaT = np.asarray(red.AaT.map(n)(result.q.T, p)).reshape(1, n, 3)[0]        # (n, 3)
    lam_diff = (1 + gains.K_lambda[0]) * (result.lambda_d - result.lambda_h)
    return np.einsum("ni,in->n", AaT, z[6:9]) * lam_diff


def _locate(mask, t, contact, excess, limit=5):
    idx = np.flatnonzero(mask)
    return {"count": int(idx.size), "in_contact": int(np.sum(contact[idx] > 0.5)),
            "free": int(np.sum(contact[idx] <= 0.5)),
            "first_t": [float(t[i]) for i in idx[:limit]],
            "worst_t": float(t[idx[np.argmax(excess[idx])]]) if idx.size else None,
            "worst_excess": float(excess[idx].max()) if idx.size else 0.0,
            "t_range": [float(t[idx].min()), float(t[idx].max())] if idx.size else None}


@dataclass
class TrajectoryCheck:
    """V(t), V'(t) along a simulated run against the envelope (38) and the bounds (32), (37), (38).

    ``series`` holds the arrays (``t, V, Vdot, Vdot_identity, cross, b32, b32_pointwise, b37, b38,
    envelope, u_err, norm_z``); ``summary`` the JSON-able findings.
    """

    series: dict
    summary: dict


def trajectory_check(result, gains: Gains, scenario: Scenario, curves: BoundCurves, options=None,
                     params: RobotParams | None = None, certificates: dict | None = None,
                     tail_fraction: float = 0.25) -> TrajectoryCheck:
    """Check the theory along ``result`` (a run of the robust controller with ``gains`` on ``scenario``).

    * ``V`` from (30) with the plant's ``M_ST(q, p_true(t))`` and ``V'`` exact, by the chain rule
      through the simulator's closed-loop right-hand side; compared with the identity
      ``V' = -e0'a1e0 - e1'a2e1 + e0'e1 - r'kr + r'Ntil + r'N_d + r'(A_aT)'(lambda_c - lambda_h)``
      derived in docs/theory.md (the residual checks the derivation);
    * the bounds (32) and (37) pointwise with ``rho(||z(t)||)``, ``N_d`` from ``curves``,
      (32) also with the pointwise ``||Ntil(t)||``, ``||N_d(t)||`` (only the cross term can break it),
      and (38) with ``lambda2`` on the ball the run occupies;
    * the envelope of (38) for V, ``lim sup ||u_d - u||`` over the last ``tail_fraction`` of the
      horizon against each certificate's ``eps3`` (``certificates``: name -> dict with eps1-3).

    Samples at the contact switches and the reference velocity jumps (t = T1, T2, one step either
    side) are excluded from the pointwise counts: V jumps there (docs/theory.md).
    """
    from casmm.simulate import SimOptions

    options = options or SimOptions()
    loop = closed_loop(scenario, options)
    em = error_model(scenario)
    g, p, scales = _gp(gains, params, scenario)
    xs = _states_at_samples(loop, result)
    n = len(result.t)
    F = _vdot_function(scenario, options).map(n)
    V, Vdot, Z, udd = (np.asarray(v) for v in F(xs.T, result.t[None, :], g, p, scales, result.contact[None, :]))
    V, Vdot = V.ravel(), Vdot.ravel()
    vid, nN, nNd = (np.asarray(v).ravel() for v in em.vdot.map(n)(result.t[None, :], Z, result.q.T, g, p, scales))
    cross = cross_term_along(result, gains, scenario, Z, params)
    t = result.t
    contact = result.contact
    tr = scenario.trajectory
    near = np.zeros(n, bool)
    for ts in (tr.T1, tr.T2):
        near |= np.abs(t - ts) <= 1.5 * scenario.dt
    near |= np.r_[False, np.diff(contact) != 0] | np.r_[np.diff(contact) != 0, False]
    near[0] = False
    e0, e1, r = Z[0:3], Z[3:6], Z[6:9]
    ne0, ne1, nr = (np.linalg.norm(v, axis=0) for v in (e0, e1, r))
    nz = np.linalg.norm(Z, axis=0)
    a1m, a2m, km = min(gains.alpha1), min(gains.alpha2), min(gains.k)
    rho_t = np.array([curves.at("rho", s) for s in nz])
    nd_t = np.array([curves.at("Nd", s) for s in nz])
    s_run = float(nz.max())
    lam1, lam2 = curves.lambdas(s_run)
    Nd_run = curves.at("Nd", s_run)
    sg = sigma(gains)
    base = -(a1m - 0.5) * ne0 ** 2 - (a2m - 0.5) * ne1 ** 2
    with np.errstate(invalid="ignore", over="ignore"):
        b32 = base - km * nr ** 2 + nr * rho_t * nz + nr * nd_t
        b32p = base - km * nr ** 2 + nr * nN + nr * nNd
        b37 = base - km / 2 * nr ** 2 + rho_t ** 2 * nz ** 2 / km + nd_t ** 2 / km
        gamma = sg / (2 * lam2)
        b38 = -gamma * V + Nd_run ** 2 / km
        V_inf = Nd_run ** 2 / (km * gamma) if gamma > 0 else float("inf")
        env = V[0] * np.exp(-gamma * t) + (V_inf * (1 - np.exp(-gamma * t)) if gamma > 0 else
                                           Nd_run ** 2 / km * t)
    scale = np.maximum(1.0, np.abs(Vdot))
    tol = 1e-6 * scale
    valid = ~near
    viol = {}
    for name, b in (("eq32", b32), ("eq32_pointwise", b32p), ("eq37", b37), ("eq38", b38)):
        finite = np.isfinite(b)
        m = valid & finite & (Vdot > b + tol)
        viol[name] = _locate(m, t, contact, Vdot - np.where(finite, b, 0))
        viol[name]["not_estimated"] = int(np.sum(valid & ~finite))
    env_m = valid & (V > env * (1 + 1e-9) + 1e-12)
    viol["envelope38"] = _locate(env_m, t, contact, V - env)
    resid = Vdot - (vid + cross)
    free = contact <= 0.5
    u_err = np.linalg.norm(result.u_d - result.u, axis=1)
    tail = t >= (1 - tail_fraction) * t[-1]
    limsup = float(u_err[tail].max())
    # lambda_c - lambda_h in contact: predicted from the reduced model's third row (docs/theory.md)
    zeta = None
    if loop.plant.fidelity == "task" and np.any(contact > 0.5):
        red = reduced_functions(scenario.surface)
        ci = np.flatnonzero((contact > 0.5) & valid)
        base_d = Disturbance(1.0, 1.0)
        ts_ = ca.SX.sym("t")
        pt = ca.Function("pt", [ts_], [p + scales[1] * (base_d.true_params(ts_, p) - p),
                                       scales[0] * base_d.d_ext(ts_)])
        zs = []
        for i in ci[:: max(1, ci.size // 200)]:
            pti, di = pt(t[i])
            qi, nui = result.q[i], result.nu[i]
            h = (np.asarray(red.C_ST_udot(qi, nui, pti)) + np.asarray(red.N_ST(qi, nui, pti))
                 + np.asarray(red.d_ST(qi, di, pti))).ravel()
            Mi = np.asarray(red.M_ST(qi, pti))
            pred = (Mi @ udd[:, i] + h)[2] - gains.k[2] * Z[8, i]
            # AaT = [0 0 -1]: lambda_c - lambda_h = (1 + K) e_lambda must equal (M u'' + h)_3 - k3 r3
            zs.append((float(pred), float((1 + gains.K_lambda[0]) * (result.lambda_d[i] - result.lambda_h[i]))))
        zs = np.array(zs)
        zeta = {"max_abs_predicted_minus_simulated": float(np.abs(zs[:, 0] - zs[:, 1]).max()),
                "max_abs_lambda_c_minus_lambda_h": float(np.abs(zs[:, 1]).max()), "n_checked": int(len(zs))}
    jumps = {}
    for name, ts in (("T1", tr.T1), ("T2", tr.T2)):
        k = int(round(ts / scenario.dt))
        if 0 < k < n:
            jumps[name] = {"V_before": float(V[k - 1]), "V_after": float(V[k]), "dV": float(V[k] - V[k - 1]),
                           "dz": (Z[:, k] - Z[:, k - 1]).tolist()}
    cert_ratio = {}
    for cname, c in (certificates or {}).items():
        e1_, e2_, e3_ = (float(c.get(k, float("nan"))) for k in ("eps1", "eps2", "eps3"))
        with np.errstate(over="ignore", invalid="ignore"):
            bound_t = e1_ * np.exp(-e2_ * t) + e3_
        t_tr = math.log(e1_ / e3_) / e2_ if (e3_ > 0 and e2_ > 0 and e1_ > e3_ and math.isfinite(e1_)) else 0.0
        after = t >= t_tr
        cert_ratio[cname] = {
            "eps3": e3_, "ratio_limsup_to_eps3": limsup / e3_ if e3_ > 0 and math.isfinite(e3_) else 0.0,
            "transient_end_t": t_tr, "u_error_bound_violations": int(np.sum(u_err > bound_t * (1 + 1e-9))),
            "max_u_error_after_transient": float(u_err[after].max()) if after.any() else None}
    summary = {
        "n_samples": n, "excluded_switch_samples": int(near.sum()),
        "norm_z0": float(nz[0]), "max_norm_z": s_run, "V0": float(V[0]), "V_max": float(V.max()),
        "Vdot_identity_residual": {"free_max": float(np.abs(resid[free & valid]).max()) if np.any(free & valid) else 0.0,
                                   "contact_max": float(np.abs(resid[~free & valid]).max()) if np.any(~free & valid) else 0.0,
                                   "max_abs_Vdot": float(np.abs(Vdot[valid]).max())},
        "cross_term": {"free_max_abs": float(np.abs(cross[free]).max()) if free.any() else 0.0,
                       "contact_max_abs": float(np.abs(cross[~free]).max()) if (~free).any() else 0.0,
                       "contact_mean": float(cross[~free].mean()) if (~free).any() else 0.0,
                       "contact_max_abs_r3": float(np.abs(Z[8, ~free]).max()) if (~free).any() else 0.0,
                       "contact_max_abs_Vdot": float(np.abs(Vdot[~free & valid]).max()) if np.any(~free & valid) else 0.0,
                       "lambda_c_minus_lambda_h_check": zeta},
        "violations": viol, "switch_jumps": jumps,
        "constants_used": {"lambda1": lam1, "lambda2": lam2, "Nd_bar": Nd_run, "sigma": sg, "gamma": gamma,
                           "s_run": s_run, "rho_at_s_run": curves.at("rho", s_run), "curves_method": curves.method},
        "u_error": {"limsup_tail": limsup, "tail_from_t": float((1 - tail_fraction) * t[-1]),
                    "max": float(u_err.max())},
        "certificates": cert_ratio,
    }
    series = {"t": t, "V": V, "Vdot": Vdot, "Vdot_identity": vid, "cross": cross, "b32": b32,
              "b32_pointwise": b32p, "b37": b37, "b38": b38, "envelope": env, "u_err": u_err, "norm_z": nz,
              "contact": contact}
    return TrajectoryCheck(series=series, summary=_jsonable(summary))
