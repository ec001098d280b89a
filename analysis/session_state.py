"""The state of one or more sessions, folded from their records: the one reducer.

``fold_session(records)`` (one session, e.g. the station resuming) and
``fold([(session_id, records), ...])`` (a logs folder, ``analysis.logs.LogSet``)
are pure functions: records in, a ``SessionState`` out, nothing read or
written. Records are expected to fit their schemas (``analysis.log_schema``:
the writer and the reader check them); anything that is still inconsistent —
a correction of an episode that does not exist, a second outcome, an attempt
after its trial ended — becomes a ``Note`` and is ignored, never an exception.

The rules (``docs/logs.md``, "How the records fold into a session"):

- Episodes carry their own label; ``label`` records relabel them, the last one
  wins. ``discard`` / ``restore``: the last one wins. A record may point into
  another session with ``session``; corrections apply in the order folded
  (sessions in id order, each in file order), also when the episode is in a
  later session.
- The undo stack (the station's ``u``): every label / discard / restore
  without ``undo_of`` is pushed with what it replaced; one with ``undo_of``
  pops the step it undoes when that is on top.
- Experiments hold their trials in start order; a trial's status is ``done``
  (it has an outcome, after corrections: the last correction wins),
  ``aborted`` / ``interrupted`` (the last of those records), ``awaiting`` (its
  attempts ended with a lift or a stop, no outcome yet) or ``open`` (started,
  attempts not finished; also a trial killed before its first attempt).
- ``unfinished()``: every trial started without an outcome that is not yet
  marked aborted or interrupted; resuming a session marks each of these
  ``trial_interrupted`` (``interrupted_records``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterable, Sequence

import numpy as np

from analysis.vocabulary import paper_outcome

__all__ = [
    "Note",
    "Episode",
    "UndoStep",
    "Trial",
    "Experiment",
    "SessionState",
    "fold",
    "fold_session",
    "interrupted_records",
    "INTERRUPTED_REASON",
]

#: The reason written in the ``trial_interrupted`` records of a resume.
INTERRUPTED_REASON = "session ended before an outcome was recorded"

_EPISODE_EVENTS = ("label", "discard", "restore")
_TRIAL_EVENTS = ("attempt", "outcome", "outcome_correction", "trial_interrupted", "trial_aborted")
#: What an attempt says about the trial going on, in plain text (``next``) or, in a log
#: without sealing, its ``action``.
_FINAL = ("lift", "stop")


@dataclass(frozen=True)
class Note:
    """Something inconsistent in the records: which session, which record (its index), what."""

    session_id: str
    index: int
    message: str


@dataclass
class Episode:
    """A training episode with its corrections folded in.

    ``label`` is the effective label (the last ``label`` record, else the
    episode's own); ``original_label`` the episode record's own; ``relabeled``
    says the label now differs from the first one it was given (a first label
    is not a relabel, nor is one undone).
    """

    session_id: str
    id: int
    record: dict
    label: int | None
    original_label: int | None
    discarded: bool = False
    discard_reason: str | None = None
    number: int = 0                  # 1-based in its session: the station's episode number
    first_label: int | None = None

    def __post_init__(self) -> None:
        if self.first_label is None:
            self.first_label = self.original_label

    @property
    def relabeled(self) -> bool:
        return self.first_label is not None and self.label != self.first_label

    @property
    def key(self) -> str:
        """Globally unique name: ``<session_id>/<id>``."""
        return f"{self.session_id}/{self.id}"

    @property
    def cloth(self) -> str | None:
        return self.record.get("cloth")

    @property
    def height_m(self) -> float | None:
        return self.record.get("height_m")

    @property
    def intended_layers(self) -> int | None:
        return self.record.get("intended_layers")

    @property
    def readings(self) -> dict:
        return self.record.get("readings") or {}

    @property
    def baseline(self) -> dict:
        return self.record.get("baseline") or {}

    @property
    def n_readings(self) -> int:
        b = self.readings.get("b")
        return 0 if b is None else int(np.shape(b)[0])

    @property
    def sim_truth(self) -> dict | None:
        return self.record.get("sim_truth")


@dataclass(frozen=True)
class UndoStep:
    """One label / discard / restore the station's undo can revert: its record id, the episode,
    what kind it was and what it replaced (the previous label, or whether it was discarded)."""

    id: int
    episode: Episode
    kind: str
    previous: Any


@dataclass
class Trial:
    """A trial with its attempts (sorted by ``n``) and its effective outcome."""

    session_id: str
    trial: Any
    start: dict
    attempts: list[dict] = field(default_factory=list)
    recorded: dict | None = None          # the outcome record
    corrections: list[dict] = field(default_factory=list)
    interrupted: dict | None = None
    aborted: dict | None = None
    ended: dict | None = None             # the last trial_aborted / trial_interrupted
    experiment_ref: Any = None            # the experiment it belongs to (None if none)
    revealed: dict | None = None          # its entry in the experiment_end record

    @property
    def sealed(self) -> bool:
        """Its method is committed (``trial_start.commitment``) and not yet revealed."""
        return self.start.get("commitment") is not None and self.revealed is None

    @property
    def key(self) -> str:
        return f"{self.session_id}/{self.trial}"

    @property
    def method(self) -> str | None:
        """The method: revealed by the experiment's end (``None`` while sealed); in logs
        written before sealing, the one in ``trial_start`` or the outcome."""
        if self.revealed is not None:
            return self.revealed.get("method")
        return self.start.get("method") or (self.recorded or {}).get("method")

    @property
    def cloth(self) -> str | None:
        return self.start.get("cloth")

    @property
    def target_k(self) -> int | None:
        return self.start.get("target_k")

    @property
    def experiment(self) -> Any:
        return self.start.get("experiment")

    @property
    def index(self) -> int | None:
        return self.start.get("index")

    @property
    def block(self) -> int:
        if self.revealed is not None and isinstance(self.revealed.get("block"), int):
            return self.revealed["block"]
        return self.start.get("block", 0)

    @property
    def makeup_of(self) -> Any:
        """The trial this one makes up (revealed at the end), else None."""
        return (self.revealed or {}).get("makeup_of")

    @property
    def policy_seed(self) -> int | None:
        return self.start.get("policy_seed")

    def _effective(self) -> dict | None:
        return self.corrections[-1] if self.corrections else self.recorded

    def _paper(self) -> tuple:
        """The effective (outcome, failure type) in the paper's taxonomy: what the operator
        recorded, told apart by the method once it is revealed (``paper_outcome``)."""
        eff = self._effective()
        if eff is None:
            return None, None
        return paper_outcome(eff.get("outcome"), eff.get("failure_type"), self.method, self.lifted)

    @property
    def outcome(self) -> str | None:
        return self._paper()[0]

    @property
    def failure_type(self) -> str | None:
        return self._paper()[1]

    @property
    def note(self) -> str | None:
        eff = self._effective()
        return None if eff is None else eff.get("note")

    @property
    def corrected(self) -> bool:
        return bool(self.corrections)

    @property
    def n_attempts(self) -> int:
        """Attempts made: the outcome's ``attempts`` field, else the attempt records."""
        if self.recorded is not None and isinstance(self.recorded.get("attempts"), int):
            return self.recorded["attempts"]
        return len(self.attempts)

    @property
    def truths(self) -> list[dict | None]:
        """Simulator only: the ground truth at each attempt's close."""
        return [a.get("sim_truth") for a in self.attempts]

    @property
    def lifted(self) -> bool:
        """The trial ended with the final lift (``next`` is plain while the attempt is sealed)."""
        return any(a.get("action") == "lift" or a.get("next") == "lift" for a in self.attempts)

    @property
    def final_truth(self) -> dict | None:
        """Simulator only: the ground truth after the final lift."""
        lifts = [a for a in self.attempts if a.get("action") == "lift"]
        return lifts[-1].get("sim_truth_after_lift") if lifts else None

    @property
    def status(self) -> str:
        """``done``, ``aborted``, ``interrupted``, ``awaiting`` (attempts ended, no outcome) or ``open``."""
        if self.outcome is not None:
            return "done"
        if self.ended is not None:
            return "aborted" if self.ended["type"] == "trial_aborted" else "interrupted"
        if self.attempts and (self.attempts[-1].get("next") in _FINAL
                              or self.attempts[-1].get("action") in _FINAL):
            return "awaiting"
        return "open"


@dataclass
class Experiment:
    """An experiment's record and its trials in start order."""

    session_id: str
    experiment: Any
    record: dict
    trials: list[Trial] = field(default_factory=list)
    ended: dict | None = None             # its experiment_end record (the reveal)

    @property
    def sealed(self) -> bool:
        """Its allocation is committed and not yet revealed."""
        return self.ended is None and bool(self.record.get("allocation"))

    @property
    def target_k(self) -> int:
        return self.record["target_k"]

    @property
    def cloth(self) -> str:
        return self.record["cloth"]

    @property
    def methods(self) -> tuple[str, ...]:
        return tuple(self.record["methods"])

    @property
    def trials_per_method(self) -> int:
        return self.record["trials_per_method"]

    @property
    def seed(self) -> int:
        return self.record["seed"]

    @property
    def heights(self) -> dict | None:
        return self.record.get("heights")

    @property
    def next_index(self) -> int:
        """The schedule slot after the last trial started (0 before any)."""
        return max((t.index + 1 for t in self.trials if t.index is not None), default=len(self.trials))


@dataclass
class SessionState:
    """What the records say, folded: see the module docstring for the rules."""

    episodes: list[Episode] = field(default_factory=list)
    experiments: list[Experiment] = field(default_factory=list)
    trials: list[Trial] = field(default_factory=list)
    undo: list[UndoStep] = field(default_factory=list)
    last_judged: Trial | None = None      # the trial of the last outcome or correction
    current: Trial | None = None          # the last trial started
    notes: list[Note] = field(default_factory=list)
    _episodes: dict = field(default_factory=dict, repr=False)
    _trials: dict = field(default_factory=dict, repr=False)
    _experiments: dict = field(default_factory=dict, repr=False)

    def episode(self, session_id: str, episode_id: int) -> Episode | None:
        return self._episodes.get(("episode", session_id, episode_id))

    def trial(self, session_id: str, trial_id) -> Trial | None:
        return self._trials.get(("trial", session_id, trial_id))

    def unfinished(self) -> list[Trial]:
        """Trials started without an outcome and not marked aborted or interrupted."""
        return [t for t in self.trials if t.status in ("open", "awaiting")]


def interrupted_records(state: SessionState) -> list[dict]:
    """The ``trial_interrupted`` records a resume writes: one per unfinished trial."""
    return [{"type": "trial_interrupted", "trial": t.trial, "reason": INTERRUPTED_REASON}
            for t in state.unfinished()]


def fold_session(records: Sequence[dict], session_id: str = "") -> SessionState:
    """Fold one session's records (in file order)."""
    return fold([(session_id, records)])


def fold(sessions: Iterable[tuple[str, Sequence[dict]]]) -> SessionState:
    """Fold several sessions' records: sessions in the given order, each in file order."""
    folder = _Folder()
    for session_id, records in sessions:
        for index, rec in enumerate(records):
            folder.record(session_id, index, rec)
    return folder.finish()


def _hashable(value) -> bool:
    return isinstance(value, (str, int)) and not isinstance(value, bool)


class _Folder:
    """The fold's working state. A correction or trial event whose target is not
    known yet waits (in order) until the target's record comes, so corrections
    always apply in fold order whichever session the target is in."""

    def __init__(self) -> None:
        self.state = SessionState()
        self.waiting: dict[tuple, list[tuple[str, int, dict]]] = {}
        self.numbers: dict[str, int] = {}

    def note(self, session_id: str, index: int, message: str) -> None:
        self.state.notes.append(Note(session_id, index, message))

    def record(self, session_id: str, index: int, rec: dict) -> None:
        kind = rec.get("type")
        if kind == "episode":
            self.episode(session_id, index, rec)
        elif kind == "experiment":
            self.experiment(session_id, index, rec)
        elif kind == "trial_start":
            self.trial_start(session_id, index, rec)
        elif kind == "experiment_end":
            self.experiment_end(session_id, index, rec)
        elif kind in _EPISODE_EVENTS or kind in _TRIAL_EVENTS:
            target = self.target(session_id, rec)
            if target is None:
                self.note(session_id, index, f"{kind} refers to {rec.get('episode', rec.get('trial'))!r}, "
                          "which is not an id (ignored)")
            elif target in self.state._episodes or target in self.state._trials:
                self.apply(session_id, index, rec, target)
            else:
                self.waiting.setdefault(target, []).append((session_id, index, rec))

    @staticmethod
    def target(session_id: str, rec: dict) -> tuple | None:
        field_name = "episode" if rec["type"] in _EPISODE_EVENTS else "trial"
        ref = rec.get(field_name)
        if not _hashable(ref):
            return None
        return (field_name, rec.get("session") or session_id, ref)

    def release(self, target: tuple) -> None:
        for session_id, index, rec in self.waiting.pop(target, []):
            self.apply(session_id, index, rec, target)

    # -- targets

    def episode(self, session_id: str, index: int, rec: dict) -> None:
        key = ("episode", session_id, rec["id"])
        if key in self.state._episodes:
            self.note(session_id, index, f"episode {rec['id']} appears twice (the second is ignored)")
            return
        self.numbers[session_id] = self.numbers.get(session_id, 0) + 1
        label = rec.get("label")
        ep = Episode(session_id, rec["id"], rec, label, label, number=self.numbers[session_id])
        self.state._episodes[key] = ep
        self.state.episodes.append(ep)
        self.release(key)

    def experiment(self, session_id: str, index: int, rec: dict) -> None:
        key = (session_id, rec["experiment"])
        if key in self.state._experiments:
            self.note(session_id, index, f"experiment {rec['experiment']!r} started twice (the second is ignored)")
            return
        exp = Experiment(session_id, rec["experiment"], rec)
        self.state._experiments[key] = exp
        self.state.experiments.append(exp)

    def experiment_end(self, session_id: str, index: int, rec: dict) -> None:
        """The reveal: each listed trial gets its method, and its attempts are unsealed."""
        from analysis.allocation import SealError, unseal_attempt

        exp = self.state._experiments.get((session_id, rec["experiment"]))
        if exp is None:
            self.note(session_id, index, f"end of experiment {rec['experiment']!r}, which was "
                      "never started (ignored)")
            return
        if exp.ended is not None:
            self.note(session_id, index, f"experiment {rec['experiment']!r} ended twice "
                      "(the second is ignored)")
            return
        exp.ended = rec
        by_id = {t.trial: t for t in exp.trials}
        for entry in rec.get("trials") or ():
            trial = by_id.get(entry.get("trial")) if isinstance(entry, dict) else None
            if trial is None:
                self.note(session_id, index, f"the end of {rec['experiment']!r} reveals a trial "
                          f"it does not have: {entry!r:.60} (ignored)")
                continue
            trial.revealed = entry
            opened = []
            for a in trial.attempts:
                try:
                    opened.append(unseal_attempt(a, str(entry.get("secret"))))
                except SealError as exc:
                    self.note(session_id, index, f"attempt {a['n']} of trial {trial.key}: {exc}")
                    opened.append(a)
            trial.attempts = opened

    def trial_start(self, session_id: str, index: int, rec: dict) -> None:
        tid = rec.get("trial", rec["id"])
        key = ("trial", session_id, tid)
        if key in self.state._trials:
            self.note(session_id, index, f"trial {tid!r} started twice (the second start is ignored)")
            return
        trial = Trial(session_id, tid, rec)
        exp_id = rec.get("experiment")
        if exp_id is not None:
            exp = self.state._experiments.get((session_id, exp_id))
            if exp is None:
                self.note(session_id, index, f"trial {tid!r} of experiment {exp_id!r}, "
                          "which was never started (counted without it)")
            else:
                exp.trials.append(trial)
                trial.experiment_ref = exp
        self.state._trials[key] = trial
        self.state.trials.append(trial)
        self.state.current = trial
        self.release(key)

    # -- events

    def apply(self, session_id: str, index: int, rec: dict, target: tuple) -> None:
        kind = rec["type"]
        if kind in _EPISODE_EVENTS:
            self.correct_episode(session_id, index, rec, self.state._episodes[target])
        else:
            self.trial_event(session_id, index, rec, self.state._trials[target])

    def correct_episode(self, session_id: str, index: int, rec: dict, ep: Episode) -> None:
        kind = rec["type"]
        undo_of = rec.get("undo_of")
        if undo_of is not None:
            if self.state.undo and self.state.undo[-1].id == undo_of:
                self.state.undo.pop()
        else:
            previous = ep.label if kind == "label" else ep.discarded
            self.state.undo.append(UndoStep(rec["id"], ep, kind, previous))
        if kind == "label":
            ep.label = rec["label"]
            if ep.first_label is None:
                ep.first_label = ep.label
        elif kind == "discard":
            ep.discarded, ep.discard_reason = True, rec.get("reason")
        else:
            ep.discarded, ep.discard_reason = False, None

    def trial_event(self, session_id: str, index: int, rec: dict, trial: Trial) -> None:
        kind = rec["type"]
        if kind == "attempt":
            if trial.outcome is not None or trial.ended is not None:
                self.note(session_id, index, f"attempt {rec['n']} of trial {trial.key} after the trial "
                          "ended (ignored)")
                return
            trial.attempts.append(rec)
            trial.attempts.sort(key=lambda a: a["n"])   # stable: file order within one n
        elif kind == "outcome":
            if trial.recorded is not None:
                self.note(session_id, index, f"second outcome for trial {trial.key} "
                          "(the later one counts; use outcome_correction)")
            trial.recorded = rec
            self.state.last_judged = trial
        elif kind == "outcome_correction":
            trial.corrections.append(rec)
            self.state.last_judged = trial
        else:
            if kind == "trial_interrupted":
                trial.interrupted = rec
            else:
                trial.aborted = rec
            trial.ended = rec

    def finish(self) -> SessionState:
        for (field_name, session_id, ref), waiting in self.waiting.items():
            for sid, index, rec in waiting:
                where = "" if session_id == sid else f" in session {session_id}"
                if field_name == "episode":
                    msg = f"{rec['type']} of episode {ref!r}{where} which does not exist (ignored)"
                else:
                    msg = f"{rec['type']} for trial {ref!r}{where} which was never started (ignored)"
                self.note(sid, index, msg)
        self.waiting.clear()
        return self.state
