"""Gripper command round trip over a pty: frame out, fake firmware's '~' back.

Measures the host side's overhead (encode, write, wait for the ack) with a
firmware that answers at once; a real move adds the actuators' travel.

    .venv/bin/python bench/bench_delta_ack.py [n]
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hw_daemons.delta.driver import DeltaSerial  # noqa: E402
from hw_daemons.delta.kinematics import close_fingertips, inverse, open_fingertips  # noqa: E402
from tests.mocks.fake_delta import FakeDeltaFirmware  # noqa: E402


def main(n: int = 500) -> None:
    strokes = [inverse(open_fingertips()), inverse(close_fingertips())]
    t0 = time.perf_counter()
    for _ in range(2000):
        inverse(close_fingertips())
    ik_us = (time.perf_counter() - t0) / 2000 * 1e6
    with FakeDeltaFirmware(move_time_s=0.0) as fake:
        d = DeltaSerial(fake.port, ack_timeout_s=2.0, reset_wait_s=0.0)
        d.connect()
        lat = []
        for i in range(n):
            t = time.perf_counter()
            d.send_strokes(strokes[i % 2])
            lat.append(time.perf_counter() - t)
        d.disconnect()
    lat.sort()
    print(f"IK both fingers: {ik_us:.1f} us")
    print(f"{n} acknowledged commands over a pty: median {statistics.median(lat) * 1e3:.2f} ms, "
          f"p99 {lat[int(0.99 * n)] * 1e3:.2f} ms, max {lat[-1] * 1e3:.2f} ms")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 500)
