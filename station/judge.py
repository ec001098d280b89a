"""The outcome of a trial judged from the simulator's ground truth (``--auto-judge``, studies).

On a real robot the operator records every outcome; in the simulator the
world knows how many layers were pinched and held, and these rules turn that
into the paper's outcome and failure type.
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
