"""A simulated webcam: frames of the simulated world, on the world's clock.

Frames are due at ``t0 + i / fps`` of the clock, like the simulated ReSkin's
readings, so a simulation that runs faster than real time gets its frames
faster too. Each frame shows the world as it is when it is read
(``CameraState.from_world``), drawn by :class:`~hw_daemons.camera.render.Renderer`.
The default rate, 50 frames per simulated second, is the simulated ReSkin's
400 Hz divided by 8: the paper's webcam gave 7-8 times fewer samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..daemon import RealClock
from .render import CameraState, Renderer

__all__ = ["SimulatedCamera", "FrameBatch", "SIM_FPS"]

SIM_FPS = 50.0


@dataclass
class FrameBatch:
    """Frames from one ``read``: (n, h, w, 3) uint8 RGB and their times (n,) on the clock."""

    frames: np.ndarray
    t: np.ndarray

    def __len__(self) -> int:
        return len(self.frames)


class SimulatedCamera:
    """A webcam looking at a :class:`hw_daemons.world.World`.

    Parameters
    ----------
    world : World
        What it sees; its clock is the camera's unless ``clock`` is given.
    seed : int
        Seeds the renderer (light, camera offset per grasp) and the
        per-frame noise; the same seed and the same world give the same frames.
    width, height : int
        Frame size (px).
    fps : float
        Frames per second of the clock.
    clock : object with ``now()``, optional
    """

    def __init__(self, world, seed: int = 0, width: int = 640, height: int = 480,
                 fps: float = SIM_FPS, clock=None):
        if not fps > 0:
            raise ValueError(f"SimulatedCamera fps must be > 0, got {fps!r}")
        self.world = world
        self.seed, self.fps = int(seed), float(fps)
        self.width, self.height = int(width), int(height)
        self.clock = clock or getattr(world, "clock", None) or RealClock()
        self.renderer = Renderer(self.width, self.height, seed=self.seed)
        self._rng = np.random.default_rng([self.seed, 0xCA3])
        self.t0 = self.clock.now()
        self.index = 0  # index of the next frame since start

    def skip_to_now(self) -> None:
        """Forget the backlog: the next frame is due at the clock's now."""
        self.t0 = self.clock.now() - self.index / self.fps

    def due(self, until_t: float | None = None) -> int:
        """How many frames are due up to ``until_t`` (default: the clock's now)."""
        until_t = self.clock.now() if until_t is None else until_t
        last = int(np.floor((until_t - self.t0) * self.fps + 1e-9))
        return max(0, last + 1 - self.index)

    def skip(self, n: int) -> None:
        """Drop the next ``n`` frames unrendered (a camera that fell behind loses frames)."""
        self.index += max(0, int(n))

    def read(self, n: int | None = None, until_t: float | None = None) -> FrameBatch:
        """The next ``n`` frames (default: all due up to ``until_t`` / now), showing the world now."""
        if n is None:
            n = self.due(until_t)
        if n < 0:
            raise ValueError(f"SimulatedCamera.read: n must be >= 0, got {n}")
        t = self.t0 + (self.index + np.arange(n)) / self.fps
        self.index += n
        frames = np.empty((n, self.height, self.width, 3), np.uint8)
        if n:
            state = CameraState.from_world(self.world)
            for i in range(n):
                self.renderer.render(state, self._rng, out=frames[i])
        return FrameBatch(frames, t)
