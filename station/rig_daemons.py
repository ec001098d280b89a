"""The rig over the wire: the franka, delta and reskin daemons (and ``world`` in the simulator).

``DaemonRig`` sends each command to its daemon and waits for the reply in a
helper thread, so the caller's ``cancel`` token or a heartbeat going ``gone``
ends the wait at once. Readings come from the recorder's ring buffer
(``station.recorder``), fed by a subscriber thread; heartbeats feed the
rig's ``Liveness``, which ``wait_ready`` and ``health`` read. When the
camera daemon is enabled, its frames come from a ``FrameRecorder`` on a
subscriber (and thread) of their own, so 0.9 MB frames never hold up the
skin's readings.
"""

from __future__ import annotations

import threading
import time
from typing import Callable

from station.recorder import FrameRecorder, Recorder
from station.rig import (DaemonState, Frames, NotSimulated, Readings, Rig, RigInterrupted, RigRefused,
                         RigUnavailable)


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
    simulated : bool, optional
        Whether the daemons run the simulated world; by default the rig asks
        the ``world`` daemon (it answers only when the daemons run ``--sim``).

    Every command runs in a helper thread while the caller waits, so a set
    ``cancel`` token or a heartbeat going ``gone`` ends the wait at once
    (``RigInterrupted`` / ``RigUnavailable``); ``stop()`` uses its own
    connections and may be called from any thread.
    """

    GRIPPER_BUSY_WAIT_S = 5.0   # longer than any gripper move: the firmware converges in < 2 s

    DEVICES = ("franka", "delta", "reskin")
    #: Optional: enabled in the config, it films every grasp (the image methods need it).
    CAMERA = "camera"
    CAMERA_QUEUE = 100          # camera messages the subscriber may queue

    def __init__(self, config, motion_timeout: float = 20.0, stream_timeout: float = 2.0,
                 keep_s: float = 30.0, simulated: bool | None = None):
        from hw_daemons.auth import client_keys
        from hw_daemons.commands import CommandClient
        from hw_daemons.heartbeat import Liveness
        from hw_daemons.streams import Subscriber

        self.config = config
        keys = client_keys(config)   # CurveZMQ to daemons on another machine (None on loopback)
        self.simulated = _world_answers(config) if simulated is None else bool(simulated)
        self.motion_timeout = motion_timeout
        self.stream_timeout = stream_timeout
        names = [n for n in config.daemons if n in self.DEVICES + (self.CAMERA,)]
        if self.simulated:
            names.append("world")
        missing = [n for n in self.DEVICES if n not in names]
        if missing:
            raise ValueError(f"DaemonRig needs the {', '.join(missing)} daemon(s); "
                             "they are disabled in the config")
        self.daemons = tuple(names)
        self._clients = {n: CommandClient(config.endpoint(n, "cmd"), timeout=2.0, retries=2, name=n,
                                          keys=keys) for n in names}
        self._stop_clients = {n: CommandClient(config.endpoint(n, "cmd"), timeout=1.0, retries=1,
                                               name=n, keys=keys) for n in ("franka", "delta")}
        self.liveness = Liveness(names)
        sub = Subscriber([config.endpoint(n, "pub") for n in names], ["reskin"],
                         prefix_topics=["hb."], keys=keys)
        self.recorder = Recorder(keep_s=keep_s, subscriber=sub, liveness=self.liveness).start()
        self.has_camera = self.CAMERA in names
        self.camera: FrameRecorder | None = None
        if self.has_camera:   # the camera's heartbeats come in on the skin's subscriber above
            # at most ~2 s of frames queued (0.9 MB each), like the camera daemon's send queue:
            # a station that falls behind loses frames (counted in ``missed``), not memory
            cam = Subscriber([config.endpoint(self.CAMERA, "pub")], ["camera"], keys=keys,
                             hwm=self.CAMERA_QUEUE)
            self.camera = FrameRecorder(subscriber=cam).start()
        self._start_z: float | None = None
        self._t_command: float | None = None
        self._created = time.monotonic()

    # ------------------------------------------------------------ readiness

    def wait_ready(self, timeout: float, *, give_up: Callable[[], bool] | None = None,
                   silent_after: float | None = None) -> list[str]:
        """Wait until every daemon's heartbeat is heard alive; return the names still not alive.

        Parameters
        ----------
        timeout : float
            Real seconds to wait at most.
        give_up : callable, optional
            Checked between looks; True ends the wait (e.g. the daemons' process exited).
        silent_after : float, optional
            End early when not one heartbeat was heard this long (nothing is running).
        """
        start = time.monotonic()
        while True:
            states = {d.name: d.liveness for d in self.health()}
            missing = [n for n in self.daemons if states.get(n) != "alive"]
            waited = time.monotonic() - start
            if not missing or waited >= timeout or (give_up is not None and give_up()):
                return missing
            if silent_after is not None and waited > silent_after and len(missing) == len(self.daemons):
                return missing
            time.sleep(0.1)

    def stop_latched(self) -> bool:
        arm = (self.liveness.daemons["franka"].status or {}).get("arm") or {}
        return arm.get("state") == "stopped"

    # ------------------------------------------------------------ commands

    def _call(self, daemon: str, cmd: str, timeout: float = 5.0,
              cancel: threading.Event | None = None, **args) -> dict:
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
            if cancel is not None and cancel.is_set():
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

    def start_pose(self, cancel: threading.Event | None = None) -> None:
        result = self._call("franka", "start_pose", timeout=self.motion_timeout, cancel=cancel)
        if result.get("stopped"):
            raise RigInterrupted("the arm was stopped on its way to the start pose")
        z = _z_of(result)
        if z is not None:
            self._start_z = z

    def move(self, dx: float, dy: float, dz: float, cancel: threading.Event | None = None) -> None:
        result = self._call("franka", "move", timeout=self.motion_timeout, cancel=cancel,
                            dx=float(dx), dy=float(dy), dz=float(dz))
        if result.get("stopped"):
            raise RigInterrupted("the arm was stopped during the move")

    def recover(self, cancel: threading.Event | None = None) -> None:
        self._call("franka", "recover", cancel=cancel)

    def close_gripper(self, cancel: threading.Event | None = None) -> None:
        self._call("delta", "close", timeout=self.motion_timeout, cancel=cancel)

    def open_gripper(self, cancel: threading.Event | None = None) -> None:
        self._call("delta", "open", timeout=self.motion_timeout, cancel=cancel)

    def start_z(self) -> float:
        if self._start_z is None:
            try:
                self._start_z = _z_of(self._call("franka", "status"))
            except RigRefused:
                self._start_z = None
        if self._start_z is None:
            self._start_z = float(self.config.sim.start[2])
        return self._start_z

    def record(self, duration_s: float, cancel: threading.Event | None = None) -> Readings:
        # not before the last motion ended (the close): the stream may lag behind the reply
        out = self.recorder.record(duration_s, self.stream_timeout, cancel,
                                   not_before=self._t_command)
        if out is None:
            raise RigUnavailable("reskin", f"no readings for {self.stream_timeout:g} s")
        return out

    def frames(self, window: Readings, keep: int | None = None,
               cancel: threading.Event | None = None) -> Frames | None:
        if self.camera is None:
            return None
        return self.camera.frames(window.t_start, window.t_end, self.stream_timeout, cancel).spaced(keep)

    def watch_frames(self, callback):
        if self.camera is None:
            return lambda: None
        return self.camera.watch(callback)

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

    def set_cloth(self, cloth: str | None = None, cancel: threading.Event | None = None) -> None:
        if not self.simulated:
            raise NotSimulated("set_cloth needs the simulator; the operator lays the cloth by hand")
        self._call("world", "reset_stack", cancel=cancel, cloth=cloth)

    def ground_truth(self, cancel: threading.Event | None = None) -> dict:
        if not self.simulated:
            raise NotSimulated("ground truth exists only in the simulator")
        return self._call("world", "ground_truth", cancel=cancel)

    def health(self) -> list[DaemonState]:
        return [DaemonState(row["daemon"], row["liveness"], str(row.get("state", "")),
                            {k: v for k, v in row.items() if k not in ("daemon", "liveness")})
                for row in self.liveness.table()]

    def close(self) -> None:
        self.recorder.stop()
        if self.camera is not None:
            self.camera.stop()
        clients = list(self._clients.values()) + list(self._stop_clients.values())
        # a client still waiting on a dead daemon holds its lock: close in the background
        threading.Thread(target=lambda: [c.close() for c in clients], daemon=True).start()


def _world_answers(config) -> bool:
    """True when the simulator's ``world`` daemon answers (the daemons run with ``--sim``)."""
    from hw_daemons.auth import client_keys
    from hw_daemons.commands import CommandClient

    try:
        with CommandClient(config.endpoint("world", "cmd"), timeout=0.5, retries=1,
                           name="world", keys=client_keys(config)) as client:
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
