"""The arm daemon: relative Cartesian moves inside the safety limits, and the ``arm`` stream.

Commands: ``start_pose(speed=None)``, ``move(dx=0, dy=0, dz=0, speed=None)``
(metres, relative; ``speed`` is the relative dynamics factor, default
``[daemons.franka] speed``), ``stop`` (immediate, also while a move runs),
``recover``, ``status``.

Every move is checked against :class:`~hw_daemons.franka.backend.SafetyLimits`
before the arm is commanded; outside them the reply is ``refused`` naming the
limit and the value, and the arm does not move.

``stop`` works like the lab's stop button: the running motion halts (its
reply says ``completed: false, stopped: true``) and the arm refuses further
motion until ``recover``. An arm error (a reflex) also needs ``recover``.

Stream ``arm`` (``publish_hz`` in simulated time with a SimClock, else in
real time): fields ``pose`` [x, y, z] (m), ``moving`` (bool), ``state`` ("idle" |
"moving" | "stopped" | "error"), ``last_error`` (str or None).
"""

from __future__ import annotations

import math
import threading
import time

from .. import protocol as P
from ..daemon import CommandError, Daemon, DeviceError, command
from .backend import ArmBackend, ArmError, LimitViolation, SafetyLimits

ARM_STATES = ("idle", "moving", "stopped", "error")


class FrankaDaemon(Daemon):
    """The Franka arm as a daemon.

    Parameters
    ----------
    name, pub_endpoint, cmd_endpoint : str
        As for every daemon.
    backend : ArmBackend
        ``SimArm`` or ``FrankyArm``.
    limits : SafetyLimits
        Enforced on every command, whatever the client asks.
    clock : optional
        The daemon's clock (the world's for the simulation).
    default_speed : float
        Dynamics factor of a move that gives none; must be within the limits.
    publish_hz : float
        Rate of the ``arm`` stream (>= 50).
    """

    topic = "arm"

    def __init__(self, name: str, pub_endpoint: str, cmd_endpoint: str, backend: ArmBackend,
                 limits: SafetyLimits | None = None, clock=None, default_speed: float = 0.1,
                 publish_hz: float = 100.0) -> None:
        super().__init__(name, pub_endpoint, cmd_endpoint, clock=clock, device=backend.description)
        self.backend = backend
        self.limits = limits or SafetyLimits()
        try:
            self.limits.check_speed(default_speed)
        except LimitViolation as exc:
            raise ValueError(f"[daemons.franka] speed: {exc}") from None
        if publish_hz < 50:
            raise ValueError(f"[daemons.franka] publish_hz = {publish_hz} must be >= 50")
        self.default_speed = default_speed
        self.publish_period = 1.0 / publish_hz
        self.arm_state = "idle"
        self.arm_error: str | None = None
        self.refusals = 0
        self._pose = [math.nan] * 3
        self._due: float | None = None
        self._sim_speed = getattr(self.clock, "speed", None)
        self._state_lock = threading.Lock()
        self._halt = threading.Event()   # the stop latch: set by stop, cleared by recover

    # -- device lifecycle
    def open(self) -> None:
        try:
            self.backend.connect()
            self._pose = self.backend.pose()
        except ArmError as exc:
            raise DeviceError(str(exc)) from exc

    def close(self) -> None:
        self.backend.disconnect()

    def _timeline(self) -> float:
        # A SimClock's time when there is one (the rate holds in simulated
        # time, however fast the simulation runs), else real time (the real
        # arm, or a manual clock that only moves when told).
        return self.clock.now() if self._sim_speed else time.monotonic()

    def poll(self) -> bool:
        t = self._timeline()
        if self._due is not None and t < self._due:
            wait = (self._due - t) / (self._sim_speed or 1.0)
            self.poll_idle_s = max(0.0002, min(0.005, wait))
            return False
        # Fixed-rate schedule: late wake-ups do not lower the average rate.
        nxt = (t if self._due is None else self._due) + self.publish_period
        self._due = nxt if nxt > t else t + self.publish_period
        try:
            self._pose = self.backend.pose()
        except ArmError as exc:
            message = f"reading the arm's pose: {exc}"
            if message != self.last_error:      # once, not 100 times a second
                self.error(message)             # and publish the last known pose
        self.publish(fields=self.arm_fields())
        self.counters["frames"] += 1
        return True

    def arm_fields(self) -> dict:
        return {"pose": list(self._pose), "moving": self.backend.moving, "state": self.arm_state,
                "last_error": self.arm_error}

    def status(self) -> dict:
        self.health = {"connected": self.backend.is_connected, "refusals": self.refusals}
        lim = self.limits
        return {"arm": self.arm_fields(), "pose": list(self._pose), "health": self.health,
                "limits": {k: getattr(lim, k) for k in lim.__dataclass_fields__},
                "default_speed": self.default_speed}

    # -- checks shared by the motion commands
    def _read_pose(self) -> list[float]:
        try:
            self._pose = self.backend.pose()
        except ArmError as exc:
            raise CommandError(P.DEVICE_ERROR, f"reading the arm's pose: {exc}") from exc
        return list(self._pose)

    def _refuse(self, message: str) -> CommandError:
        self.refusals += 1
        self.log.warning("refused: %s", message)
        return CommandError(P.REFUSED, message)

    def _ready_speed(self, cmd: str, speed: float | None) -> float:
        if self.arm_state == "stopped":
            raise self._refuse(f"{cmd}: the arm was stopped; send recover before moving it again")
        if self.arm_state == "error":
            raise self._refuse(f"{cmd}: the arm is in error ({self.arm_error}); send recover first")
        speed = self.default_speed if speed is None else float(speed)
        if not (math.isfinite(speed) and speed > 0):
            raise CommandError(P.BAD_ARGUMENT, f"{cmd}: argument 'speed' = {speed!r} must be a positive number")
        try:
            self.limits.check_speed(speed)
        except LimitViolation as exc:
            raise self._refuse(f"{cmd}: {exc}") from None
        return speed

    def _motion(self, cmd: str, run) -> dict:
        with self._state_lock:   # a stop that lands before the motion starts still wins
            if self.arm_state == "stopped":
                raise self._refuse(f"{cmd}: the arm was stopped; send recover before moving it again")
            self.arm_state = "moving"
        try:
            completed = run()
        except ArmError as exc:
            self.arm_state = "error"
            self.arm_error = str(exc)
            self.error(f"arm: {exc}")
            raise CommandError(P.DEVICE_ERROR, str(exc)) from exc
        finally:
            with self._state_lock:
                if self.arm_state == "moving":
                    self.arm_state = "idle"
        return {"pose": self._read_pose(), "completed": bool(completed), "stopped": not completed,
                "t_mono": self.clock.now()}

    # -- commands
    @command
    def cmd_move(self, dx: float = 0.0, dy: float = 0.0, dz: float = 0.0, speed: float | None = None) -> dict:
        """Translate the end effector by (dx, dy, dz) m; returns when the motion ends."""
        for name, v in (("dx", dx), ("dy", dy), ("dz", dz)):
            if not math.isfinite(v):
                raise CommandError(P.BAD_ARGUMENT, f"move: argument '{name}' = {v!r} must be finite")
        speed = self._ready_speed("move", speed)
        try:
            target = self.limits.check_move(self._read_pose(), (dx, dy, dz))
        except LimitViolation as exc:
            raise self._refuse(f"move ({dx:+.4f}, {dy:+.4f}, {dz:+.4f}) m: {exc}") from None
        result = self._motion("move", lambda: self.backend.move_relative(
            float(dx), float(dy), float(dz), speed, halt=self._halt))
        result["target"] = target
        return result

    @command
    def cmd_start_pose(self, speed: float | None = None) -> dict:
        """Joint motion to the start pose (the 30 degree tilt)."""
        speed = self._ready_speed("start_pose", speed)
        return self._motion("start_pose", lambda: self.backend.move_to_start(speed, halt=self._halt))

    @command(immediate=True)
    def cmd_stop(self) -> dict:
        """Halt now (also mid-motion); further motion is refused until ``recover``."""
        with self._state_lock:
            self.arm_state = "stopped"
            self._halt.set()
        try:
            self.backend.stop()
        except ArmError as exc:
            self.arm_error = str(exc)
            raise CommandError(P.DEVICE_ERROR, str(exc)) from exc
        return {"state": self.arm_state, "pose": list(self._pose)}

    @command
    def cmd_recover(self) -> dict:
        """Clear a stop or an arm error, so the arm accepts motions again."""
        try:
            self.backend.recover()
        except ArmError as exc:
            self.arm_error = str(exc)
            raise CommandError(P.DEVICE_ERROR, str(exc)) from exc
        with self._state_lock:
            self.arm_state = "idle"
            self.arm_error = None
            self._halt.clear()
        return {"state": self.arm_state, "pose": self._read_pose()}


def build(config, world=None) -> FrankaDaemon:
    """The arm daemon from ``[daemons.franka]`` and ``[limits]``: franky or the simulation."""
    sect = config.section("daemons.franka")
    limits = SafetyLimits.from_config(config.section("limits"))
    backend_name = sect["backend"]
    clock = None
    if backend_name == "sim":
        from .sim import SimArm

        backend = SimArm(world=world, start=config["sim.start"], max_velocity=sect["sim_max_velocity"],
                         max_acceleration=sect["sim_max_acceleration"], rate_hz=sect["sim_rate_hz"])
        clock = backend.clock
    elif backend_name == "franky":
        from .franky_backend import FrankyArm

        try:
            backend = FrankyArm(sect["host"], start_joints=sect["start_joints"])
        except ArmError as exc:
            raise DeviceError(str(exc)) from exc
    else:
        raise ValueError(f"[daemons.franka] backend = {backend_name!r}: use 'franky' or 'sim'")
    return FrankaDaemon("franka", sect["pub"], sect["cmd"], backend, limits=limits, clock=clock,
                        default_speed=sect["speed"], publish_hz=sect["publish_hz"])
