"""Figures for ``singulate analysis plot``: in the terminal (plotext) and as image files (matplotlib).

A figure is plain data (:class:`LineFigure`, :class:`BarFigure`,
:class:`MatrixFigure`). :func:`to_terminal` draws it with plotext;
:func:`save` writes it to a file chosen by suffix:

- ``.png`` / ``.svg`` / ``.pdf``: drawn by matplotlib (:func:`to_matplotlib`) in
  the paper's look: a Times-like serif (STIX, shipped with matplotlib), 9 pt,
  light grid, no top/right spines; SVG keeps text as text, PDF embeds its fonts;
- ``.txt`` / ``.html``: the terminal figure, via plotext's ``savefig``.

Builders from the lab's data: :func:`episode_figure`, :func:`confusion_figure`,
:func:`success_figure`.
"""

from __future__ import annotations

import contextlib
import io
import math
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
    "to_matplotlib",
    "save",
    "SAVE_SUFFIXES",
]

IMAGE_SUFFIXES = (".png", ".svg", ".pdf")
SAVE_SUFFIXES = IMAGE_SUFFIXES + (".txt", ".html")
TERMINAL_COLORS = ["blue", "orange", "green", "red", "magenta", "cyan", "gray", "yellow", "white", "black"]

#: matplotlib settings of the saved figures: close to the paper's (IEEE conference, Times, 9-10 pt).
PAPER_STYLE = {
    "font.family": "serif", "font.serif": ["STIXGeneral", "DejaVu Serif"], "mathtext.fontset": "stix",
    "font.size": 9, "axes.titlesize": 9, "axes.labelsize": 9, "legend.fontsize": 8,
    "xtick.labelsize": 8, "ytick.labelsize": 8, "axes.linewidth": 0.6, "lines.linewidth": 1.0,
    "axes.spines.top": False, "axes.spines.right": False, "axes.grid": True, "grid.color": "0.88",
    "grid.linewidth": 0.5, "axes.axisbelow": True, "legend.frameon": False,
    "savefig.dpi": 200, "savefig.bbox": "tight", "savefig.pad_inches": 0.03,
    "svg.fonttype": "none", "pdf.fonttype": 42, "axes.unicode_minus": True,
}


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
        panels.append(Panel(f"{axis} (µT)", series, ylabel=f"{axis} (µT)"))
    label = "unlabelled" if episode.label is None else f"{episode.label} layer{'' if episode.label == 1 else 's'}"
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


def success_figure(rows, title: str = "success rate by method (Wilson 95 % CI)") -> BarFigure:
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


def save(fig, path: str | Path, width_in: float = 7.0, height_in: float | None = None) -> Path:
    """Write the figure to ``path``; the suffix picks the format (see module doc).

    ``width_in``/``height_in``: the image's size in inches (7 in: the paper's
    two-column width; PNGs are 200 dpi).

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
    if suffix in IMAGE_SUFFIXES:
        import matplotlib

        with matplotlib.rc_context(PAPER_STYLE):
            to_matplotlib(fig, width_in, height_in).savefig(path, format=suffix[1:])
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


# ------------------------------------------------------------------ matplotlib


def to_matplotlib(fig, width_in: float = 7.0, height_in: float | None = None):
    """The figure as a ``matplotlib.figure.Figure`` (no pyplot: no global state, no window).

    Draw it inside ``matplotlib.rc_context(PAPER_STYLE)`` for the paper's look (``save`` does).
    """
    from matplotlib.figure import Figure

    if isinstance(fig, LineFigure):
        mfig = Figure(figsize=(width_in, height_in or 1.0 + 1.7 * len(fig.panels)), layout="constrained")
        axes = mfig.subplots(len(fig.panels), 1, sharex=True, squeeze=False)[:, 0]
        for ax, panel in zip(axes, fig.panels):
            for k, (name, x, y) in enumerate(panel.series):
                ax.plot(np.asarray(x, float), np.asarray(y, float), label=name, color=f"C{k % 10}")
            ax.set_ylabel(panel.ylabel or panel.title)        # the unit is in the label: no title per panel
        axes[-1].set_xlabel(fig.xlabel)
        handles, labels = axes[0].get_legend_handles_labels()
        mfig.legend(handles, labels, loc="outside lower center", ncols=max(1, len(labels)))
        mfig.suptitle(fig.title, x=0.01, ha="left")
        return mfig
    if isinstance(fig, BarFigure):
        mfig = Figure(figsize=(width_in, height_in or 3.2), layout="constrained")
        ax = mfig.subplots()
        n_cat = max(1, len(fig.categories))
        bar_w = 0.8 / n_cat
        x = np.arange(len(fig.groups), dtype=float)
        for c, cat in enumerate(fig.categories):
            vals = np.array([fig.values[g][c] for g in range(len(fig.groups))], float)
            pos = x - 0.4 + bar_w * (c + 0.5)
            yerr = None
            if fig.low is not None and fig.high is not None:
                low = np.array([fig.low[g][c] for g in range(len(fig.groups))], float)
                high = np.array([fig.high[g][c] for g in range(len(fig.groups))], float)
                yerr = np.vstack([vals - low, high - vals])
                yerr = np.where(np.isfinite(yerr), yerr, 0.0)
            ax.bar(pos, np.nan_to_num(vals), bar_w * 0.92, label=cat, color=f"C{c % 10}", yerr=yerr,
                   error_kw={"elinewidth": 0.7, "capsize": 2, "ecolor": "0.2"})
            if fig.notes:
                top = vals if yerr is None else vals + yerr[1]
                for g, (px, v, t) in enumerate(zip(pos, vals, top)):
                    if np.isfinite(v) and fig.notes[g][c]:
                        ax.annotate(fig.notes[g][c], (px, min(t, fig.ylim[1])), xytext=(0, 2),
                                    textcoords="offset points", ha="center", va="bottom", fontsize=7)
        ax.set_xticks(x, fig.groups)
        ax.set_ylim(fig.ylim[0], fig.ylim[1] * 1.12)       # room for the n/N notes above full bars
        ax.set_ylabel(fig.ylabel)
        ax.grid(axis="x", visible=False)
        mfig.legend(loc="outside lower center", ncols=min(len(fig.categories), 5))
        ax.set_title(fig.title, loc="left")
        return mfig
    if isinstance(fig, MatrixFigure):
        from matplotlib import colormaps

        n_r, n_c = fig.values.shape
        side = height_in or min(width_in, 0.9 + 0.75 * max(n_r, n_c))
        mfig = Figure(figsize=(side * 1.15, side), layout="constrained")
        ax = mfig.subplots()
        cmap = colormaps["Blues"].with_extremes(bad="0.93")
        im = ax.imshow(np.ma.masked_invalid(fig.values), cmap=cmap, vmin=0.0, vmax=1.0)
        for i in range(n_r):
            for j in range(n_c):
                v = fig.values[i, j]
                note = fig.notes[i][j] if fig.notes else ("" if np.isnan(v) else f"{v:.2f}")
                ax.text(j, i, note, ha="center", va="center", fontsize=8,
                        color="white" if np.isfinite(v) and v > 0.55 else "0.1")
        ax.set_xticks(range(n_c), fig.col_labels)
        ax.set_yticks(range(n_r), fig.row_labels)
        ax.set_xlabel(fig.xlabel)
        ax.set_ylabel(fig.ylabel)
        ax.grid(False)
        for spine in ax.spines.values():
            spine.set_visible(False)
        ax.tick_params(length=0)
        mfig.colorbar(im, ax=ax, shrink=0.8, label="fraction of the row")
        ax.set_title(fig.title, loc="left")
        return mfig
    raise TypeError(f"not a figure: {type(fig).__name__}")
