"""Session log: append (with fsync) and read speed, bytes per reading, for a 20,000-reading session;
and what the per-record checks cost (schema, the file-still-there check) without the disk.

Run: .venv/bin/python bench/bench_logs.py [--episodes 50] [--readings 400] [--labels 500]

Prints medians per record: ``SessionLog.append`` of an episode and of a small record (fsync
included), ``MemoryLog.append`` (the same schema checks and ids, no file), ``check_record``
alone, the file check, and ``read_logs`` (decode, schema check, fold) of the whole session.
"""

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from analysis.logs import LOG_FILE, SessionLog, read_logs

try:  # the schema checks and MemoryLog are newer than this benchmark's first figures
    from analysis.log_schema import check_record
    from analysis.logs import MemoryLog
except ImportError:
    check_record = MemoryLog = None


def _episode(rng, i: int, n: int) -> dict:
    return {"type": "episode", "cloth": "gray_towel", "label": i % 4, "intended_layers": i % 4,
            "height_m": 0.237, "readings": {
                "b": rng.normal(size=(n, 15)).astype(np.float32),
                "temp": rng.normal(25, 1, size=(n, 5)).astype(np.float32),
                "t_mono": np.cumsum(rng.random(n)), "t_wall": 1.7e9 + np.cumsum(rng.random(n))},
            "baseline": {"b": rng.normal(size=(20, 15)).astype(np.float32)}}


def _timed(fn, items) -> list[float]:
    out = []
    for item in items:
        t0 = time.perf_counter()
        fn(item)
        out.append(time.perf_counter() - t0)
    return out


def _us(times) -> str:
    return f"{1e6 * statistics.median(times):.1f} µs"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--readings", type=int, default=400)
    ap.add_argument("--labels", type=int, default=500, help="small records (relabels) appended too")
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    n = a.readings
    episodes = [_episode(rng, i, n) for i in range(a.episodes)]
    labels = [{"type": "label", "episode": 1 + i % a.episodes, "label": i % 4} for i in range(a.labels)]
    with tempfile.TemporaryDirectory(dir=os.environ.get("BENCH_LOGS_DIR")) as tmp:
        log = SessionLog.create(Path(tmp), cloth="gray_towel", operator="bench")
        t_ep = _timed(log.append, episodes)
        t_small = _timed(log.append, labels)
        file_check = _timed(lambda _: log._vanished(), range(1000)) if hasattr(log, "_vanished") else None
        log.close()
        size = (log.path / LOG_FILE).stat().st_size
        wall, cpu = [], []
        for _ in range(5):
            t0, c0 = time.perf_counter(), time.process_time()
            eps = read_logs(Path(tmp)).episodes()
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    total = a.episodes * n
    print(f"{a.episodes} episodes x {n} readings = {total} readings (15 B + 5 T float32, 2 float64 times)")
    print(f"SessionLog.append episode record: {1e3 * statistics.median(t_ep):.2f} ms median (fsync included)")
    print(f"SessionLog.append small record:   {1e3 * statistics.median(t_small):.2f} ms median (fsync included)")
    if MemoryLog is not None:
        mem = MemoryLog.create(cloth="gray_towel", operator="bench")
        m_ep, m_small = _timed(mem.append, episodes), _timed(mem.append, labels)
        built = [{**r, "id": i + 1, "t_wall": 0.0} for i, r in enumerate(episodes + labels)]
        c_ep = _timed(check_record, built[:a.episodes])
        c_small = _timed(check_record, built[a.episodes:])
        print(f"MemoryLog.append (checks + id, no file): episode {_us(m_ep)}, small {_us(m_small)}")
        print(f"check_record alone: episode {_us(c_ep)}, small {_us(c_small)}")
        print(f"file still there (fstat + stat) before each append: {_us(file_check)}")
    print(f"file: {size / 1e6:.2f} MB, {size / total:.0f} bytes per reading (raw 96)")
    print(f"read_logs (decode, check, fold): {1e3 * statistics.median(wall):.0f} ms wall, "
          f"{1e3 * statistics.median(cpu):.0f} ms CPU, median of 5 ({len(eps)} episodes)")


if __name__ == "__main__":
    main()
