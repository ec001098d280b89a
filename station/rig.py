"""The rig: one interface to the arm, gripper and skin, real or simulated.

``Rig`` is what the engine drives. ``DaemonRig`` talks to the daemons over the
wire (franka, delta, reskin, and the simulator-only ``world`` endpoint);
``SimRig`` (``station.rig_sim``) runs the simulated world in-process with a
manual clock, for fast studies.

Errors a caller must handle:

- ``RigUnavailable``: a daemon stopped answering (or its heartbeat is gone).
  The engine pauses the run; nothing moves until the operator resumes.
- ``RigRefused``: a daemon refused the command (e.g. a safety limit).
- ``RigInterrupted``: an operation was cut short by ``cancel`` (abort/stop).
- ``NotSimulated``: ``ground_truth()`` / ``set_cloth`` on a real robot.
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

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
    """An operation was cut short because the caller's ``cancel`` event was set."""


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
class DaemonState:
    """One daemon's health as the rig sees it."""

    name: str
    liveness: str  # "alive" | "stale" | "gone"
    state: str = ""  # the daemon's own state from its heartbeat
    detail: dict = field(default_factory=dict)


class Rig(ABC):
    """The arm + gripper + skin, as the engine drives them.

    All motions block until done. ``cancel`` (a ``threading.Event``), where a
    method takes it, cuts waits short with ``RigInterrupted``; ``stop()`` may
    be called from any thread at any time.
    """

    #: True when ground truth and stack resets are available.
    simulated: bool = False
    #: Set by the engine: waits inside the rig end early with ``RigInterrupted``
    #: when this event is set (abort / emergency stop from another thread).
    cancel: threading.Event | None = None

    @abstractmethod
    def start_pose(self) -> None:
        """Move to the start pose (gripper tilted, above and before the stack)."""

    @abstractmethod
    def move(self, dx: float, dy: float, dz: float) -> None:
        """Relative Cartesian move of the end effector (metres)."""

    @abstractmethod
    def close_gripper(self) -> None:
        """Close (pinch) the fingers."""

    @abstractmethod
    def open_gripper(self) -> None:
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

    def recover(self) -> None:
        """After an emergency stop: let the arm move again (the operator checked it)."""

    def set_cloth(self, cloth: str | None = None) -> None:
        """Simulator: re-lay the stack (``world.reset_stack``). Real robot: ``NotSimulated``."""
        raise NotSimulated("set_cloth needs the simulator; the operator lays the cloth by hand")

    def operator_set_cloth(self, cloth: str | None = None) -> None:
        """The operator has (re)laid the stack: in the simulator, re-lay it; on a real robot, nothing."""
        if self.simulated:
            self.set_cloth(cloth)

    def ground_truth(self) -> dict:
        """Simulator only: ``{"layers_held", "layers_pinched", "slipped", "cloth", ...}``."""
        raise NotSimulated("ground truth exists only in the simulator")

    def health(self) -> list[DaemonState]:
        """Each daemon's liveness (alive / stale / gone)."""
        return []

    def close(self) -> None:
        """Release connections and threads."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ---------------------------------------------------------------- over the wire


class DaemonRig(Rig):
    """The rig over the wire: franka, delta, reskin (and ``world`` in the simulator).

    Parameters
    ----------
    config : hw_daemons.config.Config
        Endpoints come from ``config.endpoint(name, "cmd" | "pub")``.
    motion_timeout : float
        Real seconds a motion command may take before the daemon counts as
        not answering.
    stream_timeout : float
        Real seconds without a ReSkin reading before the skin counts as gone.

    Every command runs in a helper thread while the caller waits, so an
    abort (``cancel``) or a heartbeat going ``gone`` ends the wait at once
    (``RigInterrupted`` / ``RigUnavailable``); ``stop()`` uses its own
    connections and may be called from any thread.
    """

    GRIPPER_BUSY_WAIT_S = 5.0   # longer than any gripper move: the firmware converges in < 2 s

    DEVICES = ("franka", "delta", "reskin")

    def __init__(self, config, motion_timeout: float = 20.0, stream_timeout: float = 2.0,
                 keep_s: float = 30.0, simulated: bool | None = None):
        from hw_daemons.commands import CommandClient
        from hw_daemons.heartbeat import Liveness
        from hw_daemons.streams import Subscriber
        from station.recorder import Recorder

        self.config = config
        if simulated is None:
            simulated = bool(getattr(config, "sim", False)) or _world_answers(config)
        self.simulated = bool(simulated)
        self.motion_timeout = motion_timeout
        self.stream_timeout = stream_timeout
        names = [n for n in config.daemons if n in self.DEVICES]
        if self.simulated:
            names.append("world")
        missing = [n for n in self.DEVICES if n not in names]
        if missing:
            raise ValueError(f"DaemonRig needs the {', '.join(missing)} daemon(s); "
                             "they are disabled in the config")
        self._names = names
        self._clients = {n: CommandClient(config.endpoint(n, "cmd"), timeout=2.0, retries=2, name=n)
                         for n in names}
        self._stop_clients = {n: CommandClient(config.endpoint(n, "cmd"), timeout=1.0, retries=1,
                                               name=n) for n in ("franka", "delta")}
        self.liveness = Liveness(names)
        sub = Subscriber([config.endpoint(n, "pub") for n in names], ["reskin"],
                         prefix_topics=["hb."])
        self.recorder = Recorder(keep_s=keep_s, subscriber=sub, liveness=self.liveness).start()
        self._start_z: float | None = None
        self._t_command: float | None = None
        self._created = time.monotonic()

    # ------------------------------------------------------------ commands

    def _call(self, daemon: str, cmd: str, timeout: float = 5.0, **args) -> dict:
        from hw_daemons.commands import CommandFailed, DaemonUnavailable
        from hw_daemons.heartbeat import GONE_AFTER

        client = self._clients[daemon]
        done = threading.Event()
        outcome: dict = {}

        def call():  # a daemon thread: a call stuck on a dead daemon never holds up exit
            try:
                outcome["result"] = client.call(cmd, timeout=timeout, retries=2, **args)
            except BaseException as exc:
                outcome["error"] = exc
            finally:
                done.set()
        threading.Thread(target=call, name=f"rig-{daemon}-{cmd}", daemon=True).start()
        health = self.liveness.daemons[daemon]
        while not done.wait(0.02):
            if self.cancel is not None and self.cancel.is_set():
                raise RigInterrupted(f"{daemon}.{cmd} interrupted")
            # a heartbeat that stopped (or never came): no need to wait for the timeouts
            if health.liveness() == "gone":
                if health.last_seen is not None:
                    raise RigUnavailable(daemon, f"heartbeat gone while waiting for {cmd}")
                if time.monotonic() - self._created > GONE_AFTER * health.period_s:
                    raise RigUnavailable(daemon, f"no heartbeat heard since the station connected "
                                                 f"(is {self.config.endpoint(daemon, 'pub')} right?)")
        exc = outcome.get("error")
        if exc is None:
            result = outcome["result"]
            if isinstance(result, dict) and isinstance(result.get("t_mono"), (int, float)):
                self._t_command = float(result["t_mono"])  # when the motion ended, daemon clock
            return result
        if isinstance(exc, DaemonUnavailable):
            raise RigUnavailable(daemon, str(exc)) from None
        if isinstance(exc, CommandFailed):
            if exc.code == "timeout":
                raise RigUnavailable(daemon, f"{cmd}: {exc.message}") from None
            raise RigRefused(daemon, exc.code, f"{cmd}: {exc.message}") from None
        raise exc

    def start_pose(self) -> None:
        result = self._call("franka", "start_pose", timeout=self.motion_timeout)
        if result.get("stopped"):
            raise RigInterrupted("the arm was stopped on its way to the start pose")
        z = _z_of(result)
        if z is not None:
            self._start_z = z

    def move(self, dx: float, dy: float, dz: float) -> None:
        result = self._call("franka", "move", timeout=self.motion_timeout,
                            dx=float(dx), dy=float(dy), dz=float(dz))
        if result.get("stopped"):
            raise RigInterrupted("the arm was stopped during the move")

    def recover(self) -> None:
        self._call("franka", "recover")

    def close_gripper(self) -> None:
        self._call("delta", "close", timeout=self.motion_timeout)

    def open_gripper(self) -> None:
        self._call("delta", "open", timeout=self.motion_timeout)

    def start_z(self) -> float:
        if self._start_z is None:
            try:
                self._start_z = _z_of(self._call("franka", "status"))
            except RigRefused:
                self._start_z = None
        if self._start_z is None:
            start = self.config.get("sim.start") or [0.0, 0.0, 0.26]
            self._start_z = float(start[2])
        return self._start_z

    def record(self, duration_s: float, cancel: threading.Event | None = None) -> Readings:
        # not before the last motion ended (the close): the stream may lag behind the reply
        out = self.recorder.record(duration_s, self.stream_timeout, cancel or self.cancel,
                                   not_before=self._t_command)
        if out is None:
            raise RigUnavailable("reskin", f"no readings for {self.stream_timeout:g} s")
        return out

    def stop(self) -> None:
        """Stop the arm and open the gripper, on connections of their own."""
        from hw_daemons.commands import CommandFailed
        from hw_daemons.protocol import BUSY

        errors = []
        for daemon, cmd in (("franka", "stop"), ("delta", "open")):
            # The gripper's firmware finishes a move before it reads the next one, so an
            # open sent during a close answers "busy": keep asking until the close is done.
            deadline = time.monotonic() + self.GRIPPER_BUSY_WAIT_S
            while True:
                try:
                    self._stop_clients[daemon].call(cmd)
                except CommandFailed as exc:
                    if exc.code == BUSY and time.monotonic() < deadline:
                        time.sleep(0.05)
                        continue
                    errors.append(f"{daemon}.{cmd}: {exc}")
                except Exception as exc:  # keep going: opening the gripper matters too
                    errors.append(f"{daemon}.{cmd}: {exc}")
                break
        if errors:
            raise RigUnavailable("franka" if "franka" in errors[0] else "delta", "; ".join(errors))

    # ------------------------------------------------------------ simulator only

    def set_cloth(self, cloth: str | None = None) -> None:
        if not self.simulated:
            raise NotSimulated("set_cloth needs the simulator; the operator lays the cloth by hand")
        self._call("world", "reset_stack", cloth=cloth)

    def ground_truth(self) -> dict:
        if not self.simulated:
            raise NotSimulated("ground truth exists only in the simulator")
        return self._call("world", "ground_truth")

    def health(self) -> list[DaemonState]:
        return [DaemonState(row["daemon"], row["liveness"], str(row.get("state", "")),
                            {k: v for k, v in row.items() if k not in ("daemon", "liveness")})
                for row in self.liveness.table()]

    def close(self) -> None:
        self.recorder.stop()
        clients = list(self._clients.values()) + list(self._stop_clients.values())
        # a client still waiting on a dead daemon holds its lock: close in the background
        threading.Thread(target=lambda: [c.close() for c in clients], daemon=True).start()


def _world_answers(config) -> bool:
    """True when the simulator's ``world`` daemon answers (the daemons run with ``--sim``)."""
    from hw_daemons.commands import CommandClient

    try:
        with CommandClient(config.endpoint("world", "cmd"), timeout=0.5, retries=1,
                           name="world") as client:
            client.call("ping")
        return True
    except Exception:
        return False


def _z_of(result: dict | None) -> float | None:
    """The end effector's z from a franka reply (``z``, ``position`` or ``pose``)."""
    if not result:
        return None
    if isinstance(result.get("arm"), dict):  # the franka daemon's status
        return _z_of(result["arm"])
    if "z" in result:
        return float(result["z"])
    for key in ("position", "ee_position", "pose"):
        value = result.get(key)
        if isinstance(value, (list, tuple)) and len(value) >= 3:
            return float(value[2])
        if isinstance(value, dict) and "z" in value:
            return float(value["z"])
    return None
