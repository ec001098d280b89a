"""Experiments without the UI, against the running daemons (``singulate station --headless``).

``run_headless`` runs the same engine as the operator station over a
``DaemonRig``. With ``auto_judge`` (simulator only) each outcome comes from
the world's ground truth; without it the outcome is asked on the terminal.
``--study`` (same options) runs in-process on ``SimRig`` instead: see
``station.study``.

Nothing is lost on Ctrl-C or a crash: every record is in the session log as
it happens, and ``--session NAME`` of an existing session resumes it.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Sequence

from analysis.vocabulary import OUTCOME_KEYS, OUTCOME_WORDS
from station.policies import FIXED_OPEN_LOOP, TACTILE_METHODS


class HeadlessError(Exception):
    """A headless run cannot start (the message says why)."""


def _add(group, parser: argparse.ArgumentParser, *flags: str, **kwargs) -> None:
    """Add an option unless the station's parser already has it (the UI's --config, --logs...)."""
    if any(f in parser._option_string_actions for f in flags):
        return
    group.add_argument(*flags, **kwargs)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``singulate station --headless`` and ``--study``.

    Options the station's UI already defines (``--config``, ``--logs``,
    ``--models``, ``--session``, ``--cloth``, ``--operator``) are shared, not
    redefined; ``run`` accepts either form of their values.
    """
    g = parser.add_argument_group("headless runs and studies")
    _add(g, parser, "--auto-judge", action="store_true",
         help="judge outcomes from the simulator's ground truth (simulator only)")
    _add(g, parser, "--k", type=int, nargs="+", default=[1], choices=[1, 2],
         help="target layers; several run one experiment each (default 1)")
    _add(g, parser, "--cloth", nargs="+", default=None,
         help="cloth(s); several run one experiment each (default gray_towel)")
    _add(g, parser, "--methods", nargs="+", default=list(TACTILE_METHODS),
         help="methods (default: Fixed-Open-Loop Random-Tactile Feedback-Tactile)")
    _add(g, parser, "--trials", type=int, default=None,
         help="trials per method (default 10 headless, 100 in a study)")
    _add(g, parser, "--seed", type=int, default=None,
         help="schedule seed (default: drawn and logged)")
    _add(g, parser, "--model", type=Path, default=None,
         help="classifier file (default: the newest in --models; in the simulator one is "
              "trained on simulated episodes if none exists)")
    _add(g, parser, "--models", default="models", metavar="DIR",
         help="folder of trained classifiers (default: ./models)")
    _add(g, parser, "--logs", default="logs", metavar="DIR", help="sessions folder (default logs/)")
    _add(g, parser, "--session", default=None, help="session name; an existing session is resumed")
    _add(g, parser, "--operator", default="headless")
    _add(g, parser, "--config", default=None, help="config file (default: built-in defaults)")
    _add(g, parser, "--pause-timeout", type=float, default=30.0,
         help="seconds to wait for a daemon that stopped answering before giving up")
    _add(g, parser, "--workers", type=int, default=1,
         help="--study: run the conditions in this many processes (default 1)")
    _add(g, parser, "--format", default="terminal", choices=["terminal", "markdown", "csv", "latex"],
         help="format of the results table")
    _add(g, parser, "--json", action="store_true", help="print the results as JSON")


def normalize_args(args) -> None:
    """One meaning for options shared with the UI: cloth a list, paths as Path."""
    cloth = getattr(args, "cloth", None)
    args.cloth = ["gray_towel"] if not cloth else ([cloth] if isinstance(cloth, str) else list(cloth))
    args.models = Path(getattr(args, "models", None) or "models")
    logs = getattr(args, "logs", None)
    args.logs = None if logs is None else Path(logs)
    for name, default in (("k", [1]), ("methods", list(TACTILE_METHODS)), ("trials", None),
                          ("seed", None), ("model", None), ("session", None),
                          ("operator", "headless"), ("config", None), ("pause_timeout", 30.0),
                          ("format", "terminal"), ("json", False), ("auto_judge", False),
                          ("workers", 1)):
        if not hasattr(args, name):
            setattr(args, name, default)
    if isinstance(args.k, int):
        args.k = [args.k]


def run(args) -> int:
    """Entry point for the lead's CLI: ``--study`` runs in-process, else headless over the daemons."""
    explicit_logs = getattr(args, "logs", "logs") not in (None, "logs", Path("logs"))
    normalize_args(args)
    if getattr(args, "study", False):
        from station import study
        if args.trials is None:
            args.trials = 100
        if args.seed is None:
            args.seed = 0
        if not explicit_logs:
            args.logs = None  # a study stays in memory unless asked
        return study.run(args)
    try:
        from hw_daemons.config import load_config
        config = load_config(args.config)
    except Exception as exc:
        print(f"singulate station --headless: {exc}", file=sys.stderr)
        return 2
    try:
        table = run_headless(config, target_ks=args.k, cloths=args.cloth, methods=args.methods,
                             trials_per_method=args.trials or 10, seed=args.seed,
                             auto_judge=args.auto_judge, logs_dir=args.logs or Path("logs"),
                             models_dir=args.models, model_path=args.model,
                             session=args.session, operator=args.operator,
                             pause_timeout=args.pause_timeout)
    except HeadlessError as exc:
        print(f"singulate station --headless: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("singulate station --headless: stopped (Ctrl-C); the session log has every record",
              file=sys.stderr)
        return 130
    if table is None:
        return 3
    _print_table(table, args)
    return 0


def _print_table(table, args) -> None:
    if args.json:
        import json
        print(json.dumps(table.to_dict(), indent=2, default=str))
    else:
        from analysis.verbs.tables import render
        print(render(table, args.format))


def run_headless(config, *, target_ks: Sequence[int] = (1,), cloths: Sequence[str] = ("gray_towel",),
                 methods: Sequence[str] = TACTILE_METHODS, trials_per_method: int = 10,
                 seed: int | None = None, auto_judge: bool = True, logs_dir: str | Path = "logs",
                 models_dir: str | Path = "models", model_path: str | Path | None = None,
                 session: str | None = None, operator: str = "headless",
                 pause_timeout: float = 30.0, rig=None,
                 ask: Callable[[str], str] = input, say: Callable[[str], None] | None = None):
    """Run experiments on the daemons; returns the session's results table.

    Parameters
    ----------
    config : hw_daemons.config.Config
    target_ks, cloths, methods, trials_per_method, seed : the experiments
        One experiment per (cloth, k).
    auto_judge : bool
        Outcomes from the simulator's ground truth; refused on a real robot.
    session : str, optional
        Session name; an existing one under ``logs_dir`` is resumed (its
        unfinished experiment continues before new ones start).
    rig : Rig, optional
        Default: a ``DaemonRig`` on ``config``.
    ask, say : callables
        Terminal input (for operator-judged outcomes) and output.

    Returns
    -------
    analysis.results.ResultsTable, or None when the run stopped early
    (a daemon stayed gone, or the emergency stop).
    """
    from analysis.classifier import ModelFileError, load_model
    from station.bootstrap import ensure_model, find_model
    from station.engine import Engine
    from station.rig import DaemonRig

    say = say or (lambda text: print(text, file=sys.stderr, flush=True))
    own_rig = rig is None
    if rig is None:
        try:
            rig = DaemonRig(config)
        except ValueError as exc:
            raise HeadlessError(str(exc)) from None
    try:
        if auto_judge and not rig.simulated:
            raise HeadlessError("--auto-judge needs the simulator's ground truth, and these "
                                "daemons drive a real robot: judge outcomes yourself (drop --auto-judge)")
        _wait_for_daemons(rig, say)
        try:
            found = model_path or find_model(models_dir)
            if found is not None:
                model = load_model(found)
                say(f"classifier {found}")
            elif rig.simulated:
                say("no classifier yet: collecting simulated training episodes (bootstrap)")
                model, report = ensure_model(rig, logs_dir, models_dir,
                                             lambda d, t, m: say(f"  [{d}/{t}] {m}"))
                say(report.message)
            elif any(m != FIXED_OPEN_LOOP for m in methods):
                raise HeadlessError(f"no classifier in {models_dir}: give --model PATH")
            else:
                model = None  # open loop only: the classifier is not needed
        except ModelFileError as exc:
            raise HeadlessError(str(exc)) from None
        logs_dir = Path(logs_dir)
        if session and (logs_dir / session).is_dir():
            engine = Engine.resume(logs_dir / session, rig, config=config, model=model)
            say(f"resumed session {session}")
        else:
            engine = Engine.create(logs_dir, rig, cloth=cloths[0], operator=operator,
                                   config=_config_dict(config), model=model, session_id=session)
            say(f"session {engine.log.session_id} in {logs_dir}")
        try:
            return _run_experiments(engine, rig, target_ks, cloths, methods, trials_per_method,
                                    seed, auto_judge, pause_timeout, ask, say)
        finally:
            engine.close()
    finally:
        if own_rig:
            rig.close()


def _run_experiments(engine, rig, target_ks, cloths, methods, trials_per_method, seed,
                     auto_judge, pause_timeout, ask, say):
    from station.engine import EngineError

    watcher = _PauseWatcher(engine, rig, pause_timeout, say)
    engine.subscribe(watcher)
    plan = [(cloth, k) for cloth in cloths for k in target_ks]
    current = engine.experiment
    if current is not None and not current.finished:
        say(f"continuing experiment {current.experiment_id}: trial {current.n_started + 1} "
            f"of {current.n_trials}")
        plan = [None] + plan
    try:
        for i, cond in enumerate(plan):
            if cond is not None:
                cloth, k = cond
                exp = engine.start_experiment(k, cloth, methods, trials_per_method,
                                              seed=None if seed is None else seed + i)
                say(f"experiment {exp.experiment_id}: k = {k}, {cloth}, {exp.n_trials} trials, "
                    f"seed {exp.seed}")
            while not engine.experiment.finished:
                if watcher.gave_up or engine.state == "stopped":
                    return None
                view = engine.begin_trial()
                done = engine.run_trial()
                if done.state != "awaiting_outcome":
                    say(f"trial {view.number}: {done.state}")
                    if watcher.gave_up or engine.state == "stopped":
                        return None
                    continue
                if auto_judge:
                    j = engine.auto_judge()
                    outcome, ftype, note = j.outcome, j.failure_type, j.reason
                    method = engine.record_outcome(outcome, ftype, note, judged_by="auto")
                else:
                    outcome, ftype, note = _ask_outcome(ask, done)
                    method = engine.record_outcome(outcome, ftype, note)
                say(f"trial {view.number}/{view.of}: {len(done.attempts)} attempt(s), {outcome}"
                    + (f" ({ftype})" if ftype else "") + f"  [{method}]")
                engine.release()
    except KeyboardInterrupt:
        engine.emergency_stop("Ctrl-C")
        raise
    except EngineError as exc:
        say(f"stopped: {exc}")
        return None
    return engine.results()


def _ask_outcome(ask, view):
    keys = " ".join(f"{key}={OUTCOME_WORDS[pair]}" for key, pair in OUTCOME_KEYS.items())
    prompt = f"trial {view.number}: outcome? {keys} (then an optional note): "
    while True:
        answer = ask(prompt).strip()
        key, _, note = answer.partition(" ")
        if key in OUTCOME_KEYS:
            outcome, ftype = OUTCOME_KEYS[key]
            return outcome, ftype, note.strip()
        print(f"  '{key}' is not one of {', '.join(OUTCOME_KEYS)}", file=sys.stderr)


class _PauseWatcher:
    """No operator to press 'continue': wait for the daemon to come back, or give up."""

    def __init__(self, engine, rig, timeout: float, say):
        self.engine, self.rig, self.timeout, self.say = engine, rig, timeout, say
        self.gave_up = False

    def __call__(self, event) -> None:
        if event.kind != "paused":
            return
        self.say(f"PAUSED: {event.message}")
        threading.Thread(target=self._wait, args=(event.data.get("daemon"),), daemon=True).start()

    def _wait(self, daemon: str) -> None:
        deadline = time.monotonic() + self.timeout
        time.sleep(0.5)
        while time.monotonic() < deadline:
            states = {d.name: d.liveness for d in self.rig.health()}
            if states.get(daemon, "alive") == "alive":
                self.say(f"{daemon} is back: continuing")
                self.engine.continue_run()
                return
            time.sleep(0.2)
        self.gave_up = True
        self.say(f"{daemon} did not come back within {self.timeout:g} s: aborting the trial")
        try:
            self.engine.abort_trial(f"{daemon} stopped answering")
        except Exception:
            pass


def _wait_for_daemons(rig, say, timeout: float = 5.0) -> None:
    """Heartbeats from every daemon before moving anything (rigs without daemons: at once)."""
    if getattr(rig, "_names", None) is None:
        return
    start = time.monotonic()
    deadline = start + timeout
    while time.monotonic() < deadline:
        health = rig.health()
        if time.monotonic() - start > 1.5 and not any(d.liveness == "alive" for d in health):
            break  # not one heartbeat in three periods: nothing is running
        if health and all(d.liveness == "alive" for d in health) \
                and len(health) >= len(getattr(rig, "_names", health)):
            return
        time.sleep(0.1)
    gone = [f"{d.name} ({d.liveness})" for d in rig.health() if d.liveness != "alive"]
    missing = set(getattr(rig, "_names", ())) - {d.name for d in rig.health()}
    raise HeadlessError("daemons not running or not answering: "
                        + ", ".join(gone + sorted(f"{m} (gone)" for m in missing))
                        + ". Start them with: singulate daemons --sim")


def _config_dict(config) -> dict:
    to_dict = getattr(config, "to_dict", None)
    return to_dict() if to_dict else dict(config or {})
