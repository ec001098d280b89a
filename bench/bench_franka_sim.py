"""The simulated arm: cost of simulated motion, and the arm stream's rate from the daemon.

    .venv/bin/python bench/bench_franka_sim.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hw_daemons.franka.daemon import FrankaDaemon  # noqa: E402
from hw_daemons.franka.sim import SimArm  # noqa: E402
from hw_daemons.ports import free_port  # noqa: E402
from hw_daemons.streams import Subscriber  # noqa: E402
from hw_daemons.world import ManualClock, SimClock, World  # noqa: E402


def motion_cost() -> None:
    world = World(seed=0, clock=ManualClock())
    arm = SimArm(world=world)
    arm.connect()
    t0 = time.perf_counter()
    for _ in range(20):                       # 20 attempts: down, slide, back, up
        for d in ((0, 0, -0.023), (0.04, 0, 0), (-0.04, 0, 0), (0, 0, 0.023)):
            arm.move_relative(*d, 0.1)
    cpu = time.perf_counter() - t0
    sim = world.clock.now()
    print(f"manual clock: {sim:.1f} s of simulated motion ({arm.updates} world updates) in {cpu:.3f} s "
          f"real: {sim / cpu:.0f}x real time")


def stream_rate(speed: float, seconds: float = 2.0) -> None:
    world = World(seed=0, clock=SimClock(speed=speed))
    pub, cmd = f"tcp://127.0.0.1:{free_port()}", f"tcp://127.0.0.1:{free_port()}"
    d = FrankaDaemon("franka", pub, cmd, SimArm(world=world), clock=world.clock)
    d.start()
    try:
        with Subscriber(pub, ["arm"]) as sub:
            sub.recv(timeout=3)
            n, t0, first, cpu0 = 0, time.monotonic(), None, time.process_time()
            while time.monotonic() - t0 < seconds:
                m = sub.recv(timeout=1)
                first = first or m
                n += 1
            span_sim = m.t_mono - first.t_mono
            cpu = (time.process_time() - cpu0) / seconds
        print(f"arm stream, SimClock speed {speed:g}: {n / seconds:.0f} msg/s real, "
              f"{(n - 1) / span_sim:.0f} msg per simulated s, gaps {sub.gaps}, "
              f"CPU {cpu:.0%} of a core (daemon + subscriber)")
    finally:
        d.stop()


if __name__ == "__main__":
    motion_cost()
    for speed in (1.0, 10.0):
        stream_rate(speed)
