"""Certificates of ultimate boundedness for the robust controller, from the paper's to less conservative ones.

Three certificates, each reporting ``valid``, ``eps1, eps2, eps3`` of (28)
(``||u_d - u|| <= eps1 exp(-eps2 t) + eps3``) and ``domain_ok``: the
invariant set it claims lies inside the ball ``||z|| <= s`` on which its
bound constants (rho, or the remainder bound, N_d, the M_ST eigenvalues)
were estimated by :mod:`casmm.lyapunov`. A certificate is ``valid`` only
if its decrease condition holds *and* ``domain_ok``.

``analytic``
    (29) and (38) as printed (docs/theory.md): ``sigma > 0``,
    ``k_min >= 2 rho(s)^2 / sigma`` and the sublevel set of V through
    ``z(t0)`` and the ultimate level inside the ball of radius ``s``.
``sdp``
    the paper's structure ``V = 1/2 xi' P xi + 1/2 r' M_ST r``,
    ``xi = [e0; e1]``, ``P >= I`` free; sector bound ``||Ntil|| <= rho ||z||``
    and ``||N_d|| <= Nd`` by the S-procedure, ``M_ST`` by its eigenvalue
    range, decay rate by bisection, eps3 minimised over the decay rate.
    ``P = I`` with multipliers ``1/k_min`` is feasible whenever (29) holds,
    so this certificate is never worse than ``analytic``.
``linear-exact``
    ``V = z' P z`` (any P > 0) for the closed-loop z-dynamics
    ``z' = A(t, q) z + f_nl + f0`` of free motion: the linear part
    ``A = dz'/dz`` at ``z = 0`` is exact (CasADi) on a grid of times and
    admissible configurations (an LTV family, one LMI per grid point, common
    P), the S-procedure only bounds the remainder ``||f_nl|| <= rho_nl ||z||``
    and the forcing ``||f0|| = ||M_ST^-1 N_d|| <= w``. Domain containment is a
    constraint of the SDP.

What none of them covers: the contact phase. In contact the force loop
cancels the ``-k_3 r_3^2`` term exactly and the constrained error channel is
frozen (docs/theory.md, "The term the paper drops"), so all three certify the
free-motion dynamics (the paper's (18) with ``lambda = 0``, where (33) holds
exactly) over the whole time axis, and say so in ``covers_contact``.
Grid-based and sampled constants make them *sampled* certificates (the
``method`` field), not proofs.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from casmm.lyapunov import (BoundCurves, ConfigurationRegion, _gp, _jsonable, condition29, error_model, sigma,
                            u_error_gain, ultimate_bounds)
from casmm.params import RobotParams
from casmm.control.gains import Gains
from casmm.scenario import Scenario

__all__ = ["Certificate", "CERTIFICATES", "certificate_analytic", "certificate_sdp", "certificate_linear_exact",
           "sdp_decrease_lmi", "ltv_family", "reference_jumps", "run_certificate", "decrease_check"]

#: Certificate names accepted by :func:`run_certificate` and the CLI.
CERTIFICATES = ("analytic", "sdp", "linear-exact")

#: Eigenvalue tolerance of an LMI accepted from the conic solver, relative to the largest
#: entry of the matrix: Clarabel's default feasibility tolerance is 1e-8 on scaled data.
LMI_TOL = 1e-7


@dataclass
class Certificate:
    """Result of one certificate (see module docstring)."""

    name: str
    valid: bool
    eps1: float
    eps2: float
    eps3: float
    domain_ok: bool
    decay: float = float("nan")
    radius: float = float("nan")
    s: float = float("nan")
    reason: str = ""
    method: str = ""
    covers_contact: bool = False
    P: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    def to_dict(self, full: bool = False) -> dict:
        d = {"valid": bool(self.valid), "eps1": self.eps1, "eps2": self.eps2, "eps3": self.eps3,
             "domain_ok": bool(self.domain_ok), "decay_rate": self.decay, "invariant_radius": self.radius,
             "ball_radius": self.s, "reason": self.reason, "method": self.method,
             "covers_contact": self.covers_contact}
        if full:
            d["info"] = self.info
            d["P"] = None if self.P is None else np.asarray(self.P).tolist()
        return _jsonable(d)


def _invalid(name, reason, method="", **kw):
    return Certificate(name=name, valid=False, eps1=float("inf"), eps2=0.0, eps3=float("inf"), domain_ok=False,
                       reason=reason, method=method, **kw)


def _radii(curves: BoundCurves, z0norm: float):
    return [float(s) for s in curves.s if s >= z0norm * (1 - 1e-12)]


# ====================================================================== 1. analytic
def certificate_analytic(gains: Gains, curves: BoundCurves, z0: np.ndarray, V0: float) -> Certificate:
    """(29) and (38) as printed, on the smallest grid ball that contains the claimed invariant set.

    For each radius ``s >= ||z0||`` with ``lambda1, lambda2, rho, N_d`` estimated on that ball:
    (29) at ``rho(s)``, then ``R = sqrt(max(V0, V_inf) / lambda1) <= s`` (the sublevel set
    ``{V <= max(V0, V_inf)}`` lies in ``||z|| <= R``). The paper evaluates rho at
    ``||z(t0)||`` only; that is reported as ``info["paper_condition29"]``.
    """
    z0n = float(np.linalg.norm(z0))
    paper = condition29(gains, curves.rho(z0n))
    best = None
    reasons = []
    for s in _radii(curves, z0n):
        lam1, lam2 = curves.lambdas(s)
        c29 = condition29(gains, curves.rho(s))
        ub = ultimate_bounds(gains, lam1, lam2, curves.at("Nd", s), V0)
        if not c29["satisfied"]:
            reasons.append(f"s={s:.3g}: {c29['reason']}")
            continue
        R = math.sqrt(max(V0, ub["V_inf"]) / lam1)
        if R > s:
            reasons.append(f"s={s:.3g}: invariant radius {R:.3g} > s")
            continue
        cert = Certificate("analytic", True, ub["eps1"], ub["eps2"], ub["eps3"], True, decay=ub["gamma"],
                           radius=R, s=s, reason="(29) holds on the ball containing the invariant set",
                           method=curves.method, info={"paper_condition29": paper, "lambda1": lam1,
                                                       "lambda2": lam2, "rho": curves.rho(s), "Nd": curves.at("Nd", s),
                                                       "m_lo": curves.at("m_lo", s),
                                                       "level": max(V0, ub["V_inf"]), "V_inf": ub["V_inf"]})
        if best is None or cert.eps3 < best.eps3:
            best = cert
    if best is not None:
        return best
    # the smallest k that would make it valid for these alphas: on the smallest ball that holds the
    # sublevel set of V0 (V_inf -> 0 as k grows), (29) at that ball's rho
    k_needed = float("inf")
    for s in _radii(curves, z0n):
        lam1, _ = curves.lambdas(s)
        if math.sqrt(V0 / lam1) <= s:
            from casmm.lyapunov import k_required_29

            k_needed = k_required_29(gains.alpha1, gains.alpha2, curves.rho(s))
            break
    s0 = _radii(curves, z0n)
    s0 = s0[0] if s0 else float("nan")
    lam1, lam2 = curves.lambdas(s0) if s0 == s0 else (float("nan"), float("nan"))
    ub = ultimate_bounds(gains, lam1, lam2, curves.at("Nd", s0), V0) if s0 == s0 else {}
    first = reasons[0] if reasons else "no estimated ball contains z(t0)"
    return Certificate("analytic", False, float("inf"), 0.0, float("inf"), False, decay=ub.get("gamma", float("nan")),
                       s=s0, reason=first, method=curves.method,
                       info={"paper_condition29": paper, "tried": reasons[:6], "lambda1": lam1, "lambda2": lam2,
                             "k_needed": k_needed, "formula_values_if_29_held": ub})


# ====================================================================== 2. SDP with the paper's structure
def _ab_blocks(gains):
    a1, a2 = np.diag(gains.alpha1), np.diag(gains.alpha2)
    I3 = np.eye(3)
    A = np.block([[-a1, I3], [np.zeros((3, 3)), -a2]])            # xi' = A xi + B r
    B = np.vstack([np.zeros((3, 3)), I3])
    E1 = np.hstack([np.zeros((3, 3)), I3])                       # e1 = E1 xi
    Cu = np.hstack([-a1, I3])                                    # u_d - u = e0' = Cu xi
    return A, B, E1, Cu


def sdp_decrease_lmi(P, gains: Gains, rho: float, m_hi: float, gamma: float, tau1, tau2):
    """The 15 x 15 matrix whose negative semidefiniteness gives ``V' + gamma V <= tau2 Nd^2``.

    Quadratic form in ``w = [xi (6); r (3); n (3); d (3)]`` with ``n = Ntil``, ``d = N_d``:
    ``V' = xi'P(A xi + B r) - r'e1 - r'k r + r'n + r'd``, plus ``gamma V`` with
    ``r'M r <= m_hi ||r||^2``, plus the S-procedure terms ``tau1 (rho^2 ||z||^2 - ||n||^2)`` and
    ``-tau2 ||d||^2``. Works with numpy arrays or cvxpy expressions for ``P, tau1, tau2``.
    """
    import cvxpy as cp

    A, B, E1, _ = _ab_blocks(gains)
    K = np.diag(gains.k)
    numeric = isinstance(P, np.ndarray)
    bmat = np.block if numeric else cp.bmat
    I3, Z3, Z63 = np.eye(3), np.zeros((3, 3)), np.zeros((6, 3))
    PA = P @ A
    XX = 0.5 * (PA + PA.T) + 0.5 * gamma * P + tau1 * rho ** 2 * np.eye(6)
    XR = 0.5 * (P @ B - E1.T)
    RR = -K + 0.5 * gamma * m_hi * I3 + tau1 * rho ** 2 * I3
    rows = [[XX, XR, Z63, Z63],
            [XR.T, RR, 0.5 * I3, 0.5 * I3],
            [Z63.T, 0.5 * I3, -tau1 * I3, Z3],
            [Z63.T, 0.5 * I3, Z3, -tau2 * I3]]
    return bmat(rows)


def _solve(prob, verbose=False):
    """Solve with Clarabel; SCS only if Clarabel fails outright (not when it proves infeasibility)."""
    import warnings

    import cvxpy as cp

    for solver in ("CLARABEL", "SCS"):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                prob.solve(solver=solver, verbose=verbose)
        except (cp.error.SolverError, ValueError, ArithmeticError):
            continue
        if prob.status in ("optimal", "optimal_inaccurate", "infeasible", "infeasible_inaccurate", "unbounded"):
            return prob.status
    return prob.status or "solver_error"


def _sdp_verified(P, gains, rho, m_hi, m_lo, gamma, tau1, tau2, s, xi0, r0, M0, Nd) -> tuple[bool, float]:
    """Re-check a solver's answer in floating point: the LMI, ``P >= I`` and the domain."""
    Phi = sdp_decrease_lmi(P, gains, rho, m_hi, gamma, tau1, tau2)
    Phi = 0.5 * (Phi + Phi.T)
    scale = max(1.0, float(np.abs(Phi).max()))
    lmi = float(np.linalg.eigvalsh(Phi).max()) <= LMI_TOL * scale
    pI = float(np.linalg.eigvalsh(P).min()) >= 1 - LMI_TOL * max(1.0, float(np.abs(P).max()))
    V0 = 0.5 * float(xi0 @ P @ xi0) + 0.5 * float(r0 @ M0 @ r0)
    V_inf = tau2 * Nd ** 2 / gamma
    R = math.sqrt(2 * max(V0, V_inf) / min(float(np.linalg.eigvalsh(P).min()), m_lo))
    return bool(lmi and pI), R


def certificate_sdp(gains: Gains, curves: BoundCurves, z0: np.ndarray, M0: np.ndarray, n_bisect: int = 10,
                    n_gamma: int = 5, max_radii: int = 3) -> Certificate:
    """SDP certificate with the paper's structure (see module docstring).

    For each grid radius ``s >= ||z0||`` (the ``max_radii`` smallest): the necessary condition
    ``k_min >= rho(s)`` (the 2 x 2 block of the LMI on ``(r_i, n_i)`` needs
    ``max_tau (k tau - rho^2 tau^2) = k^2 / (4 rho^2) >= 1/4``), then bisection on the decay rate
    ``gamma`` for feasibility of (decrease LMI, ``P >= I``, domain ``{V <= c} in ||z|| <= s``),
    then eps3 minimised over ``n_gamma`` rates in ``(0, gamma_max]`` (including the analytic
    ``sigma / (2 lambda2)``). Objective: min ``tau2`` (the ultimate level is
    ``V_inf = tau2 Nd^2 / gamma``). Every solver answer is re-checked in floating point
    (:func:`_sdp_verified`); an answer that fails the check counts as infeasible.
    """
    import cvxpy as cp

    t0 = time.perf_counter()
    _, _, _, Cu = _ab_blocks(gains)
    z0 = np.asarray(z0, float)
    xi0, r0 = z0[:6], z0[6:]
    best, tried = None, []
    for s in _radii(curves, float(np.linalg.norm(z0)))[:max_radii]:
        rho, Nd = curves.rho(s), curves.at("Nd", s)
        m_lo, m_hi = curves.at("m_lo", s), curves.at("m_hi", s)
        if not (np.isfinite(rho) and np.isfinite(Nd) and m_lo > 0):
            tried.append(f"s={s:.3g}: bounds not estimated")
            continue
        if min(gains.k) < rho:
            tried.append(f"s={s:.3g}: infeasible, k_min = {min(gains.k):.4g} < rho = {rho:.4g} (necessary for "
                         "the S-procedure block on r)")
            continue
        P = cp.Variable((6, 6), symmetric=True)
        tau1, tau2, c = cp.Variable(nonneg=True), cp.Variable(nonneg=True), cp.Variable(nonneg=True)
        gam = cp.Parameter(nonneg=True)
        inv_g = cp.Parameter(nonneg=True)
        Phi = sdp_decrease_lmi(P, gains, rho, m_hi, gam, tau1, tau2)
        V0 = 0.5 * cp.quad_form(xi0, P) + 0.5 * float(r0 @ M0 @ r0)
        dec = [0.5 * (Phi + Phi.T) << 0, P >> np.eye(6)]
        prob_dec = cp.Problem(cp.Minimize(tau2), dec)
        prob = cp.Problem(cp.Minimize(tau2), dec + [c >= V0, c >= tau2 * Nd ** 2 * inv_g,
                                                      P >> (2 * c / s ** 2) * np.eye(6), m_lo >= 2 * c / s ** 2])

        def feasible(g, with_domain=True):
            gam.value, inv_g.value = g, 1.0 / g
            pr = prob if with_domain else prob_dec
            if _solve(pr) not in ("optimal", "optimal_inaccurate") or P.value is None:
                return None
            ok, R = _sdp_verified(np.asarray(P.value), gains, rho, m_hi, m_lo, g, float(tau1.value),
                                  float(tau2.value), s, xi0, r0, M0, Nd)
            return (np.asarray(P.value), float(tau1.value), float(tau2.value), R) if ok else None

        # the decrease LMI alone is monotone in gamma: bisection for its largest decay rate; the
        # domain (the ultimate level tau2 Nd^2 / gamma must fit the ball) then fails for small gamma
        g_hi = max(1e-6, 2 * float(min(np.asarray(gains.alpha1) + np.asarray(gains.alpha2))))
        if feasible(1e-9, with_domain=False) is None:
            tried.append(f"s={s:.3g}: decrease LMI infeasible for every decay rate")
            continue
        g_lo = 1e-9
        for _ in range(n_bisect):
            g = math.sqrt(g_lo * g_hi) if g_lo < 1e-3 * g_hi else 0.5 * (g_lo + g_hi)
            if feasible(g, with_domain=False) is not None:
                g_lo = g
            else:
                g_hi = g
        sg = sigma(gains)
        lam2 = curves.lambdas(s)[1]
        cands = list(g_lo * np.geomspace(1e-3, 1, n_gamma))
        if sg > 0 and sg / (2 * lam2) <= g_lo:
            cands.append(sg / (2 * lam2))
        for g in cands:
            res = feasible(g)
            if res is None:
                continue
            Pv, t1, t2, R = res
            lu = float(np.linalg.eigvalsh(Cu @ np.linalg.inv(Pv) @ Cu.T).max())
            V_inf = t2 * Nd ** 2 / g
            V0v = 0.5 * float(xi0 @ Pv @ xi0) + 0.5 * float(r0 @ M0 @ r0)
            ok = R <= s * (1 + 1e-6)
            cert = Certificate("sdp", ok, math.sqrt(2 * V0v * lu), g / 2, math.sqrt(2 * V_inf * lu), ok, decay=g,
                               radius=R, s=s, method=curves.method, P=Pv,
                               reason="decrease LMI feasible (re-checked), invariant set inside the ball",
                               info={"gamma_max": g_lo, "tau1": t1, "tau2": t2, "rho": rho, "Nd": Nd, "m_lo": m_lo,
                                     "m_hi": m_hi, "V_inf": V_inf, "level": max(V0v, V_inf)})
            if ok and (best is None or cert.eps3 < best.eps3):
                best = cert
        if best is None:
            tried.append(f"s={s:.3g}: decrease LMI feasible up to gamma = {g_lo:.3g}, but no decay rate keeps "
                         "the invariant set inside the ball")
        else:
            break          # radii increase and so do the bounds estimated on them
    if best is not None:
        best.info["wall_s"] = time.perf_counter() - t0
        return best
    return _invalid("sdp", tried[0] if tried else "no estimated ball contains z(t0)", curves.method,
                    info={"tried": tried[:6], "wall_s": time.perf_counter() - t0})


# ====================================================================== 3. linear part exact
def reference_jumps(gains: Gains, scenario: Scenario) -> list[tuple[float, np.ndarray]]:
    """Jumps of ``z`` at the trajectory switches: the Table 3 reference is not C1 (docs/scenario.md).

    ``e0`` is continuous; ``e1 = e0' + a1 e0`` jumps by ``Delta u_d`` and
    ``r`` by ``Delta u_d' + (a1 + a2) Delta u_d`` (one-sided limits of the trajectory Function).
    """
    em = error_model(scenario)
    tr = scenario.trajectory
    a12 = np.asarray(gains.alpha1) + np.asarray(gains.alpha2)
    out = []
    for ts in (tr.T1, tr.T2):
        before = em.reference([ts - 1e-9])
        after = em.reference([ts])
        du = np.asarray(after["u_d"]) - np.asarray(before["u_d"])
        dud = np.asarray(after["udot_d"]) - np.asarray(before["udot_d"])
        out.append((float(ts), np.r_[np.zeros(3), du, dud + a12 * du]))
    return out


def _center_configs(gains, scenario, region, t, z, params):
    em = error_model(scenario)
    g, p, _ = _gp(gains, params, scenario)
    q, res = em.project_to_fiber(region.center(t), t, z, g, p)
    ok = (res < 1e-9) & region.inside(q, t)
    return q, ok


def _phi(P, gains, L, M):
    """Decrease form of the linear part for ``V = 1/2 xi'P xi + 1/2 r'M r``: ``V'_lin = z' Phi z``.

    ``V' = xi'P(A xi + B r) + r'(Ntil - e1 - k r + N_d)`` and ``Ntil = L z + Ntil_nl``; works with
    numpy arrays (batched over a leading axis of ``L``) or a cvxpy ``P``.
    """
    A, B, E1, _ = _ab_blocks(gains)
    K = np.diag(gains.k)
    Lx, Lr = L[..., :6], L[..., 6:]
    if isinstance(P, np.ndarray):
        PA = P @ A
        XX = np.broadcast_to(0.5 * (PA + PA.T), L.shape[:-2] + (6, 6))
        XR = 0.5 * (P @ B - E1.T + np.swapaxes(Lx, -1, -2))
        RR = 0.5 * (Lr + np.swapaxes(Lr, -1, -2)) - K
        top = np.concatenate([XX, XR], axis=-1)
        bot = np.concatenate([np.swapaxes(XR, -1, -2), RR], axis=-1)
        return np.concatenate([top, bot], axis=-2)
    import cvxpy as cp

    PA = P @ A
    XR = 0.5 * (P @ B - E1.T + Lx.T)
    RR = 0.5 * (Lr + Lr.T) - K
    return cp.bmat([[0.5 * (PA + PA.T), XR], [XR.T, RR]])


def _W(P, M):
    """``V = z' W z`` with ``W = blkdiag(P/2, M/2)`` (batched over ``M``)."""
    n = M.shape[0]
    W = np.zeros((n, 9, 9))
    W[:, :6, :6] = 0.5 * P
    W[:, 6:, 6:] = 0.5 * M
    return W


def _gen_min_eig(F, W):
    """``lambda_min(F, W)`` for symmetric F and SPD W (batched)."""
    Li = np.linalg.inv(np.linalg.cholesky(W))
    G = np.einsum("nij,njk,nlk->nil", Li, F, Li)
    return np.linalg.eigvalsh(0.5 * (G + np.swapaxes(G, 1, 2)))[:, 0]


def ltv_family(gains: Gains, scenario: Scenario, region: ConfigurationRegion, t: np.ndarray, radius,
               params: RobotParams | None = None, corners: bool = False) -> dict:
    """Exact linear parts ``L(t, q) = dNtil/dz`` at ``z = 0`` and ``M_ST`` on a time grid.

    At each ``t``: ``q`` on the fiber of ``u_d(t)`` at the reference internal coordinates (the
    centre, ``z = 0``), and on the fibers of ``u_d(t) -+ c_u radius e_z`` (the tip height
    moves theta_2 and with it M_ST the most), plus four tube corners if ``corners``.
    Inadmissible variants (no configuration in Q(t)) are flagged in ``ok``.
    """
    em = error_model(scenario)
    g, p, scales = _gp(gains, params, scenario)
    t = np.asarray(t, float)
    n = t.size
    radius = np.broadcast_to(np.asarray(radius, float), (n,))
    cu = u_error_gain(gains)
    variants = []
    for sign in (0.0, -1.0, 1.0):
        z = np.zeros((9, n))
        z[4] = sign * cu * radius
        variants.append(_center_configs(gains, scenario, region, t, z, params))
    if corners:
        rng = np.random.default_rng(0)
        for _ in range(4):
            qq, res = em.project_to_fiber(region.sample(t, rng, corners=True), t, np.zeros((9, n)), g, p)
            variants.append((qq, (res < 1e-9) & region.inside(qq, t)))
    Ls, Ms, oks = [], [], []
    for q, ok in variants:
        qq = np.where(ok[None, :], q, variants[0][0])
        L, _, _, M = (np.asarray(v) for v in em.lin.map(n)(t[None, :], qq, g, p, scales))
        Ls.append(L.reshape(3, n, 9).transpose(1, 0, 2))
        Ms.append(M.reshape(3, n, 3).transpose(1, 0, 2))
        oks.append(ok)
    return {"t": t, "L": np.stack(Ls), "M": np.stack(Ms), "ok": np.stack(oks), "centre_ok": variants[0][1]}


def _design_P(gains, fam, n_bisect=14, margin=0.5, xi0=None, weight=1.0):
    """Constant P maximising the worst decay rate of the linear part over the grid (cvxpy + Clarabel).

    Bisection on ``gamma`` for ``Phi_i(P) + gamma W_i(P) <= 0`` at every grid point, ``P >= 1e-6 I``;
    then, at ``margin * gamma_max``, minimise ``t_u + weight * xi0'P xi0`` where ``t_u >=
    lambda_max(Cu P^-1 Cu')`` (``[[t_u I, Cu], [Cu', P]] >= 0``): a small ``t_u`` makes
    ``||u_d - u||^2 <= 2 t_u V`` tight, a small ``xi0'P xi0`` keeps the initial level low.
    """
    import cvxpy as cp

    _, _, _, Cu = _ab_blocks(gains)
    L = fam["L"][fam["ok"]]
    M = fam["M"][fam["ok"]]
    P = cp.Variable((6, 6), symmetric=True)
    gam = cp.Parameter(nonneg=True)
    tu = cp.Variable(nonneg=True)
    cons = [P >> 1e-6 * np.eye(6), P << 1e6 * np.eye(6)]
    for Li, Mi in zip(L, M):
        Phi = _phi(P, gains, Li, Mi)
        W = cp.bmat([[0.5 * P, np.zeros((6, 3))], [np.zeros((3, 6)), 0.5 * Mi]])
        X = Phi + gam * W
        cons.append(0.5 * (X + X.T) << 0)
    feas = cp.Problem(cp.Minimize(0), cons)
    obj = tu + (weight * cp.quad_form(np.asarray(xi0, float), P) if xi0 is not None else 0)
    shape = cp.Problem(cp.Minimize(obj), cons + [cp.bmat([[tu * np.eye(3), Cu], [Cu.T, P]]) >> 0])

    def ok(g):
        gam.value = g
        return _solve(feas) in ("optimal", "optimal_inaccurate")

    hi = 2.0 * float(max(gains.alpha1 + gains.alpha2))
    if not ok(1e-9):
        return None, 0.0
    lo = 1e-9
    for _ in range(n_bisect):
        g = math.sqrt(lo * hi) if lo < 1e-3 * hi else 0.5 * (lo + hi)
        if ok(g):
            lo = g
        else:
            hi = g
    gam.value = margin * lo
    if _solve(shape) not in ("optimal", "optimal_inaccurate"):
        gam.value = lo
        _solve(feas)
    return np.asarray(P.value), lo


#: Multipliers tried for the r-channel S-procedure of the funnel, in units of 1/k_min.
_TAU_GRID = np.geomspace(1e-2, 1e3, 16)


def equilibrium_shift(gains: Gains, N_d: np.ndarray) -> np.ndarray:
    """``z*`` (9, n) of the integral action for frozen ``N_d`` (3, n): ``r* = k^-1 N_d``,
    ``e0* = (a1 a2)^-1 r*``, ``e1* = a1 e0*``; ``u_d - u = Cu z* = 0`` there."""
    k, a1, a2 = (np.asarray(v, float)[:, None] for v in (gains.k, gains.alpha1, gains.alpha2))
    r = N_d / k
    e0 = r / (a1 * a2)
    return np.vstack([e0, a1 * e0, r])


def _funnel_table(gains, scenario, region, P, t_edges, levels, n_dir, seed, params, shift=True):
    """Sampled coefficients of the comparison ODE ``V' <= -a V + c sqrt(V) + b`` on level sets ``V = v_l``.

    ``V = 1/2 xi~'P xi~ + 1/2 r~'M r~`` in the shifted error ``z~ = z - z*(t, q)``, with ``z*`` the
    integral action's equilibrium for frozen ``N_d`` (:func:`equilibrium_shift`; ``shift=False``
    uses ``z*= 0``, the paper's view of N_d as a persistent disturbance). Exactly,

        V' = z~'Phi(t, q) z~ + xi~'P h + r~'g,   h = -xi*',   g = Ntil(z) - L z~ - e1* - 1/2 M' r* - M r*',

    with ``Phi`` the linear part's form (:func:`_phi`, exact), and for every ``tau > 0``
    ``r~'g <= ||r~||^2 / (4 tau) + tau ||g||^2`` (the S-procedure on the r-channel, where k
    dissipates), ``xi~'P h <= sqrt(2 V) sqrt(h'P h)``. So ``V' <= -a_tau V + c sqrt(V) + b`` with
    ``a_tau = lambda_min(-(Phi + E_r'E_r / (4 tau)), W(q))`` (every direction of z~),
    ``b = tau sup ||g||^2``, ``c = sqrt(2) sup sqrt(h'P h)``: ``g`` and ``h`` sampled on the
    window's level sets up to v_l. tau is chosen per sample from :data:`_TAU_GRID` / k_min (the
    smallest bound at the band's top level, keeping half the linear rate); per window and band the
    table keeps the worst ``a``, ``b``, ``c`` and the largest eigenvalue of M (for the jumps).
    """
    em = error_model(scenario)
    g, p, scales = _gp(gains, params, scenario)
    rng = np.random.default_rng(seed)
    _, _, _, Cu = _ab_blocks(gains)
    a1 = np.asarray(gains.alpha1, float)[:, None]
    kk = np.asarray(gains.k, float)[:, None]
    a12 = a1 * np.asarray(gains.alpha2, float)[:, None]
    nw, nl = len(t_edges) - 1, len(levels)
    m_dir = n_dir + 6
    ts = np.concatenate([rng.uniform(t_edges[j], t_edges[j + 1], m_dir) for j in range(nw)])
    q0 = region.sample(ts, rng)
    qc, okc = _center_configs(gains, scenario, region, ts, np.zeros((9, ts.size)), params)
    Mc = np.asarray(em.lin.map(ts.size)(ts[None, :], np.where(okc, qc, q0), g, p, scales)[3])
    Mc = Mc.reshape(3, ts.size, 3).transpose(1, 0, 2)
    Lc = np.linalg.cholesky(_W(P, Mc))
    d = rng.standard_normal((ts.size, 9))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    zu = np.linalg.solve(np.swapaxes(Lc, 1, 2), d[:, :, None])[:, :, 0]     # unit level z'Wz = 1
    Pi = np.linalg.inv(0.5 * P)
    for i in range(ts.size):
        k = i % m_dir
        if k >= n_dir:                    # +- the direction extremising (u_d - u)_m on the level set
            mcomp, sgn = (k - n_dir) // 2, 1 - 2 * ((k - n_dir) % 2)
            x = Pi @ Cu[mcomp]
            zu[i] = np.r_[sgn * x / math.sqrt(Cu[mcomp] @ x), np.zeros(3)]
    jw = np.repeat(np.arange(nw), m_dir)
    T = np.tile(ts, nl)
    Zt = np.hstack([math.sqrt(v) * zu.T for v in levels])          # the shifted error z~
    JW = np.tile(jw, nl)
    JL = np.repeat(np.arange(nl), ts.size)
    # the fiber depends on e0' only, and Cu z* = 0: the configuration of z~ and of z are the same
    q, res = em.project_to_fiber(np.tile(q0, (1, nl)), T, Zt, g, p)
    ok = (res < 1e-9) & region.inside(np.nan_to_num(q), T) & np.isfinite(q).all(axis=0)
    a = np.full((nw, nl), np.inf)
    b = np.zeros((nw, nl))
    c = np.zeros((nw, nl))
    gbar = np.zeros((nw, nl))
    mhi = np.zeros((nw, nl))
    idx = np.flatnonzero(ok)
    if idx.size:
        n = idx.size
        tt, zt, qq = T[idx], Zt[:, idx], q[:, idx]
        L = np.asarray(em.lin.map(n)(tt[None, :], qq, g, p, scales)[0]).reshape(3, n, 9).transpose(1, 0, 2)
        N_d0 = np.asarray(em.eq.map(n)(tt[None, :], np.zeros((9, n)), qq, g, p, scales)[0])
        zs = equilibrium_shift(gains, N_d0) if shift else np.zeros((9, n))
        z = zt + zs
        N_d, Nd_dot, Ntil, Mdot, M = (np.asarray(v) for v in em.eq.map(n)(tt[None, :], z, qq, g, p, scales))
        M = M.reshape(3, n, 3).transpose(1, 0, 2)
        Mdot = Mdot.reshape(3, n, 3).transpose(1, 0, 2)
        if shift:
            rdot_s = Nd_dot / kk
            e0dot_s = rdot_s / a12
            h = -np.vstack([e0dot_s, a1 * e0dot_s])
            gvec = (Ntil - np.einsum("nij,jn->in", L, zt) - zs[3:6] - 0.5 * np.einsum("nij,jn->in", Mdot, zs[6:])
                    - np.einsum("nij,jn->in", M, rdot_s))
        else:
            h = np.zeros((6, n))
            gvec = Ntil - np.einsum("nij,jn->in", L, zt) + N_d
        np.maximum.at(gbar, (JW[idx], JL[idx]), np.linalg.norm(gvec, axis=0))
        gbar = np.maximum.accumulate(gbar, axis=1)
        hP = np.sqrt(np.maximum(np.einsum("in,ij,jn->n", h, P, h), 0.0))
        np.maximum.at(c, (JW[idx], JL[idx]), math.sqrt(2.0) * hP)
        W = _W(P, M)
        mPhi = -_phi(P, gains, L, M)
        Er = np.zeros((9, 9))
        Er[6:, 6:] = np.eye(3)
        vtop = levels[JL[idx]]
        a_inf = _gen_min_eig(mPhi, W)
        best_g = np.full(n, np.inf)
        best = np.c_[a_inf, np.full(n, np.inf)]
        for tau in _TAU_GRID / min(gains.k):
            at = _gen_min_eig(mPhi - Er / (4 * tau), W)
            bt = tau * gbar[JW[idx], JL[idx]] ** 2
            gv = -at * vtop + bt
            better = (gv < best_g) & ((at >= 0.5 * a_inf) | (a_inf <= 0))
            best_g = np.where(better, gv, best_g)
            best[better] = np.c_[at, bt][better]
        np.minimum.at(a, (JW[idx], JL[idx]), best[:, 0])
        np.maximum.at(b, (JW[idx], JL[idx]), best[:, 1])
        np.maximum.at(mhi, (JW[idx], JL[idx]), np.linalg.eigvalsh(M)[:, 2])
    cov = np.ones((nw, nl))
    for j in range(nw):
        for li in range(nl):
            m = (JW == j) & (JL == li)
            cov[j, li] = ok[m].mean()
    return {"edges": t_edges, "levels": levels, "a": a, "b": b, "c": np.maximum.accumulate(c, axis=1),
            "gbar": gbar, "m_hi": np.maximum.accumulate(mhi, axis=1), "coverage": cov,
            "n_samples": int(Zt.shape[1]), "n_admissible": int(ok.sum()), "shift": shift}


def _comparison_step(V, a, b, c, h, n_sub=4):
    """``V' = -a V + c sqrt(V) + b`` over ``h`` (sub-stepped, exact in y = sqrt(V) for frozen rates)."""
    y = math.sqrt(max(V, 0.0))
    hs = h / n_sub
    for _ in range(n_sub):
        # y' = -a/2 y + (c + b / y) / 2, frozen source at the current y
        lam = 0.5 * a
        src = 0.5 * (c + (b / y if y > 0 else 0.0)) if y > 0 else math.sqrt(max(b, 0.0) * hs) / hs
        e = math.exp(-lam * hs)
        y = y * e + (src / lam * (1 - e) if abs(lam) > 1e-12 else src * hs)
    return y * y


def certificate_linear_exact(gains: Gains, scenario: Scenario, region: ConfigurationRegion, curves: BoundCurves,
                             z0: np.ndarray, params: RobotParams | None = None, n_t: int = 49, window: float = 0.25,
                             n_levels: int = 16, n_dir: int = 24, seed: int = 0, h: float = 0.005,
                             P: np.ndarray | None = None, tail: float | None = None,
                             shift: bool = True, design_margin: float = 0.5,
                             design_weight: float = 1.0, max_level_extensions: int = 2) -> Certificate:
    """Linear-exact funnel certificate for ``V = 1/2 xi'P xi + 1/2 r'M_ST r`` (see module docstring).

    1. The linear part of Ntil is exact: ``L(t, q) = dNtil/dz`` at ``z = 0`` (CasADi), so the
       linear part of V' is ``z'Phi(t, q)z`` with ``Phi`` from :func:`_phi` (the paper's structure
       with the large ``M (a1 + a2) e0''`` and C_ST terms kept exactly, not bounded by rho).
       ``P`` (constant, 6 x 6) maximises the worst decay rate of ``Phi + gamma W <= 0`` over the
       LTV family on ``n_t`` times x {centre, tip-height extremes} (:func:`_design_P`, cvxpy).
    2. On the funnel's level sets ``V = y^2`` (sampled per time window and level): the exact rate
       ``a = lambda_min(-Phi, W)`` at each sample's configuration, the remainder
       ``||Ntil - L z||`` and the forcing ``||N_d||`` (:func:`_funnel_table`). Then
       ``y = sqrt(V)`` obeys ``y' <= -(a - rho(y)) y / 2 + F(y) / 2``; it is integrated from
       ``y(0) = sqrt(V(z0))``, with ``y += sqrt(V(Dz))`` at the reference jumps T1, T2. V may
       grow for a while: a funnel, not a decrease condition.
    3. ``||u_d - u|| <= sqrt(lambda_u) y``, ``lambda_u = 2 lambda_max(Cu P^-1 Cu')``. After T3
       the last window's coefficients hold; the stable equilibrium ``y_inf`` of the comparison
       ODE gives ``eps3 = sqrt(lambda_u) y_inf``, its rate ``eps2``; ``eps1`` covers the funnel.

    ``domain_ok``: the funnel stays on the sampled levels (the bounds were estimated on the
    funnel itself). ``valid``: domain_ok and a stable equilibrium after T3 below ``y(T3)``.
    Sampled in t, q and z (the linear rate is exact in z): checked by :func:`decrease_check`.
    """
    t_start = time.perf_counter()
    tr = scenario.trajectory
    _, _, _, Cu = _ab_blocks(gains)
    z0 = np.asarray(z0, float)
    method = "funnel: exact linear part L(t, q), sampled level sets"
    tg = np.linspace(0.0, tr.T3, n_t)
    tg = np.unique(np.r_[tg, tr.T1 - 1e-7, tr.T2 - 1e-7])
    fam = ltv_family(gains, scenario, region, tg, float(np.linalg.norm(z0)), params)
    if not fam["centre_ok"].all():
        return _invalid("linear-exact", "the desired configuration path leaves the admissible set", method)
    gamma_design = float("nan")
    if P is None:
        P, gamma_design = _design_P(gains, fam, margin=design_margin, xi0=z0[:6], weight=design_weight)
        if P is None:
            # necessary: the r-r block of Phi, sym(dNtil/dr) - k, must be <= 0 for any P
            Lr = fam["L"][fam["ok"]][:, :, 6:]
            ev = np.linalg.eigvalsh(0.5 * (Lr + np.swapaxes(Lr, 1, 2)) - np.diag(gains.k))[:, -1]
            i = int(np.argmax(ev))
            tt = np.broadcast_to(fam["t"], fam["ok"].shape)[fam["ok"]][i]
            why = (f"; its r-block sym(dNtil/dr) - k has eigenvalue {ev[i]:.4g} > 0 at t = {tt:.3g} s "
                   "(k must dominate M_ST (alpha1 + alpha2))" if ev[i] > 0 else "")
            return _invalid("linear-exact", "no P makes the linear part decrease on the LTV grid (Phi(P) <= 0 "
                            "infeasible)" + why, method,
                            info={"wall_s": time.perf_counter() - t_start, "r_block_max_eig": float(ev[i])})
    em = error_model(scenario)
    g, p, scales = _gp(gains, params, scenario)
    init = scenario.initial
    M0 = np.asarray(em.lin(0.0, init.q0, g, p, scales)[3])
    zs0 = (equilibrium_shift(gains, np.asarray(em.eq(0.0, np.zeros(9), init.q0, g, p, scales)[0]))[:, 0]
           if shift else np.zeros(9))
    zt0 = z0 - zs0
    V0 = 0.5 * float(zt0[:6] @ P @ zt0[:6]) + 0.5 * float(zt0[6:] @ M0 @ zt0[6:])
    y0 = math.sqrt(V0)
    jumps = reference_jumps(gains, scenario)
    if shift:      # the equilibrium jumps with N_d (u_d'' jumps at T1, T2): z~ jumps by Dz - Dz*
        sh = []
        for tj, dz in jumps:
            tt = np.array([tj - 1e-7, tj])
            qc, _ = _center_configs(gains, scenario, region, tt, np.zeros((9, 2)), params)
            Nd = np.asarray(em.eq.map(2)(tt[None, :], np.zeros((9, 2)), qc, g, p, scales)[0])
            zs = equilibrium_shift(gains, Nd)
            sh.append((tj, dz - (zs[:, 1] - zs[:, 0])))
        jumps = sh
    edges = np.arange(0.0, tr.T3 + 1e-9, window)
    if edges[-1] < tr.T3 - 1e-9:
        edges = np.r_[edges, tr.T3]
    v_hi = 16.0 * V0 + 1e-9
    for attempt in range(max_level_extensions + 1):
        levels = np.geomspace(1e-9 * v_hi, v_hi, n_levels)
        tab = _funnel_table(gains, scenario, region, P, edges, levels, n_dir, seed, params, shift=shift)
        lam_u = 2.0 * float(np.linalg.eigvalsh(Cu @ np.linalg.solve(P, Cu.T)).max())
        info = {"P": P.tolist(), "gamma_design": gamma_design, "V0": V0, "levels": levels.tolist(),
                "table_samples": tab["n_samples"], "table_admissible": tab["n_admissible"],
                "coverage_min": float(tab["coverage"].min()), "lambda_u": lam_u,
                "a_min": float(np.min(tab["a"][np.isfinite(tab["a"])])) if np.isfinite(tab["a"]).any() else None}
        n = int(round(tr.T3 / h))
        t = np.linspace(0.0, tr.T3, n + 1)
        V = np.empty(t.size)
        V[0] = V0
        jump_k = {}
        for tj, dz in jumps:
            k = int(round(tj / h))
            j = min(int(tj // window), len(edges) - 2)
            mh = float(tab["m_hi"][j].max())
            jump_k[k] = math.sqrt(0.5 * float(dz[:6] @ P @ dz[:6]) + 0.5 * mh * float(dz[6:] @ dz[6:]))
        blown = None
        for k in range(t.size - 1):
            if k in jump_k:
                V[k] = (math.sqrt(V[k]) + jump_k[k]) ** 2
            Vk = V[k]
            j = min(int(t[k] // window), len(edges) - 2)
            li = int(np.searchsorted(levels, Vk * (1 - 1e-12)))
            if li >= n_levels or not np.isfinite(tab["a"][j, li]):
                blown = float(t[k])
                blown_reason = "top" if li >= n_levels else "inadmissible"
                V[k + 1:] = np.inf
                break
            V[k + 1] = _comparison_step(Vk, tab["a"][j, li], tab["b"][j, li], tab["c"][j, li], h)
        if blown is None or blown_reason != "top":
            break
        v_hi *= 100.0                       # the funnel rose above the sampled levels: sample higher ones
    y = np.sqrt(V)
    info.update(wall_s=time.perf_counter() - t_start, t=t, V=V, jumps_dy=list(jump_k.values()))
    if blown is not None:
        return Certificate("linear-exact", False, float("inf"), 0.0, float("inf"), False, radius=float("inf"),
                           method=method, P=P, info=info,
                           reason=f"the funnel leaves the sampled levels (V > {levels[-1]:.3g}) at t = {blown:.3g} s")
    jT = len(edges) - 2
    aT, bT, cT = tab["a"][jT], tab["b"][jT], tab["c"][jT]
    VT = V[-1]
    li_T = int(np.searchsorted(levels, VT * (1 - 1e-12)))
    V_inf, ok_tail = float("inf"), li_T < n_levels and aT[min(li_T, n_levels - 1)] > 0
    if ok_tail:
        # on band l: V' <= -a V + c sqrt(V) + b < 0 above sqrt(V) = (c + sqrt(c^2 + 4ab)) / (2a)
        for li in range(li_T, -1, -1):
            lo = levels[li - 1] if li > 0 else 0.0
            if aT[li] <= 0:
                ok_tail = False
                break
            v_eq = ((cT[li] + math.sqrt(cT[li] ** 2 + 4 * aT[li] * bT[li])) / (2 * aT[li])) ** 2
            if v_eq > lo or li == 0:
                if v_eq > max(levels[li], VT):
                    ok_tail = False
                V_inf = max(v_eq, lo)
                break
    y_inf = math.sqrt(V_inf) if np.isfinite(V_inf) else float("inf")
    yT = y[-1]
    # the radius of the sampled levels in z (for reporting): V >= min(p_min, m_lo)/2 ||z||^2
    m_lo = float(curves.at("m_lo", 1e-3)) if curves is not None else 0.18
    zr = math.sqrt(2.0 / min(np.linalg.eigvalsh(P).min(), m_lo))
    y_hi = math.sqrt(levels[-1])
    if not ok_tail:
        return Certificate("linear-exact", False, float("inf"), 0.0, float("inf"), True, radius=float(y.max() * zr),
                           s=float(y_hi * zr), method=method, P=P, info=info,
                           reason="after T3 the funnel does not settle to an equilibrium below y(T3)")
    lam_tail = 0.5 * float(aT[li_T])             # rate of sqrt(V) towards sqrt(V_inf) ~ of ||u_d - u||
    eps3 = math.sqrt(lam_u) * y_inf
    eps2 = lam_tail
    bound = math.sqrt(lam_u) * y
    tail = 5.0 / eps2 if tail is None else tail
    t_tail = tr.T3 + np.linspace(0, tail, 400)
    V_tail = V_inf + (VT - V_inf) * np.exp(-2 * lam_tail * (t_tail - tr.T3))
    b_all = np.r_[bound, np.sqrt(lam_u * V_tail)]
    t_all = np.r_[t, t_tail]
    eps1 = max(0.0, float(np.max((b_all - eps3) * np.exp(eps2 * t_all))))
    info.update(bound_u=bound, y_inf=y_inf, rate_tail=lam_tail, wall_s=time.perf_counter() - t_start)
    return Certificate("linear-exact", True, eps1, eps2, eps3, True, decay=2 * eps2, radius=float(y.max() * zr),
                       s=float(y_hi * zr), method=method, P=P, info=info,
                       reason="funnel stays on the sampled level sets and settles after T3")


# ====================================================================== checks and dispatch
def decrease_check(cert: Certificate, gains: Gains, system, n: int = 2000, seed: int = 0) -> dict:
    """Sampled check of the decrease condition of an ``analytic`` or ``sdp`` certificate on its domain.

    ``system`` provides ``horizon`` (seconds), ``complete(t, z, rng) -> (t, z, aux)`` (keeps the
    states with an admissible configuration ``aux``) and ``dynamics(t, z, aux) -> (zdot, M, Mdot)``
    (exact free-motion z-dynamics, ``M_ST`` and its time derivative):
    :class:`casmm.lyapunov.ErrorSystem` for the robot, ``tests/toys.py`` for the known-answer
    systems. States are drawn uniformly in ``{xi'P xi / 2 + m_lo |r|^2 / 2 <= c}`` (a superset of
    the claimed invariant set ``{V <= c}``, ``c = max(V(z0), V_inf)``), kept where ``V <= c`` with
    the sample's own M, and ``V' <= -gamma V + gamma V_inf`` is checked exactly ((38) for
    ``analytic``).
    """
    if cert.name not in ("analytic", "sdp"):
        raise ValueError(f"decrease_check: expected an analytic or sdp certificate, got {cert.name!r}")
    level = cert.info.get("level", np.inf)
    if not np.isfinite(level):
        raise ValueError("decrease_check: the certificate claims no bounded domain")
    rng = np.random.default_rng(seed)
    P6 = np.eye(6) if cert.P is None else np.asarray(cert.P)
    m_lo = cert.info.get("m_lo", 2 * cert.info.get("lambda1", 0.5))
    Ws = np.zeros((9, 9))
    Ws[:6, :6] = 0.5 * P6
    Ws[6:, 6:] = 0.5 * m_lo * np.eye(3)
    Linv = np.linalg.inv(np.linalg.cholesky(Ws)).T               # z = Linv y, y'y <= c  <=>  z'Ws z <= c
    d = rng.standard_normal((9, n))
    y = d / np.linalg.norm(d, axis=0) * math.sqrt(level) * rng.uniform(0, 1, n) ** (1 / 9)
    t, z, aux = system.complete(rng.uniform(0, system.horizon, n), Linv @ y, rng)
    zd, M, Md = system.dynamics(t, z, aux)
    xi, r = z[:6], z[6:]
    V = 0.5 * np.einsum("in,ij,jn->n", xi, P6, xi) + 0.5 * np.einsum("in,nij,jn->n", r, M, r)
    Vd = (np.einsum("in,ij,jn->n", xi, P6, zd[:6]) + np.einsum("in,nij,jn->n", r, M, zd[6:])
          + 0.5 * np.einsum("in,nij,jn->n", r, Md, r))
    if cert.name == "analytic":
        gam, const = cert.decay, cert.info["Nd"] ** 2 / min(gains.k)
    else:
        gam, const = cert.decay, cert.info["tau2"] * cert.info["Nd"] ** 2
    inside = V <= level
    bound = -gam * V + const
    # relative round-off of V' (sums of products of O(|M||z|^2) terms)
    viol = inside & (Vd > bound + 1e-9 * np.maximum(1.0, np.abs(Vd)))
    return {"n_checked": int(inside.sum()), "n_drawn": int(n), "violations": int(viol.sum()),
            "worst_margin": float((bound - Vd)[inside].min()) if inside.any() else float("nan")}


def run_certificate(name: str, gains: Gains, scenario: Scenario, region: ConfigurationRegion, curves: BoundCurves,
                    z0: np.ndarray, V0: float, M0: np.ndarray, params=None, **kw) -> Certificate:
    """Dispatch by name (one of :data:`CERTIFICATES`)."""
    if name not in CERTIFICATES:
        raise ValueError(f"certificate: expected one of {list(CERTIFICATES)}, got {name!r}")
    if name == "analytic":
        return certificate_analytic(gains, curves, z0, V0)
    if name == "sdp":
        return certificate_sdp(gains, curves, z0, M0, **kw)
    return certificate_linear_exact(gains, scenario, region, curves, z0, params=params, **kw)


# ====================================================================== the whole verification
def verify(gains: Gains, scenario: Scenario | None = None, *, certificates=CERTIFICATES, n_samples: int = 3000,
           optimize: bool = True, n_starts: int = 3, seed: int = 0, delta: float | None = None,
           cos_min: float | None = None, options=None, params: RobotParams | None = None, progress=None,
           linear_exact_kw: dict | None = None) -> dict:
    """Everything ``casmm verify`` reports for ``gains`` on ``scenario`` (default paper condition 1).

    Simulates the run (its configuration path defines the admissible region Q(t)), estimates the
    bound curves (sampled, refined by IPOPT at the radii that matter: the desired trajectory, the
    ball of ``z(t0)`` and the next one), evaluates the paper's constants and condition (29), runs
    the certificates and checks V, V' along the run. Returns a JSON-able dict (keys in
    docs/theory.md, "casmm verify").
    """
    from casmm.lyapunov import (COS_THETA2_MIN, DEFAULT_DELTA, bound_curves_optimized, bound_curves_sampled,
                                closed_loop, default_s_grid, domain_SD, initial_z, k_required_29, reference_run,
                                trajectory_check)

    say = progress or (lambda msg: None)
    scenario = scenario or Scenario.paper(1)
    t_start = time.perf_counter()
    say(f"simulating {scenario.name} with the gains")
    diverged = ""
    try:
        run = reference_run(gains, scenario, options)
        stab = closed_loop(scenario, options).stability(run, gains=gains)
        src = None
    except FloatingPointError as exc:
        # the constants need a configuration tube: take the paper gains' run of the same task
        diverged = str(exc).splitlines()[0]
        say(f"the run diverges ({diverged[:80]}...); using the paper gains' run for the region")
        run = reference_run(Gains.paper(), scenario, options)
        stab = {"diverged": diverged}
        src = "paper gains' run (the verified gains diverge in simulation)"
    region = ConfigurationRegion.from_result(run, delta=DEFAULT_DELTA if delta is None else delta,
                                             cos_min=COS_THETA2_MIN if cos_min is None else cos_min, scenario=scenario,
                                             source=src)
    z0 = initial_z(gains, scenario, params)
    z0n = float(np.linalg.norm(z0))
    s_grid = default_s_grid([z0n])
    say(f"sampling the bound constants ({n_samples} states)")
    curves = bound_curves_sampled(gains, scenario, region, s_grid, n=n_samples, seed=seed, params=params)
    rho_sampled_z0 = curves.rho(z0n)
    if optimize:
        i0 = int(np.searchsorted(s_grid, z0n * (1 - 1e-12)))
        radii = [s_grid[0]] + list(s_grid[i0:i0 + 2])
        say(f"refining by multi-start IPOPT at radii {', '.join(f'{r:.3g}' for r in radii)}")
        curves = bound_curves_optimized(curves, n_starts=n_starts, radii=radii)
    em = error_model(scenario)
    g, p, scales = _gp(gains, params, scenario)
    init = scenario.initial
    M0 = np.asarray(em.lin(0.0, init.q0, g, p, scales)[3])
    V0 = float(em.V(0.0, z0, init.q0, p, scales))
    lam1, lam2 = curves.lambdas(z0n)
    rho0 = curves.estimate("rho", z0n)
    c29 = condition29(gains, rho0.value)
    certs = {}
    for name in certificates:
        say(f"certificate {name}")
        kw = dict(linear_exact_kw or {}) if name == "linear-exact" else {}
        certs[name] = run_certificate(name, gains, scenario, region, curves, z0, V0, M0, params=params, **kw)
    if diverged:
        chk = None
        m = {k: float("nan") for k in ("rmse_x", "rmse_y", "rmse_z", "rmse_f", "tv_tauL", "tv_tauR", "tv_tau1",
                                       "tv_tau2", "tec", "peak_tau")}
    else:
        say("checking V and V' along the run")
        chk = trajectory_check(run, gains, scenario, curves, options=options, params=params,
                               certificates={k: c.to_dict() for k, c in certs.items()})
        m = run.metrics()
    nosim = {"skipped": f"no simulation: {diverged}"}
    out = {
        "gains": gains.to_dict(), "scenario": scenario.to_dict(),
        "condition29_satisfied": bool(c29["satisfied"]), "condition29": c29,
        "k_required_29": k_required_29(gains.alpha1, gains.alpha2, rho0.value),
        "sigma": sigma(gains),
        "lambda1": lam1, "lambda2": lam2,
        "lambda_method": curves.method, "lambda_ball_radius": z0n,
        "Nd_bar": curves.at("Nd", float(s_grid[0])), "Nd_bar_at_z0": curves.at("Nd", z0n),
        "Nd_method": curves.method,
        "rho": {"value": rho0.value, "at_norm_z0": z0n, "method": rho0.method,
                "sampled_value": rho_sampled_z0,
                "where": rho0.where, "linear_part_norm": curves.lin_norm,
                "note": "sampled and optimized suprema are lower estimates of the supremum"},
        "norm_z0": z0n, "V0": V0,
        "domain_SD": domain_SD(gains, curves, z0n),
        "region": region.describe(),
        "curves": {k: v for k, v in curves.to_dict().items() if k != "where"},
        "certificates": {k: c.to_dict() for k, c in certs.items()},
        "simulated_ratio_to_eps3": ({k: v["ratio_limsup_to_eps3"] for k, v in chk.summary["certificates"].items()}
                                    if chk else nosim),
        "limsup_u_error": chk.summary["u_error"] if chk else nosim,
        "vdot_violations": chk.summary["violations"] if chk else nosim,
        "vdot_identity_residual": chk.summary["Vdot_identity_residual"] if chk else nosim,
        "cross_term": chk.summary["cross_term"] if chk else nosim,
        "switch_jumps": chk.summary["switch_jumps"] if chk else nosim,
        "simulation": diverged or "ok",
        "rk4_stability": {k: (v if not isinstance(v, complex) else [v.real, v.imag]) for k, v in stab.items()},
        "metrics": {k: m[k] for k in ("rmse_x", "rmse_y", "rmse_z", "rmse_f", "tv_tauL", "tv_tauR", "tv_tau1",
                                      "tv_tau2", "tec", "peak_tau")},
        "wall_s": time.perf_counter() - t_start,
    }
    return _jsonable(out)
