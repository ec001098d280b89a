"""The gripper daemon: open / close / move commands and the ``gripper`` stream.

Stream ``gripper`` (at least ``publish_hz`` in both the daemon's clock and
real time, and at once on every change) has no arrays; its fields are ``state`` ("open" | "closing" |
"closed" | "opening" | "error"), ``strokes`` (6 floats, m), ``fingertips``
(6 floats, cm), ``last_error`` (str or None).

A gripper that does not answer, answers garbage or vanishes gets the
``device_error`` reply naming the port and what came back; the daemon stays
up, and the next command reconnects a lost port first.
"""

from __future__ import annotations

import time

from ..daemon import CommandError, Daemon, DeviceError, command
from .. import protocol as P
from .driver import DeltaSerial, GripperError, GripperGone, GripperTimeout
from .protocol import DeltaProtocolError, encode_command
from .kinematics import DEFAULT_GEOMETRY, KinematicsError, close_fingertips, forward, inverse, open_fingertips

GRIPPER_STATES = ("open", "closing", "closed", "opening", "error")


class DeltaDaemon(Daemon):
    """The mini-Delta gripper as a daemon.

    Parameters
    ----------
    name, pub_endpoint, cmd_endpoint : str
        As for every daemon.
    backend : DeltaSerial or SimDelta
        Anything with ``connect``, ``disconnect``, ``is_connected``,
        ``send_strokes(strokes, pinch)``, ``description``.
    clock : optional
        The daemon's clock (the world's for the simulation).
    push_cm : float
        The fingertips' x in the open / pinch poses (the original's pf = 1.7).
    fingertip_z_cm : float
        The fingertips' height in those poses (3 cm).
    publish_hz : float
        Rate of the ``gripper`` stream when nothing changes.
    open_on_start : bool
        Open the fingers when the daemon starts, so its state is known.
    """

    topic = "gripper"

    def __init__(self, name: str, pub_endpoint: str, cmd_endpoint: str, backend, clock=None,
                 push_cm: float = 1.7, fingertip_z_cm: float = 3.0, publish_hz: float = 20.0,
                 open_on_start: bool = True, geometry=DEFAULT_GEOMETRY) -> None:
        super().__init__(name, pub_endpoint, cmd_endpoint, clock=clock, device=backend.description)
        self.backend = backend
        self.push_cm = push_cm
        self.fingertip_z_cm = fingertip_z_cm
        self.publish_period = 1.0 / publish_hz
        self.open_on_start = open_on_start
        self.geometry = geometry
        self.gripper_state = "opening"
        self.fingertips = open_fingertips(push_cm, fingertip_z_cm)
        self.strokes = inverse(self.fingertips, geometry)
        self.gripper_error: str | None = None
        self.timeouts = 0
        self._last_publish = None
        self._changed = True

    # -- device lifecycle
    def open(self) -> None:
        try:
            self.backend.connect()
        except GripperError as exc:
            raise DeviceError(str(exc)) from exc
        if self.open_on_start:
            try:
                self._move(open_fingertips(self.push_cm, self.fingertip_z_cm), pinch=False)
            except CommandError:
                pass  # recorded in gripper_error / last_error; the daemon still starts

    def close(self) -> None:
        self.backend.disconnect()

    def poll(self) -> bool:
        # Due after a period of the daemon's clock or of real time, whichever
        # comes first: a fast simulation keeps its rate in simulated time, a
        # manual clock that stands still still gets a live stream.
        now, real = self.clock.now(), time.monotonic()
        due = self._last_publish is None or (now - self._last_publish[0] >= self.publish_period
                                             or real - self._last_publish[1] >= self.publish_period)
        if not (due or self._changed):
            return False
        self._changed = False
        self._last_publish = (now, real)
        self.publish(fields=self.gripper_fields())
        self.counters["frames"] += 1
        return True

    def gripper_fields(self) -> dict:
        return {"state": self.gripper_state, "strokes": list(self.strokes),
                "fingertips": list(self.fingertips), "last_error": self.gripper_error}

    def status(self) -> dict:
        b = self.backend
        self.health = {"connected": b.is_connected, "acks": b.acks, "late_acks": b.late_acks,
                       "stray_acks": b.stray_acks, "resyncs": b.resyncs,
                       "garbage_bytes": b.garbage_bytes, "timeouts": self.timeouts}
        return {"gripper": self.gripper_fields(), "health": self.health}

    # -- the one way the fingers move
    def _set_state(self, state: str) -> None:
        self.gripper_state = state
        self._changed = True

    def _move(self, fingertips: list[float], pinch: bool) -> dict:
        try:
            strokes = inverse(fingertips, self.geometry)
            encode_command(strokes)          # the same checks the wire applies, before any state changes
        except (KinematicsError, DeltaProtocolError) as exc:
            raise CommandError(P.BAD_ARGUMENT, f"move: argument 'fingertips': {exc}") from exc
        self._set_state("closing" if pinch else "opening")
        try:
            if not self.backend.is_connected:
                self.backend.connect()
            self.backend.send_strokes(strokes, pinch=pinch)
        except GripperError as exc:
            self.timeouts += isinstance(exc, GripperTimeout)
            if isinstance(exc, GripperGone):
                self.state = "device_gone"      # the heartbeat shows the port is lost
            self.gripper_error = str(exc)
            self.error(f"gripper: {exc}")
            self._set_state("error")
            raise CommandError(P.DEVICE_ERROR, str(exc)) from exc
        if self.state == "device_gone":
            self.state = "running"
        self.strokes = strokes
        self.fingertips = forward(strokes, self.geometry)
        self.gripper_error = None
        self._set_state("closed" if pinch else "open")
        return {"state": self.gripper_state, "strokes": strokes, "fingertips": self.fingertips,
                "t_mono": self.clock.now()}

    # -- commands
    @command
    def cmd_open(self) -> dict:
        """Open the fingers (``[-pf, 0, z, pf, 0, z]``); returns when they are open."""
        return self._move(open_fingertips(self.push_cm, self.fingertip_z_cm), pinch=False)

    @command
    def cmd_close(self) -> dict:
        """Pinch (``[pf, 0, z, -pf, 0, z]``); returns when the firmware says the fingers arrived."""
        return self._move(close_fingertips(self.push_cm, self.fingertip_z_cm), pinch=True)

    @command
    def cmd_move(self, fingertips: list[float]) -> dict:
        """Move both fingertips to ``[x0, y0, z0, x1, y1, z1]`` (cm).

        Counts as a pinch when the first fingertip is past the second in x
        (as in the close pose), else as an opening.
        """
        if len(fingertips) != 6:
            raise CommandError(P.BAD_ARGUMENT,
                               f"move: argument 'fingertips' needs 6 numbers (cm), got {len(fingertips)}")
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in fingertips):
            raise CommandError(P.BAD_ARGUMENT, "move: argument 'fingertips' needs 6 numbers (cm)")
        tips = [float(v) for v in fingertips]    # NaN / inf: refused by the kinematics, naming the finger
        return self._move(tips, pinch=tips[0] > tips[3])


def build(config, world=None) -> DeltaDaemon:
    """The gripper daemon from ``[daemons.delta]``: the serial driver or the simulation."""
    sect = config.daemon("delta")
    clock = None
    if sect.backend == "sim":
        from .sim import SimDelta

        backend = SimDelta(world=world, actuator_speed_m_s=sect.sim_actuator_speed_m_s,
                           settle_s=sect.sim_settle_s)
        clock = backend.clock
    elif sect.backend == "serial":
        backend = DeltaSerial(sect.port, baudrate=sect.baudrate, ack_timeout_s=sect.ack_timeout_s,
                              reset_wait_s=sect.reset_wait_s, expect_ack=sect.expect_ack,
                              no_ack_wait_s=sect.no_ack_wait_s)
    else:
        raise ValueError(f"daemons.delta.backend = {sect.backend!r}: use 'serial' or 'sim'")
    return DeltaDaemon("delta", config.bind_endpoint("delta", "pub"), config.bind_endpoint("delta", "cmd"),
                       backend, clock=clock, push_cm=sect.push_cm, fingertip_z_cm=sect.fingertip_z_cm,
                       publish_hz=sect.publish_hz)
