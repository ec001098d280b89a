"""Benchmark: 100-fold episode-grouped kNN CV on 18,838 readings, fast path vs the plain sklearn loop.

    .venv/bin/python bench/bench_cv.py [--folds 100] [--plain-folds 100] [--workers 2] [--repeat 3]
                                             [--data synthetic|sim]

The plain loop fits the model's pipeline (tare, StandardScaler,
KNeighborsClassifier(k=10, distance, brute force)) per fold and predicts;
``--tare`` tares (each reading minus its episode's baseline mean) in both. The fast path is
``analysis.cv.knn_cv_predictions``: compiled (numba, if installed) and the
numpy path, both timed. Predictions are asserted identical on
every fold the plain loop ran. ``--plain-folds`` < ``--folds`` times the plain
loop on the first folds only and scales its time up (say so when quoting it).
Reports wall and CPU seconds (CPU time is steadier on a shared machine):
the median of ``--repeat`` runs of each, taken in turn, and the ratios of
those medians.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from synthetic_episodes import synthetic_dataset  # noqa: E402

from analysis.cv import episode_folds, knn_cv_predictions, knn_cv_predictions_plain  # noqa: E402


def sim_dataset(seed: int):
    """The simulated world's training set: 50 episodes per label, every 4th reading (as the study)."""
    from sim_classifier_study import collect

    from analysis.dataset import EpisodeData, dataset_from_episodes

    ep = collect(seed, "gray_towel", 50, stride=4)
    return dataset_from_episodes([EpisodeData(str(e), "gray_towel", int(label), ep.X[ep.group == e],
                                              None)     # the study keeps no baseline: --tare needs --data synthetic
                                  for e, label in enumerate(ep.labels)])


def timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def median_timed(fns, repeat):
    """Each function run ``repeat`` times, in turn (so load changes hit all alike): last outputs, medians."""
    runs = {name: [] for name in fns}
    for _ in range(repeat):
        for name, fn in fns.items():
            runs[name].append(timed(fn))
    return {name: (r[-1][0], float(np.median([x[1] for x in r])), float(np.median([x[2] for x in r])),
                   [round(x[1], 2) for x in r]) for name, r in runs.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--folds", type=int, default=100)
    ap.add_argument("--plain-folds", type=int, default=100)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=3, help="runs of each path; medians are reported")
    ap.add_argument("--data", choices=["synthetic", "sim"], default="synthetic",
                    help="synthetic: 55 episodes of 18,838 readings (the paper's size); sim: the simulated "
                         "world's gray-towel training set of bench/sim_classifier_study.py (200 episodes, "
                         "19,000 readings)")
    ap.add_argument("--tare", action=argparse.BooleanOptionalAction, default=False,
                    help="tare in the pipeline (default off: the speed is the same, the data differ)")
    args = ap.parse_args(argv)

    ds = synthetic_dataset(seed=args.seed) if args.data == "synthetic" else sim_dataset(args.seed)
    folds = episode_folds(ds.episode_labels, args.folds, 0.2, seed=args.seed)
    inputs, t = ds.inputs(), args.tare
    try:
        import numba  # noqa: F401
        have_numba = True
    except ImportError:
        have_numba = False
    knn_cv_predictions(inputs, ds.y, ds.groups, folds[:1], workers=1, compiled=False, tare=t)   # warm up imports
    if have_numba:
        knn_cv_predictions(inputs, ds.y, ds.groups, folds[:1], compiled=True, tare=t)          # compile (cached)
    knn_cv_predictions_plain(inputs, ds.y, ds.groups, folds[:1], tare=t)

    n_plain = min(args.plain_folds, args.folds)
    fns = {"numpy": lambda: knn_cv_predictions(inputs, ds.y, ds.groups, folds, workers=args.workers, compiled=False,
                                               tare=t),
           "plain": lambda: knn_cv_predictions_plain(inputs, ds.y, ds.groups, folds[:n_plain], tare=t)}
    if have_numba:
        fns["compiled"] = lambda: knn_cv_predictions(inputs, ds.y, ds.groups, folds, workers=args.workers,
                                                     compiled=True, tare=t)
    res = median_timed(fns, max(1, args.repeat))
    fast1, fast1_wall, fast1_cpu, fast1_runs = res["numpy"]
    fast, fast_wall, fast_cpu, fast_runs = res.get("compiled", res["numpy"])
    plain, plain_wall, plain_cpu, plain_runs = res["plain"]
    scale = args.folds / n_plain

    mismatches = sum(int((a != b).sum()) for a, b in zip(fast, plain))
    mismatches += sum(int((a != b).sum()) for a, b in zip(fast1, fast))
    assert mismatches == 0, f"fast kNN CV differs from the plain loop on {mismatches} readings"

    report = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, load "
                   f"{os.getloadavg()[0]:.1f}",
        "data": args.data, "tare": args.tare, "readings": ds.n_readings, "episodes": ds.n_episodes, "folds": args.folds,
        "compiled": have_numba, "repeat": max(1, args.repeat),
        "fast_wall_runs_s": fast_runs, "plain_wall_runs_s": [round(x * scale, 2) for x in plain_runs],
        "fast_wall_s": round(fast_wall, 2), "fast_cpu_s": round(fast_cpu, 2),
        "numpy_path_wall_s": round(fast1_wall, 2), "numpy_path_cpu_s": round(fast1_cpu, 2),
        "numpy_path_workers": args.workers,
        "plain_folds_run": n_plain,
        "plain_wall_s": round(plain_wall * scale, 2), "plain_cpu_s": round(plain_cpu * scale, 2),
        "speedup_wall": round(plain_wall * scale / fast_wall, 2),
        "speedup_wall_numpy_path": round(plain_wall * scale / fast1_wall, 2),
        "speedup_cpu": round(plain_cpu * scale / fast_cpu, 2),
        "identical_predictions": True, "test_readings_compared": int(sum(len(p) for p in plain)),
    }
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
