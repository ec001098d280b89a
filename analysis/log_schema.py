"""What each record type of the session log holds: one schema per type.

The writer (``analysis.logs.SessionLog.append``, and ``MemoryLog``) checks a
record against its type's schema before it writes anything; the reader checks
every record it decodes and reports one that does not fit as a problem (and
skips it). So whatever reaches the reducer (``analysis.session_state``) has
the fields it relies on with the types it expects.

A schema names the fields a type may have: each with a check and whether it
is required. Fields not named are allowed (newer writers may add some; readers
ignore what they do not know), but every value must be loggable (numbers,
strings, bools, null, lists, string-keyed dicts, numeric arrays) and nested at
most ``MAX_DEPTH`` deep. To add a field (e.g. a sealed allocation's
``commitment`` in ``trial_start``), add one line to its type's table here and a
row to its table in ``docs/logs.md``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from analysis.vocabulary import (ACTIONS, EXPERIMENT_ENDS, LABELS, METHODS, NEXT_STEPS, OUTCOMES, SENSORS,
                                 RECORD_TYPES, check_outcome)

__all__ = ["RecordError", "Field", "SCHEMAS", "MAX_DEPTH", "check_record", "record_problem"]

#: Dicts and lists nested deeper than this are refused (a record is a flat-ish table).
MAX_DEPTH = 32

SESSION_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


class RecordError(ValueError):
    """A record does not fit its type's schema (the message names the field)."""


# ----------------------------------------------------------------- value checks
# Each returns None when the value fits, else what it should be (for the message).


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_number(v) -> bool:
    return _is_int(v) or isinstance(v, (float, np.floating))


def integer(low: int | None = None, high: int | None = None) -> Callable[[Any], str | None]:
    what = "an int" + (f" ≥ {low}" if low is not None and high is None else "") + (
        f" in {low}..{high}" if low is not None and high is not None else "")

    def check(v):
        if not _is_int(v) or (low is not None and v < low) or (high is not None and v > high):
            return what
        return None
    return check


def number(finite: bool = True) -> Callable[[Any], str | None]:
    def check(v):
        if not _is_number(v) or (finite and not math.isfinite(float(v))):
            return "a finite number" if finite else "a number"
        return None
    return check


def text(v) -> str | None:
    return None if isinstance(v, str) else "a string"


def flag(v) -> str | None:
    return None if isinstance(v, (bool, np.bool_)) else "true or false"


def mapping(v) -> str | None:
    return None if isinstance(v, dict) else "a dict"


def nullable(check: Callable[[Any], str | None]) -> Callable[[Any], str | None]:
    def inner(v):
        if v is None:
            return None
        bad = check(v)
        return None if bad is None else f"{bad} or null"
    return inner


def one_of(choices) -> Callable[[Any], str | None]:
    names = ", ".join(map(str, choices))

    def check(v):
        ok = isinstance(v, str) and v in choices
        return None if ok else f"one of {names}"
    return check


def label(v) -> str | None:
    return None if _is_int(v) and v in LABELS else f"a label {LABELS[0]}–{LABELS[-1]}"


def ref(v) -> str | None:
    """A trial or experiment id: a string or an int."""
    return None if isinstance(v, str) or _is_int(v) else "a string or an int"


def session_id(v) -> str | None:
    if isinstance(v, str) and SESSION_ID.match(v):
        return None
    return "a session id (letters, digits, '_', '-', '.'; a folder name)"


def list_of(check: Callable[[Any], str | None], what: str) -> Callable[[Any], str | None]:
    def inner(v):
        if isinstance(v, np.ndarray):
            if v.ndim != 1:
                return f"a list of {what}"
            v = v.tolist()
        if not isinstance(v, (list, tuple)) or any(check(x) is not None for x in v):
            return f"a list of {what}"
        return None
    return inner


def readings(v) -> str | None:
    """A dict of numeric arrays sharing their first dimension; ``b`` is (n, 15)."""
    what = "a dict of arrays (b: n x 15, temp: n x 5, t_mono / t_wall: n)"
    if not isinstance(v, dict):
        return what
    lengths = set()
    for key, arr in v.items():
        if not isinstance(arr, np.ndarray) or arr.ndim == 0 or arr.dtype.kind not in "biuf":
            return what
        lengths.add(arr.shape[0])
    b = v.get("b")
    if b is not None and (b.ndim != 2 or b.shape[1] != 15):
        return what
    return what if len(lengths) > 1 else None


def frames_ref(v) -> str | None:
    """A reference to camera frames beside the log (``analysis.frames``)."""
    what = ("a frames reference {file: 'frames/<name>.npz', n: int >= 1, shape: [h, w, 3], sha256: hex, "
            "crop (optional): {side, of: [h, w], origin: [u, v]}}")
    if not isinstance(v, dict) or not isinstance(v.get("file"), str) or not v["file"].startswith("frames/"):
        return what
    shape = v.get("shape")
    if (not _is_int(v.get("n")) or v["n"] < 1 or not isinstance(shape, list) or len(shape) != 3
            or not all(_is_int(d) and d > 0 for d in shape) or not isinstance(v.get("sha256"), str)):
        return what
    crop = v.get("crop")
    if crop is not None:    # where the stored crop sits in the camera's frame (origin: since session 6)
        def pair(p, least):
            return isinstance(p, list) and len(p) == 2 and all(_is_int(d) and d >= least for d in p)
        if (not isinstance(crop, dict) or not _is_int(crop.get("side")) or crop["side"] < 1
                or not pair(crop.get("of"), 1) or ("origin" in crop and not pair(crop["origin"], 0))):
            return what
    return None


# ----------------------------------------------------------------- the schemas


@dataclass(frozen=True)
class Field:
    check: Callable[[Any], str | None]
    required: bool = False


def req(check) -> Field:
    return Field(check, True)


def opt(check) -> Field:
    return Field(check, False)


#: Every record: its type, the id the writer gave it, when it was appended,
#: and (optionally) the other session its reference points into.
COMMON = {
    "type": req(one_of(sorted(RECORD_TYPES))),
    "id": req(integer(0)),
    "t_wall": req(number()),
    "session": opt(session_id),
}

_EPISODE_REF = {"episode": req(integer(0)), "undo_of": opt(integer(0))}
_TRIAL_REF = {"trial": req(ref)}
_JUDGED = {  # an outcome and its corrections
    **_TRIAL_REF,
    "outcome": req(one_of(OUTCOMES)),
    "failure_type": opt(nullable(text)),  # which ones go with the outcome: check_outcome
    "note": opt(nullable(text)),
}

SCHEMAS: dict[str, dict[str, Field]] = {
    "session": {
        "session_id": req(session_id),
        "cloth": opt(text),
        "operator": opt(text),
        "config": opt(mapping),
        "software_version": opt(text),
        "created": opt(text),
        "format_version": opt(integer(1)),
        "source": opt(text),
    },
    "episode": {
        "cloth": opt(nullable(text)),
        "intended_layers": opt(nullable(label)),
        "height_m": opt(nullable(number())),
        "label": opt(nullable(label)),
        "readings": opt(readings),
        "baseline": opt(readings),
        "t_close": opt(nullable(number(finite=False))),
        "t_open": opt(nullable(number(finite=False))),
        "gaps": opt(integer(0)),
        "sim_truth": opt(nullable(mapping)),
        "frames": opt(frames_ref),
        "source": opt(text),
    },
    "episode_interrupted": {
        "cloth": opt(nullable(text)),
        "intended_layers": opt(nullable(label)),
        "height_m": opt(nullable(number())),
        "reason": opt(nullable(text)),
    },
    "label": {**_EPISODE_REF, "label": req(nullable(label)), "by": opt(text), "reason": opt(nullable(text))},
    "discard": {**_EPISODE_REF, "reason": opt(nullable(text))},
    "restore": {**_EPISODE_REF, "reason": opt(nullable(text))},
    "experiment": {
        "experiment": req(ref),
        "target_k": req(integer(1, 3)),
        "cloth": req(text),
        "methods": req(list_of(one_of(METHODS), "method names")),
        "trials_per_method": req(integer(1)),
        "seed": req(integer()),
        "heights": opt(nullable(mapping)),
        "allocation": opt(mapping),   # {scheme, commitment}: the sealed allocation's key, committed
    },
    "trial_start": {
        "trial": opt(ref),  # absent: the record's own id is the trial's
        "experiment": opt(ref),
        "index": opt(integer(0)),
        "target_k": opt(integer(1, 3)),
        "cloth": opt(text),
        "method": opt(one_of(METHODS)),
        "block": opt(integer(0)),
        "seed": opt(integer()),
        "policy_seed": opt(integer()),
        "commitment": opt(text),      # sha256(trial | method | secret); no method while sealed
    },
    "attempt": {
        **_TRIAL_REF,
        "n": req(integer(1)),
        "height_m": opt(nullable(number())),
        "predictions": opt(list_of(label, "labels")),
        "counts": opt(list_of(integer(0), "counts")),
        "decision": opt(nullable(label)),
        "action": opt(one_of(ACTIONS)),
        "n_readings": opt(integer(0)),
        "gaps": opt(integer(0)),
        "sim_truth": opt(nullable(mapping)),
        "sim_truth_after_lift": opt(nullable(mapping)),
        "final_lift_interrupted": opt(text),
        "classifier": opt(nullable(one_of(SENSORS))),   # which classifier's decision steered it
        "n_frames": opt(integer(0)),   # camera frames the image classifier decided on
        "frames": opt(frames_ref),     # the window's camera frames beside the log
        "next": opt(one_of(NEXT_STEPS)),
        "sealed": opt(text),          # the method-telling fields, encrypted until the reveal
    },
    "outcome": {
        **_JUDGED,
        "attempts": opt(integer(0)),
        "method": opt(one_of(METHODS)),
        "judged_by": opt(text),
    },
    "outcome_correction": {**_JUDGED, "reason": opt(nullable(text))},
    "experiment_end": {
        "experiment": req(ref),
        "reason": req(one_of(EXPERIMENT_ENDS)),
        "key": opt(text),             # the allocation key (hex), revealed
        "trials": opt(list_of(mapping, "revealed trials (trial, method, secret, block, makeup_of)")),
        "note": opt(nullable(text)),
    },
    "trial_interrupted": {**_TRIAL_REF, "reason": opt(nullable(text))},
    "trial_aborted": {**_TRIAL_REF, "reason": opt(nullable(text))},
    "log_repair": {
        "file": opt(text),
        "offset": opt(integer(0)),
        "n_bytes": opt(integer(0)),
        "saved_to": opt(nullable(text)),
        "reason": opt(text),
        "records": opt(integer(0)),
    },
}


def _shown(v) -> str:
    s = repr(v) if not isinstance(v, np.ndarray) else f"an array of shape {v.shape}"
    return s if len(s) <= 40 else s[:37] + "..."


def _too_deep(record: dict) -> bool:
    """Nested deeper than MAX_DEPTH (an explicit stack: the reader must not recurse on input)."""
    stack = [(record, 1)]
    while stack:
        value, depth = stack.pop()
        if depth > MAX_DEPTH:
            return True
        children = value.values() if isinstance(value, dict) else value
        stack.extend((c, depth + 1) for c in children if isinstance(c, (dict, list, tuple)))
    return False


def record_problem(record) -> str | None:
    """What is wrong with ``record`` (one line naming the field), or ``None`` when it fits."""
    if not isinstance(record, dict):
        return f"a record is a dict, got {type(record).__name__}"
    rtype = record.get("type")
    if not isinstance(rtype, str) or rtype not in SCHEMAS:
        return f"unknown record type {_shown(rtype)}; known: {', '.join(sorted(SCHEMAS))}"
    if any(isinstance(v, (dict, list, tuple)) for v in record.values()) and _too_deep(record):
        return f"{rtype} record: nested deeper than {MAX_DEPTH} levels"
    for table in (COMMON, SCHEMAS[rtype]):
        for name, spec in table.items():
            if name not in record:
                if spec.required:
                    return f"{rtype} record needs {name!r}"
                continue
            bad = spec.check(record[name])
            if bad is not None:
                return f"{rtype} record: {name} {_shown(record[name])} is not {bad}"
    if rtype in ("outcome", "outcome_correction"):
        bad = check_outcome(record["outcome"], record.get("failure_type"))
        if bad:
            return f"{rtype} record: {bad}"
    return None


def check_record(record) -> None:
    """Raise ``RecordError`` (a ValueError) naming the field when ``record`` does not fit its schema."""
    bad = record_problem(record)
    if bad is not None:
        raise RecordError(bad)
