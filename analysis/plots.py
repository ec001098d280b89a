"""Figures for ``singulate analysis plot``: in the terminal (plotext) and as image files.

A figure is plain data (:class:`LineFigure`, :class:`BarFigure`,
:class:`MatrixFigure`). :func:`to_terminal` draws it with plotext;
:func:`save` writes it to a file chosen by suffix:

- ``.png``: rasterized here (numpy + zlib; no matplotlib), a real image file;
- ``.svg``: vector, written here;
- ``.txt`` / ``.html``: the terminal figure, via plotext's ``savefig``.

Builders from the lab's data: :func:`episode_figure`, :func:`confusion_figure`,
:func:`success_figure`.
"""

from __future__ import annotations

import contextlib
import io
import math
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence
from xml.sax.saxutils import escape

import numpy as np

__all__ = [
    "Panel",
    "LineFigure",
    "BarFigure",
    "MatrixFigure",
    "episode_figure",
    "confusion_figure",
    "success_figure",
    "to_terminal",
    "save",
    "render_png",
    "render_svg",
    "write_png",
    "SAVE_SUFFIXES",
]

SAVE_SUFFIXES = (".png", ".svg", ".txt", ".html")
PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
TERMINAL_COLORS = ["blue", "orange", "green", "red", "magenta", "cyan", "gray", "yellow", "white", "black"]
INK = (30, 30, 30)
GRID = (225, 225, 225)


# ------------------------------------------------------------------ figures


@dataclass
class Panel:
    """One axes of line series: ``series`` is a list of (name, x, y)."""

    title: str
    series: list[tuple[str, np.ndarray, np.ndarray]]
    ylabel: str = ""


@dataclass
class LineFigure:
    title: str
    panels: list[Panel]
    xlabel: str = ""


@dataclass
class BarFigure:
    """Grouped bars: one bar per (category, group).

    ``values[g][c]`` is the height of group ``g`` in category ``c`` (NaN = no
    bar); ``low``/``high`` optional error bars; ``notes[g][c]`` a label above
    the bar (e.g. ``"6/10"``).
    """

    title: str
    categories: list[str]
    groups: list[str]
    values: list[list[float]]
    low: list[list[float]] | None = None
    high: list[list[float]] | None = None
    notes: list[list[str]] | None = None
    ylabel: str = ""
    ylim: tuple[float, float] = (0.0, 1.0)


@dataclass
class MatrixFigure:
    """An annotated heatmap: ``values`` (rows x cols, NaN = empty) in [0, 1]."""

    title: str
    row_labels: list[str]
    col_labels: list[str]
    values: np.ndarray
    notes: list[list[str]] = field(default_factory=list)
    xlabel: str = ""
    ylabel: str = ""


# ------------------------------------------------------------------ builders

AXES = ("Bx", "By", "Bz")


def episode_figure(episode) -> LineFigure:
    """The 15 B channels of an episode over time: one panel per axis, one line per chip."""
    readings = episode.readings
    b = np.asarray(readings.get("b", np.zeros((0, 15))), dtype=np.float64).reshape(-1, 15)
    t = readings.get("t_mono")
    t = np.arange(b.shape[0], dtype=np.float64) if t is None or len(t) != b.shape[0] else np.asarray(t, float)
    xlabel = "reading" if readings.get("t_mono") is None else "time since first reading (s)"
    if t.size:
        t = t - t[0]
    panels = []
    for a, axis in enumerate(AXES):
        series = [(f"chip {c}", t, b[:, 3 * c + a]) for c in range(5)]
        panels.append(Panel(f"{axis} (uT)", series, ylabel=f"{axis} uT"))
    label = "unlabelled" if episode.label is None else f"{episode.label} layers"
    title = f"episode {episode.key}: {episode.cloth}, {label}, {b.shape[0]} readings"
    return LineFigure(title, panels, xlabel=xlabel)


def confusion_figure(confusion: np.ndarray, classes: Sequence[int], title: str = "confusion",
                     counts: np.ndarray | None = None) -> MatrixFigure:
    """Row-normalized confusion (true rows x predicted cols), annotated in percent (and counts)."""
    conf = np.asarray(confusion, dtype=np.float64)
    notes = []
    for i in range(conf.shape[0]):
        row = []
        for j in range(conf.shape[1]):
            v = conf[i, j]
            txt = "-" if np.isnan(v) else f"{100 * v:.0f}%"
            if counts is not None:
                txt += f" ({int(counts[i, j])})"
            row.append(txt)
        notes.append(row)
    labels = [str(c) for c in classes]
    return MatrixFigure(title, labels, labels, conf, notes, xlabel="predicted layers", ylabel="true layers")


def success_figure(rows, title: str = "success rate by method (Wilson 95% CI)") -> BarFigure:
    """Success rates from :class:`analysis.results.ResultRow` rows: methods x (cloth, k)."""
    methods: list[str] = []
    groups: list[tuple[str, int | None]] = []
    for r in rows:
        if r.method not in methods:
            methods.append(r.method)
        if (r.cloth, r.target_k) not in groups:
            groups.append((r.cloth, r.target_k))
    from analysis.results import METHODS

    methods.sort(key=lambda m: (METHODS.index(m) if m in METHODS else len(METHODS), m))
    shape = (len(groups), len(methods))
    values, low, high = np.full(shape, np.nan), np.full(shape, np.nan), np.full(shape, np.nan)
    notes = [["" for _ in methods] for _ in groups]
    for r in rows:
        g, c = groups.index((r.cloth, r.target_k)), methods.index(r.method)
        if r.n:
            values[g, c], low[g, c], high[g, c] = r.success_rate, r.wilson_low, r.wilson_high
        notes[g][c] = f"{r.successes}/{r.n}"
    names = [f"{cloth} k={k}" for cloth, k in groups]
    return BarFigure(title, methods, names, values.tolist(), low.tolist(), high.tolist(), notes,
                     ylabel="success rate", ylim=(0.0, 1.0))


# ------------------------------------------------------------------ terminal


def to_terminal(fig, width: int = 100, height: int = 30, color: bool = True) -> str:
    """The figure as terminal text; line and bar figures in plotext's ANSI colours unless ``color=False``."""
    if isinstance(fig, MatrixFigure):
        return _matrix_text(fig)
    import plotext as plt

    try:
        text = _build_plotext(fig, width, height)
    finally:
        _reset_plotext()
    return text if color else plt.uncolorize(text)


def _reset_plotext() -> None:
    """Clear plotext's global figure, subplots included (clf alone clears only the active subplot)."""
    import plotext as plt

    plt.main()
    plt.clf()


def _build_plotext(fig, width: int, height: int) -> str:
    """Draw a line or bar figure into plotext's (global) figure and build it; the caller clears it."""
    import plotext as plt

    _reset_plotext()
    plt.limitsize(False, False)  # our width/height, not plotext's guess of the terminal (80 when piped)
    plt.theme("clear")
    if isinstance(fig, LineFigure):
        n = len(fig.panels)
        plt.plot_size(width, max(height, 8 * n))
        plt.subplots(n, 1)
        for i, panel in enumerate(fig.panels):
            plt.subplot(i + 1, 1)
            for k, (name, x, y) in enumerate(panel.series):
                x, y = _decimate(np.asarray(x), np.asarray(y), 2 * width)
                plt.plot(x.tolist(), y.tolist(), label=name, color=TERMINAL_COLORS[k % len(TERMINAL_COLORS)],
                         marker="braille")
            plt.title(f"{fig.title} | {panel.title}" if i == 0 else panel.title)
            if i == n - 1 and fig.xlabel:
                plt.xlabel(fig.xlabel)
        return plt.build()
    if isinstance(fig, BarFigure):
        plt.plot_size(width, height)
        data = [[0.0 if math.isnan(v) else v for v in row] for row in fig.values]
        plt.multiple_bar(fig.categories, data, labels=fig.groups,
                         color=TERMINAL_COLORS[: len(fig.groups)])
        plt.ylim(*fig.ylim)
        plt.title(fig.title)
        plt.ylabel(fig.ylabel)
        return plt.build() + "\n" + _bar_notes(fig)
    raise TypeError(f"not a figure: {type(fig).__name__}")


def _bar_notes(fig: BarFigure) -> str:
    lines = []
    w = max(len(c) for c in fig.categories) if fig.categories else 0
    for g, group in enumerate(fig.groups):
        lines.append(group)
        for c, cat in enumerate(fig.categories):
            v = fig.values[g][c]
            if math.isnan(v):
                continue
            ci = ""
            if fig.low is not None and fig.high is not None:
                ci = f"  [{fig.low[g][c]:.2f}, {fig.high[g][c]:.2f}]"
            note = fig.notes[g][c] if fig.notes else ""
            lines.append(f"  {cat.ljust(w)}  {v:5.2f}  {note}{ci}")
    return "\n".join(lines) + "\n"


SHADES = " ░▒▓█"


def _matrix_text(fig: MatrixFigure) -> str:
    cellw = max([len(n) for row in fig.notes for n in row] + [len(c) for c in fig.col_labels] + [4]) + 2
    roww = max([len(r) for r in fig.row_labels] + [len(fig.ylabel)])
    lines = [fig.title, ""]
    lines.append(" " * (roww + 2) + fig.xlabel)
    lines.append(" " * (roww + 2) + "".join(c.center(cellw) for c in fig.col_labels))
    for i, r in enumerate(fig.row_labels):
        cells = []
        shade = []
        for j in range(len(fig.col_labels)):
            v = fig.values[i, j]
            note = fig.notes[i][j] if fig.notes else ("" if np.isnan(v) else f"{v:.2f}")
            cells.append(note.center(cellw))
            s = " " if np.isnan(v) else SHADES[min(len(SHADES) - 1, int(round(v * (len(SHADES) - 1))))]
            shade.append((s * (cellw - 2)).center(cellw))
        lines.append(r.rjust(roww) + "  " + "".join(cells))
        lines.append(" " * (roww + 2) + "".join(shade))
    lines.append(f"rows: {fig.ylabel}; shade: {SHADES[1]} low .. {SHADES[-1]} high")
    return "\n".join(lines) + "\n"


def _decimate(x: np.ndarray, y: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """At most about ``n`` points, keeping each bucket's min and max (so spikes stay visible)."""
    if x.size <= n or n < 4:
        return x, y
    edges = np.linspace(0, x.size, n // 2 + 1).astype(int)
    xs, ys = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        seg = y[a:b]
        i, j = a + int(np.argmin(seg)), a + int(np.argmax(seg))
        for k in sorted((i, j)):
            xs.append(x[k])
            ys.append(y[k])
    return np.asarray(xs), np.asarray(ys)


# ------------------------------------------------------------------ saving


def save(fig, path: str | Path, width: int = 900, height: int | None = None) -> Path:
    """Write the figure to ``path``; the suffix picks the format (see module doc).

    Raises
    ------
    ValueError
        For an unsupported suffix (names the supported ones).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SAVE_SUFFIXES:
        raise ValueError(f"{path}: cannot save a figure as {suffix or 'no suffix'!r}; use one of "
                         f"{', '.join(SAVE_SUFFIXES)}")
    if height is None:
        height = _default_height(fig, width)
    if suffix == ".png":
        write_png(path, render_png(fig, width, height))
    elif suffix == ".svg":
        path.write_text(render_svg(fig, width, height), encoding="utf-8")
    elif isinstance(fig, MatrixFigure):
        text = _matrix_text(fig)
        if suffix == ".html":
            text = f"<!DOCTYPE html>\n<html><body><pre>{escape(text)}</pre></body></html>\n"
        path.write_text(text, encoding="utf-8")
    else:
        import plotext as plt

        try:
            _build_plotext(fig, 100, 30)
            with contextlib.redirect_stdout(io.StringIO()):  # plotext announces the save on stdout
                plt.savefig(str(path.resolve()), keep_colors=suffix == ".html")
        finally:
            _reset_plotext()
    return path


def _default_height(fig, width: int) -> int:
    if isinstance(fig, LineFigure):
        return 60 + 220 * len(fig.panels)
    if isinstance(fig, MatrixFigure):
        return int(width * 0.8)
    return int(width * 0.6)


# ------------------------------------------------------------------ painters


class _Raster:
    """RGB canvas with the few primitives the layouts need."""

    def __init__(self, width: int, height: int):
        self.w, self.h = width, height
        self.img = np.full((height, width, 3), 255, np.uint8)

    def rect(self, x, y, w, h, fill):
        x0, y0 = max(0, int(round(x))), max(0, int(round(y)))
        x1, y1 = min(self.w, int(round(x + w))), min(self.h, int(round(y + h)))
        if x1 > x0 and y1 > y0:
            self.img[y0:y1, x0:x1] = fill

    def line(self, x0, y0, x1, y1, color, width=1):
        self.polyline(np.array([[x0, y0], [x1, y1]], float), color, width)

    def polyline(self, pts, color, width=1):
        pts = np.asarray(pts, float)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if len(pts) == 0:
            return
        if len(pts) == 1:
            pts = np.vstack([pts, pts])
        d = np.diff(pts, axis=0)
        steps = np.maximum(1, np.ceil(np.abs(d).max(axis=1))).astype(int)
        seg = np.repeat(np.arange(len(d)), steps)
        frac = (np.arange(steps.sum()) - np.repeat(np.cumsum(steps) - steps, steps)) / np.repeat(steps, steps)
        xy = pts[seg] + d[seg] * frac[:, None]
        xy = np.vstack([xy, pts[-1:]])
        xi, yi = np.round(xy[:, 0]).astype(int), np.round(xy[:, 1]).astype(int)
        for ox in range(width):
            for oy in range(width):
                xs, ys = xi + ox - width // 2, yi + oy - width // 2
                ok = (xs >= 0) & (xs < self.w) & (ys >= 0) & (ys < self.h)
                self.img[ys[ok], xs[ok]] = color

    def text(self, x, y, s, color=INK, size=1, anchor="start", valign="top"):
        s = str(s)
        w, h = self.text_width(s, size), 7 * size
        x -= {"start": 0, "middle": w / 2, "end": w}[anchor]
        y -= {"top": 0, "middle": h / 2, "bottom": h}[valign]
        x, y = int(round(x)), int(round(y))
        for k, ch in enumerate(s):
            rows = _glyph(ch)
            for r, bits in enumerate(rows):
                for c, bit in enumerate(bits):
                    if bit == "#":
                        self.rect(x + (6 * k + c) * size, y + r * size, size, size, color)

    @staticmethod
    def text_width(s, size=1):
        return max(0, 6 * len(str(s)) - 1) * size


class _Svg:
    """The same primitives, as SVG elements."""

    def __init__(self, width: int, height: int):
        self.w, self.h = width, height
        self.parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
                      f'viewBox="0 0 {width} {height}" font-family="monospace">',
                      f'<rect width="{width}" height="{height}" fill="white"/>']

    @staticmethod
    def _c(color):
        return "#%02x%02x%02x" % tuple(color)

    def rect(self, x, y, w, h, fill):
        self.parts.append(f'<rect x="{x:.1f}" y="{y:.1f}" width="{w:.1f}" height="{h:.1f}" fill="{self._c(fill)}"/>')

    def line(self, x0, y0, x1, y1, color, width=1):
        self.parts.append(f'<line x1="{x0:.1f}" y1="{y0:.1f}" x2="{x1:.1f}" y2="{y1:.1f}" '
                          f'stroke="{self._c(color)}" stroke-width="{width}"/>')

    def polyline(self, pts, color, width=1):
        pts = np.asarray(pts, float)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if len(pts) == 0:
            return
        coords = " ".join(f"{x:.1f},{y:.1f}" for x, y in pts)
        self.parts.append(f'<polyline points="{coords}" fill="none" stroke="{self._c(color)}" '
                          f'stroke-width="{width}"/>')

    def text(self, x, y, s, color=INK, size=1, anchor="start", valign="top"):
        h = 7 * size
        y += {"top": h, "middle": h / 2, "bottom": 0}[valign]
        self.parts.append(f'<text x="{x:.1f}" y="{y:.1f}" font-size="{10 * size}" fill="{self._c(color)}" '
                          f'text-anchor="{anchor}">{escape(str(s))}</text>')

    text_width = staticmethod(_Raster.text_width)

    def finish(self) -> str:
        return "\n".join(self.parts + ["</svg>"]) + "\n"


# ------------------------------------------------------------------ layouts


def _nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return []
    if hi <= lo:
        hi = lo + 1.0
    raw = (hi - lo) / max(1, n)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    start = math.ceil(lo / step) * step
    ticks = []
    v = start
    while v <= hi + step * 1e-9:
        ticks.append(round(v, 12))
        v += step
    return ticks


def _fmt(v: float, step: float | None = None) -> str:
    """A tick label; with ``step``, as many decimals as the tick spacing needs (all ticks alike)."""
    if step is not None and step > 0:
        if abs(v) >= 1e5 or step < 1e-4:
            return f"{v:.3g}"
        decimals = next(d for d in range(7) if abs(step * 10**d - round(step * 10**d)) < 1e-6 or d == 6)
        return f"{v:.{decimals}f}"
    return f"{v:.3g}"


def _axes(p, x0, y0, w, h, xlo, xhi, ylo, yhi, xlabel="", ylabel="", xticks=True):
    """Frame, grid and tick labels; returns the data->pixel mappers."""
    def fx(v):
        return x0 + (np.asarray(v, float) - xlo) / (xhi - xlo or 1) * w

    def fy(v):
        return y0 + h - (np.asarray(v, float) - ylo) / (yhi - ylo or 1) * h

    yt = _nice_ticks(ylo, yhi)
    for t in yt:
        yy = float(fy(t))
        p.line(x0, yy, x0 + w, yy, GRID)
        p.text(x0 - 4, yy, _fmt(t, yt[1] - yt[0] if len(yt) > 1 else None), anchor="end", valign="middle")
    if xticks:
        xt = _nice_ticks(xlo, xhi, 8)
        for t in xt:
            xx = float(fx(t))
            p.line(xx, y0 + h, xx, y0 + h + 3, INK)
            p.text(xx, y0 + h + 6, _fmt(t, xt[1] - xt[0] if len(xt) > 1 else None), anchor="middle")
    p.line(x0, y0, x0, y0 + h, INK)
    p.line(x0, y0 + h, x0 + w, y0 + h, INK)
    p.line(x0, y0, x0 + w, y0, INK)
    p.line(x0 + w, y0, x0 + w, y0 + h, INK)
    if xlabel:
        p.text(x0 + w / 2, y0 + h + 20, xlabel, anchor="middle")
    if ylabel:
        p.text(x0, y0 - 12, ylabel, anchor="start")
    return fx, fy


def _legend(p, x, y, names):
    for k, name in enumerate(names):
        p.rect(x, y + 12 * k, 10, 7, PALETTE[k % len(PALETTE)])
        p.text(x + 14, y + 12 * k, name)


def _finite(arrays: list[np.ndarray]) -> np.ndarray:
    return np.concatenate([a[np.isfinite(a)] for a in arrays]) if arrays else np.zeros(0)


def _draw_lines(p, fig: LineFigure, width: int, height: int):
    p.text(width / 2, 10, fig.title, size=2, anchor="middle")
    top, left, right = 40, 70, 90
    n = len(fig.panels)
    ph = (height - top - 40) / max(1, n)
    for i, panel in enumerate(fig.panels):
        xs = [np.asarray(x, float) for _, x, _ in panel.series if len(x)]
        ys = [np.asarray(y, float) for _, _, y in panel.series if len(y)]
        X, Y = _finite(xs), _finite(ys)
        xlo, xhi = (float(X.min()), float(X.max())) if X.size else (0.0, 1.0)
        ylo, yhi = (float(Y.min()), float(Y.max())) if Y.size else (0.0, 1.0)
        if yhi == ylo:
            ylo, yhi = ylo - 1, yhi + 1
        pad = 0.05 * (yhi - ylo)
        y0 = top + i * ph + 14
        fx, fy = _axes(p, left, y0, width - left - right, ph - 50, xlo, xhi if xhi > xlo else xlo + 1,
                       ylo - pad, yhi + pad, xlabel=fig.xlabel if i == n - 1 else "", ylabel=panel.title)
        for k, (name, x, y) in enumerate(panel.series):
            x, y = _decimate(np.asarray(x, float), np.asarray(y, float), 4 * width)
            p.polyline(np.column_stack([fx(x), fy(y)]), PALETTE[k % len(PALETTE)])
        _legend(p, width - right + 8, y0, [name for name, _, _ in panel.series])


def _draw_bars(p, fig: BarFigure, width: int, height: int):
    p.text(width / 2, 10, fig.title, size=2, anchor="middle")
    left, top, bottom, right = 60, 50, 60, 20
    legend_h = 12 * len(fig.groups)
    x0, y0, w, h = left, top + legend_h, width - left - right, height - top - bottom - legend_h
    ylo, yhi = fig.ylim
    _, fy = _axes(p, x0, y0, w, h, 0, 1, ylo, yhi, ylabel=fig.ylabel, xticks=False)
    _legend(p, x0 + w - 8 - max([p.text_width(g) for g in fig.groups] + [0]) - 14, top - 4, fig.groups)
    ncat, ngrp = len(fig.categories), max(1, len(fig.groups))
    slot = w / max(1, ncat)
    bw = slot * 0.8 / ngrp
    for c, cat in enumerate(fig.categories):
        cx = x0 + slot * c + slot * 0.1
        p.text(x0 + slot * (c + 0.5), y0 + h + 8, cat, anchor="middle")
        for g in range(len(fig.groups)):
            v = fig.values[g][c]
            if v is None or math.isnan(v):
                continue
            bx = cx + g * bw
            top_y = float(fy(max(ylo, min(yhi, v))))
            p.rect(bx + 1, top_y, bw - 2, y0 + h - top_y, PALETTE[g % len(PALETTE)])
            label_y = top_y
            if fig.low is not None and fig.high is not None and not math.isnan(fig.low[g][c]):
                ly, hy = float(fy(fig.low[g][c])), float(fy(fig.high[g][c]))
                mid = bx + bw / 2
                p.line(mid, ly, mid, hy, INK)
                p.line(mid - bw / 5, ly, mid + bw / 5, ly, INK)
                p.line(mid - bw / 5, hy, mid + bw / 5, hy, INK)
                label_y = min(label_y, hy)
            if fig.notes and fig.notes[g][c]:
                p.text(bx + bw / 2, label_y - 3, fig.notes[g][c], anchor="middle", valign="bottom")


def _cell_color(v: float) -> tuple[int, int, int]:
    if v is None or math.isnan(v):
        return (245, 245, 245)
    v = min(1.0, max(0.0, float(v)))
    lo, hi = np.array([247, 251, 255]), np.array([8, 48, 107])  # white -> dark blue
    return tuple(int(c) for c in np.round(lo + (hi - lo) * v))


def _draw_matrix(p, fig: MatrixFigure, width: int, height: int):
    p.text(width / 2, 10, fig.title, size=2, anchor="middle")
    nr, nc = fig.values.shape
    left, top = 70, 60
    cw = (width - left - 20) / max(1, nc)
    ch = (height - top - 50) / max(1, nr)
    for j, lab in enumerate(fig.col_labels):
        p.text(left + cw * (j + 0.5), top - 12, lab, anchor="middle")
    p.text(left + cw * nc / 2, top - 30, fig.xlabel, anchor="middle")
    p.text(8, top - 12, fig.ylabel, anchor="start")
    for i, lab in enumerate(fig.row_labels):
        p.text(left - 6, top + ch * (i + 0.5), lab, anchor="end", valign="middle")
        for j in range(nc):
            v = fig.values[i, j]
            p.rect(left + cw * j, top + ch * i, cw - 1, ch - 1, _cell_color(v))
            note = fig.notes[i][j] if fig.notes else ("" if np.isnan(v) else f"{v:.2f}")
            dark = not np.isnan(v) and v > 0.5
            p.text(left + cw * (j + 0.5), top + ch * (i + 0.5), note, color=(255, 255, 255) if dark else INK,
                   size=2 if p.text_width(note, 2) < cw - 6 else 1, anchor="middle", valign="middle")


def _draw(p, fig, width, height):
    if isinstance(fig, LineFigure):
        _draw_lines(p, fig, width, height)
    elif isinstance(fig, BarFigure):
        _draw_bars(p, fig, width, height)
    elif isinstance(fig, MatrixFigure):
        _draw_matrix(p, fig, width, height)
    else:
        raise TypeError(f"not a figure: {type(fig).__name__}")


def render_png(fig, width: int = 900, height: int | None = None) -> np.ndarray:
    """Rasterize a figure to an (height, width, 3) uint8 RGB image."""
    height = height or _default_height(fig, width)
    p = _Raster(width, height)
    _draw(p, fig, width, height)
    return p.img


def render_svg(fig, width: int = 900, height: int | None = None) -> str:
    """The figure as an SVG document."""
    height = height or _default_height(fig, width)
    p = _Svg(width, height)
    _draw(p, fig, width, height)
    return p.finish()


def write_png(path: str | Path, img: np.ndarray) -> None:
    """Write an (h, w, 3) uint8 RGB array as a PNG file (8-bit truecolor, no filtering)."""
    img = np.ascontiguousarray(img, dtype=np.uint8)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"write_png: expected an (h, w, 3) image, got shape {img.shape}")
    h, w, _ = img.shape
    raw = np.zeros((h, 1 + 3 * w), np.uint8)  # filter byte 0 (None) at the start of each row
    raw[:, 1:] = img.reshape(h, 3 * w)

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    png = (b"\x89PNG\r\n\x1a\n"
           + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(raw.tobytes(), 6))
           + chunk(b"IEND", b""))
    Path(path).write_bytes(png)


# ------------------------------------------------------------------ font

# 5x7 bitmap glyphs, rows top to bottom, '#' = ink; lower case is drawn as upper case.
_FONT = {
    " ": ["     "] * 7,
    "0": [" ### ", "#   #", "#  ##", "# # #", "##  #", "#   #", " ### "],
    "1": ["  #  ", " ##  ", "  #  ", "  #  ", "  #  ", "  #  ", " ### "],
    "2": [" ### ", "#   #", "    #", "   # ", "  #  ", " #   ", "#####"],
    "3": ["#####", "   # ", "  #  ", "   # ", "    #", "#   #", " ### "],
    "4": ["   # ", "  ## ", " # # ", "#  # ", "#####", "   # ", "   # "],
    "5": ["#####", "#    ", "#### ", "    #", "    #", "#   #", " ### "],
    "6": ["  ## ", " #   ", "#    ", "#### ", "#   #", "#   #", " ### "],
    "7": ["#####", "    #", "   # ", "  #  ", " #   ", " #   ", " #   "],
    "8": [" ### ", "#   #", "#   #", " ### ", "#   #", "#   #", " ### "],
    "9": [" ### ", "#   #", "#   #", " ####", "    #", "   # ", " ##  "],
    "A": [" ### ", "#   #", "#   #", "#####", "#   #", "#   #", "#   #"],
    "B": ["#### ", "#   #", "#   #", "#### ", "#   #", "#   #", "#### "],
    "C": [" ### ", "#   #", "#    ", "#    ", "#    ", "#   #", " ### "],
    "D": ["###  ", "#  # ", "#   #", "#   #", "#   #", "#  # ", "###  "],
    "E": ["#####", "#    ", "#    ", "#### ", "#    ", "#    ", "#####"],
    "F": ["#####", "#    ", "#    ", "#### ", "#    ", "#    ", "#    "],
    "G": [" ### ", "#   #", "#    ", "# ###", "#   #", "#   #", " ####"],
    "H": ["#   #", "#   #", "#   #", "#####", "#   #", "#   #", "#   #"],
    "I": [" ### ", "  #  ", "  #  ", "  #  ", "  #  ", "  #  ", " ### "],
    "J": ["  ###", "   # ", "   # ", "   # ", "   # ", "#  # ", " ##  "],
    "K": ["#   #", "#  # ", "# #  ", "##   ", "# #  ", "#  # ", "#   #"],
    "L": ["#    ", "#    ", "#    ", "#    ", "#    ", "#    ", "#####"],
    "M": ["#   #", "## ##", "# # #", "# # #", "#   #", "#   #", "#   #"],
    "N": ["#   #", "#   #", "##  #", "# # #", "#  ##", "#   #", "#   #"],
    "O": [" ### ", "#   #", "#   #", "#   #", "#   #", "#   #", " ### "],
    "P": ["#### ", "#   #", "#   #", "#### ", "#    ", "#    ", "#    "],
    "Q": [" ### ", "#   #", "#   #", "#   #", "# # #", "#  # ", " ## #"],
    "R": ["#### ", "#   #", "#   #", "#### ", "# #  ", "#  # ", "#   #"],
    "S": [" ####", "#    ", "#    ", " ### ", "    #", "    #", "#### "],
    "T": ["#####", "  #  ", "  #  ", "  #  ", "  #  ", "  #  ", "  #  "],
    "U": ["#   #", "#   #", "#   #", "#   #", "#   #", "#   #", " ### "],
    "V": ["#   #", "#   #", "#   #", "#   #", "#   #", " # # ", "  #  "],
    "W": ["#   #", "#   #", "#   #", "# # #", "# # #", "# # #", " # # "],
    "X": ["#   #", "#   #", " # # ", "  #  ", " # # ", "#   #", "#   #"],
    "Y": ["#   #", "#   #", " # # ", "  #  ", "  #  ", "  #  ", "  #  "],
    "Z": ["#####", "    #", "   # ", "  #  ", " #   ", "#    ", "#####"],
    ".": ["     ", "     ", "     ", "     ", "     ", " ##  ", " ##  "],
    ",": ["     ", "     ", "     ", "     ", " ##  ", "  #  ", " #   "],
    ":": ["     ", " ##  ", " ##  ", "     ", " ##  ", " ##  ", "     "],
    "-": ["     ", "     ", "     ", "#####", "     ", "     ", "     "],
    "+": ["     ", "  #  ", "  #  ", "#####", "  #  ", "  #  ", "     "],
    "=": ["     ", "     ", "#####", "     ", "#####", "     ", "     "],
    "_": ["     ", "     ", "     ", "     ", "     ", "     ", "#####"],
    "/": ["     ", "    #", "   # ", "  #  ", " #   ", "#    ", "     "],
    "%": ["##   ", "##  #", "   # ", "  #  ", " #   ", "#  ##", "   ##"],
    "(": ["   # ", "  #  ", " #   ", " #   ", " #   ", "  #  ", "   # "],
    ")": [" #   ", "  #  ", "   # ", "   # ", "   # ", "  #  ", " #   "],
    "[": [" ### ", " #   ", " #   ", " #   ", " #   ", " #   ", " ### "],
    "]": [" ### ", "   # ", "   # ", "   # ", "   # ", "   # ", " ### "],
    "<": ["    #", "   # ", "  #  ", " #   ", "  #  ", "   # ", "    #"],
    ">": ["#    ", " #   ", "  #  ", "   # ", "  #  ", " #   ", "#    "],
    "?": [" ### ", "#   #", "    #", "   # ", "  #  ", "     ", "  #  "],
    "#": [" # # ", " # # ", "#####", " # # ", "#####", " # # ", " # # "],
    "'": ["  #  ", "  #  ", "     ", "     ", "     ", "     ", "     "],
    "|": ["  #  ", "  #  ", "  #  ", "  #  ", "  #  ", "  #  ", "  #  "],
}


def _glyph(ch: str) -> list[str]:
    return _FONT.get(ch.upper(), _FONT["?"])
