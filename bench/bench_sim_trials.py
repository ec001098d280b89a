"""Simulated trials per second on the in-process rig, and the study's full tables.

Trains (or loads) the bootstrap classifier on simulated gray-towel episodes,
then runs ``station.study.run_study``: every method x cloth x k, judged from
the world's ground truth, and prints the results tables (``analysis.results``)
plus the timing. The figures go in docs/benchmarks.md and docs/simulator.md.

Usage::

    /work/venv/bin/python bench/bench_sim_trials.py                    # 3 cloths x k 1, 2 x 100 trials/method
    /work/venv/bin/python bench/bench_sim_trials.py --trials 20 --cloth gray_towel --k 1
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

from analysis.classifier import load_model
from analysis.verbs.tables import render
from station.bootstrap import ensure_model
from station.policies import TACTILE_METHODS
from station.rig_sim import SimRig
from station.study import CLOTHS, run_study


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--trials", type=int, default=100, help="trials per method and condition")
    p.add_argument("--k", type=int, nargs="+", default=[1, 2])
    p.add_argument("--cloth", nargs="+", default=list(CLOTHS))
    p.add_argument("--methods", nargs="+", default=list(TACTILE_METHODS))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--model", type=Path, default=None, help="default: bootstrap one (seed 1000)")
    p.add_argument("--format", default="markdown")
    p.add_argument("--workers", type=int, default=1, help="processes (conditions run in parallel)")
    args = p.parse_args(argv)

    if args.model is not None:
        model = load_model(args.model)
        print(f"model {args.model}")
    else:
        tmp = Path(tempfile.mkdtemp(prefix="bench_sim_trials_"))
        t = time.perf_counter()
        model, report = ensure_model(SimRig(seed=1000), tmp / "logs", tmp / "models")
        print(f"bootstrap: {report.message} in {time.perf_counter() - t:.1f} s")
    n_total = len(args.k) * len(args.cloth) * len(args.methods) * args.trials
    print(f"running {n_total} trials ...", flush=True)
    result = run_study(model, target_ks=args.k, cloths=args.cloth, methods=args.methods,
                       trials_per_method=args.trials, seed=args.seed, workers=args.workers)
    attempts = sum(1 for r in result.records if r["type"] == "attempt")
    print(render(result.table, args.format))
    print()
    print(f"machine: {platform.node()} {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}, Python {platform.python_version()}")
    print(f"date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"workers: {args.workers}")
    print(f"{result.n_trials} trials ({attempts} attempts) in {result.elapsed_s:.1f} s: "
          f"{result.n_trials / result.elapsed_s:.1f} trials/s, "
          f"{1000 * result.elapsed_s / attempts:.1f} ms per attempt; "
          f"{result.sim_time_s / 3600:.1f} simulated hours "
          f"({result.sim_time_s / result.elapsed_s:.0f}x real time); "
          f"CPU {result.cpu_s:.1f} s = {result.n_trials / max(result.cpu_s, 1e-9):.1f} trials per CPU-s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
