"""Gain study: what Theorem 1 guarantees for the paper's gains and for synthesised ones.

    python studies/gain_study.py --out results [--quick] [--fresh] [--quiet]

Writes ``gain_study.csv`` (one row per gain set x test condition: all Table 6 metrics, peak
torque, condition (29), rho, every certificate's validity, eps3 and reason, the simulated
lim sup against eps3), ``gain_study_pareto.csv`` (certified bound vs effort; ``valid`` = proved by
:func:`casmm.theory.rigorous.prove_certificates_for_gains`, ``valid_on_estimates`` = the conditions
hold with the sampled / IPOPT constants), ``gain_study.png``
and ``gain_study.md``; the tuned gains as ``gain_study_tuned.json``, and the SLSQP ones also as
the gains file ``tuned_gains.json`` (read by ``casmm simulate --gains`` and the engine study).
Every output is written atomically. Everything is seeded.

Finished work (the tuning, each row, the Pareto rows) is kept in ``gain_study_rows.jsonl``
(:class:`casmm.store.RowStore`), appended as it finishes, so a rerun resumes; the store is
stamped with a digest of the sources the numbers depend on (:data:`STAMP_SOURCES`, and
``--quick``), and a code change discards it, so a change never leaves stale numbers behind a
resume. ``--fresh`` discards it by hand.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import logging
import math
import time
from pathlib import Path

import numpy as np

from casmm.control.gains import Gains
from casmm.loop import SimOptions
from casmm.scenario import Scenario
from casmm.store import (
    Progress,
    RowStore,
    atomic_write_bytes,
    atomic_write_text,
    configure_progress_log,
    digest,
    source_digest,
)
from casmm.theory import (
    CERTIFICATES,
    ConfigurationRegion,
    RobotProblem,
    bound_curves_sampled,
    default_s_grid,
    initial_z,
    k_required_29,
    pareto_front,
    reference_run,
    trajectory_check,
    tune_bound,
    tune_tracking,
    verify,
)
from casmm.theory.rigorous import prove_certificates_for_gains

ROOT = Path(__file__).resolve().parents[1]

SEED = 20220321
#: Hand-picked moderate gains: |alpha| >= 1 so sigma > 0, k large enough that k dominates
#: M_ST (alpha1 + alpha2) on the LTV grid (the linear-exact certificate's linear part decreases).
MOONSHOT = Gains(k=(300.0, 300.0, 300.0), alpha1=(1.0, 1.0, 1.0), alpha2=(3.0, 3.0, 3.0), K_lambda=(12250.0,))
#: Boxes per constant of the Pareto points' proofs: studies/proved_bounds.py's budget on the same default region.
PROOF_BUDGET = 30

FIELDS = ["case", "condition", "k", "alpha1", "alpha2", "K_lambda", "simulation", "substeps", "rmse_x", "rmse_y", "rmse_z",
          "rmse_f", "tv_tauL", "tv_tauR", "tv_tau1", "tv_tau2", "tec", "peak_tau", "tau0", "condition29",
          "k_required_29", "sigma", "rho_z0", "rho_method", "rho_t", "norm_z0", "lambda1", "lambda2", "Nd_bar",
          "limsup_u_err"] + [f"{c}_{f}" for c in CERTIFICATES for f in ("valid", "valid_on_estimates", "domain_ok",
                                                                           "eps3", "ratio", "reason")] + ["wall_s"]

#: Source whose change invalidates the stored rows (the model, closed loop, theory and this study).
STAMP_SOURCES = ("casmm/model", "casmm/control", "casmm/scenario", "casmm/params.py", "casmm/loop", "casmm/theory",
                 "studies/gain_study.py")
#: The resume file in the output folder.
ROWS_FILE = "gain_study_rows.jsonl"


#: Progress lines go through logging (configured in ``main``: ``--quiet`` raises the level), so no
#: module state is set at run time.
LOG = logging.getLogger("casmm.studies.gain_study")


def log(msg):
    """A progress line on stderr (``gain_study: ...``), unless ``--quiet``."""
    LOG.info(msg)


def csv_cells(row: dict, fields) -> dict:
    """``row`` as the strings ``csv.DictWriter`` writes for ``fields`` (missing: empty), read back.

    Stored rows hold these cells, so the CSV written from them is byte for byte the one the rows
    would give directly, and the report reads the same strings a ``csv.DictReader`` would.
    """
    buf = io.StringIO(newline="")
    csv.DictWriter(buf, fieldnames=fields).writerow({k: row.get(k, "") for k in fields})
    return dict(zip(fields, next(csv.reader(io.StringIO(buf.getvalue(), newline="")))))


def csv_text(rows: list[dict], fields) -> str:
    """Header and ``rows`` (cells) as CSV text."""
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    for r in rows:
        w.writerow({k: r.get(k, "") for k in fields})
    return buf.getvalue()


def fmt(x, spec=".4g"):
    if isinstance(x, str) and x.startswith("("):
        # a gain tuple as stored in the CSV
        try:
            x = tuple(float(v) for v in x.strip("()").split(",") if v.strip())
        except ValueError:
            return x
    if isinstance(x, (tuple, list)):
        return "(" + ", ".join(fmt(v, spec) for v in x) + ")"
    try:
        x = float(x)
    except (TypeError, ValueError):
        return str(x)
    return "inf" if math.isinf(x) else ("nan" if math.isnan(x) else format(x, spec))


def tuned_gains(store: RowStore, quick: bool) -> dict:
    """Tracking-tuned (SLSQP, exact gradients) and Nelder-Mead gains, stored under the key ``tuned``.

    Each result is stored as soon as it exists (``tuned-gradient`` before the baseline starts), so
    a kill during the baseline keeps the gradient run and the rerun runs the baseline only.
    """
    row = store.get("tuned")
    if row is not None:
        return row["data"]
    data = {}
    grad = store.get("tuned-gradient")
    if grad is not None:
        data["gradient"] = grad["data"]

    def keep(name, result):
        data[name] = result.to_dict()
        if name == "gradient":
            store.add({"key": "tuned-gradient", "data": data[name]})

    # The full study stops SLSQP by its 80 iterations (or convergence), not by the clock: a wall-time
    # budget made the tuned gains depend on the machine's speed. The Nelder-Mead baseline still gets
    # the gradient run's measured wall time (equal time is the comparison; compare skips that row).
    limit = 40.0 if quick else 1e9
    tune_tracking(RobotProblem(), max_peak_torque=250.0, time_limit=limit, max_iter=3 if quick else 80, seed=SEED,
                  progress=log, on_result=keep, gradient_wall_s=grad["data"]["wall_s"] if grad is not None else None)
    data = {k: data[k] for k in ("gradient", "baseline")}
    store.add({"key": "tuned", "data": data})
    return data


def write_tuned_gains(out: Path, tuned: dict) -> None:
    """The tuning results (``gain_study_tuned.json``) and the SLSQP-tuned gains as a gains file
    (``tuned_gains.json``: ``casmm simulate --gains``, the engine study), both atomically."""
    atomic_write_text(out / "gain_study_tuned.json", json.dumps(tuned, indent=1, default=str))
    if "gradient" not in tuned:
        return
    v = tuned["gradient"]
    gains = Gains.from_dict(v["gains"])
    prov = dict(controller="robust", tool="studies/gain_study.py", method=v["method"], objective_value=v["objective"],
                status=v["status"], seed=SEED,
                note="tracking-tuned (exact gradients, peak-torque budget 250 N m); no certificate covers these gains")
    # the layout of Gains.to_file, written atomically
    atomic_write_text(out / "tuned_gains.json", json.dumps({"gains": gains.to_dict(), **prov}, indent=2))


def study_row(case: str, gains: Gains, condition: int, quick: bool) -> dict:
    """``casmm verify`` of ``gains`` on test condition ``condition``, summarised as one CSV row."""
    sc = Scenario.paper(condition)
    t0 = time.perf_counter()
    for substeps in (1, 2, 4):
        # RK4 at 1 ms can be unstable for a gain set (the simulator says so); then sub-step
        rep = verify(gains, sc, n_samples=1500 if quick else 4000, optimize=not quick, seed=SEED, progress=log,
                     options=SimOptions(substeps=substeps))
        if rep["simulation"] == "ok":
            break
        log(f"{case} condition {condition}: {rep['simulation'][:120]}; retrying with {2 * substeps} RK4 sub-steps")
    m = rep["metrics"]
    row = {"case": case, "condition": condition, "k": gains.k, "alpha1": gains.alpha1, "alpha2": gains.alpha2,
           "K_lambda": gains.K_lambda[0], "simulation": rep["simulation"], **{k: m.get(k) for k in m},
           "tau0": RobotProblem(scenarios=[sc]).tau0(gains), "condition29": rep["condition29_satisfied"],
           "k_required_29": rep["k_required_29"], "sigma": rep["sigma"], "rho_z0": rep["rho"]["value"],
           "rho_method": rep["rho"]["method"], "rho_t": rep["rho"]["where"].get("t"), "norm_z0": rep["norm_z0"],
           "lambda1": rep["lambda1"], "lambda2": rep["lambda2"], "Nd_bar": rep["Nd_bar"],
           "limsup_u_err": rep["limsup_u_error"].get("limsup_tail") if isinstance(rep["limsup_u_error"], dict) else "",
           "substeps": substeps}
    ratios = rep["simulated_ratio_to_eps3"]
    for c, d in rep["certificates"].items():
        row.update({f"{c}_valid": d["valid"], f"{c}_valid_on_estimates": d["valid_on_estimates"],
                    f"{c}_domain_ok": d["domain_ok"], f"{c}_eps3": d["eps3"],
                    f"{c}_ratio": ratios.get(c, "") if isinstance(ratios, dict) else "",
                    f"{c}_reason": d["reason"][:200]})
    row["wall_s"] = time.perf_counter() - t0
    return row


def pareto_rows(quick: bool) -> list[dict]:
    """Analytic certificate across alphas: k = the smallest k the certificate accepts, eps3, tau(0)."""
    rng = np.random.default_rng(SEED)
    vals = [0.6, 1.0, 2.0, 4.0] if not quick else [0.75, 2.0]
    grid = [((a1,) * 3, (a2,) * 3) for a1 in vals for a2 in vals]
    grid += [(tuple(np.exp(rng.uniform(np.log(0.6), np.log(5), 3))),
              tuple(np.exp(rng.uniform(np.log(0.6), np.log(5), 3)))) for _ in range(0 if quick else 4)]
    problem = RobotProblem(scenarios=[Scenario.paper(1)], n_samples=800 if quick else 1500)
    res = tune_bound(problem, "analytic", alpha_grid=grid, margin=0.1, seed=SEED, progress=log,
                     time_limit=1e9)
    rows = []
    # redrawn with proved certificates (issue 15): every point valid on the estimates is proved on the
    # region of its own run; "valid" is the proof's verdict
    on_est = [h for h in res.history if h["valid_on_estimates"]]
    proofs = dict(zip(map(id, on_est), prove_certificates_for_gains(
        [Gains.from_dict(h["gains"]) for h in on_est], "analytic", Scenario.paper(1), budget=PROOF_BUDGET,
        progress=log)))
    for h in res.history:
        pr = proofs.get(id(h))
        rows.append({"certificate": "analytic", "k": h["gains"]["k"][0], "alpha1": h["gains"]["alpha1"],
                     "alpha2": h["gains"]["alpha2"], "valid": bool(pr is not None and pr.rigorous),
                     "valid_on_estimates": h["valid_on_estimates"], "eps3": h["eps3"], "effort": h["tau0"],
                     "effort_kind": "tau(0) = |B_ST^+ k r(0)| (exact lower bound of the peak torque)",
                     "peak_tau_sim": h["peak_tau"], "refused": h["refused"][:160],
                     "proof": ("proved" if pr.rigorous else "; ".join(pr.failed))[:160] if pr is not None
                     else "not valid on the estimates"})
    # the moonshot family: k scaled, linear-exact (and sdp)
    for f in ([1.0, 4.0] if quick else [1.0, 2.0, 4.0, 8.0]):
        g = Gains(k=tuple(f * np.asarray(MOONSHOT.k)), alpha1=MOONSHOT.alpha1, alpha2=MOONSHOT.alpha2,
                  K_lambda=MOONSHOT.K_lambda)
        ev = problem.evaluate(g)
        for name in ("sdp", "linear-exact"):
            c = problem.certify(g, name)
            rows.append({"certificate": name, "k": g.k[0], "alpha1": g.alpha1, "alpha2": g.alpha2, "valid": c.proved,
                         "valid_on_estimates": c.valid, "eps3": c.eps3, "effort": ev.get("peak_tau", problem.tau0(g)),
                         "effort_kind": "simulated peak torque" if "peak_tau" in ev else "tau(0)",
                         "peak_tau_sim": ev.get("peak_tau"), "refused": (ev.get("refused") or c.reason)[:160],
                         # a proof of these needs the sdp witness (casmm verify --certificate-out) or has no
                         # rigorous check (the funnel); not attempted unless valid on the estimates
                         "proof": "not valid on the estimates" if not c.valid else
                         f"not attempted: {name} has no rigorous check over a gain family"})
    return rows


def truthy(cell) -> bool:
    """A boolean cell of a row, as computed (bool) or read back from the CSV store (str)."""
    return cell in (True, "True")


def plot(out: Path, rows: list[dict], pareto: list[dict], reports: dict):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(16, 4.6))
    a = ax[0]
    for key, mark, label in (("valid_on_estimates", "o", "analytic, valid on the estimates (not proved)"),
                             ("valid", "s", "analytic, proved")):
        pts = [p for p in pareto if p["certificate"] == "analytic" and truthy(p.get(key))]
        if pts:
            x = [float(p["effort"]) for p in pts]
            y = [float(p["eps3"]) for p in pts]
            a.loglog(x, y, mark, mfc="none" if key != "valid" else None, label=label)
            fr = pareto_front([{"effort": float(p["effort"]), "eps3": float(p["eps3"])} for p in pts])
            a.loglog([p["effort"] for p in fr], [p["eps3"] for p in fr], "--" if key != "valid" else "-",
                     label="front on the estimates" if key != "valid" else "proved front")
    if not any(p["certificate"] == "analytic" and truthy(p.get("valid")) for p in pareto):
        a.text(0.03, 0.04, "no point proved (gain study, Pareto section)", transform=a.transAxes, fontsize=7)
    paper_peak = [float(r["peak_tau"]) for r in rows if r["case"] == "paper"]
    if paper_peak:
        a.axvline(2 * max(paper_peak), color="r", ls="--", label="2 x paper peak torque")
    a.set_xlabel("effort: tau(0) [N m] (lower bound of the peak)")
    a.set_ylabel("eps3 [m] (RK4 refuses every point at 1 ms)")
    a.set_title("certified bound vs effort")
    a.legend(fontsize=7)
    b = ax[1]
    for r in rows:
        if r["simulation"] == "ok":
            rm = math.sqrt(sum(float(r[k]) ** 2 for k in ("rmse_x", "rmse_y", "rmse_z")))
            b.plot(float(r["peak_tau"]), rm, "o")
            b.annotate(f"{r['case']} c{r['condition']}", (float(r["peak_tau"]), rm), fontsize=7)
    b.set_xlabel("simulated peak |tau| [N m]")
    b.set_ylabel("||RMSE_p|| [m]")
    b.set_title("tracking vs effort (no point is certified)")
    c = ax[2]
    rep = reports.get(("paper", 1))
    if rep is not None and "series" in rep:
        s = rep["series"]
        c.semilogy(s["t"], s["V"], label="V(t), paper gains, condition 1")
        c.semilogy(s["t"], np.maximum(s["envelope"], 1e-12), "--", label="(38) envelope (sigma < 0: grows)")
        c.legend(fontsize=7)
        c.set_xlabel("t [s]")
        c.set_title("V along the run")
    fig.tight_layout()
    png = io.BytesIO()
    fig.savefig(png, format="png", dpi=120)
    plt.close(fig)
    atomic_write_bytes(out / "gain_study.png", png.getvalue())


def write_md(out: Path, rows: list[dict], pareto: list[dict], tuned: dict, extra: dict):
    L = ["# Gain study: Theorem 1 for the paper's and synthesised gains", "",
         "Generated by `python studies/gain_study.py --out results` (seeded, resumable). All numbers below come "
         "from that run; `gain_study.csv` and `gain_study_pareto.csv` hold every row. Certificates, constants and "
         "their provenance are explained in docs/theory.md.", ""]
    L += ["## Per gain set and test condition", "",
          "| case | cond | k | alpha1 | alpha2 | RMSE x/y/z (m) | RMSE_f | TV sum | TEC | peak tau | (29) | "
          "k_req(29) | rho(z0) | analytic eps3 | sdp eps3 | linear-exact eps3 | lim sup |u_d-u| |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        tv = sum(float(r[k]) for k in ("tv_tauL", "tv_tauR", "tv_tau1", "tv_tau2")) if r["simulation"] == "ok" else "n/a"
        L.append(f"| {r['case']} | {r['condition']} | {fmt(r['k'], '.3g')} | {fmt(r['alpha1'], '.3g')} | "
                 f"{fmt(r['alpha2'], '.3g')} | "
                 f"{fmt(r['rmse_x'])}/{fmt(r['rmse_y'])}/{fmt(r['rmse_z'])} | {fmt(r['rmse_f'])} | {fmt(tv)} | "
                 f"{fmt(r['tec'])} | {fmt(r['peak_tau'])} | {r['condition29']} | {fmt(r['k_required_29'])} | "
                 f"{fmt(r['rho_z0'])} | {fmt(r['analytic_eps3'])} | {fmt(r['sdp_eps3'])} | "
                 f"{fmt(r['linear-exact_eps3'])} | {fmt(r['limsup_u_err'])} |")
    L += ["", "RK4 sub-steps used (the simulator refuses 1 ms when it is unstable): "
          + ", ".join(f"{r['case']} c{r['condition']}: {r.get('substeps', 1)}" for r in rows), ""]
    L += ["", "Why each certificate fails (condition 1):", ""]
    for r in rows:
        if str(r["condition"]) == "1":
            L.append(f"* **{r['case']}**: analytic: {r['analytic_reason']}; sdp: {r['sdp_reason']}; "
                     f"linear-exact: {r['linear-exact_reason']}")
    L += ["", "## Certified bound vs effort (Pareto front)", "",
          "| certificate | k | alpha1 | alpha2 | valid (proved) | valid on estimates | eps3 (m) | effort (N m) | "
          "effort kind | simulation | proof |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for p in pareto:
        L.append(f"| {p['certificate']} | {fmt(p['k'])} | {fmt(p['alpha1'], '.3g')} | {fmt(p['alpha2'], '.3g')} | "
                 f"{p['valid']} | {p.get('valid_on_estimates', '')} | "
                 f"{fmt(p['eps3'])} | {fmt(p['effort'])} | {p['effort_kind']} | {p['refused'][:90]} | "
                 f"{p.get('proof', '')[:110]} |")

    def front_of(key):
        return pareto_front([{"effort": float(p["effort"]), "eps3": float(p["eps3"])} for p in pareto
                             if truthy(p.get(key)) and p["effort"] not in ("", None)])

    def points(front):
        return ", ".join(f"({fmt(p['effort'])} N m, {fmt(p['eps3'])} m)" for p in front) or "empty"

    L += ["", f"Pareto front of the proved certificates (`valid`: proved by ball arithmetic and exact checks on the "
          f"region of each point's own run, {PROOF_BUDGET} boxes per constant; reason per point in the `proof` "
          f"column): {points(front_of('valid'))}", "",
          "Pareto front on the estimates (`valid on estimates`: the conditions hold with the sampled / IPOPT "
          "estimates of the suprema, lower estimates, so these points are *estimated*, not proved; "
          "results/proved_bounds.md shows the proved constants on the same default region): "
          + points(front_of("valid_on_estimates")), ""]
    L += ["## Tracking synthesis (exact gradients vs derivative-free, equal wall time)", ""]
    for k, v in tuned.items():
        m = v.get("metrics", {})
        L.append(f"* **{k}** ({v['method']}, {fmt(v['wall_s'], '.0f')} s, {v['n_evaluations']} evaluations): "
                 f"objective {fmt(v['objective'])} (paper gains: 6 = sum of the weights), gains "
                 + ", ".join(f"{n} = {fmt(tuple(g), '.4g')}" for n, g in v["gains"].items()) + ", "
                 f"peak torque {fmt(m.get('peak_tau'))}, status: {v['status']}")
    L += ["", "## Answers", ""] + [f"* {a}" for a in extra.get("answers", [])]
    atomic_write_text(out / "gain_study.md", "\n".join(L) + "\n")


def study_rows(store: RowStore, cases, quick: bool) -> list[dict]:
    """The CSV cells of every (case, condition), computed or taken from ``store``, in case order."""
    rows = []
    prog = Progress(2 * len(cases), log, "rows")
    for case, gains in cases:
        for cond in (1, 2):
            key = digest("row", case, cond, gains.to_dict(), length=24)
            row = store.get(key)
            if row is not None:
                prog.step(f"{case} condition {cond} (done earlier)")
            else:
                log(f"{case}, condition {cond}")
                row = store.add({"key": key, "cells": csv_cells(study_row(case, gains, cond, quick), FIELDS)})
                prog.step(f"{case} condition {cond}")
            rows.append(row["cells"])
    return rows


def stored_pareto_rows(store: RowStore, quick: bool) -> tuple[list[dict], list]:
    """The Pareto rows (cells) and their columns, computed or taken from ``store``."""
    row = store.get("pareto")
    if row is None:
        prow = pareto_rows(quick)
        fields = list(prow[0])
        row = store.add({"key": "pareto", "fields": fields, "cells": [csv_cells(p, fields) for p in prow]})
    return row["cells"], row["fields"]


def v_series() -> dict:
    """V along the paper gains' condition-1 run and its (38) envelope, for the plot (cheap: one run and check)."""
    sc = Scenario.paper(1)
    g = Gains.paper()
    run = reference_run(g, sc)
    reg = ConfigurationRegion.from_result(run, scenario=sc)
    z0n = float(np.linalg.norm(initial_z(g, sc)))
    cur = bound_curves_sampled(g, sc, reg, default_s_grid([z0n]), n=1500, seed=SEED)
    return trajectory_check(run, g, sc, cur).series


def answers(rows: list[dict]) -> list[str]:
    """The study's answers, from the rows of the paper's gains and the moonshot candidate."""
    paper1 = next(r for r in rows if r["case"] == "paper" and str(r["condition"]) == "1")
    moon = next((r for r in rows if r["case"] == "moonshot-candidate" and str(r["condition"]) == "1"), None)
    k_lift = k_required_29((1, 1, 1), (3, 3, 3), float(moon["rho_z0"])) if moon else float("nan")
    return [
        f"Table 5 gains satisfy (29): {paper1['condition29']} (sigma = {fmt(paper1['sigma'])} < 0: alpha1_min = "
        "0.036 and alpha2_min = 0.0056 are below 1/2, so no k works: k_required_29 = inf).",
        f"rho(||z(t0)|| = {fmt(paper1['norm_z0'])}) = {fmt(paper1['rho_z0'])} ({paper1['rho_method']}, a lower "
        f"estimate), attained at t = {fmt(paper1['rho_t'])} s.",
        f"With the alphas lifted to alpha1 = 1, alpha2 = 3 (the moonshot candidate's), (29) at ||z(t0)|| asks "
        f"k >= {fmt(k_lift)}; see the Pareto table for what the analytic certificate needs on its own domain.",
        f"Paper gains, condition 1: simulated lim sup |u_d - u| = {fmt(paper1['limsup_u_err'])} m; no certificate "
        "is valid, so there is no eps3 to compare with.",
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results")
    ap.add_argument("--quick", action="store_true", help="fewer samples, shorter searches (smoke test)")
    ap.add_argument("--fresh", action="store_true", help=f"discard the stored rows ({ROWS_FILE}) and start over")
    ap.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    args = ap.parse_args(argv)
    configure_progress_log(LOG, "gain_study", args.quiet)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stamp = source_digest(ROOT, STAMP_SOURCES, salt="quick" if args.quick else "full")
    store = RowStore(out / ROWS_FILE, stamp=stamp, fresh=args.fresh)
    if store.discarded:
        log(f"source changed since the stored rows were computed: recomputing ({store.discarded} rows discarded)")
    tuned = tuned_gains(store, args.quick)
    write_tuned_gains(out, tuned)
    cases = [("paper", Gains.paper()), ("moonshot-candidate", MOONSHOT)]
    for key, label in (("gradient", "tuned-slsqp"), ("baseline", "tuned-nelder-mead")):
        if key in tuned:
            cases.append((label, Gains.from_dict(tuned[key]["gains"])))
    csv_path = out / "gain_study.csv"
    rows = study_rows(store, cases, args.quick)
    atomic_write_text(csv_path, csv_text(rows, FIELDS))
    p_path = out / "gain_study_pareto.csv"
    pareto, p_fields = stored_pareto_rows(store, args.quick)
    atomic_write_text(p_path, csv_text(pareto, p_fields))
    plot(out, rows, pareto, {("paper", 1): {"series": v_series()}})
    write_md(out, rows, pareto, tuned, {"answers": answers(rows)})
    log(f"wrote {out / 'gain_study.md'}, {csv_path}, {p_path}, {out / 'gain_study.png'}")
    return 0


if __name__ == "__main__":
    from casmm.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, "gain_study"))
