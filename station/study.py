"""Simulation studies: many blinded trials in-process on ``SimRig``, then the results tables.

The same engine and policy code as the operator station, on the in-process
simulated lab, judged automatically from the world's ground truth. Results
come from the trial records via ``analysis.results`` — the numbers
``singulate analysis tables`` would print for the same log.

Command line: ``singulate station --study`` (options in ``add_arguments``) or
``.venv/bin/python -m station.study``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from analysis.allocation import study_key
from analysis.logs import MemoryLog
from station.engine import Engine, config_dict
from station.events import AttemptMade, Paused
from station.experiments import run_experiment
from station.options import experiment_options, normalize, session_options
from analysis.vocabulary import FEEDBACK, IMAGE, METHODS
from station.policies import TACTILE_METHODS
from station.rig_sim import SimRig


#: The paper's plan (Tables II and III): every method on the training cloth, then the two
#: feedback methods on the two unseen cloths; each for k = 1 and 2.
PAPER_PLAN = "paper"


def paper_conditions(target_ks: Sequence[int] = (1, 2)) -> list[tuple[str, int, tuple[str, ...]]]:
    """The paper's conditions as ``(cloth, k, methods)``: the five methods on the gray towel,
    Feedback-Image vs Feedback-Tactile on the white towel and the patterned cloth."""
    feedback = tuple(m for m in METHODS if m in FEEDBACK)
    plan = [("gray_towel", METHODS), ("white_towel", feedback), ("patterned_cloth", feedback)]
    return [(cloth, k, methods) for cloth, methods in plan for k in target_ks]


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
              progress: Callable[[int, int, str], None] | None = None,
              workers: int = 1, session: str | None = None, image_model=None,
              conditions: Sequence[tuple[str, int, Sequence[str]]] | None = None) -> StudyResult:
    """Run one experiment per (cloth, k), each on its own simulated rig, judged from ground truth.

    Parameters
    ----------
    model : classifier (``analysis.classifier.TactileModel``)
    target_ks, cloths, methods, trials_per_method : the conditions
    image_model : optional
        The image classifier (``analysis.image_model``), needed by the image methods; a
        condition with one films its grasps (``SimRig(camera=True)``).
    conditions : list of (cloth, k, methods), optional
        The experiments to run instead of every cloth x k with ``methods`` (e.g.
        ``paper_conditions()``).
    seed : int
        Seeds each condition's world, skin and schedule; a condition's trials
        do not depend on which other conditions run, nor on ``workers``.
    logs_dir : path, optional
        Afterwards, write the study as a session there, named ``session`` (default
        ``study``; ``study_2``... when taken).
    progress : callable, optional
        ``progress(done, total, message)`` after each trial (``workers=1``) or
        each condition.
    workers : int
        Conditions run in this many processes (fork); 1 runs in this process.
    """
    from analysis.results import results_from_records

    if conditions is None:
        conditions = [(cloth, k, tuple(methods)) for cloth in cloths for k in target_ks]
    cloth_index = {c: i for i, c in enumerate(dict.fromkeys(c for c, _, _ in conditions))}
    total = sum(len(m) for _, _, m in conditions) * trials_per_method
    args = [(cloth, k, tuple(m), trials_per_method, seed * 1000 + cloth_index[cloth] * 10 + k,
             config) for cloth, k, m in conditions]
    first_cloth = conditions[0][0]
    t0, c0 = time.perf_counter(), time.process_time()
    parts: list[tuple[list[dict], float, float]] = []
    if workers > 1 and len(conditions) > 1:
        import multiprocessing
        global _FORKED_MODELS
        _FORKED_MODELS = (model, image_model)  # forked workers inherit them (models do not pickle)
        with multiprocessing.get_context("fork").Pool(min(workers, len(conditions))) as pool:
            for part in pool.imap(_condition_star, args):
                parts.append(part)
                if progress:
                    progress(sum(_n_outcomes(p[0]) for p in parts), total, "condition done")
    else:
        done = [0]

        def tick(message):
            done[0] += 1
            if progress:
                progress(done[0], total, message)
        parts = [run_condition(model, *a, tick=tick, image_model=image_model) for a in args]
    elapsed = time.perf_counter() - t0
    cpu = time.process_time() - c0 + sum(p[2] for p in parts if workers > 1)
    merged = _memory_log(first_cloth, config)
    for part, _, _ in parts:
        for rec in part:
            merged.append({k: v for k, v in rec.items() if k != "id"})
    records = merged.records
    session_dir = _save(records, logs_dir, first_cloth, session or "study") \
        if logs_dir is not None else None
    n = sum(_n_outcomes(p[0]) for p in parts)
    return StudyResult(records, results_from_records(records), n, elapsed,
                       sum(p[1] for p in parts), session_dir, cpu)


def run_condition(model, cloth: str, k: int, methods: Sequence[str], trials_per_method: int,
                  seed: int, config=None, tick: Callable[[str], None] | None = None,
                  image_model=None) -> tuple[list[dict], float, float]:
    """One experiment on a fresh ``SimRig(seed)``: its records (no session record),
    the simulated seconds it took and the CPU seconds spent."""
    c0 = time.process_time()
    rig = SimRig(seed=seed, cloth=cloth, config=config, camera=bool(set(methods) & IMAGE))
    engine = Engine(rig, _memory_log(cloth, config), config=config, model=model,
                    image_model=image_model, seed=seed)
    trials = engine.experiments
    pauses = _ContinuePauses(engine)
    engine.subscribe(pauses)              # its attempts
    engine.control.subscribe(pauses)      # the robot's pauses
    # a study has no operator to blind: its key comes from its seed, so it is reproducible
    trials.start_experiment(k, cloth, methods, trials_per_method, seed=seed,
                            experiment_id=f"{cloth}-k{k}-s{seed}", key=study_key(seed))

    def auto(view):
        j = trials.auto_judge()
        return j.outcome, j.failure_type, j.reason, "auto"
    run_experiment(trials, auto, release=False,
                   after=lambda view, method, answer: tick and tick(f"{cloth} k={k}"))
    records = [r for r in engine.log.records if r["type"] != "session"]
    return records, rig.clock.now(), time.process_time() - c0


class _ContinuePauses:
    """A study has no operator to press continue. On its simulated rig a run pauses only when a
    step could not finish (e.g. the image classifier stalled): continue at once, which redoes
    the grasp; after ``limit`` pauses with no attempt in between, abort the trial instead."""

    def __init__(self, engine, limit: int = 3):
        self.engine, self.limit, self.in_a_row = engine, limit, 0

    def __call__(self, event) -> None:
        if isinstance(event, AttemptMade):
            self.in_a_row = 0
        elif isinstance(event, Paused):
            self.in_a_row += 1
            if self.in_a_row > self.limit:
                self.in_a_row = 0
                self.engine.experiments.abort_trial(f"{event.source}: {event.message} "
                                                    f"({self.limit} times)")
            else:
                self.engine.control.continue_run()


def _memory_log(cloth: str, config) -> MemoryLog:
    """A study's session in memory (the writer's id and schema rules, no fsync per record);
    pass ``logs_dir`` to ``run_study`` to keep it as a real session afterwards."""
    return MemoryLog.create(cloth=cloth, operator="study", config=config_dict(config), session_id="study")


_FORKED_MODELS = (None, None)


def _condition_star(args):
    model, image_model = _FORKED_MODELS
    return run_condition(model, *args, image_model=image_model)


def _n_outcomes(records: list[dict]) -> int:
    return sum(1 for r in records if r["type"] == "outcome")


def _save(records: list[dict], logs_dir, cloth: str, session: str = "study") -> Path:
    from analysis.logs import SessionLog

    log = SessionLog.create(logs_dir, cloth=cloth, operator="study", session_id=session,
                            source="station.study (simulated, auto-judged)")
    try:
        for rec in records[1:]:
            log.append({k: v for k, v in rec.items() if k != "id"})
    finally:
        log.close()
    return Path(log.path)


# ---------------------------------------------------------------- command line


def run(args) -> int:
    """``singulate station --study``: run a study from parsed arguments, print the results
    tables. Returns the exit code. The study stays in memory unless ``--logs`` is given."""
    from analysis.classifier import ModelFileError
    from analysis.image_model import ImageModelError
    from analysis.tables import render
    from station.rig import NotSimulated

    normalize(args, operator="study", logs=None)
    args.trials = 100 if args.trials is None else args.trials
    args.seed = 0 if args.seed is None else args.seed
    try:
        conditions = study_conditions(args)
        needs = {m for _, _, methods in conditions for m in methods}
        model = _study_model(args)      # loaded (or bootstrapped) whatever the methods, as before
        image_model = _study_image_model(args) if needs & IMAGE else None
        result = run_study(model, trials_per_method=args.trials, seed=args.seed, logs_dir=args.logs,
                           progress=_progress_printer(), workers=getattr(args, "workers", 1),
                           session=args.session, image_model=image_model, conditions=conditions)
    except (ModelFileError, ImageModelError, NotSimulated, ValueError) as exc:
        print(f"singulate station --study: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"n_trials": result.n_trials, "elapsed_s": round(result.elapsed_s, 2),
                          "table": result.table.to_dict()}, indent=2, default=str))
    else:
        print(render(result.table, args.format))
        print(f"{result.n_trials} simulated trials in {result.elapsed_s:.1f} s "
              f"({result.sim_time_s / 60:.0f} simulated minutes)")
    if result.session_dir is not None:
        print(f"singulate station --study: the study's log is {result.session_dir}", file=sys.stderr)
    else:
        print("singulate station --study: the study stayed in memory (give --logs DIR to keep it "
              "as a session)", file=sys.stderr)
    return 0


def study_conditions(args) -> list[tuple[str, int, tuple[str, ...]]]:
    """The conditions the command line asks for: ``--preset paper``, or every ``--cloth`` x
    ``--k`` with ``--methods``. ``ValueError`` names an unknown cloth or method."""
    from hw_daemons.world.cloth import CLOTHS

    if getattr(args, "preset", None) == PAPER_PLAN:
        given = sorted(args.given & {"cloth", "methods"})
        if given:
            raise ValueError("--preset paper sets the cloths and methods itself (drop "
                             + " and ".join(f"--{name}" for name in given) + ")")
        return paper_conditions(args.k if "k" in args.given else (1, 2))
    unknown = [c for c in args.cloth if c not in CLOTHS]
    if unknown:
        raise ValueError(f"unknown cloth {unknown[0]!r} (the simulator has {', '.join(CLOTHS)})")
    bad = [m for m in args.methods if m not in METHODS]
    if bad:
        raise ValueError(f"unknown method {bad[0]!r} (methods: {', '.join(METHODS)})")
    return [(cloth, k, tuple(args.methods)) for cloth in args.cloth for k in args.k]


def _study_model(args):
    """The tactile classifier: ``--model``, else the newest in ``--models``, else a bootstrap."""
    from analysis.classifier import load_model
    from station.bootstrap import ensure_model

    if args.model is not None:
        return load_model(args.model)
    model, report = ensure_model(SimRig(seed=args.seed + 10_000), args.logs or Path("logs"), args.models)
    print(report.message, file=sys.stderr)
    return model


def _study_image_model(args):
    """The image classifier: ``--image-model``, else the newest in ``--models``, else a bootstrap
    (simulated episodes with the camera's frames, ``station.bootstrap.ensure_image_model``)."""
    from analysis.image_model import load_image_model
    from station.bootstrap import ensure_image_model

    precision = getattr(args, "image_precision", "auto")
    if getattr(args, "image_model", None) is not None:
        model = load_image_model(args.image_model, precision=precision)
        print(f"image classifier {args.image_model}; predicts in {model.precision_note}", file=sys.stderr)
        return model
    model, report = ensure_image_model(SimRig(seed=args.seed + 20_000, camera=True),
                                       args.logs or Path("logs"), args.models, _progress_printer("image bootstrap"),
                                       precision=precision)
    print(report.message, file=sys.stderr)
    return model


def _progress_printer(what: str = "trials"):
    last = [0.0]

    def show(done, total, message):
        now = time.monotonic()
        if now - last[0] > 2.0 or done == total:
            last[0] = now
            print(f"  {done}/{total} {what} ({message})", file=sys.stderr)
    return show


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m station.study", description=__doc__.split("\n")[0],
                                     parents=[session_options(), experiment_options()])
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
