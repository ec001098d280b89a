"""Benchmark: the station's window decision (160 readings) and model file load time, per model kind.

    .venv/bin/python bench/bench_predict.py [--windows 200] [--no-tare]

Trains each kind (tared, as the station's bootstrap model; ``--no-tare`` for
raw readings) on 95 % of the synthetic paper-sized dataset (18,838 readings,
55 episodes), saves and loads the model file, then decides windows of 160
consecutive readings drawn from the held-out episodes, each with its
episode's baseline readings, as the station calls ``model.decide(b, baseline)``.
Also times the first load in a fresh interpreter (imports of scikit-learn and
skops included: what the station pays once at start) and that process's RSS,
and whether torch came along (it must not). Target: a window decided in < 5 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from synthetic_episodes import synthetic_dataset  # noqa: E402

from analysis.classifier import MODEL_KINDS, fit_model, load_model  # noqa: E402


# the first load in a new interpreter: imports (numpy, scikit-learn, skops) and the file; then the
# process's RSS (MB) and whether torch came along (it must not: analysis.classifier._skops_io)
FRESH_LOAD = ("import sys, time; t = time.perf_counter(); from analysis.classifier import load_model; "
              "load_model(sys.argv[1]); s = time.perf_counter() - t; "
              "rss = int(open('/proc/self/statm').read().split()[1]) * 4096 / 2**20; "
              "print(s, rss, 'torch' in sys.modules)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=200)
    ap.add_argument("--kinds", nargs="*", default=list(MODEL_KINDS))
    ap.add_argument("--tare", action=argparse.BooleanOptionalAction, default=True)
    args = ap.parse_args(argv)

    ds = synthetic_dataset()
    rng = np.random.default_rng(0)
    held = rng.permutation(ds.n_episodes)[:3]
    train = ds.select_episodes(np.setdiff1d(np.arange(ds.n_episodes), held))
    windows = []
    for _ in range(args.windows):
        e = held[rng.integers(held.size)]
        rows = np.flatnonzero(ds.groups == e)
        s = rng.integers(0, rows.size - 160)
        windows.append((ds.X[rows[s:s + 160]], ds.episode_baseline[e:e + 1]))
    out = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
           "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, load "
                      f"{os.getloadavg()[0]:.1f}",
           "training_readings": train.n_readings, "window": 160, "tare": args.tare, "kinds": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for kind in args.kinds:
            model = fit_model(train.X, train.y, kind, tare=args.tare, baseline=train.baseline_rows())
            path = model.save(Path(tmp) / f"{kind}.skops")
            fresh, fresh_rss, torch = [], [], False
            for _ in range(3):
                r = subprocess.run([sys.executable, "-c", FRESH_LOAD, str(path)], capture_output=True, text=True,
                                   check=True)
                s, rss, imported = r.stdout.split()
                fresh.append(float(s))
                fresh_rss.append(float(rss))
                torch = torch or imported == "True"
            loads = []
            for _ in range(10):
                t = time.perf_counter()
                loaded = load_model(path)
                loads.append(time.perf_counter() - t)
            loaded.decide(*windows[0])  # warm-up
            lat, cpu = [], []
            for w, base in windows:
                t, c = time.perf_counter(), time.process_time()
                loaded.decide(w, base)
                lat.append(time.perf_counter() - t)
                cpu.append(time.process_time() - c)
            lat = np.array(lat) * 1e3
            cpu = np.array(cpu) * 1e3
            out["kinds"][kind] = {"file_kb": round(path.stat().st_size / 1024), "load_ms_median": round(
                float(np.median(loads)) * 1e3, 2),
                "first_load_fresh_process_ms_median": round(float(np.median(fresh)) * 1e3),
                "first_load_fresh_process_rss_mb_median": round(float(np.median(fresh_rss))),
                "first_load_imported_torch": torch,
                "decide_ms_median": round(float(np.median(lat)), 3),
                "decide_ms_p95": round(float(np.percentile(lat, 95)), 3),
                "decide_ms_max": round(float(lat.max()), 3),
                "decide_cpu_ms_median": round(float(np.median(cpu)), 3)}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
