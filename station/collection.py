"""Training episodes: collect them, label, relabel, discard, restore, undo.

An episode is the paper's protocol at the nominal height for its intended
layers (± ``episode_jitter``), with 1 s of readings while closed (and, when a
camera films, ``EPISODE_FRAMES`` of its frames beside the log: the image
classifier's training set); its record is written at once, unlabelled. Every label, discard and restore is a new
record (the log is never edited), and ``undo`` writes the inverse of the
last one.
"""

from __future__ import annotations

import math
import random
import threading
from dataclasses import replace
from typing import Callable, Iterator, Sequence

from analysis.vocabulary import LABELS
from station.events import EngineEvent, EpisodeRecorded, EpisodeUpdated, Progress
from station.grasp import EPISODE_FRAMES, EPISODE_S, GraspSteps
from station.policies import Heights
from station.rig import NotSimulated, RigInterrupted
from station.run_control import EngineError, Run, RunControl
from station.views import EpisodeView


class Collection:
    """The session's training episodes (see the module docstring).

    Parameters
    ----------
    steps : GraspSteps
    control : RunControl
    append : callable
        ``append(record) -> id`` writes to the session log.
    emit : callable
        ``emit(event)``.
    heights : Heights
    cloth : str
        Cloth of new episodes.
    rng : random.Random
        Draws the episode heights and shuffles batches.
    save_frames : callable, optional
        ``save_frames(run, frames) -> reference or None`` writes camera frames beside
        the log (``Engine.save_frames``); without it no frames are kept.
    """

    def __init__(self, steps: GraspSteps, control: RunControl, append: Callable[[dict], int],
                 emit: Callable[[EngineEvent], None], heights: Heights, cloth: str,
                 rng: random.Random, save_frames: Callable | None = None):
        self.steps, self.control = steps, control
        self._append, self._emit = append, emit
        self._save_frames = save_frames
        self.heights = heights
        self.cloth = cloth
        self._rng = rng
        self._lock = threading.RLock()
        self._episodes: dict[int, EpisodeView] = {}   # each as it is now (views are frozen)
        self._truths: dict[int, dict | None] = {}      # the simulator's ground truth at each close
        self._undo: list[dict] = []   # label/discard/restore actions that can be undone
        self._stop_batch = False

    # ------------------------------------------------------------ recording

    def collect_episode(self, intended_layers: int, cloth: str | None = None) -> EpisodeView:
        """Record one training episode (the paper's protocol); label stays null.

        Raises ``RigInterrupted`` when an emergency stop, a signal or
        ``stop_collection`` cut it short (an ``episode_interrupted`` record says
        so; its readings are not logged), ``EngineStopped`` while the stop is
        engaged and ``RigRefused`` when a daemon refused a motion.
        """
        nominal = self.heights.nominal(int(intended_layers))
        with self.control.running("episode") as run:
            height = round(nominal + self._rng.uniform(-self.heights.episode_jitter,
                                                       self.heights.episode_jitter), 6)
            cloth = cloth or self.cloth
            try:
                return self.control.with_pause(
                    run, lambda: self._episode(run, int(intended_layers), height, cloth))
            except RigInterrupted as exc:
                self.steps.safe_open()
                # its readings never completed: not an episode, but the log says it happened
                reason = run.reason or str(exc)
                if self.control.exiting and self.control.exiting not in reason:
                    reason = f"{self.control.exiting}: {reason}"
                self._append({"type": "episode_interrupted", "cloth": cloth,
                              "intended_layers": int(intended_layers), "height_m": height,
                              "reason": reason})
                raise

    def _episode(self, run: Run, intended: int, height: float, cloth: str) -> EpisodeView:
        baseline = self.steps.approach_and_close(run, height)
        readings = self.steps.record(run, EPISODE_S)
        # the camera keeps only its last seconds: take the frames before the release
        frames = self.steps.frames(run, readings, EPISODE_FRAMES) if self._save_frames else None
        truth = self.steps.truth()
        self.steps.release(run)
        record = {"type": "episode", "cloth": cloth, "intended_layers": intended,
                  "height_m": height, "label": None, "readings": readings.as_record(),
                  "baseline": baseline.as_record(), "t_close": readings.t_start,
                  "t_open": readings.t_end, "gaps": readings.gaps}
        ref = self._save_frames(run, frames) if frames is not None and len(frames) else None
        if ref is not None:      # written durably before the record that refers to it
            record["frames"] = ref
        if truth is not None:
            record["sim_truth"] = truth
        eid = self._append(record)
        with self._lock:
            view = EpisodeView(eid, len(self._episodes) + 1, cloth, intended, height, len(readings))
            self._episodes[eid], self._truths[eid] = view, truth
        self._emit(EpisodeRecorded(view))
        return view

    def batch_order(self, n_per_label: int, labels: Sequence[int] = LABELS) -> list[int]:
        """The shuffled list of intended layer counts for a batch."""
        order = [int(label) for label in labels for _ in range(int(n_per_label))]
        self._rng.shuffle(order)
        return order

    def collect_batch(self, n_per_label: int, labels: Sequence[int] = LABELS, *,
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
        rig = self.steps.rig
        if label_from_truth and not rig.simulated:
            raise NotSimulated("labels from ground truth need the simulator")
        order = self.batch_order(n_per_label, labels)
        self._stop_batch = False
        for i, layers in enumerate(order):
            if self.control.stopped or self._stop_batch:
                return
            if reset_stack and rig.simulated:
                rig.set_cloth(self.cloth)
            view = self.collect_episode(layers)
            if label_from_truth:
                truth = self._truths[view.episode_id] or {}
                pinched = truth.get("layers_pinched", truth.get("layers_held"))
                if pinched is not None:
                    view = self.label_episode(view.episode_id, min(int(pinched), 3),
                                              by="ground_truth")
            self._emit(Progress(i + 1, len(order)))
            yield view

    def stop_collection(self, reason: str = "operator") -> None:
        """End a running ``collect_episode``/``collect_batch`` (nothing is logged for the
        episode cut short; a batch stops after it). Any thread; the robot opens and stays."""
        self._stop_batch = True
        self.control.cancel(f"collection stopped: {reason}")

    # ------------------------------------------------------------ labels

    def label_episode(self, episode_id: int, label: int | None, *, by: str = "operator"
                      ) -> EpisodeView:
        """Label (or relabel) an episode: writes a ``label`` record; the last one wins."""
        if label is not None and (isinstance(label, bool) or label not in LABELS):
            raise ValueError(f"label must be 0-3, got {label!r}")
        with self._lock:
            ep = self._get(episode_id)
            rid = self._append({"type": "label", "episode": episode_id, "label": label, "by": by})
            self._undo.append({"id": rid, "episode": episode_id, "kind": "label",
                               "previous": ep.label})
        return self._updated(ep, f"episode {ep.number} labelled {label}", label=label)

    def discard_episode(self, episode_id: int, reason: str = "") -> EpisodeView:
        """Discard an episode from training (a ``discard`` record; undo restores it)."""
        with self._lock:
            ep = self._get(episode_id)
            rid = self._append({"type": "discard", "episode": episode_id, "reason": reason})
            self._undo.append({"id": rid, "episode": episode_id, "kind": "discard",
                               "previous": ep.discarded})
        return self._updated(ep, f"episode {ep.number} discarded", discarded=True)

    def restore_episode(self, episode_id: int) -> EpisodeView:
        """Take a discarded episode back (a ``restore`` record)."""
        with self._lock:
            ep = self._get(episode_id)
            rid = self._append({"type": "restore", "episode": episode_id})
            self._undo.append({"id": rid, "episode": episode_id, "kind": "restore",
                               "previous": ep.discarded})
        return self._updated(ep, f"episode {ep.number} restored", discarded=False)

    def undo(self) -> EpisodeView | None:
        """Revert the last label/discard/restore by writing the inverse record.

        Returns the episode as it is now, or ``None`` when there is nothing to undo.
        """
        with self._lock:
            if not self._undo:
                return None
            action = self._undo.pop()
            ep = self._get(action["episode"])
            if action["kind"] == "label":
                self._append({"type": "label", "episode": ep.episode_id,
                              "label": action["previous"], "by": "undo", "undo_of": action["id"]})
                change = {"label": action["previous"]}
            elif action["previous"]:
                self._append({"type": "discard", "episode": ep.episode_id, "reason": "undo",
                              "undo_of": action["id"]})
                change = {"discarded": True}
            else:
                self._append({"type": "restore", "episode": ep.episode_id,
                              "undo_of": action["id"]})
                change = {"discarded": False}
            return self._updated(ep, f"undid {action['kind']} of episode {ep.number}", **change)

    def _get(self, episode_id: int) -> EpisodeView:
        try:
            return self._episodes[episode_id]
        except KeyError:
            raise EngineError(f"no episode {episode_id!r} in this session") from None

    def _updated(self, ep: EpisodeView, change: str, **now) -> EpisodeView:
        """Keep the episode as it is ``now`` (a new label, discarded or not); tell the screens."""
        with self._lock:
            view = self._episodes[ep.episode_id] = replace(self._episodes[ep.episode_id], **now)
        self._emit(EpisodeUpdated(view, change))
        return view

    # ------------------------------------------------------------ views

    def episodes(self) -> list[EpisodeView]:
        """All episodes of the session, in order, with their current labels."""
        with self._lock:
            return list(self._episodes.values())

    def episode(self, episode_id: int) -> EpisodeView:
        with self._lock:
            return self._get(episode_id)

    def truth(self, episode_id: int) -> dict | None:
        """The simulator's ground truth at the episode's close (``None`` on a real robot)."""
        with self._lock:
            self._get(episode_id)
            return self._truths[episode_id]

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

    # ------------------------------------------------------------ resume

    def restore(self, state) -> None:
        """Take the episodes, labels, discards and the undo history of a resumed session
        from its folded state (``analysis.session_state``)."""
        with self._lock:
            for ep in state.episodes:
                height = ep.height_m
                self._episodes[ep.id] = EpisodeView(
                    ep.id, ep.number, ep.cloth or "", int(ep.intended_layers or 0),
                    math.nan if height is None else float(height), ep.n_readings, ep.label,
                    ep.discarded)
                self._truths[ep.id] = ep.sim_truth
            self._undo = [{"id": step.id, "episode": step.episode.id, "kind": step.kind,
                           "previous": step.previous}
                          for step in state.undo if step.episode.id in self._episodes]
