"""The sealed allocation of a blinded experiment: which method each trial runs, kept from
everyone (screen, verbs, the log's reader) until the experiment ends, and checkable after.

How it works (``docs/logs.md``, "Sealed allocation"; why: ``docs/station.md``, "Blinding"):

- Each experiment has a random 32-byte **key**. Its ``experiment`` record holds only the
  key's commitment (``sha256`` of the key); the key itself stays with the station
  (``KeyStore``: a file outside the logs folder) until the experiment ends.
- The key fixes the **schedule** (``station.schedule.TrialSchedule``, seeded by the key) and
  each trial's **secret** (``HMAC(key, trial id)``). A ``trial_start`` holds the trial's
  **commitment** ``sha256(trial id | method | secret)`` and no method.
- An ``attempt`` record holds in plain text only what every method shows alike (its number,
  whether the trial goes on: ``next`` = again / lift / stop, the readings it classified); its
  height, decision, votes and the simulator's truth are **sealed**: encrypted with a stream
  from the trial's secret (HMAC-SHA256 in counter mode) and authenticated (HMAC tag).
- An attempt's camera frames (a file beside the log: a frame shows the gripper's height)
  are sealed the same way, as bytes (``seal_bytes``: a SHAKE-256 stream from the secret,
  a keyed BLAKE2b tag; fast enough for the ~20 MB of a decision window's frames).
- When the experiment ends (its last outcome, or the operator abandons it), the
  ``experiment_end`` record **reveals** the key and, per trial, its method and secret.
  Anyone can then check every commitment, unseal every attempt, and re-derive the schedule
  from the key (``verify``, ``singulate analysis verify``).

Only the standard library (hashlib, hmac, secrets): nothing to install on the robot PC.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import os
import secrets
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

__all__ = [
    "SCHEME",
    "SEALED_ATTEMPT_FIELDS",
    "new_key",
    "study_key",
    "key_commitment",
    "trial_secret",
    "trial_commitment",
    "seal",
    "unseal",
    "seal_attempt",
    "unseal_attempt",
    "seal_bytes",
    "unseal_bytes",
    "SealError",
    "KeyStore",
]

#: Written in every experiment record's ``allocation``: how its allocation is sealed.
SCHEME = "sha256-hmac-v1"

#: The attempt fields that would tell the method (heights, Fixed-Open-Loop lifting on any
#: decision, Random's redraws, which classifier decided and on how many readings or frames, the
#: camera's frames, which show the gripper's height): sealed until the reveal.
SEALED_ATTEMPT_FIELDS = ("height_m", "decision", "predictions", "counts", "action",
                         "sim_truth", "sim_truth_after_lift", "final_lift_interrupted", "frames",
                         "n_frames", "classifier")


class SealError(ValueError):
    """A sealed field does not open with the revealed secret (tampered, or the wrong secret)."""


def new_key() -> bytes:
    """A fresh experiment key (32 random bytes from the OS)."""
    return secrets.token_bytes(32)


def study_key(seed: int) -> bytes:
    """A simulation study's key, from its seed: a study is reproducible and has no operator
    to blind (the key is revealed at its end like any other)."""
    return hashlib.sha256(f"singulate-study-key|{int(seed)}".encode()).digest()


def key_commitment(key: bytes) -> str:
    return hashlib.sha256(b"singulate-allocation-key|" + key).hexdigest()


def trial_secret(key: bytes, trial_id: Any) -> str:
    """The trial's secret (hex): revealing it tells nothing of the key or of other trials."""
    return hmac.new(key, f"trial|{trial_id}".encode(), hashlib.sha256).hexdigest()


def trial_commitment(trial_id: Any, method: str, secret: str) -> str:
    return hashlib.sha256(f"singulate-trial|{trial_id}|{method}|{secret}".encode()).hexdigest()


def _stream(secret: str, label: str, n: int) -> bytes:
    key = bytes.fromhex(secret)
    out = bytearray()
    counter = 0
    while len(out) < n:
        out += hmac.new(key, f"{label}|{counter}".encode(), hashlib.sha256).digest()
        counter += 1
    return bytes(out[:n])


def _plain(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"cannot seal a {type(value).__name__}")


def seal(secret: str, label: str, fields: Mapping) -> str:
    """``fields`` as JSON, encrypted and authenticated with the secret; ``label`` names what it
    is (e.g. ``attempt|3``), so a sealed field cannot be moved to another record unnoticed."""
    data = json.dumps(dict(fields), sort_keys=True, default=_plain).encode()
    body = bytes(a ^ b for a, b in zip(data, _stream(secret, label, len(data))))
    tag = hmac.new(bytes.fromhex(secret), label.encode() + b"|" + body, hashlib.sha256).digest()[:16]
    return base64.b64encode(tag + body).decode("ascii")


def unseal(secret: str, label: str, sealed: str) -> dict:
    """The fields ``seal`` sealed; ``SealError`` when the secret or the label does not fit."""
    try:
        raw = base64.b64decode(sealed.encode("ascii"), validate=True)
        key = bytes.fromhex(secret)
    except (ValueError, UnicodeEncodeError, AttributeError) as exc:
        raise SealError(f"not a sealed field or not a secret: {exc}") from None
    tag, body = raw[:16], raw[16:]
    want = hmac.new(key, label.encode() + b"|" + body, hashlib.sha256).digest()[:16]
    if len(raw) < 16 or not hmac.compare_digest(tag, want):
        raise SealError("the sealed fields do not open with the revealed secret")
    data = bytes(a ^ b for a, b in zip(body, _stream(secret, label, len(body))))
    try:
        fields = json.loads(data)
    except ValueError as exc:
        raise SealError(f"the sealed fields are not readable: {exc}") from None
    if not isinstance(fields, dict):
        raise SealError("the sealed fields are not a table")
    return fields


def _bytes_key(secret: str, label: str) -> bytes:
    return hmac.new(bytes.fromhex(secret), f"bytes|{label}".encode(), hashlib.sha256).digest()


def seal_bytes(secret: str, label: str, data: bytes) -> bytes:
    """``data`` encrypted with a SHAKE-256 stream keyed by the secret and ``label``, with a
    16-byte keyed-BLAKE2b tag in front (the JSON ``seal`` is too slow for megabytes)."""
    key = _bytes_key(secret, label)
    stream = np.frombuffer(hashlib.shake_256(key + b"|stream").digest(len(data)), np.uint8)
    body = np.bitwise_xor(np.frombuffer(data, np.uint8), stream).tobytes()
    tag = hashlib.blake2b(body, key=key, digest_size=16, person=b"singulate-seal").digest()
    return tag + body


def unseal_bytes(secret: str, label: str, sealed: bytes) -> bytes:
    """The bytes ``seal_bytes`` sealed; ``SealError`` when the secret or label does not fit."""
    try:
        key = _bytes_key(secret, label)
    except (ValueError, TypeError) as exc:
        raise SealError(f"not a secret: {exc}") from None
    tag, body = sealed[:16], sealed[16:]
    want = hashlib.blake2b(body, key=key, digest_size=16, person=b"singulate-seal").digest()
    if len(sealed) < 16 or not hmac.compare_digest(tag, want):
        raise SealError("the sealed bytes do not open with this secret")
    stream = np.frombuffer(hashlib.shake_256(key + b"|stream").digest(len(body)), np.uint8)
    return np.bitwise_xor(np.frombuffer(body, np.uint8), stream).tobytes()


def seal_attempt(record: dict, secret: str) -> dict:
    """The attempt record as logged while its trial is sealed: the method-telling fields
    moved into ``sealed``; ``next`` says again / lift / stop, the same for every method."""
    action = record.get("action")
    public = {k: v for k, v in record.items() if k not in SEALED_ATTEMPT_FIELDS}
    public["next"] = "again" if action not in ("lift", "stop") else action
    hidden = {k: record[k] for k in SEALED_ATTEMPT_FIELDS if k in record}
    public["sealed"] = seal(secret, f"attempt|{record['trial']}|{record['n']}", hidden)
    return public


def unseal_attempt(record: dict, secret: str) -> dict:
    """The attempt with its sealed fields opened (``SealError`` if they do not open)."""
    if "sealed" not in record:
        return record
    hidden = unseal(secret, f"attempt|{record['trial']}|{record['n']}", record["sealed"])
    out = {k: v for k, v in record.items() if k != "sealed"}
    out.update(hidden)
    return out


class KeyStore:
    """Where the station keeps its experiments' keys until they are revealed: one small file
    per experiment, in a folder beside (never inside) the logs folder, readable by its owner
    only. It is the sealed envelope: opening it during the experiment unblinds it; losing it
    loses nothing recorded, but a resumed session cannot go on with that experiment.

    ``KeyStore(None)`` keeps keys in memory (studies, tests)."""

    def __init__(self, folder: str | Path | None):
        self.folder = None if folder is None else Path(folder)
        self._memory: dict[tuple[str, str], bytes] = {}

    @classmethod
    def beside(cls, logs_dir: str | Path) -> "KeyStore":
        """The station's store for a logs folder: ``<logs>/../sealed-allocations/<logs>/``
        (so copying the logs folder never copies its keys)."""
        logs = Path(logs_dir).resolve()
        return cls(logs.parent / "sealed-allocations" / logs.name)

    def _path(self, session_id: str, experiment: Any) -> Path:
        return self.folder / str(session_id) / f"{experiment}.key"

    def put(self, session_id: str, experiment: Any, key: bytes) -> None:
        self._memory[(str(session_id), str(experiment))] = key
        if self.folder is None:
            return
        path = self._path(session_id, experiment)
        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        tmp = path.with_suffix(".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(key.hex() + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)

    def get(self, session_id: str, experiment: Any) -> bytes | None:
        key = self._memory.get((str(session_id), str(experiment)))
        if key is not None or self.folder is None:
            return key
        try:
            key = bytes.fromhex(self._path(session_id, experiment).read_text().strip())
        except (OSError, ValueError):
            return None
        self._memory[(str(session_id), str(experiment))] = key
        return key


def reveal_entries(trials: Iterable[tuple[Any, str, int, Any]], key: bytes) -> list[dict]:
    """The ``experiment_end`` record's ``trials``: per (trial id, method, block, make-up of),
    its method, secret, block and the trial it makes up (None)."""
    return [{"trial": tid, "method": method, "secret": trial_secret(key, tid), "block": block,
             "makeup_of": makeup_of} for tid, method, block, makeup_of in trials]


# ----------------------------------------------------------------- replay and verify


def replay(experiment, key: bytes, cut_short=()):
    """The experiment's allocation re-run from its key over its trials in start order (a trial
    cut short made up, as the station did): ``(Allocation, {trial id: Slot})``.

    ``experiment`` is an ``analysis.session_state.Experiment``; ``cut_short`` names trials
    to take as interrupted although the log does not say so yet (a resume about to mark
    them). Used by ``verify_experiment`` and by the station's resume."""
    from analysis.schedule import Allocation, TrialSchedule

    alloc = Allocation(TrialSchedule(experiment.methods, experiment.trials_per_method, key), key)
    slots = {}
    for t in experiment.trials:
        if alloc.finished:
            break
        slot = alloc.take()
        slots[t.trial] = slot
        if t.status in ("aborted", "interrupted") or t.trial in cut_short:
            alloc.make_up(slot.index, t.trial)
    return alloc, slots


def verify_experiment(experiment) -> tuple[str, list[str]]:
    """Check one experiment's sealed allocation: ``(verdict, problems)``.

    verdict: ``"verified"`` (every commitment holds and the methods are the key's schedule),
    ``"sealed"`` (not revealed yet: nothing to check), ``"unsealed"`` (a log written before
    sealing) or ``"FAILED"`` (``problems`` say what, one line each)."""
    alloc = experiment.record.get("allocation")
    if not alloc:
        return "unsealed", []
    if experiment.ended is None:
        return "sealed", []
    problems: list[str] = []
    end = experiment.ended
    try:
        key = bytes.fromhex(str(end.get("key")))
    except ValueError:
        return "FAILED", ["the experiment's end reveals no readable key"]
    if key_commitment(key) != alloc.get("commitment"):
        return "FAILED", ["the revealed key is not the one committed in the experiment record"]
    _, slots = replay(experiment, key)
    for t in experiment.trials:
        name = f"trial {t.trial}"
        entry = t.revealed
        if entry is None:
            problems.append(f"{name}: not revealed at the experiment's end")
            continue
        secret = trial_secret(key, t.trial)
        if entry.get("secret") != secret:
            problems.append(f"{name}: its revealed secret is not the key's")
        if trial_commitment(t.trial, str(entry.get("method")), secret) != t.start.get("commitment"):
            problems.append(f"{name}: the revealed method {entry.get('method')} is not the one "
                            "committed when the trial began")
        slot = slots.get(t.trial)
        if slot is None:
            problems.append(f"{name}: more trials than the schedule has")
        elif (slot.method, slot.makeup_of) != (entry.get("method"), entry.get("makeup_of")):
            problems.append(f"{name}: the schedule from the key gives {slot.method}"
                            + (f" (make-up of {slot.makeup_of})" if slot.makeup_of else "")
                            + f", the reveal says {entry.get('method')}")
        if any("sealed" in a for a in t.attempts):
            problems.append(f"{name}: an attempt does not unseal with the revealed secret")
    return ("FAILED" if problems else "verified"), problems
