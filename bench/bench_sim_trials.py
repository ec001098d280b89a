"""Simulated trials per second on the in-process rig, and the study's full tables.

Trains the bootstrap classifier on simulated gray-towel episodes (or loads
``--model``), then runs ``station.study.run_study`` judged from the world's
ground truth and prints the results tables (``analysis.results``) and the
timing. The default plan is the paper's: every tactile method on the gray
towel for k = 1 and 2, and Feedback-Tactile on the unseen cloths (white
towel, patterned cloth) for k = 1 and 2, 100 trials each: 1,000 trials.
The figures go in docs/benchmarks.md and docs/simulator.md.

Usage::

    .venv/bin/python bench/bench_sim_trials.py [--workers 2]
    .venv/bin/python bench/bench_sim_trials.py --trials 20 --unseen-methods all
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
from analysis.results import results_from_records
from analysis.verbs.tables import render
from station.bootstrap import ensure_model
from station.policies import FEEDBACK_TACTILE, TACTILE_METHODS
from station.rig_sim import SimRig
from station.study import run_study


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--trials", type=int, default=100, help="trials per method and condition")
    p.add_argument("--k", type=int, nargs="+", default=[1, 2])
    p.add_argument("--unseen", nargs="*", default=["white_towel", "patterned_cloth"])
    p.add_argument("--unseen-methods", default="feedback", choices=["feedback", "all"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--model", type=Path, default=None, help="default: bootstrap one (seed 1000)")
    p.add_argument("--workers", type=int, default=1, help="processes (conditions run in parallel)")
    p.add_argument("--format", default="markdown")
    args = p.parse_args(argv)

    if args.model is not None:
        model = load_model(args.model)
        print(f"model {args.model}")
    else:
        tmp = Path(tempfile.mkdtemp(prefix="bench_sim_trials_"))
        t = time.perf_counter()
        model, report = ensure_model(SimRig(seed=1000), tmp / "logs", tmp / "models")
        print(f"bootstrap: {report.message} in {time.perf_counter() - t:.1f} s")
    plan = [(["gray_towel"], list(TACTILE_METHODS))]
    if args.unseen:
        plan.append((args.unseen, list(TACTILE_METHODS) if args.unseen_methods == "all"
                     else [FEEDBACK_TACTILE]))
    n_total = sum(len(c) * len(m) * len(args.k) * args.trials for c, m in plan)
    print(f"running {n_total} trials, {args.workers} worker(s) ...", flush=True)
    results = [run_study(model, target_ks=args.k, cloths=cloths, methods=methods,
                         trials_per_method=args.trials, seed=args.seed, workers=args.workers)
               for cloths, methods in plan]
    records = list(results[0].records)
    for r in results[1:]:
        records += [{**rec, "id": len(records) + i} for i, rec in enumerate(r.records[1:])]
    table = results_from_records(records)
    n = sum(r.n_trials for r in results)
    wall = sum(r.elapsed_s for r in results)
    cpu = sum(r.cpu_s for r in results)
    sim = sum(r.sim_time_s for r in results)
    attempts = sum(1 for r in records if r["type"] == "attempt")
    print(render(table, args.format))
    print()
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f} at the end, Python {platform.python_version()}")
    print(f"date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; workers: {args.workers}")
    print(f"{n} trials ({attempts} attempts) in {wall:.1f} s wall: {n / wall:.1f} trials/s, "
          f"{1000 * wall / attempts:.1f} ms per attempt; CPU {cpu:.1f} s "
          f"({n / max(cpu, 1e-9):.1f} trials per CPU-second); "
          f"{sim / 3600:.1f} simulated hours ({sim / wall:.0f}x real time)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
