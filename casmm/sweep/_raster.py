"""The sweep report's figures as data (frozen records) and their PNG rendering with Pillow alone.

A report figure is a grid of small panels holding step curves, dashed threshold lines, error bars
and scatter points: :class:`Plot` describes it, :func:`render_png` rasterises it and
:func:`to_matplotlib` draws the same record as a :class:`matplotlib.figure.Figure` (for a notebook).

Why not matplotlib for the files: a report's 36 panels cost it 3-4 CPU-s to lay out and draw (plus
0.6-0.9 s to import it), two hundred runs' worth of a 500-run sweep, where the same pixels drawn
here cost a few tenths of a second. Pillow is already installed (matplotlib requires it) and the
font is matplotlib's DejaVu Sans, so the files look like the project's other figures. Everything
is drawn at twice the size and halved (:data:`SUPERSAMPLE`): the box filter anti-aliases lines,
markers and text alike.
"""

from __future__ import annotations

import functools
import importlib.util
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["Series", "Panel", "Plot", "render_png", "to_matplotlib", "nice_ticks", "tick_labels", "SUPERSAMPLE",
           "COLORS"]

#: Drawn at this multiple of the output size, then box-filtered down (anti-aliasing).
SUPERSAMPLE = 2

#: matplotlib's default cycle colours the report uses (``C0``, ``C3``), so a figure reads the same in both.
COLORS = {"C0": (31, 119, 180), "C3": (214, 39, 40), "k": (0, 0, 0)}

_GRID = (0.3, (176, 176, 176))   # matplotlib's grid(alpha=0.3) over white: its lines' colour and opacity


@dataclass(frozen=True)
class Series:
    """One thing drawn in a panel.

    Attributes
    ----------
    kind : str
        ``"step"`` (a post-step curve through ``x, y``), ``"points"`` (scatter), ``"errorbar"``
        (markers at ``x, y`` with vertical bars from ``y - lo`` to ``y + hi``), ``"vline"`` /
        ``"hline"`` (a dashed line across the panel at ``x[0]`` / ``y[0]``).
    x, y : tuple of float or numpy.ndarray
        The data (data units of the panel's axes); a long series is a read-only 1-D array.
    color : str
        A key of :data:`COLORS` (matplotlib's names: ``"C0"``, ``"C3"``, ``"k"``).
    width : float
        Line width (pt).
    label : str or None
        The legend entry (panels with ``legend``).
    alpha : float
        Opacity of a scatter marker; overlapping markers compound, so density shows.
    size : float
        Scatter marker area (pt², matplotlib's ``s``).
    marker : float
        Error-bar marker diameter (pt, matplotlib's ``ms``).
    lo, hi : tuple of float
        Error-bar extents below and above ``y`` (non-negative).
    line : bool
        Join the error-bar markers with a line (matplotlib's ``fmt="o-"``).
    """

    kind: str
    x: tuple = ()
    y: tuple = ()
    color: str = "C0"
    width: float = 1.0
    label: str | None = None
    alpha: float = 1.0
    size: float = 3.0
    marker: float = 6.0
    lo: tuple = ()
    hi: tuple = ()
    line: bool = False


@dataclass(frozen=True)
class Panel:
    """One axes of a :class:`Plot`.

    Attributes
    ----------
    series : tuple of Series
        What is drawn, in order (later over earlier).
    title, xlabel, ylabel : str
        Text above the panel and along its axes ("" for none).
    xlog, ylog : bool
        Logarithmic axes (non-positive values are not drawn on them).
    x_bins, y_bins : int
        At most this many intervals between labelled ticks of a linear axis (fewer if the labels
        would touch).
    y_from_zero : bool
        The y axis starts at 0 (probabilities).
    legend : bool
        A legend of the labelled series in the upper left corner.
    title_size, label_size : float
        Font sizes (pt) of the title and of the axis and tick labels.
    """

    series: tuple = ()
    title: str = ""
    xlabel: str = ""
    ylabel: str = ""
    xlog: bool = False
    ylog: bool = False
    x_bins: int = 5
    y_bins: int = 5
    y_from_zero: bool = False
    legend: bool = False
    title_size: float = 8.0
    label_size: float = 7.0


@dataclass(frozen=True)
class Plot:
    """A figure: a grid of :class:`Panel`.

    Attributes
    ----------
    nrows, ncols : int
        The grid.
    panels : tuple of Panel or None
        Row by row; ``None`` (or a grid cell past the end) is left empty.
    size : tuple of float
        Width and height (inches).
    dpi : float
        Pixels per inch of the PNG.
    title : str
        The figure's title ("" for none).
    title_size : float
        Its font size (pt).
    """

    nrows: int
    ncols: int
    panels: tuple
    size: tuple = (13.0, 8.5)
    dpi: float = 110.0
    title: str = ""
    title_size: float = 10.0


# --------------------------------------------------------------------------------------------- ticks

def nice_ticks(lo: float, hi: float, nbins: int) -> np.ndarray:
    """Ticks at a multiple of 1, 2, 2.5 or 5 x 10^k inside ``[lo, hi]``, at most ``nbins + 1`` of them.

    The smallest such step that gives at most ``nbins`` intervals, as matplotlib's ``MaxNLocator``
    chooses; ticks are integer multiples of the step (no accumulated round-off, an exact 0).
    """
    span = hi - lo
    if not (span > 0 and math.isfinite(span)):
        return np.array([lo])
    raw = span / nbins
    scale = 10.0 ** math.floor(math.log10(raw))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0, 20.0):
        step = m * scale
        k0, k1 = math.ceil(lo / step - 1e-9), math.floor(hi / step + 1e-9)
        if k1 - k0 <= nbins:
            break
    return np.arange(k0, k1 + 1) * step


def tick_labels(ticks: np.ndarray) -> tuple[list, str]:
    """``(labels, multiplier)``: the ticks printed with the decimals their step needs.

    Values below 1e-4 or from 1e6 on are printed as mantissas and the ``1e-16`` style multiplier is
    returned (shown at the axis end, as matplotlib's offset text).
    """
    t = np.asarray(ticks, dtype=float)
    big = float(np.max(np.abs(t))) if t.size else 0.0
    mult, e = "", 0
    if big > 0 and (big < 1e-4 or big >= 1e6):
        e = math.floor(math.log10(big))
        t = t / 10.0 ** e
        mult = f"1e{e}"
    # one tick: printed to 1e-12 of itself (there is no step to round to)
    step = float(np.min(np.diff(t))) if t.size > 1 else 1e-6 * (abs(float(t[0])) or 1.0)
    dec = 0
    # up to 16 decimals: a span of 1e-11 relative to its values still gets distinct, exact labels
    while dec < 16 and np.any(np.abs(np.round(t, dec) - t) > 1e-6 * step):
        dec += 1
    out = []
    for v in t:
        s = f"{v:.{dec}f}"
        out.append(f"{0.0:.{dec}f}" if float(s) == 0 else s.replace("-", "\u2212"))
    return out, mult


def _log_ticks(lo: float, hi: float):
    """``(major, minor, labels)`` of a log axis over ``[lo, hi]`` (``labels`` for major + labelled minor)."""
    k0, k1 = math.floor(math.log10(lo)), math.ceil(math.log10(hi))
    every = max(1, math.ceil((k1 - k0) / 7))
    major = [10.0 ** k for k in range(k0, k1 + 1) if lo <= 10.0 ** k <= hi]
    minor = [m * 10.0 ** k for k in range(k0, k1 + 1) for m in range(2, 10) if lo <= m * 10.0 ** k <= hi]
    labels = [(v, ("10", str(round(math.log10(v))))) for v in major if round(math.log10(v)) % every == 0]
    if len(major) < 2:   # less than two decades shown: a few minor ticks get plain labels
        labels += [(v, (f"{v:g}", None)) for v in minor
                   if round(v / 10.0 ** math.floor(math.log10(v) + 1e-9)) in (2, 3, 5)]
    return major, minor, labels


def _limits(vals: list, log: bool, from_zero: bool = False):
    """Axis limits: the data (finite, positive on a log axis) with 5 % margins, as matplotlib's autoscale."""
    v = np.concatenate([np.asarray(x, dtype=float).ravel() for x in vals]) if vals else np.zeros(0)
    v = v[np.isfinite(v)]
    if log:
        v = v[v > 0]
        if v.size == 0:
            return 1.0, 10.0
        a, b = math.log10(float(v.min())), math.log10(float(v.max()))
        if b - a < 1e-12:
            a, b = a - 0.5, b + 0.5
        pad = 0.05 * (b - a)
        return 10.0 ** (a - pad), 10.0 ** (b + pad)
    if v.size == 0:
        return 0.0, 1.0
    a, b = float(v.min()), float(v.max())
    if from_zero:
        a = min(a, 0.0)
    if b - a <= 1e-14 * max(abs(a), abs(b), 1e-300):
        d = 0.05 * abs(a) if a != 0 else 0.05
        return a - d, b + d
    pad = 0.05 * (b - a)
    return (0.0 if from_zero else a - pad), b + pad


# --------------------------------------------------------------------------------------------- drawing

class _Canvas:
    """The supersampled RGB image and the fonts, in pixels of the big image."""

    def __init__(self, plot: Plot):
        from PIL import Image, ImageDraw

        self.s = SUPERSAMPLE * plot.dpi / 72.0   # pixels per point
        self.w, self.h = round(plot.size[0] * plot.dpi), round(plot.size[1] * plot.dpi)
        self.img = Image.new("RGB", (self.w * SUPERSAMPLE, self.h * SUPERSAMPLE), "white")
        self.draw = ImageDraw.Draw(self.img)
        self._fonts: dict = {}

    def font(self, pt: float):
        key = round(pt * self.s)
        if key not in self._fonts:
            self._fonts[key] = _load_font(key)
        return self._fonts[key]

    def px(self, pt: float) -> int:
        return max(1, round(pt * self.s))

    def text(self, xy, text: str, pt: float, anchor: str, fill=(0, 0, 0)):
        self.draw.text(xy, text, font=self.font(pt), anchor=anchor, fill=fill)

    def vtext(self, xy, text: str, pt: float):
        """Text turned 90° (a y label), its right edge at ``xy[0]``, centred on ``xy[1]``."""
        from PIL import Image, ImageDraw

        f = self.font(pt)
        left, top, right, bottom = f.getbbox(text)
        mask = Image.new("L", (right - left + 2, bottom - top + 2), 0)
        ImageDraw.Draw(mask).text((1 - left, 1 - top), text, font=f, fill=255)
        mask = mask.transpose(Image.Transpose.ROTATE_90)
        self.img.paste((0, 0, 0), (round(xy[0] - mask.width), round(xy[1] - mask.height / 2)), mask)

    def power(self, xy, base: str, exp: str | None, pt: float, anchor_top: bool):
        """``base`` with a superscript ``exp``, centred on ``xy[0]``; top at ``xy[1]`` (or its right at ``xy[0]``)."""
        f, g = self.font(pt), self.font(pt * 0.7)
        wb = f.getlength(base)
        we = g.getlength(exp.replace("-", "\u2212")) if exp else 0.0
        if anchor_top:
            x0, ytop = xy[0] - (wb + we) / 2, xy[1] + (0.35 * pt * self.s if exp else 0)
        else:
            x0, ytop = xy[0] - wb - we, xy[1] - 0.5 * pt * self.s
        self.draw.text((x0, ytop), base, font=f, anchor="lt", fill=(0, 0, 0))
        if exp:
            self.draw.text((x0 + wb, ytop - 0.35 * pt * self.s), exp.replace("-", "\u2212"), font=g, anchor="lt",
                           fill=(0, 0, 0))


@functools.lru_cache(maxsize=16)
def _load_font(px: int):
    """DejaVu Sans (matplotlib's default font, from its data folder) at ``px`` pixels; Pillow's own if absent."""
    from PIL import ImageFont

    spec = importlib.util.find_spec("matplotlib")
    for root in (spec.submodule_search_locations or []) if spec else []:
        path = Path(root) / "mpl-data" / "fonts" / "ttf" / "DejaVuSans.ttf"
        if path.is_file():
            return ImageFont.truetype(str(path), px)
    return ImageFont.load_default(px)


def _blend(base, color, alpha):
    return tuple(round(b * (1 - alpha) + c * alpha) for b, c in zip(base, color))


def _dashed(draw, p, q, color, width, dash, gap):
    (x0, y0), (x1, y1) = p, q
    length = math.hypot(x1 - x0, y1 - y0)
    pos = 0.0
    while pos < length:
        e = min(pos + dash, length)
        draw.line([(x0 + (x1 - x0) * pos / length, y0 + (y1 - y0) * pos / length),
                   (x0 + (x1 - x0) * e / length, y0 + (y1 - y0) * e / length)], fill=color, width=width)
        pos = e + gap


def _stamp(img, xs, ys, radius, color, alpha):
    """Disks of ``radius`` at pixel positions ``(xs, ys)`` whose opacities compound where they overlap
    (as matplotlib's alpha scatter shows density): coverage counted with one bincount."""
    r = max(1, int(math.ceil(radius)))
    dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
    inside = dx ** 2 + dy ** 2 <= radius ** 2 + 0.25
    dx, dy = dx[inside], dy[inside]
    w, h = img.size
    px = np.rint(xs).astype(np.int64)[:, None] + dx[None, :]
    py = np.rint(ys).astype(np.int64)[:, None] + dy[None, :]
    ok = (px >= 0) & (px < w) & (py >= 0) & (py < h)
    if not ok.any():
        return img
    px, py = px[ok], py[ok]
    # only the rows and columns the disks touch are composited
    c0, c1, r0, r1 = int(px.min()), int(px.max()) + 1, int(py.min()), int(py.max()) + 1
    bw = c1 - c0
    count = np.bincount((py - r0) * bw + (px - c0), minlength=(r1 - r0) * bw).reshape(r1 - r0, bw)
    cover = (1.0 - (1.0 - alpha) ** count)[..., None]
    arr = np.asarray(img, dtype=np.float64)
    sub = arr[r0:r1, c0:c1]
    arr[r0:r1, c0:c1] = sub * (1.0 - cover) + np.asarray(color, dtype=np.float64) * cover
    from PIL import Image

    return Image.fromarray(np.rint(arr).astype(np.uint8), "RGB")


def _polyline(pts: np.ndarray) -> list:
    """The vertices of a path of axis-parallel segments on whole pixels, as a flat list for ImageDraw.

    A 10,000-run CDF has 20,000 vertices on a panel a few hundred pixels wide: rounded to the big
    image's pixels (half an output pixel), repeated vertices and the inner vertices of a straight run
    draw nothing of their own, and dropping them leaves at most a few per pixel.
    """
    r = np.rint(pts)
    keep = np.ones(len(r), dtype=bool)
    keep[1:] = np.any(r[1:] != r[:-1], axis=1)
    r = r[keep]
    if len(r) > 2:
        same_x = (r[1:-1, 0] == r[:-2, 0]) & (r[1:-1, 0] == r[2:, 0])
        same_y = (r[1:-1, 1] == r[:-2, 1]) & (r[1:-1, 1] == r[2:, 1])
        inner = np.concatenate(([True], ~(same_x | same_y), [True]))
        r = r[inner]
    return r.ravel().tolist()


def _series_values(panel: Panel, axis: str) -> list:
    out = []
    for s in panel.series:
        if axis == "x" and s.kind != "hline":
            out.append(s.x)
        if axis == "y" and s.kind != "vline":
            out.append(s.y)
            if s.kind == "errorbar":
                out += [np.asarray(s.y, dtype=float) - np.asarray(s.lo, dtype=float),
                        np.asarray(s.y, dtype=float) + np.asarray(s.hi, dtype=float)]
    return out


def _draw_panel(cv: _Canvas, panel: Panel, box):
    """One panel in ``box = (x0, y0, x1, y1)`` pixels of the big image: plot area, grid, series, frame, ticks."""
    from PIL import Image, ImageDraw

    x0, y0, x1, y1 = box
    xlo, xhi = _limits(_series_values(panel, "x"), panel.xlog)
    ylo, yhi = _limits(_series_values(panel, "y"), panel.ylog, panel.y_from_zero)
    fx = (lambda v: np.log10(v)) if panel.xlog else (lambda v: v)
    fy = (lambda v: np.log10(v)) if panel.ylog else (lambda v: v)
    ax0, ax1, ay0, ay1 = fx(xlo), fx(xhi), fy(ylo), fy(yhi)
    w, h = x1 - x0, y1 - y0

    def X(v):
        return (fx(np.asarray(v, dtype=float)) - ax0) / (ax1 - ax0) * w

    def Y(v):
        return h - (fy(np.asarray(v, dtype=float)) - ay0) / (ay1 - ay0) * h

    # ticks and their labels
    def axis_ticks(lo, hi, log, nbins, room=None):
        if log:
            major, minor, labels = _log_ticks(lo, hi)
            return major, minor, labels, ""
        font = cv.font(panel.label_size)
        for nb in range(nbins, 0, -1):
            t = nice_ticks(lo, hi, nb)
            lab, mult = tick_labels(t)
            # fewer ticks rather than labels that run into each other (long decimals on a narrow panel)
            if room is None or len(t) < 2:
                break
            pos = [float(X(v)) for v in t]
            half = [font.getlength(x) / 2 for x in lab]
            gap = 0.6 * panel.label_size * cv.s
            if all(pos[i] + half[i] + gap <= pos[i + 1] - half[i + 1] for i in range(len(t) - 1)):
                break
        return list(t), [], [(v, (s, None)) for v, s in zip(t, lab)], mult

    xmaj, xmin, xlab, xmult = axis_ticks(xlo, xhi, panel.xlog, panel.x_bins, w)
    ymaj, ymin, ylab, ymult = axis_ticks(ylo, yhi, panel.ylog, panel.y_bins)

    area = Image.new("RGB", (max(1, round(w)), max(1, round(h))), "white")
    d = ImageDraw.Draw(area)
    grid = _blend((255, 255, 255), _GRID[1], _GRID[0])
    gw = cv.px(0.8)
    for v in xmaj:
        p = float(X(v))
        d.line([(p, 0), (p, h)], fill=grid, width=gw)
    for v in ymaj:
        p = float(Y(v))
        d.line([(0, p), (w, p)], fill=grid, width=gw)
    for s in panel.series:
        col = COLORS[s.color]
        lw = cv.px(s.width)
        if s.kind == "step" and len(s.x):
            xs, ys = X(s.x), Y(s.y)
            pts = np.empty((2 * len(xs) - 1, 2))
            pts[0::2, 0], pts[0::2, 1] = xs, ys
            pts[1::2, 0], pts[1::2, 1] = xs[1:], ys[:-1]
            d.line(_polyline(pts), fill=col, width=lw, joint="curve")
        elif s.kind == "vline":
            p = float(X(s.x[0]))
            _dashed(d, (p, 0), (p, h), col, lw, 3.7 * lw, 1.6 * lw)
        elif s.kind == "hline":
            p = float(Y(s.y[0]))
            _dashed(d, (0, p), (w, p), col, lw, 3.7 * lw, 1.6 * lw)
        elif s.kind == "errorbar":
            xs, ys = X(s.x), Y(s.y)
            top = Y(np.asarray(s.y, dtype=float) + np.asarray(s.hi, dtype=float))
            bot = Y(np.asarray(s.y, dtype=float) - np.asarray(s.lo, dtype=float))
            # a bin without runs has p = NaN: nothing drawn there, the line broken (as matplotlib does)
            good = np.isfinite(xs) & np.isfinite(ys) & np.isfinite(top) & np.isfinite(bot)
            if s.line:
                for run in np.split(np.arange(len(xs)), np.flatnonzero(~good)):
                    run = run[good[run]]
                    if len(run) > 1:
                        d.line(np.column_stack([xs[run], ys[run]]).ravel().tolist(), fill=col, width=lw,
                               joint="curve")
            xs, ys, top, bot = xs[good], ys[good], top[good], bot[good]
            for xp, a, b in zip(xs.tolist(), top.tolist(), bot.tolist()):
                d.line([(xp, a), (xp, b)], fill=col, width=lw)
            r = s.marker * cv.s / 2
            for xp, yp in zip(xs.tolist(), ys.tolist()):
                d.ellipse([xp - r, yp - r, xp + r, yp + r], fill=col)
        elif s.kind == "points" and len(s.x):
            xv, yv = np.asarray(s.x, dtype=float), np.asarray(s.y, dtype=float)
            keep = np.isfinite(xv) & np.isfinite(yv) & ((yv > 0) if panel.ylog else True) & \
                ((xv > 0) if panel.xlog else True)
            r = math.sqrt(s.size) * cv.s / 2
            area = _stamp(area, X(xv[keep]), Y(yv[keep]), r, col, s.alpha)
            d = ImageDraw.Draw(area)
    cv.img.paste(area, (round(x0), round(y0)))
    dr = cv.draw
    fw = cv.px(0.8)
    fw = SUPERSAMPLE * max(1, round(fw / SUPERSAMPLE))   # whole output pixels, just outside the area
    dr.rectangle([x0 - fw, y0 - fw, x1 + fw - 1, y1 + fw - 1], outline=(0, 0, 0), width=fw)
    L, Lm, gap = 3.5 * cv.s, 2.0 * cv.s, 3.5 * cv.s
    for v in xmaj + xmin:
        p = x0 + float(X(v))
        dr.line([(p, y1), (p, y1 + (L if v in xmaj else Lm))], fill=(0, 0, 0), width=fw)
    for v in ymaj + ymin:
        p = y0 + float(Y(v))
        dr.line([(x0, p), (x0 - (L if v in ymaj else Lm), p)], fill=(0, 0, 0), width=fw)
    ls = panel.label_size
    for v, (base, exp) in xlab:
        p = x0 + float(X(v))
        if exp is None:
            cv.text((p, y1 + L + gap / 2), base, ls, "mt")
        else:
            cv.power((p, y1 + L + gap / 2), base, exp, ls, True)
    widest = 0.0
    for v, (base, exp) in ylab:
        p = y0 + float(Y(v))
        if exp is None:
            cv.text((x0 - L - gap / 2, p), base, ls, "rm")
            widest = max(widest, cv.font(ls).getlength(base))
        else:
            cv.power((x0 - L - gap / 2, p), base, exp, ls, False)
            widest = max(widest, cv.font(ls).getlength(base) + cv.font(ls * 0.7).getlength(exp))
    if xmult:
        cv.text((x1, y1 + L + gap / 2 + 1.4 * ls * cv.s), xmult, ls, "rt")
    if ymult:
        cv.text((x0, y0 - 0.3 * ls * cv.s), ymult, ls, "lb")
    if panel.title:
        cv.text(((x0 + x1) / 2, y0 - 0.6 * panel.title_size * cv.s), panel.title, panel.title_size, "mb")
    if panel.xlabel:
        cv.text(((x0 + x1) / 2, y1 + L + gap + 1.6 * ls * cv.s), panel.xlabel, ls, "mt")
    if panel.ylabel:
        cv.vtext((x0 - L - gap - widest - 0.4 * ls * cv.s, (y0 + y1) / 2), panel.ylabel, ls)
    if panel.legend:
        items = [s for s in panel.series if s.label]
        f = cv.font(ls)
        lh = 1.5 * ls * cv.s
        tw = max(f.getlength(s.label) for s in items) if items else 0
        bx, by = x0 + 0.8 * ls * cv.s, y0 + 0.8 * ls * cv.s
        bw, bh = tw + 3.2 * ls * cv.s, lh * len(items) + 0.6 * ls * cv.s
        dr.rounded_rectangle([bx, by, bx + bw, by + bh], radius=0.3 * ls * cv.s, fill=(255, 255, 255),
                             outline=(204, 204, 204), width=fw)
        for i, s in enumerate(items):
            cy = by + 0.3 * ls * cv.s + lh * (i + 0.5)
            r = max(math.sqrt(s.size) * cv.s / 2, 1.2 * cv.s)
            mx = bx + 1.3 * ls * cv.s
            dr.ellipse([mx - r, cy - r, mx + r, cy + r], fill=_blend((255, 255, 255), COLORS[s.color], s.alpha))
            cv.text((bx + 2.4 * ls * cv.s, cy), s.label, ls, "lm")


def _boxes(cv: _Canvas, plot: Plot):
    """Each cell's plot-area box: fixed paddings in points (room for tick labels, axis labels, titles)."""
    S = cv.s
    top = (2.6 * plot.title_size if plot.title else 0.8 * plot.title_size) * S
    W, H = cv.w * SUPERSAMPLE, cv.h * SUPERSAMPLE
    left, right, bottom = 10 * S, 12 * S, 4 * S
    cw, ch = (W - left - right) / plot.ncols, (H - top - bottom) / plot.nrows
    pad_l, pad_r, pad_t, pad_b = 52 * S, 8 * S, 18 * S, 30 * S
    out = []
    for i in range(plot.nrows * plot.ncols):
        r, c = divmod(i, plot.ncols)
        cx, cy = left + c * cw, top + r * ch
        # on whole output pixels, so that the one-pixel frame is crisp after the box filter
        out.append(tuple(SUPERSAMPLE * round(v / SUPERSAMPLE)
                         for v in (cx + pad_l, cy + pad_t, cx + cw - pad_r, cy + ch - pad_b)))
    return out


def render_png(plot: Plot, compress_level: int = 6) -> bytes:
    """The PNG bytes of ``plot`` (``size`` inches at ``dpi``; RGB, no metadata but the pixels).

    Parameters
    ----------
    plot : Plot
        The figure.
    compress_level : int
        zlib level of the PNG (Pillow's default 6).
    """
    from PIL import Image

    cv = _Canvas(plot)
    if plot.title:
        cv.text((cv.w * SUPERSAMPLE / 2, 1.0 * plot.title_size * cv.s), plot.title, plot.title_size, "mt")
    for panel, box in zip(plot.panels, _boxes(cv, plot)):
        if panel is not None:
            _draw_panel(cv, panel, box)
    img = cv.img.reduce(SUPERSAMPLE) if SUPERSAMPLE > 1 else cv.img
    if img.size != (cv.w, cv.h):
        img = img.resize((cv.w, cv.h), Image.Resampling.BOX)
    buf = io.BytesIO()
    img.save(buf, format="PNG", compress_level=compress_level)
    return buf.getvalue()


def to_matplotlib(plot: Plot):
    """The same figure as a :class:`matplotlib.figure.Figure` on an Agg canvas (no pyplot, no backend chosen).

    For a notebook or a vector format: the report's files come from :func:`render_png`.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator, NullFormatter

    fig = Figure(figsize=plot.size, dpi=plot.dpi)
    FigureCanvasAgg(fig)
    axes = fig.subplots(plot.nrows, plot.ncols, squeeze=False).ravel()
    for a, panel in zip(axes, plot.panels):
        if panel is None:
            a.set_visible(False)
            continue
        for s in panel.series:
            if s.kind == "step":
                a.step(s.x, s.y, where="post", lw=s.width, color=s.color)
            elif s.kind == "vline":
                a.axvline(s.x[0], color=s.color, ls="--", lw=s.width)
            elif s.kind == "hline":
                a.axhline(s.y[0], color=s.color, ls="--", lw=s.width)
            elif s.kind == "errorbar":
                a.errorbar(s.x, s.y, yerr=[s.lo, s.hi], fmt="o-" if s.line else "o", color=s.color,
                           ms=s.marker, lw=s.width)
            elif s.kind == "points":
                a.scatter(s.x, s.y, s=s.size, alpha=s.alpha, color=s.color, label=s.label)
        if panel.xlog:
            a.set_xscale("log")
            a.xaxis.set_minor_formatter(NullFormatter())
        else:
            a.xaxis.set_major_locator(MaxNLocator(panel.x_bins))
        if panel.ylog:
            a.set_yscale("log")
        if panel.y_from_zero:
            a.set_ylim(bottom=0.0)
        if panel.title:
            a.set_title(panel.title, fontsize=panel.title_size)
        a.set_xlabel(panel.xlabel, fontsize=panel.label_size)
        a.set_ylabel(panel.ylabel, fontsize=panel.label_size)
        a.tick_params(labelsize=panel.label_size)
        a.grid(alpha=_GRID[0])
        if panel.legend:
            a.legend(fontsize=panel.label_size)
    for a in axes[len(plot.panels):]:
        a.set_visible(False)
    if plot.title:
        fig.suptitle(plot.title, fontsize=plot.title_size)
    fig.tight_layout()
    return fig
