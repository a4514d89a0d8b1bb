"""Rigorous certificates: proved constants + exact checks, the certificate file and its independent checker.

:func:`prove_certificate` proves the constants on the region (:mod:`~casmm.theory.rigorous.constants`)
and checks a certificate's condition with them in exact rational / ball arithmetic:

``analytic``  (29) ``k_min sigma >= 2 rho(s)^2`` and the domain ``max(V0, V_inf) <= lambda1 s^2`` in
              exact rationals, ``V0`` enclosed by ball evaluation of the error model's own ``V``
              and ``z_of_state`` Functions at the initial state, eps1-3 of (28) rounded up.
``sdp``       the solver's ``P`` (a witness) rounded to rationals; ``P - I > 0`` and ``-Phi > 0``
              (the decrease LMI of :func:`~casmm.theory.certificates.sdp.sdp_decrease_lmi`, assembled
              in exact rationals with the proved rho, m_hi) and the domain ``P >= (2c/s^2) I``,
              ``m_lo >= 2c/s^2`` proved by exact LDL^T (:mod:`~casmm.theory.rigorous.exact`).

A :class:`RigorousCertificate` is ``rigorous = True`` only when every step is proved. Its file
(:func:`write_certificate`, schema ``casmm-certificate-1``) holds gains, scenario, region (the
reference samples and the tube), time window, the claimed constants with their enclosures, P as
exact rationals, the claimed eps, the method, versions and the digest of the expressions.
:func:`check_certificate` re-proves it from the file and the model alone: it rebuilds the
Functions (digest must match), re-runs the branch-and-bound, requires every claimed constant to be
implied by the re-proved one, and re-checks the certificate's condition on the claimed constants.
"""

from __future__ import annotations

import json
import math
import platform
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from flint import arb, fmpq

from casmm.control.gains import Gains
from casmm.errors import ConfigError
from casmm.params import RobotParams
from casmm.scenario import Scenario
from casmm.theory.certificates.base import xi_blocks
from casmm.theory.error_model import error_model, gain_inputs
from casmm.theory.region import ConfigurationRegion
from casmm.theory.rigorous.constants import (
    ProvedConstants,
    expression_digest,
    prove_constants,
)
from casmm.theory.rigorous.exact import (
    fmpq_from_str,
    fmpq_to_str,
    is_positive_definite,
    round_to_rational,
    to_fmpq,
)
from casmm.theory.rigorous.intervals import IntervalFunction, ball_bounds

__all__ = [
    "GAIN_FREE_NAMES",
    "RIGOROUS_NAMES",
    "SCHEMA",
    "RigorousCertificate",
    "check_analytic",
    "check_certificate",
    "check_sdp_exact",
    "exact_sdp_lmi",
    "initial_enclosure",
    "prove_certificate",
    "prove_certificate_for_gains",
    "prove_certificates_for_gains",
    "read_certificate",
    "write_certificate",
]

SCHEMA = "casmm-certificate-1"
#: Certificates with a rigorous check.
RIGOROUS_NAMES = ("analytic", "sdp")


def _q(x) -> fmpq:
    return to_fmpq(x)


def _f(x: fmpq) -> float:
    from fractions import Fraction
    return float(Fraction(int(x.p), int(x.q)))


def _up(x: fmpq) -> float:
    """A float >= the rational x."""
    v = _f(x)
    return v if _q(v) >= x else float(np.nextafter(v, math.inf))


def _sqrt_up(x: fmpq) -> float:
    """A float >= sqrt(x) (arb ball, upper end rounded outward)."""
    return ball_bounds(arb(_up(x)).sqrt())[1]


def initial_enclosure(gains: Gains, scenario: Scenario, params=None) -> dict:
    """Balls of ``z(t0)`` and ``V(z(t0))`` (30) at the scenario's initial state: ball evaluation of
    the error model's ``z_of_state`` and ``V`` Functions; float ``(lo, hi)`` pairs."""
    em = error_model(scenario)
    g, p, scales = gain_inputs(gains, params, scenario)
    init = scenario.initial
    zb = IntervalFunction(em.z_of_state)(0.0, list(map(float, init.q0)), list(map(float, init.nu0)), [0.0] * 3,
                                         g.tolist(), p.tolist())[0]
    Vb = IntervalFunction(em.V)(0.0, zb, list(map(float, init.q0)), p.tolist(), scales.tolist())[0][0]
    z_hi = [max(abs(a), abs(b)) for a, b in map(ball_bounds, zb)]
    n2 = sum((_q(v) ** 2 for v in z_hi), fmpq(0))
    return {"z0": [ball_bounds(v) for v in zb], "V0": ball_bounds(Vb), "norm_z0_upper": _sqrt_up(n2)}


@dataclass
class RigorousCertificate:
    """A certificate and how much of it is proved.

    ``rigorous`` is True only if every condition was proved with the proved constants; ``valid``
    is the certificate's conclusion under those constants; ``failed`` names what did not hold.
    """

    name: str
    valid: bool
    rigorous: bool
    eps1: float
    eps2: float
    eps3: float
    s: float
    constants: dict
    checks: dict
    failed: list = field(default_factory=list)
    P: list | None = None                      # exact rationals as strings (sdp)
    multipliers: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"name": self.name, "valid": self.valid, "rigorous": self.rigorous, "eps1": self.eps1,
                "eps2": self.eps2, "eps3": self.eps3, "ball_radius": self.s, "constants": self.constants,
                "checks": self.checks, "failed": self.failed, "P": self.P, "multipliers": self.multipliers}


def _claimed_constants(pc: ProvedConstants) -> dict:
    return {"rho_lin": pc.bounds["rho_lin"].upper, "rho_quad": pc.bounds["rho_quad"].upper, "Nd": pc.Nd,
            "m_hi": pc.m_hi, "m_lo": pc.m_lo}


def check_analytic(gains: Gains, c: dict, s: float, V0_hi: float) -> dict:
    """(29) and (38) in exact rationals with claimed constants ``c`` (``rho_lin``, ``rho_quad``, ``Nd``,
    ``m_hi``, ``m_lo``) on the ball ``||z|| <= s``; ``V0_hi`` an upper bound of V(z(t0)).

    Returns ``{"ok", "failed": [...], "checks": {...}, "eps1", "eps2", "eps3"}`` (eps rounded up).
    """
    failed, checks = [], {}
    a1, a2, k = ([_q(v) for v in getattr(gains, n)] for n in ("alpha1", "alpha2", "k"))
    half = fmpq(1, 2)
    sigma = min(min(a1) - half, min(a2) - half, min(k) / 2)
    kmin = min(k)
    sq = _q(s)
    rho = _q(c["rho_lin"]) + sq * _q(c["rho_quad"]) / 2
    lam1 = min(fmpq(1), _q(c["m_lo"])) / 2
    lam2 = max(fmpq(1), _q(c["m_hi"])) / 2
    checks["sigma_positive"] = bool(sigma > 0)
    if not sigma > 0:
        failed.append(f"sigma = {_f(sigma):.4g} <= 0")
    checks["lambda1_positive"] = bool(lam1 > 0)
    if not lam1 > 0:
        failed.append(f"lambda1 lower bound {_f(lam1):.4g} <= 0 (m_lo)")
    c29 = bool(sigma > 0 and kmin * sigma >= 2 * rho * rho)
    checks["condition29"] = c29
    if sigma > 0 and not c29:
        failed.append(f"condition (29): k_min = {_f(kmin):.4g} < 2 rho(s)^2 / sigma = {_f(2 * rho * rho / sigma):.4g}"
                      f" with rho(s={s:.4g}) <= {_f(rho):.4g}")
    out = {"ok": False, "failed": failed, "checks": checks, "eps1": math.inf, "eps2": 0.0, "eps3": math.inf,
           "rho_s": _up(rho), "sigma": _f(sigma), "lambda1": _f(lam1), "lambda2": _up(lam2)}
    if failed:
        return out
    gamma = sigma / (2 * lam2)
    V_inf = _q(c["Nd"]) ** 2 / (kmin * gamma)
    level = max(_q(V0_hi), V_inf)
    dom = bool(level <= lam1 * sq * sq)
    checks["domain"] = dom
    if not dom:
        failed.append(f"domain: invariant radius sqrt(max(V0, V_inf)/lambda1) = {_sqrt_up(level / lam1):.4g} > s = {s:.4g}")
        return out
    cu2 = 1 + max(a1) ** 2
    out.update(ok=True, eps1=_sqrt_up(cu2 * _q(V0_hi) / lam1), eps2=_f(gamma / 2) if gamma > 0 else 0.0,
               eps3=_sqrt_up(cu2 * V_inf / lam1), gamma=_f(gamma), V_inf=_up(V_inf))
    # eps2 is a decay rate: a float at or below the exact gamma/2 keeps the claim true
    e2 = _f(gamma / 2)
    out["eps2"] = e2 if _q(e2) <= gamma / 2 else float(np.nextafter(e2, 0.0))
    return out


def exact_sdp_lmi(P, gains: Gains, rho, m_hi, gamma, tau1, tau2) -> list:
    """The 15 x 15 decrease LMI of :func:`~casmm.theory.certificates.sdp.sdp_decrease_lmi` in exact
    rationals (P a 6 x 6 of rationals, the scalars rationals); rows of fmpq. Tested entry by entry
    against the float function."""
    A, B, E1, _ = xi_blocks(gains)
    n = 15
    Pq = [[_q(P[i][j]) for j in range(6)] for i in range(6)]
    Aq = [[_q(A[i, j]) for j in range(6)] for i in range(6)]
    Bq = [[_q(B[i, j]) for j in range(3)] for i in range(6)]
    E1q = [[_q(E1[i, j]) for j in range(6)] for i in range(3)]
    rho, m_hi, gamma, tau1, tau2 = map(_q, (rho, m_hi, gamma, tau1, tau2))
    half = fmpq(1, 2)
    Z = fmpq(0)
    W = [[Z] * n for _ in range(n)]
    PA = [[sum((Pq[i][k] * Aq[k][j] for k in range(6)), Z) for j in range(6)] for i in range(6)]
    for i in range(6):
        for j in range(6):
            W[i][j] = half * (PA[i][j] + PA[j][i]) + half * gamma * Pq[i][j] + (tau1 * rho * rho if i == j else Z)
    for i in range(6):
        for j in range(3):
            pb = sum((Pq[i][k] * Bq[k][j] for k in range(6)), Z)
            W[i][6 + j] = W[6 + j][i] = half * (pb - E1q[j][i])
    for i in range(3):
        W[6 + i][6 + i] = -_q(gains.k[i]) + half * gamma * m_hi + tau1 * rho * rho
        W[6 + i][9 + i] = W[9 + i][6 + i] = half
        W[6 + i][12 + i] = W[12 + i][6 + i] = half
        W[9 + i][9 + i] = -tau1
        W[12 + i][12 + i] = -tau2
    return W


def check_sdp_exact(P, gains: Gains, c: dict, s: float, gamma, tau1, tau2, xi0_hi, r0M0r0_hi: float) -> dict:
    """Exact checks of an sdp certificate with rational ``P`` and claimed constants ``c``.

    ``P - I > 0``, ``-Phi > 0`` (Phi = :func:`exact_sdp_lmi` with ``rho(s)``, ``m_hi``), and the domain
    ``c_lvl = max(V0, tau2 Nd^2 / gamma)`` with ``P - (2 c_lvl / s^2) I >= 0`` (exact LDL^T of
    ``P - (2c/s^2) I`` > 0) and ``m_lo >= 2 c_lvl / s^2``. ``xi0_hi``: the 6 entries of ``xi(t0)``
    as exact floats (a point), ``r0M0r0_hi`` an upper bound of ``r0' M0 r0``.
    """
    failed, checks = [], {}
    Pq = [[_q(v) for v in row] for row in P]
    sq = _q(s)
    rho = _q(c["rho_lin"]) + sq * _q(c["rho_quad"]) / 2
    I6 = [[fmpq(int(i == j)) for j in range(6)] for i in range(6)]
    ok, info = is_positive_definite([[Pq[i][j] - I6[i][j] for j in range(6)] for i in range(6)])
    # P >= I: strict P - I > 0 is required (a margin is part of the rounding)
    checks["P_minus_I_pd"] = ok
    if not ok:
        failed.append(f"P >= I: exact LDL^T pivot {info['min_pivot']:.3g} <= 0 at {info['min_pivot_index']}")
    W = exact_sdp_lmi(Pq, gains, rho, c["m_hi"], gamma, tau1, tau2)
    ok, info = is_positive_definite([[-v for v in row] for row in W])
    checks["decrease_lmi"] = ok
    if not ok:
        failed.append(f"decrease LMI: exact LDL^T of -Phi has pivot {info['min_pivot']:.3g} <= 0 at "
                      f"{info['min_pivot_index']}")
    x = [_q(v) for v in xi0_hi]
    V0 = fmpq(1, 2) * sum((x[i] * Pq[i][j] * x[j] for i in range(6) for j in range(6)), fmpq(0)) \
        + fmpq(1, 2) * _q(r0M0r0_hi)
    lvl = max(V0, _q(tau2) * _q(c["Nd"]) ** 2 / _q(gamma))
    cs = 2 * lvl / (sq * sq)
    ok_d, _ = is_positive_definite([[Pq[i][j] - cs * I6[i][j] for j in range(6)] for i in range(6)])
    ok_m = bool(_q(c["m_lo"]) >= cs)
    checks["domain"] = bool(ok_d and ok_m)
    if not (ok_d and ok_m):
        failed.append("domain: {V <= max(V0, V_inf)} not inside the ball ||z|| <= s")
    return {"ok": not failed, "failed": failed, "checks": checks, "level": _up(lvl)}


def prove_certificate(gains: Gains, name: str, scenario: Scenario, region: ConfigurationRegion, s: float | None = None,
                      t_range=None, budget: int = 200, witness=None, constants: ProvedConstants | None = None,
                      params=None, theta2_tube: float | None = None, forms=None,
                      hull_split: bool = False) -> RigorousCertificate:
    """Prove certificate ``name`` (``"analytic"`` or ``"sdp"``) for ``gains`` on the region.

    Parameters
    ----------
    gains, scenario, region
    s : float, optional
        Radius of the ball the constants are used on (default: the smallest ``s >= ||z(t0)||``
        rounded up to 3 significant digits).
    t_range : (float, float), optional
        Time window of the proof (default ``[0, T3]``); a window shorter than ``[0, T3]`` proves the
        constants there only (the file records it).
    budget : int
        Branch-and-bound boxes per constant.
    witness : Certificate, optional
        For ``sdp``: the floating-point certificate whose ``P``, decay and multipliers are the
        witness (rounded to rationals; the check decides).
    constants : ProvedConstants, optional
        Already proved constants for this gain set and region.
    theta2_tube : float, optional
        Region-restricted constants: theta_2 within this half-width of the reference path
        (:func:`~casmm.theory.rigorous.constants.prove_constants`).
    forms : tuple of str, optional
        Enclosures intersected per box (default all of :data:`~casmm.theory.rigorous.constants.FORMS`).
    hull_split : bool
        Branch-and-bound split rule (:func:`~casmm.theory.rigorous.constants.prove_constants`); recorded in
        the file so that the checker re-proves with the same method.

    Returns
    -------
    RigorousCertificate
        ``rigorous`` True only when every condition is proved.
    """
    if name not in RIGOROUS_NAMES:
        raise ConfigError(f"certificate: expected one of {RIGOROUS_NAMES} for a rigorous check, got {name!r}")
    pc = constants or prove_constants(gains, scenario, region, t_range=t_range, budget=budget, params=params,
                                      theta2_tube=theta2_tube, hull_split=hull_split,
                                      **({} if forms is None else {"forms": tuple(forms)}))
    init = initial_enclosure(gains, scenario, params)
    c = _claimed_constants(pc)
    finite = all(math.isfinite(v) for v in c.values())
    if s is None:
        s = _default_radius(gains, c, init) if finite else init["norm_z0_upper"]
    if name == "analytic":
        res = check_analytic(gains, c, s, init["V0"][1]) if finite else {
            "ok": False, "failed": ["a constant could not be bounded within the box budget (inf)"], "checks": {},
            "eps1": math.inf, "eps2": 0.0, "eps3": math.inf}
        P, mult = None, {}
    else:
        if witness is None or getattr(witness, "P", None) is None:
            res = {"ok": False, "failed": ["sdp: no solver witness P"], "checks": {}}
            P, mult = None, {}
        else:
            Pr = [[fmpq_to_str(round_to_rational(v)) for v in row] for row in np.asarray(witness.P)]
            mult = {k: fmpq_to_str(round_to_rational(v)) for k, v in
                    (("gamma", witness.decay), ("tau1", witness.info["tau1"]), ("tau2", witness.info["tau2"]))}
            P = Pr
            res = _sdp_from_strings(gains, c, s, P, mult, scenario, params, init) if finite else {
                "ok": False, "failed": ["a constant could not be bounded within the box budget (inf)"], "checks": {}}
        res.setdefault("eps1", math.inf)
        res.setdefault("eps2", 0.0)
        res.setdefault("eps3", math.inf)
    return RigorousCertificate(name=name, valid=bool(res["ok"]), rigorous=bool(res["ok"]), eps1=res["eps1"],
                               eps2=res["eps2"], eps3=res["eps3"], s=float(s),
                               constants={"claimed": c, "enclosures": pc.to_dict(), "V0": list(init["V0"]),
                                          "norm_z0_upper": init["norm_z0_upper"]},
                               checks=res["checks"], failed=list(res["failed"]), P=P, multipliers=mult)


def _default_radius(gains: Gains, c: dict, init: dict) -> float:
    """The smallest ball holding z(t0) and {V <= max(V0, V_inf)} of (38) (radius sqrt(level / lambda1)),
    0.1 % larger and rounded up to 4 significant digits (the analytic certificate's own ball)."""
    lam1 = min(1.0, c["m_lo"]) / 2
    lam2 = max(1.0, c["m_hi"]) / 2
    sg = min(min(gains.alpha1) - 0.5, min(gains.alpha2) - 0.5, min(gains.k) / 2)
    r = init["norm_z0_upper"]
    if sg > 0 and lam1 > 0:
        V_inf = c["Nd"] ** 2 / (min(gains.k) * sg / (2 * lam2))
        r = max(r, math.sqrt(max(init["V0"][1], V_inf) / lam1))
    s = float(f"{r * 1.001:.4g}")
    return s if s >= r else float(np.nextafter(r, math.inf))


def _sdp_from_strings(gains, c, s, P, mult, scenario, params, init):
    Pq = [[fmpq_from_str(v) for v in row] for row in P]
    g, tau1, tau2 = (fmpq_from_str(mult[k]) for k in ("gamma", "tau1", "tau2"))
    xi0 = [b[1] if b[0] == b[1] else None for b in init["z0"][:6]]
    if any(v is None for v in xi0):
        return {"ok": False, "failed": ["xi(t0) is not a point (ball evaluation of z_of_state widened)"],
                "checks": {}}
    em = error_model(scenario)
    gg, p, scales = gain_inputs(gains, params, scenario)
    q0 = list(map(float, scenario.initial.q0))
    M0 = IntervalFunction(em.lin)(0.0, q0, gg.tolist(), p.tolist(), scales.tolist())[3]
    zb = [arb(a).union(arb(b)) for a, b in init["z0"][6:]]
    rMr = sum((zb[i] * M0[i + 3 * j] * zb[j] for i in range(3) for j in range(3)), arb(0))
    res = check_sdp_exact(Pq, gains, c, s, g, tau1, tau2, xi0, ball_bounds(rMr)[1])
    if res["ok"]:
        _, _, _, Cu = xi_blocks(gains)
        Pf = np.array([[_f(v) for v in row] for row in Pq])
        lu = float(np.linalg.eigvalsh(Cu @ np.linalg.inv(Pf) @ Cu.T).max()) * (1 + 1e-9)
        V_inf = _up(tau2 * _q(c["Nd"]) ** 2 / g)
        V0 = res["level"]
        res.update(eps1=math.sqrt(2 * V0 * lu) * (1 + 1e-12), eps2=_f(g) / 2, eps3=math.sqrt(2 * V_inf * lu) * (1 + 1e-12))
        res["checks"]["eps_note"] = "eps from the float inverse of the rational P (1e-9 margin), not exact"
    return res


# ====================================================================== the file and the checker
def _versions() -> dict:
    import casadi
    import flint

    import casmm
    return {"casmm": getattr(casmm, "__version__", "unknown"), "casadi": casadi.__version__,
            "python-flint": flint.__version__, "python": platform.python_version()}


def certificate_document(cert: RigorousCertificate, gains: Gains, scenario_name: str, region: ConfigurationRegion,
                         t_range, budget: int, params=None) -> dict:
    """The JSON document of a certificate file (schema :data:`SCHEMA`).

    ``params`` (a RobotParams, None: the paper's robot) is the robot the certificate was proved
    for; a non-None one is written as ``"params"`` so that :func:`check_certificate` re-proves it
    for the same robot (a file without the key is the paper robot's, as every earlier file).
    """
    lo, hi = t_range
    keep = (region.t >= lo - 0.01) & (region.t <= hi + 0.01)
    doc = {"schema": SCHEMA, "certificate": cert.name, "rigorous": cert.rigorous, "valid": cert.valid,
            "gains": gains.to_dict(), "scenario": scenario_name,
            "region": {"t": region.t[keep].tolist(), "q": region.q[keep].tolist(), "delta": region.delta,
                       "cos_min": region.cos_min, "theta2_range": list(region.theta2_range),
                       "source": region.source},
            "t_range": [float(lo), float(hi)], "ball_radius": cert.s, "budget": int(budget),
            "theta2_tube": cert.constants["enclosures"]["region"].get("theta2_tube"),
            "forms": cert.constants["enclosures"]["region"].get("forms"),
            "hull_split": bool(cert.constants["enclosures"]["region"].get("hull_split", False)),
            "constants": cert.constants["claimed"], "enclosures": cert.constants["enclosures"]["bounds"],
            "V0": cert.constants["V0"], "P": cert.P, "multipliers": cert.multipliers,
            "eps": {"eps1": cert.eps1, "eps2": cert.eps2, "eps3": cert.eps3},
            "checks": cert.checks, "failed": cert.failed,
            "method": "arb ball arithmetic on the error model's SX Functions with branch-and-bound (the forms "
                      "listed: natural, mean-value, affine; pencil = inverse-free eigenvalue bounds of M_ST from "
                      "M_j, J_jt, JJt, T); exact rational LDL^T; the region is a superset of Q(t) (fiber dropped)",
            "expressions_digest": cert.constants["enclosures"]["expressions_digest"], "versions": _versions()}
    if params is not None:   # (None: the paper robot's file, its keys unchanged)
        doc["params"] = params.to_dict()
    return doc


def write_certificate(path, doc: dict) -> None:
    """Write a certificate document as JSON (floats as repr, infinities as strings)."""
    from casmm.theory._json import jsonable
    Path(path).write_text(json.dumps(jsonable(doc), indent=1))


def read_certificate(path) -> dict:
    """Read a certificate file (ConfigError naming the problem for a file that is not one)."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ConfigError(f"certificate file {path}: cannot read it as JSON ({e})") from e
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        raise ConfigError(f"certificate file {path}: expected schema {SCHEMA!r}")
    missing = [k for k in ("certificate", "gains", "scenario", "region", "t_range", "ball_radius", "constants",
                           "eps", "expressions_digest") if k not in doc]
    if missing:
        raise ConfigError(f"certificate file {path}: missing fields {missing}")
    return doc


def check_certificate(doc: dict, budget: int | None = None) -> dict:
    """Re-prove a certificate document from the model alone; ``{"accepted", "failed": [...], ...}``.

    Rebuilds the scenario (preset name), the gains and the region from the file, compares the
    digest of the expressions, re-proves every constant by branch-and-bound (the file's budget),
    requires each claimed constant to be implied by the re-proved bound (claimed upper bounds
    ``>=`` proved, the claimed ``m_lo`` ``<=`` proved), re-encloses ``V0``, re-checks the
    certificate's condition with the *claimed* constants (and, for sdp, the file's rational P and
    multipliers: the solver output is only a witness) and requires the claimed eps to be implied.
    The robot is the file's ``"params"`` (:func:`certificate_document`), the paper's without it.
    """
    failed = []
    try:
        gains = Gains.from_dict(doc["gains"])
    except (ConfigError, KeyError, TypeError, ValueError) as e:
        return {"accepted": False, "failed": [f"gains: {e}"]}
    params = None
    if doc.get("params") is not None:
        try:
            params = RobotParams.paper().replace(**doc["params"])
        except (ConfigError, TypeError, ValueError) as e:
            return {"accepted": False, "failed": [f"params: {e}"]}
    scenario = Scenario.preset(doc["scenario"])
    rg = doc["region"]
    region = ConfigurationRegion(t=np.asarray(rg["t"], float), q=np.asarray(rg["q"], float), delta=float(rg["delta"]),
                                 cos_min=float(rg["cos_min"]), source=rg.get("source", ""),
                                 theta2_margin=0.0, theta2_extra=tuple(rg["theta2_range"]))
    dig = expression_digest(scenario)
    if dig != doc["expressions_digest"]:
        failed.append(f"expressions digest {dig[:12]} differs from the file's {str(doc['expressions_digest'])[:12]} "
                      "(the model changed)")
    t_range = tuple(doc["t_range"])
    tube2 = doc.get("theta2_tube")
    pc = prove_constants(gains, scenario, region, t_range=t_range, budget=int(budget or doc.get("budget", 200)),
                         theta2_tube=None if tube2 is None else float(tube2),
                         forms=tuple(doc.get("forms") or ("natural", "mean_value", "affine")),
                         hull_split=bool(doc.get("hull_split", False)), params=params)
    proved = _claimed_constants(pc)
    claimed = {k: float(v) for k, v in doc["constants"].items()}
    for k in ("rho_lin", "rho_quad", "Nd", "m_hi"):
        if not claimed.get(k, -math.inf) >= proved[k]:
            failed.append(f"constant {k}: claimed {claimed.get(k)} is below the proved bound {proved[k]}")
    if not claimed.get("m_lo", math.inf) <= proved["m_lo"]:
        failed.append(f"constant m_lo: claimed {claimed.get('m_lo')} is above the proved lower bound {proved['m_lo']}")
    init = initial_enclosure(gains, scenario, params)
    s = float(doc["ball_radius"])
    if not init["norm_z0_upper"] <= s:
        failed.append(f"region: ||z(t0)|| <= {init['norm_z0_upper']:.4g} is not inside the ball s = {s:.4g}")
    name = doc["certificate"]
    if name == "analytic":
        res = check_analytic(gains, claimed, s, init["V0"][1])
    elif name == "sdp":
        if not doc.get("P"):
            res = {"ok": False, "failed": ["sdp: the file has no P"]}
        else:
            res = _sdp_from_strings(gains, claimed, s, doc["P"], doc["multipliers"], scenario, params, init)
    else:
        res = {"ok": False, "failed": [f"certificate {name!r}: no rigorous check"]}
    failed += [f"{name}: {f}" for f in res["failed"]]
    if res["ok"]:
        for k in ("eps1", "eps3"):
            if not float(doc["eps"][k]) >= res[k] * (1 - 1e-12):
                failed.append(f"{k}: claimed {doc['eps'][k]} is below the re-proved {res[k]}")
        if not float(doc["eps"]["eps2"]) <= res["eps2"] * (1 + 1e-12):
            failed.append(f"eps2: claimed decay {doc['eps']['eps2']} exceeds the re-proved {res['eps2']}")
    return {"accepted": not failed, "failed": failed, "certificate": name, "t_range": list(t_range),
            "reproved_constants": proved, "eps": {k: res.get(k) for k in ("eps1", "eps2", "eps3")}}


def prove_certificate_for_gains(gains: Gains, name: str = "analytic", scenario: Scenario | None = None,
                                budget: int = 200, t_range=None, proof_tube: float | None = None,
                                witness=None, params: RobotParams | None = None) -> RigorousCertificate:
    """:func:`prove_certificate` on the region of ``gains``' own run (``casmm tune --require-certificate``).

    The region is :meth:`ConfigurationRegion.from_result` of :func:`~casmm.theory.runs.run_for_region`
    (the paper gains' run if these diverge), with ``delta = proof_tube`` and the theta_2 tube when
    ``proof_tube`` is given. Keep a gain set only if the result's ``rigorous`` is True. ``params``
    is the robot (default the paper's): its run, region and constants.
    """
    from casmm.theory.runs import run_for_region

    scenario = scenario or Scenario.paper(1)
    run, _ = run_for_region(gains, scenario, params=params)
    if proof_tube is None:
        region = ConfigurationRegion.from_result(run, scenario=scenario, params=params)
    else:
        region = ConfigurationRegion.from_result(run, scenario=scenario, delta=proof_tube, params=params)
    return prove_certificate(gains, name, scenario, region, t_range=t_range, budget=budget, witness=witness,
                             theta2_tube=proof_tube, params=params)


#: Constants that do not depend on the gains (M_ST and N_d are functions of t and q alone): proved once
#: per region by :func:`prove_certificates_for_gains`.
GAIN_FREE_NAMES = ("Nd", "m_hi")


def _unbounded(name: str, gains: Gains, scenario: Scenario, unbounded: dict, pc: ProvedConstants,
               params=None) -> RigorousCertificate:
    """The not-proved result for a gain set whose region has a gain-free constant unbounded within the budget."""
    init = initial_enclosure(gains, scenario, params)
    what = ", ".join(f"{n} (point value {b.lower:.4g}, {b.n_boxes} boxes)" for n, b in unbounded.items())
    return RigorousCertificate(name=name, valid=False, rigorous=False, eps1=math.inf, eps2=0.0, eps3=math.inf,
                               s=float(init["norm_z0_upper"]),
                               constants={"claimed": {n: math.inf for n in unbounded}, "enclosures": pc.to_dict()},
                               checks={}, failed=[f"gain-free constant not bounded within the box budget on this "
                                                  f"region: {what}"])


def prove_certificates_for_gains(gain_sets, name: str = "analytic", scenario: Scenario | None = None,
                                 budget: int = 30, progress=None,
                                 params: RobotParams | None = None) -> list[RigorousCertificate]:
    """:func:`prove_certificate_for_gains` for many gain sets, sharing what does not depend on the gains.

    Gain sets whose runs give the same region (e.g. every one that diverges: the paper gains' run)
    share one proof of :data:`GAIN_FREE_NAMES`. If one of them is not bounded within ``budget``
    boxes there, no certificate on that region can be proved (each needs every constant finite),
    so those gain sets get a not-proved result naming it without running their own proofs; the
    others get their full proof. Used by the gain study to redraw its Pareto front with proved
    certificates.

    Parameters
    ----------
    gain_sets : iterable of Gains
    name : {"analytic"}
        The certificate (the sdp proof needs a solver witness per gain set).
    scenario : Scenario, optional
        Default test condition 1.
    budget : int
        Branch-and-bound boxes per constant.
    progress : callable, optional
        Called with one line per proof.
    params : RobotParams, optional
        The robot (default the paper's): the runs, regions and constants of every proof.

    Returns
    -------
    list of RigorousCertificate
        In the order of ``gain_sets``.
    """
    from casmm.theory.runs import run_for_region

    if name != "analytic":
        raise ConfigError(f"certificate: expected 'analytic' for a proof over many gain sets (sdp needs a "
                          f"witness per gain set), got {name!r}")
    scenario = scenario or Scenario.paper(1)
    shared: dict = {}
    out = []
    for i, gains in enumerate(gain_sets):
        run, diverged = run_for_region(gains, scenario, params=params)
        # the region is the run's: every diverging gain set shares the paper gains' run
        key = "paper" if diverged else json.dumps(gains.to_dict(), sort_keys=True)
        region = ConfigurationRegion.from_result(run, scenario=scenario, params=params)
        if key not in shared:
            pc = prove_constants(gains, scenario, region, names=GAIN_FREE_NAMES, budget=budget, params=params)
            shared[key] = (pc, {n: pc.bounds[n] for n in GAIN_FREE_NAMES if not math.isfinite(pc.bounds[n].upper)})
        pc, unbounded = shared[key]
        cert = (_unbounded(name, gains, scenario, unbounded, pc, params) if unbounded else
                prove_certificate(gains, name, scenario, region, budget=budget, params=params))
        if progress:
            progress(f"[{i + 1} gain sets] {name}: rigorous={cert.rigorous} ({'; '.join(cert.failed)[:100]})")
        out.append(cert)
    return out
