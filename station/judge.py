"""The outcome of a trial judged from the simulator's ground truth (``--auto-judge``, studies).

On a real robot the operator records every outcome; in the simulator the
world knows how many layers were pinched and held, and these rules turn that
into what the operator would have recorded (the paper's outcome and failure
type once the method is revealed: ``analysis.vocabulary.paper_outcome``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence


@dataclass(frozen=True)
class Judgement:
    """An outcome judged from the simulator's ground truth, with the rule that fired."""

    outcome: str
    failure_type: str | None
    reason: str


def judge(target_k: int, lifted: bool, pinched: Sequence[int | None], held: int | None,
          slipped: bool = False) -> Judgement:
    """What a person at the robot would record, from the simulator's ground truth.

    The same for every method, as the operator's keys are (the method is sealed when the
    outcome is recorded): the wrong number of layers after the lift is recorded as
    ``grasp_failure/wrong_layers``, and ``analysis.vocabulary.paper_outcome`` turns it into
    ``prediction_failure/premature`` at the reveal for every method whose classifier chose
    the lift.

    Parameters
    ----------
    target_k : int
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
    2. lifted, k pinched at the close but not held after the lift: ``grasp_failure/slipped``.
    3. lifted with another number pinched: ``grasp_failure/wrong_layers`` (the wrong number
       came up).
    4. attempts exhausted although some attempt had k pinched: ``prediction_failure/exhausted``.
    5. attempts exhausted and no attempt had k pinched: ``grasp_failure/wrong_layers``.
    """
    last = pinched[-1] if pinched else None
    if lifted:
        if held == target_k:
            return Judgement("success", None, f"held {held} == k after the lift")
        if last == target_k:
            return Judgement("grasp_failure", "slipped",
                             f"pinched {last} == k but held {held} after the lift"
                             + (" (slipped)" if slipped else ""))
        return Judgement("grasp_failure", "wrong_layers", f"pinched {last}, k = {target_k}, lifted")
    if any(p == target_k for p in pinched):
        return Judgement("prediction_failure", "exhausted",
                         f"{len(pinched)} attempts; k was pinched in some but the classifier never said so")
    return Judgement("grasp_failure", "wrong_layers",
                     f"{len(pinched)} attempts; never pinched k = {target_k}")
