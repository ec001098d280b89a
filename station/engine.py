"""The experiment engine: training episodes, blinded trials, outcomes, resume.

The operator station (Textual UI), the headless runner and the simulation
studies all drive the robot through one ``Engine``. It owns a ``Rig``
(``station.rig``), a session log (``analysis.logs.SessionLog``) and a
classifier (``analysis.classifier.load_model``), and writes every step to the
log as it happens: the log is the single source of truth.

Threading
---------
Methods that move the robot (``collect_episode``, ``collect_batch``,
``run_trial``, ``release``) block until done; call them from one worker
thread. Only one runs at a time (a second call raises ``EngineBusy``).
``abort_trial``, ``stop_collection``, ``emergency_stop``, ``continue_run``
and every read-only method (views, counts, results) are safe from any
thread; a running trial notices an abort or stop within ~0.1 s.

Typical trial loop (the UI runs the blocking calls in a worker)::

    engine.start_experiment(1, "gray_towel", trials_per_method=10)
    while not engine.experiment.finished:
        # the operator lays the cloth and confirms
        engine.begin_trial()            # draws the method (hidden), writes trial_start
        view = engine.run_trial()       # attempts; view.state == "awaiting_outcome"
        method = engine.record_outcome("success")   # or auto_judge() in the simulator
        engine.release()                # open the gripper, back to the start pose

Events
------
``engine.subscribe(callback)`` registers ``callback(event: EngineEvent)``. It is
called in the engine's worker thread (a Textual app should hop to its own
thread with ``call_from_thread``). Exceptions in callbacks are swallowed and
counted in ``engine.callback_errors``. ``event.kind`` is one of:

==================  =================================================================
kind                data
==================  =================================================================
``step``            ``{"step": str}`` one robot step: start_pose, down, slide, lift,
                    baseline, close, record, decide, final_lift, open
``episode``         ``{"episode": EpisodeView}`` a training episode was recorded
``episode_updated`` ``{"episode": EpisodeView}`` labelled, relabelled, discarded, restored, undone
``experiment``      ``{"experiment": ExperimentView}`` an experiment started or resumed
``trial_started``   ``{"trial": TrialView}`` the method was drawn (not shown!)
``attempt``         ``{"trial": TrialView, "attempt": AttemptView}``
``trial_finished``  ``{"trial": TrialView}`` attempts done; waiting for the outcome
``trial_aborted``   ``{"trial": TrialView, "reason": str}``
``outcome``         ``{"trial": TrialView, "method": str}`` the method is revealed here
``paused``          ``{"daemon": str, "message": str}`` a daemon stopped answering;
                    nothing moves until ``continue_run()``
``resumed``         ``{}`` the operator continued after a pause
``emergency_stop``  ``{"reason": str}``
``interrupted``     ``{"trial": TrialView}`` found on resume: started, never finished
``progress``        ``{"done": int, "total": int, "message": str}`` (batches, bootstrap)
==================  =================================================================

Blinding
--------
The method drawn for a trial is in the log (``trial_start``) but in nothing
the UI receives before the outcome: ``TrialView.method`` is ``None`` and no
event carries the method until ``record_outcome`` returns it (and the
``outcome`` event repeats it).
"""

from __future__ import annotations

import math
import random
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from analysis.vocabulary import LABELS, check_outcome
from station.policies import TACTILE_METHODS, Heights, Policy, make_policy
from station.rig import NotSimulated, Readings, Rig, RigInterrupted, RigUnavailable
from station.schedule import TrialSchedule

#: Durations on the skin's clock (s).
BASELINE_S = 0.1       # pre-contact readings kept for tare
EPISODE_S = 1.0        # readings recorded while closed in a training episode
DECISION_S = 0.45      # the attempt's decision window (~160 readings at 400 Hz)


class EngineError(Exception):
    """A request the engine cannot carry out now; the message says why."""


class EngineBusy(EngineError):
    """Another robot-moving call is already running."""


class EngineStopped(EngineError):
    """The emergency stop is engaged; call ``clear_stop()`` first."""


# ---------------------------------------------------------------- views


@dataclass(frozen=True)
class EngineEvent:
    """Something the UI may show. See the module docstring for kinds."""

    kind: str
    message: str = ""
    data: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class EpisodeView:
    """A training episode as the operator sees it.

    ``label`` is the current label (the last ``label`` record), ``None`` while
    unlabelled; ``discarded`` follows discard/restore records.
    """

    episode_id: str
    number: int
    cloth: str
    intended_layers: int
    height_m: float
    n_readings: int
    label: int | None = None
    discarded: bool = False


@dataclass(frozen=True)
class AttemptView:
    """One grasp attempt: height, the classifier's window decision, the action taken."""

    n: int
    height_m: float
    decision: int | None
    counts: tuple[int, ...]   # readings predicted 0, 1, 2, 3 layers
    action: str
    n_readings: int


@dataclass(frozen=True)
class TrialView:
    """A trial as the UI may show it: no method until the outcome is recorded.

    ``state``: ``"ready"`` (method drawn, not run), ``"running"``,
    ``"paused"``, ``"awaiting_outcome"``, ``"done"``, ``"aborted"``,
    ``"interrupted"``. ``method`` stays ``None`` until ``state == "done"``.
    """

    trial_id: str
    experiment_id: str
    number: int            # 1-based within the experiment
    of: int                # trials in the experiment
    target_k: int
    cloth: str
    state: str
    attempts: tuple[AttemptView, ...] = ()
    outcome: str | None = None
    failure_type: str | None = None
    note: str = ""
    method: str | None = None


@dataclass(frozen=True)
class ExperimentView:
    """An experiment's settings and progress."""

    experiment_id: str
    target_k: int
    cloth: str
    methods: tuple[str, ...]
    trials_per_method: int
    seed: int
    n_trials: int
    n_started: int
    n_done: int

    @property
    def finished(self) -> bool:
        return self.n_started >= self.n_trials


@dataclass(frozen=True)
class Judgement:
    """An outcome judged from the simulator's ground truth, with the rule that fired."""

    outcome: str
    failure_type: str | None
    reason: str


# ---------------------------------------------------------------- internal state


@dataclass
class _Episode:
    episode_id: str
    number: int
    cloth: str
    intended_layers: int
    height_m: float
    n_readings: int
    label: int | None = None
    discarded: bool = False
    truth: dict | None = None

    def view(self) -> EpisodeView:
        return EpisodeView(self.episode_id, self.number, self.cloth, self.intended_layers,
                           self.height_m, self.n_readings, self.label, self.discarded)


@dataclass
class _Experiment:
    experiment_id: str
    target_k: int
    cloth: str
    methods: tuple[str, ...]
    trials_per_method: int
    seed: int
    heights: Heights
    schedule: TrialSchedule
    next_index: int = 0
    trials: list["_Trial"] = field(default_factory=list)

    def view(self) -> ExperimentView:
        done = sum(t.state in ("done", "aborted", "interrupted") for t in self.trials)
        return ExperimentView(self.experiment_id, self.target_k, self.cloth, self.methods,
                              self.trials_per_method, self.seed, len(self.schedule),
                              self.next_index, done)


@dataclass
class _Trial:
    trial_id: str
    experiment: _Experiment
    index: int
    method: str
    block: int
    policy_seed: int
    state: str = "ready"
    attempts: list[AttemptView] = field(default_factory=list)
    truths: list[dict | None] = field(default_factory=list)  # ground truth at each close
    final_truth: dict | None = None                          # after the final lift
    lifted: bool = False
    outcome: str | None = None
    failure_type: str | None = None
    note: str = ""

    def view(self) -> TrialView:
        exp = self.experiment
        return TrialView(self.trial_id, exp.experiment_id, self.index + 1, len(exp.schedule),
                         exp.target_k, exp.cloth, self.state, tuple(self.attempts),
                         self.outcome, self.failure_type, self.note,
                         self.method if self.state == "done" else None)


# ---------------------------------------------------------------- classifier glue


def model_is_tared(model) -> bool:
    """True when the model was trained on tared readings (each episode's baseline mean subtracted)."""
    meta = getattr(model, "metadata", None) or {}
    return bool((meta.get("training") or {}).get("tared", False))


def window_decision(model, readings: Readings, baseline: Readings | None = None
                    ) -> tuple[int | None, list[int], tuple[int, ...]]:
    """Classify every reading of a window; the decision is the mode.

    A model trained on tared readings (``model_is_tared``) gets the window
    minus the mean of ``baseline`` (the readings just before the close), as
    its training episodes had. Returns ``(decision, predictions, counts)``
    with ``counts[c]`` the readings predicted c layers (c = 0..3);
    ``(None, [], ())`` for an empty window or no model. Ties go to the fewest
    layers (``analysis.classifier.Decision``).
    """
    if model is None or len(readings) == 0:
        return None, [], ()
    b = readings.b
    if model_is_tared(model):
        if baseline is None or len(baseline) == 0:
            raise EngineError("the classifier was trained on tared readings but this attempt "
                              "has no baseline readings to tare with")
        b = (b.astype(np.float64) - baseline.b.astype(np.float64).mean(axis=0)).astype(np.float32)
    if hasattr(model, "decide"):
        d = model.decide(b)
        return int(d.mode), [int(p) for p in d.predictions], tuple(int(c) for c in d.counts)
    preds = np.asarray(model.predict(b)).astype(np.int64)
    counts = np.bincount(preds, minlength=4)
    return int(np.argmax(counts)), [int(p) for p in preds], tuple(int(c) for c in counts)


#: Ground-truth fields kept in the log (the world's full state is larger).
TRUTH_FIELDS = ("cloth", "layers_pinched", "layers_held", "slipped", "crumpled",
                "entry_height_m", "holding")


# ---------------------------------------------------------------- auto judge


def judge(target_k: int, uses_feedback: bool, lifted: bool,
          pinched: Sequence[int | None], held: int | None, slipped: bool = False) -> Judgement:
    """The outcome of a trial from the simulator's ground truth.

    Parameters
    ----------
    target_k : int
    uses_feedback : bool
        False for Fixed-Open-Loop (its one grasp ends with the lift whatever
        the classifier says, so it can only have grasp failures).
    lifted : bool
        The trial ended with the final lift (the classifier said k, or open loop).
    pinched : sequence of int
        Layers pinched at each attempt's close, in order.
    held : int or None
        Layers held after the final lift (None if there was no lift).
    slipped : bool
        The world reports layers slipped out during the lift.

    Rules
    -----
    1. lifted and held == k: ``success``.
    2. Open loop: pinched != k -> ``grasp_failure/wrong_layers``; pinched == k
       but not held -> ``grasp_failure/slipped``.
    3. Lifted because the classifier said k, but pinched != k:
       ``prediction_failure/premature``.
    4. Lifted with pinched == k but held != k: ``grasp_failure/slipped``.
    5. Attempts exhausted although some attempt had k pinched:
       ``prediction_failure/exhausted``.
    6. Attempts exhausted and no attempt had k pinched:
       ``grasp_failure/wrong_layers``.
    """
    last = pinched[-1] if pinched else None
    if lifted and held == target_k:
        return Judgement("success", None, f"held {held} == k after the lift")
    if not uses_feedback:
        if last != target_k:
            return Judgement("grasp_failure", "wrong_layers", f"pinched {last}, k = {target_k}")
        return Judgement("grasp_failure", "slipped", f"pinched {last} but held {held} after the lift")
    if lifted:
        if last != target_k:
            return Judgement("prediction_failure", "premature",
                             f"classifier said {target_k} but {last} pinched")
        return Judgement("grasp_failure", "slipped",
                         f"pinched {last} == k but held {held} after the lift"
                         + (" (slipped)" if slipped else ""))
    if any(p == target_k for p in pinched):
        return Judgement("prediction_failure", "exhausted",
                         f"{len(pinched)} attempts; k was pinched in some but the classifier never said so")
    return Judgement("grasp_failure", "wrong_layers",
                     f"{len(pinched)} attempts; never pinched k = {target_k}")


# ---------------------------------------------------------------- the engine


class Engine:
    """Runs training episodes and blinded trials on a rig, writing the session log.

    Parameters
    ----------
    rig : Rig
        ``DaemonRig`` (over the wire) or ``SimRig`` (in-process).
    log : analysis.logs.SessionLog
        The open session; anything with ``append(record) -> id`` and ``records``.
    config : mapping, optional
        The station config (``[heights]`` is read).
    model : optional
        A classifier from ``analysis.classifier.load_model`` (``predict(b)``).
    seed : int, optional
        Seeds the episode heights and batch orders.
    cloth : str, optional
        Cloth of training episodes; defaults to the session record's cloth.
    """

    def __init__(self, rig: Rig, log, *, config: Mapping | None = None, model=None,
                 seed: int | None = None, cloth: str | None = None):
        self.rig = rig
        self.log = log
        self.config = config or {}
        self.model = model
        self.heights = Heights.from_config(self.config)
        self._rng = random.Random(seed)
        self._seed_source = random.Random()  # experiment seeds when none given
        session = next((r for r in getattr(log, "records", []) if r.get("type") == "session"), {})
        self.cloth = cloth or session.get("cloth") or "gray_towel"
        self._subscribers: list[Callable[[EngineEvent], None]] = []
        self.callback_errors = 0
        self._lock = threading.RLock()
        self._busy = threading.Lock()
        self._cancel = threading.Event()
        self._continue = threading.Event()
        self._abort_reason: str | None = None
        self._stop_batch = False
        self._stopped: str | None = None
        self._paused: tuple[str, str] | None = None
        self._episodes: dict[str, _Episode] = {}
        self._undo: list[dict] = []   # label/discard/restore actions that can be undone
        self._experiments: list[_Experiment] = []
        self._trial: _Trial | None = None          # the current (not yet judged) trial
        self._last_judged: _Trial | None = None    # the trial whose outcome may be corrected
        rig.cancel = self._cancel

    # ------------------------------------------------------------ construction

    @classmethod
    def create(cls, logs_dir: str | Path, rig: Rig, *, cloth: str = "gray_towel",
               operator: str = "", config: Mapping | None = None, model=None,
               seed: int | None = None, session_id: str | None = None) -> "Engine":
        """Start a new session under ``logs_dir`` and an engine writing to it."""
        from analysis.logs import SessionLog
        logged = config.to_dict() if hasattr(config, "to_dict") else dict(config or {})
        kwargs = {"cloth": cloth, "operator": operator, "config": logged}
        if session_id:
            kwargs["session_id"] = session_id
        log = SessionLog.create(Path(logs_dir), **kwargs)
        return cls(rig, log, config=config, model=model, seed=seed, cloth=cloth)

    @classmethod
    def resume(cls, session_dir: str | Path, rig: Rig, *, config: Mapping | None = None,
               model=None, seed: int | None = None) -> "Engine":
        """Reopen a session and continue where it stopped.

        Every episode, label and trial in the log is restored. A trial with a
        ``trial_start`` but no outcome (the station died mid-trial) gets a
        ``trial_interrupted`` record. The last experiment's schedule is
        recomputed from its logged seed and continues after the trials
        already started.
        """
        from analysis.logs import SessionLog
        log = SessionLog.open(Path(session_dir))
        engine = cls(rig, log, config=config, model=model, seed=seed)
        engine._replay(log.records)
        for exp in engine._experiments:
            for trial in exp.trials:
                if trial.state in ("ready", "running", "paused", "awaiting_outcome"):
                    engine._append({"type": "trial_interrupted", "trial": trial.trial_id,
                                    "reason": "session ended before an outcome was recorded"})
                    trial.state = "interrupted"
                    engine._emit("interrupted", f"trial {trial.index + 1} was interrupted",
                                 trial=trial.view())
        engine._trial = None
        if engine._experiments:
            engine._emit("experiment", "experiment resumed",
                         experiment=engine._experiments[-1].view())
        return engine

    # ------------------------------------------------------------ events

    def subscribe(self, callback: Callable[[EngineEvent], None]) -> Callable[[], None]:
        """Call ``callback(event)`` for every event; returns an unsubscribe function."""
        with self._lock:
            self._subscribers.append(callback)

        def unsubscribe():
            with self._lock:
                if callback in self._subscribers:
                    self._subscribers.remove(callback)
        return unsubscribe

    def _emit(self, _kind: str, _message: str = "", **data) -> None:
        event = EngineEvent(_kind, _message, data)
        for callback in list(self._subscribers):
            try:
                callback(event)
            except Exception:  # a broken display must not break a trial
                self.callback_errors += 1

    # ------------------------------------------------------------ state

    @property
    def state(self) -> str:
        """``"stopped"``, ``"paused"``, ``"busy"``, ``"awaiting_outcome"`` or ``"idle"``."""
        if self._stopped:
            return "stopped"
        if self._paused:
            return "paused"
        if self._busy.locked():
            return "busy"
        if self._trial is not None and self._trial.state == "awaiting_outcome":
            return "awaiting_outcome"
        return "idle"

    @property
    def pause_reason(self) -> str | None:
        """Why the run is paused (daemon and message), or ``None``."""
        return None if self._paused is None else f"{self._paused[0]}: {self._paused[1]}"

    def _append(self, record: dict) -> str:
        return self.log.append(record)

    # ------------------------------------------------------------ robot motion helpers

    def _check(self) -> None:
        if self._stopped:
            raise RigInterrupted(f"emergency stop: {self._stopped}")
        if self._cancel.is_set():
            raise RigInterrupted(self._abort_reason or "aborted")

    def _step(self, name: str, fn: Callable, *args):
        self._check()
        self._emit("step", name, step=name)
        result = fn(*args)
        self._check()
        return result

    def _grasp(self, height: float) -> tuple[Readings, float]:
        """Start pose, down to ``height``, slide, lift; returns the baseline and dz."""
        h = self.heights
        self._step("open", self.rig.open_gripper)
        self._step("start_pose", self.rig.start_pose)
        dz = height - self.rig.start_z()
        self._step("down", self.rig.move, 0.0, 0.0, dz)
        self._step("slide", self.rig.move, h.d_slide, 0.0, 0.0)
        self._step("lift", self.rig.move, 0.0, 0.0, h.d_lift)
        baseline = self._step("baseline", self.rig.baseline, BASELINE_S)
        self._step("close", self.rig.close_gripper)
        return baseline, dz

    def _truth(self) -> dict | None:
        if not self.rig.simulated:
            return None
        try:
            truth = self.rig.ground_truth()
        except NotSimulated:
            return None
        return {k: truth[k] for k in TRUTH_FIELDS if k in truth}

    def _claim(self) -> None:
        if self._stopped:
            raise EngineStopped(f"emergency stop engaged ({self._stopped}); clear_stop() first")
        if not self._busy.acquire(blocking=False):
            raise EngineBusy("the robot is busy with another episode or trial")
        self._cancel.clear()
        self._abort_reason = None

    def _with_pause(self, fn: Callable):
        """Run ``fn``; when a daemon stops answering, pause until ``continue_run`` and redo it."""
        while True:
            try:
                return fn()
            except RigUnavailable as exc:
                self._pause(exc)

    def _pause(self, exc: RigUnavailable) -> None:
        self._paused = (exc.daemon, exc.message)
        self._continue.clear()
        self._emit("paused", f"{exc.daemon} stopped answering: {exc.message}. "
                   "Nothing moves until you continue.", daemon=exc.daemon, message=exc.message)
        while not self._continue.wait(0.05):
            if self._cancel.is_set() or self._stopped:
                self._paused = None
                self._check()
        self._paused = None
        self._emit("resumed", "continuing")

    def continue_run(self) -> None:
        """The operator fixed the daemon: redo the interrupted step from the start pose."""
        self._continue.set()

    def release(self) -> None:
        """Open the gripper and go back to the start pose (after the operator inspected the grasp)."""
        self._claim()
        try:
            self._with_pause(lambda: (self._step("open", self.rig.open_gripper),
                                      self._step("start_pose", self.rig.start_pose)))
        finally:
            self._busy.release()

    # ------------------------------------------------------------ emergency stop / abort

    def emergency_stop(self, reason: str = "operator") -> None:
        """Stop the arm and open the gripper now, abort the running trial, stop the run.

        Safe from any thread. Nothing moves again until ``clear_stop()``.
        """
        self._stopped = reason or "operator"
        self._cancel.set()
        try:
            self.rig.stop()
        finally:
            self._emit("emergency_stop", f"EMERGENCY STOP ({self._stopped})", reason=self._stopped)
            with self._lock:
                trial = self._trial
                if trial is not None and trial.state == "ready":
                    self._abort(trial, f"emergency stop: {self._stopped}")

    def clear_stop(self) -> None:
        """Release the emergency stop (the operator checked the robot): the arm may move again.

        Recovering the arm is a command (call it from the robot worker). If it
        fails (``RigUnavailable``/``RigRefused``), the stop stays engaged.
        """
        self._cancel.clear()  # else the recover command itself would be cut short
        try:
            self.rig.recover()
        except Exception:
            self._cancel.set()
            raise
        self._stopped = None

    def stop_collection(self, reason: str = "operator") -> None:
        """End a running ``collect_episode``/``collect_batch`` (nothing is logged for the
        episode cut short; a batch stops after it). Any thread; the robot opens and stays."""
        self._abort_reason = f"collection stopped: {reason}"
        self._stop_batch = True
        self._cancel.set()

    def abort_trial(self, reason: str = "operator") -> None:
        """Abort the current trial (running or not); writes ``trial_aborted``. Any thread."""
        with self._lock:
            trial = self._trial
            if trial is None:
                raise EngineError("no trial to abort")
            if trial.state in ("running", "paused"):
                self._abort_reason = f"aborted: {reason}"
                self._cancel.set()  # the running loop writes the record and returns
                return
            self._abort(trial, reason)

    def _abort(self, trial: _Trial, reason: str) -> None:
        self._append({"type": "trial_aborted", "trial": trial.trial_id, "reason": reason})
        trial.state = "aborted"
        self._trial = None
        self._emit("trial_aborted", f"trial {trial.index + 1} aborted: {reason}",
                   trial=trial.view(), reason=reason)

    # ------------------------------------------------------------ training episodes

    def collect_episode(self, intended_layers: int, cloth: str | None = None) -> EpisodeView:
        """Record one training episode (the paper's protocol); label stays null.

        The approach height is drawn uniformly within ± ``episode_jitter``
        (2 mm) of the nominal height for ``intended_layers``. The episode
        record is written at once; label it with ``label_episode``.

        Raises ``RigInterrupted`` when an emergency stop cut it short (nothing
        is logged for it), ``EngineStopped`` while the stop is engaged and
        ``RigRefused`` when a daemon refused a motion.
        """
        nominal = self.heights.nominal(int(intended_layers))
        self._claim()
        try:
            height = round(nominal + self._rng.uniform(-self.heights.episode_jitter,
                                                       self.heights.episode_jitter), 6)
            return self._with_pause(lambda: self._episode(int(intended_layers), height,
                                                          cloth or self.cloth))
        except RigInterrupted:
            self._safe_open()
            raise
        finally:
            self._busy.release()

    def _episode(self, intended: int, height: float, cloth: str) -> EpisodeView:
        baseline, _ = self._grasp(height)
        readings = self._step("record", self.rig.record, EPISODE_S)
        truth = self._truth()
        self._step("open", self.rig.open_gripper)
        self._step("start_pose", self.rig.start_pose)
        record = {"type": "episode", "cloth": cloth, "intended_layers": intended,
                  "height_m": height, "label": None, "readings": readings.as_record(),
                  "baseline": baseline.as_record(), "t_close": readings.t_start,
                  "t_open": readings.t_end, "gaps": readings.gaps}
        if truth is not None:
            record["sim_truth"] = truth
        eid = self._append(record)
        with self._lock:
            ep = _Episode(eid, len(self._episodes) + 1, cloth, intended, height, len(readings),
                          truth=truth)
            self._episodes[eid] = ep
        view = ep.view()
        self._emit("episode", f"episode {ep.number}: {len(readings)} readings at {height:.4f} m",
                   episode=view)
        return view

    def batch_order(self, n_per_label: int, labels: Sequence[int] = (0, 1, 2, 3)) -> list[int]:
        """The shuffled list of intended layer counts for a batch."""
        order = [int(l) for l in labels for _ in range(int(n_per_label))]
        self._rng.shuffle(order)
        return order

    def collect_batch(self, n_per_label: int, labels: Sequence[int] = (0, 1, 2, 3), *,
                      label_from_truth: bool = False, reset_stack: bool = True
                      ) -> Iterator[EpisodeView]:
        """Collect ``n_per_label`` episodes per label in a shuffled order (a generator).

        Yields each ``EpisodeView`` as it is recorded, so the operator can
        label as they come. ``label_from_truth`` (simulator only) labels each
        episode with the layers the world says were pinched. In the simulator
        the stack is re-laid before each episode unless ``reset_stack=False``.
        ``stop_collection()`` (or ``emergency_stop``) from another thread
        ends the batch: the episode in progress raises ``RigInterrupted``.
        """
        if label_from_truth and not self.rig.simulated:
            raise NotSimulated("labels from ground truth need the simulator")
        order = self.batch_order(n_per_label, labels)
        self._stop_batch = False
        for i, layers in enumerate(order):
            if self._stopped or self._stop_batch:
                return
            if reset_stack and self.rig.simulated:
                self.rig.set_cloth(self.cloth)
            view = self.collect_episode(layers)
            if label_from_truth:
                truth = self._episodes[view.episode_id].truth or {}
                pinched = truth.get("layers_pinched", truth.get("layers_held"))
                if pinched is not None:
                    view = self.label_episode(view.episode_id, min(int(pinched), 3),
                                              by="ground_truth")
            self._emit("progress", f"episode {i + 1} of {len(order)}", done=i + 1,
                       total=len(order))
            yield view

    def label_episode(self, episode_id: str, label: int | None, *, by: str = "operator"
                      ) -> EpisodeView:
        """Label (or relabel) an episode: writes a ``label`` record; the last one wins."""
        if label is not None and (isinstance(label, bool) or label not in LABELS):
            raise ValueError(f"label must be 0-3, got {label!r}")
        with self._lock:
            ep = self._get_episode(episode_id)
            rid = self._append({"type": "label", "episode": episode_id, "label": label, "by": by})
            self._undo.append({"id": rid, "episode": episode_id, "kind": "label",
                               "previous": ep.label})
            ep.label = label
        return self._updated(ep, f"episode {ep.number} labelled {label}")

    def discard_episode(self, episode_id: str, reason: str = "") -> EpisodeView:
        """Discard an episode from training (a ``discard`` record; undo restores it)."""
        with self._lock:
            ep = self._get_episode(episode_id)
            rid = self._append({"type": "discard", "episode": episode_id, "reason": reason})
            self._undo.append({"id": rid, "episode": episode_id, "kind": "discard",
                               "previous": ep.discarded})
            ep.discarded = True
        return self._updated(ep, f"episode {ep.number} discarded")

    def restore_episode(self, episode_id: str) -> EpisodeView:
        """Take a discarded episode back (a ``restore`` record)."""
        with self._lock:
            ep = self._get_episode(episode_id)
            rid = self._append({"type": "restore", "episode": episode_id})
            self._undo.append({"id": rid, "episode": episode_id, "kind": "restore",
                               "previous": ep.discarded})
            ep.discarded = False
        return self._updated(ep, f"episode {ep.number} restored")

    def undo(self) -> EpisodeView | None:
        """Revert the last label/discard/restore by writing the inverse record.

        Returns the episode as it is now, or ``None`` when there is nothing to undo.
        """
        with self._lock:
            if not self._undo:
                return None
            action = self._undo.pop()
            ep = self._get_episode(action["episode"])
            if action["kind"] == "label":
                self._append({"type": "label", "episode": ep.episode_id,
                              "label": action["previous"], "by": "undo", "undo_of": action["id"]})
                ep.label = action["previous"]
            elif action["previous"]:
                self._append({"type": "discard", "episode": ep.episode_id, "reason": "undo",
                              "undo_of": action["id"]})
                ep.discarded = True
            else:
                self._append({"type": "restore", "episode": ep.episode_id,
                              "undo_of": action["id"]})
                ep.discarded = False
        return self._updated(ep, f"undid {action['kind']} of episode {ep.number}")

    def _get_episode(self, episode_id: str) -> _Episode:
        try:
            return self._episodes[episode_id]
        except KeyError:
            raise EngineError(f"no episode {episode_id!r} in this session") from None

    def _updated(self, ep: _Episode, message: str) -> EpisodeView:
        view = ep.view()
        self._emit("episode_updated", message, episode=view)
        return view

    def episodes(self) -> list[EpisodeView]:
        """All episodes of the session, in order, with their current labels."""
        with self._lock:
            return [ep.view() for ep in self._episodes.values()]

    def episode_counts(self) -> dict[str, dict]:
        """Kept (not discarded) episodes per cloth and label: ``{cloth: {0: n, ..., None: n}}``."""
        counts: dict[str, dict] = {}
        with self._lock:
            for ep in self._episodes.values():
                if ep.discarded:
                    continue
                per = counts.setdefault(ep.cloth, {0: 0, 1: 0, 2: 0, 3: 0, None: 0})
                per[ep.label] = per.get(ep.label, 0) + 1
        return counts

    # ------------------------------------------------------------ experiments and trials

    def start_experiment(self, target_k: int, cloth: str | None = None,
                         methods: Sequence[str] = TACTILE_METHODS, trials_per_method: int = 10,
                         seed: int | None = None, experiment_id: str | None = None
                         ) -> ExperimentView:
        """Begin an experiment: writes the ``experiment`` record.

        The method order is a permuted-block schedule seeded by ``seed``
        (drawn and logged when not given). ``experiment_id`` defaults to
        ``exp<n>``; studies merging several logs pass unique ones.
        """
        if target_k not in (1, 2):
            raise ValueError(f"target_k must be 1 or 2, got {target_k!r}")
        policies = [make_policy(m, target_k, self.heights) for m in methods]  # unknown -> ValueError
        if self.model is None and any(p.uses_feedback for p in policies):
            raise EngineError("the tactile methods need a classifier: load a model "
                              "(or bootstrap one) before starting the experiment")
        if seed is None:
            seed = self._seed_source.getrandbits(31)
        with self._lock:
            if self._trial is not None and self._trial.state not in ("done", "aborted"):
                raise EngineError("finish or abort the current trial first")
            exp_id = experiment_id or f"exp{len(self._experiments) + 1}"
            if any(e.experiment_id == exp_id for e in self._experiments):
                raise EngineError(f"experiment id {exp_id!r} is already used in this session")
            cloth = cloth or self.cloth
            exp = _Experiment(exp_id, int(target_k), cloth, tuple(methods),
                              int(trials_per_method), int(seed), self.heights,
                              TrialSchedule(methods, trials_per_method, seed))
            self._append({"type": "experiment", "experiment": exp_id, "target_k": exp.target_k,
                          "cloth": cloth, "methods": list(exp.methods),
                          "trials_per_method": exp.trials_per_method, "seed": exp.seed,
                          "heights": _heights_record(self.heights)})
            self._experiments.append(exp)
            self._trial = None
        view = exp.view()
        self._emit("experiment", f"experiment {exp_id}: k = {target_k}, {cloth}, "
                   f"{len(exp.schedule)} trials", experiment=view)
        return view

    @property
    def experiment(self) -> ExperimentView | None:
        """The current (last) experiment, or ``None``."""
        return self._experiments[-1].view() if self._experiments else None

    @property
    def current_trial(self) -> TrialView | None:
        """The trial in progress or waiting for its outcome, or ``None``."""
        trial = self._trial
        return trial.view() if trial is not None else None

    def trials(self) -> list[TrialView]:
        """The current experiment's trials so far (methods shown only once judged)."""
        if not self._experiments:
            return []
        return [t.view() for t in self._experiments[-1].trials]

    def begin_trial(self) -> TrialView:
        """The operator has set the cloth and confirmed: draw the method, write ``trial_start``.

        In the simulator the stack is re-laid here. The returned view has no
        method. Raises ``EngineError`` when the experiment is finished or a
        trial still waits for its outcome.
        """
        if self._stopped:
            raise EngineStopped(f"emergency stop engaged ({self._stopped}); clear_stop() first")
        with self._lock:
            if not self._experiments:
                raise EngineError("start an experiment first")
            exp = self._experiments[-1]
            if self._trial is not None and self._trial.state in ("ready", "running", "paused",
                                                                 "awaiting_outcome"):
                raise EngineError(f"trial {self._trial.index + 1} is not finished: "
                                  "record its outcome or abort it")
            if exp.next_index >= len(exp.schedule):
                raise EngineError(f"experiment {exp.experiment_id} is finished")
        self.rig.operator_set_cloth(exp.cloth)
        with self._lock:
            slot = exp.schedule[exp.next_index]
            trial = _Trial(f"{exp.experiment_id}-t{slot.index + 1}", exp, slot.index, slot.method,
                           slot.block, exp.schedule.trial_seed(slot.index))
            self._append({"type": "trial_start", "trial": trial.trial_id,
                          "experiment": exp.experiment_id, "index": slot.index,
                          "target_k": exp.target_k, "cloth": exp.cloth, "method": slot.method,
                          "block": slot.block, "seed": exp.seed,
                          "policy_seed": trial.policy_seed})
            exp.next_index = slot.index + 1
            exp.trials.append(trial)
            self._trial = trial
        view = trial.view()
        self._emit("trial_started", f"trial {view.number} of {view.of}", trial=view)
        return view

    def run_trial(self) -> TrialView:
        """Run the current trial's attempts until the policy stops (blocking).

        Each attempt: start pose, down to the policy's height, slide, lift,
        close, classify the decision window, then the final 4 cm lift (decision
        == k, or open loop) or open and try the next height. Writes an
        ``attempt`` record per attempt. Returns the view in state
        ``"awaiting_outcome"`` (or ``"aborted"`` after an abort/stop).
        """
        with self._lock:
            trial = self._trial
            if trial is None or trial.state != "ready":
                raise EngineError("begin_trial() first (the operator confirms the cloth)")
        policy = make_policy(trial.method, trial.experiment.target_k,
                             trial.experiment.heights, random.Random(trial.policy_seed))
        if policy.uses_feedback and self.model is None:
            # said without naming the method: any tactile method needs the model
            raise EngineError("no classifier loaded: load a model (or bootstrap one) first")
        self._claim()
        try:
            trial.state = "running"
            try:
                self._attempts(trial, policy)
            except RigInterrupted as exc:
                self._safe_open()
                reason = (f"emergency stop: {self._stopped}" if self._stopped
                          else self._abort_reason or str(exc))
                with self._lock:
                    self._abort(trial, reason)
                return trial.view()
            except Exception as exc:  # refused by a safety limit, a bug: keep the log honest
                self._safe_open()
                with self._lock:
                    self._abort(trial, f"error: {exc}")
                raise
            with self._lock:
                trial.state = "awaiting_outcome"
            view = trial.view()
            self._emit("trial_finished", f"trial {view.number}: {len(trial.attempts)} attempts; "
                       "record the outcome", trial=view)
            return view
        finally:
            self._busy.release()

    def _attempts(self, trial: _Trial, policy: Policy) -> None:
        height = policy.next_height(None)
        while height is not None:
            n = len(trial.attempts) + 1
            baseline, window, truth = self._with_pause(lambda: self._one_grasp(height))
            self._emit("step", "decide", step="decide")
            decision, preds, counts = window_decision(self.model, window, baseline)
            next_h = policy.next_height(decision)
            action = policy.last_action or "stop"
            record = {"type": "attempt", "trial": trial.trial_id, "n": n, "height_m": height,
                      "predictions": preds, "counts": list(counts),
                      "decision": decision, "action": action, "n_readings": len(window),
                      "gaps": window.gaps}
            if truth is not None:
                record["sim_truth"] = truth
            final_truth = None
            if action == "lift":
                try:
                    self._step("final_lift", self.rig.move, 0.0, 0.0, self.heights.final_lift)
                except RigUnavailable as exc:
                    # a relative move is never redone blindly (it may have run): pause, go on
                    record["final_lift_interrupted"] = str(exc)
                    self._pause(exc)
                final_truth = self._with_pause(self._truth)
                if final_truth is not None:
                    record["sim_truth_after_lift"] = final_truth
            else:
                self._with_pause(lambda: self._step("open", self.rig.open_gripper))
            self._append(record)
            attempt = AttemptView(n, height, decision, counts, action, len(window))
            with self._lock:
                trial.attempts.append(attempt)
                trial.truths.append(truth)
                if action == "lift":
                    trial.lifted, trial.final_truth = True, final_truth
            self._emit("attempt", f"attempt {n} at {height:.4f} m: decision {decision}, {action}",
                       trial=trial.view(), attempt=attempt)
            height = next_h
        if not trial.lifted:
            self._with_pause(lambda: self._step("start_pose", self.rig.start_pose))

    def _one_grasp(self, height: float) -> tuple[Readings, Readings, dict | None]:
        baseline, _ = self._grasp(height)
        window = self._step("record", self.rig.record, DECISION_S)
        return baseline, window, self._truth()

    def _safe_open(self) -> None:
        """After an abort: open the fingers (no further motion). Errors are swallowed."""
        try:
            self.rig.open_gripper()
        except Exception:
            pass

    # ------------------------------------------------------------ outcomes

    def auto_judge(self, trial: TrialView | None = None) -> Judgement:
        """Judge the current (or given) trial from the world's ground truth (simulator only).

        See ``judge`` for the rules.
        """
        if not self.rig.simulated:
            raise NotSimulated("auto-judging needs the simulator's ground truth; "
                               "on a real robot the operator records the outcome")
        t = self._find_trial(trial)
        if t.state not in ("awaiting_outcome", "done"):
            raise EngineError(f"trial {t.index + 1} has not finished its attempts")
        pinched = [None if tr is None else tr.get("layers_pinched") for tr in t.truths]
        held = slipped = None
        if t.final_truth is not None:
            held = t.final_truth.get("layers_held")
            slipped = bool(t.final_truth.get("slipped", False))
        policy = make_policy(t.method, t.experiment.target_k, t.experiment.heights)
        return judge(t.experiment.target_k, policy.uses_feedback, t.lifted, pinched, held,
                     bool(slipped))

    def _find_trial(self, trial: TrialView | None) -> _Trial:
        if trial is None:
            if self._trial is None:
                raise EngineError("no current trial")
            return self._trial
        for exp in self._experiments:
            for t in exp.trials:
                if t.trial_id == trial.trial_id:
                    return t
        raise EngineError(f"no trial {trial.trial_id!r} in this session")

    def record_outcome(self, outcome: str, failure_type: str | None = None, note: str = "", *,
                       judged_by: str = "operator") -> str:
        """Record the current trial's outcome; returns the revealed method.

        Parameters
        ----------
        outcome : {"success", "prediction_failure", "grasp_failure"}
        failure_type : {None, "premature", "exhausted", "wrong_layers", "slipped"}
            Must match ``outcome`` (None for success).
        note : str
        judged_by : str
            ``"operator"`` or ``"auto"`` (the simulator's ground truth).
        """
        _check_outcome(outcome, failure_type)
        with self._lock:
            trial = self._trial
            if trial is None or trial.state != "awaiting_outcome":
                raise EngineError("no trial is waiting for an outcome")
            self._append({"type": "outcome", "trial": trial.trial_id, "outcome": outcome,
                          "failure_type": failure_type, "note": note,
                          "attempts": len(trial.attempts), "method": trial.method,
                          "judged_by": judged_by})
            trial.outcome, trial.failure_type, trial.note = outcome, failure_type, note
            trial.state = "done"
            self._trial = None
            self._last_judged = trial
        view = trial.view()
        self._emit("outcome", f"trial {view.number}: {outcome}"
                   + (f" ({failure_type})" if failure_type else "") + f" — method {trial.method}",
                   trial=view, method=trial.method)
        return trial.method

    def correct_outcome(self, outcome: str, failure_type: str | None = None, note: str = ""
                        ) -> TrialView:
        """Correct the last recorded outcome (an ``outcome_correction`` record; the last wins)."""
        _check_outcome(outcome, failure_type)
        with self._lock:
            trial = self._last_judged
            if trial is None:
                raise EngineError("no outcome to correct yet")
            self._append({"type": "outcome_correction", "trial": trial.trial_id,
                          "outcome": outcome, "failure_type": failure_type, "note": note})
            trial.outcome, trial.failure_type, trial.note = outcome, failure_type, note
        view = trial.view()
        self._emit("outcome", f"trial {view.number} corrected: {outcome}", trial=view,
                   method=trial.method)
        return view

    # ------------------------------------------------------------ results

    def results(self):
        """Live results of this session, computed by ``analysis.results`` from the log records.

        The trial in progress is left out: its row (even as "not completed")
        would name its method before the outcome is recorded.
        """
        from analysis import results
        records = list(self.log.records)
        trial = self._trial
        if trial is not None:
            records = [r for r in records if r.get("trial") != trial.trial_id]
        return results.results_from_records(records)

    # ------------------------------------------------------------ resume

    def _replay(self, records: Sequence[dict]) -> None:
        """Rebuild episodes, labels, undo history, experiments and trials from the log."""
        trials: dict[str, _Trial] = {}
        by_id: dict[str, dict] = {}
        for rec in records:
            kind = rec.get("type")
            rid = rec.get("id")
            if kind == "episode":
                readings = rec.get("readings") or {}
                b = readings.get("b")
                n = int(np.shape(b)[0]) if b is not None else 0
                label = rec.get("label")
                self._episodes[rid] = _Episode(rid, len(self._episodes) + 1, rec.get("cloth", ""),
                                               int(rec.get("intended_layers", 0)),
                                               float(rec.get("height_m", math.nan)), n, label,
                                               truth=rec.get("sim_truth"))
            elif kind in ("label", "discard", "restore"):
                ep = self._episodes.get(rec.get("episode"))
                if ep is None:
                    continue
                undo_of = rec.get("undo_of")
                if undo_of is not None:
                    if self._undo and self._undo[-1]["id"] == undo_of:
                        self._undo.pop()
                else:
                    previous = ep.label if kind == "label" else ep.discarded
                    self._undo.append({"id": rid, "episode": ep.episode_id, "kind": kind,
                                       "previous": previous})
                if kind == "label":
                    ep.label = rec.get("label")
                else:
                    ep.discarded = kind == "discard"
            elif kind == "experiment":
                methods = tuple(rec["methods"])
                exp = _Experiment(rec["experiment"], int(rec["target_k"]), rec["cloth"], methods,
                                  int(rec["trials_per_method"]), int(rec["seed"]),
                                  _heights_from_record(rec.get("heights"), self.heights),
                                  TrialSchedule(methods, int(rec["trials_per_method"]),
                                                int(rec["seed"])))
                self._experiments.append(exp)
                by_id[exp.experiment_id] = {"exp": exp}
            elif kind == "trial_start":
                entry = by_id.get(rec.get("experiment"))
                if entry is None:
                    continue
                exp = entry["exp"]
                index = int(rec["index"])
                trial = _Trial(rec["trial"], exp, index, rec["method"], int(rec.get("block", 0)),
                               int(rec.get("policy_seed", exp.schedule.trial_seed(index))))
                exp.trials.append(trial)
                exp.next_index = max(exp.next_index, index + 1)
                trials[trial.trial_id] = trial
                self._trial = trial
            elif kind == "attempt" and rec.get("trial") in trials:
                t = trials[rec["trial"]]
                counts = tuple(int(v) for v in (rec.get("counts") or ()))
                t.attempts.append(AttemptView(int(rec["n"]), float(rec["height_m"]),
                                              rec.get("decision"), counts, rec.get("action", ""),
                                              int(rec.get("n_readings", 0))))
                t.truths.append(rec.get("sim_truth"))
                if rec.get("action") == "lift":
                    t.lifted, t.final_truth = True, rec.get("sim_truth_after_lift")
                t.state = "running"
            elif kind in ("outcome", "outcome_correction") and rec.get("trial") in trials:
                t = trials[rec["trial"]]
                t.outcome, t.failure_type = rec.get("outcome"), rec.get("failure_type")
                t.note = rec.get("note", "")
                t.state = "done"
                self._last_judged = t
            elif kind in ("trial_aborted", "trial_interrupted") and rec.get("trial") in trials:
                trials[rec["trial"]].state = "aborted" if kind == "trial_aborted" else "interrupted"

    def close(self) -> None:
        """Close the log (if it has ``close``); the rig is the caller's."""
        close = getattr(self.log, "close", None)
        if close:
            close()


def _check_outcome(outcome: str, failure_type: str | None) -> None:
    msg = check_outcome(outcome, failure_type)
    if msg:
        raise ValueError(msg)


def _heights_record(h: Heights) -> dict:
    return {"open_loop": {str(k): v for k, v in h.open_loop.items()}, "no_layer": h.no_layer,
            "random_low": h.random_low, "random_high": h.random_high,
            "feedback_start": h.feedback_start, "step": h.step,
            "episode_jitter": h.episode_jitter, "d_slide": h.d_slide, "d_lift": h.d_lift,
            "final_lift": h.final_lift, "max_attempts": h.max_attempts}


def _heights_from_record(rec: Mapping | None, default: Heights) -> Heights:
    if not rec:
        return default
    return Heights.from_config({"heights": rec})
