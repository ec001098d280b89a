"""A cheap live strip chart of the 15 ReSkin channels.

plotext costs ~30-80 ms per frame for 5-15 series on this machine, too much at
10 Hz on a shared 2-core box, so this widget draws its own block-character
sparklines: one row per channel (Bx, By, Bz of chips 0-4), each scaled to its
own window so a pinch shows on every chip whatever its rest baseline.
"""

from __future__ import annotations

import numpy as np
from rich.segment import Segment
from rich.style import Style
from textual.strip import Strip
from textual.widget import Widget

CHIPS = ("center", "top", "right", "bottom", "left")
AXES = ("x", "y", "z")
CHANNEL_NAMES = tuple(f"{chip[:3]} B{axis}" for chip in CHIPS for axis in AXES)
CHIP_NAMES = tuple(f"{chip[:3]} |ΔB|" for chip in CHIPS)
_BLOCKS = np.array(list(" ▁▂▃▄▅▆▇█"))
_AXIS_STYLES = (Style(color="red"), Style(color="green"), Style(color="dodger_blue1"))
_CHIP_STYLE = Style(color="dark_orange")
_LABEL_STYLE = Style(dim=True)
_LABEL_WIDTH = 9   # "cen Bx  "
_VALUE_WIDTH = 11  # " +12345µT"


def recent_readings(recorder, seconds: float) -> np.ndarray:
    """The last ``seconds`` of readings (by the skin's clock) from a ``station.recorder.Recorder``.

    ``Recorder.tail`` walks the buffer from the newest batch back and cuts only
    the oldest batch it keeps, so this is cheap at 10 Hz.
    """
    return np.asarray(recorder.tail(seconds).b)


class ReskinPlot(Widget):
    """Live plot of the most recent ReSkin readings, one sparkline per channel.

    Given fewer than 15 rows (a small terminal), it shows one row per chip
    instead: the size of the change of (Bx, By, Bz) since the window's start.

    Parameters
    ----------
    window : int
        How many recent readings the plot spans (400 Hz x 4 s by default).
    min_span_ut : float
        The smallest vertical span (µT) a row is scaled to, so sensor noise
        at rest does not fill the row.
    """

    DEFAULT_CSS = """
    ReskinPlot { height: 15; min-width: 30; }
    """

    def __init__(self, window: int = 1600, min_span_ut: float = 40.0, **kwargs) -> None:
        super().__init__(**kwargs)
        self.window = int(window)
        self.min_span_ut = float(min_span_ut)
        self._readings = np.zeros((0, 15), dtype=np.float32)
        self._rows: list[Strip] = []
        self._rows_width = -1
        self._rows_height = -1

    @property
    def readings_shown(self) -> int:
        """How many readings the plot currently holds."""
        return len(self._readings)

    def show_readings(self, readings: np.ndarray) -> None:
        """Plot these recent readings, shape (n, 15), oldest first.

        Only the last ``window`` readings are kept. Rows are rebuilt lazily at
        the next paint, so calling this more often than the screen refreshes
        costs little.
        """
        b = np.asarray(readings, dtype=np.float32)
        if b.ndim != 2 or b.shape[1] != 15:
            raise ValueError(f"ReskinPlot.show_readings: expected readings of shape (n, 15), got {b.shape}")
        self._readings = b[-self.window:]
        self._rows_width = -1
        self.refresh()

    def _series(self) -> tuple[np.ndarray, tuple[str, ...], tuple[Style, ...]]:
        """(n, k) values to draw, their names and styles: 15 channels, or 5 chips when short."""
        b = self._readings
        if self.size.height >= 15:
            return b, CHANNEL_NAMES, tuple(_AXIS_STYLES[ch % 3] for ch in range(15))
        if len(b):
            delta = (b - b[0]).reshape(len(b), 5, 3)
            b = np.sqrt((delta.astype(np.float64) ** 2).sum(axis=2))
        else:
            b = np.zeros((0, 5))
        return b, CHIP_NAMES, (_CHIP_STYLE,) * 5

    def _build_rows(self, width: int) -> None:
        plot_width = max(1, width - _LABEL_WIDTH - _VALUE_WIDTH)
        b, names, styles = self._series()
        k = len(names)
        rows: list[Strip] = []
        if len(b) == 0:
            levels = np.zeros((k, plot_width), dtype=np.int64)
            last = [None] * k
        else:
            # Average the readings that fall into each column: one pass in numpy.
            n = len(b)
            cols = min(plot_width, n)
            edges = np.linspace(0, n, cols + 1).astype(np.int64)
            sums = np.add.reduceat(b.astype(np.float64), edges[:-1], axis=0)
            counts = np.diff(edges)[:, None]
            col_means = (sums / np.maximum(counts, 1)).T          # (k, cols)
            lo = col_means.min(axis=1, keepdims=True)
            hi = col_means.max(axis=1, keepdims=True)
            span = np.maximum(hi - lo, self.min_span_ut)
            if k == 5:          # chip magnitudes: zero at the bottom, so rest stays low
                frac = col_means / np.maximum(hi, self.min_span_ut)
            else:               # channels: centred on the window's own range
                frac = (col_means - ((hi + lo) / 2.0 - span / 2.0)) / span
            levels = np.clip(np.rint(frac * 8), 1, 8).astype(np.int64)
            if cols < plot_width:    # right-align a short history
                pad = np.zeros((k, plot_width - cols), dtype=np.int64)
                levels = np.concatenate([pad, levels], axis=1)
            last = (b[-1] - b[0]).tolist()
        for ch in range(k):
            line = "".join(_BLOCKS[levels[ch]])
            value = "" if last[ch] is None else f"{last[ch]:+.0f}µT"
            rows.append(Strip([
                Segment(f"{names[ch]:<{_LABEL_WIDTH}}", _LABEL_STYLE),
                Segment(line, styles[ch]),
                Segment(f"{value:>{_VALUE_WIDTH}}", _LABEL_STYLE),
            ]))
        self._rows = rows
        self._rows_width = width
        self._rows_height = self.size.height

    def render_line(self, y: int) -> Strip:
        width = self.size.width
        if width != self._rows_width or self.size.height != self._rows_height:
            self._build_rows(width)
        if 0 <= y < len(self._rows):
            return self._rows[y].crop(0, width)
        return Strip.blank(width)
