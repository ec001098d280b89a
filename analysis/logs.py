"""The session log: an append-only, crash-safe record file per session.

One folder per session under ``logs/`` (``logs/<session_id>/session.jsonl``).
Every record is one line::

    {"crc":"1a2b3c4d","rec":{...the record as JSON...}}\\n

where ``crc`` is the CRC-32 (8 lowercase hex digits) of the exact bytes of the
``rec`` value. Numpy arrays anywhere in a record are stored as
``{"__ndarray__": {"dtype": "<f4", "shape": [n, 15], "data": base64}}``
(raw little-endian bytes, C order), so the reader gives back the same dtype,
shape and bits. Each line is valid JSON, so ``jq .rec`` reads a log. The full
format, every record type and field is documented in ``docs/logs.md``.

Writer: :class:`SessionLog` (``create`` / ``open`` / ``append``).
Reader: :func:`read_session`, :func:`read_logs` -> :class:`LogSet`, which
resolves corrections (relabel, discard/restore, corrected outcomes).
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import re
import threading
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np

from analysis.vocabulary import LABELS, RECORD_TYPES, check_outcome

__all__ = [
    "LOG_FILE",
    "LogError",
    "Problem",
    "SessionLog",
    "open_session",
    "Session",
    "Episode",
    "Trial",
    "LogSet",
    "read_session",
    "read_logs",
    "encode_record",
    "decode_line",
    "make_session_id",
]

LOG_FILE = "session.jsonl"
FORMAT_VERSION = 1
ARRAY_KEY = "__ndarray__"


_SESSION_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_PREFIX = re.compile(rb'^\{"crc":"([0-9a-f]{8})","rec":')
_PREFIX_LEN = len(b'{"crc":"00000000","rec":')
_SUFFIX = b"}"


class LogError(Exception):
    """A session log cannot be created, opened or appended to."""


@dataclass(frozen=True)
class Problem:
    """Something wrong found in a log or an imported file.

    Attributes
    ----------
    file : str
        The file the problem is in.
    offset_or_line : int or None
        Byte offset of the record (for logs) or 1-based line number (for CSVs).
    message : str
        What is wrong.
    kind : str
        ``"offset"`` or ``"line"``: how to read ``offset_or_line``.
    """

    file: str
    offset_or_line: int | None
    message: str
    kind: str = "offset"

    def __str__(self) -> str:
        if self.offset_or_line is None:
            return f"{self.file}: {self.message}"
        if self.kind == "line":
            return f"{self.file}:{self.offset_or_line}: {self.message}"
        return f"{self.file} (byte {self.offset_or_line}): {self.message}"

    def to_dict(self) -> dict:
        return {
            "file": self.file,
            "offset_or_line": self.offset_or_line,
            "kind": self.kind,
            "message": self.message,
        }


# ----------------------------------------------------------------- encoding


def _encode_value(value: Any, where: str) -> Any:
    """Turn a record value into JSON-able data; arrays become tagged base64 objects."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biufc":
            raise TypeError(f"{where}: arrays of dtype {value.dtype} cannot be logged (numbers and bools only)")
        little = value.astype(value.dtype.newbyteorder("<"), copy=False)
        data = np.ascontiguousarray(little).tobytes()
        return {
            ARRAY_KEY: {
                "dtype": little.dtype.str,
                "shape": list(value.shape),
                "data": base64.b64encode(data).decode("ascii"),
            }
        }
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"{where}: dict keys must be strings, got {k!r}")
            if k == ARRAY_KEY:
                raise TypeError(f"{where}: the key {ARRAY_KEY!r} is reserved for arrays")
            out[k] = _encode_value(v, f"{where}.{k}")
        return out
    if isinstance(value, (list, tuple)):
        return [_encode_value(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise TypeError(f"{where}: cannot log a value of type {type(value).__name__}")


def _decode_array(obj: dict) -> Any:
    spec = obj.get(ARRAY_KEY) if len(obj) == 1 else None
    if spec is None:
        return obj
    dtype = np.dtype(spec["dtype"])
    shape = tuple(spec["shape"])
    raw = base64.b64decode(spec["data"], validate=True)
    arr = np.frombuffer(raw, dtype=dtype)
    if arr.size != int(np.prod(shape, dtype=np.int64)):
        raise ValueError(f"array of shape {shape} has {arr.size} values")
    # Native byte order and writable, so users get an ordinary array back.
    return arr.reshape(shape).astype(dtype.newbyteorder("="), copy=True)


def encode_record(record: dict) -> bytes:
    """Encode one record (already holding ``type``, ``id``, ``t_wall``) as one log line."""
    payload = json.dumps(_encode_value(record, "record"), separators=(",", ":")).encode("utf-8")
    crc = zlib.crc32(payload) & 0xFFFFFFFF
    return b'{"crc":"%08x","rec":' % crc + payload + b"}\n"


def decode_line(line: bytes) -> dict:
    """Decode one log line (with or without its newline).

    Raises
    ------
    ValueError
        If the line is malformed, fails its checksum, or its record is not a dict
        with a ``type``.
    """
    line = line.rstrip(b"\n")
    m = _PREFIX.match(line)
    if m is None or not line.endswith(_SUFFIX):
        raise ValueError("not a log record line (expected {\"crc\":...,\"rec\":...})")
    payload = line[_PREFIX_LEN:-1]
    if zlib.crc32(payload) & 0xFFFFFFFF != int(m.group(1), 16):
        raise ValueError("checksum mismatch (corrupt record)")
    try:
        rec = json.loads(payload, object_hook=_decode_array)
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"undecodable record: {exc}") from None
    if not isinstance(rec, dict) or not isinstance(rec.get("type"), str):
        raise ValueError("record is not an object with a 'type'")
    return rec


def _scan(data: bytes, file: str) -> tuple[list[dict], list[int], list[Problem], int]:
    """Split file bytes into good records (with offsets) and problems.

    Returns records, offsets, problems and the end offset of the last complete line.
    """
    records: list[dict] = []
    offsets: list[int] = []
    problems: list[Problem] = []
    pos = 0
    n = len(data)
    while pos < n:
        nl = data.find(b"\n", pos)
        end = n if nl < 0 else nl + 1
        line = data[pos:end]
        try:
            rec = decode_line(line)
        except ValueError as exc:
            if nl < 0:
                msg = f"truncated or corrupt tail ({n - pos} bytes, no newline): {exc}"
            else:
                msg = f"corrupt record ({end - pos} bytes): {exc}"
            problems.append(Problem(file, pos, msg))
        else:
            records.append(rec)
            offsets.append(pos)
        pos = end
    return records, offsets, problems, (data.rfind(b"\n") + 1)


# ------------------------------------------------------------------ writing


def _slug(text: str) -> str:
    s = re.sub(r"[^a-z0-9_-]+", "_", str(text).strip().lower()).strip("_")
    return s or "unknown"


def make_session_id(cloth: str, when: float | None = None) -> str:
    """A sortable session id like ``2026-12-14T05-12-03_gray_towel`` (UTC)."""
    stamp = time.strftime("%Y-%m-%dT%H-%M-%S", time.gmtime(time.time() if when is None else when))
    return f"{stamp}_{_slug(cloth)}"


def _software_version() -> str:
    try:
        from importlib.metadata import version

        return version("singulate")
    except Exception:  # not installed: still log something honest
        return "unknown"


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class SessionLog:
    """Append-only writer of one session's log.

    Use :meth:`create` for a new session or :meth:`open` to resume one.
    :meth:`append` is thread-safe and each record is on disk (flush + fsync)
    when it returns. Only one process may hold a session open (an advisory
    ``flock`` guards it).

    Attributes
    ----------
    path : Path
        The session folder.
    session_id : str
    records : list of dict
        Every record read or appended so far, in file order (appended records
        are kept as given, plus ``id`` and ``t_wall``).
    problems : list of Problem
        What was found (and repaired) when the session was opened.
    """

    def __init__(self, path: Path, fd: int, records: list[dict], problems: list[Problem], next_id: int):
        self.path = Path(path)
        self.file = self.path / LOG_FILE
        self._fd = fd
        self._lock = threading.Lock()
        self.records = records
        self.problems = problems
        self._next_id = next_id
        self.session_id = self.path.name
        for rec in records:
            if rec.get("type") == "session" and rec.get("session_id"):
                self.session_id = rec["session_id"]
                break

    # -- construction

    @classmethod
    def create(
        cls,
        logs_dir: str | os.PathLike,
        *,
        cloth: str,
        operator: str,
        config: dict | None = None,
        software_version: str | None = None,
        session_id: str | None = None,
        **extra: Any,
    ) -> "SessionLog":
        """Create a new session folder and write its ``session`` record.

        Parameters
        ----------
        logs_dir : path
            The folder holding all sessions (created if missing).
        cloth, operator : str
        config : dict, optional
            The configuration in force (logged verbatim).
        software_version : str, optional
            Defaults to the installed ``singulate`` version.
        session_id : str, optional
            Defaults to :func:`make_session_id`; a ``_2``, ``_3``... suffix is
            added if that folder already exists.
        **extra
            More fields for the session record (e.g. ``source`` for imports).
        """
        logs_dir = Path(logs_dir)
        base = session_id or make_session_id(cloth)
        if not _SESSION_ID.match(base):
            raise ValueError(f"session id {base!r}: use letters, digits, '_', '-', '.' (a folder name, no path)")
        fields = {
            "type": "session",
            "session_id": base,
            "cloth": cloth,
            "operator": operator,
            "config": config or {},
            "software_version": software_version or _software_version(),
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "format_version": FORMAT_VERSION,
            **extra,
        }
        encode_record({**fields, "id": 0, "t_wall": 0.0})  # a bad config fails here, before any folder exists
        logs_dir.mkdir(parents=True, exist_ok=True)
        candidate, n = base, 1
        while True:
            try:
                os.mkdir(logs_dir / candidate)  # atomic: two creators never share a folder
                break
            except FileExistsError:
                n += 1
                candidate = f"{base}_{n}"
        path = logs_dir / candidate
        fd = os.open(path / LOG_FILE, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        cls._lock_fd(fd, path)
        _fsync_dir(path)
        _fsync_dir(logs_dir)
        log = cls(path, fd, [], [], 0)
        log.session_id = candidate
        log.append({**fields, "session_id": candidate})
        return log

    @classmethod
    def open(cls, session_dir: str | os.PathLike) -> "SessionLog":
        """Reopen a session for appending (e.g. after a crash).

        A torn last line (no newline: the record being written when the
        process died) is saved to ``session.jsonl.torn-<offset>``, cut off, and
        a ``log_repair`` record is appended saying so; the problem is also in
        :attr:`problems`. Complete but corrupt lines in the middle are left in
        place (the reader reports them). No good record is ever removed.
        """
        path = Path(session_dir)
        file = path / LOG_FILE
        if not file.is_file():
            raise LogError(f"{file}: no session log here")
        fd = os.open(file, os.O_RDWR | os.O_APPEND)
        try:
            cls._lock_fd(fd, path)
            data = _read_all(fd)
            records, _offsets, problems, last_nl = _scan(data, str(file))
            repair = None
            if last_nl < len(data):
                tail = data[last_nl:]
                try:
                    decode_line(tail)
                except ValueError:
                    repair = cls._cut_tail(fd, file, tail, last_nl)
                else:
                    # A complete record missing only its newline: finish the line.
                    os.write(fd, b"\n")
                    os.fsync(fd)
        except BaseException:
            os.close(fd)
            raise
        ids = [r["id"] for r in records if isinstance(r.get("id"), int)]
        next_id = (max(ids) + 1 if ids else 0) + sum(1 for p in problems)
        log = cls(path, fd, records, problems, next_id)
        if repair is not None:
            log.append(repair)
        return log

    @staticmethod
    def _lock_fd(fd: int, path: Path) -> None:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise LogError(f"{path}: session is open for writing in another process") from None

    @staticmethod
    def _cut_tail(fd: int, file: Path, tail: bytes, offset: int) -> dict:
        saved = file.with_name(f"{file.name}.torn-{offset}")
        with open(saved, "wb") as fh:  # keep the bytes: someone may want to look at them
            fh.write(tail)
            fh.flush()
            os.fsync(fh.fileno())
        _fsync_dir(file.parent)
        os.ftruncate(fd, offset)
        os.fsync(fd)
        return {
            "type": "log_repair",
            "file": LOG_FILE,
            "offset": offset,
            "n_bytes": len(tail),
            "saved_to": saved.name,
            "reason": "torn tail (incomplete last record) cut off on reopen",
        }

    # -- writing

    def append(self, record: dict) -> int:
        """Append one record durably; returns its id.

        Parameters
        ----------
        record : dict
            Must have a known ``type``. Numpy arrays may appear anywhere (nested
            dicts and lists too). ``id`` is assigned here; ``t_wall`` defaults
            to now.

        Raises
        ------
        ValueError
            Unknown ``type`` or a caller-supplied ``id``.
        TypeError
            A value that cannot be logged (names its place in the record).
        LogError
            The log is closed.
        """
        if not isinstance(record, dict):
            raise TypeError(f"record must be a dict, got {type(record).__name__}")
        rtype = record.get("type")
        if rtype not in RECORD_TYPES:
            raise ValueError(f"unknown record type {rtype!r}; known: {', '.join(sorted(RECORD_TYPES))}")
        if "id" in record:
            raise ValueError("record ids are assigned by the log; do not pass 'id'")
        _validate(record)
        with self._lock:
            if self._fd < 0:
                raise LogError(f"{self.file}: log is closed")
            rec = {"type": rtype, "id": self._next_id, "t_wall": record.get("t_wall", time.time())}
            rec.update((k, v) for k, v in record.items() if k not in ("type", "t_wall"))
            line = encode_record(rec)  # raises before anything is written
            start = os.fstat(self._fd).st_size
            try:
                _write_all(self._fd, line)
                os.fsync(self._fd)
            except BaseException:
                # e.g. disk full mid-line, or Ctrl-C: take the partial line back so the
                # next record never lands glued onto it.
                self._take_back(start)
                raise
            self._next_id += 1
            self.records.append(rec)
            return rec["id"]

    def _take_back(self, size: int) -> None:
        try:
            if os.fstat(self._fd).st_size > size:
                os.ftruncate(self._fd, size)
                os.fsync(self._fd)
        except OSError:
            pass  # the reader will report the torn line; open() repairs it

    def close(self) -> None:
        """Close the log (further appends raise LogError)."""
        with self._lock:
            if self._fd >= 0:
                os.close(self._fd)
                self._fd = -1

    def __enter__(self) -> "SessionLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"SessionLog({str(self.path)!r}, records={len(self.records)})"


# The field each correction or trial event refers by.
_REFERS_TO = {
    "label": "episode", "discard": "episode", "restore": "episode",
    "attempt": "trial", "outcome": "trial", "outcome_correction": "trial",
    "trial_interrupted": "trial", "trial_aborted": "trial",
}


def _validate(record: dict) -> None:
    """Refuse records the reader would have to ignore (so the writer's bug shows where it happens)."""
    rtype = record["type"]
    ref = _REFERS_TO.get(rtype)
    if ref is not None and record.get(ref) is None:
        raise ValueError(f"{rtype} record needs {ref!r} (the id of the {ref} it is about)")
    if rtype in ("episode", "label") and "label" in record:
        label = record["label"]
        if label is not None and (isinstance(label, bool) or label not in LABELS):
            raise ValueError(f"{rtype} record: label {label!r} is not one of {LABELS} or None")
    if rtype in ("outcome", "outcome_correction"):
        msg = _check_outcome(record)
        if msg:
            raise ValueError(f"{rtype} record: {msg}")


def open_session(session_dir: str | os.PathLike) -> SessionLog:
    """Reopen a session for appending; same as :meth:`SessionLog.open`."""
    return SessionLog.open(session_dir)


def _read_all(fd: int) -> bytes:
    chunks = []
    pos = 0
    while True:
        chunk = os.pread(fd, 1 << 22, pos)
        if not chunk:
            return b"".join(chunks)
        chunks.append(chunk)
        pos += len(chunk)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


# ------------------------------------------------------------------ reading


@dataclass
class Session:
    """One session as read from disk.

    Attributes
    ----------
    session_id : str
    path : Path
    records : list of dict
        Good records of known types, in file order.
    offsets : list of int
        Byte offset of each record in ``session.jsonl`` (same order).
    problems : list of Problem
    """

    session_id: str
    path: Path
    records: list[dict] = field(default_factory=list)
    offsets: list[int] = field(default_factory=list)
    problems: list[Problem] = field(default_factory=list)

    @property
    def file(self) -> Path:
        return self.path / LOG_FILE

    @property
    def meta(self) -> dict:
        """The ``session`` record ({} if missing)."""
        for rec in self.records:
            if rec["type"] == "session":
                return rec
        return {}

    @property
    def cloth(self) -> str | None:
        return self.meta.get("cloth")


def read_session(session_dir: str | os.PathLike) -> Session:
    """Read one session folder; never raises on bad content (see ``problems``)."""
    path = Path(session_dir)
    file = path / LOG_FILE
    session = Session(session_id=path.name, path=path)
    try:
        data = file.read_bytes()
    except OSError as exc:
        session.problems.append(Problem(str(file), None, f"cannot read: {exc}"))
        return session
    records, offsets, problems, _ = _scan(data, str(file))
    session.problems.extend(problems)
    for rec, off in zip(records, offsets):
        if rec["type"] not in RECORD_TYPES:
            session.problems.append(Problem(str(file), off, f"unknown record type {rec['type']!r} (skipped)"))
            continue
        if rec["type"] == "log_repair":
            session.problems.append(
                Problem(
                    str(file),
                    rec.get("offset"),
                    f"{rec.get('n_bytes')} bytes of a torn record were cut off on reopen "
                    f"(saved in {rec.get('saved_to')})",
                )
            )
        session.records.append(rec)
        session.offsets.append(off)
    # A crash between cutting a torn tail and logging the repair leaves only the sidecar file.
    repaired = {r.get("saved_to") for r in session.records if r["type"] == "log_repair"}
    for side in sorted(path.glob(f"{LOG_FILE}.torn-*")):
        if side.name not in repaired:
            offset = side.name.rsplit("-", 1)[-1]
            session.problems.append(Problem(str(file), int(offset) if offset.isdigit() else None,
                                            f"a torn record was cut off here on reopen (saved in {side.name})"))
    meta = session.meta
    if not meta:
        session.problems.append(Problem(str(file), 0 if data else None, "no session record"))
    elif meta.get("session_id"):
        session.session_id = meta["session_id"]
    return session


@dataclass
class Episode:
    """A training episode with its corrections resolved.

    ``label`` is the effective label (last ``label`` record wins, else the
    episode's own); ``discarded`` says whether the last discard/restore was a
    discard.
    """

    session_id: str
    id: int
    record: dict
    label: int | None
    original_label: int | None
    discarded: bool = False
    discard_reason: str | None = None
    relabeled: bool = False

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


@dataclass
class Trial:
    """A trial with its attempts and its effective outcome.

    ``status`` is ``"completed"`` (has an outcome), ``"aborted"``,
    ``"interrupted"`` or ``"open"`` (started, never ended: e.g. a crash).
    ``outcome``/``failure_type``/``note`` are effective (last correction wins).
    """

    session_id: str
    trial: Any
    start: dict
    attempts: list[dict] = field(default_factory=list)
    recorded: dict | None = None
    corrections: list[dict] = field(default_factory=list)
    interrupted: dict | None = None
    aborted: dict | None = None

    @property
    def key(self) -> str:
        return f"{self.session_id}/{self.trial}"

    @property
    def method(self) -> str | None:
        return self.start.get("method")

    @property
    def cloth(self) -> str | None:
        return self.start.get("cloth")

    @property
    def target_k(self) -> int | None:
        return self.start.get("target_k")

    @property
    def experiment(self) -> Any:
        return self.start.get("experiment")

    def _effective(self) -> dict | None:
        return self.corrections[-1] if self.corrections else self.recorded

    @property
    def outcome(self) -> str | None:
        eff = self._effective()
        return None if eff is None else eff.get("outcome")

    @property
    def failure_type(self) -> str | None:
        eff = self._effective()
        return None if eff is None else eff.get("failure_type")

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
    def status(self) -> str:
        if self.outcome is not None:
            return "completed"
        if self.aborted is not None:
            return "aborted"
        if self.interrupted is not None:
            return "interrupted"
        return "open"


@dataclass
class LogSet:
    """All sessions in a logs folder, with the problems found reading them."""

    root: Path
    sessions: list[Session] = field(default_factory=list)
    problems: list[Problem] = field(default_factory=list)
    _episodes: list[Episode] | None = field(default=None, repr=False)
    _trials: list[Trial] | None = field(default=None, repr=False)

    def records(self, type: str | None = None) -> Iterator[tuple[Session, dict]]:
        """Every (session, record), optionally only of one type."""
        for s in self.sessions:
            for rec in s.records:
                if type is None or rec["type"] == type:
                    yield s, rec

    def session(self, session_id: str) -> Session:
        for s in self.sessions:
            if s.session_id == session_id:
                return s
        raise KeyError(session_id)

    # -- episodes

    def episodes(self, include_discarded: bool = False) -> list[Episode]:
        """Episodes with effective labels, in session and file order."""
        if self._episodes is None:
            self._resolve()
        return [e for e in self._episodes if include_discarded or not e.discarded]

    def episode(self, key: str) -> Episode:
        """Find an episode by ``<session_id>/<id>`` or, if unambiguous, by its id alone."""
        found = [e for e in self.episodes(include_discarded=True) if e.key == key or str(e.id) == key]
        if len(found) == 1:
            return found[0]
        if not found:
            raise KeyError(f"no episode {key!r}")
        raise KeyError(f"episode id {key!r} is in several sessions; use SESSION/ID: {', '.join(e.key for e in found)}")

    # -- trials

    def trials(self) -> list[Trial]:
        """Trials with their attempts and effective outcomes, in order."""
        if self._trials is None:
            self._resolve()
        return list(self._trials)

    def experiments(self) -> list[tuple[Session, dict]]:
        return list(self.records("experiment"))

    # -- resolution

    def _problem(self, s: Session, i: int, message: str) -> None:
        p = Problem(str(s.file), s.offsets[i], message)
        self.problems.append(p)

    def _resolve(self) -> None:
        episodes: dict[tuple[str, Any], Episode] = {}
        trials: dict[tuple[str, Any], Trial] = {}
        order_e: list[Episode] = []
        order_t: list[Trial] = []
        # Pass 1: the things corrections refer to.
        for s in self.sessions:
            for i, rec in enumerate(s.records):
                t = rec["type"]
                if t == "episode":
                    label = rec.get("label")
                    if label is not None and label not in LABELS:
                        self._problem(s, i, f"episode {rec.get('id')}: label {label!r} is not one of {LABELS} or null")
                        label = None
                    ep = Episode(s.session_id, rec.get("id"), rec, label, label)
                    episodes[(s.session_id, rec.get("id"))] = ep
                    order_e.append(ep)
                elif t == "trial_start":
                    tid = rec.get("trial", rec.get("id"))
                    if (s.session_id, tid) in trials:
                        self._problem(s, i, f"trial {tid!r} started twice (the second start is ignored)")
                        continue
                    tr = Trial(s.session_id, tid, rec)
                    trials[(s.session_id, tid)] = tr
                    order_t.append(tr)
        # Pass 2: corrections and trial events, sessions in id order then file order.
        for s in self.sessions:
            for i, rec in enumerate(s.records):
                t = rec["type"]
                if t in ("label", "discard", "restore"):
                    target = (rec.get("session", s.session_id), rec.get("episode"))
                    ep = episodes.get(target)
                    if ep is None:
                        self._problem(s, i, f"{t} of episode {rec.get('episode')!r}"
                                      f"{'' if target[0] == s.session_id else ' in session ' + str(target[0])}"
                                      " which does not exist (ignored)")
                        continue
                    if t == "label":
                        label = rec.get("label")
                        if label is not None and label not in LABELS:
                            self._problem(s, i, f"label {label!r} for episode {ep.key} is not one of {LABELS} or null (ignored)")
                            continue
                        ep.label = label
                        ep.relabeled = True
                    elif t == "discard":
                        ep.discarded, ep.discard_reason = True, rec.get("reason")
                    else:
                        ep.discarded, ep.discard_reason = False, None
                elif t in ("attempt", "outcome", "outcome_correction", "trial_interrupted", "trial_aborted"):
                    target = (rec.get("session", s.session_id), rec.get("trial"))
                    tr = trials.get(target)
                    if tr is None:
                        self._problem(s, i, f"{t} for trial {rec.get('trial')!r} which was never started (ignored)")
                        continue
                    if t in ("outcome", "outcome_correction"):
                        msg = _check_outcome(rec)
                        if msg:
                            self._problem(s, i, f"{t} for trial {tr.key}: {msg} (ignored)")
                            continue
                    if t == "attempt":
                        tr.attempts.append(rec)
                    elif t == "outcome":
                        if tr.recorded is not None:
                            self._problem(s, i, f"second outcome for trial {tr.key} (the later one counts; use outcome_correction)")
                        tr.recorded = rec
                    elif t == "outcome_correction":
                        tr.corrections.append(rec)
                    elif t == "trial_interrupted":
                        tr.interrupted = rec
                    else:
                        tr.aborted = rec
        for tr in order_t:
            tr.attempts.sort(key=lambda a: a.get("n", 0))
        self._episodes = order_e
        self._trials = order_t


def _check_outcome(rec: dict) -> str | None:
    return check_outcome(rec.get("outcome"), rec.get("failure_type"))


def _session_dirs(root: Path) -> Iterable[Path]:
    if (root / LOG_FILE).is_file():
        return [root]
    return sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))


def read_logs(logs_dir: str | os.PathLike) -> LogSet:
    """Read every session under ``logs_dir`` (or ``logs_dir`` itself if it is one session).

    Never raises on bad content: truncated/corrupt records, unknown record
    types, corrections of missing episodes and the like are in
    ``LogSet.problems`` (each with file and byte offset) and everything good is kept.

    Raises
    ------
    FileNotFoundError
        If ``logs_dir`` does not exist.
    """
    root = Path(logs_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such logs folder")
    logset = LogSet(root=root)
    for d in _session_dirs(root):
        if not (d / LOG_FILE).is_file():
            logset.problems.append(Problem(str(d), None, f"folder has no {LOG_FILE} (not a session; skipped)"))
            continue
        s = read_session(d)
        logset.sessions.append(s)
        logset.problems.extend(s.problems)
    logset.sessions.sort(key=lambda s: s.session_id)
    logset._resolve()
    return logset
