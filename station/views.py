"""What the screens may read of the session: frozen views of episodes, attempts, trials, experiments.

The engine's parts keep their own state and hand out these copies, so a
screen never holds anything the engine still changes. Blinding: a
``TrialView`` carries no method until its outcome is recorded.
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

    @property
    def open(self) -> bool:
        """Started and without an outcome yet: its method is hidden."""
        return self.state in OPEN_STATES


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
