"""The report of a sweep: figures and a markdown summary, from the store alone.

:func:`write_report` reads the folder's rows (:func:`casmm.sweep.store.read_table`, current code
and spec) and writes

* ``DIR/report.md`` and ``DIR/sweep.png`` (and, with ``report_to``, ``<report_to>/sweep.md`` and
  ``<report_to>/sweep.png``): outcome counts with binomial 95 % intervals, metric quantiles,
  failure probability vs disturbance scale, vs parameter error and vs initial tip error, the
  worst cases with their indices and seeds (and the command that replays each);
* ``DIR/cdf.png``: the empirical CDF of every metric of :data:`~casmm.loop.batch.METRIC_KEYS`.

Every number is *simulated*: frequencies over the drawn samples, not bounds. A run *fails* if it
diverged or one of the spec's ``failure`` thresholds is exceeded (defaults
:data:`~casmm.sweep.spec.FAILURE_DEFAULTS`); the thresholds are a report setting, so changing them
needs no rerun. The figures are records first (:func:`summary_plot`, :func:`cdf_plot`: every
curve, point and label as data) and PNGs second, rasterised by :mod:`casmm.sweep._raster` with
Pillow and written atomically; matplotlib is not imported for a report (it cost 3-4 CPU-s to lay out
and draw the 36 panels, plus its import, ~40 % of a 500-run sweep). :func:`summary_figure` and
:func:`cdf_figure` draw the same records with matplotlib, for a notebook.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from casmm.errors import ConfigError
from casmm.loop.batch import METRIC_KEYS
from casmm.store import atomic_write_bytes, atomic_write_text
from casmm.sweep._raster import Panel, Plot, Series, render_png, to_matplotlib
from casmm.sweep.spec import SweepSpec, spec_from_dict
from casmm.sweep.store import read_spec_json, read_table

__all__ = ["write_report", "markdown", "summary_figure", "cdf_figure", "summary_plot", "cdf_plot", "load_columns",
           "failure_mask", "wilson", "parameter_error", "tip_error", "worst_cases", "CDF_METRICS", "N_WORST"]

#: The metrics of the summary figure's CDF panels (all of METRIC_KEYS go to cdf.png).
CDF_METRICS = ("rmse_x", "rmse_y", "rmse_z", "rmse_f", "tec", "peak_tau", "max_force_err", "heading_range")

_UNITS = {"rmse_x": "m", "rmse_y": "m", "rmse_z": "m", "rmse_f": "N", "tec": "J", "peak_tau": "N m",
          "max_force_err": "N", "heading_range": "rad"}

#: Worst cases listed in the report.
N_WORST = 10

#: Resolution of the report's PNGs (dots per inch; the summary is 13 x 8.5 in, 1430 x 935 px).
_DPI = 110.0


def load_columns(folder):
    """``(columns, spec, doc, info)``: the store's rows as ``name -> numpy array`` (sorted by index)."""
    doc = read_spec_json(folder)
    spec = spec_from_dict(doc["spec"], f"{folder}/spec.json")
    table, info = read_table(folder, doc.get("key"))
    if table is None:
        raise ConfigError(f"sweep folder {folder}: no results yet (run `casmm sweep` first)")
    cols = {c: table.column(c).to_numpy(zero_copy_only=False) for c in table.column_names}
    keep = cols["index"] < spec.n
    return {k: v[keep] for k, v in cols.items()}, spec, doc, info


def failure_mask(cols: dict, spec: SweepSpec) -> np.ndarray:
    """(N,) bool: diverged, or a metric above its ``spec.failure`` threshold."""
    fail = ~np.isnan(cols["diverged_at"])
    for key, thr in spec.failure:
        if key not in cols:
            raise ConfigError(f"failure.{key}: not a stored metric (expected one of {', '.join(METRIC_KEYS)})")
        with np.errstate(invalid="ignore"):
            fail |= cols[key] > thr
    return fail


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score 95 % interval of a binomial proportion ``k / n`` (``(nan, nan)`` for n = 0)."""
    if n == 0:
        return math.nan, math.nan
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    # the bounds are exact at k = 0 and k = n (round-off would leave 1e-19 there)
    return (0.0 if k == 0 else max(0.0, c - h)), (1.0 if k == n else min(1.0, c + h))


def parameter_error(cols: dict) -> np.ndarray:
    """Largest relative error (in absolute value) of any drawn plant parameter, per sample (0 if none drawn)."""
    p = [v for k, v in cols.items() if k.startswith("in.p.")]
    return np.max(np.abs(np.stack(p)), axis=0) if p else np.zeros(len(cols["index"]))


def tip_error(cols: dict) -> np.ndarray:
    """Euclidean norm of the drawn initial tip offset (m), per sample."""
    t = [cols[f"in.tip.{a}"] for a in "xyz" if f"in.tip.{a}" in cols]
    return np.sqrt(np.sum(np.stack(t) ** 2, axis=0)) if t else np.zeros(len(cols["index"]))


def _scale(cols: dict, spec: SweepSpec) -> np.ndarray:
    return cols.get("in.scale", np.full(len(cols["index"]), spec.condition_scales[0]))


def _severity(cols: dict, spec: SweepSpec) -> np.ndarray:
    """Ranking score: diverged runs first (earliest first), then the largest metric / threshold ratio."""
    sev = np.zeros(len(cols["index"]))
    for key, thr in spec.failure:
        with np.errstate(invalid="ignore", divide="ignore"):
            sev = np.fmax(sev, cols[key] / thr if thr > 0 else np.where(cols[key] > 0, np.inf, 0.0))
    div = ~np.isnan(cols["diverged_at"])
    sev[div] = 1e300 - cols["diverged_at"][div]  # above any ratio, earliest divergence first
    return sev


def worst_cases(cols: dict, spec: SweepSpec, n: int = N_WORST) -> np.ndarray:
    """Row positions of the ``n`` worst samples (:func:`_severity`, ties by index)."""
    sev = _severity(cols, spec)
    order = np.lexsort((cols["index"], -sev))
    return order[:n]


def _bins(x: np.ndarray, fail: np.ndarray, edges) -> list:
    rows = []
    for j in range(len(edges) - 1):
        lo, hi = edges[j], edges[j + 1]
        m = (x >= lo) & ((x < hi) if j < len(edges) - 2 else (x <= hi))
        k, n = int(fail[m].sum()), int(m.sum())
        rows.append((lo, hi, n, k, k / n if n else math.nan, *wilson(k, n)))
    return rows


def _edges(x: np.ndarray, n: int = 6):
    """Edges of ``n`` bins of equal sample count (quantiles; ties merged), or None for a constant ``x``.

    Equal counts rather than equal widths: the largest of many drawn errors piles up near its
    bound, and an equal-width bin with a handful of samples says nothing (its interval spans 0..0.5).
    """
    lo, hi = float(np.min(x)), float(np.max(x))
    if hi <= lo:
        return None
    return np.unique(np.quantile(x, np.linspace(0.0, 1.0, n + 1)))


def _fmt(v) -> str:
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    v = float(v)
    if math.isnan(v):
        return "—"
    return f"{v:.4g}"


def _bin_table(title: str, what: str, x, fail, unit: str) -> list:
    edges = _edges(x)
    lines = [f"## Failure probability vs {title}", ""]
    if edges is None:
        lines += [f"{what} is the same in every sample ({_fmt(x[0])}{' ' + unit if unit else ''}): one bin, the overall failure "
                  f"probability above.", ""]
        return lines
    head = f"{what} ({unit})" if unit else what
    lines += [f"| {head} | runs | failed | p | 95 % interval |", "|---|---|---|---|---|"]
    for lo, hi, n, k, p, a, b in _bins(x, fail, edges):
        lines.append(f"| [{_fmt(lo)}, {_fmt(hi)}] | {n} | {k} | {_fmt(p)} | [{_fmt(a)}, {_fmt(b)}] |")
    return lines + [""]


def _condition_text(spec: SweepSpec) -> str:
    ext, unc = spec.condition_scales
    if spec.design is None:
        return f"{spec.condition} (disturbance scale default {_fmt(ext)})"
    c = spec.design.condition(spec.condition)
    name = "none: undisturbed" if c is None else f"`{c.name}` of the design"
    return f"{spec.condition} ({name}; disturbance scales default ext {_fmt(ext)}, unc {_fmt(unc)})"


def _design_text(spec: SweepSpec, doc: dict) -> str:
    """The report's paragraph on the sweep's design (name, digest, source; what of it acts in the loop)."""
    from casmm.design.design import surface_to_dict

    d, sn = spec.design, spec.design.sensor
    rec = doc.get("design") or d.record()
    if d.limits is None:
        limits = "ideal actuators (the design has no limits)"
    elif spec.limits_applied:
        limits = "its actuator limits applied (" + "/".join(f"{v:g}" for v in d.limits.tau_lim) + " N m)"
    else:
        limits = "its actuator limits **not applied** (the continuous loop has ideal actuators)"
    if spec.sampled:
        sensor = (f"its sensor ({sn.rate:g} Hz, delay {sn.delay}, filter_tau {sn.filter_tau}, noise {sn.noise_std:g} N"
                  f") where the spec does not draw delay or rate")
    else:
        fm = d.continuous_options(spec.plant, "scheduled", spec.substeps).force_measurement
        sensor = f"its sensor as the continuous loop's force measurement ({fm})"
    tr = d.trajectory
    traj = f"{type(tr).__name__} to T3 = {_fmt(tr.T3)} s" + ("" if spec.horizon is None else
                                                           "; the spec's horizon moves its Table 3")
    ns = "" if d.null_space == "off" else f"; null-space term `{d.null_space}`"
    surf = ", ".join(f"{k} = {v}" for k, v in surface_to_dict(d.surface).items())
    return (f"Design `{rec['name']}` (digest `{rec['digest']}`, {rec.get('source', d.source)}). Its robot is the "
            f"nominal model the parameter errors scale (the controller keeps it); its surface ({surf}), trajectory "
            f"({traj}), initial state and conditions are the scenario; {sensor}; {limits}{ns}.")


def markdown(cols: dict, spec: SweepSpec, doc: dict, info: dict, folder, figure: str = "sweep.png",
             summary: dict | None = None) -> str:
    """The report's markdown text (see the module docstring)."""
    n = len(cols["index"])
    fail = failure_mask(cols, spec)
    div = ~np.isnan(cols["diverged_at"])
    ok = ~div
    loop = ("sampled-data loop (casmm.loop.SampledLoop)" if spec.sampled
            else "continuous closed loop (casmm.loop.ClosedLoop through casmm.loop.batch.BatchSimulator)")
    tr = spec.trajectory()
    hz = (tr.T1, tr.T2, tr.T3)
    out = [f"# Monte-Carlo sweep `{spec.name}`", "",
           f"Simulated, not proved: {n} of {spec.n} samples of the {loop}; {spec.controller} controller, {spec.plant} "
           f"plant, condition {_condition_text(spec)}, horizon T1, T2, T3 = {_fmt(hz[0])}, {_fmt(hz[1])}, "
           f"{_fmt(hz[2])} s, dt = {_fmt(spec.dt)} s, seed {spec.seed}. Each sample is regenerated from "
           f"(seed, index) alone (`casmm simulate --replay DIR INDEX`). Spec digest `{doc['spec_digest'][:12]}` (the code digest "
           f"is in DIR/spec.json: it changes with any edit of the sources, the numbers here need not).", ""]
    if spec.design is not None:
        out += [_design_text(spec, doc), ""]
    out += ["| variable | distribution |", "|---|---|"]
    groups: dict = {}
    for name, d in spec.variables:
        groups.setdefault(repr(d.to_dict()), []).append(name)
    for names in groups.values():
        d = dict(spec.variables)[names[0]]
        desc = ", ".join(f"{k} = {_fmt(v) if not isinstance(v, (str, list)) else v}" for k, v in d.to_dict().items())
        out.append(f"| {', '.join(f'`{x}`' for x in names)} | {desc} |")
    out.append("")
    thr = ", ".join(f"{k} > {_fmt(v)}" for k, v in spec.failure)
    kd, kf = int(div.sum()), int(fail.sum())
    a, b = wilson(kd, n)
    c, e = wilson(kf, n)
    out += ["## Outcome", "",
            f"* diverged: {kd} of {n} (p = {_fmt(kd / n)}, 95 % Wilson interval [{_fmt(a)}, {_fmt(b)}])",
            f"* failed (diverged, or {thr}): {kf} of {n} (p = {_fmt(kf / n)}, 95 % Wilson interval "
            f"[{_fmt(c)}, {_fmt(e)}])", ""]
    if info.get("conflicts"):
        out += [f"**Warning:** {info['conflicts']} duplicate rows disagree (non-deterministic evaluation?).", ""]
    out += ["## Metrics (runs that did not diverge)", "",
            "| metric | min | 5 % | median | 95 % | max |", "|---|---|---|---|---|---|"]
    for k in METRIC_KEYS:
        v = cols[k][ok]
        v = v[~np.isnan(v)]
        if v.size == 0:
            out.append(f"| {k} | — | — | — | — | — |")
            continue
        q = np.quantile(v, [0.0, 0.05, 0.5, 0.95, 1.0])
        out.append(f"| {k} | " + " | ".join(_fmt(x) for x in q) + " |")
    out.append("")
    out += _bin_table("disturbance scale", "scale (ext = unc)", _scale(cols, spec), fail, "x Section 4")
    out += _bin_table("parameter error", "largest absolute relative error of a plant parameter",
                      parameter_error(cols), fail, "")
    out += _bin_table("initial tip error", "norm of the tip offset", tip_error(cols), fail, "m")
    worst = worst_cases(cols, spec)
    shown = [k for k, _ in spec.failure]
    out += ["## Worst cases", "",
            f"Ranked: diverged first (earliest first), then by the largest metric / threshold ratio. Replay one with "
            f"`casmm simulate --replay {folder} INDEX`.", "",
            "| rank | index | seed | diverged at (s) | " + " | ".join(shown) + " | parameter error | scale |",
            "|---|---|---|---|" + "---|" * len(shown) + "---|---|"]
    scale = _scale(cols, spec)
    perr = parameter_error(cols)
    for r, j in enumerate(worst, 1):
        out.append(f"| {r} | {int(cols['index'][j])} | {int(cols['seed'][j])} | {_fmt(cols['diverged_at'][j])} | "
                   + " | ".join(_fmt(cols[k][j]) for k in shown) + f" | {_fmt(perr[j])} | {_fmt(scale[j])} |")
    out += ["", f"![sweep]({figure})", ""]
    if summary is not None:
        # one bookkeeping fragment (casmm.report.compare RUN_BOOKKEEPING skips it): timings are the machine's
        out += [f"Last run: in {summary['wall_s']:.1f} s ({summary['computed']} runs computed, {summary['reused']} "
                f"reused).", ""]
    return "\n".join(out)


# --------------------------------------------------------------------------------------------- figures

def _frozen(a) -> np.ndarray:
    """A read-only float copy: a record's arrays cannot change under it (and cost no list of 10,000 floats)."""
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


def _cdf_panel(v, name, thr=None) -> Panel:
    """The empirical CDF of ``v`` (NaN dropped) with the threshold ``thr`` dashed."""
    v = np.sort(v[~np.isnan(v)])
    series = []
    if v.size:
        series.append(Series("step", _frozen(v), _frozen(np.arange(1, v.size + 1) / v.size), width=1.2))
    if thr is not None:
        series.append(Series("vline", (float(thr),), color="C3", width=0.8))
    # a log axis when the values (and the threshold) span more than a decade: one outlier or a
    # threshold far above the values would otherwise squash the curve against an edge
    hi = max(v[-1] if v.size else 0.0, thr or 0.0)
    log = bool(v.size and v[0] > 0 and hi / v[0] > 10)
    return Panel(tuple(series), title=name + (f" ({_UNITS[name]})" if name in _UNITS else ""), xlog=log, x_bins=4)


def _fail_panel(x, fail, label) -> Panel:
    """Failure probability with its 95 % interval per equal-count bin of ``x`` (one point for a constant ``x``)."""
    edges = _edges(x)
    if edges is None:
        k, n = int(fail.sum()), fail.size
        a, b = wilson(k, n)
        s = Series("errorbar", (float(x[0]),), (k / n,), color="C3", lo=(max(k / n - a, 0),),
                   hi=(max(b - k / n, 0),), width=1.0, marker=6.0)
    else:
        rows = _bins(x, fail, edges)
        p = np.array([r[4] for r in rows])
        s = Series("errorbar", tuple((r[0] + r[1]) / 2 for r in rows), tuple(p.tolist()), color="C3",
                   lo=tuple(np.fmax(p - np.array([r[5] for r in rows]), 0).tolist()),
                   hi=tuple(np.fmax(np.array([r[6] for r in rows]) - p, 0).tolist()), width=1.0, marker=3.0,
                   line=True)
    # the y axis starts at 0 and its top follows the intervals: failure probabilities are often small
    return Panel((s,), xlabel=label, ylabel="P(failure)", y_from_zero=True)


def summary_plot(cols: dict, spec: SweepSpec) -> Plot:
    """The summary figure as a :class:`~casmm.sweep._raster.Plot`: CDFs of :data:`CDF_METRICS`, failure
    probability vs scale / parameter error / tip error, and the runs in the (parameter error, worst
    ratio) plane."""
    ok = np.isnan(cols["diverged_at"])
    thr = dict(spec.failure)
    panels = [_cdf_panel(cols[k][ok], k, thr.get(k)) for k in CDF_METRICS]
    fail = failure_mask(cols, spec)
    perr = parameter_error(cols)
    panels += [_fail_panel(_scale(cols, spec), fail, "disturbance scale"),
               _fail_panel(perr, fail, "largest |relative parameter error|"),
               _fail_panel(tip_error(cols), fail, "|initial tip offset| (m)")]
    sev = np.minimum(_severity(cols, spec), 1e3)
    panels.append(Panel((Series("points", _frozen(perr[~fail]), _frozen(sev[~fail]), size=3.0, alpha=0.5,
                                label="ok"),
                         Series("points", _frozen(perr[fail]), _frozen(sev[fail]), size=6.0, color="C3",
                                label="failed"),
                         Series("hline", (), (1.0,), color="C3", width=0.8)),
                        xlabel="largest |relative parameter error|", ylabel="worst metric / threshold", ylog=True,
                        legend=True))
    return Plot(3, 4, tuple(panels), size=(13.0, 8.5), dpi=_DPI,
                title=f"sweep {spec.name}: {len(cols['index'])} simulated runs, {int(fail.sum())} failed")


def cdf_plot(cols: dict, spec: SweepSpec) -> Plot:
    """The CDF figure as a :class:`~casmm.sweep._raster.Plot`: every metric of :data:`METRIC_KEYS`."""
    ncols = 6
    nrows = math.ceil(len(METRIC_KEYS) / ncols)
    ok = np.isnan(cols["diverged_at"])
    thr = dict(spec.failure)
    return Plot(nrows, ncols, tuple(_cdf_panel(cols[k][ok], k, thr.get(k)) for k in METRIC_KEYS),
                size=(16.0, 2.4 * nrows), dpi=_DPI)


def summary_figure(cols: dict, spec: SweepSpec):
    """:func:`summary_plot` as a :class:`matplotlib.figure.Figure` (for a notebook; the report's PNG does not
    use matplotlib)."""
    return to_matplotlib(summary_plot(cols, spec))


def cdf_figure(cols: dict, spec: SweepSpec):
    """:func:`cdf_plot` as a :class:`matplotlib.figure.Figure` (for a notebook)."""
    return to_matplotlib(cdf_plot(cols, spec))


def write_report(folder, report_to=None, summary: dict | None = None, figures: bool = True,
                 name: str = "sweep") -> dict:
    """Write the report of the sweep in ``folder`` (and a copy for ``report_to``); the paths written.

    Parameters
    ----------
    folder : str or Path
        The sweep folder.
    report_to : str or Path, optional
        A folder (e.g. ``results``) that gets ``<name>.md`` and ``<name>.png``.
    name : str
        File name stem in ``report_to`` (letters, digits, ``-``, ``_``): ``sweep`` for the report
        ``make reproduce`` regenerates, another (``sweep_full``) for a sweep it does not rerun.
    summary : dict, optional
        :meth:`SweepSummary.to_dict` of the run that just finished (its bookkeeping line).
    figures : bool
        Also draw the figures (False: markdown only, for quick tests).
    """
    folder = Path(folder)
    cols, spec, doc, info = load_columns(folder)
    paths = {"report": atomic_write_text(folder / "report.md", markdown(cols, spec, doc, info, folder,
                                                                       "sweep.png", summary))}
    if figures:
        paths["figure"] = atomic_write_bytes(folder / "sweep.png", render_png(summary_plot(cols, spec)))
        paths["cdf"] = atomic_write_bytes(folder / "cdf.png", render_png(cdf_plot(cols, spec)))
    if report_to is not None:
        if not (isinstance(name, str) and re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}", name)):
            raise ConfigError(f"report name: expected letters, digits, '-' or '_' (e.g. sweep_full), got {name!r}")
        dest = Path(report_to)
        dest.mkdir(parents=True, exist_ok=True)
        paths["results_report"] = atomic_write_text(dest / f"{name}.md", markdown(cols, spec, doc, info, folder,
                                                                                  f"{name}.png", summary))
        if figures:
            paths["results_figure"] = atomic_write_bytes(dest / f"{name}.png", paths["figure"].read_bytes())
    return {k: str(v) for k, v in paths.items()}
