"""Sampled check of a certificate's decrease condition on the invariant set it claims.

A certificate with a decrease condition ``V' <= -gamma V + const`` on ``{V <= c}`` (``analytic``,
``sdp``) is checked on exact free-motion dynamics at sampled states of that set: the robot's
(:class:`casmm.theory.region.ErrorSystem`) or a known-answer system's (``tests/theory/toys.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from casmm.errors import ConfigError
from casmm.theory.certificates.base import Certificate

__all__ = ["check_decrease"]


def check_decrease(cert: Certificate, claim: Callable[[], tuple[float, float]], system, n: int = 2000,
                   seed: int = 0) -> dict:
    """Check ``V' <= -gamma V + const`` (``claim() -> (gamma, const)``) at ``n`` sampled states of ``{V <= c}``.

    ``system`` provides ``horizon`` (seconds), ``complete(t, z, rng) -> (t, z, aux)`` (keeps the
    states with an admissible configuration ``aux``) and ``dynamics(t, z, aux) -> (zdot, M, Mdot)``
    (exact free-motion z-dynamics, ``M_ST`` and its time derivative). States are drawn uniformly
    in ``{xi'P xi / 2 + m_lo |r|^2 / 2 <= c}`` (a superset of the claimed invariant set
    ``{V <= c}``, ``c = max(V(z0), V_inf)``), kept where ``V <= c`` with the sample's own M, and
    the claim is checked exactly.

    Returns
    -------
    dict
        ``n_checked`` (states inside ``{V <= c}``), ``n_drawn``, ``violations``, ``worst_margin``.
    """
    level = cert.info.get("level", np.inf)
    if not np.isfinite(level):
        raise ConfigError("decrease_check: the certificate claims no bounded domain")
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
    gam, const = claim()
    inside = V <= level
    bound = -gam * V + const
    # relative round-off of V' (sums of products of O(|M||z|^2) terms)
    viol = inside & (Vd > bound + 1e-9 * np.maximum(1.0, np.abs(Vd)))
    return {"n_checked": int(inside.sum()), "n_drawn": int(n), "violations": int(viol.sum()),
            "worst_margin": float((bound - Vd)[inside].min()) if inside.any() else float("nan")}
