"""Gain synthesis: bound-driven and simulation-driven searches over diagonal k, alpha1, alpha2, K_lambda.

Two searches, one contract. A *problem* supplies

* ``evaluate(gains) -> dict``: simulate (every scenario), with ``peak_tau``, ``tau0`` (the torque
  at t = 0, exact without simulation), the Table 6 metrics, and ``refused`` (a reason string, or
  ``""``) when the run is not trustworthy — divergence, or RK4 amplifying a damped closed-loop
  mode (``|R(lambda h)| > 1``, from the closed-loop Jacobian, :meth:`ClosedLoop.stability`);
* ``certify(gains, name) -> Certificate`` (:mod:`casmm.certificate`).

:class:`RobotProblem` is the mobile manipulator on the paper's scenarios; ``tests/toys.py`` has
known-answer problems with the same methods.

Bound-driven (:func:`tune_bound`): minimise a certificate's eps3 subject to the certificate
being valid with a margin and to a torque budget. For ``analytic``/``sdp`` the gain condition is
solved for k (``k = (1 + margin) k_required_29(alpha)``) and the search runs over the alphas;
for ``linear-exact`` a derivative-free search over all gains. :func:`pareto_front` exposes the
trade-off bound vs effort. Simulation-driven (:func:`tune_tracking`): a weighted RMSE_p, RMSE_f,
TV_tau, TEC objective over the disturbed scenarios, minimised by SLSQP with exact gradients from
CasADi's reverse AD through the closed-loop ``mapaccum``, against Nelder-Mead at equal wall time.

Everything is seeded and every result carries its provenance (scenarios, method, bounds, seed).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from casmm.certificate import CERTIFICATES, Certificate, run_certificate
from casmm.control.robust import RobustController
from casmm.params import RobotParams
from casmm.control.gains import Gains
from casmm.scenario import Scenario

__all__ = ["RobotProblem", "TuneResult", "tune_bound", "tune_tracking", "pareto_front", "tracking_objective",
           "gains_from_vector", "gains_to_log", "gains_from_log", "OBJECTIVES", "RK4_FACTOR_TOL"]

#: Objectives accepted by ``casmm tune``.
OBJECTIVES = ("bound", "tracking")

#: A run is refused when RK4 amplifies a mode the physics damps by more than this
#: (|R(lambda h)| = 1 exactly for the zero eigenvalues of the integrator states).
RK4_FACTOR_TOL = 1e-6

#: Log-gain bounds of every search (gains in [1e-3, 1e7]).
LOG_BOUNDS = (math.log(1e-3), math.log(1e7))

_METRICS = ("rmse_x", "rmse_y", "rmse_z", "rmse_f", "tv", "tec")


def gains_from_vector(g) -> Gains:
    """:class:`Gains` from the runtime vector ``[k(3), alpha1(3), alpha2(3), K_lambda(1)]``."""
    g = np.asarray(g, float).ravel()
    if g.size != 10:
        raise ValueError(f"gain vector: expected 10 entries [k(3), alpha1(3), alpha2(3), K_lambda], got {g.size}")
    return Gains(k=tuple(g[0:3]), alpha1=tuple(g[3:6]), alpha2=tuple(g[6:9]), K_lambda=(float(g[9]),))


def gains_to_log(gains: Gains) -> np.ndarray:
    return np.log(RobustController().gain_vector(gains))


def gains_from_log(theta) -> Gains:
    return gains_from_vector(np.exp(np.clip(np.asarray(theta, float), *LOG_BOUNDS)))


@dataclass
class TuneResult:
    """Outcome of a search: the gains, how good they are, and how they were found."""

    gains: Gains
    objective: float
    status: str
    method: str
    wall_s: float
    metrics: dict = field(default_factory=dict)
    certificate: dict = field(default_factory=dict)
    history: list = field(default_factory=list)
    provenance: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        from casmm.lyapunov import _jsonable

        return _jsonable({"gains": self.gains.to_dict(), "objective": self.objective, "status": self.status,
                          "method": self.method, "wall_s": self.wall_s, "metrics": self.metrics,
                          "certificate": self.certificate, "n_evaluations": len(self.history),
                          "provenance": self.provenance})


def initial_stiffness(loop, gains: Gains) -> dict:
    """RK4 amplification of the stiffest damped mode of the closed-loop Jacobian at the initial state."""
    from casmm.simulate import rk4_stability_factor

    inp = loop.inputs(gains)
    A = np.asarray(loop.rhs(inp["x0"], 0.0, inp["g"], inp["p_ctrl"], inp["p_plant"], inp["scales"], 0.0)[1])
    ev = np.linalg.eigvals(A)
    h = loop.scenario.dt / loop.options.substeps
    damped = ev[ev.real < 0]
    fac = rk4_stability_factor(damped * h) if damped.size else np.zeros(1)
    i = int(np.argmax(fac))
    return {"max_rk4_factor": float(fac[i]), "eig": complex(damped[i]) if damped.size else 0j, "h": h,
            "max_abs_lambda_h": float(np.abs(ev).max() * h)}


# ====================================================================== the robot problem
class RobotProblem:
    """The mobile manipulator on ``scenarios`` (default: the paper's two test conditions).

    Parameters
    ----------
    scenarios : list of Scenario
    options : SimOptions, optional
    certify_scenario : Scenario, optional
        Where certificates are evaluated (default the first scenario).
    certificate_kw : dict
        Passed to the certificates (sample counts, ...).
    switch_integrator : bool
        If RK4 at the scenario's step is unstable for a gain set, retry with 2, 4, ... 16
        sub-steps instead of refusing (the result records the sub-steps used).
    backend : {"auto", "compiled", "vm"}
        How every simulation of a search runs (:meth:`evaluate` and the tracking objective with
        its gradient): generated C (``compiled``, bit-identical to the VM and ~20x faster for the
        value + gradient over 12 000 steps) or CasADi's VM. ``auto``: compiled when a C compiler
        is found. Both searches of :func:`tune_tracking` use the same backend, so their
        equal-wall-time comparison stays fair.
    """

    def __init__(self, scenarios=None, options=None, certify_scenario=None, certificate_kw=None,
                 switch_integrator: bool = False, n_samples: int = 1500, params: RobotParams | None = None,
                 backend: str = "auto"):
        from casmm.compiled import compiler_available
        from casmm.simulate import SimOptions

        if backend not in ("auto", "compiled", "vm"):
            raise ValueError(f"backend: expected 'auto', 'compiled' or 'vm', got {backend!r}")
        if backend == "compiled" and not compiler_available():
            raise ValueError("backend: 'compiled' needs a C compiler (gcc, cc or clang on PATH, or $CC); use 'vm'")
        self.backend = backend if backend != "auto" else ("compiled" if compiler_available() else "vm")

        self.scenarios = list(scenarios) if scenarios is not None else [Scenario.paper(1), Scenario.paper(2)]
        if not self.scenarios or not all(isinstance(s, Scenario) for s in self.scenarios):
            raise ValueError("scenarios: expected a non-empty list of casmm Scenario")
        self.options = options or SimOptions()
        self.certify_scenario = certify_scenario or self.scenarios[0]
        self.certificate_kw = dict(certificate_kw or {})
        self.switch_integrator = switch_integrator
        self.n_samples = n_samples
        self.params = params
        self._cache = {}

    def describe(self) -> dict:
        return {"scenarios": [s.name for s in self.scenarios], "options": dict(self.options.__dict__),
                "certify_scenario": self.certify_scenario.name, "n_samples": self.n_samples,
                "backend": self.backend}

    def _key(self, gains):
        return tuple(np.round(RobustController().gain_vector(gains), 12))

    def tau0(self, gains: Gains, scenario: Scenario | None = None) -> float:
        """``max |tau(0)|`` of (22): exact from the initial state, no simulation needed."""
        from casmm.lyapunov import initial_z
        from casmm.model import reduced_functions

        sc = scenario or self.scenarios[0]
        z0 = initial_z(gains, sc, self.params)
        p = (self.params or RobotParams.paper()).vector()
        Bp = np.asarray(reduced_functions(sc.surface).B_ST_pinv(sc.initial.q0, p))
        return float(np.abs(Bp @ (np.asarray(gains.k) * z0[6:])).max())

    def evaluate(self, gains: Gains) -> dict:
        """Simulate on every scenario; metrics summed/maxed, or ``refused`` with the reason."""
        from dataclasses import replace

        from casmm.lyapunov import closed_loop

        key = self._key(gains)
        if key in self._cache:
            return self._cache[key]
        out = {"per_scenario": {}, "refused": "", "tau0": self.tau0(gains)}
        for sc in self.scenarios:
            opts = self.options
            while True:
                loop = closed_loop(sc, opts)
                pre = initial_stiffness(loop, gains)
                if pre["max_rk4_factor"] > 1 + RK4_FACTOR_TOL:
                    bad = True
                    why = (f"RK4 unstable on {sc.name} at t = 0: closed-loop eigenvalue {pre['eig']:.4g} 1/s gives "
                           f"|R(lambda h)| = {pre['max_rk4_factor']:.3g} > 1 with h = {pre['h']:g} s "
                           f"(|lambda| h = {pre['max_abs_lambda_h']:.3g}, RK4's real-axis limit 2.785)")
                    if not self.switch_integrator or opts.substeps >= 16:
                        break
                    opts = replace(opts, substeps=opts.substeps * 2)
                    continue
                try:
                    res = loop.run(backend=self.backend, gains=gains)
                    st = loop.stability(res, gains=gains, every=100)
                    bad = st["max_rk4_factor"] > 1 + RK4_FACTOR_TOL
                    why = (f"RK4 unstable on {sc.name}: |R(lambda h)| = {st['max_rk4_factor']:.3g} > 1 at "
                           f"t = {st['t']} s (stiffest |lambda| h = {st['max_abs_lambda_h']:.3g}, "
                           f"substeps = {opts.substeps})") if bad else ""
                except FloatingPointError as exc:
                    bad, why = True, f"diverged on {sc.name}: {str(exc).splitlines()[0][:200]}"
                if not bad or not self.switch_integrator or opts.substeps >= 16:
                    break
                opts = replace(opts, substeps=opts.substeps * 2)
            if bad:
                out["refused"] = why
                break
            m = res.metrics()
            out["per_scenario"][sc.name] = {**{k: m[k] for k in ("rmse_x", "rmse_y", "rmse_z", "rmse_f", "tec",
                                                                  "peak_tau")},
                                            "tv": m["tv_tauL"] + m["tv_tauR"] + m["tv_tau1"] + m["tv_tau2"],
                                            "substeps": opts.substeps, "rk4_margin": st["margin"]}
        if not out["refused"]:
            per = out["per_scenario"].values()
            out["peak_tau"] = max(v["peak_tau"] for v in per)
            for k in _METRICS:
                out[k] = float(np.mean([v[k] for v in per]))
        self._cache[key] = out
        return out

    def certify(self, gains: Gains, name: str) -> Certificate:
        """Run certificate ``name`` for ``gains`` on :attr:`certify_scenario`."""
        from casmm.certificate import ConfigurationRegion
        from casmm.lyapunov import (bound_curves_sampled, default_s_grid, error_model, initial_z,
                                    reference_run, _gp)

        if name not in CERTIFICATES:
            raise ValueError(f"certificate: expected one of {list(CERTIFICATES)}, got {name!r}")
        sc = self.certify_scenario
        try:
            run = reference_run(gains, sc, self.options)
            src = None
        except FloatingPointError:
            # gains that cannot be simulated at this step (e.g. the k that (29) asks for): take the
            # configuration tube of the paper's run of the same task
            run = reference_run(Gains.paper(), sc, self.options)
            src = "paper gains' run (these gains diverge in simulation)"
        region = ConfigurationRegion.from_result(run, scenario=sc, source=src)
        z0 = initial_z(gains, sc, self.params)
        curves = bound_curves_sampled(gains, sc, region, default_s_grid([np.linalg.norm(z0)]), n=self.n_samples,
                                      params=self.params)
        em = error_model(sc)
        g, p, scales = _gp(gains, self.params, sc)
        M0 = np.asarray(em.lin(0.0, sc.initial.q0, g, p, scales)[3])
        V0 = float(em.V(0.0, z0, sc.initial.q0, p, scales))
        kw = self.certificate_kw if name == "linear-exact" else {}
        return run_certificate(name, gains, sc, region, curves, z0, V0, M0, params=self.params, **kw)

    def rho_at_z0(self, gains: Gains) -> float:
        """Sampled ``rho(||z(t0)||)`` (depends on the alphas only) on the paper's own tube."""
        from casmm.certificate import ConfigurationRegion
        from casmm.lyapunov import bound_curves_sampled, initial_z, reference_run

        sc = self.certify_scenario
        ref = reference_run(Gains.paper(), sc, self.options)
        region = ConfigurationRegion.from_result(ref, scenario=sc)
        z0n = float(np.linalg.norm(initial_z(gains, sc, self.params)))
        return bound_curves_sampled(gains, sc, region, [z0n], n=self.n_samples, params=self.params).rho(z0n)


# ====================================================================== Pareto front
def pareto_front(points: list[dict], x: str = "effort", y: str = "eps3") -> list[dict]:
    """Non-dominated points (smaller ``x`` and smaller ``y`` are better), sorted by ``x``."""
    pts = [p for p in points if np.isfinite(p.get(x, np.inf)) and np.isfinite(p.get(y, np.inf))]
    pts.sort(key=lambda p: (p[x], p[y]))
    front, best = [], np.inf
    for p in pts:
        if p[y] < best:
            front.append(p)
            best = p[y]
    return front


# ====================================================================== bound-driven
def tune_bound(problem, certificate: str = "analytic", max_peak_torque: float | None = None,
               margin: float = 0.1, alpha_grid=None, n_random: int = 6, seed: int = 0,
               time_limit: float = 300.0, progress=None) -> TuneResult:
    """Minimise eps3 of ``certificate`` subject to validity (with ``margin``) and a torque budget.

    ``analytic`` / ``sdp``: for each alpha candidate (``alpha_grid`` of ``(alpha1, alpha2)``
    diagonals, default a small log grid plus ``n_random`` seeded draws), ``rho(||z(t0)||)``
    depends on the alphas only, so the smallest admissible gain is
    ``k = (1 + margin) k_required_29(alpha)`` (:func:`casmm.lyapunov.k_required_29`); the
    certificate is then run and the run simulated for the torque. ``linear-exact``: seeded random
    search over all gains around the paper's, then Nelder-Mead on the best valid one.
    The budget is checked on the simulated peak torque (a refused run — RK4 unstable — counts as
    over budget) and, before simulating, on the exact initial torque ``tau(0)``, a lower bound
    of the peak. Returns the best certified gains, or the status ``infeasible`` with the closest
    point and the reason, plainly.
    """
    from casmm.lyapunov import k_required_29

    if certificate not in CERTIFICATES:
        raise ValueError(f"certificate: expected one of {list(CERTIFICATES)}, got {certificate!r}")
    say = progress or (lambda msg: None)
    rng = np.random.default_rng(seed)
    t_start = time.perf_counter()
    history = []
    paper = Gains.paper()

    def record(gains, cert, ev, note=""):
        row = {"gains": gains.to_dict(), "valid": bool(cert.valid) if cert else False,
               "eps3": cert.eps3 if cert else float("inf"), "reason": cert.reason if cert else note,
               "tau0": ev.get("tau0") if ev else None, "peak_tau": ev.get("peak_tau") if ev else None,
               "refused": ev.get("refused", "") if ev else note}
        history.append(row)
        return row

    def within_budget(ev):
        if max_peak_torque is None:
            return not ev.get("refused")
        return not ev.get("refused") and ev["peak_tau"] <= max_peak_torque

    if certificate in ("analytic", "sdp"):
        if alpha_grid is None:
            vals = [0.75, 1.5, 3.0]
            alpha_grid = [((a1,) * 3, (a2,) * 3) for a1 in vals for a2 in vals]
            for _ in range(n_random):
                alpha_grid.append((tuple(np.exp(rng.uniform(np.log(0.6), np.log(5), 3))),
                                   tuple(np.exp(rng.uniform(np.log(0.6), np.log(5), 3)))))
        for a1, a2 in alpha_grid:
            if time.perf_counter() - t_start > time_limit:
                break
            probe = Gains(k=(1.0, 1.0, 1.0), alpha1=a1, alpha2=a2, K_lambda=paper.K_lambda)
            rho = problem.rho_at_z0(probe)
            kreq = k_required_29(a1, a2, rho)
            if not np.isfinite(kreq):
                record(probe, None, {}, "min alpha <= 1/2")
                continue
            k = (1 + margin) * kreq
            gains = Gains(k=(k, k, k), alpha1=a1, alpha2=a2, K_lambda=paper.K_lambda)
            tau0 = problem.tau0(gains)
            say(f"alpha1={np.round(a1, 3).tolist()} alpha2={np.round(a2, 3).tolist()}: rho={rho:.3g}, "
                f"k_req={kreq:.3g}, tau(0)={tau0:.3g}")
            if max_peak_torque is not None and tau0 > max_peak_torque:
                record(gains, None, {"tau0": tau0}, f"tau(0) = {tau0:.3g} > budget {max_peak_torque:g}")
                continue
            cert = problem.certify(gains, certificate)
            k_need = cert.info.get("k_needed", float("inf")) if not cert.valid else float("inf")
            if not cert.valid and np.isfinite(k_need) and k_need > k:
                # (29) at ||z(t0)|| is the paper's condition; the certificate needs rho on the ball that
                # holds the whole sublevel set of V(z0): retry with that k
                k = (1 + margin) * k_need
                gains = Gains(k=(k, k, k), alpha1=a1, alpha2=a2, K_lambda=paper.K_lambda)
                tau0 = problem.tau0(gains)
                if max_peak_torque is not None and tau0 > max_peak_torque:
                    record(gains, cert, {"tau0": tau0}, f"tau(0) = {tau0:.3g} > budget {max_peak_torque:g}")
                    continue
                cert = problem.certify(gains, certificate)
            ev = problem.evaluate(gains) if cert.valid else {"tau0": tau0}
            record(gains, cert, ev)
    else:
        base = gains_to_log(paper)
        cands = [base] + [base + rng.normal(0, 1.0, 10) for _ in range(n_random)]
        for th in cands:
            if time.perf_counter() - t_start > time_limit:
                break
            gains = gains_from_log(th)
            ev = problem.evaluate(gains)
            if not within_budget(ev):
                record(gains, None, ev, ev.get("refused") or "over budget")
                continue
            cert = problem.certify(gains, certificate)
            record(gains, cert, ev)
            say(f"candidate {len(history)}: valid={cert.valid} eps3={cert.eps3:.3g} ({cert.reason[:80]})")
    ok = [h for h in history if h["valid"] and h["eps3"] < np.inf and h["peak_tau"] is not None
          and (max_peak_torque is None or h["peak_tau"] <= max_peak_torque) and not h["refused"]]
    prov = {"method": f"bound-driven ({certificate})", "certificate": certificate, "margin": margin,
            "max_peak_torque": max_peak_torque, "seed": seed, "problem": problem.describe(),
            "bounds": "sampled bound constants (casmm.lyapunov), see certificate method"}
    wall = time.perf_counter() - t_start
    if ok:
        best = min(ok, key=lambda h: h["eps3"])
        g = Gains.from_dict(best["gains"])
        return TuneResult(g, best["eps3"], "certified", prov["method"], wall, metrics=problem.evaluate(g),
                          certificate=best, history=history, provenance=prov)
    certified = [h for h in history if h["valid"]]
    if certified:
        # certified, but not trustworthy in simulation (RK4 refused) or over the budget
        closest = min(certified, key=lambda h: h["eps3"])
        why = closest["refused"] or (f"simulated peak torque {closest['peak_tau']:.3g} N m over the budget"
                                     if closest["peak_tau"] is not None else "over the budget")
        status = (f"infeasible within the budget: '{certificate}' certifies eps3 = {closest['eps3']:.3g} m only "
                  f"with k = {closest['gains']['k'][0]:.3g} (tau(0) = {closest['tau0']:.3g} N m); {why[:160]}")
    else:
        closest = min(history, key=lambda h: (h["tau0"] if h["tau0"] is not None else np.inf)) if history else None
        reasons = sorted({(h["refused"] or h["reason"])[:120] for h in history if (h["refused"] or h["reason"])})[:4]
        status = (f"infeasible: no gain set tried is certified by '{certificate}'"
                  + (f" within the budget {max_peak_torque:g} N m" if max_peak_torque is not None else "")
                  + (f" ({len(history)} tried; reasons: {'; '.join(reasons)})" if history else ""))
    g = Gains.from_dict(closest["gains"]) if closest else paper
    return TuneResult(g, float("inf"), status, prov["method"], wall, certificate=closest or {}, history=history,
                      provenance=prov)


# ====================================================================== simulation-driven
def tracking_objective(loop, weights: dict | None = None, reference: dict | None = None, n_steps: int | None = None,
                       smooth: float = 1e-3, temperature: float = 1.0) -> ca.Function:
    """``J(theta) -> (J, dJ/dtheta, smax_tau, dsmax/dtheta)`` over ``theta = log(g)``, exact (CasADi reverse AD).

    ``J = sum_m w_m metric_m / reference_m`` with ``metric`` in ``rmse_x, rmse_y, rmse_z, rmse_f``
    (as in :func:`casmm.metrics.compute_metrics`), ``tv`` (sum over the four torques of
    ``sum sqrt(dtau^2 + smooth^2) - smooth``) and ``tec`` (``sum sqrt((tau nu)^2 + smooth^2) - smooth``
    times dt): |.| is smoothed by ``smooth`` so the gradient exists. ``smax_tau`` is the
    log-sum-exp over all samples of |tau| with ``temperature`` (an upper bound of the peak torque,
    within ``temperature * log(4 N)``). ``n_steps`` (default the whole horizon) maps the loop's step
    Function over fewer steps (for tests).
    """
    from casmm.simulate import OUTPUTS

    weights = {**{m: 1.0 for m in _METRICS}, **(weights or {})}
    unknown = set(weights) - set(_METRICS)
    if unknown:
        raise ValueError(f"weights: unknown metric(s) {sorted(unknown)}; expected {list(_METRICS)}")
    reference = reference or {m: 1.0 for m in _METRICS}
    sc = loop.scenario
    N = sc.n_steps if n_steps is None else int(n_steps)
    F = loop.horizon if N == sc.n_steps else loop.step.mapaccum(f"casmm_horizon_{N}", N)
    inp = loop.inputs()
    th = ca.MX.sym("theta", loop.controller.n_g)
    g = ca.exp(th)
    res = F(inp["x0"], inp["t"][:, :N], ca.repmat(g, 1, N), inp["p_ctrl"], inp["p_plant"], inp["scales"])
    o = dict(zip(["x_next"] + [n for n, _ in OUTPUTS], res))
    err = o["X_d"] - o["X_T"]
    rm = ca.sqrt(ca.sum2(err ** 2) / N + 1e-30)                      # X_T order (y, z, x)
    ef = o["lambda_d"] - o["lambda_h"]
    met = {"rmse_x": rm[2], "rmse_y": rm[0], "rmse_z": rm[1], "rmse_f": ca.sqrt(ca.sum2(ef ** 2) / N + 1e-30)}
    dtau = o["tau"][:, 1:] - o["tau"][:, :-1]
    met["tv"] = ca.sum1(ca.sum2(ca.sqrt(dtau ** 2 + smooth ** 2) - smooth))
    met["tec"] = ca.sum1(ca.sum2(ca.sqrt((o["tau"] * o["nu"]) ** 2 + smooth ** 2) - smooth)) * sc.dt
    J = sum(weights[m] * met[m] / reference[m] for m in _METRICS if weights[m])
    at = ca.sqrt(o["tau"] ** 2 + smooth ** 2)
    amax = ca.mmax(at)
    smax = amax + temperature * ca.log(ca.sum1(ca.sum2(ca.exp((at - amax) / temperature))))
    return ca.Function("tracking_objective", [th], [J, ca.gradient(J, th), smax, ca.gradient(smax, th),
                                                    ca.vertcat(*[met[m] for m in _METRICS])],
                       ["theta"], ["J", "dJ", "smax", "dsmax", "metrics"])


def tune_tracking(problem: RobotProblem, weights: dict | None = None, max_peak_torque: float | None = None,
                  certificate: str | None = None, x0: Gains | None = None, method: str = "slsqp",
                  time_limit: float = 120.0, max_iter: int = 30, baseline: bool = True, seed: int = 0,
                  fixed=("K_lambda",), span: float | None = 100.0, progress=None) -> dict:
    """Simulation-driven tuning with exact gradients, and a derivative-free baseline at equal wall time.

    Minimises ``J(theta)`` (:func:`tracking_objective`, normalised by the metrics of ``x0`` — by
    default the paper's gains — so ``J(x0) = sum of weights``) summed over the problem's scenarios,
    subject to ``smax_tau <= max_peak_torque`` (smooth upper bound of the peak torque) by SLSQP with
    exact gradients (``method="ipopt"`` uses IPOPT with the same gradients and a limited-memory
    Hessian). Every iterate that would improve the best one is first simulated by
    :meth:`RobotProblem.evaluate`, which refuses RK4-unstable gain sets; a refused iterate never
    becomes the answer (the best accepted one is kept; the refused ones are listed in the
    provenance under ``rejected_iterates``). ``fixed`` gains stay at ``x0``
    (K_lambda barely enters free motion and is fixed by default). The baseline is Nelder-Mead on
    the same objective (penalised budget) stopped at the gradient run's wall time. ``span``
    confines the search to gains within ``[x0 / span, x0 * span]`` (None: the global log-bounds
    1e-3 .. 1e7): a tuning search, not a global one — far from x0 most steps leave the region
    where RK4 at the scenario's step is stable, and each such step costs a wasted line search.
    With ``certificate``, the final gains must be certified by it; if not, the result says so.
    """
    from scipy.optimize import minimize

    from casmm.lyapunov import closed_loop

    say = progress or (lambda msg: None)
    x0 = x0 or Gains.paper()
    names = RobustController().gain_names
    free = np.array([not any(n.startswith(f) for f in fixed) for n in names])
    th0 = gains_to_log(x0)
    ref_ev = problem.evaluate(x0)
    if ref_ev["refused"]:
        raise ValueError(f"x0: the starting gains are refused ({ref_ev['refused']})")
    refs = {sc.name: {m: max(ref_ev["per_scenario"][sc.name][m], 1e-12) for m in _METRICS}
            for sc in problem.scenarios}
    funs = [tracking_objective(closed_loop(sc, problem.options), weights, refs[sc.name]) for sc in problem.scenarios]
    n_sc = len(funs)
    backend = getattr(problem, "backend", "vm")
    if backend == "compiled" and method == "slsqp":
        # value and gradient in one generated-C call (the reverse sweep stays a loop in C);
        # IPOPT differentiates the objective symbolically again, so it keeps the VM Functions
        from casmm.compiled import compile_function

        say("compiling the tracking objective and its gradient (cached on disk afterwards)")
        funs = [compile_function(f, with_derivatives=False) for f in funs]

    def full(x):
        th = th0.copy()
        th[free] = x
        return th

    cache = {}

    def fg(x):
        key = tuple(np.round(x, 14))
        if key not in cache:
            th = full(x)
            J, dJ, smax, dS = 0.0, np.zeros(th.size), -np.inf, np.zeros(th.size)
            for f in funs:
                out = f(th)
                J = J + float(out[0]) / n_sc
                dJ = dJ + np.asarray(out[1]).ravel() / n_sc
                if float(out[2]) > smax:
                    smax, dS = float(out[2]), np.asarray(out[3]).ravel()
            if not (np.isfinite(J) and np.isfinite(smax) and np.all(np.isfinite(dJ)) and np.all(np.isfinite(dS))):
                # the step left the region where the closed loop (or RK4 at 1 ms) is stable: a large
                # value sends the line search back; such iterates are refused by evaluate() anyway
                J, dJ, smax, dS = 1e3, np.zeros(th.size), 1e9, np.zeros(th.size)
            cache[key] = (J, dJ[free], smax, dS[free])
        return cache[key]

    t_start = time.perf_counter()
    hist = []

    last = {"x": th0[free].copy(), "J": fg(th0[free])[0]}
    rejected = []

    def cb(x):
        J, _, smax, _ = fg(x)
        hist.append({"t": time.perf_counter() - t_start, "J": J, "smax": smax})
        within = max_peak_torque is None or smax <= max_peak_torque * (1 + 1e-6)
        note = ""
        if J < last["J"] and within:
            # keep the best *accepted* iterate, not the last one: the objective cannot see RK4's
            # stability margin (a marginally unstable run stays finite), so an improving iterate
            # is simulated and checked by evaluate() before it may become the answer
            why = problem.evaluate(gains_from_log(full(x)))["refused"]
            if why:
                rejected.append({"J": J, "reason": why})
                note = f"  [rejected: {why[:90]}]"
            else:
                last.update(x=np.array(x, float), J=J)
        say(f"  iter {len(hist)}: J = {J:.4f}, smooth peak torque {smax:.1f} N m "
            f"({time.perf_counter() - t_start:.0f} s){note}")
        if time.perf_counter() - t_start > time_limit:
            raise _TimeUp

    if span is not None and not span > 1:
        raise ValueError(f"span: expected a factor > 1 (or None), got {span!r}")
    lo = np.full(int(free.sum()), LOG_BOUNDS[0])
    hi = np.full(int(free.sum()), LOG_BOUNDS[1])
    if span is not None:
        lo = np.maximum(lo, th0[free] - math.log(span))
        hi = np.minimum(hi, th0[free] + math.log(span))
    bounds = list(zip(lo, hi))
    cons = []
    if max_peak_torque is not None:
        cons = [{"type": "ineq", "fun": lambda x: (max_peak_torque - fg(x)[2]) / max_peak_torque,
                 "jac": lambda x: -fg(x)[3] / max_peak_torque}]
    x_start = th0[free]
    say(f"gradient search ({method}, exact gradients through the closed-loop mapaccum)")
    if method == "slsqp":
        try:
            res = minimize(lambda x: fg(x)[0], x_start, jac=lambda x: fg(x)[1], method="SLSQP", bounds=bounds,
                           constraints=cons, callback=cb, options={"maxiter": max_iter, "ftol": 1e-6})
            cb(res.x) if not hist or not np.allclose(res.x, last["x"]) else None
        except _TimeUp:
            pass
        x_best = last["x"]
    elif method == "ipopt":
        xs = ca.MX.sym("x", int(free.sum()))
        # IPOPT through a callback-free formulation: the objective Functions with theta = full(x)
        th_sym = ca.MX(th0)
        th_sym[np.flatnonzero(free).tolist()] = xs
        Jsym = sum(f(th_sym)[0] for f in funs) / n_sc
        smax_sym = ca.mmax(ca.vertcat(*[f(th_sym)[2] for f in funs]))
        nlp = {"x": xs, "f": Jsym, "g": smax_sym if max_peak_torque is not None else ca.MX(0)}
        S = ca.nlpsol("tune", "ipopt", nlp, {"ipopt.hessian_approximation": "limited-memory",
                                              "ipopt.max_iter": max_iter, "ipopt.print_level": 0, "print_time": False,
                                              "ipopt.max_cpu_time": time_limit, "error_on_fail": False})
        sol = S(x0=x_start, lbx=lo, ubx=hi, ubg=max_peak_torque if max_peak_torque else 0)
        try:
            cb(np.asarray(sol["x"]).ravel())
        except _TimeUp:
            pass
        x_best = last["x"]
    else:
        raise ValueError(f"method: expected slsqp or ipopt, got {method!r}")
    wall_grad = time.perf_counter() - t_start
    g_best = gains_from_log(full(x_best))
    ev = problem.evaluate(g_best)
    status = "ok"
    if ev["refused"]:
        status = f"refused: {ev['refused']}; returning the starting gains"
        g_best, ev = x0, ref_ev
    over = max_peak_torque is not None and ev["peak_tau"] > max_peak_torque
    if over:
        status = f"over budget: simulated peak torque {ev['peak_tau']:.1f} > {max_peak_torque:g} N m"
    cert = None
    if certificate is not None:
        cert = problem.certify(g_best, certificate)
        if not cert.valid:
            status = (f"not certified: '{certificate}' does not certify the tuned gains ({cert.reason[:160]}); "
                      "no gain set reachable by this search was certified")
    J_best = fg(gains_to_log(g_best)[free])[0]
    out = {"gradient": TuneResult(g_best, J_best, status, f"tracking ({method}, exact gradients)", wall_grad,
                                  metrics=ev, certificate=cert.to_dict() if cert else {}, history=hist,
                                  provenance={"method": method, "weights": weights, "max_peak_torque": max_peak_torque,
                                              "certificate": certificate, "seed": seed, "x0": x0.to_dict(),
                                              "span": span, "rejected_iterates": rejected,
                                              "problem": problem.describe(), "normalised_by": "metrics of x0",
                                              "objective_backend": backend if method == "slsqp" else "vm",
                                              "fixed": list(fixed)})}
    if baseline:
        say(f"derivative-free baseline (Nelder-Mead) for the same {wall_grad:.0f} s")
        t_b = time.perf_counter()
        hist_b = []
        best = {"x": x_start, "J": np.inf}

        def pen(x):
            if time.perf_counter() - t_b > wall_grad:
                raise _TimeUp
            ev_b = problem.evaluate(gains_from_log(full(x)))
            if ev_b["refused"]:
                val = 1e6
            else:
                val = float(np.mean([sum(_w(weights, m) * ev_b["per_scenario"][s][m] / refs[s][m] for m in _METRICS)
                                     for s in refs]))
                if max_peak_torque is not None:
                    val += 100.0 * max(0.0, ev_b["peak_tau"] / max_peak_torque - 1.0)
            hist_b.append({"t": time.perf_counter() - t_b, "J": val})
            if val < best["J"]:
                best.update(x=np.array(x, float), J=val)
            return val

        rng = np.random.default_rng(seed)
        simplex = np.vstack([x_start] + [x_start + 0.3 * rng.standard_normal(x_start.size)
                                         for _ in range(x_start.size)])
        try:
            minimize(pen, x_start, method="Nelder-Mead", bounds=bounds, options={"initial_simplex": simplex, "maxfev": 100000,
                                                                  "xatol": 1e-4, "fatol": 1e-6})
        except _TimeUp:
            pass
        g_b = gains_from_log(full(best["x"]))
        ev_b = problem.evaluate(g_b)
        out["baseline"] = TuneResult(g_b, float(best["J"]), "ok" if not ev_b["refused"] else "refused",
                                     "tracking (Nelder-Mead, derivative-free)", time.perf_counter() - t_b,
                                     metrics=ev_b, history=hist_b,
                                     provenance={"method": "nelder-mead", "seed": seed, "wall_limit_s": wall_grad,
                                                 "x0": x0.to_dict(), "n_evaluations": len(hist_b)})
    return out


class _TimeUp(Exception):
    pass


def _w(weights, m):
    return 1.0 if not weights or m not in weights else float(weights[m])
