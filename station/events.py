"""What the engine tells its screens: one frozen dataclass per kind of event.

``engine.subscribe(callback)`` calls ``callback(event)`` in the thread that
emitted it (the robot worker, or whichever thread called the engine); the
Textual app turns each into its own ``Message`` (``station.messages``) to hop
to the UI thread. Every event has ``message``: one line in the operator's words.

Blinding: no event names the drawn method before the trial's outcome is
recorded; ``OutcomeRecorded`` is the first that does.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Callable

from station.views import AttemptView, EpisodeView, ExperimentView, TrialView


@dataclass(frozen=True)
class EngineEvent:
    """Base class of the engine's events."""

    @property
    def message(self) -> str:
        return ""


class Subscribers:
    """Who hears the events of an engine or a run control; a broken display never breaks a run
    (its exception is counted in ``errors``)."""

    def __init__(self) -> None:
        self._callbacks: list[Callable[[EngineEvent], None]] = []
        self._lock = threading.Lock()
        self.errors = 0

    def add(self, callback: Callable[[EngineEvent], None]) -> Callable[[], None]:
        """Call ``callback(event)`` for every event, in the emitting thread; returns the
        function that takes it off again."""
        with self._lock:
            self._callbacks.append(callback)

        def remove() -> None:
            with self._lock:
                if callback in self._callbacks:
                    self._callbacks.remove(callback)
        return remove

    def emit(self, event: EngineEvent) -> None:
        with self._lock:
            callbacks = list(self._callbacks)
        for callback in callbacks:
            try:
                callback(event)
            except Exception:
                self.errors += 1


# ---------------------------------------------------------------- the robot


@dataclass(frozen=True)
class Step(EngineEvent):
    """One robot step begins: start_pose, down, slide, lift, baseline, close, record,
    decide, final_lift, open."""

    step: str

    @property
    def message(self) -> str:
        return self.step


@dataclass(frozen=True)
class Paused(EngineEvent):
    """The run paused: a daemon stopped answering (``source`` names it) or the
    session log could not be written (``source == "log"``). Nothing moves until
    the operator continues."""

    source: str
    reason: str

    @property
    def message(self) -> str:
        if self.source == "log":
            return f"the session log could not be written: {self.reason}. Nothing moves until you continue."
        return f"{self.source} stopped answering: {self.reason}. Nothing moves until you continue."


@dataclass(frozen=True)
class Resumed(EngineEvent):
    """The operator continued a paused run."""

    @property
    def message(self) -> str:
        return "continuing"


@dataclass(frozen=True)
class EmergencyStop(EngineEvent):
    """The emergency stop was engaged: the arm stopped, the gripper opened."""

    reason: str

    @property
    def message(self) -> str:
        return f"EMERGENCY STOP ({self.reason})"


@dataclass(frozen=True)
class StopReleased(EngineEvent):
    """The operator released the emergency stop: the arm may move again."""

    @property
    def message(self) -> str:
        return "emergency stop released"


@dataclass(frozen=True)
class Progress(EngineEvent):
    """A batch of episodes moved on."""

    done: int
    total: int

    @property
    def message(self) -> str:
        return f"episode {self.done} of {self.total}"


# ---------------------------------------------------------------- training episodes


@dataclass(frozen=True)
class EpisodeRecorded(EngineEvent):
    """A training episode was recorded (unlabelled until the operator labels it)."""

    episode: EpisodeView

    @property
    def message(self) -> str:
        e = self.episode
        return f"episode {e.number}: {e.n_readings} readings at {e.height_m:.4f} m"


@dataclass(frozen=True)
class EpisodeUpdated(EngineEvent):
    """An episode was labelled, relabelled, discarded, restored, or one of these undone."""

    episode: EpisodeView
    change: str

    @property
    def message(self) -> str:
        return self.change


# ---------------------------------------------------------------- experiments and trials


@dataclass(frozen=True)
class ExperimentStarted(EngineEvent):
    """An experiment started, or was found unfinished on resume (``resumed``)."""

    experiment: ExperimentView
    resumed: bool = False

    @property
    def message(self) -> str:
        e = self.experiment
        return (f"experiment {e.experiment_id} {'resumed' if self.resumed else 'started'}: "
                f"k = {e.target_k}, {e.cloth}, {e.n_trials} trials")


@dataclass(frozen=True)
class TrialStarted(EngineEvent):
    """The method was drawn (and is not in the event)."""

    trial: TrialView

    @property
    def message(self) -> str:
        return f"trial {self.trial.number} of {self.trial.of}"


@dataclass(frozen=True)
class AttemptMade(EngineEvent):
    """One grasp attempt is done: its height, decision and action."""

    trial: TrialView
    attempt: AttemptView

    @property
    def message(self) -> str:
        a = self.attempt
        return f"attempt {a.n}: decision {a.decision}"


@dataclass(frozen=True)
class TrialFinished(EngineEvent):
    """The attempts are done; the trial waits for its outcome."""

    trial: TrialView

    @property
    def message(self) -> str:
        return f"trial {self.trial.number}: {len(self.trial.attempts)} attempts; record the outcome"


@dataclass(frozen=True)
class TrialAborted(EngineEvent):
    """The trial was aborted (operator, emergency stop, refused motion): it does not count."""

    trial: TrialView
    reason: str

    @property
    def message(self) -> str:
        return f"trial {self.trial.number} aborted: {self.reason}"


@dataclass(frozen=True)
class TrialInterrupted(EngineEvent):
    """The trial ended without an outcome because the station stopped (a signal, or
    found on resume); it does not count."""

    trial: TrialView
    reason: str

    @property
    def message(self) -> str:
        return f"trial {self.trial.number} was interrupted: {self.reason}"


@dataclass(frozen=True)
class OutcomeRecorded(EngineEvent):
    """The outcome was recorded (or ``corrected``). ``method`` is ``None`` while the
    experiment goes on: methods are revealed when it ends (``ExperimentEnded``)."""

    trial: TrialView
    method: str | None = None
    corrected: bool = False

    @property
    def message(self) -> str:
        t = self.trial
        what = f"{t.outcome}" + (f" ({t.failure_type})" if t.failure_type else "")
        return (f"trial {t.number} {'corrected' if self.corrected else 'outcome'}: {what}"
                + (f" — method {self.method}" if self.method else ""))


@dataclass(frozen=True)
class ExperimentEnded(EngineEvent):
    """The experiment ended (``finished``: its last outcome; or ``abandoned``): its sealed
    allocation is revealed, ``trials`` carry their methods."""

    experiment: ExperimentView
    reason: str
    trials: tuple[TrialView, ...] = ()

    @property
    def message(self) -> str:
        return f"experiment {self.experiment.experiment_id} {self.reason}: methods revealed"
