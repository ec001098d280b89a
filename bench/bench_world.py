"""How fast the simulated world answers: tactile_delta calls and whole grasps per second.

Usage: .venv/bin/python bench/bench_world.py
The ReSkin simulator calls ``tactile_delta`` once per read; a daemon at 400 Hz
in batches needs far less than the rate measured here.
"""

from __future__ import annotations

import platform
import time

from hw_daemons.world import ManualClock, World


def main() -> None:
    world = World(seed=0, clock=ManualClock())
    x, y, z = world.start
    world.set_ee_position(x, y, z)
    world.set_ee_position(x, y, 0.236)
    world.set_ee_position(x + 0.04, y, 0.236)
    world.set_gripper_closed(True)
    n = 20000
    t0 = time.perf_counter()
    for _ in range(n):
        world.clock.advance(0.0025)
        world.tactile_delta()
    dt = time.perf_counter() - t0
    print(f"tactile_delta: {n / dt:,.0f} calls/s ({dt / n * 1e6:.1f} µs each)")
    world.set_gripper_closed(False)
    m = 2000
    t0 = time.perf_counter()
    for _ in range(m):
        world.reset_stack()
        world.set_ee_position(x, y, z)
        world.set_ee_position(x, y, 0.236)
        world.set_ee_position(x + 0.04, y, 0.236)
        world.set_ee_position(x + 0.04, y, 0.256)
        world.set_gripper_closed(True)
        world.set_ee_position(x + 0.04, y, 0.296)
        world.ground_truth()
        world.set_gripper_closed(False)
    dt = time.perf_counter() - t0
    print(f"grasp (re-lay, 5 moves, close, lift, truth, open): {m / dt:,.0f} grasps/s "
          f"({dt / m * 1e3:.2f} ms each)")
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}")


if __name__ == "__main__":
    main()
