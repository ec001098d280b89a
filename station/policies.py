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

from hw_daemons.config import Heights  # noqa: F401  (the config's [heights]: defaults and checks there)

# The method names, the station's default methods (no camera) and the actions written in
# ``attempt`` records are the lab's vocabulary (analysis.vocabulary); re-exported here.
from analysis.vocabulary import (ACTIONS, FEEDBACK_IMAGE, FEEDBACK_TACTILE, FIXED_OPEN_LOOP, METHODS,
                                 RANDOM_IMAGE, RANDOM_TACTILE, SENSOR_OF, SENSORS, TACTILE_METHODS)

TACTILE_SENSOR, IMAGE_SENSOR = SENSORS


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
    @property
    def sensor(self) -> str | None:
        """The classifier whose window decision steers it: ``"tactile"`` (the ReSkin's readings),
        ``"image"`` (the camera's frames) or ``None`` (no feedback); ``analysis.vocabulary.SENSOR_OF``."""
        return SENSOR_OF.get(self.name, TACTILE_SENSOR)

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


class RandomImage(RandomTactile):
    """Random-Tactile's heights, until the image classifier says k (the paper's baseline)."""

    name = RANDOM_IMAGE


class FeedbackImage(FeedbackTactile):
    """Feedback-Tactile's steps, steered by the image classifier (the paper's baseline)."""

    name = FEEDBACK_IMAGE


#: Every method's policy, in the paper's order.
POLICIES: dict[str, type[Policy]] = {cls.name: cls for cls in sorted(
    (FixedOpenLoop, RandomImage, RandomTactile, FeedbackImage, FeedbackTactile),
    key=lambda cls: METHODS.index(cls.name))}


def make_policy(method: str, target_k: int, heights: Heights | None = None,
                rng: random.Random | None = None) -> Policy:
    """Build the policy for a method name (one of ``POLICIES``)."""
    try:
        cls = POLICIES[method]
    except KeyError:
        raise ValueError(
            f"unknown method {method!r}; known: {', '.join(POLICIES)}") from None
    return cls(target_k, heights, rng)
