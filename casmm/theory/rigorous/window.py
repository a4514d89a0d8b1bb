"""A proved certificate on a short window next to the simulation of its own gains (issue 15's ratio).

The analytic certificate closes only for gains far too stiff for RK4 at 1 ms (k ~ 1e9: closed-loop
eigenvalues of ~1e9 1/s), and only on a short window and a thin tube, because the constants are
finite there. To say how far the proved statement is from what the robot does, the gains' own run
over the window is needed: :func:`stiff_run` integrates the simulator's own closed-loop right-hand
side (:attr:`casmm.loop.ClosedLoop.rhs`, with its exact Jacobian) by an implicit Radau method,
which is stable at any stiffness; :func:`window_statement` builds the tube around that run, proves
the certificate on it (:func:`~casmm.theory.rigorous.certificate.prove_certificate`) and compares
the proved bound ``eps1 exp(-eps2 t) + eps3`` of (28) with the simulated ``||u_d - u||`` on the
window.

What it proves and assumes (docs/theory.md, section 10): the bound holds for every motion of the
free-motion closed loop whose configuration stays in the tube over the window (the tube is the
assumption, taken from the simulated run, as for every certificate here), from the scenario's
initial state, with the scenario's disturbance and parameter schedule inside the proved constants.
"""

from __future__ import annotations

import numpy as np

from casmm.control.gains import Gains
from casmm.errors import ConfigError
from casmm.scenario import Scenario
from casmm.theory.certificates.base import xi_blocks
from casmm.theory.error_model import error_model, gain_inputs
from casmm.theory.region import ConfigurationRegion
from casmm.theory.rigorous.certificate import prove_certificate

__all__ = ["stiff_run", "window_statement"]

#: Tolerances of the implicit integration: far below the millimetres the comparison is about.
RTOL, ATOL = 1e-10, 1e-12


def stiff_run(gains: Gains, scenario: Scenario, t_end: float, n_out: int = 301, params=None) -> dict:
    """The robust controller's free-motion closed loop on ``[0, t_end]`` by Radau (any stiffness).

    Parameters
    ----------
    gains : Gains
    scenario : Scenario
        Its initial state, disturbance and parameter schedule; ``t_end`` must end before the first
        contact switch (the right-hand side is integrated with ``contact = 0``).
    t_end : float
        End of the window (s).
    n_out : int
        Output samples, uniform on ``[0, t_end]``.
    params : RobotParams, optional
        The robot (default the paper's).

    Returns
    -------
    dict
        ``t`` (n_out,), ``x`` (n_out, n_x) closed-loop states, ``q`` (n_out, 5) configurations,
        ``u_err`` (n_out,) ``||u_d - u||`` (m), ``n_rhs`` right-hand-side evaluations.
    """
    from scipy.integrate import solve_ivp

    from casmm.theory.runs import closed_loop

    T1 = float(scenario.trajectory.T1)
    if not 0.0 < t_end < T1:
        raise ConfigError(f"t_end: expected 0 < t_end < T1 = {T1} s (free motion), got {t_end!r}")
    loop = closed_loop(scenario, params=params)
    inp = loop.inputs(gains)
    args = (inp["g"], inp["p_ctrl"], inp["p_plant"], inp["scales"], 0.0)

    def f(t, x):
        return np.asarray(loop.rhs(x, t, *args)[0]).ravel()

    def jac(t, x):
        return np.asarray(loop.rhs(x, t, *args)[1])

    sol = solve_ivp(f, (0.0, t_end), loop.initial_state(), method="Radau", jac=jac, rtol=RTOL, atol=ATOL,
                    dense_output=True)
    if sol.status != 0:
        raise FloatingPointError(f"stiff_run: Radau failed on [0, {t_end}] s: {sol.message}")
    ts = np.linspace(0.0, t_end, n_out)
    xs = sol.sol(ts).T
    em = error_model(scenario)
    g, p, _ = gain_inputs(gains, params, scenario)
    npl = loop.plant.n_x
    Cu = xi_blocks(gains)[3]                                        # u_d - u = Cu xi
    qs, err = [], []
    for t, x in zip(ts, xs):
        q, nu = (np.asarray(v).ravel() for v in loop.plant.measure(x[:npl], p))
        z = np.asarray(em.z_of_state(t, q, nu, x[npl:npl + 3], g, p)).ravel()
        qs.append(q)
        err.append(float(np.linalg.norm(Cu @ z[:6])))
    return {"t": ts, "x": xs, "q": np.asarray(qs), "u_err": np.asarray(err), "n_rhs": int(sol.nfev)}


def window_statement(gains: Gains, scenario: Scenario | None = None, window: float = 0.002, delta: float = 1e-4,
                     budget: int = 30, forms=("natural", "mean_value", "pencil"), params=None) -> dict:
    """Prove the analytic certificate on ``[0, window]`` around the gains' own run and compare with it.

    The tube is ``delta`` on theta, theta_1 and theta_2 around :func:`stiff_run` of the gains
    (simulated 50 % past the window so the tube's interpolation covers it). ``params`` is the
    robot (a RobotParams, default the paper's): the run and the proof alike.

    Returns
    -------
    dict
        ``certificate`` (:class:`~casmm.theory.rigorous.certificate.RigorousCertificate`), ``t``,
        ``u_err`` (simulated), ``bound`` (proved, where the certificate is rigorous; else inf),
        ``ratio_min`` / ``ratio_end`` (bound / simulated: the smallest over the window, and at its
        end), ``inside`` (fraction of the run's samples in the tube: 1 by construction, checked).
    """
    scenario = scenario or Scenario.paper(1)
    run = stiff_run(gains, scenario, 1.5 * window, params=params)
    region = ConfigurationRegion(t=run["t"], q=run["q"], delta=delta, theta2_margin=delta,
                                 source=f"Radau run of the gains on [0, {1.5 * window:g}] s ({scenario.name})")
    cert = prove_certificate(gains, "analytic", scenario, region, t_range=(0.0, window), budget=budget,
                             forms=tuple(forms), hull_split=True, theta2_tube=delta, params=params)
    on = run["t"] <= window
    t, err = run["t"][on], run["u_err"][on]
    bound = (cert.eps1 * np.exp(-cert.eps2 * t) + cert.eps3) if cert.rigorous else np.full(t.size, np.inf)
    inside = float(np.mean(region.inside(run["q"][on].T, t)))
    return {"certificate": cert, "t": t, "u_err": err, "bound": bound, "ratio_min": float(np.min(bound / err)),
            "ratio_end": float(bound[-1] / err[-1]), "inside": inside, "window": float(window), "delta": float(delta),
            "n_rhs": run["n_rhs"]}
