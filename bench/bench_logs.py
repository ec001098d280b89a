"""Session log: append (with fsync) and read speed, bytes per reading, for a 20,000-reading session.

Run: /work/venv/bin/python bench/bench_logs.py [--episodes 50] [--readings 400]
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from analysis.logs import LOG_FILE, SessionLog, read_logs


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--readings", type=int, default=400)
    ap.add_argument("--labels", type=int, default=500, help="small records (relabels) appended too")
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        log = SessionLog.create(Path(tmp), cloth="gray_towel", operator="bench")
        n = a.readings
        t0 = time.perf_counter()
        for i in range(a.episodes):
            log.append({"type": "episode", "cloth": "gray_towel", "label": i % 4, "intended_layers": i % 4,
                        "height_m": 0.237, "readings": {
                            "b": rng.normal(size=(n, 15)).astype(np.float32),
                            "temp": rng.normal(25, 1, size=(n, 5)).astype(np.float32),
                            "t_mono": np.cumsum(rng.random(n)), "t_wall": 1.7e9 + np.cumsum(rng.random(n))},
                        "baseline": {"b": rng.normal(size=(20, 15)).astype(np.float32)}})
        t_ep = time.perf_counter() - t0
        t0 = time.perf_counter()
        for i in range(a.labels):
            log.append({"type": "label", "episode": 1 + i % a.episodes, "label": i % 4})
        t_small = time.perf_counter() - t0
        log.close()
        size = (log.path / LOG_FILE).stat().st_size
        t0 = time.perf_counter()
        logs = read_logs(Path(tmp))
        eps = logs.episodes()
        t_read = time.perf_counter() - t0
        total = a.episodes * n
        print(f"{a.episodes} episodes x {n} readings = {total} readings (15 B + 5 T float32, 2 float64 times)")
        print(f"append episode record: {1e3 * t_ep / a.episodes:.2f} ms each (fsync included)")
        print(f"append small record:   {1e3 * t_small / a.labels:.2f} ms each (fsync included)")
        print(f"file: {size / 1e6:.2f} MB, {size / total:.0f} bytes per reading (raw 96)")
        print(f"read_logs + resolve: {1e3 * t_read:.0f} ms ({len(eps)} episodes)")


if __name__ == "__main__":
    main()
