"""The arm daemon: relative Cartesian moves inside the safety limits, and the ``arm`` stream.

Commands: ``start_pose(speed=None)``, ``move(dx=0, dy=0, dz=0, speed=None)``
(metres, relative; ``speed`` is the relative dynamics factor, default
``[daemons.franka] speed``), ``stop`` (immediate, also while a move runs),
``recover``, ``status``.

Every motion goes through :class:`~hw_daemons.franka.safe_arm.SafeArm`, which
checks it against :class:`~hw_daemons.franka.backend.SafetyLimits` before the
arm is commanded; outside them the reply is ``refused`` naming the limit and
the value, and the arm does not move. A motion running longer than
``limits.max_move_s`` is stopped: ``device_error``, and the arm is in error
until ``recover``.

``stop`` works like the lab's stop button: the running motion halts (its
reply says ``completed: false, stopped: true``) and the arm refuses further
motion until ``recover``. An arm error (a reflex) also needs ``recover``.

Stream ``arm`` (``publish_hz`` in simulated time with a SimClock, else in
real time): fields ``pose`` [x, y, z] (m), ``moving`` (bool), ``state`` ("idle" |
"moving" | "stopped" | "error"), ``last_error`` (str or None).
"""

from __future__ import annotations

import math
import time

from .. import protocol as P
from ..daemon import CommandError, Daemon, DeviceError, command
from .backend import ArmBackend, ArmError, LimitViolation, SafetyLimits
from .safe_arm import ARM_STATES, SafeArm  # noqa: F401  (ARM_STATES: the stream's states)


class FrankaDaemon(Daemon):
    """The Franka arm as a daemon.

    Parameters
    ----------
    name, pub_endpoint, cmd_endpoint : str
        As for every daemon.
    backend : ArmBackend
        ``SimArm`` or ``FrankyArm``; moved only through a :class:`SafeArm`.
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
        if not (math.isfinite(publish_hz) and publish_hz >= 50):
            raise ValueError(f"daemons.franka.publish_hz = {publish_hz} must be >= 50")
        self.backend = backend
        self.arm = SafeArm(backend, limits or SafetyLimits(), clock=clock, default_speed=default_speed)
        self.limits = self.arm.limits
        self.default_speed = default_speed
        self.publish_period = 1.0 / publish_hz
        self._pose = [math.nan] * 3
        self._due: float | None = None
        self._sim_speed = getattr(self.clock, "speed", None)

    @property
    def arm_state(self) -> str:
        return self.arm.state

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
        return {"pose": list(self._pose), "moving": self.backend.moving, "state": self.arm.state,
                "last_error": self.arm.error}

    def status(self) -> dict:
        self.health = {"connected": self.backend.is_connected, "refusals": self.arm.refusals}
        lim = self.limits
        return {"arm": self.arm_fields(), "pose": list(self._pose), "health": self.health,
                "limits": {k: getattr(lim, k) for k in lim.__dataclass_fields__},
                "default_speed": self.default_speed}

    # -- the motion commands: SafeArm checks, this maps its verdicts to replies
    def _motion(self, cmd: str, run) -> dict:
        try:
            motion = run()
        except LimitViolation as exc:
            self.log.warning("refused: %s", exc)
            raise CommandError(P.REFUSED, str(exc)) from None
        except ArmError as exc:
            self.error(f"arm: {exc}")
            raise CommandError(P.DEVICE_ERROR, f"{cmd}: {exc}") from exc
        self._pose = motion.pose
        out = {"pose": list(motion.pose), "completed": motion.completed, "stopped": not motion.completed,
               "t_mono": self.clock.now()}
        if motion.target is not None:
            out["target"] = motion.target
        return out

    @staticmethod
    def _speed_argument(cmd: str, speed: float | None) -> float | None:
        if speed is not None and not (math.isfinite(speed) and speed > 0):
            raise CommandError(P.BAD_ARGUMENT, f"{cmd}: argument 'speed' = {speed!r} must be a positive number")
        return speed

    # -- commands
    @command
    def cmd_move(self, dx: float = 0.0, dy: float = 0.0, dz: float = 0.0, speed: float | None = None) -> dict:
        """Translate the end effector by (dx, dy, dz) m; returns when the motion ends."""
        for name, v in (("dx", dx), ("dy", dy), ("dz", dz)):
            if not math.isfinite(v):
                raise CommandError(P.BAD_ARGUMENT, f"move: argument '{name}' = {v!r} must be finite")
        speed = self._speed_argument("move", speed)
        return self._motion("move", lambda: self.arm.move_relative(dx, dy, dz, speed))

    @command
    def cmd_start_pose(self, speed: float | None = None) -> dict:
        """Joint motion to the start pose (the 30 degree tilt)."""
        speed = self._speed_argument("start_pose", speed)
        return self._motion("start_pose", lambda: self.arm.move_to_start(speed))

    @command(immediate=True)
    def cmd_stop(self) -> dict:
        """Halt now (also mid-motion); further motion is refused until ``recover``."""
        try:
            self.arm.stop()
        except ArmError as exc:
            self.arm.error = str(exc)
            raise CommandError(P.DEVICE_ERROR, str(exc)) from exc
        return {"state": self.arm.state, "pose": list(self._pose)}

    @command
    def cmd_recover(self) -> dict:
        """Clear a stop or an arm error, so the arm accepts motions again."""
        try:
            self.arm.recover()
            self._pose = self.backend.pose()
        except ArmError as exc:
            self.arm.error = str(exc)
            raise CommandError(P.DEVICE_ERROR, str(exc)) from exc
        return {"state": self.arm.state, "pose": list(self._pose)}


def build_backend(config, world=None) -> ArmBackend:
    """The arm backend ``[daemons.franka] backend`` names: the simulation or franky."""
    sect = config.daemon("franka")
    if sect.backend == "sim":
        from .sim import SimArm

        return SimArm(world=world, start=config.sim.start, max_velocity=sect.sim_max_velocity,
                      max_acceleration=sect.sim_max_acceleration, rate_hz=sect.sim_rate_hz)
    if sect.backend == "franky":
        from .franky_backend import FrankyArm

        try:
            return FrankyArm(sect.host, start_joints=sect.start_joints)
        except ArmError as exc:
            raise DeviceError(str(exc)) from exc
    raise ValueError(f"daemons.franka.backend = {sect.backend!r}: use 'franky' or 'sim'")


def build_arm(config, world=None, watch_s: float | None = 0.01) -> SafeArm:
    """The arm behind ``[limits]``, as the daemon drives it (for in-process use, e.g. a simulated rig).

    ``watch_s=None`` for a simulated arm on a manual clock (its motions take no
    real time): the longest move is then checked when a motion returns."""
    backend = build_backend(config, world)
    return SafeArm(backend, config.limits, clock=getattr(backend, "clock", None),
                   default_speed=config.daemon("franka").speed, watch_s=watch_s)


def build(config, world=None) -> FrankaDaemon:
    """The arm daemon from ``[daemons.franka]`` and ``[limits]``: franky or the simulation."""
    sect = config.daemon("franka")
    backend = build_backend(config, world)
    return FrankaDaemon("franka", config.bind_endpoint("franka", "pub"), config.bind_endpoint("franka", "cmd"),
                        backend, limits=config.limits, clock=getattr(backend, "clock", None),
                        default_speed=sect.speed, publish_hz=sect.publish_hz)
