"""Proved bounds next to the sampled estimates, for every gain set of the gain study (issue 15).

    python studies/proved_bounds.py --out results [--fresh] [--quiet] [--budget N] [--budget-pencil N]

For each gain set of results/gain_study.csv (paper, moonshot-candidate, tuned-slsqp,
tuned-nelder-mead; test condition 1) writes one row of ``proved_bounds.md``:

* the sampled/IPOPT estimates of the gain study (lower estimates of the suprema over Q(t));
* proved bounds by ball + affine arithmetic with branch-and-bound (casmm/theory/rigorous) on two
  regions: the **default region** (the study's: t in [0, T3], tube delta = 0.1 rad on theta,
  theta_1, theta_2 over its range; fiber dropped), and the **thin tube** the run visits (delta =
  1e-3 rad on all three angles around the gains' own run, also time-varying on theta_2), each with
  its own point lower value, so that the pair brackets the sup over that region;
* whether the analytic certificate is proved (it needs all of them finite and (29));
* the tightest proved statement (the analytic certificate of k = 1e9 on a 2 ms window around its
  own Radau run) next to that run: the ratio proved / simulated of ||u_d - u||.

Rows are kept in ``proved_bounds_rows.jsonl`` (:class:`casmm.store.RowStore`, stamped with the
sources), so a rerun resumes. Reads results/gain_study.csv and results/gain_study_tuned.json.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import time
from pathlib import Path

from casmm.control.gains import Gains
from casmm.scenario import Scenario
from casmm.store import (
    RowStore,
    atomic_write_text,
    configure_progress_log,
    source_digest,
)
from casmm.theory import ConfigurationRegion, k_required_29
from casmm.theory.rigorous.certificate import check_analytic, initial_enclosure
from casmm.theory.rigorous.constants import prove_constants
from casmm.theory.rigorous.window import window_statement
from casmm.theory.runs import run_for_region

ROOT = Path(__file__).resolve().parents[1]
LOG = logging.getLogger("casmm.studies.proved_bounds")
STAMP_SOURCES = ("casmm/model", "casmm/control", "casmm/scenario", "casmm/params.py", "casmm/loop", "casmm/theory",
                 "studies/proved_bounds.py")
ROWS_FILE = "proved_bounds_rows.jsonl"
MOONSHOT = Gains(k=(300.0, 300.0, 300.0), alpha1=(1.0, 1.0, 1.0), alpha2=(3.0, 3.0, 3.0), K_lambda=(12250.0,))
THIN = 1e-3
#: Enclosures per box: affine arithmetic is the tightest, but costs 0.13 s a box on the Hessian graph
#: (21k instructions) and the mean-value form 0.03 s (its Jacobian graph has 132k), with no gain measured at
#: 600 boxes: rho_quad uses the natural enclosure (3 ms a box).
#: m_lo by the inverse-free pencil (M_j, J'SJ) alone: the enclosures of the M_ST graph never closed it (not even on
#: the thin tube) and cost 10x more a box (docs/theory.md, section 10).
FORMS = {"m_hi": ("natural", "mean_value", "affine"), "m_lo": ("pencil",),
         "Nd": ("natural", "mean_value", "affine"), "rho_lin": ("natural", "affine"), "rho_quad": ("natural",)}
#: On the default region the graph enclosures of M_ST are inf on every box the budget allows: m_hi by the pencil
#: (P2) too (finite only on boxes below ~0.05 rad: inf at 3000 boxes, measured), m_lo by the pencil (P1) with
#: BUDGET_PENCIL boxes and the hull-aware split (a time box widens theta and theta_1 by the reference's motion).
FORMS_DEFAULT = dict(FORMS, m_hi=("pencil",))
#: Boxes per constant: the thin tube, the default region (N_d and rho cannot close there: docs/theory.md,
#: section 10; a small budget documents that) and m_lo on the default region (8 ms a box).
BUDGET, BUDGET_DEFAULT, BUDGET_PENCIL = 600, 30, 3000


def gain_sets(results: Path) -> dict:
    tuned = json.loads((results / "gain_study_tuned.json").read_text())
    return {"paper": Gains.paper(), "moonshot-candidate": MOONSHOT,
            "tuned-slsqp": Gains.from_dict(tuned["gradient"]["gains"]),
            "tuned-nelder-mead": Gains.from_dict(tuned["baseline"]["gains"])}


def sampled_row(results: Path, case: str) -> dict:
    with open(results / "gain_study.csv") as f:
        for r in csv.DictReader(f):
            if r["case"] == case and r["condition"] == "1":
                return {k: float(r[k]) for k in ("rho_z0", "norm_z0", "lambda1", "lambda2", "Nd_bar")}
    return {}


def prove(gains, sc, region, budget, tube2, budget_pencil=None):
    """Every constant on ``region`` (``theta2_tube=tube2``), as plain dicts: the thin tube with
    :data:`FORMS`; the default region (``budget_pencil`` given) with :data:`FORMS_DEFAULT`, m_lo with
    ``budget_pencil`` boxes and the hull-aware split."""
    out = {}
    forms_by_name = FORMS if budget_pencil is None else FORMS_DEFAULT
    for name, forms in forms_by_name.items():
        big = budget_pencil is not None and name == "m_lo"
        pc = prove_constants(gains, sc, region, names=[name], budget=budget_pencil if big else budget,
                             rel_tol=0.02, forms=forms, theta2_tube=tube2, hull_split=big,
                             t_scale=1.0 if big else 5.0)
        out[name] = {k: v for k, v in pc.bounds[name].to_dict().items() if k != "where"}
        out[name]["forms"] = list(forms)
    return out


def study_row(case: str, gains: Gains, results: Path, budget: int, budget_default: int,
              budget_pencil: int = BUDGET_PENCIL) -> dict:
    """Sampled estimates and proved bounds on both regions for one gain set (condition 1)."""
    t0 = time.perf_counter()
    sc = Scenario.paper(1)
    run, diverged = run_for_region(gains, sc)
    smp = sampled_row(results, case)
    row = {"key": case, "case": case, "gains": gains.to_dict(), "sampled": smp, "region_run": diverged or "own run"}
    regions = {"default": (ConfigurationRegion.from_result(run, scenario=sc), None),
               "thin": (ConfigurationRegion.from_result(run, scenario=sc, delta=THIN), THIN)}
    init = initial_enclosure(gains, sc)
    for label, (reg, tube2) in regions.items():
        LOG.info("%s: proving on the %s region", case, label)
        b = prove(gains, sc, reg, budget, tube2) if tube2 is not None else \
            prove(gains, sc, reg, budget_default, tube2, budget_pencil)
        c = {"rho_lin": b["rho_lin"]["upper"], "rho_quad": b["rho_quad"]["upper"], "Nd": b["Nd"]["upper"],
             "m_hi": b["m_hi"]["upper"], "m_lo": -b["m_lo"]["upper"]}
        s = smp.get("norm_z0", init["norm_z0_upper"])
        finite = all(math.isfinite(v) for v in c.values())
        cert = check_analytic(gains, c, max(s, init["norm_z0_upper"]), init["V0"][1]) if finite else \
            {"ok": False, "failed": ["a constant is unbounded within the budget"]}
        row[label] = {"bounds": b, "rho_at_z0": c["rho_lin"] + s * c["rho_quad"] / 2 if finite else math.inf,
                      "lambda1": min(1.0, c["m_lo"]) / 2, "lambda2": max(1.0, c["m_hi"]) / 2,
                      "analytic_proved": bool(cert["ok"]), "analytic_failed": cert["failed"][:1]}
    row["wall_s"] = time.perf_counter() - t0
    return row


#: The gains of the tightest proved statement (the analytic certificate closes on a short window only for
#: gains this stiff: docs/theory.md, section 10) and its window and tube.
WINDOW_GAINS = Gains(k=(1e9, 1e9, 1e9), alpha1=(1.0, 1.0, 1.0), alpha2=(3.0, 3.0, 3.0), K_lambda=(12250.0,))
WINDOW, WINDOW_TUBE, WINDOW_BUDGET = 0.002, 1e-4, 30
MOONSHOT_BOUND = 0.05


def window_row() -> dict:
    """The proved window certificate of :data:`WINDOW_GAINS` next to their own (Radau) run, as a plain dict."""
    from casmm.theory import RobotProblem

    sc = Scenario.paper(1)
    w = window_statement(WINDOW_GAINS, sc, window=WINDOW, delta=WINDOW_TUBE, budget=WINDOW_BUDGET)
    c = w["certificate"]
    # time for the proved bound eps1 exp(-eps2 t) + eps3 to fall below the moonshot's 5 cm
    t_moon = (math.log(c.eps1 / (MOONSHOT_BOUND - c.eps3)) / c.eps2 if c.rigorous and c.eps3 < MOONSHOT_BOUND
              and c.eps2 > 0 else math.inf)
    # the smallest k the window's proved constants accept for these alphas, on the certificate's own ball
    rho_s = c.constants["claimed"]["rho_lin"] + c.s * c.constants["claimed"]["rho_quad"] / 2
    k_req = k_required_29(WINDOW_GAINS.alpha1, WINDOW_GAINS.alpha2, rho_s)
    g_req = Gains(k=(k_req,) * 3, alpha1=WINDOW_GAINS.alpha1, alpha2=WINDOW_GAINS.alpha2, K_lambda=WINDOW_GAINS.K_lambda)
    return {"key": "window-statement", "gains": WINDOW_GAINS.to_dict(), "ball": c.s, "rho_at_ball": rho_s,
            "k_required": k_req, "tau0_k_required": float(RobotProblem(scenarios=[sc]).tau0(g_req)), "window": w["window"], "delta": w["delta"],
            "budget": WINDOW_BUDGET, "rigorous": bool(c.rigorous), "failed": list(c.failed), "eps1": c.eps1,
            "eps2": c.eps2, "eps3": c.eps3, "constants": c.constants["claimed"],
            "u_err_start": float(w["u_err"][0]), "u_err_end": float(w["u_err"][-1]),
            "bound_start": float(w["bound"][0]), "bound_end": float(w["bound"][-1]), "ratio_min": w["ratio_min"],
            "ratio_end": w["ratio_end"], "inside": w["inside"], "t_below_moonshot": t_moon,
            "tau0": float(RobotProblem(scenarios=[sc]).tau0(WINDOW_GAINS))}


def window_md(w: dict) -> list[str]:
    """The section of the tightest proved statement (``window_row``)."""
    c = w["constants"]
    return ["", "## The tightest proved statement, next to the simulation of its own gains", "",
            f"Gains k = {fmt(w['gains']['k'][0])}, alpha1 = {fmt(w['gains']['alpha1'][0])}, alpha2 = "
            f"{fmt(w['gains']['alpha2'][0])} (every axis); window t in [0, {fmt(w['window'])}] s; tube delta = "
            f"{fmt(w['delta'])} rad on theta, theta_1, theta_2 around the gains' own run, which RK4 at 1 ms cannot "
            "simulate (Radau with the simulator's exact Jacobian: `casmm.theory.rigorous.window`); "
            f"{w['budget']} boxes per constant. Proved constants: rho(s) <= {fmt(c['rho_lin'])} + s "
            f"{fmt(c['rho_quad'])} / 2, N_d <= {fmt(c['Nd'])}, m_hi <= {fmt(c['m_hi'])}, m_lo >= {fmt(c['m_lo'])}.",
            "",
            f"* Analytic certificate proved: **{w['rigorous']}**" + (f" ({'; '.join(w['failed'])})" if w["failed"] else "")
            + f". *Proved*: ||u_d - u|| <= {fmt(w['eps1'])} exp(-{fmt(w['eps2'])} t) + {fmt(w['eps3'])} m on the "
            "window, for every motion that stays in the tube.",
            f"* *Simulated* ||u_d - u||: {fmt(w['u_err_start'])} m at t = 0, {fmt(w['u_err_end'])} m at the window's end "
            f"(the run stays in the tube: fraction {fmt(w['inside'])}).",
            f"* **Ratio proved / simulated: {fmt(w['ratio_min'], '.3g')} (smallest over the window), "
            f"{fmt(w['ratio_end'], '.3g')} at its end.**",
            f"* Against the moonshot: eps3 = {fmt(w['eps3'])} m is below {MOONSHOT_BOUND:g} m, but the proved bound "
            f"gets there only after t = {fmt(w['t_below_moonshot'], '.3g')} s, far beyond the {fmt(w['window'])} s the "
            f"constants are proved on, and the torque at t = 0 alone is |B_ST^+ k r(0)| = {fmt(w['tau0'], '.3g')} N m "
            "(the moonshot asks <= 250 N m peak).",
            f"* The smallest k these proved constants accept ((29) on the certificate's ball s = {fmt(w['ball'])}, "
            f"rho(s) <= {fmt(w['rho_at_ball'])}): k >= {fmt(w['k_required'], '.3g')}, with |B_ST^+ k r(0)| = "
            f"{fmt(w['tau0_k_required'], '.3g')} N m at t = 0."]


def fmt(x, spec=".4g"):
    try:
        x = float(x)
    except (TypeError, ValueError):
        return str(x)
    return "inf" if math.isinf(x) else ("nan" if math.isnan(x) else format(x, spec))


def _ratio(upper, lower) -> float:
    """``upper / lower`` (inf where the proof did not close or the estimate is missing)."""
    if upper is None or lower is None or not math.isfinite(upper) or not lower or lower <= 0:
        return math.inf
    return upper / lower


def write_md(out: Path, rows: list[dict], budget: int, budget_default: int, budget_pencil: int = BUDGET_PENCIL,
             window: dict | None = None) -> None:
    """``proved_bounds.md``: the table and the per-constant details."""
    lines = ["# Proved bounds against sampled estimates (issue 15)", "",
             ("Generated by `python studies/proved_bounds.py --out results` (test condition 1; "
             f"{budget} boxes per constant on the thin tube, {budget_default} on the default region, "
             f"{budget_pencil} for m_lo there; m_lo by the inverse-free pencil (M_j, J'SJ) everywhere). *Sampled* = the gain study's sampled/IPOPT value (a lower estimate of "
             "the sup over Q(t), default region). *Proved* = an upper bound (lambda1: a lower bound) by ball + affine "
             "arithmetic with branch-and-bound on a superset of the region (fiber dropped); *point* = the best value "
             "the branch-and-bound evaluated on that superset, so [point, proved] brackets its sup. *ratio* = "
             "proved / point; *÷ sampled* = proved / sampled, the gap between the proof and the gain study's estimate "
             "on the same (default) region (on the thin tube, a smaller region, proved / sampled is not a bracket and "
             "is not shown). Default region: the gain study's (delta = 0.1 rad, theta_2 over its range); thin "
             f"tube: delta = {THIN:g} rad on theta, theta_1 and theta_2 around the gains' run. inf = not bounded within "
             "the box budget (docs/theory.md, section 10)."), ""]
    head = ("| gain set | region | rho(norm z0) sampled | rho proved | Nd sampled | Nd proved / point (ratio) | "
            "lambda2 sampled | lambda2 proved | m_hi proved / point (ratio) | ÷ sampled: rho, Nd, lambda2 | "
            "lambda1 sampled | lambda1 proved | analytic proved |")
    lines += [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        smp = r["sampled"]
        for label in ("default", "thin"):
            d = r[label]
            b = d["bounds"]
            over = ", ".join(fmt(_ratio(d[k] if k != "Nd" else b["Nd"]["upper"], smp.get(sk)), ".3g")
                             for k, sk in (("rho_at_z0", "rho_z0"), ("Nd", "Nd_bar"), ("lambda2", "lambda2"))) \
                if label == "default" else "–"
            lines.append(
                f"| {r['case']} | {label} | {fmt(smp.get('rho_z0'))} | {fmt(d['rho_at_z0'])} | {fmt(smp.get('Nd_bar'))} | "
                f"{fmt(b['Nd']['upper'])} / {fmt(b['Nd']['lower'])} ({fmt(_ratio(b['Nd']['upper'], b['Nd']['lower']), '.3g')}) | "
                f"{fmt(smp.get('lambda2'))} | {fmt(d['lambda2'])} | "
                f"{fmt(b['m_hi']['upper'])} / {fmt(b['m_hi']['lower'])} ({fmt(b['m_hi']['ratio'], '.3g')}) | {over} | "
                f"{fmt(smp.get('lambda1'))} | {fmt(d['lambda1']) if d['lambda1'] > 0 else 'not proved (m_lo bound <= 0)'} | "
                f"{d['analytic_proved']} |")
    lines += ["", "Per constant (upper / point / boxes / budget exhausted):", ""]
    for r in rows:
        for label in ("default", "thin"):
            parts = [f"{k}: {fmt(v['upper'])} / {fmt(v['lower'])} / {v['n_boxes']} / {v['exhausted']}"
                     for k, v in r[label]["bounds"].items()]
            lines.append(f"* {r['case']}, {label}: " + "; ".join(parts) +
                         (f"; analytic: {r[label]['analytic_failed'][0]}" if r[label]["analytic_failed"] else ""))
    proved = [f"{r['case']} ({label})" for r in rows for label in ("default", "thin") if r[label]["analytic_proved"]]
    verdict = (f"Analytic certificates proved: {', '.join(proved)}." if proved else
               "No certificate of the gain study is proved")
    lines += ["", ("m_lo is stored as -inf lambda_min (its 'upper' is minus the proved lower bound). rho proved = "
                   f"rho_lin + ||z0|| rho_quad / 2 (Ntil is quadratic in z). {verdict} (docs/theory.md, section 10).")]
    if window is not None:
        lines += window_md(window)
    atomic_write_text(out / "proved_bounds.md", "\n".join(lines) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results")
    ap.add_argument("--budget", type=int, default=BUDGET, help=f"boxes per constant on the thin tube ({BUDGET})")
    ap.add_argument("--budget-default", type=int, default=BUDGET_DEFAULT,
                    help=f"boxes per constant on the default region ({BUDGET_DEFAULT})")
    ap.add_argument("--budget-pencil", type=int, default=BUDGET_PENCIL,
                    help=f"boxes for m_lo on the default region (pencil; {BUDGET_PENCIL})")
    ap.add_argument("--fresh", action="store_true")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    configure_progress_log(LOG, "proved_bounds", args.quiet)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stamp = source_digest(ROOT, STAMP_SOURCES, salt=f"budget={args.budget},{args.budget_default},{args.budget_pencil}")
    store = RowStore(out / ROWS_FILE, stamp=stamp, fresh=args.fresh)
    rows = []
    for case, gains in gain_sets(ROOT / "results").items():
        row = store.get(case)
        if row is None:
            row = study_row(case, gains, ROOT / "results", args.budget, args.budget_default, args.budget_pencil)
            store.add(row)
        rows.append(row)
    window = store.get("window-statement")
    if window is None:
        LOG.info("the window certificate of k = 1e9 next to its own run")
        window = store.add(window_row())
    write_md(out, rows, args.budget, args.budget_default, args.budget_pencil, window)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
