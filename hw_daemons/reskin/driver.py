"""The ReSkin serial driver: read what's waiting, decode in bulk, survive unplugs.

Use a stable path for a real board, e.g.
``/dev/serial/by-id/usb-Adafruit_QT_Py_M0-if00``: after a replug the kernel
may name the board ``/dev/ttyACM1`` instead of ``ACM0``, but the by-id link
follows it.  Any pyserial URL works too (``loop://``, ``socket://host:port``,
a pty path), which is how the tests drive it.

Timestamps: the firmware sends none, so a reading's host time is the time its
bytes arrived.  When one read returns several frames, they all arrived
together; the driver spreads them back from the arrival time at the nominal
frame period (``frame_period``, 1/400 s) -- the last frame of the batch gets
the arrival time -- never earlier than the previous batch's last timestamp,
so timestamps strictly increase.

Reading: a real port (a device path) is read straight from its file
descriptor -- ``poll`` with the timeout for the first byte, then one
``os.read`` of everything waiting -- two system calls a frame.  pyserial's
own ``read`` costs three times as much (a ``select`` per call, the size
asked with an ``ioctl`` before and after), which at 400 frames/s was most of
the daemon's CPU.  pyserial still opens and configures the port, and reads
its URLs (``loop://``, ``socket://``), which have no such descriptor.
"""

from __future__ import annotations

import os
import select
import time
from dataclasses import dataclass

try:
    from termios import error as _TermiosError
except ImportError:  # not POSIX
    _TermiosError = OSError

import numpy as np
import serial

from .framing import Decoded, make_decoder

__all__ = ["ReskinSerial", "ReadingBatch", "PortUnavailable"]


#: what a vanished device raises through pyserial (termios.error is no OSError)
GONE_ERRORS = (serial.SerialException, OSError, _TermiosError)

#: batches of up to this many frames get their timestamps in plain Python (``ReskinSerial._spread``)
_FEW = 8

#: bytes taken per read: more than a tty ever holds (4 KiB), so one read empties it
READ_BYTES = 65536


class PortUnavailable(OSError):
    """The serial port could not be opened; the message names the port and why."""


@dataclass
class ReadingBatch:
    """Readings from one :meth:`ReskinSerial.read`.

    Attributes
    ----------
    readings : (n, 20) float32
        Binary order (T0, Bx0, By0, Bz0, ..., Bz4).
    t_mono, t_wall : (n,) float64
        Host arrival times (``time.monotonic()`` / ``time.time()``), spread
        back at the frame period within a batch.
    decoded : Decoded or None
        The decoder's counts for these bytes (None when nothing was read).
    """

    readings: np.ndarray
    t_mono: np.ndarray
    t_wall: np.ndarray
    decoded: Decoded | None = None

    def __len__(self) -> int:
        return len(self.readings)


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


#: what a read returns when nothing arrived (a timeout, a reconnect wait): one shared, read-only batch
_EMPTY = ReadingBatch(_frozen(np.empty((0, 20), np.float32)), _frozen(np.empty(0)), _frozen(np.empty(0)))


def _empty_batch() -> ReadingBatch:
    return _EMPTY


class ReskinSerial:
    """A ReSkin board on a serial port (or any pyserial URL).

    Parameters
    ----------
    port : str
        Device path (prefer ``/dev/serial/by-id/...``) or pyserial URL.
    fmt : {"binary", "ascii"}
        The firmware's frame format.
    baudrate : int
        Passed to pyserial; over native USB it has no effect on the rate.
    timeout : float
        Longest a :meth:`read` blocks waiting for the first byte (s).  Keep it
        short: the daemon polls in a loop and must stay responsive.
    frame_period : float
        Nominal seconds between frames, for spreading a batch's timestamps.
    max_backoff : float
        Cap of the exponential reconnect backoff (s).

    Attributes
    ----------
    state : str
        ``"closed"``, ``"running"`` or ``"device_gone"`` (unplugged; the
        driver keeps trying to reopen the same path).
    """

    MIN_BACKOFF_S = 0.05

    def __init__(self, port: str, fmt: str = "binary", baudrate: int = 115200, timeout: float = 0.005,
                 frame_period: float = 1.0 / 400.0, max_backoff: float = 2.0):
        self.port, self.fmt, self.baudrate = port, fmt, baudrate
        self.timeout, self.frame_period, self.max_backoff = timeout, frame_period, max_backoff
        self.decoder = make_decoder(fmt)
        self.state = "closed"
        self.last_error: str | None = None
        self.disconnects = 0
        self.reconnects = 0
        self.bytes_read = 0
        self._ser = None
        self._fd: int | None = None       # the port's descriptor, read directly (None: through pyserial)
        self._poll: select.poll | None = None
        self._backoff = self.MIN_BACKOFF_S
        self._next_try = 0.0
        self._last_t = -np.inf

    # -- connection --------------------------------------------------------

    def open(self) -> None:
        """Open the port.  Raises :class:`PortUnavailable` naming it and why."""
        try:
            self._ser = serial.serial_for_url(self.port, baudrate=self.baudrate, timeout=self.timeout)
        except (*GONE_ERRORS, ValueError) as exc:
            self._ser = None
            raise PortUnavailable(f"reskin: cannot open serial port {self.port}: {exc}") from None
        if type(self._ser) is serial.Serial and hasattr(select, "poll"):  # a device path on POSIX
            self._fd = self._ser.fileno()
            os.set_blocking(self._fd, False)  # pyserial opens it so; reads below rely on it
            self._poll = select.poll()
            self._poll.register(self._fd, select.POLLIN)
            self._poll_ms = max(0, round(self.timeout * 1000))
        self.state = "running"
        self._backoff = self.MIN_BACKOFF_S

    def close(self) -> None:
        """Close the port (idempotent); held-back partial bytes are dropped."""
        self._release()
        self.state = "closed"

    def _release(self) -> None:
        """Let go of the serial port; a port already gone may fail to close, which is fine."""
        self._fd = self._poll = None
        if self._ser is not None:
            try:
                self._ser.close()
            except GONE_ERRORS:
                pass
            self._ser = None

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def is_connected(self) -> bool:
        return self.state == "running"

    def _gone(self, exc: BaseException) -> None:
        # unplugged (or the pty/socket closed): drop the port, retry later
        self._release()
        self.state = "device_gone"
        self.disconnects += 1
        self.last_error = f"reskin: {self.port} gone: {exc.__class__.__name__}: {exc}"
        self._backoff = self.MIN_BACKOFF_S
        self._next_try = time.monotonic() + self._backoff

    def _try_reconnect(self) -> bool:
        now = time.monotonic()
        if now < self._next_try:
            return False
        self._next_try = now + self._backoff
        self._backoff = min(self._backoff * 2.0, self.max_backoff)
        if "://" not in self.port and not os.path.exists(self.port):
            return False
        try:
            self.open()
        except PortUnavailable as exc:
            self.last_error = str(exc)
            return False
        # the new connection starts mid-stream: forget the old partial frame
        self.decoder.reset()
        self.reconnects += 1
        return True

    # -- reading -----------------------------------------------------------

    def read(self) -> ReadingBatch:
        """Read the bytes waiting (blocking at most ``timeout`` for the first) and decode them.

        Never raises for a vanished device: the state becomes
        ``"device_gone"`` and later calls try to reopen the port (backoff
        doubling from 50 ms to ``max_backoff``).  Returns an empty batch when
        nothing arrived.
        """
        got = self.read_frame()
        if type(got) is not tuple:
            return got
        values, t_mono, t_wall = got
        decoded = Decoded(np.array([values], np.float32), frames=1, values=[values],
                          health={"stuck": self.decoder.stuck, "locked": True})
        return ReadingBatch(decoded.readings, np.array([t_mono]), np.array([t_wall]), decoded)

    def read_frame(self) -> tuple[tuple, float, float] | ReadingBatch:
        """:meth:`read` for the daemon at 400 Hz: the usual read, one whole clean frame, comes
        back as ``(values, t_mono, t_wall)`` (its 20 values as floats, binary order, and its
        arrival times) with no array made; any other read as :meth:`read`'s batch."""
        if self._ser is None:
            if self.state == "closed":
                raise RuntimeError("ReskinSerial.read() before open()")
            if not self._try_reconnect():
                time.sleep(min(self.timeout, max(0.0, self._next_try - time.monotonic())))
                return _empty_batch()
        try:
            data = self._read_fd() if self._fd is not None else self._read_pyserial()
        except GONE_ERRORS as exc:
            self._gone(exc)
            return _empty_batch()
        if not data:
            return _empty_batch()
        t_arrival, wall_arrival = time.monotonic(), time.time()
        self.bytes_read += len(data)
        values = self.decoder.feed_frame(data)
        if values is not None:   # a single frame is at its arrival (_spread)
            self._last_t = t_arrival
            return values, t_arrival, wall_arrival
        decoded = self.decoder.feed(data)
        n = decoded.frames
        if n == 0:
            return ReadingBatch(decoded.readings, _EMPTY.t_mono, _EMPTY.t_wall, decoded)
        if n == 1:
            self._last_t = t_arrival
            return ReadingBatch(decoded.readings, np.array([t_arrival]), np.array([wall_arrival]), decoded)
        t = self._spread(t_arrival, n)
        self._last_t = t_arrival
        if n <= _FEW:
            shift = wall_arrival - t_arrival
            return ReadingBatch(decoded.readings, np.array(t), np.array([x + shift for x in t]), decoded)
        return ReadingBatch(decoded.readings, t, t + (wall_arrival - t_arrival), decoded)

    def _spread(self, t_arrival: float, n: int):
        """The times of ``n`` frames that arrived together: back from the arrival at the
        frame period, never at or before the previous batch's last (then evenly
        between the two).  A list of floats for a few frames (the usual read at
        400 Hz: one or two), where numpy's calls would cost more than the work;
        the same numbers as the array rule below."""
        last, period = self._last_t, self.frame_period
        if n <= _FEW:
            t = [t_arrival - period * k for k in range(n - 1, -1, -1)]
            if last != -np.inf and n > 1:  # (a single frame is always at its arrival)
                lo = min(last, t_arrival)
                step = (t_arrival - lo) / n
                even = [lo + step * k for k in range(1, n)] + [t_arrival]   # np.linspace(lo, t_arrival, n + 1)[1:]
                t = [max(a, b) for a, b in zip(t, even)]
            return t
        t = t_arrival - period * np.arange(n - 1, -1, -1, dtype=np.float64)
        if np.isfinite(last):
            t = np.maximum(t, np.linspace(min(last, t_arrival), t_arrival, n + 1)[1:])
        return t

    def _read_fd(self) -> bytes:
        """Everything waiting on the port's descriptor, after at most ``timeout`` for the first byte."""
        if not self._poll.poll(self._poll_ms):
            return b""
        try:
            data = os.read(self._fd, READ_BYTES)
        except BlockingIOError:  # woken, but another reader was first: nothing for us
            return b""
        if not data:  # as pyserial: ready with nothing to read is a device that went away
            raise serial.SerialException("device reports readiness to read but returned no data "
                                         "(device disconnected or multiple access on port?)")
        return data

    def _read_pyserial(self) -> bytes:
        data = self._ser.read(max(1, self._ser.in_waiting))
        if data:
            waiting = self._ser.in_waiting
            if waiting:
                data += self._ser.read(waiting)
        return data

    def write(self, data: bytes) -> None:
        """Send bytes to the board (the burst firmware needs none; for tests and tools)."""
        if self._ser is None:
            raise PortUnavailable(f"reskin: {self.port} is not open")
        self._ser.write(data)
