"""Simulation studies: many blinded trials in-process on ``SimRig``, then the results tables.

The same engine and policy code as the operator station, on the in-process
simulated lab, judged automatically from the world's ground truth. Results
come from the trial records via ``analysis.results`` — the numbers
``singulate analysis tables`` would print for the same log.

Command line: ``singulate station --study`` (options in ``add_arguments``) or
``python -m station.study``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from station.engine import Engine
from station.policies import TACTILE_METHODS
from station.rig_sim import SimRig

CLOTHS = ("gray_towel", "white_towel", "patterned_cloth")


class MemoryLog:
    """An in-memory stand-in for ``SessionLog`` (same ``append``/``records``), for fast studies.

    Studies of thousands of trials need not fsync every record; pass
    ``logs_dir`` to ``run_study`` to keep a real session instead.
    """

    def __init__(self, cloth: str = "gray_towel", operator: str = "study", config=None):
        self.records: list[dict] = []
        self.path = None
        self.append({"type": "session", "session_id": "study", "cloth": cloth,
                     "operator": operator, "config": dict(config or {})})

    def append(self, record: dict) -> int:
        rec = {"type": record["type"], "id": len(self.records),
               "t_wall": record.get("t_wall", time.time())}
        rec.update((k, v) for k, v in record.items() if k not in ("type", "t_wall"))
        self.records.append(rec)
        return rec["id"]

    def close(self) -> None:
        pass


@dataclass
class StudyResult:
    """The study's log records, its results table and how long it took."""

    records: list[dict]
    table: object            # analysis.results.ResultsTable
    n_trials: int
    elapsed_s: float
    sim_time_s: float
    session_dir: Path | None = None
    cpu_s: float = 0.0       # this process's CPU time (the wall time includes other jobs' load)


def run_study(model, *, target_ks: Sequence[int] = (1,), cloths: Sequence[str] = ("gray_towel",),
              methods: Sequence[str] = TACTILE_METHODS, trials_per_method: int = 100,
              seed: int = 0, config=None, logs_dir: str | Path | None = None,
              progress: Callable[[int, int, str], None] | None = None) -> StudyResult:
    """Run one experiment per (cloth, k) on a simulated rig, judged from ground truth.

    Parameters
    ----------
    model : classifier (``analysis.classifier.TactileModel``)
    target_ks, cloths, methods, trials_per_method : the conditions
    seed : int
        Seeds the world, the skin and every schedule.
    logs_dir : path, optional
        Write a real session there (durable, slower); default: in memory.
    progress : callable, optional
        ``progress(done, total, message)`` after each trial.
    """
    from analysis.results import results_from_records

    rig = SimRig(seed=seed, cloth=cloths[0], config=config)
    if logs_dir is not None:
        engine = Engine.create(logs_dir, rig, cloth=cloths[0], operator="study", config=None,
                               model=model, seed=seed, session_id="study")
    else:
        engine = Engine(rig, MemoryLog(cloths[0]), config=config, model=model, seed=seed)
    total = len(target_ks) * len(cloths) * len(methods) * trials_per_method
    done = 0
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        for ci, cloth in enumerate(cloths):
            for k in target_ks:
                engine.start_experiment(k, cloth, methods, trials_per_method,
                                        seed=seed * 1000 + ci * 10 + k)
                while not engine.experiment.finished:
                    engine.begin_trial()
                    engine.run_trial()
                    j = engine.auto_judge()
                    engine.record_outcome(j.outcome, j.failure_type, note=j.reason,
                                          judged_by="auto")
                    done += 1
                    if progress:
                        progress(done, total, f"{cloth} k={k}")
    finally:
        engine.close()
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    records = list(engine.log.records)
    session_dir = Path(engine.log.path) if getattr(engine.log, "path", None) else None
    return StudyResult(records, results_from_records(records), done, elapsed, rig.clock.now(),
                       session_dir, cpu)


# ---------------------------------------------------------------- command line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of a study: the same as ``singulate station --headless`` (see ``station.headless``)."""
    from station.headless import add_arguments as headless_arguments

    headless_arguments(parser)


def run(args) -> int:
    """Run a study from parsed arguments; prints the results tables. Returns the exit code."""
    from analysis.classifier import ModelFileError, load_model
    from analysis.verbs.tables import render
    from station.headless import normalize_args

    normalize_args(args)
    args.trials = 100 if args.trials is None else args.trials
    args.seed = 0 if args.seed is None else args.seed
    try:
        if args.model is not None:
            model = load_model(args.model)
        else:
            from station.bootstrap import ensure_model
            logs = args.logs or Path("logs")
            model, report = ensure_model(SimRig(seed=args.seed + 10_000), logs, args.models)
            print(report.message, file=sys.stderr)
        result = run_study(model, target_ks=args.k, cloths=args.cloth, methods=args.methods,
                           trials_per_method=args.trials, seed=args.seed, logs_dir=args.logs,
                           progress=_progress_printer())
    except (ModelFileError, ValueError) as exc:
        print(f"singulate station --study: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"n_trials": result.n_trials, "elapsed_s": round(result.elapsed_s, 2),
                          "table": result.table.to_dict()}, indent=2, default=str))
    else:
        print(render(result.table, args.format))
        print(f"{result.n_trials} simulated trials in {result.elapsed_s:.1f} s "
              f"({result.sim_time_s / 60:.0f} simulated minutes)")
    return 0


def _progress_printer():
    last = [0.0]

    def show(done, total, message):
        now = time.monotonic()
        if now - last[0] > 2.0 or done == total:
            last[0] = now
            print(f"  {done}/{total} trials ({message})", file=sys.stderr)
    return show


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m station.study", description=__doc__.split("\n")[0])
    add_arguments(parser)
    parser.set_defaults(logs=None)  # in memory unless --logs is given
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
