"""Progress on stderr for long analysis runs, and a clean stop on Ctrl-C.

Used by the ``import``, ``train`` and ``cv`` verbs::

    with stop_on_interrupt("cv") as stop:
        with Progress(total=100, what="folds", label="cv") as progress:
            for fold in folds:
                ...
                progress.advance()
    return stop.exit_code        # 0, or 130 after Ctrl-C (one line on stderr)

On a terminal the line is redrawn in place; otherwise (a pipe, a log file) a
line is printed at most every ``every_s`` seconds, so logs stay short.
Nothing is printed when ``enabled`` is False.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

EXIT_INTERRUPTED = 130


class Progress:
    """Count steps of a long run and report them on stderr.

    Parameters
    ----------
    total : number of steps expected (None if unknown).
    what : what a step is, in the lab's words ("folds", "episodes").
    label : prefix of the line, usually the verb.
    stream : where to write (stderr by default).
    enabled : False to stay silent (e.g. tests); default: always report.
    every_s : minimum seconds between lines when the stream is not a terminal.
    """

    def __init__(self, total: int | None, what: str = "steps", label: str = "", stream: TextIO | None = None,
                 enabled: bool = True, every_s: float = 2.0):
        self.total = total
        self.what = what
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.every_s = every_s
        self.done = 0
        self._t0 = time.monotonic()
        self._last = -float("inf")
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._drawn = False
        self._first = (0.0, 0)      # (seconds, steps) of the first advance

    def advance(self, n: int = 1) -> None:
        now = time.monotonic()
        if self.done == 0:
            self._first = (now - self._t0, n)
        self.done += n
        if not self.enabled:
            return
        if self._tty and now - self._last >= 0.1 or not self._tty and now - self._last >= self.every_s:
            self._last = now
            self._write(self._line(now))

    def _line(self, now: float) -> str:
        elapsed = now - self._t0
        prefix = f"{self.label}: " if self.label else ""
        if self.total:
            # the rate after the first step: it carries one-off costs (imports, compiling the kNN search)
            first_s, first_n = self._first
            tail = ""
            if first_n < self.done < self.total:
                eta = (elapsed - first_s) / (self.done - first_n) * (self.total - self.done)
                tail = f", ~{eta:.0f} s left"
            return f"{prefix}{self.done}/{self.total} {self.what} ({elapsed:.1f} s{tail})"
        return f"{prefix}{self.done} {self.what} ({elapsed:.1f} s)"

    def _write(self, line: str) -> None:
        if self._tty:
            self.stream.write("\r\x1b[2K" + line)
            self._drawn = True
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        """End the line on a terminal (the final count stays visible)."""
        if self.enabled and self._tty:
            self._write(self._line(time.monotonic()))
            self.stream.write("\n")
            self.stream.flush()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class stop_on_interrupt:
    """Context manager: Ctrl-C inside ends the block with one line on stderr.

    ``exit_code`` is 0, or 130 after an interrupt; nothing half-done should be
    written by the caller after an interrupt (check ``interrupted``).
    """

    def __init__(self, label: str, stream: TextIO | None = None):
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.interrupted = False

    @property
    def exit_code(self) -> int:
        return EXIT_INTERRUPTED if self.interrupted else 0

    def __enter__(self) -> "stop_on_interrupt":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is KeyboardInterrupt:
            self.interrupted = True
            tty = bool(getattr(self.stream, "isatty", lambda: False)())
            self.stream.write(("\n" if tty else "") + f"{self.label}: interrupted by Ctrl-C, stopped; nothing was written\n")
            self.stream.flush()
            return True
        return False
