"""A simulated mini-Delta: no serial port, moves take real gripper time on the world's clock.

The actuators are taken to travel at 1.5 cm/s (an assumption, not a
measurement: it makes an open -> pinch move, about 6 mm of stroke, take
~0.45 s with settling, as the real gripper's close does); the simulation sleeps that long on the world's clock and tells the
world when the fingers have closed (which decides what is pinched) or begin
to open (which releases it).
"""

from __future__ import annotations

import threading
from collections.abc import Sequence

from ..daemon import RealClock
from .driver import GripperGone
from .kinematics import inverse, open_fingertips
from .protocol import clip_strokes


class SimDelta:
    """The gripper backend without hardware; same interface as ``DeltaSerial``.

    Parameters
    ----------
    world : World or None
        Told ``set_gripper_closed(True)`` when a pinch completes and
        ``set_gripper_closed(False)`` when an opening starts. ``None``: alone.
    clock : object with ``now()``/``sleep(dt)``, optional
        Defaults to the world's clock, else real monotonic time.
    actuator_speed_m_s : float
        Stroke speed of the actuators.
    settle_s : float
        Time the PI loops take to settle within the firmware's threshold.
    """

    def __init__(self, world=None, clock=None, actuator_speed_m_s: float = 0.015,
                 settle_s: float = 0.05) -> None:
        if actuator_speed_m_s <= 0:
            raise ValueError(f"actuator_speed_m_s must be > 0, got {actuator_speed_m_s!r}")
        self.world = world
        self.clock = clock or (world.clock if world is not None else RealClock())
        self.actuator_speed_m_s = actuator_speed_m_s
        self.settle_s = settle_s
        self.strokes = inverse(open_fingertips())
        self.acks = 0
        self.garbage_bytes = 0
        self.late_acks = self.resyncs = self.stray_acks = 0   # as DeltaSerial's; always 0 here
        self._connected = False
        self._lock = threading.Lock()

    @property
    def description(self) -> str:
        return "simulated mini-Delta"

    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        self._connected = True

    def disconnect(self) -> None:
        self._connected = False

    def move_duration(self, strokes: Sequence[float]) -> float:
        """Simulated seconds to move from the current strokes to ``strokes``."""
        travel = max(abs(a - b) for a, b in zip(clip_strokes(strokes), self.strokes))
        return travel / self.actuator_speed_m_s + self.settle_s

    def send_strokes(self, strokes: Sequence[float], pinch: bool | None = None) -> None:
        """Move to ``strokes`` (m), taking the gripper's time; ``pinch`` tells the world.

        A NaN or infinite stroke raises ``DeltaProtocolError``, as on the real gripper.
        """
        if not self._connected:
            raise GripperGone("the simulated gripper is not connected")
        target = clip_strokes(strokes)
        with self._lock:
            if pinch is False and self.world is not None:
                self.world.set_gripper_closed(False)   # releasing starts with the motion
            self.clock.sleep(self.move_duration(target))
            self.strokes = target
            if pinch is True and self.world is not None:
                self.world.set_gripper_closed(True)    # the pinch happens when the fingers meet
            self.acks += 1
