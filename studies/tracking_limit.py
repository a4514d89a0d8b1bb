"""Can RMSE_p <= 2 cm be reached under the engine's torque limits? (issue 13 follow-up)

Writes ``tracking_limit.md`` (default into results/): per paper condition,

1. the optimal open-loop tracking of the first ``--horizon`` seconds on casmm's joint plant under
   the limits (:func:`casmm.theory.synthesis.limits.optimal_tracking`), one solve per world axis
   (that axis' error alone) and one balanced solve (weights 3, 1, 1 on x, y, z), each re-run at 1 ms;
2. the robust law with the embedded study's hand gains in the sampled loop under the same limits
   (1 kHz, force delayed one sample and filtered, joint plant), its error split into the window and
   the rest of the run;
3. the relaxation lower bound (:func:`relaxed_lower_bound`) with the tip's acceleration capacity
   sampled along the optimal trajectories.

Run: ``python studies/tracking_limit.py [--out DIR] [--horizon 1.0] [--intervals 100]``
(about 2-5 min per solve on one free core).

``--law-front`` instead writes ``law_front.md`` (+ ``.json``): how close the robust law itself gets to
"RMSE_p <= 2 cm on every axis" under the same limits (:func:`law_front`: a scan of the x gains, then
Nelder-Mead on the nine position gains minimising the worst axis in condition 1), and whether the
result survives condition 2, the joint plant and MuJoCo (about 5 min).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from casmm.control import RobustController
from casmm.loop import SampledLoop
from casmm.loop.sampled import ActuatorLimits
from casmm.scenario.conditions import Scenario
from casmm.theory.synthesis.limits import (LimitOptions, acceleration_capacity, optimal_tracking, relaxed_lower_bound,
                                           resimulate)
from casmm.theory.synthesis.sampled import HAND_FILTER_TAU, HAND_GAINS

T3 = 12.0
WEIGHTS = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0), "balanced": (3.0, 1.0, 1.0)}


def _cm(sq: float) -> float:
    """A window's sum of squared errors (m^2 s) as its share of RMSE over T3, in cm."""
    return 100 * math.sqrt(max(sq, 0.0) / T3)


def closed_loop(condition: int, horizon: float) -> dict:
    """Hand gains in the sampled joint loop under the limits: squared error in and after the window."""
    lp = SampledLoop(RobustController(), Scenario.paper(condition), plant="joint", delay=1,
                     filter_tau=HAND_FILTER_TAU, limits=ActuatorLimits.from_params())
    res = lp.run(gains=HAND_GAINS, check=False)
    e = np.asarray(res.data["X_d"]) - np.asarray(res.data["X_T"])
    e = np.c_[e[:, 2], e[:, 0], e[:, 1]]
    k = int(round(horizon / lp.dt))
    return {"window": dict(zip("xyz", ((e[:k] ** 2).sum(0) * lp.dt).tolist())),
            "rest": dict(zip("xyz", ((e[k:] ** 2).sum(0) * lp.dt).tolist())),
            "rmse": dict(zip("xyz", np.sqrt((e ** 2).mean(0)).tolist())), "diverged_at": res.provenance["diverged_at"]}


def study(condition: int, horizon: float, intervals: int) -> dict:
    out = {"condition": condition, "solves": {}}
    states = []
    for name, w in WEIGHTS.items():
        r = optimal_tracking(LimitOptions(condition=condition, horizon=horizon, n_intervals=intervals, weights=w,
                                          hessian="limited-memory", max_iter=3000))
        out["solves"][name] = {"status": r.status, "wall_s": r.wall_s, "grid_sq": r.window_sq,
                               "rerun_sq": resimulate(r)}
        states.append((r.t, r.state))
    out["closed_loop"] = closed_loop(condition, horizon)
    out["bound"] = {}
    for a in "xyz":
        cap = max(float(acceleration_capacity(condition, t, s, a).max()) for t, s in states)
        out["bound"][a] = {"a_max": cap, "sq": relaxed_lower_bound(condition, cap, 3.0, a)}
    return out


def _sampled(gains, condition, plant="task", null_space="off"):
    """The shipping loop of the study: 1 kHz, force delayed one sample through the hand filter, limits."""
    ctrl = _with_term(gains, null_space)
    lp = SampledLoop(ctrl, Scenario.paper(condition), plant=plant, delay=1, filter_tau=HAND_FILTER_TAU,
                     limits=ActuatorLimits.from_params(), substeps=2 if plant == "joint" else 1)
    res = lp.run(check=False)
    m = res.metrics(self_motion=False)
    return {"rmse_p": [m["rmse_x"], m["rmse_y"], m["rmse_z"]], "rmse_f": m["rmse_f"],
            "diverged_at": res.provenance["diverged_at"]}


def _with_term(gains, mode: str):
    """The robust law with ``gains`` and, unless ``mode`` is off, the recommended null-space term's gains."""
    from casmm.control.null_space import recommended, with_null_space

    return with_null_space(RobustController(gains), mode, recommended("robust")[1])


def law_front(max_evaluations: int = 300) -> dict:
    """The robust law's best worst-axis RMSE_p under the limits (condition 1, task plant; simulated).

    Scan: k_x in {200, 400, 800} x alpha1_x in {3, 6, 12} (the hand gains' other entries). Then
    Nelder-Mead (scipy, deterministic) over the logs of the nine position gains k, alpha1, alpha2
    (K_lambda and the filter at the hand values: they set the force loop, not the approach) from the
    scan's best, on ``max_a RMSE_a``. The result is re-run on condition 2, on the joint plant with
    and without the damping null-space term, and in MuJoCo (torque mode, delayed force through the
    filter; the engine study's scene), where a design that tracks in casmm's loop can still tip over
    or chatter (TV_tau).
    """
    from scipy.optimize import minimize

    from casmm.control.gains import gain_vector
    from casmm.theory.synthesis.problem import gains_from_vector

    g0 = np.asarray(gain_vector(HAND_GAINS), float)

    def design(z):
        g = g0.copy()
        g[:9] = g0[:9] * np.exp(z)
        return gains_from_vector(g)

    def worst(z):
        r = _sampled(design(z), 1)
        return 1e3 if r["diverged_at"] is not None or not np.all(np.isfinite(r["rmse_p"])) else max(r["rmse_p"])

    scan = []
    for kx in (200.0, 400.0, 800.0):
        for a1x in (3.0, 6.0, 12.0):
            z = np.zeros(9)
            z[2], z[5] = math.log(kx / g0[2]), math.log(a1x / g0[5])
            scan.append({"k_x": kx, "alpha1_x": a1x, "worst": worst(z), "z": z})
    start = min(scan, key=lambda r: r["worst"])
    tic = time.perf_counter()
    res = minimize(worst, start["z"], method="Nelder-Mead", options={"maxfev": max_evaluations, "xatol": 1e-3,
                                                                      "fatol": 1e-5})
    best = design(res.x)
    out = {"scan": [{k: v for k, v in r.items() if k != "z"} for r in scan], "nm_wall_s": time.perf_counter() - tic,
           "nm_evaluations": int(res.nfev), "gains": best.to_dict(), "hand": {}, "best": {}}
    for name, g in (("hand", HAND_GAINS), ("best", best)):
        for cond in (1, 2):
            out[name][f"task c{cond}"] = _sampled(g, cond)
            for ns in ("off", "damp"):
                out[name][f"joint {ns} c{cond}"] = _sampled(g, cond, "joint", ns)
            out[name].update(_engine(g, cond))
    out["tv_by_time"] = _tv_by_time(best)
    return out


def _tv_by_time(gains, ends=(1.0, 3.0, 9.0, 12.0)) -> dict:
    """When the torques of ``gains`` chatter in MuJoCo: TV_tau of the ``damp`` run in condition 1 up to
    each end time (the free approach, the contact phase [3, 9) s, the free retreat)."""
    try:
        from casmm.engine import EngineLoop, EngineOptions
    except ImportError as exc:
        return {"failure": f"not run: {exc}"}
    tv = {}
    for end in ends:
        opts = EngineOptions(mode="torque", force_measurement="delayed", filter_tau=HAND_FILTER_TAU)
        ctrl = _with_term(gains, "damp")
        with np.errstate(all="ignore"):
            # just before the contact switch at 3 s, so that window holds free motion only
            res = EngineLoop(ctrl, Scenario.paper(1), opts).run(duration=end - 1e-2 if end == 3.0 else end,
                                                                raise_on_failure=False)
        m = res.metrics()
        tv[f"{end:g}"] = sum(m.get(k, math.nan) for k in ("tv_tauL", "tv_tauR", "tv_tau1", "tv_tau2"))
    return tv


def _engine(gains, condition) -> dict:
    """MuJoCo torque mode, delayed force through the hand filter, without and with the damping term."""
    try:
        from casmm.engine import EngineLoop, EngineOptions
    except ImportError as exc:                       # the optional dependency; the row says why it is missing
        return {"mujoco": {"failure": f"not run: {exc}"}}
    rows = {}
    for ns in ("off", "damp"):
        opts = EngineOptions(mode="torque", force_measurement="delayed", filter_tau=HAND_FILTER_TAU)
        ctrl = _with_term(gains, ns)
        with np.errstate(all="ignore"):
            res = EngineLoop(ctrl, Scenario.paper(condition), opts).run(raise_on_failure=False)
        m = res.metrics() if res.duration > 0.5 else {}
        rows[f"mujoco {ns} c{condition}"] = {
            "failure": res.failure, "duration": res.duration,
            "rmse_p": [m.get(f"rmse_{a}", math.nan) for a in "xyz"], "rmse_f": m.get("rmse_f", math.nan),
            "tv": sum(m.get(k, math.nan) for k in ("tv_tauL", "tv_tauR", "tv_tau1", "tv_tau2"))}
    return rows


def law_front_report(r) -> str:
    L = ["# How close does the robust law get to RMSE_p <= 2 cm per axis?", "",
         "Generated by `python studies/tracking_limit.py --law-front`; do not edit. All numbers *simulated*: "
         "1 kHz, force delayed one sample through the 20 ms filter, limits "
         f"{ActuatorLimits.from_params().tau_lim.tolist()} N m; the search minimises the worst axis of condition 1 "
         f"on the task plant ({r['nm_evaluations']} Nelder-Mead evaluations, {r['nm_wall_s']:.0f} s, from the best "
         "point of the scan). docs/control.md, \"Can 2 cm be reached under the limits?\", reads them.", "",
         "Scan (k_x, alpha1_x; worst axis, cm): " + ", ".join(f"({s['k_x']:g}, {s['alpha1_x']:g}): "
                                                           f"{100 * s['worst']:.2f}" for s in r["scan"]), "",
         "Best gains: " + "; ".join(f"{k} = {', '.join(f'{v:.4g}' for v in vals)}" for k, vals in r["gains"].items()),
         "", "| design | loop | ran | RMSE_p x / y / z (cm) | RMSE_f (N) | TV_tau (N m) |", "|---|---|---|---|---|---|"]
    for name in ("hand", "best"):
        for loop, row in r[name].items():
            ran = ("diverged" if row.get("diverged_at") is not None else
                   row["failure"] if row.get("failure") else "12 s")
            tv = f"{row['tv']:.0f}" if "tv" in row else "–"
            rm = " / ".join(f"{100 * v:.2f}" for v in row.get("rmse_p", [math.nan] * 3))
            L.append(f"| {name} | {loop} | {ran} | {rm} | {row.get('rmse_f', math.nan):.3f} | {tv} |")
    tv = r.get("tv_by_time", {})
    if "failure" not in tv:
        ends = list(tv)
        L += ["", "When the best gains chatter (MuJoCo, `damp`, condition 1; TV_τ accumulated up to each time, "
              "N m): " + ", ".join(f"{e} s: {tv[e]:.3g}" for e in ends)]
    return "\n".join(L) + "\n"


def report(rows, horizon) -> str:
    L = ["# Can RMSE_p <= 2 cm be reached under the torque limits?", "",
         "Generated by `studies/tracking_limit.py`; do not edit. docs/control.md \"Can 2 cm be reached under "
         "the limits?\" says what each number proves.", "",
         f"Window [0, {horizon:g}] s of Table 3, limits {ActuatorLimits.from_params().tau_lim.tolist()} N m, "
         "joint plant (6), true plant of the condition. Shares are `sqrt(sum_k e_k^2 dt / T3)` in cm "
         "(1 ms samples).", "",
         "| condition | what | x | y | z | kind |", "|---|---|---|---|---|---|"]
    for r in rows:
        c = r["condition"]
        for name, s in r["solves"].items():
            sq = s["rerun_sq"]
            L.append(f"| {c} | optimum, {name} objective ({s['status']}, {s['wall_s']:.0f} s) | "
                     + " | ".join(f"{_cm(sq[a]):.2f}" for a in "xyz") + " | achievable (local optimum) |")
        cl = r["closed_loop"]
        L.append(f"| {c} | hand gains, window | " + " | ".join(f"{_cm(cl['window'][a]):.2f}" for a in "xyz")
                 + " | simulated |")
        L.append(f"| {c} | hand gains, rest of the run | " + " | ".join(f"{_cm(cl['rest'][a]):.2f}" for a in "xyz")
                 + " | simulated |")
        L.append(f"| {c} | hand gains, RMSE_p | " + " | ".join(f"{100 * cl['rmse'][a]:.2f}" for a in "xyz")
                 + " | simulated |")
        bal = r["solves"]["balanced"]["rerun_sq"]
        L.append(f"| {c} | balanced optimum + hand gains' rest | "
                 + " | ".join(f"{_cm(bal[a] + cl['rest'][a]):.2f}" for a in "xyz") + " | estimated |")
        b = r["bound"]
        caps = ", ".join(f"{b[a]['a_max']:.0f}" for a in "xyz")
        L.append(f"| {c} | relaxation lower bound (a_max {caps} m/s^2) | "
                 + " | ".join(f"{_cm(b[a]['sq']):.2f}" for a in "xyz") + " | bound given a_max (a_max sampled) |")
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results")
    ap.add_argument("--horizon", type=float, default=1.0)
    ap.add_argument("--intervals", type=int, default=100)
    ap.add_argument("--law-front", action="store_true",
                    help="write law_front.md: the robust law's own best worst-axis RMSE_p (about 5 min)")
    ap.add_argument("--max-evaluations", type=int, default=300, help="--law-front: Nelder-Mead evaluations")
    a = ap.parse_args(argv)
    tic = time.perf_counter()
    if a.law_front:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        r = law_front(a.max_evaluations)
        (out / "law_front.md").write_text(law_front_report(r) + f"\nWall time {time.perf_counter() - tic:.0f} s.\n")
        (out / "law_front.json").write_text(json.dumps(r, indent=1, default=float))
        return 0
    rows = [study(c, a.horizon, a.intervals) for c in (1, 2)]
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "tracking_limit.md").write_text(report(rows, a.horizon) + f"\nWall time {time.perf_counter() - tic:.0f} s.\n")
    (out / "tracking_limit.json").write_text(json.dumps(rows, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
