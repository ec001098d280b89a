"""The one way Singulate moves an arm: every motion checked, timed and stoppable.

Both arm backends (``SimArm``, ``FrankyArm``) are driven only through
:class:`SafeArm`, whether by the arm daemon or in-process, so the same
:class:`~hw_daemons.franka.backend.SafetyLimits` hold whatever drives the arm:

- a motion is refused (:class:`LimitViolation`, the arm does not move) when the
  arm was stopped or is in error, the speed factor is outside
  ``[min_speed_factor, max_speed_factor]``, the current pose is unknown (NaN),
  or the target leaves the workspace box (``start_pose`` too, where the target
  is known: the simulated arm's start);
- a motion still running after ``max_move_s`` (in the arm's clock) is stopped:
  :class:`MoveTooLong`, and the arm is in error until ``recover``;
- ``stop()`` halts the running motion and latches: every motion is refused
  until ``recover()`` (the lab's stop button).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

from ..daemon import RealClock
from .backend import ArmBackend, ArmError, LimitViolation, SafetyLimits

ARM_STATES = ("idle", "moving", "stopped", "error")


class MoveTooLong(ArmError):
    """A motion ran longer than ``limits.max_move_s`` and was stopped."""


@dataclass
class Motion:
    """How a motion ended: ``completed`` False when a stop cut it short."""

    completed: bool
    pose: list[float]
    target: list[float] | None = None


class SafeArm:
    """An arm backend behind the safety limits.

    Parameters
    ----------
    backend : ArmBackend
        ``SimArm`` or ``FrankyArm``.
    limits : SafetyLimits
    clock : optional
        The arm's clock (``now()``); defaults to the backend's (a simulated
        arm's world clock) or real monotonic time. ``max_move_s`` is in it.
    default_speed : float
        Dynamics factor of a motion that names none; must be within the limits.
    watch_s : float or None
        How often (real seconds) the running motion's duration is checked by
        a watchdog thread. ``None``: no thread, the duration is checked when
        the motion returns (a simulated arm on a manual clock, whose motions
        take no real time: an in-process study).
    """

    def __init__(self, backend: ArmBackend, limits: SafetyLimits, clock=None,
                 default_speed: float = 0.1, watch_s: float | None = 0.01) -> None:
        try:
            limits.check_speed(default_speed)
        except LimitViolation as exc:
            raise ValueError(f"daemons.franka.speed: {exc}") from None
        start = getattr(backend, "start", None)     # the simulated arm's start pose
        if start is not None:
            try:
                limits.check_pose(start, what="start pose (sim.start)")
            except LimitViolation as exc:
                raise ValueError(str(exc)) from None
        self.backend = backend
        self.limits = limits
        self.clock = clock or getattr(backend, "clock", None) or RealClock()
        self.default_speed = default_speed
        self.watch_s = watch_s
        self.state = "idle"
        self.error: str | None = None
        self.refusals = 0
        self._lock = threading.Lock()
        self._halt = threading.Event()     # the stop latch: set by stop, cleared by recover

    # -- motions
    def move_relative(self, dx: float, dy: float, dz: float, speed: float | None = None) -> Motion:
        """Translate the end effector by (dx, dy, dz) m (base frame) at dynamics factor ``speed``."""
        speed = self._ready("move", speed)
        try:
            target = self.limits.check_move(self._pose(), (dx, dy, dz))
        except LimitViolation as exc:
            raise self._refuse(f"move ({dx:+.4f}, {dy:+.4f}, {dz:+.4f}) m: {exc}") from None
        completed = self._run(lambda: self.backend.move_relative(
            float(dx), float(dy), float(dz), speed, halt=self._halt))
        return Motion(completed, self._pose(), target)

    def move_to_start(self, speed: float | None = None) -> Motion:
        """Joint motion to the start pose (the 30 degree tilt)."""
        speed = self._ready("start_pose", speed)
        try:
            self.limits.check_pose(self._pose(), what="current pose")
        except LimitViolation as exc:
            raise self._refuse(f"start_pose: {exc}") from None
        completed = self._run(lambda: self.backend.move_to_start(speed, halt=self._halt))
        pose = self._pose()
        if completed:
            try:    # the real arm's start is a joint target: check where it put the end effector
                self.limits.check_pose(pose, what="start pose")
            except LimitViolation as exc:
                self._fail(f"start_pose: the start joints {exc}")
                raise ArmError(self.error) from None
        return Motion(completed, pose)

    def stop(self) -> None:
        """Halt now (also mid-motion); further motion is refused until :meth:`recover`."""
        with self._lock:
            self.state = "stopped"
            self._halt.set()
        self.backend.stop()

    def recover(self) -> None:
        """Clear a stop or an arm error, so the arm accepts motions again."""
        self.backend.recover()
        with self._lock:
            self.state = "idle"
            self.error = None
            self._halt.clear()

    def pose(self) -> list[float]:
        return self.backend.pose()

    # -- internals
    def _pose(self) -> list[float]:
        return [float(v) for v in self.backend.pose()]

    def _refuse(self, message: str) -> LimitViolation:
        self.refusals += 1
        return LimitViolation(message)

    def _fail(self, message: str) -> None:
        with self._lock:
            self.state = "error"
            self.error = message

    def _ready(self, what: str, speed: float | None) -> float:
        if self.state == "stopped":
            raise self._refuse(f"{what}: the arm was stopped; send recover before moving it again")
        if self.state == "error":
            raise self._refuse(f"{what}: the arm is in error ({self.error}); send recover first")
        speed = self.default_speed if speed is None else float(speed)
        try:
            self.limits.check_speed(speed)
        except LimitViolation as exc:
            raise self._refuse(f"{what}: {exc}") from None
        return speed

    def _run(self, run: Callable[[], bool]) -> bool:
        with self._lock:   # a stop that lands before the motion starts still wins
            if self.state == "stopped":
                raise self._refuse("the arm was stopped; send recover before moving it again")
            self.state = "moving"
        done, too_long = threading.Event(), threading.Event()
        t0 = self.clock.now()

        def watch() -> None:
            while not done.wait(self.watch_s):
                if self.clock.now() - t0 > self.limits.max_move_s:
                    too_long.set()
                    self.backend.stop()
                    return

        watchdog = None
        if self.watch_s is not None:
            watchdog = threading.Thread(target=watch, name="arm-watchdog", daemon=True)
            watchdog.start()
        try:
            completed = run()
        except ArmError as exc:
            self._fail(str(exc))
            raise
        finally:
            done.set()
            if watchdog is not None:
                watchdog.join()
            elif self.clock.now() - t0 > self.limits.max_move_s:
                too_long.set()
            with self._lock:
                if self.state == "moving":
                    self.state = "idle"
        if too_long.is_set():
            elapsed = self.clock.now() - t0
            pose = ", ".join(f"{v:.4f}" for v in self._pose())
            self._fail(f"the motion ran {elapsed:.1f} s, longer than limits.max_move_s = "
                       f"{self.limits.max_move_s:g} s: stopped at ({pose}) m")
            raise MoveTooLong(self.error)
        return bool(completed)
