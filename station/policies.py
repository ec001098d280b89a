"""Grasp policies: given the classifier's decision, choose the next height.

A policy is a plain object. The engine asks it for the first height with
``next_height(None)``, runs one grasp attempt there, and feeds the window
decision back with ``next_height(decision)``. ``None`` means the trial ends;
``policy.last_action`` then says why (``"lift"``: the final 4 cm lift follows,
``"stop"``: attempts exhausted). The same objects run against the daemons and
in-process on the simulated rig.

Heights are absolute z of the fingertips during the slide (metres), as in the
original lab's configs (see docs/architecture.md, "The simulated world").
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field
from typing import Mapping

# The method names, the station's default methods (no camera) and the actions written in
# ``attempt`` records are the lab's vocabulary (analysis.vocabulary); re-exported here.
from analysis.vocabulary import ACTIONS, FEEDBACK_TACTILE, FIXED_OPEN_LOOP, RANDOM_TACTILE, TACTILE_METHODS


@dataclass(frozen=True)
class Heights:
    """The protocol's geometry and heights (metres), from config ``[heights]``.

    Parameters
    ----------
    open_loop : dict
        Hand-tuned grasp height per layer count (1, 2, 3); also the nominal
        approach height of training episodes for that label.
    no_layer : float
        Nominal height of a training episode with label 0 (a pinch above the stack).
    random_low, random_high : float
        Range of Random-* heights.
    feedback_start : float
        First height of Feedback-* methods.
    step : float
        Height change per feedback step.
    episode_jitter : float
        Training episodes draw the height uniformly within ± this of the nominal.
    d_slide, d_lift, final_lift : float
        Slide towards the stack (+x), lift before closing, and the final lift.
    max_attempts : int
        At most this many attempts per trial (T).
    """

    open_loop: Mapping[int, float] = field(
        default_factory=lambda: {1: 0.237, 2: 0.235, 3: 0.228})
    no_layer: float = 0.245
    random_low: float = 0.233
    random_high: float = 0.239
    feedback_start: float = 0.239
    step: float = 0.002
    episode_jitter: float = 0.002
    d_slide: float = 0.04
    d_lift: float = 0.02
    final_lift: float = 0.04
    max_attempts: int = 10

    @classmethod
    def from_config(cls, config: Mapping | None) -> "Heights":
        """Read ``config["heights"]`` (missing keys keep their defaults).

        Accepts ``open_loop = [h1, h2, h3]`` (a list in layer order) or a table
        ``{"1": h1, ...}``; other keys are named as in this class.
        """
        if not config:
            return cls()
        section = config.get("heights", None) if hasattr(config, "get") else None
        if not section:
            return cls()
        section = dict(section)
        kwargs: dict = {}
        if "open_loop" in section:
            ol = section.pop("open_loop")
            if isinstance(ol, Mapping):
                kwargs["open_loop"] = {int(k): float(v) for k, v in ol.items()}
            else:
                kwargs["open_loop"] = {i + 1: float(v) for i, v in enumerate(ol)}
        if "random_range" in section:
            lo, hi = section.pop("random_range")
            kwargs["random_low"], kwargs["random_high"] = float(lo), float(hi)
        names = {f for f in cls.__dataclass_fields__ if f != "open_loop"}
        aliases = {"increment": "step", "closed_loop_start": "feedback_start",
                   "jitter": "episode_jitter", "T": "max_attempts",
                   "no_layers": "no_layer", "zero_layers": "no_layer"}
        for key, value in section.items():
            key = aliases.get(key, key)
            if key in names:
                kwargs[key] = int(value) if key == "max_attempts" else float(value)
        return cls(**kwargs)

    def nominal(self, layers: int) -> float:
        """Nominal approach height of a training episode for ``layers`` (0–3)."""
        if layers == 0:
            return self.no_layer
        try:
            return float(self.open_loop[layers])
        except KeyError:
            raise ValueError(f"intended_layers must be 0-3, got {layers!r}") from None


class Policy:
    """Base class: counts attempts and stops after ``max_attempts``.

    Parameters
    ----------
    target_k : int
        Layers to grasp (1 or 2).
    heights : Heights
    rng : random.Random, optional
        Used by the random methods; seeded by the engine per trial.
    """

    name = "policy"

    def __init__(self, target_k: int, heights: Heights | None = None,
                 rng: random.Random | None = None):
        if target_k not in (1, 2, 3):
            raise ValueError(f"target_k must be 1 or 2, got {target_k!r}")
        self.target_k = target_k
        self.heights = heights or Heights()
        self.rng = rng or random.Random()
        self.attempts = 0
        self.height: float | None = None
        self.last_action: str | None = None

    #: Whether the classifier's decision steers this method (Fixed-Open-Loop: no).
    uses_feedback = True

    def next_height(self, decision: int | None) -> float | None:
        """The next attempt's height, or ``None`` when the trial ends.

        Parameters
        ----------
        decision : int or None
            ``None`` for the first attempt; afterwards the window decision of
            the attempt just made.
        """
        if decision is None and self.attempts == 0:
            self.height = self._first()
            self.attempts = 1
            self.last_action = None
            return self.height
        if decision == self.target_k:
            self.last_action = "lift"
            return None
        if self.attempts >= self.heights.max_attempts:
            self.last_action = "stop"
            return None
        self.height, self.last_action = self._after(decision)
        self.attempts += 1
        return self.height

    def _first(self) -> float:
        raise NotImplementedError

    def _after(self, decision: int | None) -> tuple[float, str]:
        raise NotImplementedError


class FixedOpenLoop(Policy):
    """One grasp at the hand-tuned height for k; the trial ends after the lift."""

    name = FIXED_OPEN_LOOP
    uses_feedback = False

    def _first(self) -> float:
        return float(self.heights.open_loop[self.target_k])

    def next_height(self, decision: int | None) -> float | None:
        if self.attempts == 0:
            return super().next_height(None)
        self.last_action = "lift"  # no feedback: always lift after the one grasp
        return None


class RandomTactile(Policy):
    """Heights drawn uniformly in [h(2) − 2 mm, h(1) + 2 mm] until the classifier says k."""

    name = RANDOM_TACTILE

    def _draw(self) -> float:
        return round(self.rng.uniform(self.heights.random_low, self.heights.random_high), 6)

    def _first(self) -> float:
        return self._draw()

    def _after(self, decision):
        return self._draw(), "redraw"


class FeedbackTactile(Policy):
    """The paper's method: start at h(1) + 2 mm; too many layers -> 2 mm higher, too few -> 2 mm deeper.

    Heights stay within [h(3), h(0)] (0.228–0.245 m by default).
    """

    name = FEEDBACK_TACTILE

    def _first(self) -> float:
        return float(self.heights.feedback_start)

    def _after(self, decision):
        # kept within [h(3), h(0)]: a classifier that keeps saying "too few"
        # must not drive the fingertips into the table
        low, high = self.heights.open_loop.get(3, 0.228), self.heights.no_layer
        if decision is not None and decision > self.target_k:
            return round(min(self.height + self.heights.step, high), 6), "shallower"
        return round(max(self.height - self.heights.step, low), 6), "deeper"


POLICIES: dict[str, type[Policy]] = {
    FIXED_OPEN_LOOP: FixedOpenLoop,
    RANDOM_TACTILE: RandomTactile,
    FEEDBACK_TACTILE: FeedbackTactile,
}


def make_policy(method: str, target_k: int, heights: Heights | None = None,
                rng: random.Random | None = None) -> Policy:
    """Build the policy for a method name (one of ``POLICIES``)."""
    try:
        cls = POLICIES[method]
    except KeyError:
        raise ValueError(
            f"unknown method {method!r}; known: {', '.join(POLICIES)}") from None
    return cls(target_k, heights, rng)
