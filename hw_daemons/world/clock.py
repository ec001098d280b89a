"""Clocks for the simulated world: real time scaled, or advanced by hand.

Both have ``now()`` (simulated seconds) and ``sleep(dt)`` (simulated seconds),
the interface the daemons use as ``self.clock``. They are shared by several
daemon threads, so every read and update holds a lock.
"""

from __future__ import annotations

import threading
import time


class SimClock:
    """Real monotonic time scaled by ``speed``.

    Parameters
    ----------
    speed : float
        Simulated seconds per real second (> 0). ``now()`` is the real
        monotonic time elapsed since construction times ``speed``;
        ``sleep(dt)`` sleeps ``dt / speed`` real seconds.
    """

    def __init__(self, speed: float = 1.0):
        speed = float(speed)
        if not speed > 0:
            raise ValueError(f"SimClock speed must be > 0, got {speed!r}")
        self.speed = speed
        self._t0 = time.monotonic()

    def now(self) -> float:
        """Simulated seconds since the clock was made."""
        return (time.monotonic() - self._t0) * self.speed

    def sleep(self, dt: float) -> None:
        """Sleep ``dt`` simulated seconds (``dt / speed`` real seconds)."""
        if dt > 0:
            time.sleep(dt / self.speed)

    def __repr__(self) -> str:
        return f"SimClock(speed={self.speed})"


class ManualClock:
    """A clock that moves only when told to, for fast in-process studies.

    Parameters
    ----------
    start : float
        Initial time (simulated seconds).
    """

    def __init__(self, start: float = 0.0):
        self._t = float(start)
        self._lock = threading.Lock()

    def now(self) -> float:
        """Current simulated time."""
        with self._lock:
            return self._t

    def advance(self, dt: float) -> float:
        """Move time forward by ``dt`` >= 0 seconds; returns the new time."""
        if dt < 0:
            raise ValueError(f"ManualClock.advance: dt must be >= 0, got {dt!r}")
        with self._lock:
            self._t += float(dt)
            return self._t

    def sleep(self, dt: float) -> None:
        """Advance at once by ``dt`` (no real waiting); negative dt is a no-op."""
        if dt > 0:
            self.advance(dt)

    def __repr__(self) -> str:
        return f"ManualClock(t={self.now():.6f})"
