"""Shipping report: gains synthesised on the loop that ships, checked in casmm, MuJoCo and the exported C.

Writes ``results/shipped_gains.json`` — a gains file (``casmm engine --gains`` reads it) whose
``"sensor"`` section is the force-sensor model and control rate the gains assume, with the
report's numbers under ``"report"`` — and ``results/shipped_gains.md``.

1. Synthesis: :func:`casmm.theory.synthesis.sampled.tune_sampled` on the ``ship-train`` scenario
   set (normalised steepest descent with exact gradients by the sampled loop's discrete adjoint,
   rough scenarios by value only, and Nelder-Mead at the same wall time as the comparison), started from the embedded study's hand-derived gains (k_3 =
   200, K_lambda = 1.1, 20 ms filter), ``--max-iter`` iterations (what binds, so the result does not
   depend on the machine's speed; ``--time-limit`` is a cap); then
   :func:`~casmm.theory.synthesis.sampled.tune_nelder_mead`, Nelder-Mead with a fixed budget of
   ``--nm-evaluations`` values (deterministic too). The shipped gains are the better of these two
   deterministic results on the training objective. The equal-time baseline is wall-time limited,
   so its numbers (and every wall time) are not reproducible bit for bit.
2. casmm's sampled loop, every scenario of ``ship-train`` and ``ship-validate``: the shipped
   gains, the hand gains and Table 5 (with the hand filter), metrics and the robust objective.
3. MuJoCo (``casmm.engine``): torque and cascade modes (the cascade with the arm angle command's
   anti-windup and the stiffer arm servo, :data:`SHIP_CASCADE`, also written into the gains file),
   conditions 1 and 2, the full 12 s with the one-sample-delayed force through each design's
   filter, at 1 kHz; then the cascade with the servos of :data:`SERVO_VARIANTS` (the robot's
   default, the shipped one, half its damping) for the shipped and the hand gains.
4. The C export with the shipped gains and the filter inside the exported loop step
   (``casmm.export.export(..., delay=1, filter_tau=tau_f, build=True)``) and its ``make check``.

Resumable: every finished piece is a row of a :class:`casmm.store.RowStore` (``--rows``, stamped
with the sources it depends on), so a rerun recomputes only what is missing or stale.
"""

from __future__ import annotations

import argparse
import logging
import math
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from casmm.control import make_controller
from casmm.control.gains import Gains, SensorModel
from casmm.engine.cascade import CascadeSettings
from casmm.engine.loop import EngineLoop, EngineOptions
from casmm.scenario import Scenario
from casmm.scenario.sets import ScenarioSet
from casmm.store import RowStore, atomic_write_text, cache_dir, configure_progress_log, digest, source_digest
from casmm.theory.synthesis.sampled import (HAND_FILTER_TAU, HAND_GAINS, SampledProblem, SampledSetup,
                                            tune_nelder_mead, tune_sampled)

ROOT = Path(__file__).resolve().parents[1]
LOG = logging.getLogger("casmm.studies.shipped_gains")
#: What the rows depend on (a change to any of these recomputes them).
SOURCES = ("casmm/loop", "casmm/control", "casmm/model", "casmm/scenario", "casmm/engine", "casmm/export",
           "casmm/theory/synthesis", "studies/shipped_gains.py")
#: The issue's targets (1-sample delayed sensor at 1 kHz, engine torque and cascade, conditions 1 and 2).
TARGET_RMSE_P = 0.02
TARGET_RMSE_F = 0.5
#: The arm joint servo shipped with the gains (Kp, Ki, Kd): twice the default's stiffness at its damping ratio
#: (Ki = 5 Kp, Kd = 3 sqrt(Kp / 100); omega_n 82 rad/s, zeta 0.87 on the 0.03 kg m^2 arm inertia). The default
#: (100, 500, 3) lets a ~25 Hz joint-2 oscillation build up with the shipped gains (the "servo" section).
SHIP_ARM_PID = (200.0, 1000.0, 3.0 * math.sqrt(2.0))
#: The cascade the shipped gains run on (docs/control.md, "The cascade mode"): the model rate of the law's
#: torque, the arm angle command's anti-windup and the arm servo above. Written into the gains file's
#: "cascade" section.
SHIP_CASCADE = CascadeSettings(arm_anti_windup=True, arm_pid=SHIP_ARM_PID)
#: The servo comparison (section 3b): the robot's default, the shipped one, the shipped stiffness at half its damping.
SERVO_VARIANTS = (("default", CascadeSettings(arm_anti_windup=True)), ("shipped", SHIP_CASCADE),
                  ("half damping", CascadeSettings(arm_anti_windup=True,
                                                   arm_pid=(SHIP_ARM_PID[0], SHIP_ARM_PID[1], SHIP_ARM_PID[2] / 2))))
ENGINE_KEYS = ("rmse_x", "rmse_y", "rmse_z", "rmse_f", "tv_tauL", "tv_tauR", "tv_tau1", "tv_tau2", "tec", "peak_tau")


def _say(msg: str) -> None:
    LOG.info(msg)


def _design(name, gains: Gains, filter_tau):
    return {"name": name, "gains": gains, "filter_tau": filter_tau}


def tune_row(rows, problem, time_limit, max_iter) -> dict:
    """The synthesis (cached): shipped gains, tau_f, objective, both searches' records."""
    key = digest("tune", problem.describe(), time_limit, max_iter, length=24)
    row = rows.get(key)
    if row is not None:
        return row
    out = tune_sampled(problem, time_limit=time_limit, max_iter=max_iter, baseline=True, progress=_say)
    g, b = out["gradient"], out["baseline"]
    row = {"key": key, "section": "tune",
           "gradient": {"gains": g.gains.to_dict(), "filter_tau": g.provenance["filter_tau"], "J": g.objective,
                        "J_start": g.provenance["J_start"], "status": g.status, "wall_s": g.wall_s,
                        "method": g.provenance["method"], "rough": g.provenance.get("rough_scenarios", []),
                        "n_iterations": len(g.history) - 1, "rejected": len(g.provenance["rejected_iterates"])},
           "baseline": {"gains": b.gains.to_dict(), "filter_tau": b.provenance["filter_tau"], "J": b.objective,
                        "status": b.status, "wall_s": b.wall_s, "n_evaluations": b.provenance["n_evaluations"]}}
    return rows.add(row)


def nelder_mead_row(rows, problem, max_evaluations) -> dict:
    """The derivative-free search with a fixed evaluation budget (cached; deterministic)."""
    key = digest("nelder-mead", problem.describe(), max_evaluations, length=24)
    row = rows.get(key)
    if row is not None:
        return row
    r = tune_nelder_mead(problem, max_evaluations=max_evaluations, progress=_say)
    row = {"key": key, "section": "nelder-mead", "gains": r.gains.to_dict(), "filter_tau": r.provenance["filter_tau"],
           "J": r.objective, "status": r.status, "wall_s": r.wall_s, "n_evaluations": r.provenance["n_evaluations"],
           "rejected": len(r.provenance["rejected_iterates"])}
    return rows.add(row)


def sampled_row(rows, problem: SampledProblem, design) -> dict:
    """Every scenario of ``problem`` with ``design`` in casmm's sampled loop (cached)."""
    key = digest("sampled", problem.describe(), design["gains"].to_dict(), design["filter_tau"], length=24)
    row = rows.get(key)
    if row is not None:
        return row
    tic = time.perf_counter()
    with np.errstate(all="ignore"):
        ev = problem.evaluate(design["gains"], design["filter_tau"], margin=True)
        J = problem.robust_value(design["gains"], design["filter_tau"])
    row = {"key": key, "section": "sampled", "design": design["name"], "set": problem.scenarios.name,
           "evaluation": ev, "objective": J, "wall_s": time.perf_counter() - tic}
    _say(f"  sampled {design['name']:10s} on {problem.scenarios.name}: J = {J['J']:.4g} "
         f"{'refused: ' + ev['refused'] if ev['refused'] else ''}")
    return rows.add(row)


#: Windows of the force error's split (s): the approach, the contact onset, loaded contact, the retreat.
FORCE_WINDOWS = ((0.0, 3.0), (3.0, 3.5), (3.5, 9.0), (9.0, 12.0 + 1e-9))


def force_windows(res) -> list:
    """Where a run's force error is: per :data:`FORCE_WINDOWS`, its share of ``sum e_lambda^2`` and its rms (N)."""
    t = np.asarray(res.data["t"]).ravel()
    e = (np.asarray(res.data["lambda_d"]) - np.asarray(res.data["lambda_h"])).ravel()
    total = float((e ** 2).sum())
    out = []
    for a, b in FORCE_WINDOWS:
        w = (t >= a) & (t < b)
        sq = float((e[w] ** 2).sum())
        out.append({"from": a, "to": min(b, 12.0), "share": sq / total if total > 0 else 0.0,
                    "rms": math.sqrt(sq / w.sum()) if w.any() else math.nan})
    return out


def engine_row(rows, design, mode, condition, cascade: CascadeSettings | None = None) -> dict:
    """One MuJoCo run: ``mode``, the condition, delayed force through the design's filter, 1 kHz (cached);
    the cascade mode with ``cascade`` (default :data:`SHIP_CASCADE`)."""
    cascade = (cascade or SHIP_CASCADE) if mode == "cascade" else CascadeSettings()
    key = digest("engine", design["gains"].to_dict(), design["filter_tau"], mode, condition, cascade.to_dict(),
                 length=24)
    row = rows.get(key)
    if row is not None:
        return row
    opts = EngineOptions(mode=mode, force_measurement="delayed", filter_tau=design["filter_tau"], cascade=cascade)
    tic = time.perf_counter()
    with np.errstate(all="ignore"):
        res = EngineLoop(make_controller("robust", design["gains"]), Scenario.paper(condition), opts).run(
            raise_on_failure=False)
    m = res.metrics() if res.duration > 0.5 else {}
    windows = force_windows(res) if res.failure is None else None
    row = {"key": key, "section": "engine", "design": design["name"], "mode": mode, "condition": condition,
           "force_windows": windows,
           "arm_pid": list(cascade.arm_pid) if mode == "cascade" else None,
           "failure": res.failure, "duration": res.duration,
           "metrics": {k: float(m[k]) for k in ENGINE_KEYS if k in m}, "wall_s": time.perf_counter() - tic}
    _say(f"  engine {design['name']:10s} {mode:7s} c{condition}: "
         f"{'full 12 s' if res.failure is None else 'failed at %.2f s (%s)' % (res.duration, res.failure)}")
    return rows.add(row)


def export_row(rows, design, build_dir: Path) -> dict:
    """The C export of the design (delay 1, its filter inside the exported loop step), built and ``make check``ed."""
    from casmm.export import export

    key = digest("export", design["gains"].to_dict(), design["filter_tau"], length=24)
    row = rows.get(key)
    if row is not None:
        return row
    if shutil.which("make") is None or shutil.which("cc") is None and shutil.which("gcc") is None:
        return {"key": key, "section": "export", "skipped": "no make / C compiler"}
    folder = build_dir / "shipped_export"
    tic = time.perf_counter()
    res = export(folder, gains=design["gains"], delay=1, filter_tau=design["filter_tau"], build=True)
    check = subprocess.run(["make", "-s", "-C", str(folder), "check"], capture_output=True, text=True,
                           stdin=subprocess.DEVNULL)
    man = res.manifest
    row = {"key": key, "section": "export", "check_returncode": check.returncode,   # (the folder is temporary)
           "check_log": (check.stdout + check.stderr).strip()[-2000:],
           "force_measurement": man.get("force_measurement"),
           "reference_metrics": man.get("closed_loop", {}).get("reference_metrics_python"),
           "wall_s": time.perf_counter() - tic}
    _say(f"  export: make check {'passed' if check.returncode == 0 else 'FAILED'}")
    return rows.add(row)


# --------------------------------------------------------------------------------------------- report
def _f(v, spec=".4g"):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return format(v, spec)


def _tv(m):
    return sum(m.get(k, float("nan")) for k in ("tv_tauL", "tv_tauR", "tv_tau1", "tv_tau2"))


def report(tune, designs, sampled, engine, exp, wall_s, servo=()) -> str:
    g, b, nm = tune["gradient"], tune["baseline"], tune["fixed_budget"]
    ship = designs[0]
    L = ["# Shipped gains: synthesis on the sampled-data loop", "",
         "Generated by `studies/shipped_gains.py` (issue 13); do not edit. Gains file: `results/shipped_gains.json` "
         "(its `\"sensor\"` section is the sensor model below; `casmm engine --force-measurement delayed --gains "
         "results/shipped_gains.json` uses its filter, and `--mode cascade` its `\"cascade\"` section: the arm angle "
         "command's anti-windup and the arm servo).", "",
         "## The gains and the sensor model they assume", "",
         f"* k = {', '.join(_f(v) for v in ship['gains'].k)}; "
         f"alpha1 = {', '.join(_f(v) for v in ship['gains'].alpha1)}; "
         f"alpha2 = {', '.join(_f(v) for v in ship['gains'].alpha2)}; K_λ = {_f(ship['gains'].K_lambda[0])}",
         f"* force sensor: delay 1 sample, first-order filter tau_f = {_f(ship['filter_tau'] * 1e3)} ms; "
         "control rate 1000 Hz (ZOH), torque limits 3 / 3 / 10 / 10 N m (wheels also by traction mu N r_w).",
         "* Search (simulated): normalised steepest descent with a value line search, exact gradients (the sampled "
         "loop's discrete adjoint, casmm.loop.adjoint), rough scenarios by value only "
         f"on `ship-train`, the log-sum-exp worst case of the per-scenario objective normalised by the hand gains "
         f"(hand gains = 6 per scenario): {_f(g['J_start'])} -> {_f(g['J'])} in {_f(g['wall_s'], '.0f')} s "
         f"({g['n_iterations']} iterations; {g['rejected']} better iterates refused by the simulation checks; "
         f"rough: {', '.join(g.get('rough', [])) or 'none'}). "
         f"Nelder-Mead at the same wall time ({b['n_evaluations']} evaluations): {_f(b['J'])} "
         f"({'the gradient search is better' if g['J'] < b['J'] else 'the baseline is as good or better'}; "
         "docs/control.md, \"Rough scenarios\").",
         f"* Nelder-Mead with a fixed budget of {nm['n_evaluations']} evaluations (deterministic; {_f(nm['wall_s'], '.0f')} s): "
         f"{_f(nm['J'])}. **Shipped: the {tune['shipped_from']} result**, the better of the two deterministic "
         "searches on ship-train (both passed the same simulation checks).",
         "", "## casmm's sampled loop, every scenario", "",
         "Objective: the robust value on the set (lower is better; the hand gains score the log-sum-exp of 6 per "
         "scenario). `refused`: diverged, chattering at the torque limits, or not surviving 2 x K_λ.", "",
         "| design | set | objective | refused | mean RMSE_p x / y / z (m) | worst RMSE_p x | mean RMSE_f (N) | "
         "worst RMSE_f | mean TV_τ (N m) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in sampled:
        ev = r["evaluation"]
        L.append(f"| {r['design']} | {r['set']} | {_f(r['objective']['J'])} | {ev['refused'][:70] or 'no'} | "
                 f"{_f(ev.get('rmse_x'))} / {_f(ev.get('rmse_y'))} / {_f(ev.get('rmse_z'))} | "
                 f"{_f(ev.get('worst_rmse_x'))} | {_f(ev.get('rmse_f'))} | {_f(ev.get('worst_rmse_f'))} | "
                 f"{_f(ev.get('tv'))} |")
    val = {r["design"]: r for r in sampled if r["set"] == "ship-validate"}
    L += ["", "Per scenario (validation set, objective per scenario):", "",
          "| scenario | " + " | ".join(d["name"] for d in designs) + " |", "|---|" + "---|" * len(designs)]
    names = list(val[designs[0]["name"]]["objective"]["per_scenario"])
    for n in names:
        L.append(f"| {n} | " + " | ".join(_f(val[d["name"]]["objective"]["per_scenario"].get(n)) for d in designs)
                 + " |")
    L += ["", "## MuJoCo: one-sample-delayed force through the filter, 1 kHz, 12 s", "",
          f"Targets (issue 13): full 12 s, RMSE_p <= {TARGET_RMSE_P} m per axis, RMSE_f <= {TARGET_RMSE_F} N.", "",
          "| design | mode | cond. | ran | RMSE_p x / y / z (m) | RMSE_f (N) | TV_τ total (N m) | meets targets |",
          "|---|---|---|---|---|---|---|---|"]
    for r in engine:
        m = r["metrics"]
        ok = r["failure"] is None and all(m.get(k, 1) <= TARGET_RMSE_P for k in ("rmse_x", "rmse_y", "rmse_z")) \
            and m.get("rmse_f", 1) <= TARGET_RMSE_F
        ran = "12 s" if r["failure"] is None else f"failed at {r['duration']:.2f} s: {r['failure'][:50]}"
        L.append(f"| {r['design']} | {r['mode']} | {r['condition']} | {ran} | {_f(m.get('rmse_x'))} / "
                 f"{_f(m.get('rmse_y'))} / {_f(m.get('rmse_z'))} | {_f(m.get('rmse_f'))} | {_f(_tv(m))} | "
                 f"{'yes' if ok else 'no'} |")
    split = [r for r in engine if r["design"] == "shipped" and r.get("force_windows")]
    if split:
        L += ["", "Where the shipped gains' force error is (share of the squared error / rms in the window, N):", "",
              "| mode | cond. | " + " | ".join(f"{w[0]:g}-{min(w[1], 12.0):g} s" for w in FORCE_WINDOWS) + " |",
              "|---|---|" + "---|" * len(FORCE_WINDOWS)]
        for r in split:
            L.append(f"| {r['mode']} | {r['condition']} | " + " | ".join(
                f"{100 * w['share']:.0f} % / {_f(w['rms'], '.3g')}" for w in r["force_windows"]) + " |")
    if servo:
        L += ["", "## The arm servo in cascade mode", "",
              "The same runs (cascade, anti-windup on) with three arm joint servos: the robot's default, the one "
              "shipped in the gains file's `\"cascade\"` section (`arm_pid`), and the shipped stiffness at half its "
              "damping (docs/engine.md, \"cascade\" settings).", "",
              "| design | servo | Kp / Ki / Kd | cond. | ran | RMSE_p x / y / z (m) | RMSE_f (N) | TV_τ total (N m) |",
              "|---|---|---|---|---|---|---|---|"]
        for name, r in servo:
            m = r["metrics"]
            ran = "12 s" if r["failure"] is None else f"failed at {r['duration']:.2f} s: {r['failure'][:50]}"
            L.append(f"| {r['design']} | {name} | {' / '.join(_f(v, '.3g') for v in r['arm_pid'])} | {r['condition']} | "
                     f"{ran} | {_f(m.get('rmse_x'))} / {_f(m.get('rmse_y'))} / {_f(m.get('rmse_z'))} | "
                     f"{_f(m.get('rmse_f'))} | {_f(_tv(m))} |")
    L += ["", "## The exported C", ""]
    if exp.get("skipped"):
        L.append(f"Skipped: {exp['skipped']}.")
    else:
        fm = exp.get("force_measurement") or {}
        L.append(f"`casmm.export.export(gains=shipped, delay=1, filter_tau={_f(ship['filter_tau'])})` built with "
                 f"`make`; `make check` (the C against casmm's Functions) "
                 f"{'passed' if exp['check_returncode'] == 0 else 'FAILED (see the json)'}; force measurement in the "
                 f"exported loop: delay {fm.get('delay_samples')} sample(s), filter {fm.get('filter_tau')} s. "
                 "The export has no torque limits (casmm.export builds the default loop).")
    L += ["", f"Run time {wall_s:.0f} s (rows reused from the resume file where their inputs were unchanged)."]
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results", help="results folder (default results)")
    # the descent stops by itself (3 iterations on ship-train: no step >= 1e-3 decreases the value);
    # 30 is a cap that does not bind, and iterations, not wall time, bound it on a slow machine
    ap.add_argument("--max-iter", type=int, default=30,
                    help="gradient-search iterations (default 30; the search stops earlier by itself, so the "
                         "result does not depend on the machine's speed)")
    ap.add_argument("--time-limit", type=float, default=900.0,
                    help="synthesis wall-time cap (s, default 900; the Nelder-Mead baseline gets the gradient "
                         "run's time)")
    ap.add_argument("--nm-evaluations", type=int, default=300,
                    help="evaluation budget of the deterministic Nelder-Mead search (default 300; it levels off "
                         "near 5.71 after ~250 on ship-train)")
    ap.add_argument("--rows", default=str(cache_dir("shipped-gains") / "rows.jsonl"),
                    help="resume file (default in the per-user cache folder, $CASMM_CACHE_DIR/shipped-gains)")
    ap.add_argument("--fresh", action="store_true", help="ignore finished rows and start over")
    ap.add_argument("--no-engine", action="store_true", help="skip the MuJoCo runs")
    ap.add_argument("--no-export", action="store_true", help="skip the C export")
    ap.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    args = ap.parse_args(argv)
    configure_progress_log(LOG, "shipped_gains", args.quiet)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows_path = Path(args.rows)
    rows_path.parent.mkdir(parents=True, exist_ok=True)
    rows = RowStore(rows_path, stamp=source_digest(ROOT, SOURCES), fresh=args.fresh)
    t0 = time.perf_counter()
    train, val = ScenarioSet.preset("ship-train"), ScenarioSet.preset("ship-validate")
    setup = SampledSetup()
    problem = SampledProblem(train, setup)
    _say("1. synthesis on ship-train")
    tune = tune_row(rows, problem, args.time_limit, args.max_iter)
    nm = nelder_mead_row(rows, problem, args.nm_evaluations)
    # ship the better of the two deterministic searches on the training objective (both accepted by the
    # same simulation checks); the equal-wall-time baseline is the comparison, not a candidate (its
    # result depends on the machine's speed)
    source = "gradient" if tune["gradient"]["J"] <= nm["J"] else "nelder-mead"
    best = tune["gradient"] if source == "gradient" else nm
    tune = dict(tune, fixed_budget=nm, shipped_from=source)
    shipped = Gains.from_dict(best["gains"])
    designs = [_design("shipped", shipped, best["filter_tau"]),
               _design("hand", HAND_GAINS, HAND_FILTER_TAU),
               _design("Table 5", Gains.paper(), HAND_FILTER_TAU)]
    _say("2. casmm's sampled loop, every scenario")
    vproblem = SampledProblem(val, setup)
    sampled = [sampled_row(rows, pr, d) for pr in (problem, vproblem) for d in designs]
    engine, servo = [], []
    if not args.no_engine:
        _say("3. MuJoCo, delayed force through the filter")
        engine = [engine_row(rows, d, mode, c) for d in designs for mode in ("torque", "cascade") for c in (1, 2)]
        _say("3b. the arm servo in cascade mode")
        servo = [(name, engine_row(rows, d, "cascade", c, cs)) for d in designs[:2] for name, cs in SERVO_VARIANTS
                 for c in (1, 2)]
    exp = {"skipped": "--no-export"}
    if not args.no_export:
        _say("4. the C export and its make check")
        with tempfile.TemporaryDirectory(prefix="shipped-export-") as tmp:
            exp = export_row(rows, designs[0], Path(tmp))
    wall_s = time.perf_counter() - t0
    sensor = SensorModel(delay=1, filter_tau=designs[0]["filter_tau"], rate=1000.0)
    rep = {"tune": tune, "sampled": sampled, "engine": engine, "servo": [dict(r, servo=n) for n, r in servo],
           "export": exp,
           "designs": [{"name": d["name"], "gains": d["gains"].to_dict(), "filter_tau": d["filter_tau"]}
                       for d in designs],
           "scenario_sets": {"train": train.to_dict(), "validate": val.to_dict()}, "setup": problem.describe()}
    shipped.to_file(out / "shipped_gains.json", sensor=sensor.to_dict(), cascade=SHIP_CASCADE.to_dict(), loop="sampled",
                    tool="studies/shipped_gains.py", report=rep)
    atomic_write_text(out / "shipped_gains.md", report(tune, designs, sampled, engine, exp, wall_s, servo))
    print(f"wrote {out / 'shipped_gains.json'}, {out / 'shipped_gains.md'} in {wall_s:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
