"""The rig: one interface to the arm, gripper and skin, real or simulated.

``Rig`` is what the engine drives. ``DaemonRig`` (``station.rig_daemons``)
talks to the daemons over the wire (franka, delta, reskin, and the
simulator-only ``world`` endpoint); ``SimRig`` (``station.rig_sim``) runs the
simulated world in-process with a manual clock, for fast studies.

Every call that waits takes a ``cancel`` token (a ``threading.Event``) from
its caller: when another thread sets it (abort, emergency stop), the wait
ends with ``RigInterrupted``. The rig keeps no token of its own.

Errors a caller must handle:

- ``RigUnavailable``: a daemon stopped answering (or its heartbeat is gone).
  The engine pauses the run; nothing moves until the operator resumes.
- ``RigRefused``: a daemon refused the command (e.g. a safety limit).
- ``RigInterrupted``: an operation was cut short by its ``cancel`` token (abort/stop).
- ``NotSimulated``: ``ground_truth()`` / ``set_cloth`` on a real robot.
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Callable

import numpy as np


class RigError(Exception):
    """Base class of rig errors."""


class RigUnavailable(RigError):
    """A daemon stopped answering; ``daemon`` names it."""

    def __init__(self, daemon: str, message: str):
        super().__init__(f"{daemon}: {message}")
        self.daemon = daemon
        self.message = message


class RigRefused(RigError):
    """A daemon refused a command (safety limit, bad argument, device error)."""

    def __init__(self, daemon: str, code: str, message: str):
        super().__init__(f"{daemon} refused ({code}): {message}")
        self.daemon = daemon
        self.code = code
        self.message = message


class RigInterrupted(RigError):
    """An operation was cut short because the caller's ``cancel`` token was set."""


def check_cancel(cancel: threading.Event | None, what: str) -> None:
    """Raise ``RigInterrupted`` naming ``what`` when the caller's token is set."""
    if cancel is not None and cancel.is_set():
        raise RigInterrupted(f"{what} interrupted")


class NotSimulated(RigError):
    """Simulator-only call (ground truth, resetting the stack) on a real robot."""


@dataclass
class Readings:
    """ReSkin readings in one time window, ordered by message timestamp.

    Attributes
    ----------
    b : ndarray (n, 15) float32
        Bx, By, Bz of chips 0–4 (µT).
    temp : ndarray (n, 5) float32
    t_mono : ndarray (n,) float64
        The skin daemon's clock (simulated seconds in the simulator).
    t_wall : ndarray (n,) float64
    gaps : int
        Readings known missing inside the window (sequence gaps / drops).
    t_start, t_end : float
        The window asked for, on the skin's clock (``t_mono``).
    """

    b: np.ndarray
    temp: np.ndarray
    t_mono: np.ndarray
    t_wall: np.ndarray
    gaps: int = 0
    t_start: float = float("nan")
    t_end: float = float("nan")

    @classmethod
    def empty(cls) -> "Readings":
        return cls(np.zeros((0, 15), np.float32), np.zeros((0, 5), np.float32),
                   np.zeros(0, np.float64), np.zeros(0, np.float64))

    def __len__(self) -> int:
        return int(self.b.shape[0])

    def as_record(self) -> dict:
        """The ``{b, temp, t_mono, t_wall}`` dict stored in log records."""
        return {"b": self.b, "temp": self.temp, "t_mono": self.t_mono, "t_wall": self.t_wall}


@dataclass
class Frames:
    """Camera frames in one time window, ordered by timestamp.

    Attributes
    ----------
    frames : ndarray (n, h, w, 3) uint8
        RGB, as the camera daemon publishes them.
    t_mono : ndarray (n,) float64
        The camera's clock: the same as the skin's on one machine (both the system's
        monotonic clock; the simulated world's clock in the simulator).
    missed : int
        Frames known missing inside the window (the stream's gaps, drops).
    """

    frames: np.ndarray
    t_mono: np.ndarray
    missed: int = 0

    @classmethod
    def empty(cls, shape: tuple[int, int] = (0, 0)) -> "Frames":
        return cls(np.zeros((0, *shape, 3), np.uint8), np.zeros(0, np.float64))

    def __len__(self) -> int:
        return int(self.t_mono.shape[0])

    def spaced(self, n: int | None) -> "Frames":
        """``n`` frames evenly spaced over the window (all of them when ``n`` is None or more)."""
        if n is None or len(self) <= n:
            return self
        keep = spaced_indices(len(self), n)
        return Frames(self.frames[keep], self.t_mono[keep], self.missed)


def spaced_indices(count: int, n: int | None) -> np.ndarray:
    """Indices of ``n`` of ``count`` items evenly spaced (all when ``n`` is None or more)."""
    if n is None or count <= n:
        return np.arange(count)
    return np.unique(np.linspace(0, count - 1, max(1, int(n))).round().astype(int))


@dataclass
class DaemonState:
    """One daemon's health as the rig sees it."""

    name: str
    liveness: str  # "alive" | "stale" | "gone"
    state: str = ""  # the daemon's own state from its heartbeat
    detail: dict = field(default_factory=dict)


class Rig(ABC):
    """The arm + gripper + skin, as the engine drives them.

    All motions block until done. ``cancel``, a ``threading.Event`` the caller
    owns, cuts a wait short with ``RigInterrupted`` when set from another
    thread; ``stop()`` may be called from any thread at any time.
    """

    #: True when ground truth and stack resets are available.
    simulated: bool = False
    #: The daemons this rig talks to (none for an in-process rig).
    daemons: tuple[str, ...] = ()

    @abstractmethod
    def start_pose(self, cancel: threading.Event | None = None) -> None:
        """Move to the start pose (gripper tilted, above and before the stack)."""

    @abstractmethod
    def move(self, dx: float, dy: float, dz: float, cancel: threading.Event | None = None) -> None:
        """Relative Cartesian move of the end effector (metres)."""

    @abstractmethod
    def close_gripper(self, cancel: threading.Event | None = None) -> None:
        """Close (pinch) the fingers."""

    @abstractmethod
    def open_gripper(self, cancel: threading.Event | None = None) -> None:
        """Open the fingers."""

    @abstractmethod
    def record(self, duration_s: float, cancel: threading.Event | None = None) -> Readings:
        """Readings from now to now + ``duration_s`` by message timestamps."""

    def baseline(self, duration_s: float = 0.1, cancel: threading.Event | None = None) -> Readings:
        """Readings just before contact (for tare); same as ``record``."""
        return self.record(duration_s, cancel)

    @abstractmethod
    def stop(self) -> None:
        """Emergency: stop the arm, open the gripper. Safe from any thread."""

    @abstractmethod
    def start_z(self) -> float:
        """Absolute z (m) of the fingertips at the start pose."""

    def recover(self, cancel: threading.Event | None = None) -> None:
        """After an emergency stop: let the arm move again (the operator checked it)."""

    def set_cloth(self, cloth: str | None = None, cancel: threading.Event | None = None) -> None:
        """Simulator: re-lay the stack (``world.reset_stack``). Real robot: ``NotSimulated``."""
        raise NotSimulated("set_cloth needs the simulator; the operator lays the cloth by hand")

    def operator_set_cloth(self, cloth: str | None = None,
                           cancel: threading.Event | None = None) -> None:
        """The operator has (re)laid the stack: in the simulator, re-lay it; on a real robot, nothing."""
        if self.simulated:
            self.set_cloth(cloth, cancel=cancel)

    def ground_truth(self, cancel: threading.Event | None = None) -> dict:
        """Simulator only: ``{"layers_held", "layers_pinched", "slipped", "cloth", ...}``."""
        raise NotSimulated("ground truth exists only in the simulator")

    def health(self) -> list[DaemonState]:
        """Each daemon's liveness (alive / stale / gone)."""
        return []

    # ------------------------------------------------------------ the camera

    #: Whether a camera films the grasps (the image methods decide on its frames).
    has_camera: bool = False

    def frames(self, window: Readings, keep: int | None = None,
               cancel: threading.Event | None = None) -> Frames | None:
        """The camera's frames with ``window.t_start <= t < window.t_end`` (a window ``record``
        returned), waiting until the camera's stream has passed its end; ``keep`` of them evenly
        spaced (all by default). ``None`` without a camera."""
        return None

    def watch_frames(self, callback: Callable[[np.ndarray, np.ndarray], None]) -> Callable[[], None]:
        """Call ``callback(frames, t_mono)`` with the camera's frames as they arrive (possibly from
        another thread, while ``record`` waits); returns the function that stops the calls."""
        return lambda: None

    def stop_latched(self) -> bool:
        """Whether the arm's stop is still latched from before (an emergency stop the
        station did not release): nothing moves until ``recover``."""
        return False

    def wait_ready(self, timeout: float, *, give_up=None, silent_after: float | None = None
                   ) -> list[str]:
        """Wait until every daemon's heartbeat is heard; return the names still not alive.

        An in-process rig has no daemons and is ready at once.
        """
        return []

    def close(self) -> None:
        """Release connections and threads."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
