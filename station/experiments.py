"""Experiments and their blinded trials: the schedule, the attempts, the outcomes.

An experiment fixes the target k, the cloth, the methods and the trials per
method; its permuted-block schedule (``analysis.schedule``) is seeded by the
experiment's secret key (``analysis.allocation``), kept in the station's key
store until the experiment ends, so a resumed session continues it.
A trial: the operator lays the cloth and confirms (``begin_trial`` draws the
method and writes only its commitment), the attempts run (``run_trial``: the
policy chooses each height from the classifier's window decision; each
``attempt`` record seals what would tell the method), the operator records the
outcome, and the robot lets go (``release``). A trial cut short is made up
later in the schedule. When the last trial has its outcome, or the operator
abandons the experiment, ``experiment_end`` reveals the key and every trial's
method (``ExperimentEnded``). ``run_experiment`` is that loop for the headless
runner and the studies.

The tactile methods decide on the ReSkin's readings (``model``), the image
methods on the camera's frames (``image_model``, classified as they arrive:
``analysis.image_model.WindowDecider``); with a camera and a log on disk every
attempt's frames go beside the log, whatever the method, sealed with the trial.

Blinding: until the experiment ends, no record in plain text, no view and no
event carries a method or a height: ``TrialView.method`` is ``None`` and an
``AttemptView`` of a sealed trial has no height and says only again / lift /
stop, and no votes when the experiment mixes tactile and image methods (their
counts, readings or frames, would tell them apart) (``docs/station.md``, "Blinding").
"""

from __future__ import annotations

import random
import threading
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

from analysis.session_state import INTERRUPTED_REASON
from analysis import allocation as sealing
from analysis.schedule import Allocation
from analysis.vocabulary import IMAGE, SENSOR_OF, TACTILE, check_outcome, paper_outcome
from station.events import (AttemptMade, EngineEvent, ExperimentEnded, ExperimentStarted,
                            OutcomeRecorded, Step, TrialAborted, TrialFinished, TrialInterrupted,
                            TrialStarted)
from station.grasp import DECISION_S, GraspSteps
from station.judge import Judgement, judge
from station.policies import IMAGE_SENSOR, POLICIES, TACTILE_SENSOR, TACTILE_METHODS, Heights, Policy, make_policy
from station.rig import Frames, NotSimulated, Readings, RigInterrupted, RigUnavailable
from station.run_control import EngineError, Run, RunControl
from analysis.schedule import TrialSchedule
from station.views import OPEN_STATES, AttemptView, ExperimentView, TrialView

# ---------------------------------------------------------------- state


@dataclass
class _Experiment:
    experiment_id: str
    target_k: int
    cloth: str
    methods: tuple[str, ...]
    trials_per_method: int
    seed: int
    heights: Heights
    allocation: Allocation | None          # None: the key is lost (the experiment cannot go on)
    key: bytes | None
    trials: list["_Trial"] = field(default_factory=list)
    ended: str | None = None               # "finished" / "abandoned" once revealed
    n_planned: int = 0                     # trials before make-ups

    @property
    def next_index(self) -> int:
        return self.allocation.next_index if self.allocation is not None else len(self.trials)

    @property
    def votes_tell(self) -> bool:
        """Whether an attempt's votes would tell its method: tactile methods count ~180
        readings a window, image methods ~22 frames."""
        return bool(set(self.methods) & TACTILE) and bool(set(self.methods) & IMAGE)

    @property
    def finished(self) -> bool:
        return self.ended is not None or self.allocation is None or self.allocation.finished

    def view(self) -> ExperimentView:
        done = sum(t.state in ("done", "aborted", "interrupted") for t in self.trials)
        n_trials = len(self.allocation) if self.allocation is not None else len(self.trials)
        return ExperimentView(self.experiment_id, self.target_k, self.cloth, self.methods,
                              self.trials_per_method, self.seed, n_trials,
                              self.next_index, done, ended=self.ended,
                              n_makeups=n_trials - self.n_planned if self.allocation else 0,
                              n_outcomes=sum(t.state == "done" for t in self.trials))


@dataclass
class _Trial:
    trial_id: str
    experiment: _Experiment
    index: int
    method: str
    block: int
    policy_seed: int
    makeup_of: str | None = None
    state: str = "ready"
    attempts: list[AttemptView] = field(default_factory=list)
    truths: list[dict | None] = field(default_factory=list)  # ground truth at each close
    final_truth: dict | None = None                          # after the final lift
    lifted: bool = False
    outcome: str | None = None
    failure_type: str | None = None
    note: str = ""

    @property
    def secret(self) -> str:
        return sealing.trial_secret(self.experiment.key, self.trial_id)

    def view(self) -> TrialView:
        exp = self.experiment
        revealed = exp.ended is not None
        attempts = tuple(self.attempts) if revealed else tuple(a.sealed(votes=not exp.votes_tell)
                                                               for a in self.attempts)
        of = len(exp.allocation) if exp.allocation is not None else len(exp.trials)
        return TrialView(self.trial_id, exp.experiment_id, self.index + 1, of,
                         exp.target_k, exp.cloth, self.state, attempts,
                         self.outcome, self.failure_type, self.note,
                         self.method if revealed else None,
                         self.makeup_of if revealed else None)


# ---------------------------------------------------------------- classifier glue


def window_decision(model, readings: Readings, baseline: Readings | None = None
                    ) -> tuple[int | None, list[int], tuple[int, ...]]:
    """The model's decision on a window: ``model.decide(b, baseline)`` (the model tares if it was trained so).

    Returns ``(decision, predictions, counts)`` with ``counts[c]`` the readings
    predicted c layers (c = 0..3); ``(None, [], ())`` for an empty window or no
    model. Ties go to the fewest layers (``analysis.classifier.Decision``).
    """
    if model is None or len(readings) == 0:
        return None, [], ()
    base = None if baseline is None or len(baseline) == 0 else baseline.b
    try:
        d = model.decide(readings.b, baseline=base)
    except ValueError as exc:          # e.g. a model that tares and an attempt without baseline readings
        raise EngineError(f"the classifier cannot decide this attempt: {exc}") from None
    return int(d.mode), [int(p) for p in d.predictions], tuple(int(c) for c in d.counts)


#: How long the image classifier may go without classifying a frame before the attempt is
#: given up (``WindowDecider.decide``'s timeout: time without progress, not the window's length).
IMAGE_STALL_S = 30.0


def image_window_decision(decider, window: Readings) -> tuple[int, list[int], tuple[int, ...]]:
    """The image model's decision over the camera frames of ``window`` (a ``WindowDecider`` fed
    while it was recorded): the mode over every frame with ``t_start <= t < t_end``.

    Raises ``RigUnavailable("camera", ...)`` when the window holds no frame (the camera is not
    streaming), and ``RigUnavailable("image classifier", ...)`` when the classifier is stuck (no
    frame classified for ``IMAGE_STALL_S``; a slow one is waited for): either way the run pauses
    and continuing redoes the grasp, since the window was not decided."""
    try:
        d = decider.decide(window.t_start, window.t_end, timeout=IMAGE_STALL_S)
    except ValueError:
        raise RigUnavailable("camera", "no camera frames in the decision window "
                                       "(is the camera daemon streaming?)") from None
    except TimeoutError as exc:
        decider.close()
        raise RigUnavailable(IMAGE_SENSOR + " classifier",
                             f"the window was not decided: {exc}; continuing redoes the grasp") from None
    return int(d.mode), [int(p) for p in d.predictions], tuple(int(c) for c in d.counts)


#: What the operator is told when an experiment needs an image classifier and none is loaded.
NO_IMAGE_MODEL = ("the image methods need an image classifier: load one with ctrl+o (or give "
                  "--image-model FILE), or train one on episodes with camera frames: singulate "
                  "analysis train-image --logs logs (a --study or --headless run in the simulator "
                  "trains one itself)")
NO_CAMERA = ("the image methods need the camera: enable [daemons.camera] in the config and start "
             "its daemon")


# ---------------------------------------------------------------- experiments


class Experiments:
    """The session's experiments and trials (see the module docstring).

    Parameters
    ----------
    steps : GraspSteps
    control : RunControl
    append : callable
        ``append(record) -> id`` writes to the session log.
    records : callable
        ``records()`` is the log's records so far (for the live results).
    emit : callable
    heights : Heights
    cloth : str
        The default cloth of new experiments.
    model : optional
        The tactile classifier (``analysis.classifier.load_model``).
    image_model : optional
        The image classifier (``analysis.image_model.load_image_model``).
    save_frames : callable, optional
        ``save_frames(run, frames, seal) -> reference or None`` writes camera frames beside the
        log (``Engine.save_frames``); without it an attempt's frames are classified, not kept.
    """

    def __init__(self, steps: GraspSteps, control: RunControl, append: Callable[[dict], int],
                 records: Callable[[], Sequence[dict]], emit: Callable[[EngineEvent], None],
                 heights: Heights, cloth: str, model=None, image_model=None,
                 save_frames: Callable | None = None):
        self.steps, self.control = steps, control
        self._append, self._records, self._emit = append, records, emit
        self.heights = heights
        self.cloth = cloth
        self.model = model
        self.image_model = image_model
        self._save_frames = save_frames
        self._seed_source = random.Random()  # experiment seeds when none given
        #: where the experiments' allocation keys wait for their reveal (the engine sets the
        #: station's, beside the logs folder; in memory by default)
        self.keys = sealing.KeyStore(None)
        self.session_id = ""
        self._lock = threading.RLock()
        self._experiments: list[_Experiment] = []
        self._trial: _Trial | None = None          # the current (not yet judged) trial
        self._last_judged: _Trial | None = None    # the trial whose outcome may be corrected
        self.detach = control.on_emergency_stop(self._on_emergency_stop)

    # ------------------------------------------------------------ views

    @property
    def methods(self) -> tuple[str, ...]:
        """The methods this station can run now (a tactile method needs the tactile classifier,
        an image method the image classifier and a camera)."""
        return tuple(m for m in POLICIES if self._missing(m) is None)

    def _missing(self, method: str) -> str | None:
        """Why ``method`` cannot run now (the way out in the operator's words), or None."""
        sensor = SENSOR_OF[method]
        if sensor == IMAGE_SENSOR:
            if not self.steps.rig.has_camera:
                return NO_CAMERA
            return NO_IMAGE_MODEL if self.image_model is None else None
        if sensor is not None and self.model is None:
            return ("the tactile methods need a classifier: load a model (or bootstrap one) "
                    "before starting the experiment")
        return None

    @property
    def current(self) -> ExperimentView | None:
        """The current (last) experiment, or ``None``."""
        return self._experiments[-1].view() if self._experiments else None

    @property
    def current_trial(self) -> TrialView | None:
        """The trial in progress or waiting for its outcome, or ``None``."""
        trial = self._trial
        return trial.view() if trial is not None else None

    @property
    def awaiting_outcome(self) -> bool:
        trial = self._trial
        return trial is not None and trial.state == "awaiting_outcome"

    def trials(self) -> list[TrialView]:
        """The current experiment's trials so far (methods shown only once judged)."""
        if not self._experiments:
            return []
        return [t.view() for t in self._experiments[-1].trials]

    def results(self):
        """Live results of this session, computed by ``analysis.results`` from the log records.

        The trial in progress is left out: its row (even as "not completed")
        would name its method before the outcome is recorded.
        """
        from analysis import results

        records = list(self._records())
        trial = self._trial
        if trial is not None:
            records = [r for r in records if r.get("trial") != trial.trial_id]
        return results.results_from_records(records)

    # ------------------------------------------------------------ experiments

    def start_experiment(self, target_k: int, cloth: str | None = None,
                         methods: Sequence[str] = TACTILE_METHODS, trials_per_method: int = 10,
                         seed: int | None = None, experiment_id: str | None = None,
                         key: bytes | None = None) -> ExperimentView:
        """Begin an experiment: writes the ``experiment`` record.

        The method order is a permuted-block schedule seeded by the experiment's
        secret ``key`` (a fresh random one unless given: a study passes
        ``analysis.allocation.study_key(seed)``); the record holds only its commitment and
        the key goes to ``self.keys`` until the experiment ends. ``seed`` (drawn and
        logged when not given) seeds the policies' own randomness. ``experiment_id``
        defaults to ``exp<n>``; studies merging several logs pass unique ones.
        """
        if target_k not in (1, 2):
            raise ValueError(f"target_k must be 1 or 2, got {target_k!r}")
        for m in methods:
            make_policy(m, target_k, self.heights)    # an unknown method -> ValueError
        missing = next((why for why in map(self._missing, methods) if why), None)
        if missing:
            raise EngineError(missing)
        if seed is None:
            seed = self._seed_source.getrandbits(31)
        with self._lock:
            if self._trial is not None and self._trial.state in OPEN_STATES:
                raise EngineError("finish or abort the current trial first")
            exp_id = experiment_id or f"exp{len(self._experiments) + 1}"
            if any(e.experiment_id == exp_id for e in self._experiments):
                raise EngineError(f"experiment id {exp_id!r} is already used in this session")
            cloth = cloth or self.cloth
            key = key if key is not None else sealing.new_key()
            schedule = TrialSchedule(methods, trials_per_method, key)
            exp = _Experiment(exp_id, int(target_k), cloth, tuple(methods),
                              int(trials_per_method), int(seed), self.heights,
                              Allocation(schedule, key), key, n_planned=len(schedule))
            self.keys.put(self.session_id, exp_id, key)    # before the record: never a lost key
            self._append({"type": "experiment", "experiment": exp_id, "target_k": exp.target_k,
                          "cloth": cloth, "methods": list(exp.methods),
                          "trials_per_method": exp.trials_per_method, "seed": exp.seed,
                          "heights": heights_record(self.heights),
                          "allocation": {"scheme": sealing.SCHEME,
                                         "commitment": sealing.key_commitment(key)}})
            self._experiments.append(exp)
            self._trial = None
        self._emit(ExperimentStarted(exp.view()))
        return exp.view()

    # ------------------------------------------------------------ trials

    def begin_trial(self) -> TrialView:
        """The operator has set the cloth and confirmed: draw the method, write ``trial_start``.

        In the simulator the stack is re-laid here. The returned view has no
        method. Raises ``EngineError`` when the experiment is finished or a
        trial still waits for its outcome.
        """
        with self.control.running("trial") as run:
            with self._lock:
                if not self._experiments:
                    raise EngineError("start an experiment first")
                exp = self._experiments[-1]
                if self._trial is not None and self._trial.state in OPEN_STATES:
                    raise EngineError(f"trial {self._trial.index + 1} is not finished: "
                                      "record its outcome or abort it")
                if exp.allocation is None:
                    raise EngineError(f"experiment {exp.experiment_id} cannot go on: its sealed "
                                      "allocation key is missing; start a new experiment (ctrl+n)")
                if exp.finished:
                    raise EngineError(f"experiment {exp.experiment_id} is finished")
            self.steps.rig.operator_set_cloth(exp.cloth, cancel=run.cancel)
            with self._lock:
                slot = exp.allocation.take()
                trial = _Trial(f"{exp.experiment_id}-t{slot.index + 1}", exp, slot.index,
                               slot.method, slot.block, _policy_seed(exp, slot.index),
                               slot.makeup_of)
                # the method only as its commitment: the log tells nobody until the end
                self._append({"type": "trial_start", "trial": trial.trial_id,
                              "experiment": exp.experiment_id, "index": slot.index,
                              "target_k": exp.target_k, "cloth": exp.cloth, "seed": exp.seed,
                              "policy_seed": trial.policy_seed,
                              "commitment": sealing.trial_commitment(trial.trial_id, slot.method,
                                                                     trial.secret)})
                exp.trials.append(trial)
                self._trial = trial
        view = trial.view()
        self._emit(TrialStarted(view))
        return view

    def run_trial(self) -> TrialView:
        """Run the current trial's attempts until the policy stops (blocking).

        Each attempt: start pose, down to the policy's height, slide, lift,
        close, classify the decision window, then the final 4 cm lift (decision
        == k, or open loop) or open and try the next height. Writes an
        ``attempt`` record per attempt. Returns the view in state
        ``"awaiting_outcome"`` (or ``"aborted"`` / ``"interrupted"`` when cut short).
        """
        with self._lock:
            trial = self._trial
            if trial is None or trial.state != "ready":
                raise EngineError("begin_trial() first (the operator confirms the cloth)")
        policy = make_policy(trial.method, trial.experiment.target_k,
                             trial.experiment.heights, random.Random(trial.policy_seed))
        if self._missing(trial.method):
            # said without naming the method: the experiment's methods need both classifiers
            raise EngineError("a classifier this experiment needs is not loaded (ctrl+o loads it): "
                              + ", ".join(sorted({SENSOR_OF[m] for m in trial.experiment.methods} - {None})))
        with self.control.running("trial") as run:
            trial.state = "running"
            try:
                self._attempts(run, trial, policy)
            except RigInterrupted as exc:
                self.steps.safe_open()
                with self._lock:
                    self._end(trial, run.reason or str(exc))
                return trial.view()
            except Exception as exc:  # refused by a safety limit, a bug: keep the log honest
                self.steps.safe_open()
                with self._lock:
                    self._end(trial, f"error: {exc}")
                raise
            with self._lock:
                trial.state = "awaiting_outcome"
        view = trial.view()
        self._emit(TrialFinished(view))
        return view

    def _attempts(self, run: Run, trial: _Trial, policy: Policy) -> None:
        steps, control = self.steps, self.control
        height = policy.next_height(None)
        while height is not None:
            n = len(trial.attempts) + 1
            baseline, window, frames, truth, decided = control.with_pause(
                run, lambda: self._one_grasp(run, height, policy.sensor == IMAGE_SENSOR))
            self._emit(Step("decide"))
            if decided is not None:
                decision, preds, counts = decided
            else:
                decision, preds, counts = window_decision(self.model, window, baseline)
            next_h = policy.next_height(decision)
            action = policy.last_action or "stop"
            record = {"type": "attempt", "trial": trial.trial_id, "n": n, "height_m": height,
                      "predictions": preds, "counts": list(counts),
                      "decision": decision, "action": action, "n_readings": len(window),
                      "gaps": window.gaps,
                      "classifier": IMAGE_SENSOR if decided is not None else (
                          TACTILE_SENSOR if decision is not None else None)}
            if decided is not None:
                record["n_frames"] = len(preds)
            if truth is not None:
                record["sim_truth"] = truth
            final_truth = None
            if action == "lift":
                try:
                    steps.final_lift(run)
                except RigUnavailable as exc:
                    # a relative move is never redone blindly (it may have run): pause, go on
                    record["final_lift_interrupted"] = str(exc)
                    control.pause(run, exc.daemon, exc.message)
                final_truth = control.with_pause(run, steps.truth)
                if final_truth is not None:
                    record["sim_truth_after_lift"] = final_truth
            else:
                control.with_pause(run, lambda: steps.open(run))
            if frames is not None and len(frames) and self._save_frames is not None:
                # written (sealed with the trial: a frame shows the height) before the record
                ref = self._save_frames(run, frames, (trial.secret, f"frames|{trial.trial_id}|{n}"))
                if ref is not None:
                    record["frames"] = ref
            self._append(sealing.seal_attempt(record, trial.secret))
            attempt = AttemptView(n, height, decision, counts, action, len(window))
            with self._lock:
                trial.attempts.append(attempt)
                trial.truths.append(truth)
                if action == "lift":
                    trial.lifted, trial.final_truth = True, final_truth
            self._emit(AttemptMade(trial.view(), attempt))
            height = next_h
        if not trial.lifted:
            control.with_pause(run, lambda: steps.start_pose(run))

    def _one_grasp(self, run: Run, height: float, image: bool):
        """One grasp at ``height``: (baseline, window, its frames or None, truth, the image decision
        or None). An image method's frames are classified while the window is recorded."""
        baseline = self.steps.approach_and_close(run, height)
        rig = self.steps.rig
        keep = self._save_frames is not None and rig.has_camera     # every attempt alike
        decider = self.image_model.window() if image else None
        unwatch = rig.watch_frames(decider.add) if decider is not None else (lambda: None)
        try:
            window = self.steps.record(run, DECISION_S)
            frames = self.steps.frames(run, window) if keep or image else None
        except BaseException:
            if decider is not None:
                decider.close()
            raise
        finally:
            unwatch()
        decided = image_window_decision(decider, window) if decider is not None else None
        return baseline, window, frames, self.steps.truth(), decided

    def release(self) -> None:
        """Open the gripper and go back to the start pose (after the operator inspected the grasp)."""
        with self.control.running("release") as run:
            self.control.with_pause(run, lambda: self.steps.release(run))

    # ------------------------------------------------------------ cut short

    def abort_trial(self, reason: str = "operator") -> None:
        """Abort the current trial (running or not); writes ``trial_aborted``. Any thread."""
        with self._lock:
            trial = self._trial
            if trial is None:
                raise EngineError("no trial to abort")
            if trial.state in ("running", "paused"):
                self.control.cancel(f"aborted: {reason}")  # the running loop writes the record
                return
            self._end(trial, reason)

    def _on_emergency_stop(self, reason: str) -> None:
        # a running trial ends in its own loop; one not running yet ends here, and so does
        # one waiting for its outcome when the station is going away (no one will judge it)
        with self._lock:
            trial = self._trial
            if trial is not None and (trial.state == "ready" or (
                    self.control.exiting and trial.state == "awaiting_outcome")):
                self._end(trial, f"emergency stop: {reason}")

    def _end(self, trial: _Trial, reason: str) -> None:
        """A trial cut short: ``trial_interrupted`` when the station is going away, else ``trial_aborted``."""
        exiting = self.control.exiting
        if exiting:
            reason = f"{exiting}: {reason}" if exiting not in reason else reason
            self._append({"type": "trial_interrupted", "trial": trial.trial_id, "reason": reason})
            trial.state = "interrupted"
        else:
            self._append({"type": "trial_aborted", "trial": trial.trial_id, "reason": reason})
            trial.state = "aborted"
        self._make_up(trial)
        self._trial = None
        view = trial.view()
        self._emit(TrialInterrupted(view, reason) if exiting else TrialAborted(view, reason))

    def _make_up(self, trial: _Trial) -> None:
        """A trial that will not count gets a make-up: the same method, at a later place of the
        schedule drawn from the key (nobody learns which place, nor the method)."""
        exp = trial.experiment
        if exp.allocation is not None and exp.ended is None:
            exp.allocation.make_up(trial.index, trial.trial_id)

    # ------------------------------------------------------------ outcomes

    def auto_judge(self, trial: TrialView | None = None) -> Judgement:
        """Judge the current (or given) trial from the world's ground truth (simulator only).

        See ``station.judge.judge`` for the rules.
        """
        if not self.steps.rig.simulated:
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
        return judge(t.experiment.target_k, t.lifted, pinched, held, bool(slipped))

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
                       judged_by: str = "operator") -> str | None:
        """Record the current trial's outcome. Returns ``None`` while the experiment goes on;
        after its last trial, the trial's method (the experiment ends: ``experiment_end``
        reveals every trial's method, ``ExperimentEnded``).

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
                          "attempts": len(trial.attempts), "judged_by": judged_by})
            trial.outcome, trial.failure_type, trial.note = outcome, failure_type, note
            trial.state = "done"
            self._trial = None
            self._last_judged = trial
            exp = trial.experiment
            last = exp.allocation is not None and exp.allocation.finished
        self._emit(OutcomeRecorded(trial.view(), None))
        if last:
            self._end_experiment(exp, "finished")
            return trial.method
        return None

    def abandon_experiment(self, note: str = "") -> ExperimentView:
        """Give up the current experiment before its last trial: ``experiment_end`` with
        reason ``abandoned`` reveals its allocation (the trials run so far keep their outcomes)."""
        with self._lock:
            if not self._experiments or self._experiments[-1].ended is not None:
                raise EngineError("no experiment is running")
            if self._trial is not None and self._trial.state in OPEN_STATES:
                raise EngineError("finish or abort the current trial first")
            exp = self._experiments[-1]
        self._end_experiment(exp, "abandoned", note)
        return exp.view()

    def _end_experiment(self, exp: _Experiment, reason: str, note: str = "") -> None:
        if exp.key is None:
            raise EngineError(f"experiment {exp.experiment_id}: its sealed allocation key is "
                              "missing, so it cannot be revealed")
        entries = sealing.reveal_entries(
            ((t.trial_id, t.method, t.block, t.makeup_of) for t in exp.trials), exp.key)
        with self._lock:
            self._append({"type": "experiment_end", "experiment": exp.experiment_id,
                          "reason": reason, "key": exp.key.hex(), "trials": entries,
                          "note": note or None})
            exp.ended = reason
            for t in exp.trials:  # the method is known now: the paper's failure types
                if t.outcome is not None:
                    t.outcome, t.failure_type = paper_outcome(t.outcome, t.failure_type,
                                                              t.method, t.lifted)
        self._emit(ExperimentEnded(exp.view(), reason,
                                   tuple(t.view() for t in exp.trials)))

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
        self._emit(OutcomeRecorded(view, view.method, corrected=True))
        return view

    # ------------------------------------------------------------ resume

    def restore(self, state) -> None:
        """Take the experiments and trials of a resumed session from its folded state
        (``analysis.session_state``), and log every trial started without an outcome as
        interrupted (``trial_interrupted``): it does not count, and is made up.

        A sealed experiment's methods come from its key in ``self.keys`` (the schedule
        re-run over the trials so far, ``analysis.allocation.replay``); without its key it
        cannot go on (the operator is told; nothing recorded is lost)."""
        by_id: dict = {}
        unfinished = {t.trial for t in state.unfinished()}
        with self._lock:
            for e in state.experiments:
                exp = self._restored_experiment(e, unfinished)
                self._experiments.append(exp)
                by_id.update({t.trial_id: t for t in exp.trials})
            last = state.last_judged
            self._last_judged = by_id.get(last.trial) if last is not None else None
            cut = [by_id[tid] for tid in by_id if tid in unfinished]
            for trial in cut:
                self._append({"type": "trial_interrupted", "trial": trial.trial_id,
                              "reason": INTERRUPTED_REASON})
                trial.state = "interrupted"
            self._trial = None
        for trial in cut:
            self._emit(TrialInterrupted(trial.view(), INTERRUPTED_REASON))
        if self._experiments:
            self._emit(ExperimentStarted(self._experiments[-1].view(), resumed=True))

    def _restored_experiment(self, e, unfinished: set) -> _Experiment:
        heights = heights_from_record(e.heights, self.heights)
        exp = _Experiment(e.experiment, e.target_k, e.cloth, e.methods, e.trials_per_method,
                          e.seed, heights, None, None,
                          n_planned=len(e.methods) * e.trials_per_method)
        key = None
        if e.ended is not None:
            exp.ended = e.ended.get("reason", "finished")
            key = bytes.fromhex(str(e.ended.get("key") or ""))
        elif e.record.get("allocation"):
            key = self.keys.get(self.session_id, e.experiment)
            if key is not None and sealing.key_commitment(key) != e.record["allocation"].get("commitment"):
                key = None          # not this experiment's key: as good as lost
        slots: dict = {}
        if key is not None:
            exp.key = key
            exp.allocation, slots = sealing.replay(e, key, cut_short=unfinished)
        for t in e.trials:
            slot = slots.get(t.trial)
            method = slot.method if slot is not None else t.method
            index = int(t.index if t.index is not None else len(exp.trials))
            seed = t.policy_seed if t.policy_seed is not None else _policy_seed(exp, index)
            attempts = t.attempts
            if key is not None and e.ended is None:      # sealed: the station opens its own
                attempts = [sealing.unseal_attempt(a, sealing.trial_secret(key, t.trial))
                            for a in attempts]
            trial = _Trial(t.trial, exp, index, method or "?",
                           slot.block if slot is not None else int(t.block), int(seed),
                           slot.makeup_of if slot is not None else t.makeup_of,
                           state=_STATE_OF[t.status], outcome=t.outcome,
                           failure_type=t.failure_type, note=t.note or "")
            trial.attempts = [AttemptView(int(a["n"]), a.get("height_m"), a.get("decision"),
                                          tuple(int(v) for v in (a.get("counts") or ())),
                                          a.get("action") or a.get("next", ""),
                                          int(a.get("n_readings", 0))) for a in attempts]
            trial.truths = [a.get("sim_truth") for a in attempts]
            lifts = [a for a in attempts if a.get("action", a.get("next")) == "lift"]
            trial.lifted = bool(lifts)
            trial.final_truth = lifts[-1].get("sim_truth_after_lift") if lifts else None
            exp.trials.append(trial)
        return exp


#: The reducer's trial status -> the station's trial state.
_STATE_OF = {"done": "done", "aborted": "aborted", "interrupted": "interrupted",
             "awaiting": "awaiting_outcome", "open": "running"}


def _policy_seed(exp: _Experiment, index: int) -> int:
    """Seed for the policy's own randomness in trial ``index`` (from the experiment's public
    seed: it tells nothing of the method)."""
    return random.Random(f"trial:{exp.seed}:{index}").getrandbits(32)


# ---------------------------------------------------------------- the trial loop


def run_experiment(experiments: Experiments, outcome_of: Callable[[TrialView], tuple],
                   *, release: bool = True, keep_going: Callable[[], bool] = lambda: True,
                   after: Callable[[TrialView, str, tuple], None] | None = None) -> bool:
    """Run the current experiment's remaining trials: begin, attempts, outcome, release.

    Parameters
    ----------
    outcome_of : callable
        ``outcome_of(trial_view) -> (outcome, failure_type, note, judged_by)`` for
        a trial waiting for its outcome (the operator's answer, or the auto judge).
    release : bool
        Open the gripper and go back to the start pose after each outcome (the
        station and headless runs; a study's next attempt starts from there anyway).
    keep_going : callable
        Checked before each trial; False ends the loop (e.g. a daemon stayed gone).
    after : callable, optional
        ``after(view, method, (outcome, failure_type, note, judged_by))`` after
        each outcome; ``after(view, None, None)`` after a trial cut short
        (``view.state`` says how).

    Returns True when the experiment finished, False when it stopped early
    (``keep_going`` said so, or the emergency stop is engaged).
    """
    while not experiments.current.finished:
        if not keep_going() or experiments.control.stopped:
            return False
        experiments.begin_trial()
        done = experiments.run_trial()
        if done.state != "awaiting_outcome":
            if after:
                after(done, None, None)
            if not keep_going() or experiments.control.stopped:
                return False
            continue
        answer = outcome_of(done)
        outcome, failure_type, note, judged_by = answer
        method = experiments.record_outcome(outcome, failure_type, note, judged_by=judged_by)
        if after:
            after(done, method, answer)
        if release:
            experiments.release()
    return True


# ---------------------------------------------------------------- records


def _check_outcome(outcome: str, failure_type: str | None) -> None:
    msg = check_outcome(outcome, failure_type)
    if msg:
        raise ValueError(msg)


def heights_record(h: Heights) -> dict:
    """The heights an experiment ran with, as written in its ``experiment`` record."""
    return {"open_loop": {str(k): v for k, v in h.open_loop.items()}, "no_layer": h.no_layer,
            "random_low": h.random_low, "random_high": h.random_high,
            "feedback_start": h.feedback_start, "step": h.step,
            "episode_jitter": h.episode_jitter, "d_slide": h.d_slide, "d_lift": h.d_lift,
            "final_lift": h.final_lift, "max_attempts": h.max_attempts}


def heights_from_record(rec: Mapping | None, default: Heights) -> Heights:
    if not rec:
        return default
    return Heights.from_config({"heights": rec})
