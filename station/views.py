"""What the screens may read of the session: frozen views of episodes, attempts, trials, experiments.

The engine's parts keep their own state and hand out these copies, so a
screen never holds anything the engine still changes. Blinding: until the
experiment ends, a ``TrialView`` carries no method and its attempts no heights
(``AttemptView.sealed``).
"""

from __future__ import annotations

from dataclasses import dataclass

#: Trial states in which the method is still hidden.
OPEN_STATES = ("ready", "running", "paused", "awaiting_outcome")


@dataclass(frozen=True)
class EpisodeView:
    """A training episode as the operator sees it.

    ``label`` is the current label (the last ``label`` record), ``None`` while
    unlabelled; ``discarded`` follows discard/restore records.
    """

    episode_id: int
    number: int
    cloth: str
    intended_layers: int
    height_m: float
    n_readings: int
    label: int | None = None
    discarded: bool = False


@dataclass(frozen=True)
class AttemptView:
    """One grasp attempt: height, the classifier's window decision, the action taken.

    Sealed (``sealed()``, while the experiment runs): no height, the action only as
    ``again`` / ``lift`` / ``stop``, and a lift without its decision or votes (Fixed-Open-Loop
    lifts whatever the classifier says; the tactile methods only when it says k); with
    ``votes=False`` no votes at all (an experiment mixing tactile and image methods: ~180
    readings or ~22 frames a window would tell which)."""

    n: int
    height_m: float | None
    decision: int | None
    counts: tuple[int, ...]   # readings (or frames) predicted 0, 1, 2, 3 layers
    action: str
    n_readings: int

    def sealed(self, votes: bool = True) -> "AttemptView":
        step = self.action if self.action in ("lift", "stop") else "again"
        if step == "lift":
            return AttemptView(self.n, None, None, (), step, self.n_readings)
        return AttemptView(self.n, None, self.decision, self.counts if votes else (), step,
                           self.n_readings)


@dataclass(frozen=True)
class TrialView:
    """A trial as the UI may show it: no method until the outcome is recorded.

    ``state``: ``"ready"`` (method drawn, not run), ``"running"``,
    ``"paused"``, ``"awaiting_outcome"``, ``"done"``, ``"aborted"``,
    ``"interrupted"``. ``method`` stays ``None`` until the experiment ends.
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
    makeup_of: str | None = None   # revealed with the method

    @property
    def open(self) -> bool:
        """Started and without an outcome yet: its method is hidden."""
        return self.state in OPEN_STATES

    @property
    def lifted(self) -> bool:
        """The attempts ended with the final lift (else they were used up): which outcome keys fit."""
        return any(a.action == "lift" for a in self.attempts)


@dataclass(frozen=True)
class ExperimentView:
    """An experiment's settings and progress."""

    experiment_id: str
    target_k: int
    cloth: str
    methods: tuple[str, ...]
    trials_per_method: int
    seed: int
    n_trials: int          # with the make-ups so far
    n_started: int
    n_done: int            # ended: with an outcome, aborted or interrupted
    ended: str | None = None     # "finished" / "abandoned": the methods are revealed
    n_makeups: int = 0
    n_outcomes: int = 0

    @property
    def finished(self) -> bool:
        return self.ended is not None or self.n_started >= self.n_trials
