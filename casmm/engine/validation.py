"""The numbers of the engine study (studies/engine_validation.py), computed from finished runs.

The study schedules CasADi (:class:`~casmm.loop.SimResult`) and MuJoCo (:class:`EngineResult`)
runs of the paper's condition 1 and writes the report; what it reports of each run is computed
here, the same way for both kinds where the quantity exists in both:

* :func:`validation_metrics` — Table 6's metrics plus slip, penetration, lost contact, the
  platform accelerations and the position RMSE before the fast part of the sweep;
* :func:`platform_velocity` — ``(v, omega)``: measured in the engine, from the wheel rates in
  the CasADi runs (rolling holds there by construction);
* :func:`torque_residuals` — the Fig. 11 check summarized: RMS of applied minus casmm's inverse
  dynamics of the measured motion, in free motion and in contact;
* :func:`heading_deviation` — how far a run's platform heading strays from a reference run's (the
  self-motion the null-space term removes, issue 12).
"""

from __future__ import annotations

import numpy as np

from casmm.engine.result import EngineResult
from casmm.loop import compute_metrics
from casmm.params import RobotParams

__all__ = ["validation_metrics", "platform_velocity", "torque_residuals", "heading_deviation", "FREE_MOTION_WINDOW",
           "EARLY_END", "RESIDUAL_START"]

#: Free motion for the platform accelerations (s): after the saturated start (~0.5 s, plus the
#: arm's settling) and before the tip reaches the wall (first contact ~2.92 s).
FREE_MOTION_WINDOW = (1.0, 2.9)
#: End of the position RMSE ``rmse_p_0_7`` (s): before the fast part of the Y^w sweep (7-9 s),
#: where the halved linear command loses the heading.
EARLY_END = 7.0
#: Start of the free-motion torque residual (s): after the saturated first 0.5 s.
RESIDUAL_START = 0.5


def _nanmax_abs(x) -> float:
    return float(np.nanmax(np.abs(x))) if np.isfinite(x).any() else float("nan")


def validation_metrics(res, failure: str | None) -> dict:
    """The study's row for one run (engine or CasADi).

    Parameters
    ----------
    res : EngineResult or SimResult
    failure : str or None
        Why the run stopped early (None: it completed).

    Returns
    -------
    dict
        :func:`casmm.loop.compute_metrics` (at the scenario sample time for the engine, see
        :meth:`EngineResult.metrics`), ``max_slip``, ``max_penetration``, ``contact_lost_s``,
        ``real_time_factor``, ``completed_s``, ``failure``, ``rmse_p_0_7`` (RMSE of X^w, Y^w, Z^w
        over ``[0, EARLY_END)``); for engine runs also ``first_contact_s`` and the largest
        measured and commanded platform accelerations (``max_accel``, ``max_alpha`` over the run
        and ``*_free`` over :data:`FREE_MOTION_WINDOW`; ``max_accel_cmd``, ``max_alpha_cmd``, NaN
        without a cascade) and ``max_arm_velocity``. For CasADi runs the slip is the residual of
        (39) and the penetration the largest negative holonomic residual.
    """
    engine = isinstance(res, EngineResult)
    if engine:
        m = res.metrics()
    else:
        m = compute_metrics(res)
        m.update(max_slip=float(np.abs(res.nonholonomic).max()),
                 max_penetration=float(max(0.0, -np.min(res.Theta))), contact_lost_s=0.0,
                 real_time_factor=float(len(res.t) * res.dt / res.wall_s))
    m["completed_s"] = float(len(res.t) * res.dt)
    m["failure"] = failure
    if engine:
        touch = np.flatnonzero(res.engine_contact > 0.5)
        m["first_contact_s"] = float(res.t[touch[0]]) if touch.size else float("nan")
        a = res.platform_accelerations()
        free = (a["t"] >= FREE_MOTION_WINDOW[0]) & (a["t"] < FREE_MOTION_WINDOW[1])
        m.update(max_accel=float(np.abs(a["linear"]).max()), max_alpha=float(np.abs(a["angular"]).max()),
                 max_accel_free=float(np.abs(a["linear"][free]).max()),
                 max_alpha_free=float(np.abs(a["angular"][free]).max()),
                 max_accel_cmd=_nanmax_abs(a["linear_cmd"]), max_alpha_cmd=_nanmax_abs(a["angular_cmd"]),
                 max_arm_velocity=float(np.abs(res.nu[:, 2:]).max()))
    early = res.t < EARLY_END
    err = res.X_d[early] - res.X_T[early]
    m["rmse_p_0_7"] = np.sqrt(np.mean(err ** 2, axis=0))[[2, 0, 1]].tolist()
    return m


def platform_velocity(res, params: RobotParams | None = None):
    """``(v, omega)`` of the platform: the engine's measurement, or from the wheel rates of a CasADi
    run, ``v = r (w_R + w_L)/2``, ``omega = r (w_R - w_L)/(2 l)`` (``params``: default the paper's)."""
    if isinstance(res, EngineResult):
        return res.v, res.omega
    P = params or RobotParams.paper()
    nu = res.nu
    return P.r_w * (nu[:, 0] + nu[:, 1]) / 2, P.r_w * (nu[:, 1] - nu[:, 0]) / (2 * P.l)


def torque_residuals(res: EngineResult, surface) -> dict:
    """RMS per joint of applied minus :meth:`EngineResult.model_torques` (N m).

    Returns ``{"free", "contact", "applied_free"}``: the residual in free motion after
    :data:`RESIDUAL_START` and in the scheduled contact phase, and the RMS of the applied torque
    in that free motion (the scale the residual is read against); NaN where the run has no such
    samples. The last step is left out (its acceleration repeats the one before).
    """
    tm = res.model_torques(surface)
    r = (res.tau - tm)[:-1]
    t, c = res.t[:-1], res.contact[:-1] > 0.5
    free = (~c) & (t > RESIDUAL_START)
    return {"free": np.sqrt(np.mean(r[free] ** 2, axis=0)).tolist() if free.any() else [np.nan] * 4,
            "contact": np.sqrt(np.mean(r[c] ** 2, axis=0)).tolist() if c.any() else [np.nan] * 4,
            "applied_free": np.sqrt(np.mean(res.tau[:-1][free] ** 2, axis=0)).tolist() if free.any() else [np.nan] * 4}


def _heading(res) -> np.ndarray:
    """The platform heading ``theta`` at the scenario sample time (engine runs: every ``stride``-th control step)."""
    if isinstance(res, EngineResult):
        return np.asarray(res.data["q"])[::res.stride, 2]
    return np.asarray(res.q)[:, 2]


def heading_deviation(res, reference) -> dict:
    """RMS and largest ``|theta(t_k) - theta_ref(t_k)|`` (rad) over the samples both runs have.

    With the paper's task plant (14) as ``reference`` this measures the self-motion: (14) has no
    null space, so its heading is the one the task itself asks for, and ``heading_range`` alone
    cannot tell a platform that turns with the task from one that also spins about it.

    Parameters
    ----------
    res, reference : EngineResult or SimResult
        Runs of the same scenario (compared at the scenario's sample time, up to the shorter).

    Returns
    -------
    dict
        ``rms_heading_deviation`` and ``max_heading_deviation`` (rad).
    """
    th, ref = _heading(res), _heading(reference)
    n = min(len(th), len(ref))
    if n == 0:
        return {"rms_heading_deviation": float("nan"), "max_heading_deviation": float("nan")}
    d = th[:n] - ref[:n]
    return {"rms_heading_deviation": float(np.sqrt(np.mean(d ** 2))), "max_heading_deviation": float(np.abs(d).max())}
