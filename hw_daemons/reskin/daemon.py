"""The ReSkin daemon: every reading on the ``reskin`` stream, tare on request.

Backends (``[daemons.reskin] backend``):

* ``"serial"`` -- :class:`~hw_daemons.reskin.driver.ReskinSerial` on
  ``port`` with firmware ``format`` (``"binary"`` | ``"ascii"``); timestamps
  are host arrival times on the monotonic clock;
* ``"sim"`` -- :class:`~hw_daemons.reskin.sim.SimulatedSkin` on the
  simulated world's clock, its contact given by ``world.tactile_delta()``.

Stream ``reskin`` (docs/architecture.md, "The ReSkin reading"): arrays ``b``
(n, 15) float32, ``temp`` (n, 5) float32, ``t_mono`` / ``t_wall`` (n,)
float64; fields ``n``, ``first_index`` (index of the batch's first reading
since the daemon started, counting readings read while streaming was
stopped) and ``health`` (``stuck``, ``locked``, and this batch's
``invalid_frames`` / ``dropped_bytes``).

Heartbeat counters: ``frames`` = valid readings, ``drops`` = invalid frames
+ dropped byte runs (each a frame or more lost), ``parse_errors`` = framing
breaks / malformed lines; ``health`` has the details.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from .. import protocol as P
from ..daemon import CommandError, Daemon, DeviceError, RealClock, command
from .driver import PortUnavailable, ReskinSerial
from .framing import b_channels
from .sim import SimulatedSkin
from .wire import FEW, batch_arrays, one_reading_fields, packed_batch, packed_one

__all__ = ["ReskinDaemon", "build"]

TARE_TOPIC = "reskin.tare"
MAX_TARE_READINGS = 100_000


class _Tare:
    """Collects the next n readings' B channels and hands back their mean."""

    def __init__(self, n: int):
        self.n = n
        self.parts: list[np.ndarray] = []
        self.have = 0
        self.t_last = None
        self.done = threading.Event()

    def add(self, b: np.ndarray, t_mono: np.ndarray) -> None:
        take = min(self.n - self.have, len(b))
        if take <= 0:
            return
        self.parts.append(b[:take])
        self.have += take
        self.t_last = float(t_mono[take - 1])
        if self.have >= self.n:
            self.done.set()

    def baseline(self) -> np.ndarray:
        return np.concatenate(self.parts).astype(np.float64).mean(axis=0)


class ReskinDaemon(Daemon):
    """Publishes a ReSkin board's readings; see the module docstring.

    Parameters
    ----------
    source : ReskinSerial or SimulatedSkin
        The backend.
    pub_endpoint, cmd_endpoint : str
        ZeroMQ endpoints to bind.
    clock : object with ``now()``/``sleep()``, optional
        The daemon's clock: the world's for a simulated skin, else monotonic.
    name : str
        Daemon name (heartbeat topic ``hb.<name>``).
    """

    topic = "reskin"

    def __init__(self, source, pub_endpoint: str, cmd_endpoint: str, clock=None, name: str = "reskin"):
        if isinstance(source, SimulatedSkin):
            clock = clock or source.clock
            device = f"simulated ReSkin (board {source.board}, seed {source.seed})"
            self.poll_idle_s = 0.002  # a sim frame is due every 2.5 ms
        elif isinstance(source, ReskinSerial):
            clock = clock or RealClock()
            device = f"{source.port} ({source.fmt})"
        else:
            raise TypeError(f"ReskinDaemon source must be ReskinSerial or SimulatedSkin, got {type(source).__name__}")
        super().__init__(name, pub_endpoint, cmd_endpoint, clock=clock, device=device)
        self.source = source
        self._serial = isinstance(source, ReskinSerial)
        self.streaming = threading.Event()
        self.streaming.set()
        self.index = 0  # readings read since start
        self.baseline: np.ndarray | None = None
        self._tare: _Tare | None = None
        self._tare_lock = threading.Lock()
        self._last_decoded = None
        self._last_log, self._unlogged = 0.0, 0
        self.health = {"stuck": False, "locked": False, "invalid_frames": 0, "dropped_runs": 0,
                       "dropped_bytes": 0, "zeros": 0, "nonfinite": 0, "temp_range": 0,
                       "disconnects": 0, "reconnects": 0}

    # -- device ------------------------------------------------------------

    def open(self) -> None:
        if isinstance(self.source, ReskinSerial):
            try:
                self.source.open()
            except PortUnavailable as exc:
                raise DeviceError(str(exc)) from None
        else:
            self.source.skip_to_now()

    def close(self) -> None:
        if isinstance(self.source, ReskinSerial):
            self.source.close()

    def poll(self) -> bool:
        values = None
        if self._serial:
            got = self.source.read_frame()
            if type(got) is tuple:   # the usual read at 400 Hz: one clean frame
                return self._one_reading(*got)
            readings, t_mono, t_wall = self._from_batch(got)
            worked = True  # read() already waited up to its timeout
            if self._last_decoded is not None:
                values = self._last_decoded.values
        else:
            readings, t_mono, t_wall = self._read_sim()
            worked = len(readings) > 0
        n = len(readings)
        if n == 0:
            return worked
        first = self.index
        self.index += n
        if self._tare is not None:   # set and cleared under the lock by cmd_tare: checked again under it
            with self._tare_lock:
                if self._tare is not None:
                    self._tare.add(b_channels(readings), t_mono)
        if self.streaming.is_set():
            batch_health = {"stuck": self.health["stuck"], "locked": self.health["locked"]}
            if self._last_decoded is not None:  # serial: this batch's counts
                batch_health["invalid_frames"] = self._last_decoded.invalid_frames
                batch_health["dropped_bytes"] = self._last_decoded.dropped_bytes
            # the sources give float32 readings and float64 times, as the stream; a few frames'
            # checked values go straight into the message's bytes (reskin.wire)
            if values is not None and n <= FEW:
                t, t_w = t_mono.tolist(), t_wall.tolist()
                arrays = packed_batch(values, t, t_w)
            else:
                t, t_w, arrays = t_mono, t_wall, batch_arrays(readings, t_mono, t_wall)
            self.publish(arrays, {"n": n, "first_index": first, "health": batch_health},
                         t_mono=float(t[-1]), t_wall=float(t_w[-1]))
        return True

    def _one_reading(self, values: tuple, t_mono: float, t_wall: float) -> bool:
        """:meth:`poll`'s work for one clean frame (its 20 values as floats): the same
        counts, tare and message as a batch of one, with no array made and the message's
        fields and data packed straight from the values (``reskin.wire``)."""
        self.counters["frames"] += 1
        h = self.health
        h["stuck"] = stuck = self.source.decoder.stuck
        h["locked"] = True
        if self.state == "device_gone":   # back (the driver reopened the port)
            self._follow_device()
        first = self.index
        self.index = first + 1
        if self._tare is not None:   # set and cleared under the lock by cmd_tare: checked again under it
            with self._tare_lock:
                if self._tare is not None:
                    self._tare.add(b_channels(np.array([values], np.float32)), (t_mono,))
        if self.streaming.is_set():   # (straight to the publisher: the times are given)
            self.pub.publish(self.topic, packed_one(values, t_mono, t_wall), one_reading_fields(first, stuck),
                             t_mono, t_wall)
        return True

    def _from_batch(self, batch):
        self._count(batch.decoded)
        self._follow_device()
        return batch.readings, batch.t_mono, batch.t_wall

    def _read_sim(self):
        sim = self.source.read()
        self.counters["frames"] += len(sim)
        self.health["locked"] = True
        # wall time of a reading: now, minus how long ago (in clock seconds) it was due
        return sim.readings, sim.t, time.time() + (sim.t - self.clock.now())

    def _count(self, decoded) -> None:
        self._last_decoded = decoded
        if decoded is None:
            return
        c, h = self.counters, self.health
        c["frames"] += decoded.frames
        h["stuck"] = bool(decoded.health.get("stuck", False))
        h["locked"] = bool(decoded.health.get("locked", False))
        if len(decoded.health) == 2 and not (decoded.invalid_frames or decoded.dropped_runs or decoded.dropped_bytes
                                             or decoded.parse_errors or decoded.problems):
            return  # a clean batch (the usual one) has nothing more to count
        c["drops"] += decoded.invalid_frames + decoded.dropped_runs
        c["parse_errors"] += decoded.parse_errors
        for key in ("invalid_frames", "dropped_runs", "dropped_bytes"):
            h[key] += getattr(decoded, key)
        for key in ("zeros", "nonfinite", "temp_range"):
            h[key] += decoded.health.get(key, 0)
        if decoded.problems:
            self._report(decoded.problems)

    def _report(self, problems: list[str]) -> None:
        # a garbled stream can produce problems at 400 Hz: the heartbeat
        # always shows the latest, the log gets at most one line a second
        self.last_error = f"reskin {self.source.port}: {problems[-1]}"
        self._unlogged += len(problems)
        now = time.monotonic()
        if now - self._last_log >= 1.0:
            more = f" (+{self._unlogged - 1} more since the last report)" if self._unlogged > 1 else ""
            self.log.warning("%s%s", self.last_error, more)
            self._last_log, self._unlogged = now, 0

    def _follow_device(self) -> None:
        # mirror the driver's connection state into the heartbeat
        src = self.source
        if src.state == "running" and self.state != "device_gone":
            return  # connected as before: the counts below change only with the state
        self.health["disconnects"], self.health["reconnects"] = src.disconnects, src.reconnects
        if src.state == "device_gone":
            if self.state != "device_gone":
                self.error(src.last_error or f"reskin: {src.port} gone")
            self.state = "device_gone"
        elif src.state == "running" and self.state == "device_gone":
            self.state = "running"
            self.log.info("reskin: %s back", src.port)

    def status(self) -> dict:
        return {
            "streaming": self.streaming.is_set(),
            "backend": "sim" if isinstance(self.source, SimulatedSkin) else "serial",
            "index": self.index,
            "baseline": None if self.baseline is None else self.baseline.tolist(),
        }

    # -- commands ----------------------------------------------------------

    @command(immediate=True)
    def cmd_start(self) -> dict:
        """Publish readings (the default at start-up)."""
        self.streaming.set()
        return {"streaming": True, "index": self.index}

    @command(immediate=True)
    def cmd_stop(self) -> dict:
        """Stop publishing readings (the device is still read, so tare still works)."""
        self.streaming.clear()
        return {"streaming": False, "index": self.index}

    @command
    def cmd_tare(self, n: int = 400) -> dict:
        """Baseline = mean B of the next ``n`` readings; published on ``reskin.tare``.

        Returns ``{"baseline": [15 floats], "n", "t_mono"}`` (t_mono of the
        last reading used).  Waits up to ~n frame periods of the clock plus
        slack; fails with ``device_error`` if the readings don't come.
        """
        if not 1 <= n <= MAX_TARE_READINGS:
            raise CommandError(P.BAD_ARGUMENT, f"tare: argument 'n' = {n} should be 1..{MAX_TARE_READINGS}")
        tare = _Tare(n)
        with self._tare_lock:
            self._tare = tare
        # wall-clock budget: the readings take n/400 s of device time; a
        # simulated clock may run faster, never much slower
        budget = 2.0 + 2.5 * n / 400.0
        deadline = time.monotonic() + budget
        try:
            while not tare.done.wait(0.05):
                if self.stopping or time.monotonic() > deadline:
                    raise CommandError(
                        P.DEVICE_ERROR,
                        f"tare: got {tare.have} of {n} readings in {budget:.1f} s (device state {self.state})",
                    )
        finally:
            with self._tare_lock:
                self._tare = None
        baseline = tare.baseline()
        self.baseline = baseline
        self.publish({"baseline": baseline.astype(np.float32)}, {"n": n}, t_mono=tare.t_last,
                     topic=TARE_TOPIC)
        return {"baseline": baseline.tolist(), "n": n, "t_mono": tare.t_last}


def build(config, world=None) -> ReskinDaemon:
    """The ReSkin daemon as ``[daemons.reskin]`` configures it.

    ``backend = "sim"`` uses the shared simulated ``world`` (its clock and
    ``tactile_delta``) when given, copying real board ``board`` (1-3);
    ``"serial"`` opens ``port`` in ``format``.
    """
    sect = config.daemon("reskin")
    pub, cmd = config.bind_endpoint("reskin", "pub"), config.bind_endpoint("reskin", "cmd")
    if sect.backend == "sim":
        skin = SimulatedSkin(seed=config.sim.seed, board=sect.board,
                             contact=getattr(world, "tactile_delta", None), clock=getattr(world, "clock", None))
        return ReskinDaemon(skin, pub, cmd)
    if sect.backend == "serial":
        return ReskinDaemon(ReskinSerial(sect.port, fmt=sect.format), pub, cmd)
    raise ValueError(f"daemons.reskin.backend = {sect.backend!r}: use 'sim' or 'serial'")
