"""Experiments without the UI, against the running daemons (``singulate station --headless``).

``run_headless`` runs the same engine as the operator station over a
``DaemonRig``. With ``auto_judge`` (simulator only) each outcome comes from
the world's ground truth; without it the outcome is asked on the terminal.
``singulate station --study`` (the same options) runs in-process on
``SimRig`` instead: see ``station.study``.

Nothing is lost on a signal or a crash: every record is in the session log as
it happens, and ``--session NAME`` of an existing session resumes it.
SIGINT, SIGTERM and SIGHUP take the E-STOP path (``station.interrupts``):
the arm stops, the gripper opens, the trial cut short or waiting for its
outcome is logged as interrupted, and the exit code is 130 / 143 / 129.
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path
from typing import Callable, Sequence

from analysis.vocabulary import IMAGE, KEY_WORDS, OUTCOME_KEYS, outcome_keys
from station.interrupts import Interrupted, Interrupts, stop_the_robot
from station.options import normalize
from station.policies import FIXED_OPEN_LOOP, TACTILE_METHODS


class HeadlessError(Exception):
    """A headless run cannot start (the message says why)."""


def run(args) -> int:
    """``singulate station --headless``: experiments on the running daemons; prints the results."""
    normalize(args, operator="headless")
    try:
        from hw_daemons.config import load_config
        config = load_config(args.config)
        if args.base_port is not None:
            config.set("network.base_port", args.base_port)
    except Exception as exc:
        print(f"singulate station --headless: {exc}", file=sys.stderr)
        return 2
    with Interrupts() as interrupts:
        try:
            table = run_headless(config, target_ks=args.k, cloths=args.cloth, methods=args.methods,
                                 trials_per_method=args.trials or 10, seed=args.seed,
                                 auto_judge=args.auto_judge, logs_dir=args.logs,
                                 models_dir=args.models, model_path=args.model,
                                 image_model_path=args.image_model,
                                 image_precision=args.image_precision,
                                 session=args.session, operator=args.operator,
                                 pause_timeout=args.pause_timeout, interrupts=interrupts)
        except HeadlessError as exc:
            print(f"singulate station --headless: {exc}", file=sys.stderr)
            return 2
        except Interrupted:
            table = None
    if interrupts.received:
        return interrupts.report("singulate station --headless")
    if table is None:
        return 3
    print_table(table, args)
    return 0


def print_table(table, args) -> None:
    """The results table in ``--format`` (or ``--json``) on stdout."""
    if args.json:
        import json
        print(json.dumps(table.to_dict(), indent=2, default=str))
    else:
        from analysis.tables import render
        print(render(table, args.format))


def run_headless(config, *, target_ks: Sequence[int] = (1,), cloths: Sequence[str] = ("gray_towel",),
                 methods: Sequence[str] = TACTILE_METHODS, trials_per_method: int = 10,
                 seed: int | None = None, auto_judge: bool = True, logs_dir: str | Path = "logs",
                 models_dir: str | Path = "models", model_path: str | Path | None = None,
                 image_model_path: str | Path | None = None, image_precision: str = "auto",
                 session: str | None = None, operator: str = "headless",
                 pause_timeout: float = 30.0, rig=None,
                 ask: Callable[[str], str] = input, say: Callable[[str], None] | None = None,
                 interrupts: Interrupts | None = None):
    """Run experiments on the daemons; returns the session's results table.

    Parameters
    ----------
    config : hw_daemons.config.Config
    target_ks, cloths, methods, trials_per_method, seed : the experiments
        One experiment per (cloth, k).
    auto_judge : bool
        Outcomes from the simulator's ground truth; refused on a real robot.
    model_path, image_model_path : path, optional
        The tactile and the image classifier (default: the newest of each in ``models_dir``;
        in the simulator one is bootstrapped when none exists; the image one only when an
        image method runs).
    session : str, optional
        Session name; an existing one under ``logs_dir`` is resumed (its
        unfinished experiment continues before new ones start).
    rig : Rig, optional
        Default: a ``DaemonRig`` on ``config``.
    ask, say : callables
        Terminal input (for operator-judged outcomes) and output.
    interrupts : Interrupts, optional
        Installed signal handlers: a signal then stops the robot (the E-STOP
        path) and the run ends with the trial cut short logged as interrupted.

    Returns
    -------
    analysis.results.ResultsTable, or None when the run stopped early
    (a daemon stayed gone, or the emergency stop).
    """
    from analysis.classifier import ModelFileError, load_model
    from analysis.image_model import ImageModelError
    from station.bootstrap import ensure_model, find_model
    from station.rig import NotSimulated
    from station.engine import Engine
    from station.rig_daemons import DaemonRig
    from station.run_control import RunControl

    say = say or (lambda text: print(text, file=sys.stderr, flush=True))
    own_rig = rig is None
    if rig is None:
        try:
            rig = DaemonRig(config)
        except ValueError as exc:
            raise HeadlessError(str(exc)) from None
    control = RunControl(rig)    # one for the bootstrap and the session: a signal stops either
    if interrupts is not None:
        interrupts.on_signal = lambda name: stop_the_robot(control, name)
        typed = ask

        def ask(prompt: str) -> str:
            with interrupts.raising():   # no cancel token ends a wait for typed input
                return typed(prompt)
    engine = None
    try:
        if auto_judge and not rig.simulated:
            raise HeadlessError("--auto-judge needs the simulator's ground truth, and these "
                                "daemons drive a real robot: judge outcomes yourself (drop --auto-judge)")
        missing = rig.wait_ready(5.0, silent_after=1.5)
        if missing:
            raise HeadlessError(f"daemons not running or not answering: {', '.join(missing)}. "
                                "Start them with: singulate daemons --sim")
        if rig.stop_latched():
            raise HeadlessError("the arm's stop is still latched from an emergency stop before: "
                                "check the robot, then release it with: singulate call franka recover")
        try:
            found = model_path or find_model(models_dir)
            if found is not None:
                model = load_model(found)
                say(f"classifier {found}")
            elif rig.simulated:
                say("no classifier yet: collecting simulated training episodes (bootstrap)")
                model, report = ensure_model(rig, logs_dir, models_dir,
                                             lambda d, t, m: say(f"  [{d}/{t}] {m}"),
                                             control=control)
                say(report.message)
            elif any(m != FIXED_OPEN_LOOP for m in methods):
                raise HeadlessError(f"no classifier in {models_dir}: give --model PATH")
            else:
                model = None  # open loop only: the classifier is not needed
            image_model = _image_model(rig, methods, image_model_path, logs_dir, models_dir,
                                       control, say, image_precision)
        except (ModelFileError, ImageModelError, NotSimulated) as exc:
            raise HeadlessError(str(exc)) from None
        logs_dir = Path(logs_dir)
        if session and (logs_dir / session).is_dir():
            engine = Engine.resume(logs_dir / session, rig, config=config, model=model,
                                   image_model=image_model, control=control)
            say(f"resumed session {session}")
        else:
            engine = Engine.create(logs_dir, rig, cloth=cloths[0], operator=operator,
                                   config=config, model=model, image_model=image_model,
                                   session_id=session, control=control)
            say(f"session {engine.session_id} in {logs_dir}")
        return _run_experiments(engine, rig, target_ks, cloths, methods, trials_per_method,
                                seed, auto_judge, pause_timeout, ask, say)
    finally:
        if interrupts is not None and interrupts.received:
            interrupts.done.wait(10.0)   # the stop has run and the cut-short trial is logged
        if engine is not None:
            engine.close()
        if own_rig:
            rig.close()


def _image_model(rig, methods, path, logs_dir, models_dir, control, say, precision: str = "auto"):
    """The image classifier when an image method is asked for: ``path``, else the newest in
    ``models_dir``, else (simulator) a bootstrap; None when no image method runs. It predicts in
    ``precision`` (``--image-precision``), said in one line."""
    from analysis.image_model import load_image_model
    from station.bootstrap import ensure_image_model, find_image_model

    if not set(methods) & IMAGE:
        return None
    found = path or find_image_model(models_dir)
    if found is not None:
        model = load_image_model(found, precision=precision)
        say(f"image classifier {found}; predicts in {model.precision_note}")
        return model
    if not rig.simulated:
        raise HeadlessError(f"no image classifier in {models_dir}: give --image-model FILE "
                            "(singulate analysis train-image makes one)")
    say("no image classifier yet: collecting simulated training episodes with the camera (bootstrap)")
    model, report = ensure_image_model(rig, logs_dir, models_dir,
                                       lambda d, t, m: say(f"  [{d}/{t}] {m}"), control=control,
                                       precision=precision)
    say(report.message)
    return model


def _run_experiments(engine, rig, target_ks, cloths, methods, trials_per_method, seed,
                     auto_judge, pause_timeout, ask, say):
    from station.experiments import run_experiment
    from station.run_control import EngineError

    trials = engine.experiments
    watcher = _PauseWatcher(engine, rig, pause_timeout, say)
    engine.control.subscribe(watcher)
    plan = [(cloth, k) for cloth in cloths for k in target_ks]
    current = trials.current
    if current is not None and not current.finished:
        say(f"continuing experiment {current.experiment_id}: trial {current.n_started + 1} "
            f"of {current.n_trials}")
        plan = [None] + plan

    def outcome_of(view):
        if auto_judge:
            j = trials.auto_judge()
            return j.outcome, j.failure_type, j.reason, "auto"
        return (*_ask_outcome(ask, view), "operator")

    def after(view, method, answer):
        if answer is None:
            say(f"trial {view.number}: {view.state}; a make-up trial comes later")
            return
        outcome, ftype = answer[0], answer[1]
        say(f"trial {view.number}/{view.of}: {len(view.attempts)} attempt(s), {outcome}"
            + (f" ({ftype})" if ftype else ""))

    def revealed(event):
        # the methods only once the experiment is over (blinding: docs/station.md)
        from station.events import ExperimentEnded
        if isinstance(event, ExperimentEnded):
            say(f"experiment {event.experiment.experiment_id} {event.reason}; methods: "
                + ", ".join(f"{t.number} {t.method}" for t in event.trials))
    engine.subscribe(revealed)

    try:
        for i, cond in enumerate(plan):
            if cond is not None:
                cloth, k = cond
                exp = trials.start_experiment(k, cloth, methods, trials_per_method,
                                              seed=None if seed is None else seed + i)
                say(f"experiment {exp.experiment_id}: k = {k}, {cloth}, {exp.n_trials} trials, "
                    f"seed {exp.seed}")
            if not run_experiment(trials, outcome_of, after=after,
                                  keep_going=lambda: not watcher.gave_up):
                return None
    except KeyboardInterrupt:
        engine.control.emergency_stop("Ctrl-C")
        raise
    except EngineError as exc:
        say(f"stopped: {exc}")
        return None
    return trials.results()


def _ask_outcome(ask, view):
    fits = outcome_keys(view.lifted)
    keys = " ".join(f"{key}={words}" for key, words in KEY_WORDS[view.lifted].items())
    ended = "after the lift" if view.lifted else "attempts used up"
    prompt = f"trial {view.number} ({ended}): what do you see? {keys} (then an optional note): "
    while True:
        answer = ask(prompt).strip()
        key, _, note = answer.partition(" ")
        if key in fits:
            outcome, ftype = OUTCOME_KEYS[key]
            return outcome, ftype, note.strip()
        print(f"  '{key}' is not one of {', '.join(fits)}", file=sys.stderr)


class _PauseWatcher:
    """No operator to press 'continue': wait for the daemon to come back, or give up;
    when the session log cannot be written, try again every ``LOG_RETRY_S`` until it is
    (giving up would lose the records the log holds)."""

    LOG_RETRY_S = 2.0

    def __init__(self, engine, rig, timeout: float, say):
        self.engine, self.rig, self.timeout, self.say = engine, rig, timeout, say
        self.gave_up = False
        self._retrying = threading.Event()

    def __call__(self, event) -> None:
        from station.events import Paused, Resumed

        if isinstance(event, Resumed) and self._retrying.is_set():
            self.say("the session log is written again: continuing")
        if not isinstance(event, Paused):
            return
        if event.source == "log":
            if not self._retrying.is_set():   # one line, then quiet retries
                self._retrying.set()
                self.say(f"PAUSED: {event.message} Retrying every {self.LOG_RETRY_S:g} s.")
                threading.Thread(target=self._retry_log, daemon=True).start()
            return
        self.say(f"PAUSED: {event.message}")
        threading.Thread(target=self._wait, args=(event.source,), daemon=True).start()

    def _retry_log(self) -> None:
        control = self.engine.control
        while control.pause_source == "log":
            time.sleep(self.LOG_RETRY_S)
            control.continue_run()
        self._retrying.clear()

    def _wait(self, daemon: str) -> None:
        deadline = time.monotonic() + self.timeout
        time.sleep(0.5)
        while time.monotonic() < deadline:
            states = {d.name: d.liveness for d in self.rig.health()}
            if states.get(daemon, "alive") == "alive":
                self.say(f"{daemon} is back: continuing")
                self.engine.control.continue_run()
                return
            time.sleep(0.2)
        self.gave_up = True
        self.say(f"{daemon} did not come back within {self.timeout:g} s: aborting the trial")
        try:
            self.engine.experiments.abort_trial(f"{daemon} stopped answering")
        except Exception:
            pass
