"""What every arm backend offers, and the safety limits the daemon enforces on them.

The daemon checks every move against :class:`SafetyLimits` *before* it reaches
a backend, whatever the client asked: a move that would leave the workspace
box, a step longer than ``max_step``, or a speed above ``max_speed_factor``
is refused and the arm does not move.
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
    """The box the end effector must stay in, the longest step, the fastest speed.

    Parameters
    ----------
    x_min, x_max, y_min, y_max, z_min, z_max : float
        Workspace box of the end effector (m). ``z_min`` is the table floor
        (0.108 m as in the original lab's code).
    max_step : float
        Longest single relative move (m, Euclidean). The original aborted
        moves above 0.3 m; a lab would set ~0.1.
    max_speed_factor : float
        Cap on the relative dynamics factor (0, 1].
    """

    x_min: float = 0.25
    x_max: float = 0.75
    y_min: float = -0.30
    y_max: float = 0.30
    z_min: float = 0.108
    z_max: float = 0.60
    max_step: float = 0.3
    max_speed_factor: float = 0.2

    def __post_init__(self) -> None:
        for axis in "xyz":
            lo, hi = getattr(self, f"{axis}_min"), getattr(self, f"{axis}_max")
            if not lo < hi:
                raise ValueError(f"limits: {axis}_min = {lo} must be below {axis}_max = {hi}")
        if not self.max_step > 0:
            raise ValueError(f"limits: max_step = {self.max_step} must be > 0")
        if not 0 < self.max_speed_factor <= 1:
            raise ValueError(f"limits: max_speed_factor = {self.max_speed_factor} must be in (0, 1]")

    @classmethod
    def from_config(cls, section: dict) -> "SafetyLimits":
        """From the ``[limits]`` table (keys as the fields)."""
        return cls(**{k: float(section[k]) for k in cls.__dataclass_fields__ if k in section})

    def check_speed(self, speed: float) -> None:
        """Refuse a dynamics factor outside (0, max_speed_factor]."""
        if not (math.isfinite(speed) and speed > 0):
            raise LimitViolation(f"speed = {speed} must be a positive dynamics factor")
        if speed > self.max_speed_factor:
            raise LimitViolation(
                f"speed = {speed:g} is above limits.max_speed_factor = {self.max_speed_factor:g}")

    def check_move(self, pose: Sequence[float], delta: Sequence[float]) -> list[float]:
        """Check a relative move from ``pose``; return the target pose.

        Raises
        ------
        LimitViolation
            Naming the limit and the value: a non-finite step, a step longer
            than ``max_step``, or a target outside the workspace box.
        """
        if not all(math.isfinite(v) for v in delta):
            raise LimitViolation(f"move ({', '.join(map(str, delta))}) is not finite")
        step = math.sqrt(sum(v * v for v in delta))
        if step > self.max_step:
            raise LimitViolation(f"step of {step:.4f} m is longer than limits.max_step = {self.max_step:g} m")
        target = [p + d for p, d in zip(pose, delta)]
        self.check_pose(target, what="target")
        return target

    def check_pose(self, pose: Sequence[float], what: str = "pose") -> None:
        """Refuse a pose outside the workspace box, naming the axis, the value and the bound."""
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
