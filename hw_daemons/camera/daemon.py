"""The camera daemon: every frame on the ``camera`` stream.

Backends (``[daemons.camera] backend``):

* ``"opencv"`` -- :class:`~hw_daemons.camera.opencv_camera.OpenCVCamera` on
  ``device`` at ``width`` x ``height`` and ``fps`` (needs the ``camera``
  extra); timestamps are arrival times on the monotonic clock;
* ``"sim"`` -- :class:`~hw_daemons.camera.sim.SimulatedCamera` looking at
  the simulated world, ``sim_fps`` frames per simulated second, on the
  world's clock.

Stream ``camera`` (docs/architecture.md, "The camera frame"): arrays
``frame`` (n, h, w, 3) uint8 RGB, ``t_mono`` / ``t_wall`` (n,) float64;
fields ``n``, ``first_index`` (index of the batch's first frame since the
daemon started) and ``size`` ([w, h]). Usually one frame a message; several
when the daemon polls late.

Heartbeat counters: ``frames`` = frames delivered, ``drops`` = frames lost
(a simulated camera that fell behind, a real one whose frames were not
collected in time); ``health`` has ``failed_reads``, ``disconnects``,
``reconnects``.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from ..daemon import Daemon, DeviceError, RealClock, command
from .opencv_camera import CameraUnavailable, OpenCVCamera
from .sim import SimulatedCamera

__all__ = ["CameraDaemon", "build"]

#: A simulated camera renders at most this many frames a poll; frames due beyond
#: that are dropped (and counted), as a real camera drops what nobody collects.
MAX_SIM_BATCH = 8


class CameraDaemon(Daemon):
    """Publishes a camera's frames; see the module docstring.

    Parameters
    ----------
    source : OpenCVCamera or SimulatedCamera
    pub_endpoint, cmd_endpoint : str
    name : str
        Daemon name (heartbeat topic ``hb.<name>``).
    """

    topic = "camera"
    stream_hwm = 60   # frames queued per subscriber that does not read: 2 s at 30 fps, ~55 MB at 640x480

    def __init__(self, source, pub_endpoint: str, cmd_endpoint: str, name: str = "camera"):
        if isinstance(source, SimulatedCamera):
            clock = source.clock
            device = f"simulated webcam ({source.width}x{source.height} at {source.fps:g} fps, seed {source.seed})"
            self.poll_idle_s = min(0.005, 0.5 / source.fps)
        elif isinstance(source, OpenCVCamera):
            clock = RealClock()
            device = f"{source.device} (OpenCV, {source.width}x{source.height} at {source.fps:g} fps asked)"
        else:
            raise TypeError(f"CameraDaemon source must be OpenCVCamera or SimulatedCamera, "
                            f"got {type(source).__name__}")
        super().__init__(name, pub_endpoint, cmd_endpoint, clock=clock, device=device)
        self.source = source
        self.streaming = threading.Event()
        self.streaming.set()
        self.index = 0  # frames delivered since start
        self.health = {"failed_reads": 0, "disconnects": 0, "reconnects": 0}

    # -- device ------------------------------------------------------------

    def open(self) -> None:
        if isinstance(self.source, OpenCVCamera):
            try:
                self.source.connect()
            except CameraUnavailable as exc:
                raise DeviceError(str(exc)) from None
        else:
            self.source.skip_to_now()

    def close(self) -> None:
        if isinstance(self.source, OpenCVCamera):
            self.source.disconnect()

    def poll(self) -> bool:
        if isinstance(self.source, SimulatedCamera):
            frames, t_mono, t_wall = self._read_sim()
        else:
            frames, t_mono, t_wall = self._read_opencv()
        if len(frames) == 0:
            return isinstance(self.source, OpenCVCamera)  # read() already waited
        first = self.index
        self.index += len(frames)
        self.counters["frames"] += len(frames)
        if self.streaming.is_set():
            h, w = frames.shape[1:3]
            self.publish({"frame": frames, "t_mono": t_mono, "t_wall": t_wall},
                         {"n": len(frames), "first_index": first, "size": [int(w), int(h)]},
                         t_mono=float(t_mono[-1]), t_wall=float(t_wall[-1]))
        return True

    def _read_sim(self):
        cam = self.source
        due = cam.due()
        if due > MAX_SIM_BATCH:  # behind: lose the oldest, render the newest
            cam.skip(due - MAX_SIM_BATCH)
            self.counters["drops"] += due - MAX_SIM_BATCH
        batch = cam.read(min(due, MAX_SIM_BATCH))
        # wall time of a frame: now, minus how long ago (in clock seconds) it was due
        return batch.frames, batch.t, time.time() + (batch.t - self.clock.now())

    def _read_opencv(self):
        cam = self.source
        got = cam.read(timeout=0.01)
        self.counters["drops"] = cam.dropped
        self.health.update(failed_reads=cam.failures, disconnects=cam.disconnects, reconnects=cam.reconnects)
        if cam.state == "device_gone" and self.state != "device_gone":
            self.state = "device_gone"
            self.error(cam.last_error or f"camera {cam.device} gone")
        elif cam.state == "running" and self.state == "device_gone":
            self.state = "running"
            self.log.info("camera %s back", cam.device)
        if not got:
            return np.zeros((0, 0, 0, 3), np.uint8), np.zeros(0), np.zeros(0)
        # one message holds frames of one size (a camera that changed mode sends the rest next poll)
        shape = got[0][0].shape
        same = [g for g in got if g[0].shape == shape]
        if len(same) < len(got):
            self.counters["drops"] += len(got) - len(same)
        return (np.stack([g[0] for g in same]), np.array([g[1] for g in same], np.float64),
                np.array([g[2] for g in same], np.float64))

    def status(self) -> dict:
        src = self.source
        out = {"streaming": self.streaming.is_set(), "index": self.index,
               "backend": "sim" if isinstance(src, SimulatedCamera) else "opencv",
               "size": [src.width, src.height]}
        if isinstance(src, SimulatedCamera):
            out["fps"] = src.fps
        else:
            out.update(fps=src.fps, actual=src.actual)
        return out

    # -- commands ----------------------------------------------------------

    @command(immediate=True)
    def cmd_start(self) -> dict:
        """Publish frames (the default at start-up)."""
        self.streaming.set()
        return {"streaming": True, "index": self.index}

    @command(immediate=True)
    def cmd_stop(self) -> dict:
        """Stop publishing frames (the camera is still read)."""
        self.streaming.clear()
        return {"streaming": False, "index": self.index}


def build(config, world=None) -> CameraDaemon:
    """The camera daemon as ``[daemons.camera]`` configures it.

    ``backend = "sim"`` looks at the shared simulated ``world`` (and runs on
    its clock); ``"opencv"`` opens ``device``.
    """
    sect = config.section("daemons.camera")
    backend = sect.get("backend", "sim")
    width, height = int(sect["width"]), int(sect["height"])
    for key, value, lo, hi in (("width", width, 16, 4096), ("height", height, 16, 4096)):
        if not lo <= value <= hi:
            raise ValueError(f"config daemons.camera.{key} = {value} should be {lo}..{hi} px")
    pub, cmd = config["daemons.camera.pub"], config["daemons.camera.cmd"]
    if backend == "sim":
        if world is None:
            raise ValueError("config daemons.camera.backend = 'sim' needs the simulated world")
        fps = float(sect["sim_fps"])
        if not 0 < fps <= 1000:
            raise ValueError(f"config daemons.camera.sim_fps = {fps} should be in (0, 1000]")
        cam = SimulatedCamera(world, seed=int(config.get("sim.seed", 0) or 0), width=width, height=height,
                              fps=fps)
        return CameraDaemon(cam, pub, cmd)
    if backend == "opencv":
        fps = float(sect["fps"])
        if not 0 < fps <= 1000:
            raise ValueError(f"config daemons.camera.fps = {fps} should be in (0, 1000]")
        if not str(sect["device"]).strip():
            raise ValueError("config daemons.camera.device is empty: set /dev/v4l/by-id/... or an index like \"0\"")
        return CameraDaemon(OpenCVCamera(sect["device"], width, height, fps), pub, cmd)
    raise ValueError(f"config daemons.camera.backend must be 'sim' or 'opencv', got {backend!r}")
