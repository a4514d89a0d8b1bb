"""The sweep report without matplotlib (issue 28): its figures are records of the columns, rasterised by
casmm.sweep._raster; the markdown's numbers are the columns' own.

Speed is not asserted here (scripts/bench and the report of issue 28 measure it); what is asserted is
what the speed rests on (matplotlib is not imported for a report) and that nothing of the figures'
content was lost (panels, titles, labels, every drawn value, where the pixels land).
"""

import io
import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from casmm.loop.batch import METRIC_KEYS
from casmm.sweep import run_sweep, spec_from_dict
from casmm.sweep._raster import (
    COLORS,
    SUPERSAMPLE,
    Panel,
    Plot,
    Series,
    _boxes,
    _Canvas,
    nice_ticks,
    render_png,
    tick_labels,
)
from casmm.sweep.report import (
    CDF_METRICS,
    _edges,
    cdf_figure,
    cdf_plot,
    failure_mask,
    load_columns,
    parameter_error,
    summary_figure,
    summary_plot,
    tip_error,
    wilson,
    write_report,
)
from tests.sweep.conftest import small_raw

SECTIONS = ["## Outcome", "## Metrics (runs that did not diverge)", "## Failure probability vs disturbance scale",
            "## Failure probability vs parameter error", "## Failure probability vs initial tip error",
            "## Worst cases"]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A real store: 12 runs of the VM loop on the 0.3 s horizon (no C compile)."""
    out = tmp_path_factory.mktemp("sweep-report")
    spec = spec_from_dict(small_raw(n=12, chunk=6, backend="vm"))
    run_sweep(spec, out, workers=1)
    return spec, out


def _synthetic(n=200, diverged=5, seed=3):
    """Columns shaped like a store's, with the awkward cases: a metric over four decades (log axis), a
    constant one, one at 1e-16 (multiplier label), NaN metrics of diverged runs, a few failures."""
    rng = np.random.default_rng(seed)
    spec = spec_from_dict(small_raw(n=n))
    cols = {"index": np.arange(n), "seed": np.full(n, spec.seed)}
    for k in METRIC_KEYS:
        cols[k] = rng.uniform(1.0, 2.0, n)
    for k in ("rmse_y", "rmse_z", "rmse_f"):
        cols[k] = rng.uniform(0.001, 0.01, n)
    cols["rmse_x"] = rng.uniform(0.01, 0.07, n)             # some above the 0.05 threshold
    cols["tec"] = 10.0 ** rng.uniform(1.0, 5.0, n)          # four decades
    cols["contact_start"] = np.full(n, 3.0)
    cols["max_nonholonomic"] = rng.uniform(2e-16, 8e-16, n)
    cols["min_lambda_contact"] = -rng.uniform(1e-4, 3e-4, n)
    cols["diverged_at"] = np.full(n, np.nan)
    cols["diverged_at"][:diverged] = np.linspace(0.1, 0.2, diverged)
    for k in METRIC_KEYS:
        cols[k][:diverged] = np.nan
    cols["in.p.m_1"], cols["in.p.f_1"] = rng.uniform(-0.3, 0.3, n), rng.normal(0.0, 0.1, n)
    for a in "xyz":
        cols[f"in.tip.{a}"] = rng.uniform(-0.01, 0.01, n)
    cols["in.scale"] = rng.uniform(0.5, 8.0, n)
    return cols, spec


def _bin_rows(x, fail):
    """Failure counts per equal-count bin, recounted here (the last bin closed on the right)."""
    edges = np.unique(np.quantile(x, np.linspace(0.0, 1.0, 7)))
    rows = []
    for j in range(len(edges) - 1):
        last = j == len(edges) - 2
        m = (x >= edges[j]) & ((x <= edges[j + 1]) if last else (x < edges[j + 1]))
        rows.append((int(m.sum()), int(fail[m].sum())))
    return edges, rows


# ------------------------------------------------------------------------------------------ the records

def test_summary_plot_draws_the_columns():
    cols, spec = _synthetic()
    plot = summary_plot(cols, spec)
    fail = failure_mask(cols, spec)
    ok = np.isnan(cols["diverged_at"])
    assert (plot.nrows, plot.ncols, len(plot.panels)) == (3, 4, 12)
    assert plot.title == f"sweep {spec.name}: 200 simulated runs, {int(fail.sum())} failed"
    assert 5 < fail.sum() < 200   # the five diverged runs and some rmse_x above 0.05
    thr = dict(spec.failure)
    for panel, k in zip(plot.panels[:8], CDF_METRICS):
        assert panel.title.split(" (")[0] == k
        step = panel.series[0]
        v = np.sort(cols[k][ok])
        assert step.kind == "step" and np.array_equal(step.x, v)             # every run, exactly
        assert np.array_equal(step.y, np.arange(1, v.size + 1) / v.size)
        lines = [s.x[0] for s in panel.series if s.kind == "vline"]
        assert lines == ([thr[k]] if k in thr else [])
        assert panel.xlog == (v[-1] / v[0] > 10 or (k in thr and thr[k] / v[0] > 10))
    assert plot.panels[4].title == "tec (J)" and plot.panels[4].xlog          # four decades: log axis
    assert not plot.panels[0].xlog                                           # rmse_x: less than one
    for panel, x, label in zip(plot.panels[8:11], (cols["in.scale"], parameter_error(cols), tip_error(cols)),
                               ("disturbance scale", "largest |relative parameter error|",
                                "|initial tip offset| (m)")):
        assert (panel.xlabel, panel.ylabel, panel.y_from_zero) == (label, "P(failure)", True)
        bars = panel.series[0]
        edges, rows = _bin_rows(x, fail)
        assert np.allclose(bars.x, (edges[:-1] + edges[1:]) / 2, rtol=0, atol=1e-15)
        assert list(bars.y) == [k / n for n, k in rows]
        for (n, k), p, lo, hi in zip(rows, bars.y, bars.lo, bars.hi):
            a, b = wilson(k, n)
            assert (p - lo, p + hi) == pytest.approx((a, b), abs=1e-15)    # the markdown's interval
    scatter = plot.panels[11]
    assert scatter.ylog and scatter.legend and scatter.ylabel == "worst metric / threshold"
    okp, failed, line = scatter.series
    assert (okp.label, failed.label, line.kind, line.y) == ("ok", "failed", "hline", (1.0,))
    assert len(okp.x) == int((~fail).sum()) and len(failed.x) == int(fail.sum())
    assert np.array_equal(np.sort(np.concatenate([okp.x, failed.x])), np.sort(parameter_error(cols)))
    assert not okp.x.flags.writeable          # the record's arrays are frozen with it
    assert max(failed.y) == 1e3        # diverged runs are capped at 1e3 (drawn at the top)


def test_cdf_plot_has_every_metric():
    cols, spec = _synthetic()
    plot = cdf_plot(cols, spec)
    assert (plot.nrows, plot.ncols) == (4, 6) and plot.size == (16.0, 2.4 * 4)
    assert [p.title.split(" (")[0] for p in plot.panels] == list(METRIC_KEYS)
    for p, k in zip(plot.panels, METRIC_KEYS):
        assert len(p.series[0].x) == 195            # the five diverged runs are not in any CDF


def test_matplotlib_figures_carry_the_same_panels():
    """summary_figure / cdf_figure (a notebook's) draw the records: same titles, labels, scales, legend."""
    cols, spec = _synthetic(n=60)
    for plot, fig in ((summary_plot(cols, spec), summary_figure(cols, spec)),
                      (cdf_plot(cols, spec), cdf_figure(cols, spec))):
        shown = [a for a in fig.axes if a.get_visible()]
        assert len(shown) == len(plot.panels)
        for a, p in zip(shown, plot.panels):
            assert (a.get_title(), a.get_xlabel(), a.get_ylabel()) == (p.title, p.xlabel, p.ylabel)
            assert (a.get_xscale(), a.get_yscale()) == ("log" if p.xlog else "linear", "log" if p.ylog else "linear")
            if p.legend:
                assert [t.get_text() for t in a.get_legend().get_texts()] == ["ok", "failed"]
        assert (fig._suptitle.get_text() if fig._suptitle else "") == plot.title


# ------------------------------------------------------------------------------------------ the pixels

def _panel_boxes(plot):
    """Each panel's plot area in pixels of the PNG (the renderer's own layout, halved)."""
    boxes = _boxes(_Canvas(plot), plot)
    return [tuple(round(v / SUPERSAMPLE) for v in b) for b in boxes]


def _near(arr, color, tol=60):
    return np.abs(arr.astype(int) - np.array(color)).sum(axis=-1) < tol


def test_png_size_and_every_panel_drawn():
    cols, spec = _synthetic()
    for plot in (summary_plot(cols, spec), cdf_plot(cols, spec)):
        img = Image.open(io.BytesIO(render_png(plot)))
        assert img.format == "PNG" and img.mode == "RGB"
        assert img.size == (round(plot.size[0] * plot.dpi), round(plot.size[1] * plot.dpi))
        arr = np.asarray(img)
        for panel, (x0, y0, x1, y1) in zip(plot.panels, _panel_boxes(plot)):
            inner = arr[y0 + 3:y1 - 3, x0 + 3:x1 - 3]
            kinds = {s.kind for s in panel.series}
            if "step" in kinds:
                assert _near(inner, COLORS["C0"]).sum() > 20, panel.title       # the curve is there
            if "vline" in kinds or "errorbar" in kinds:
                assert _near(inner, COLORS["C3"]).sum() > 10, panel.title       # threshold / bars
            if "points" in kinds:
                # half-transparent blue over white, darker where points overlap
                light = (np.abs(inner.astype(int) - (143, 187, 217)).sum(axis=-1) < 80).sum()
                assert light > 50
            # the frame: a dark line just outside the area on all four sides
            for edge in (arr[y0 - 1, x0:x1], arr[y1, x0:x1], arr[y0:y1, x0 - 1], arr[y0:y1, x1]):
                assert (edge.sum(axis=-1) < 200).mean() > 0.9


def test_curve_lands_where_its_data_are():
    """A CDF of uniform samples on [0, 1] rises left to right along the diagonal; a threshold at 0.5 is a
    vertical red line in the middle of the plot area (5 % margins on both sides, as matplotlib's)."""
    v = np.linspace(0.0, 1.0, 401)
    plot = Plot(1, 1, (Panel((Series("step", tuple(v), tuple(np.arange(1, 402) / 401), width=1.2),
                              Series("vline", (0.5,), color="C3", width=0.8))),), size=(4.0, 3.0), dpi=100.0)
    arr = np.asarray(Image.open(io.BytesIO(render_png(plot))))
    (x0, y0, x1, y1), = _panel_boxes(plot)
    area = arr[y0:y1, x0:x1]
    red = np.flatnonzero(_near(area, COLORS["C3"]).sum(axis=0) > 0.3 * (y1 - y0))
    assert red.size and abs(red.mean() - (x1 - x0) / 2) <= 2
    blue = _near(area, COLORS["C0"])
    w, h = x1 - x0, y1 - y0
    for frac in (0.2, 0.4, 0.6, 0.8):
        col = round((frac + 0.05) / 1.1 * w)          # x = frac on axis limits -0.05 .. 1.05
        rows = np.flatnonzero(blue[:, col])
        assert rows.size
        expect = h - (frac + 0.05) / 1.1 * h          # y(frac) ~ frac on the same 5 % margins
        assert abs(rows.mean() - expect) <= 0.03 * h, frac


def test_degenerate_stores_still_render():
    """All runs diverged (every CDF empty but its threshold), one run, constant columns, zeros on a log axis."""
    cols, spec = _synthetic(n=8, diverged=8)
    for plot in (summary_plot(cols, spec), cdf_plot(cols, spec)):
        assert Image.open(io.BytesIO(render_png(plot))).size[0] > 0
    cols, spec = _synthetic(n=1, diverged=0)
    assert _edges(cols["in.scale"]) is None
    assert Image.open(io.BytesIO(render_png(summary_plot(cols, spec)))).size == (1430, 935)
    pts = Plot(1, 1, (Panel((Series("points", (0.0, 1.0, 2.0), (0.0, -1.0, 5.0)),), ylog=True, xlog=True),))
    assert render_png(pts)[:4] == b"\x89PNG"
    # a bin without runs (p = NaN) between two with runs: skipped, the line broken, the rest drawn
    nan = float("nan")
    bars = Series("errorbar", (0.0, 1.0, 2.0, 3.0), (0.1, nan, 0.2, 0.3), color="C3", lo=(0.05, nan, 0.1, 0.1),
                  hi=(0.1, nan, 0.1, 0.1), line=True)
    arr = np.asarray(Image.open(io.BytesIO(render_png(Plot(1, 1, (Panel((bars,), y_from_zero=True),))))))
    assert _near(arr, COLORS["C3"]).sum() > 50


# ------------------------------------------------------------------------------------------ ticks

@settings(max_examples=200, deadline=None)
@given(lo=st.floats(-1e9, 1e9), span=st.floats(1e-15, 1e9), nbins=st.integers(1, 8))
def test_ticks_are_nice_inside_and_labelled_back(lo, span, nbins):
    hi = lo + span
    if not hi > lo or span < 1e-12 * max(abs(lo), abs(hi)):   # below double resolution: not an axis
        return
    t = nice_ticks(lo, hi, nbins)
    assert 1 <= t.size <= nbins + 1
    assert np.all(t >= lo - 1e-9 * span) and np.all(t <= hi + 1e-9 * span)
    if t.size > 1:
        # a difference of two ticks is known to the ticks' own round-off (16 ulp of the largest)
        ulp = 16 * np.finfo(float).eps * float(np.abs(t).max())
        step = (t[-1] - t[0]) / (t.size - 1)
        mant = step / 10.0 ** math.floor(math.log10(step) + 1e-12)
        assert any(abs(mant - m) <= 1e-9 + 10 * ulp / step for m in (1, 2, 2.5, 5, 10, 20))
        assert np.allclose(np.diff(t), step, rtol=1e-9, atol=ulp)
    labels, mult = tick_labels(t)
    scale = 10.0 ** int(mult[2:]) if mult else 1.0
    back = np.array([float(s.replace("\u2212", "-")) for s in labels]) * scale
    assert np.allclose(back, t, rtol=1e-9, atol=1e-9 * (abs(t).max() or 1.0))
    assert len(set(labels)) == len(labels)        # no two ticks print the same


def test_tick_labels_examples():
    assert tick_labels(np.array([0.0, 0.2, 0.4, 0.6, 0.8, 1.0]))[0] == ["0.0", "0.2", "0.4", "0.6", "0.8", "1.0"]
    assert tick_labels(np.array([3e-16, 4e-16, 5e-16])) == (["3", "4", "5"], "1e-16")
    assert tick_labels(np.array([-0.0002, 0.0]))[0] == ["\u22120.0002", "0.0000"]
    assert list(nice_ticks(0.0155, 0.0512, 4)) == pytest.approx([0.02, 0.03, 0.04, 0.05])


# ------------------------------------------------------------------------------------------ the report

def test_report_imports_no_matplotlib_and_writes_the_files(store, tmp_path):
    """In a fresh process, as `casmm sweep` calls it: the files are written and matplotlib never imported."""
    spec, out = store
    code = ("import json, sys\n"
            "from casmm.sweep.report import write_report\n"
            f"paths = write_report({str(out)!r}, report_to={str(tmp_path / 'results')!r})\n"
            "print(json.dumps({'paths': paths, 'mods': sorted(m for m in sys.modules if m.split('.')[0] == "
            "'matplotlib')}))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    doc = json.loads(done.stdout.splitlines()[-1])
    assert doc["mods"] == []
    assert set(doc["paths"]) == {"report", "figure", "cdf", "results_report", "results_figure"}
    assert Image.open(out / "sweep.png").size == (1430, 935)
    assert Image.open(out / "cdf.png").size == (1760, 1056)
    assert (tmp_path / "results" / "sweep.png").read_bytes() == (out / "sweep.png").read_bytes()


def test_markdown_numbers_are_the_columns(store, tmp_path):
    """The report's sections, in order, and its numbers recomputed from the columns here."""
    spec, out = store
    write_report(out, figures=False)
    text = (out / "report.md").read_text()
    heads = [ln for ln in text.splitlines() if ln.startswith("## ")]
    assert heads == SECTIONS
    cols, _, _, _ = load_columns(out)
    fail, div = failure_mask(cols, spec), ~np.isnan(cols["diverged_at"])
    n = cols["index"].size

    def g(v):
        return "—" if math.isnan(v) else f"{v:.4g}"

    assert f"* diverged: {int(div.sum())} of {n} (p = {g(div.sum() / n)}, 95 % Wilson interval" in text
    assert f": {int(fail.sum())} of {n} (p = {g(fail.sum() / n)}, 95 % Wilson interval" in text
    table = text.split(SECTIONS[1])[1].split("##")[0]
    for k in METRIC_KEYS:
        v = cols[k][~div]
        v = v[~np.isnan(v)]
        row = "| " + k + " | " + " | ".join(g(x) for x in np.quantile(v, [0, 0.05, 0.5, 0.95, 1])) + " |"
        assert row in table.splitlines(), k
    bins = text.split(SECTIONS[3])[1].split("##")[0]
    edges, rows = _bin_rows(parameter_error(cols), fail)
    lines = [ln for ln in bins.splitlines() if ln.startswith("| [")]
    assert len(lines) == len(rows)
    for ln, (lo, hi), (m, k) in zip(lines, zip(edges[:-1], edges[1:]), rows):
        cells = [c.strip() for c in ln.strip("|").split("|")]
        assert cells[:3] == [f"[{g(lo)}, {g(hi)}]", str(m), str(k)]
    worst = text.split(SECTIONS[5])[1]
    ranked = [ln for ln in worst.splitlines() if re.match(r"\| \d+ \|", ln)]
    assert len(ranked) == min(10, n)
    assert "![sweep](sweep.png)" in text
