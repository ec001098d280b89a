"""Ring buffers of what the daemons stream, cut into windows by timestamp.

``Recorder`` keeps the last ~30 s of ReSkin readings; ``FrameRecorder`` the
last ~2 s of camera frames (bounded: a frame is 0.9 MB) and hands each frame
to whoever watches as it arrives (the image window decision classifies while
the window is open). Each runs a background thread receiving from its own
``hw_daemons.streams.Subscriber`` (the ReSkin's also takes the daemons'
heartbeats). Windows are cut by the messages' own ``t_mono`` (the daemon's
clock, which may be simulated and run fast), never by this process's clock.
A message that cannot be used is counted (``malformed``, ``last_error``) and
the thread goes on; batches known missing are counted (``missed``).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

from station.rig import Frames, Readings, RigInterrupted


@dataclass
class _Batch:
    b: np.ndarray
    temp: np.ndarray
    t_mono: np.ndarray
    t_wall: np.ndarray
    first_index: int | None


class _StreamBuffer:
    """What both recorders share: the receiving thread, the batches by ``t_mono``, the counts."""

    thread_name = "recorder"

    def __init__(self, keep_s: float, subscriber=None, liveness=None, topic: str = ""):
        self.keep_s = float(keep_s)
        self.subscriber = subscriber
        self.liveness = liveness
        self.topic = topic
        self._batches: deque = deque()
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.received = 0
        self.missed = 0
        self.malformed = 0
        self.last_error: str | None = None
        self._next_index: int | None = None
        self.last_receipt: float | None = None   # this process's monotonic clock, for staleness

    def _count_gap(self, first_index: int | None, n: int) -> None:
        """Count what a batch's ``first_index`` says went missing before it (under ``_cond``)."""
        if first_index is not None and self._next_index is not None and first_index > self._next_index:
            self.missed += first_index - self._next_index
        if first_index is not None:
            self._next_index = first_index + n

    def _reject(self, message: str) -> None:
        self.malformed += 1
        self.last_error = message

    def _first_index(self, msg) -> tuple[bool, int | None]:
        """The message's ``first_index`` field: (usable, value)."""
        first = (msg.fields or {}).get("first_index")
        if first is not None and (not isinstance(first, int) or isinstance(first, bool)):
            self._reject(f"{msg.topic} seq {msg.seq} from {msg.src}: first_index {first!r:.40} is not an int")
            return False, None
        return True, first

    #: The arrays every message of the stream carries (its data, then ``t_mono``).
    required: tuple[str, ...] = ()

    def feed_message(self, msg) -> None:
        """Add one ``StreamMessage``: a batch of the stream (``_feed_arrays``), a heartbeat
        (to the liveness), anything else ignored; a batch lacking an array is counted."""
        if msg.topic.startswith("hb."):
            if self.liveness is not None:
                self.liveness.observe(msg)
            return
        if msg.topic != self.topic:
            return
        a = msg.arrays
        if any(name not in a for name in self.required):
            self._reject(f"{msg.topic} seq {msg.seq} from {msg.src}: missing arrays {'/'.join(self.required)}")
            return
        ok, first = self._first_index(msg)
        if ok:
            self._feed_arrays(a, first)

    def _feed_arrays(self, arrays: dict, first_index: int | None) -> None:
        raise NotImplementedError

    # ------------------------------------------------------------ thread

    def start(self):
        """Start receiving from the subscriber in a daemon thread."""
        if self.subscriber is None:
            raise ValueError(f"{type(self).__name__}.start needs a subscriber")
        self._thread = threading.Thread(target=self._run, name=self.thread_name, daemon=True)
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
                    self._reject(f"{msg.topic} seq {msg.seq} from {msg.src}: "
                                 f"{exc.__class__.__name__}: {str(exc)[:200]}")

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self.subscriber is not None:
            self.subscriber.close()

    # ------------------------------------------------------------ time

    def latest_t(self) -> float | None:
        """``t_mono`` of the newest item, or ``None`` before any."""
        with self._cond:
            return float(self._batches[-1].t_mono[-1]) if self._batches else None

    def _drop_old(self) -> None:
        """Forget batches older than ``keep_s`` before the newest (under ``_cond``)."""
        newest = float(self._batches[-1].t_mono[-1])
        while self._batches and float(self._batches[0].t_mono[-1]) < newest - self.keep_s:
            self._forget(self._batches.popleft())

    def _forget(self, batch) -> None:
        """A batch left the buffer (under ``_cond``)."""

    def _cut(self, t0: float, t1: float, fields: tuple[str, ...]) -> list[list[np.ndarray]]:
        """Each field's arrays with ``t0 <= t_mono < t1`` still in the buffer, oldest first
        (under ``_cond``). Windows are recent: walk back from the newest and stop early; only
        the batches at the edges are cut."""
        parts: list[list[np.ndarray]] = [[] for _ in fields]
        for batch in reversed(self._batches):
            tm = batch.t_mono
            if tm[-1] < t0:
                break
            if tm[0] >= t1:
                continue
            arrays = [getattr(batch, f) for f in fields]
            if not (tm[0] >= t0 and tm[-1] < t1):
                m = (tm >= t0) & (tm < t1)
                arrays = [a[m] for a in arrays]
            for into, a in zip(parts, arrays):
                into.append(a)
        return [p[::-1] for p in parts]

    def wait_until(self, t: float, timeout: float, cancel: threading.Event | None = None) -> bool:
        """Block until an item with ``t_mono >= t`` arrived; False after ``timeout`` real seconds.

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


class Recorder(_StreamBuffer):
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

    thread_name = "reskin-recorder"

    def __init__(self, keep_s: float = 30.0, subscriber=None, liveness=None, topic: str = "reskin"):
        super().__init__(keep_s, subscriber, liveness, topic)

    # ------------------------------------------------------------ input

    def feed(self, b, temp, t_mono, t_wall, first_index: int | None = None) -> None:
        """Add one batch of readings (arrays as in the ``reskin`` stream)."""
        b = np.asarray(b, np.float32)
        t_mono = np.asarray(t_mono, np.float64)
        n = t_mono.shape[0] if t_mono.ndim == 1 else -1
        temp = np.zeros((max(n, 0), 5), np.float32) if temp is None else np.asarray(temp, np.float32)
        t_wall = np.full(max(n, 0), np.nan) if t_wall is None else np.asarray(t_wall, np.float64)
        if n < 0 or b.shape != (n, 15) or temp.shape != (n, 5) or t_wall.shape != (n,):
            self._reject(f"reskin batch with shapes b {b.shape}, temp {temp.shape}, "
                         f"t_mono {t_mono.shape}, t_wall {t_wall.shape} rejected")
            return
        if n == 0:
            return
        with self._cond:
            self._count_gap(first_index, n)
            self._batches.append(_Batch(b, temp, t_mono, t_wall, first_index))
            self.received += n
            self.last_receipt = time.monotonic()
            self._drop_old()
            self._cond.notify_all()

    required = ("b", "t_mono")

    def _feed_arrays(self, a: dict, first_index: int | None) -> None:
        self.feed(a["b"], a.get("temp"), a["t_mono"], a.get("t_wall"), first_index)

    # ------------------------------------------------------------ windows

    def window(self, t0: float, t1: float) -> Readings:
        """Readings with ``t0 <= t_mono < t1`` still in the buffer."""
        with self._cond:
            fields = self._cut(t0, t1, ("b", "temp", "t_mono", "t_wall"))
        if not fields[0]:
            out = Readings.empty()
        else:   # a 4 s plot window is ~1,600 one-reading batches: one concatenate per field
            out = Readings(*(np.concatenate(f) for f in fields))
        out.t_start, out.t_end = t0, t1
        return out

    def tail(self, seconds: float) -> Readings:
        """The last ``seconds`` of readings (by ``t_mono``), e.g. for a live plot."""
        newest = self.latest_t()
        if newest is None:
            return Readings.empty()
        return self.window(newest - seconds, float(np.nextafter(newest, np.inf)))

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


@dataclass
class _FrameBatch:
    frames: np.ndarray
    t_mono: np.ndarray
    first_index: int | None


class FrameRecorder(_StreamBuffer):
    """The last camera frames from the ``camera`` stream, bounded, cut into windows by timestamp.

    Parameters
    ----------
    keep_s : float
        Seconds of frames (by ``t_mono``) to keep; a window is cut right after it closed.
    max_frames : int
        Never more frames than this (memory: a 640 x 480 frame is 0.9 MB).
    subscriber : hw_daemons.streams.Subscriber, optional
        The camera daemon's stream; ``start()`` runs a thread receiving from it.

    Attributes
    ----------
    received, missed, malformed, last_error
        As :class:`Recorder`'s, counted in frames (``missed``: gaps in ``first_index``, the
        frames the camera daemon dropped, and those forgotten to keep ``max_frames``).

    ``watch(callback)`` hands every frame to ``callback(frames, t_mono)`` as it arrives, on
    the recorder's thread (the image window decision classifies them while the window is open).
    """

    thread_name = "camera-recorder"

    def __init__(self, keep_s: float = 2.0, max_frames: int = 240, subscriber=None, topic: str = "camera"):
        super().__init__(keep_s, subscriber, None, topic)
        self.max_frames = int(max_frames)
        self._n = 0
        self._watchers: list[Callable[[np.ndarray, np.ndarray], None]] = []
        self.watcher_errors = 0

    def feed(self, frames, t_mono, first_index: int | None = None) -> None:
        """Add one batch of frames ((n, h, w, 3) uint8 and their (n,) times)."""
        frames = np.asarray(frames)
        t_mono = np.asarray(t_mono, np.float64)
        n = t_mono.shape[0] if t_mono.ndim == 1 else -1
        if n < 0 or frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[0] != n or frames.shape[3] != 3:
            self._reject(f"camera batch with frames {frames.shape} {frames.dtype}, t_mono {t_mono.shape} rejected")
            return
        if n == 0:
            return
        with self._cond:
            if self._batches and self._batches[-1].frames.shape[1:] != frames.shape[1:]:
                self._batches.clear()      # the camera changed its size: older windows are gone
                self._n = 0
            self._count_gap(first_index, n)
            self._batches.append(_FrameBatch(frames, t_mono, first_index))
            self._n += n
            self.received += n
            self.last_receipt = time.monotonic()
            self._drop_old()
            while self._n > self.max_frames and len(self._batches) > 1:
                self._forget(self._batches.popleft())
            watchers = list(self._watchers)
            self._cond.notify_all()
        for callback in watchers:
            try:
                callback(frames, t_mono)
            except Exception:   # a broken watcher must not stop the recording
                self.watcher_errors += 1

    def _forget(self, batch) -> None:
        self._n -= len(batch.t_mono)

    def held(self) -> tuple[int, int]:
        """Frames in the buffer now and their bytes (what the camera costs this process)."""
        with self._cond:
            return self._n, sum(b.frames.nbytes for b in self._batches)

    required = ("frame", "t_mono")

    def _feed_arrays(self, a: dict, first_index: int | None) -> None:
        frames = a["frame"]
        self.feed(frames[None] if getattr(frames, "ndim", 0) == 3 else frames, a["t_mono"], first_index)

    def watch(self, callback: Callable[[np.ndarray, np.ndarray], None]) -> Callable[[], None]:
        """Call ``callback(frames, t_mono)`` for every batch from now on; returns the stop function."""
        with self._cond:
            self._watchers.append(callback)

        def stop() -> None:
            with self._cond:
                if callback in self._watchers:
                    self._watchers.remove(callback)
        return stop

    def window(self, t0: float, t1: float) -> Frames:
        """Frames with ``t0 <= t_mono < t1`` still in the buffer."""
        with self._cond:
            frames, times = self._cut(t0, t1, ("frames", "t_mono"))
        if not frames:
            return Frames.empty()
        return Frames(np.concatenate(frames), np.concatenate(times))

    def frames(self, t0: float, t1: float, timeout: float, cancel: threading.Event | None = None) -> Frames:
        """The window ``t0 <= t < t1``, once a frame at or after ``t1`` arrived (or ``timeout``
        real seconds passed: then what arrived, with the frames due but missing in ``missed``)."""
        arrived = self.wait_until(t1, timeout, cancel)
        out = self.window(t0, t1)
        if len(out) > 1:
            dt = np.diff(out.t_mono)
            period = float(np.median(dt))
            if period > 0:
                out.missed = int(np.sum(np.maximum(np.round(dt / period) - 1, 0)))
        if not arrived:
            out.missed = max(out.missed, 1)
        return out
