"""Keeps the last ~30 s of ReSkin readings from the stream and cuts windows by timestamp.

A background thread receives ``reskin`` batches (and the daemons' heartbeats)
from a ``hw_daemons.streams.Subscriber``. Windows are cut by the readings'
own ``t_mono`` (the skin daemon's clock, which may be simulated and run fast),
never by this process's clock.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from station.rig import Readings, RigInterrupted


@dataclass
class _Batch:
    b: np.ndarray
    temp: np.ndarray
    t_mono: np.ndarray
    t_wall: np.ndarray
    first_index: int | None


class Recorder:
    """Ring buffer of recent readings, fed by ``feed`` or by a subscriber thread.

    Parameters
    ----------
    keep_s : float
        Seconds of readings (by ``t_mono``) to keep.
    subscriber : hw_daemons.streams.Subscriber, optional
        If given, ``start()`` runs a thread receiving from it.
    liveness : hw_daemons.heartbeat.Liveness, optional
        Heartbeat messages from the subscriber are passed to it.

    Attributes
    ----------
    received : int
        Readings received.
    missed : int
        Readings known missing (gaps in the batches' ``first_index`` plus
        messages the subscriber saw missing).
    malformed : int
        Batches rejected (wrong shapes); each is counted, nothing else is lost.
    last_error : str or None
    """

    def __init__(self, keep_s: float = 30.0, subscriber=None, liveness=None, topic: str = "reskin"):
        self.keep_s = float(keep_s)
        self.subscriber = subscriber
        self.liveness = liveness
        self.topic = topic
        self._batches: deque[_Batch] = deque()
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.received = 0
        self.missed = 0
        self.malformed = 0
        self.last_error: str | None = None
        self._next_index: int | None = None
        self.last_receipt: float | None = None   # this process's monotonic clock, for staleness

    # ------------------------------------------------------------ input

    def feed(self, b, temp, t_mono, t_wall, first_index: int | None = None) -> None:
        """Add one batch of readings (arrays as in the ``reskin`` stream)."""
        b = np.asarray(b, np.float32)
        t_mono = np.asarray(t_mono, np.float64)
        n = t_mono.shape[0] if t_mono.ndim == 1 else -1
        temp = np.zeros((max(n, 0), 5), np.float32) if temp is None else np.asarray(temp, np.float32)
        t_wall = np.full(max(n, 0), np.nan) if t_wall is None else np.asarray(t_wall, np.float64)
        if n < 0 or b.shape != (n, 15) or temp.shape != (n, 5) or t_wall.shape != (n,):
            self.malformed += 1
            self.last_error = (f"reskin batch with shapes b {b.shape}, temp {temp.shape}, "
                               f"t_mono {t_mono.shape}, t_wall {t_wall.shape} rejected")
            return
        if n == 0:
            return
        with self._cond:
            if first_index is not None and self._next_index is not None \
                    and first_index > self._next_index:
                self.missed += first_index - self._next_index
            if first_index is not None:
                self._next_index = first_index + n
            self._batches.append(_Batch(b, temp, t_mono, t_wall, first_index))
            self.received += n
            self.last_receipt = time.monotonic()
            newest = float(t_mono[-1])
            while self._batches and float(self._batches[0].t_mono[-1]) < newest - self.keep_s:
                self._batches.popleft()
            self._cond.notify_all()

    def feed_message(self, msg) -> None:
        """Add one ``StreamMessage`` (a ``reskin`` batch or a heartbeat)."""
        if msg.topic.startswith("hb."):
            if self.liveness is not None:
                self.liveness.observe(msg)
            return
        if msg.topic != self.topic:
            return
        a = msg.arrays
        if "b" not in a or "t_mono" not in a:
            self.malformed += 1
            self.last_error = f"{msg.topic} seq {msg.seq} from {msg.src}: missing arrays b/t_mono"
            return
        first = (msg.fields or {}).get("first_index")
        if first is not None and (not isinstance(first, int) or isinstance(first, bool)):
            self.malformed += 1
            self.last_error = f"{msg.topic} seq {msg.seq} from {msg.src}: first_index {first!r:.40} is not an int"
            return
        self.feed(a["b"], a.get("temp"), a["t_mono"], a.get("t_wall"), first)

    # ------------------------------------------------------------ thread

    def start(self) -> "Recorder":
        """Start receiving from the subscriber in a daemon thread."""
        if self.subscriber is None:
            raise ValueError("Recorder.start needs a subscriber")
        self._thread = threading.Thread(target=self._run, name="reskin-recorder", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.subscriber.recv(timeout=0.05)
            except Exception as exc:  # a closed socket at shutdown, or worse: keep the reason
                self.last_error = f"subscriber: {exc}"
                if self._stop.is_set():
                    return
                time.sleep(0.05)
                continue
            if msg is not None:
                try:
                    self.feed_message(msg)
                except Exception as exc:  # a message we can't use is counted; the thread goes on
                    self.malformed += 1
                    self.last_error = (f"{msg.topic} seq {msg.seq} from {msg.src}: "
                                       f"{exc.__class__.__name__}: {str(exc)[:200]}")

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self.subscriber is not None:
            self.subscriber.close()

    # ------------------------------------------------------------ windows

    def latest_t(self) -> float | None:
        """``t_mono`` of the newest reading, or ``None`` before any."""
        with self._cond:
            return float(self._batches[-1].t_mono[-1]) if self._batches else None

    def window(self, t0: float, t1: float) -> Readings:
        """Readings with ``t0 <= t_mono < t1`` still in the buffer."""
        fields: tuple[list, list, list, list] = ([], [], [], [])
        with self._cond:
            for batch in reversed(self._batches):  # windows are recent: walk back, stop early
                tm = batch.t_mono
                if tm[-1] < t0:
                    break
                if tm[0] >= t1:
                    continue
                arrays = (batch.b, batch.temp, tm, batch.t_wall)
                if not (tm[0] >= t0 and tm[-1] < t1):   # only the batches at the edges are cut
                    m = (tm >= t0) & (tm < t1)
                    arrays = tuple(a[m] for a in arrays)
                for into, a in zip(fields, arrays):
                    into.append(a)
        if not fields[0]:
            out = Readings.empty()
        else:   # a 4 s plot window is ~1,600 one-reading batches: one concatenate per field
            out = Readings(*(np.concatenate(f[::-1]) for f in fields))
        out.t_start, out.t_end = t0, t1
        return out

    def tail(self, seconds: float) -> Readings:
        """The last ``seconds`` of readings (by ``t_mono``), e.g. for a live plot."""
        newest = self.latest_t()
        if newest is None:
            return Readings.empty()
        return self.window(newest - seconds, float(np.nextafter(newest, np.inf)))

    def wait_until(self, t: float, timeout: float, cancel: threading.Event | None = None) -> bool:
        """Block until a reading with ``t_mono >= t`` arrived; False after ``timeout`` real seconds.

        Raises ``RigInterrupted`` as soon as ``cancel`` is set (checked every 20 ms).
        """
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                if self._batches and float(self._batches[-1].t_mono[-1]) >= t:
                    return True
                if cancel is not None and cancel.is_set():
                    raise RigInterrupted("recording cut short")
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.02))

    def record(self, duration_s: float, timeout: float, cancel: threading.Event | None = None,
               not_before: float | None = None) -> Readings | None:
        """The window from the newest reading's time to ``duration_s`` later.

        ``not_before`` (a time on the same clock, e.g. when the gripper said it
        had closed) moves the start later when the stream lags behind it; a
        value more than 1 s away from the stream's time is taken to be another
        clock and ignored. Returns ``None`` if no reading arrives for
        ``timeout`` real seconds (the skin daemon is not streaming).
        """
        t0 = self.latest_t()
        if t0 is None:
            if not self.wait_until(float("-inf"), timeout, cancel):
                return None
            t0 = self.latest_t()
        t0 = float(np.nextafter(t0, np.inf))  # "from now": readings after the newest one
        if not_before is not None and abs(not_before - t0) < 1.0:
            t0 = max(t0, float(not_before))
        t1 = t0 + duration_s
        if not self.wait_until(t1, timeout + duration_s, cancel):
            return None
        out = self.window(t0, t1)
        if len(out) > 1:
            # gaps inside the window, from the skin's nominal period
            dt = np.diff(out.t_mono)
            period = float(np.median(dt))
            if period > 0:
                out.gaps = int(np.sum(np.maximum(np.round(dt / period) - 1, 0)))
        return out
