"""What every arm backend offers, and the safety limits the daemon enforces on them.

Every motion is checked against :class:`SafetyLimits` *before* it reaches a
backend, whatever the client asked (by :class:`~hw_daemons.franka.safe_arm.SafeArm`):
a move from an unknown pose, one that would leave the workspace box, a step
longer than ``max_step``, or a speed outside ``[min_speed_factor,
max_speed_factor]`` is refused and the arm does not move; a motion running
longer than ``max_move_s`` is stopped.
"""

from __future__ import annotations

import math
import threading
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass

# The original lab's start joints: they hold the gripper at the 30 degree tilt.
START_JOINTS = (-1.2450, 1.7520, 1.5314, -1.9610, -0.8553, 2.1570, 1.2291)


class ArmError(RuntimeError):
    """The arm failed to do what it was told (a reflex, a lost connection); message says why."""


class LimitViolation(ValueError):
    """A command outside the safety limits; the message names the limit and the value."""


@dataclass(frozen=True)
class SafetyLimits:
    """The box the end effector must stay in, the longest step, the speed range, the longest move.

    This is the config's ``[limits]`` table; both arm backends (the simulation
    and franky) move only through :class:`~hw_daemons.franka.safe_arm.SafeArm`,
    which checks every motion against it.

    Parameters
    ----------
    x_min, x_max, y_min, y_max, z_min, z_max : float
        Workspace box of the end effector (m). ``z_min`` is the table floor
        (0.108 m as in the original lab's code).
    max_step : float
        Longest single relative move (m, Euclidean). The original aborted
        moves above 0.3 m; a lab would set ~0.1.
    min_speed_factor, max_speed_factor : float
        Range of the relative dynamics factor, within (0, 1]. The minimum keeps
        a move from taking forever (``speed = 1e-300``).
    max_move_s : float
        Longest a motion may run (s, in the arm's time); then it is stopped
        and reported as an arm error.
    """

    x_min: float = 0.25
    x_max: float = 0.75
    y_min: float = -0.30
    y_max: float = 0.30
    z_min: float = 0.108
    z_max: float = 0.60
    max_step: float = 0.3
    min_speed_factor: float = 0.02
    max_speed_factor: float = 0.2
    max_move_s: float = 30.0

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"limits.{name} = {v!r} must be a finite number")
        for axis in "xyz":
            lo, hi = getattr(self, f"{axis}_min"), getattr(self, f"{axis}_max")
            if not lo < hi:
                raise ValueError(f"limits.{axis}_min = {lo} must be below limits.{axis}_max = {hi}")
        if not self.max_step > 0:
            raise ValueError(f"limits.max_step = {self.max_step} must be > 0")
        if not 0 < self.max_speed_factor <= 1:
            raise ValueError(f"limits.max_speed_factor = {self.max_speed_factor} must be in (0, 1]")
        if not 0 < self.min_speed_factor <= self.max_speed_factor:
            raise ValueError(f"limits.min_speed_factor = {self.min_speed_factor} must be in "
                             f"(0, limits.max_speed_factor = {self.max_speed_factor}]")
        if not self.max_move_s > 0:
            raise ValueError(f"limits.max_move_s = {self.max_move_s} must be > 0")

    @classmethod
    def from_config(cls, section: dict) -> "SafetyLimits":
        """From the ``[limits]`` table (keys as the fields)."""
        return cls(**{k: section[k] for k in cls.__dataclass_fields__ if k in section})

    def check_speed(self, speed: float) -> None:
        """Refuse a dynamics factor outside [min_speed_factor, max_speed_factor]."""
        if not (math.isfinite(speed) and speed > 0):
            raise LimitViolation(f"speed = {speed} must be a positive dynamics factor")
        if speed > self.max_speed_factor:
            raise LimitViolation(
                f"speed = {speed:g} is above limits.max_speed_factor = {self.max_speed_factor:g}")
        if speed < self.min_speed_factor:
            raise LimitViolation(
                f"speed = {speed:g} is below limits.min_speed_factor = {self.min_speed_factor:g}")

    def check_move(self, pose: Sequence[float], delta: Sequence[float]) -> list[float]:
        """Check a relative move from ``pose``; return the target pose.

        Raises
        ------
        LimitViolation
            Naming the limit and the value: an unknown (NaN) current pose, a
            non-finite step, a step longer than ``max_step``, or a target
            outside the workspace box.
        """
        self.check_pose(pose, what="current pose")
        if not all(math.isfinite(v) for v in delta):
            raise LimitViolation(f"move ({', '.join(map(str, delta))}) is not finite")
        step = math.sqrt(sum(v * v for v in delta))
        if step > self.max_step:
            raise LimitViolation(f"step of {step:.4f} m is longer than limits.max_step = {self.max_step:g} m")
        target = [p + d for p, d in zip(pose, delta)]
        self.check_pose(target, what="target")
        return target

    def check_pose(self, pose: Sequence[float], what: str = "pose") -> None:
        """Refuse an unknown pose, or one outside the workspace box, naming the axis, the value and the bound."""
        if len(pose) != 3 or not all(math.isfinite(v) for v in pose):
            raise LimitViolation(f"the arm's {what} ({', '.join(map(str, pose))}) is unknown: "
                                 f"no motion without a known pose")
        for axis, value in zip("xyz", pose):
            lo, hi = getattr(self, f"{axis}_min"), getattr(self, f"{axis}_max")
            if value < lo:
                name = "the table floor limits.z_min" if axis == "z" else f"limits.{axis}_min"
                raise LimitViolation(f"{what} {axis} = {value:.4f} m is below {name} = {lo:g} m")
            if value > hi:
                raise LimitViolation(f"{what} {axis} = {value:.4f} m is above limits.{axis}_max = {hi:g} m")


class ArmBackend(ABC):
    """A Franka arm, real or simulated. Motions block until done, stopped or failed.

    ``stop()`` is called from another thread while a motion runs and must make
    that motion return promptly (the daemon's immediate ``stop`` command).
    """

    description: str = "arm"

    @abstractmethod
    def connect(self) -> None:
        """Reach the arm; raise :class:`ArmError` with a one-line reason if it can't."""

    @abstractmethod
    def disconnect(self) -> None:
        """Release the arm (idempotent)."""

    @property
    @abstractmethod
    def is_connected(self) -> bool: ...

    @abstractmethod
    def move_relative(self, dx: float, dy: float, dz: float, speed: float,
                      halt: threading.Event | None = None) -> bool:
        """Translate the end effector by (dx, dy, dz) m at dynamics factor ``speed``.

        Returns True when the motion completed, False when ``stop()`` or the
        caller's ``halt`` event cut it short (a ``halt`` already set means no
        motion at all: the daemon's stop latch). Raises :class:`ArmError`
        when the arm failed.
        """

    @abstractmethod
    def move_to_start(self, speed: float, halt: threading.Event | None = None) -> bool:
        """Joint motion to the start joints (the 30 degree tilt); returns as ``move_relative``."""

    @abstractmethod
    def stop(self) -> None:
        """Halt the running motion now (thread-safe); the next motion runs normally."""

    @abstractmethod
    def recover(self) -> None:
        """Clear the arm's error state (after a reflex)."""

    @abstractmethod
    def pose(self) -> list[float]:
        """End-effector position [x, y, z] (m), cheap enough to call at 100 Hz."""

    @property
    @abstractmethod
    def moving(self) -> bool:
        """Whether a motion is running."""

    def __enter__(self) -> "ArmBackend":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.disconnect()
