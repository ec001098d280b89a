"""The simulated camera's cost: one frame, and the camera stream's CPU at the simulated rate.

    .venv/bin/python bench/bench_camera.py [--seconds 10] [--speeds 1 4]

Prints (docs/benchmarks.md, "Camera"):

1. the renderer, 640 x 480: a frame while nothing moves, while the arm moves
   (a new fingertip position every frame) and the first frame of a new grasp
   (light, stack and held layers composed), medians of many;
2. the ``camera`` stream: a ``CameraDaemon`` on a simulated world's clock
   (``SimClock(speed)``) publishing over loopback TCP to a subscriber in the same
   process, the arm moving back and forth through a grasp the whole time;
   CPU of the process (daemon + subscriber) in % of one core, frames per
   simulated second received, gaps and frames the daemon dropped.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hw_daemons.camera.daemon import CameraDaemon  # noqa: E402
from hw_daemons.camera.render import CameraState, Renderer  # noqa: E402
from hw_daemons.camera.sim import SimulatedCamera  # noqa: E402
from hw_daemons.ports import free_port  # noqa: E402
from hw_daemons.streams import Subscriber  # noqa: E402
from hw_daemons.world import ManualClock, SimClock, World  # noqa: E402


def grasp_world(world: World, height: float = 0.2346) -> None:
    x0, y0, z0 = world.start
    for x, z in ((x0, z0), (x0, height), (x0 + 0.04, height), (x0 + 0.04, height + 0.02)):
        world.set_ee_position(x, y0, z)
    world.set_gripper_closed(True)


def median_ms(fn, n: int) -> float:
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1000 * statistics.median(ts)


def bench_renderer(n: int = 300) -> dict:
    world = World(seed=0, clock=ManualClock())
    grasp_world(world)
    r, rng = Renderer(640, 480, seed=0), np.random.default_rng(0)
    out = np.empty((480, 640, 3), np.uint8)
    state = CameraState.from_world(world)
    r.render(state, rng, out)
    still = median_ms(lambda: r.render(state, rng, out), n)
    z = [state.ee[1]]

    def moving():
        z[0] += 0.0002
        r.render(CameraState(**{**state.__dict__, "ee": (state.ee[0], z[0])}), rng, out)
    move = median_ms(moving, n)
    g = [state.grasp]

    def new_grasp():
        g[0] += 1
        r.render(CameraState(**{**state.__dict__, "grasp": g[0]}), rng, out)
    grasp = median_ms(new_grasp, max(20, n // 10))
    state_ms = median_ms(lambda: CameraState.from_world(world), n)
    return {"still": still, "moving": move, "new grasp": grasp, "state from world": state_ms}


def bench_stream(speed: float, seconds: float) -> dict:
    world = World(seed=0, clock=SimClock(speed))
    port = free_port()
    cam = SimulatedCamera(world, seed=0)
    d = CameraDaemon(cam, f"tcp://127.0.0.1:{port}", f"tcp://127.0.0.1:{free_port()}")
    stop = threading.Event()

    def arm():  # a grasp every simulated second: down, slide, lift, close, lift, open
        x0, y0, z0 = world.start
        while not stop.is_set():
            for i in range(50):
                z = z0 - 0.025 * min(1.0, i / 20)
                x = x0 + 0.04 * max(0.0, min(1.0, (i - 20) / 10))
                world.set_ee_position(x, y0, z + (0.02 if i > 32 else 0.0))
                if i == 34:
                    world.set_gripper_closed(True)
                world.clock.sleep(0.02)
            world.set_gripper_closed(False)

    d.start()
    t_arm = threading.Thread(target=arm, daemon=True)
    t_arm.start()
    frames, t_first, t_last = 0, None, None
    with Subscriber(f"tcp://127.0.0.1:{port}", ["camera"]) as sub:
        sub.recv(timeout=5)   # connected
        c0, w0 = time.process_time(), time.monotonic()
        while time.monotonic() - w0 < seconds:
            m = sub.recv(timeout=1)
            if m is None:
                continue
            frames += m.fields["n"]
            t_first = m.arrays["t_mono"][0] if t_first is None else t_first
            t_last = m.arrays["t_mono"][-1]
        cpu = (time.process_time() - c0) / (time.monotonic() - w0)
        gaps, missed = sub.gaps, sub.missed
    stop.set()
    d.stop()
    sim_s = float(t_last - t_first) if frames > 1 else float("nan")
    return {"speed": speed, "cpu %": 100 * cpu, "fps (sim)": (frames - 1) / sim_s,
            "gaps": gaps, "missed": missed, "dropped": d.counters["drops"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="real seconds per stream run (default 10)")
    ap.add_argument("--speeds", type=float, nargs="+", default=[1.0, 4.0], help="SimClock speeds (default 1 4)")
    args = ap.parse_args(argv)
    print(f"# bench_camera  {time.strftime('%Y-%m-%d %H:%M')}  load {os.getloadavg()[0]:.2f}")
    print("\nrenderer, 640x480 (median ms per frame)")
    for k, v in bench_renderer().items():
        print(f"  {k:18s} {v:7.2f} ms")
    print("\ncamera stream: daemon + subscriber in one process, arm moving through grasps")
    print("  speed   cpu % of a core   frames/sim s   gaps   missed   dropped")
    for s in args.speeds:
        r = bench_stream(s, args.seconds)
        print(f"  {r['speed']:5g}   {r['cpu %']:15.1f}   {r['fps (sim)']:12.1f}   {r['gaps']:4d}"
              f"   {r['missed']:6d}   {r['dropped']:7d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
