"""CPU share of the operator station with the ReSkin streaming at 400 Hz and the plot refreshing.

Starts the simulated daemons as a child process (real-time clock, so the skin
streams 400 readings/s), runs the station app on them headless (Textual's
test driver: layout, rendering and compositing all happen, only the bytes go
nowhere) with a fresh session, the status poll and the live plot at 10 Hz,
and measures over ``--seconds``:

- the station process's CPU time / wall time (% of one core; the recorder
  thread, the status poll, the plot and the UI together; the daemons run in
  their own process and are not counted),
- readings received and readings missed (recorder gaps + subscriber gaps),
- plot refreshes per second.

Usage::

    .venv/bin/python bench/bench_station_cpu.py --seconds 300
    .venv/bin/python bench/bench_station_cpu.py --seconds 20 --json
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import resource
import sys
import tempfile
import time
from pathlib import Path


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


async def _measure(config, seconds: float, logs: Path, plot_hz: float, size) -> dict:
    from station.app import make_app
    from station.engine import Engine
    from station.rig_daemons import DaemonRig

    rig = DaemonRig(config)
    engine = Engine.create(logs, rig, cloth="gray_towel", operator="bench")
    app = make_app(config, engine=engine, log_folder=str(engine.log.path), plot_hz=plot_hz)
    try:
        async with app.run_test(size=size) as pilot:
            # warm up: heartbeats in, the plot has a full window
            for _ in range(300):
                if app.plot.readings_shown > 0 and rig.health() and \
                        all(d.liveness == "alive" for d in rig.health()):
                    break
                await pilot.pause(0.05)
            rec = rig.recorder
            sub = rec.subscriber
            r0, m0, g0, f0 = rec.received, rec.missed, sub.missed, app.plot_frames
            c0, t0 = _cpu_s(), time.monotonic()
            await asyncio.sleep(seconds)
            c1, t1 = _cpu_s(), time.monotonic()
            r1, m1, g1, f1 = rec.received, rec.missed, sub.missed, app.plot_frames
            skin = next((d.detail for d in rig.health() if d.name == "reskin"), {})
    finally:
        engine.close()
        rig.close()
    wall = t1 - t0
    return {
        "seconds": round(wall, 2),
        "cpu_percent_of_one_core": round(100.0 * (c1 - c0) / wall, 1),
        "readings_received": r1 - r0,
        "readings_per_s": round((r1 - r0) / wall, 1),
        "readings_missed": (m1 - m0) + (g1 - g0),
        "daemon_reported_drops": skin.get("drops"),
        "plot_refresh_hz": round((f1 - f0) / wall, 1),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=300.0, help="measurement window (default 300)")
    parser.add_argument("--plot-hz", type=float, default=10.0, help="live plot refresh rate (default 10)")
    parser.add_argument("--size", default="160x48", help="terminal size WxH (default 160x48)")
    parser.add_argument("--json", action="store_true", help="print JSON")
    args = parser.parse_args(argv)
    size = tuple(int(v) for v in args.size.lower().split("x"))

    from hw_daemons.config import load_config
    from hw_daemons.ports import free_base_port
    from station.launch import DaemonProcess, write_demo_config
    from station.rig_daemons import DaemonRig

    work = Path(tempfile.mkdtemp(prefix="bench-station-"))
    path = write_demo_config(work / "bench.toml", None, speed=1.0, base_port=free_base_port())
    config = load_config(path, sim=True)
    daemons = DaemonProcess(path, log_path=work / "daemons.log").start()
    try:
        with DaemonRig(config, simulated=True) as rig:
            missing = rig.wait_ready(30.0, give_up=lambda: not daemons.running)
        if missing:
            print(f"daemons did not come up: {missing}; see {work / 'daemons.log'}", file=sys.stderr)
            return 1
        result = asyncio.run(_measure(config, args.seconds, work / "logs", args.plot_hz, size))
    finally:
        daemons.stop()
    result.update({"machine": f"{platform.node()} {platform.processor() or platform.machine()}, "
                              f"{os.cpu_count()} cores, Python {platform.python_version()}",
                   "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
                   "terminal": args.size, "plot_hz_asked": args.plot_hz})
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for k, v in result.items():
            print(f"{k:>26}: {v}")
    ok = result["cpu_percent_of_one_core"] < 25.0 and result["readings_missed"] == 0
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
