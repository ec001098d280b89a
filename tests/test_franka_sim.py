"""The simulated arm: realistic motion timing in simulated time, world updates, stop, reflexes."""

import threading

import pytest

from hw_daemons.franka.backend import ArmError
from hw_daemons.franka.sim import SimArm, trapezoid_duration, trapezoid_position
from hw_daemons.world.clock import ManualClock


class RecordingWorld:
    def __init__(self, clock=None):
        self.clock = clock or ManualClock()
        self.positions = []

    def set_ee_position(self, x, y, z):
        self.positions.append((self.clock.now(), (x, y, z)))


def test_trapezoid_profile_shape():
    assert trapezoid_duration(0.04, 0.075, 0.3) == pytest.approx(0.04 / 0.075 + 0.075 / 0.3)
    assert trapezoid_duration(0.001, 0.075, 0.3) == pytest.approx(2 * (0.001 / 0.3) ** 0.5)  # triangular
    total = trapezoid_duration(0.04, 0.075, 0.3)
    samples = [trapezoid_position(total * i / 100, 0.04, 0.075, 0.3) for i in range(101)]
    assert samples[0] == 0 and samples[-1] == pytest.approx(0.04)
    assert all(b >= a for a, b in zip(samples, samples[1:]))                       # never goes back
    speeds = [(b - a) / (total / 100) for a, b in zip(samples, samples[1:])]
    assert max(speeds) == pytest.approx(0.075, rel=0.02)                             # cruise speed capped


def test_slide_takes_realistic_sim_time_and_reports_positions():
    world = RecordingWorld()
    arm = SimArm(world=world, start=(0.45, 0.0, 0.26))
    arm.connect()
    t0 = world.clock.now()
    assert arm.move_relative(0.04, 0.0, 0.0, speed=0.1) is True
    elapsed = world.clock.now() - t0
    # 4 cm at factor 0.1: ~0.05-0.1 m/s cruise, so between 0.4 and 1.2 s.
    assert 0.4 <= elapsed <= 1.2
    assert arm.pose() == pytest.approx([0.49, 0.0, 0.26])
    moving = [p for p in world.positions if p[0] > t0]
    assert moving[-1][1] == pytest.approx((0.49, 0.0, 0.26))
    assert len(moving) / elapsed >= 50                                               # >= 50 Hz of sim time
    gaps = [b[0] - a[0] for a, b in zip(moving, moving[1:])]
    assert max(gaps) <= 0.02 + 1e-9


def test_faster_dynamics_factor_moves_faster():
    times = []
    for speed in (0.05, 0.2):
        clock = ManualClock()
        arm = SimArm(clock=clock)
        arm.connect()
        arm.move_relative(0.0, 0.0, -0.02, speed=speed)
        times.append(clock.now())
    assert times[0] > 2 * times[1]


def test_works_without_a_world():
    arm = SimArm(clock=ManualClock(), start=(0.4, 0.1, 0.3))
    arm.connect()
    arm.move_relative(0.0, 0.01, -0.02, 0.1)
    assert arm.pose() == pytest.approx([0.4, 0.11, 0.28])
    arm.move_to_start(0.1)
    assert arm.pose() == pytest.approx([0.4, 0.1, 0.3])


class StopAtClock(ManualClock):
    """A manual clock that presses stop on the arm when sim time passes ``at``."""

    def __init__(self, at):
        super().__init__()
        self.at, self.arm = at, None

    def sleep(self, dt):
        super().sleep(dt)
        if self.arm is not None and self.now() >= self.at:
            self.arm.stop()


def test_stop_halts_mid_motion_and_the_next_motion_runs():
    clock = StopAtClock(at=0.3)
    world = RecordingWorld(clock)
    arm = SimArm(world=world, clock=clock, start=(0.45, 0.0, 0.26))
    clock.arm = arm
    arm.connect()
    assert arm.move_relative(0.1, 0.0, 0.0, speed=0.1) is False
    x = arm.pose()[0]
    assert 0.45 < x < 0.55 and not arm.moving
    assert world.positions[-1][1][0] == x                         # the world saw where it stopped
    assert clock.now() == pytest.approx(0.3, abs=0.011)           # within one update of the stop
    clock.arm = None
    assert arm.move_relative(0.01, 0.0, 0.0, speed=0.1) is True   # the backend itself does not latch
    assert arm.pose()[0] == pytest.approx(x + 0.01)


def test_a_set_halt_event_means_no_motion():
    arm = SimArm(clock=ManualClock())
    arm.connect()
    halt = threading.Event()
    halt.set()
    before = arm.pose()
    assert arm.move_relative(0.0, 0.0, -0.02, 0.1, halt=halt) is False
    assert arm.move_to_start(0.1, halt=halt) is False
    assert arm.pose() == before


def test_stop_from_another_thread_with_a_real_clock():
    arm = SimArm()                                    # real monotonic time
    arm.connect()
    result = {}
    t = threading.Thread(target=lambda: result.setdefault("done", arm.move_relative(0.0, 0.0, -0.1, 0.1)))
    t.start()
    while not arm.moving:
        pass
    arm.stop()
    t.join(timeout=2)
    assert result["done"] is False and not t.is_alive()
    assert arm.pose()[2] > 0.16


def test_reflex_raises_and_needs_recover():
    arm = SimArm(clock=ManualClock())
    arm.connect()
    arm.inject_reflex(after_m=0.01)
    with pytest.raises(ArmError, match="reflex"):
        arm.move_relative(0.0, 0.0, -0.03, 0.1)
    assert arm.pose()[2] == pytest.approx(0.25)
    with pytest.raises(ArmError, match="recover first"):
        arm.move_relative(0.0, 0.0, -0.01, 0.1)
    arm.recover()
    assert arm.move_relative(0.0, 0.0, -0.01, 0.1) is True
