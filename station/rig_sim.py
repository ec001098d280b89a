"""The simulated rig, in-process: the world, arm, gripper and skin on one manual clock.

No daemons, no sockets, no sleeping: every motion advances a ``ManualClock``
by the time the real device would take, so large simulation studies run much
faster than real time. The pieces are the same simulated backends the
daemons use (``hw_daemons.franka.sim.SimArm``, ``hw_daemons.delta.sim.SimDelta``,
``hw_daemons.reskin.sim.SimulatedSkin``) sharing one ``hw_daemons.world.World``,
and the arm is built by the arm daemon's own builder
(``hw_daemons.franka.daemon.build_arm``): the same ``SafetyLimits``, stop
latch and longest move hold in a study as over the wire. The camera is the
camera daemon's renderer (``hw_daemons.camera.render``) at its ``sim_fps`` on
the same clock: while a window is recorded, the frames due in it are taken
(what the camera sees then); they are drawn only when someone watches or asks
for them, so a study without image methods pays nothing for its camera.
"""

from __future__ import annotations

import threading

import numpy as np

from hw_daemons.config import as_config
from station.rig import DaemonState, Frames, Readings, Rig, RigInterrupted, RigRefused, spaced_indices

# where the readings' wall time starts (an arbitrary fixed epoch keeps runs reproducible)
_T_WALL0 = 1.7e9
_CHUNK_S = 0.05  # the skin reads the world's contact this often while recording


class SimRig(Rig):
    """The simulated lab without daemons, for studies and tests.

    Parameters
    ----------
    seed : int
        Seeds the world (stack, grasps, tactile patterns) and the skin's noise.
    cloth : str
        The first stack's cloth.
    config : hw_daemons.config.Config or a dict of its sections, optional (default: the defaults)
        ``[sim] start``, ``[limits]``, the arm's speed (``daemons.franka.speed``,
        ``sim_max_velocity``, ``sim_max_acceleration``) and the gripper's
        (``daemons.delta.sim_actuator_speed_m_s``, ``sim_settle_s``); the arm
        and gripper are simulated whatever their ``backend`` says.
    board : {1, 2, 3}
        Which real ReSkin board's baselines the skin has.
    arm_rate_hz : float
        Pose updates per simulated second while the arm moves (SimArm's
        minimum, 50, by default: the world interpolates the edge crossing
        exactly, so more updates only cost time); replaces ``sim_rate_hz``.
    camera : bool
        Film the grasps (``[daemons.camera]``: ``width`` x ``height`` at ``sim_fps``). Off by
        default: an in-process rig films only when asked (a study with image methods, the image
        bootstrap), since every filmed episode and attempt keeps its frames beside a log on disk.

    A motion outside the limits is refused (``RigRefused``, the arm does not
    move), as the daemon refuses it; after ``stop()`` every motion is refused
    until ``recover()``.
    """

    simulated = True

    def __init__(self, seed: int = 0, cloth: str = "gray_towel", config=None, board: int = 1,
                 arm_rate_hz: float = 50.0, camera: bool = False):
        from hw_daemons.delta.kinematics import close_fingertips, inverse, open_fingertips
        from hw_daemons.delta.sim import SimDelta
        from hw_daemons.franka.daemon import build_arm
        from hw_daemons.reskin.sim import SimulatedSkin
        from hw_daemons.world import ManualClock, World

        cfg = as_config(config)      # the defaults live there, once
        cfg = as_config(cfg.to_dict())   # a copy: the arm and gripper simulated, the rate ours
        for key, value in (("daemons.franka.backend", "sim"), ("daemons.delta.backend", "sim"),
                           ("daemons.franka.sim_rate_hz", float(arm_rate_hz))):
            cfg.set(key, value, where="SimRig")
        grip_cfg = cfg.daemon("delta")
        self.seed = int(seed)
        self.clock = ManualClock()
        start = cfg.sim.start
        self.world = World(seed=self.seed, cloth=cloth, clock=self.clock, start=start)
        # SafeArm: the daemon's limits and stop latch; no watchdog thread on the manual clock
        self.arm = build_arm(cfg, self.world, watch_s=None)
        self.gripper = SimDelta(self.world, actuator_speed_m_s=grip_cfg.sim_actuator_speed_m_s,
                                settle_s=grip_cfg.sim_settle_s)
        push, tip_z = grip_cfg.push_cm, grip_cfg.fingertip_z_cm
        self._open_strokes = inverse(open_fingertips(push, tip_z))
        self._close_strokes = inverse(close_fingertips(push, tip_z))
        self.skin = SimulatedSkin(seed=self.seed, board=board, contact=self.world.tactile_delta,
                                  clock=self.clock)
        self.arm.backend.connect()
        self.gripper.connect()
        self._start = start
        self._lock = threading.Lock()
        self.stops = 0
        cam = cfg.daemon("camera")
        self.has_camera = bool(camera)
        self.camera = _SimCamera(self.world, cam.width, cam.height, cam.sim_fps, self.seed) \
            if self.has_camera else None

    # ------------------------------------------------------------ motion

    def start_pose(self, cancel: threading.Event | None = None) -> None:
        if not self._arm("start_pose", self.arm.move_to_start):
            raise RigInterrupted("the arm was stopped on its way to the start pose")

    def move(self, dx: float, dy: float, dz: float, cancel: threading.Event | None = None) -> None:
        if not self._arm("move", lambda: self.arm.move_relative(float(dx), float(dy), float(dz))):
            raise RigInterrupted("the arm was stopped during the move")

    def _arm(self, cmd: str, motion) -> bool:
        """Run a SafeArm motion; its refusals and errors as the daemon would reply them."""
        from hw_daemons.franka.backend import ArmError, LimitViolation

        try:
            return motion().completed
        except LimitViolation as exc:
            raise RigRefused("franka", "refused", f"{cmd}: {exc}") from None
        except ArmError as exc:
            raise RigRefused("franka", "device_error", f"{cmd}: {exc}") from None

    def close_gripper(self, cancel: threading.Event | None = None) -> None:
        self.gripper.send_strokes(self._close_strokes, pinch=True)

    def open_gripper(self, cancel: threading.Event | None = None) -> None:
        self.gripper.send_strokes(self._open_strokes, pinch=False)

    def start_z(self) -> float:
        return self._start[2]

    def recover(self, cancel: threading.Event | None = None) -> None:
        self.arm.recover()

    def stop(self) -> None:
        self.stops += 1
        self.arm.stop()
        self.gripper.send_strokes(self._open_strokes, pinch=False)

    # ------------------------------------------------------------ skin

    def record(self, duration_s: float, cancel: threading.Event | None = None) -> Readings:
        """Readings with ``now <= t < now + duration_s`` on the simulated clock."""
        with self._lock:
            t0 = self.clock.now()
            t1 = t0 + float(duration_s)
            # what streamed before now is no one's: skip it rather than synthesize it
            self.skin.index = max(self.skin.index, self._index_at(t0))
            end = self._index_at(t1)
            parts = []
            if self.camera is not None:
                self.camera.begin(t0, t1)
            while True:
                if cancel is not None and cancel.is_set():
                    raise RigInterrupted("recording cut short")
                t_chunk = self.clock.now()
                t = min(t_chunk + _CHUNK_S, t1)
                self.clock.advance(max(0.0, t - self.clock.now()))
                n = min(self._index_at(t) if t < t1 else end, end) - self.skin.index
                if n > 0:
                    parts.append(self.skin.read(n))
                if self.camera is not None:
                    self.camera.take(t_chunk, t)
                if t >= t1:
                    break
        if not parts:
            out = Readings.empty()
        else:
            frames = np.concatenate([p.readings for p in parts])
            t_mono = np.concatenate([p.t for p in parts])
            b = frames[:, [c for c in range(20) if c % 4 != 0]]
            temp = frames[:, ::4]
            out = Readings(np.ascontiguousarray(b), np.ascontiguousarray(temp), t_mono,
                           t_mono + _T_WALL0)
        out.t_start, out.t_end = t0, t1
        return out

    def frames(self, window: Readings, keep: int | None = None, cancel: threading.Event | None = None
               ) -> Frames | None:
        if self.camera is None:
            return None
        with self._lock:
            return self.camera.window(window.t_start, window.t_end, keep)

    def watch_frames(self, callback):
        if self.camera is None:
            return lambda: None
        return self.camera.watch(callback)

    def _index_at(self, t: float) -> int:
        """Index of the first reading at or after ``t`` (readings are at t0 + i / rate)."""
        return int(np.ceil((t - self.skin.t0) * self.skin.rate_hz - 1e-6))

    # ------------------------------------------------------------ the world

    def set_cloth(self, cloth: str | None = None, cancel: threading.Event | None = None) -> None:
        self.world.reset_stack(cloth)

    def ground_truth(self, cancel: threading.Event | None = None) -> dict:
        return self.world.ground_truth()

    def health(self) -> list[DaemonState]:
        return [DaemonState("sim", "alive", "running", {"sim_time": round(self.clock.now(), 3)})]


class _SimCamera:
    """The simulated webcam of ``SimRig``: frames at ``t = i / fps`` of the rig's clock.

    ``begin(t0, t1)`` opens a recorded window (the frames due before it are no one's),
    ``take(ta, tb)`` notes the frames due in ``[ta, tb)`` with what the camera sees at ``ta``
    (the world's ``CameraState``), drawn at once only for watchers; ``window`` draws the rest
    when asked. Frames are drawn in time order, each from the renderer's per-frame generator,
    so they do not depend on who asked first.
    """

    def __init__(self, world, width: int, height: int, fps: float, seed: int):
        from hw_daemons.camera.render import Renderer

        self.world, self.fps = world, float(fps)
        self.shape = (int(height), int(width))
        self.renderer = Renderer(int(width), int(height), seed=seed)
        self._rng = np.random.default_rng([int(seed), 0xCA3])
        self._watchers: list = []
        self._t0 = self._t1 = float("nan")
        self._due: list[tuple[object, np.ndarray]] = []   # (state, times) of the window, in order
        self._drawn: dict[float, np.ndarray] = {}

    def _first_at_or_after(self, t: float) -> int:
        return int(np.ceil(t * self.fps - 1e-6))

    def begin(self, t0: float, t1: float) -> None:
        self._t0, self._t1 = t0, t1
        self._due, self._drawn = [], {}

    def take(self, ta: float, tb: float) -> None:
        from hw_daemons.camera.render import CameraState

        i0, i1 = self._first_at_or_after(ta), self._first_at_or_after(min(tb, self._t1))
        i0 = max(i0, self._first_at_or_after(self._t0))
        if i1 <= i0:
            return
        times = np.arange(i0, i1) / self.fps
        state = CameraState.from_world(self.world)
        self._due.append((state, times))
        if self._watchers:
            frames = self._draw(state, times)
            for callback in list(self._watchers):
                callback(frames, times)

    def _draw(self, state, times: np.ndarray) -> np.ndarray:
        out = np.empty((len(times), *self.shape, 3), np.uint8)
        for i, t in enumerate(times):
            frame = self._drawn.get(float(t))
            if frame is None:
                frame = self._drawn[float(t)] = self.renderer.render(state, self._rng)
            out[i] = frame
        return out

    def window(self, t0: float, t1: float, keep: int | None) -> Frames:
        times = np.concatenate([t for _, t in self._due]) if self._due else np.zeros(0)
        states = [s for s, t in self._due for _ in t]
        inside = np.flatnonzero((times >= t0) & (times < t1))
        inside = inside[spaced_indices(len(inside), keep)]
        if not len(inside):
            return Frames.empty(self.shape)
        frames = np.stack([self._draw(states[i], times[i:i + 1])[0] for i in inside])
        return Frames(frames, times[inside].copy())

    def watch(self, callback):
        self._watchers.append(callback)

        def stop() -> None:
            if callback in self._watchers:
                self._watchers.remove(callback)
        return stop
