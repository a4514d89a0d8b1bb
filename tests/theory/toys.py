"""Known-answer systems for the Lyapunov, certificate and synthesis layers.

``DoubleIntegrator``: three decoupled axes ``m u'' = tau - d(t)`` (M = m I, C = N = 0), the
paper's controller (15)-(25) with ``B = I``, regulation to ``u_d = 0`` and the disturbance
``d(t) = D (sin t, cos t, 0)`` (``||d|| = D`` at every t). Everything the theory needs is in closed
form:

* Ntil is linear in z (no C, no N, constant M): per axis
  ``Ntil_i = m(a1+a2) r_i + (1 - m(a1^2 + a1 a2 + a2^2)) e1_i + m a1^3 e0_i`` (from
  ``e0'' = r - (a1+a2) e1 + a1^2 e0``, ``e0' = e1 - a1 e0``), so
  ``rho = max_i ||(m a1^3, 1 - m(a1^2 + a1 a2 + a2^2), m(a1 + a2))||`` for every s (rigorous);
* ``N_d = m u_d'' + d = d``: ``Nd_bar = D`` exactly; ``lambda1 = min(1, m)/2``, ``lambda2 = max(1, m)/2``.

``with_wall=True`` adds the paper's wall on axis 3 (``u_3 = 0`` in contact on ``[t_on, t_off)``,
``A_a T = [0 0 -1]``, algebraic force loop): the known answer there is
``lambda_c - lambda_h = (1 + K) e_lambda = d_3 - k_3 r_3``, so the term the paper drops is
``r'(A_aT)'(lambda_c - lambda_h) = k_3 r_3^2 - r_3 d_3``.

``DoubleIntegrator`` implements the synthesis problem contract of :mod:`casmm.theory.synthesis`
(``evaluate``, ``certify``, ``rho_at_z0``, ``tau0``, ``describe``) and the sampler/dynamics
contract of :func:`casmm.theory.certificates.decrease_check` (``horizon``, ``complete``, ``dynamics``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from casmm.control.gains import Gains
from casmm.loop import RK4_REAL_LIMIT, rk4_stability_factor
from casmm.theory import BoundCurves, Certificate, certificate_analytic, certificate_sdp


def toy_rho(gains: Gains, m: float) -> float:
    """Closed-form ``rho`` of the double integrator (the operator norm of the linear Ntil, per axis)."""
    vals = []
    for a1, a2 in zip(gains.alpha1, gains.alpha2):
        vals.append(math.sqrt((m * a1 ** 3) ** 2 + (1 - m * (a1 ** 2 + a1 * a2 + a2 ** 2)) ** 2 + (m * (a1 + a2)) ** 2))
    return max(vals)


@dataclass
class DoubleIntegrator:
    m: float = 1.0
    D: float = 0.5
    u0: tuple = (0.15, -0.15, 0.15)
    T: float = 12.0
    dt: float = 1e-3
    with_wall: bool = False
    t_on: float = 3.0
    t_off: float = 9.0
    lambda_d: float = 0.5

    def system(self, gains: Gains) -> "DoubleIntegrator":
        """A copy whose :meth:`dynamics` uses ``gains`` (the decrease_check contract has no gains argument)."""
        from dataclasses import replace

        out = replace(self)
        out._gains = gains
        return out

    # ------------------------------------------------------------------ the theory's constants
    def curves(self, gains: Gains, s_max: float = 1e3) -> BoundCurves:
        s = np.geomspace(1e-3, s_max, 25)
        one = np.ones_like(s)
        vals = {"rho": toy_rho(gains, self.m) * one, "rho_nl": 0 * one, "Nd": self.D * one, "w": self.D / self.m * one,
                "m_lo": self.m * one, "m_hi": self.m * one}
        return BoundCurves(s=s, values=vals, coverage=one, method="rigorous", where={k: [{}] * s.size for k in vals})

    def z0(self, gains: Gains) -> np.ndarray:
        # e0(0) = 0, e0'(0) = u_d - u = -u0, e0''(0) = 0 (at rest): e1 = -u0, r = (a1 + a2)(-u0)
        a12 = np.asarray(gains.alpha1) + np.asarray(gains.alpha2)
        u0 = np.asarray(self.u0, float)
        return np.r_[np.zeros(3), -u0, -a12 * u0]

    def V0(self, gains: Gains) -> float:
        z = self.z0(gains)
        return 0.5 * z[:6] @ z[:6] + 0.5 * self.m * z[6:] @ z[6:]

    def certify(self, gains: Gains, name: str):
        c = self.curves(gains)
        z0 = self.z0(gains)
        if name == "analytic":
            return certificate_analytic(gains, c, z0, self.V0(gains))
        if name == "sdp":
            return certificate_sdp(gains, c, z0, self.m * np.eye(3))
        return Certificate.invalid(name, "the toy implements the analytic and sdp certificates only")

    def rho_at_z0(self, gains: Gains) -> float:
        return toy_rho(gains, self.m)

    def describe(self) -> dict:
        return {"toy": "double integrator", "m": self.m, "D": self.D, "wall": self.with_wall}

    # ------------------------------------------------------------------ z-dynamics (free motion)
    def disturbance(self, t):
        t = np.asarray(t, float)
        return self.D * np.vstack([np.sin(t), np.cos(t), np.zeros_like(t)])

    @property
    def horizon(self) -> float:
        return self.T

    def complete(self, t, z, rng):
        return t, z, None

    def dynamics(self, t, z, aux, gains: Gains | None = None):
        gains = gains or self._gains
        k, a1, a2 = (np.asarray(v, float)[:, None] for v in (gains.k, gains.alpha1, gains.alpha2))
        e0, e1, r = z[0:3], z[3:6], z[6:9]
        e0d = e1 - a1 * e0
        e1d = r - a2 * e1
        # u_d = 0: e0'' = -u', m u'' = tau - d = k r - d  =>  r' = e0''' + (a1+a2) e0'' + a1 a2 e0'
        e0dd = e1d - a1 * e0d
        udd = (k * r - self.disturbance(t)) / self.m
        rd = -udd + (a1 + a2) * e0dd + a1 * a2 * e0d
        n = t.size
        M = np.broadcast_to(self.m * np.eye(3), (n, 3, 3))
        return np.vstack([e0d, e1d, rd]), M, np.zeros((n, 3, 3))

    # ------------------------------------------------------------------ simulation
    def simulate(self, gains: Gains) -> dict:
        """RK4 of the closed loop; state ``[u, u', e0]``; in contact ``u_3 = u_3' = 0`` (exact)."""
        k, a1, a2 = (np.asarray(v, float) for v in (gains.k, gains.alpha1, gains.alpha2))
        K = float(gains.K_lambda[0])
        n = int(round(self.T / self.dt))
        x = np.r_[np.asarray(self.u0, float), np.zeros(6)]
        out = {k_: [] for k_ in ("t", "u", "tau", "z", "lam", "cross", "contact")}

        def contact(t):
            return self.with_wall and self.t_on <= t < self.t_off

        def f(t, x):
            u, ud, e0 = x[0:3], x[3:6], x[6:9]
            e0d = -u
            e1 = e0d + a1 * e0
            r = -ud + a1 * e0d + a2 * e1
            d = self.disturbance(t)[:, 0]
            lam_d = self.lambda_d if contact(t) else 0.0
            if contact(t):
                # third row with u3'' = 0: lambda = lambda_d + (k3 r3 - d3) / (1 + K)  (algebraic loop solved)
                lam = lam_d + (k[2] * r[2] - d[2]) / (1 + K)
            else:
                lam = 0.0
            lam_c = lam_d + K * (lam_d - lam)
            tau = k * r + np.r_[0.0, 0.0, lam_c]
            udd = (tau - d + np.r_[0.0, 0.0, -lam]) / self.m
            if contact(t):
                udd[2] = 0.0
            return np.r_[ud, udd, e0d], tau, r, lam, lam_c, np.r_[e0, e1, r]

        for i in range(n):
            t = i * self.dt
            if contact(t):
                x[2], x[5] = 0.0, 0.0
            k1, tau, r, lam, lam_c, z = f(t, x)
            out["t"].append(t)
            out["u"].append(x[0:3].copy())
            out["tau"].append(tau)
            out["z"].append(z)
            out["lam"].append(lam)
            out["cross"].append(r @ np.array([0, 0, -1.0]) * (lam_c - lam))
            out["contact"].append(contact(t))
            h = self.dt
            k2 = f(t + h / 2, x + h / 2 * k1)[0]
            k3 = f(t + h / 2, x + h / 2 * k2)[0]
            k4 = f(t + h, x + h * k3)[0]
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return {k_: np.asarray(v) for k_, v in out.items()}

    def closed_loop_matrix(self, gains: Gains) -> np.ndarray:
        """Free-motion ``z' = A z`` of the toy (block per axis), for the RK4 stiffness check."""
        t = np.zeros(9)
        cols = []
        for j in range(9):
            z = np.zeros((9, 1))
            z[j] = 1.0
            cols.append(self.dynamics(t[:1], z, None, gains)[0][:, 0] - self.dynamics(t[:1], 0 * z, None, gains)[0][:, 0])
        return np.array(cols).T

    def tau0(self, gains: Gains) -> float:
        return float(np.abs(np.asarray(gains.k) * self.z0(gains)[6:]).max())

    def evaluate(self, gains: Gains) -> dict:
        ev = np.linalg.eigvals(self.closed_loop_matrix(gains))
        fac = rk4_stability_factor(ev[ev.real < 0] * self.dt)
        if fac.size and fac.max() > 1 + 1e-6:
            return {"refused": f"RK4 unstable: |R(lambda h)| = {fac.max():.3g} > 1 "
                               f"(|lambda| h = {np.abs(ev).max() * self.dt:.3g}, limit {RK4_REAL_LIMIT:.3f})",
                    "tau0": self.tau0(gains)}
        sim = self.simulate(gains)
        err = np.linalg.norm(sim["u"], axis=1)
        return {"refused": "", "peak_tau": float(np.abs(sim["tau"]).max()), "tau0": self.tau0(gains),
                "rmse": float(np.sqrt(np.mean(err ** 2))), "u_err": err, "t": sim["t"]}
