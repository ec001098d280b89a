"""A simulated Franka: straight-line moves with a trapezoidal speed profile in the world's time.

Speeds scale with the dynamics factor like franky's: at factor 0.1 the
defaults give 0.075 m/s cruise and 0.3 m/s^2 acceleration, so the 4 cm slide
takes ~0.78 s. The end-effector position goes to ``world.set_ee_position`` at
``rate_hz`` of simulated time while moving; ``stop()`` from another thread
halts the arm where it is, within one update.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence

from ..daemon import RealClock
from .backend import ArmBackend, ArmError


def trapezoid_duration(distance: float, v_max: float, a_max: float) -> float:
    """Time (s) to travel ``distance`` from rest to rest under speed and acceleration caps."""
    if distance <= 0:
        return 0.0
    if distance <= v_max * v_max / a_max:      # never reaches cruise speed: triangular
        return 2.0 * math.sqrt(distance / a_max)
    return distance / v_max + v_max / a_max


def trapezoid_position(t: float, distance: float, v_max: float, a_max: float) -> float:
    """Distance covered at time ``t`` along the rest-to-rest profile."""
    total = trapezoid_duration(distance, v_max, a_max)
    if t <= 0 or distance <= 0:
        return 0.0
    if t >= total:
        return distance
    v_peak = min(v_max, math.sqrt(distance * a_max))
    t_acc = v_peak / a_max
    if t < t_acc:
        return 0.5 * a_max * t * t
    d_acc = 0.5 * v_peak * t_acc
    t_dec = total - t_acc
    if t <= t_dec:
        return d_acc + v_peak * (t - t_acc)
    r = total - t
    return distance - 0.5 * a_max * r * r


class SimArm(ArmBackend):
    """The arm backend without a robot.

    Parameters
    ----------
    world : World or None
        Gets ``set_ee_position(x, y, z)`` as the arm moves; ``None``: alone.
    clock : optional
        Defaults to the world's clock, else real monotonic time.
    start : sequence of 3 floats
        The start pose (m), where ``move_to_start`` goes (``[sim] start``).
    max_velocity, max_acceleration : float
        Cartesian cruise speed (m/s) and acceleration (m/s^2) at factor 1.0.
    rate_hz : float
        Pose updates per simulated second while moving (>= 50).
    """

    def __init__(self, world=None, clock=None, start: Sequence[float] = (0.45, 0.0, 0.26),
                 max_velocity: float = 0.75, max_acceleration: float = 3.0, rate_hz: float = 100.0) -> None:
        if not (math.isfinite(rate_hz) and rate_hz >= 50):
            raise ValueError(f"daemons.franka.sim_rate_hz = {rate_hz} must be >= 50 (the arm stream's rate)")
        for name, v in (("sim_max_velocity", max_velocity), ("sim_max_acceleration", max_acceleration)):
            if not (math.isfinite(v) and v > 0):   # NaN would make every motion endless
                raise ValueError(f"daemons.franka.{name} = {v} must be a finite number > 0")
        self.world = world
        self.clock = clock or (world.clock if world is not None else RealClock())
        self.start = [float(v) for v in start]
        self.max_velocity = max_velocity
        self.max_acceleration = max_acceleration
        self.dt = 1.0 / rate_hz
        self._pose = list(self.start)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._moving = False
        self._connected = False
        self._reflex_after: float | None = None
        self._in_error: str | None = None
        self.updates = 0

    description = "simulated Franka"

    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        self._connected = True
        self._report(self._pose)

    def disconnect(self) -> None:
        self.stop()
        self._connected = False

    @property
    def moving(self) -> bool:
        return self._moving

    def pose(self) -> list[float]:
        with self._lock:
            return list(self._pose)

    def inject_reflex(self, after_m: float = 0.0) -> None:
        """Make the next motion fail like a Franka reflex after ``after_m`` metres (for tests)."""
        self._reflex_after = after_m

    def _report(self, pose: list[float]) -> None:
        with self._lock:
            self._pose = pose
        self.updates += 1
        if self.world is not None:
            self.world.set_ee_position(*pose)

    def move_relative(self, dx: float, dy: float, dz: float, speed: float,
                      halt: threading.Event | None = None) -> bool:
        p = self.pose()
        return self._line_to([p[0] + dx, p[1] + dy, p[2] + dz], speed, halt)

    def move_to_start(self, speed: float, halt: threading.Event | None = None) -> bool:
        # The real arm does a joint motion; a straight line in the same time is enough here.
        return self._line_to(list(self.start), speed, halt)

    def _line_to(self, target: list[float], speed: float, halt: threading.Event | None) -> bool:
        if not self._connected:
            raise ArmError("the simulated arm is not connected")
        if self._in_error:
            raise ArmError(f"the arm is in error ({self._in_error}); recover first")
        self._stop.clear()   # a stop halts the motion it lands in, not the next one
        origin = self.pose()
        delta = [t - o for t, o in zip(target, origin)]
        distance = math.sqrt(sum(d * d for d in delta))
        v, a = self.max_velocity * speed, self.max_acceleration * speed
        total = trapezoid_duration(distance, v, a)
        reflex, self._reflex_after = self._reflex_after, None
        self._moving = True
        try:
            t0 = self.clock.now()
            while True:
                if self._stop.is_set() or (halt is not None and halt.is_set()):
                    return False
                self.clock.sleep(self.dt)
                # From the clock, not from counting steps: sleeps may overshoot.
                t = min(self.clock.now() - t0, total)
                s = trapezoid_position(t, distance, v, a)
                if reflex is not None and s >= reflex:
                    s = reflex
                if distance > 0:
                    self._report([o + d * s / distance for o, d in zip(origin, delta)])
                if reflex is not None and s >= reflex:
                    self._in_error = "cartesian_reflex (simulated)"
                    raise ArmError(f"motion aborted by a reflex: {self._in_error}")
                if t >= total:
                    return True
        finally:
            self._moving = False

    def stop(self) -> None:
        self._stop.set()

    def recover(self) -> None:
        self._in_error = None
