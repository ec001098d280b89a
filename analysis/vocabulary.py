"""The lab's words, defined once: labels, outcomes, failure types, methods, record types, outcome keys.

Everything that writes, reads or shows a session imports these names from
here (the session log, the results tables, the station's engine, policies,
headless prompt and screens); nothing defines its own copy.
"""

from __future__ import annotations

__all__ = [
    "LABELS",
    "OUTCOMES",
    "FAILURE_TYPES",
    "OUTCOME_KEYS",
    "OUTCOME_WORDS",
    "KEYS_AFTER_LIFT",
    "KEYS_AFTER_STOP",
    "KEY_WORDS",
    "outcome_keys",
    "paper_outcome",
    "check_outcome",
    "FIXED_OPEN_LOOP",
    "RANDOM_IMAGE",
    "RANDOM_TACTILE",
    "FEEDBACK_IMAGE",
    "FEEDBACK_TACTILE",
    "METHODS",
    "TACTILE",
    "IMAGE",
    "FEEDBACK",
    "RANDOM",
    "FIXED",
    "TACTILE_METHODS",
    "SENSORS",
    "SENSOR_OF",
    "ACTIONS",
    "NEXT_STEPS",
    "EXPERIMENT_ENDS",
    "RECORD_TYPES",
]

#: Layers pinched: the classifier's classes and a training episode's label.
LABELS = (0, 1, 2, 3)

#: A trial's outcome (the paper's Tables II/III columns).
OUTCOMES = ("success", "prediction_failure", "grasp_failure")

#: The failure types each outcome allows. A failure always says which kind it
#: was (the paper counts them apart); a success has none.
FAILURE_TYPES: dict[str, tuple[str | None, ...]] = {
    "success": (None,),
    "prediction_failure": ("premature", "exhausted"),
    "grasp_failure": ("wrong_layers", "slipped"),
}

#: The one outcome keymap: one letter per thing a person at the robot sees, recorded as
#: (outcome, failure type); the same in the station's screens and on the headless prompt.
#: It is the same for every method because the method is sealed when the outcome is
#: recorded: after the final lift the operator sees only that the wrong number of layers
#: came up (``w``), and whose fault that was depends on the method (``paper_outcome``).
OUTCOME_KEYS: dict[str, tuple[str, str | None]] = {
    "s": ("success", None),
    "w": ("grasp_failure", "wrong_layers"),
    "l": ("grasp_failure", "slipped"),
    "e": ("prediction_failure", "exhausted"),
}

#: The keys that fit how a trial ended: after the final lift, or with the attempts used up.
KEYS_AFTER_LIFT = ("s", "w", "l")
KEYS_AFTER_STOP = ("e", "w")

#: What each key says at the robot, after a lift / with the attempts used up.
KEY_WORDS: dict[bool, dict[str, str]] = {
    True: {"s": "k layers held", "w": "the wrong number of layers held", "l": "slipped while lifting"},
    False: {"e": "k was grasped at some attempt, never recognized", "w": "k never grasped"},
}

#: The operator's words for each (outcome, failure type).
OUTCOME_WORDS: dict[tuple[str, str | None], str] = {
    ("success", None): "success",
    ("prediction_failure", "premature"): "prediction failure: premature (said k, wasn't)",
    ("prediction_failure", "exhausted"): "prediction failure: exhausted (k missed, attempts used up)",
    ("grasp_failure", "wrong_layers"): "grasp failure: wrong layers",
    ("grasp_failure", "slipped"): "grasp failure: slipped while lifting",
}


def outcome_keys(lifted: bool) -> tuple[str, ...]:
    """The keys that fit a trial that ended with the final lift (or not)."""
    return KEYS_AFTER_LIFT if lifted else KEYS_AFTER_STOP


def paper_outcome(outcome, failure_type, method, lifted: bool) -> tuple:
    """The paper's (outcome, failure type) of what was recorded, once the method is known.

    The wrong number of layers after the final lift is a grasp failure (wrong layers) for
    Fixed-Open-Loop, which lifts whatever its classifier says, and a prediction failure
    (premature) for every other method, which lifted because its classifier said k. While
    the method is sealed (``None``) the record stands as it was written.
    """
    if lifted and method is not None and failure_type in ("premature", "wrong_layers"):
        return (("grasp_failure", "wrong_layers") if method in FIXED
                else ("prediction_failure", "premature"))
    return outcome, failure_type


def check_outcome(outcome, failure_type) -> str | None:
    """Why ``(outcome, failure_type)`` is not in the taxonomy, or ``None`` when it is."""
    if not isinstance(outcome, str) or outcome not in FAILURE_TYPES:
        return f"outcome {outcome!r} is not one of {', '.join(OUTCOMES)}"
    allowed = FAILURE_TYPES[outcome]
    if failure_type not in allowed or (failure_type is not None and not isinstance(failure_type, str)):
        names = ", ".join(str(x) for x in allowed)
        return f"failure_type {failure_type!r} does not go with {outcome!r} (allowed: {names})"
    return None


FIXED_OPEN_LOOP = "Fixed-Open-Loop"
RANDOM_IMAGE = "Random-Image"
RANDOM_TACTILE = "Random-Tactile"
FEEDBACK_IMAGE = "Feedback-Image"
FEEDBACK_TACTILE = "Feedback-Tactile"

#: The five methods in the paper's column order (Table II).
METHODS = (FIXED_OPEN_LOOP, RANDOM_IMAGE, RANDOM_TACTILE, FEEDBACK_IMAGE, FEEDBACK_TACTILE)

#: Methods whose classifier reads the tactile skin / the camera.
TACTILE = frozenset({RANDOM_TACTILE, FEEDBACK_TACTILE})
IMAGE = frozenset({RANDOM_IMAGE, FEEDBACK_IMAGE})
#: How the height is chosen: stepped by the classifier's verdict, drawn at
#: random until the classifier says k, or one hand-tuned grasp (no classifier).
FEEDBACK = frozenset({FEEDBACK_IMAGE, FEEDBACK_TACTILE})
RANDOM = frozenset({RANDOM_IMAGE, RANDOM_TACTILE})
FIXED = frozenset({FIXED_OPEN_LOOP})

#: The methods that need no camera, in paper order: the station's default experiment.
TACTILE_METHODS = tuple(m for m in METHODS if m not in IMAGE)

#: Which classifier decides an attempt: the skin's (its readings) or the camera's (its frames).
SENSORS = ("tactile", "image")
#: The classifier each method's window decision comes from (None: Fixed-Open-Loop, no feedback).
SENSOR_OF: dict[str, str | None] = {FIXED_OPEN_LOOP: None, RANDOM_IMAGE: "image", RANDOM_TACTILE: "tactile",
                                    FEEDBACK_IMAGE: "image", FEEDBACK_TACTILE: "tactile"}

#: What an attempt ended with (``attempt.action``): the final lift, a step
#: deeper or shallower, a new random height, or attempts exhausted.
ACTIONS = ("lift", "deeper", "shallower", "redraw", "stop")

#: What an attempt's plain ``next`` says while the method is sealed: the same words for
#: every method (try again, the final lift, attempts exhausted).
NEXT_STEPS = ("again", "lift", "stop")

#: How an experiment ended (``experiment_end.reason``): every trial run, or given up.
EXPERIMENT_ENDS = ("finished", "abandoned")

#: Every record type of the session log (``docs/logs.md`` has one table each).
RECORD_TYPES = frozenset(
    {
        "session",
        "episode",
        "episode_interrupted",  # a training episode cut short (E-STOP, a signal): not an episode
        "label",
        "discard",
        "restore",
        "experiment",
        "trial_start",
        "attempt",
        "outcome",
        "outcome_correction",
        "trial_interrupted",
        "trial_aborted",
        "experiment_end",  # the experiment is over: its sealed allocation revealed
        "log_repair",  # written by SessionLog.open when it cut off a torn tail
    }
)
