"""The world's clocks: manual for fast studies, scaled real time for the daemons."""

import threading

import pytest

from hw_daemons.world import ManualClock, SimClock


def test_manual_clock_moves_only_when_told():
    clock = ManualClock()
    assert clock.now() == 0.0
    clock.sleep(0.25)                      # sleeping advances at once
    assert clock.advance(0.5) == pytest.approx(0.75)
    assert clock.now() == pytest.approx(0.75)
    clock.sleep(-1.0)                      # a negative sleep is nothing
    assert clock.now() == pytest.approx(0.75)


def test_manual_clock_refuses_going_back():
    with pytest.raises(ValueError, match="dt must be >= 0"):
        ManualClock().advance(-0.1)


def test_manual_clock_is_safe_under_threads():
    clock = ManualClock()

    def tick():
        for _ in range(2000):
            clock.advance(0.001)

    threads = [threading.Thread(target=tick) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert clock.now() == pytest.approx(8.0)


def test_sim_clock_runs_at_its_speed():
    clock = SimClock(speed=50.0)
    t0 = clock.now()
    clock.sleep(0.5)                       # 10 ms of real time
    assert clock.now() - t0 >= 0.5


def test_sim_clock_needs_a_positive_speed():
    with pytest.raises(ValueError, match="speed must be > 0"):
        SimClock(speed=0)
