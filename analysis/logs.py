"""The session log: an append-only, crash-safe record file per session.

One folder per session under ``logs/`` (``logs/<session_id>/session.jsonl``).
Every record is one line::

    {"crc":"1a2b3c4d","rec":{...the record as JSON...}}\\n

where ``crc`` is the CRC-32 (8 lowercase hex digits) of the exact bytes of the
``rec`` value. Numpy arrays anywhere in a record are stored as
``{"__ndarray__": {"dtype": "<f4", "shape": [n, 15], "data": base64}}``
(raw little-endian bytes, C order), so the reader gives back the same dtype,
shape and bits. Each line is valid JSON, so ``jq .rec`` reads a log. The full
format, every record type and field is documented in ``docs/logs.md``; the
schemas are in ``analysis.log_schema``.

Writer: :class:`SessionLog` (``create`` / ``open`` / ``append``; ``retry`` and
``recreate`` after a :class:`LogWriteError`), and :class:`MemoryLog`, the same
rules without a file (studies).
Reader: :func:`read_session`, :func:`read_logs` -> :class:`LogSet`, which folds
the records into episodes and trials with ``analysis.session_state``.
"""

from __future__ import annotations

import base64
import collections
import errno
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

from analysis.log_schema import MAX_DEPTH, SESSION_ID, RecordError, check_record, record_problem
from analysis.session_state import Episode, SessionState, Trial, fold

__all__ = [
    "LOG_FILE",
    "LogError",
    "LogWriteError",
    "LogVanished",
    "LogDiskFull",
    "LogReadOnly",
    "RecordError",
    "Problem",
    "MemoryLog",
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

_PREFIX = re.compile(rb'^\{"crc":"([0-9a-f]{8})","rec":')
_PREFIX_LEN = len(b'{"crc":"00000000","rec":')
_SUFFIX = b"}"
# A logged array's dtype: little-endian (or byte-sized) bools and numbers, nothing else.
_DTYPE = re.compile(r"^[<|][biufc][0-9]{1,2}$")


class LogError(Exception):
    """A session log cannot be created, opened or appended to."""


class LogWriteError(LogError):
    """A record could not reach the disk; the message is one line for the operator.

    The record is not lost: the writer holds it (``record_id``; ``held``
    records in all) and writes it when :meth:`SessionLog.retry` succeeds.

    Attributes
    ----------
    path : Path
        The log file.
    record_id : int or None
        The id the record got (None when no record was being appended).
    held : int
        Records accepted but not yet on disk.
    """

    def __init__(self, message: str, *, path: Path | None = None, record_id: int | None = None,
                 held: int = 0):
        super().__init__(message)
        self.path, self.record_id, self.held = path, record_id, held


class LogVanished(LogWriteError):
    """The log file was deleted, replaced or cut short while the session ran (``retry`` writes it again)."""


class LogDiskFull(LogWriteError):
    """No space left on the disk holding the log (errno 28): free space, then ``retry``."""


class LogReadOnly(LogWriteError):
    """The log's folder or file system is read-only or not writable (errno 30, 13, 1)."""


def _os_error(exc: OSError, what: str, keep: str = "", **kw) -> LogWriteError:
    """The LogWriteError subclass for an OSError, with a one-line message."""
    reason = exc.strerror or str(exc)
    tail = f"; {keep}" if keep else ""
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return LogDiskFull(f"{what}: the disk is full ({reason}): free some space{tail}", **kw)
    if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        return LogReadOnly(f"{what}: {reason} (a read-only or protected folder){tail}", **kw)
    return LogWriteError(f"{what}: {reason}{tail}", **kw)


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


def _encode_value(value: Any, where: str, depth: int = 0, encode: bool = True) -> Any:
    """Turn a record value into JSON-able data; arrays become tagged base64 objects.

    With ``encode=False`` it only checks that the value could be logged (the
    same TypeErrors, nothing built): ``MemoryLog`` refuses what ``SessionLog`` would.
    """
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biufc":
            raise TypeError(f"{where}: arrays of dtype {value.dtype} cannot be logged (numbers and bools only)")
        if not encode:
            return value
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
    if isinstance(value, (dict, list, tuple)) and depth >= MAX_DEPTH:
        raise RecordError(f"{where}: nested deeper than {MAX_DEPTH} levels")
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"{where}: dict keys must be strings, got {k!r}")
            if k == ARRAY_KEY:
                raise TypeError(f"{where}: the key {ARRAY_KEY!r} is reserved for arrays")
            out[k] = _encode_value(v, f"{where}.{k}", depth + 1, encode)
        return out
    if isinstance(value, (list, tuple)):
        return [_encode_value(v, f"{where}[{i}]", depth + 1, encode) for i, v in enumerate(value)]
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise TypeError(f"{where}: cannot log a value of type {type(value).__name__}")


def _decode_array(obj: dict) -> Any:
    spec = obj.get(ARRAY_KEY) if len(obj) == 1 else None
    if spec is None:
        return obj
    if not isinstance(spec, dict) or set(spec) != {"dtype", "shape", "data"}:
        raise ValueError("an array needs exactly dtype, shape and data")
    if not isinstance(spec["dtype"], str) or not _DTYPE.match(spec["dtype"]):
        raise ValueError(f"array dtype {spec['dtype']!r} is not a little-endian number or bool type")
    dtype = np.dtype(spec["dtype"])
    shape = spec["shape"]
    if (not isinstance(shape, list) or len(shape) > 8
            or any(not isinstance(n, int) or isinstance(n, bool) or n < 0 for n in shape)):
        raise ValueError(f"array shape {shape!r} is not a list of sizes")
    if not isinstance(spec["data"], str):
        raise ValueError("array data is not a base64 string")
    raw = base64.b64decode(spec["data"], validate=True)
    size = 1
    for n in shape:
        size *= n
    if size * dtype.itemsize != len(raw):
        raise ValueError(f"array of shape {shape} needs {size} values, the data holds {len(raw) // dtype.itemsize}")
    # Native byte order and writable, so users get an ordinary array back.
    return np.frombuffer(raw, dtype=dtype).reshape(shape).astype(dtype.newbyteorder("="), copy=True)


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
        with a ``type``. (Whether the record fits its schema is checked apart:
        ``analysis.log_schema.record_problem``.)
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
    except RecursionError:
        raise ValueError("undecodable record: nested too deep") from None
    except (ValueError, KeyError, TypeError) as exc:  # includes UnicodeDecodeError, binascii.Error
        raise ValueError(f"undecodable record: {exc}") from None
    if not isinstance(rec, dict) or not isinstance(rec.get("type"), str):
        raise ValueError("record is not an object with a 'type'")
    return rec


@dataclass
class _Scan:
    """A log file's bytes split into good records and problems."""

    records: list[dict] = field(default_factory=list)
    offsets: list[int] = field(default_factory=list)
    problems: list[Problem] = field(default_factory=list)
    last_newline: int = 0     # end of the last complete line
    max_id: int = -1          # the highest id in any decodable line, good or not
    undecodable: int = 0      # lines whose id cannot be known


def _scan(data: bytes, file: str) -> _Scan:
    """Decode every line, check it against its schema, and keep the first of each id.

    A bad line (torn, corrupt, undecodable, not fitting its schema, a second
    record with an id already seen) becomes a Problem with its byte offset;
    every good record before and after it is kept.
    """
    scan = _Scan(last_newline=data.rfind(b"\n") + 1)
    seen: dict[int, tuple[int, int]] = {}   # id -> (offset, end) of its first line
    pos, n = 0, len(data)
    while pos < n:
        nl = data.find(b"\n", pos)
        end = n if nl < 0 else nl + 1
        try:
            rec = decode_line(data[pos:end])
        except ValueError as exc:
            scan.undecodable += 1
            if nl < 0:
                msg = f"truncated or corrupt tail ({n - pos} bytes, no newline): {exc}"
            else:
                msg = f"corrupt record ({end - pos} bytes): {exc}"
            scan.problems.append(Problem(file, pos, msg))
            pos = end
            continue
        rid = rec.get("id")
        if isinstance(rid, int) and not isinstance(rid, bool):
            scan.max_id = max(scan.max_id, rid)
        bad = record_problem(rec)
        if bad is None and rid in seen:
            first, first_end = seen[rid]
            same = data[first:first_end].rstrip(b"\n") == data[pos:end].rstrip(b"\n")
            bad = (f"record id {rid} is here twice (an exact copy of the one at byte {first}; counted once)"
                   if same else f"a second record with id {rid} (the first, at byte {first}, is kept)")
        if bad is not None:
            scan.problems.append(Problem(file, pos, f"{bad} (skipped)"))
        else:
            seen[rid] = (pos, end)
            scan.records.append(rec)
            scan.offsets.append(pos)
        pos = end
    return scan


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


def _session_record(session_id: str, cloth: str, operator: str, config: dict | None,
                    software_version: str | None, extra: dict) -> dict:
    return {
        "type": "session",
        "session_id": session_id,
        "cloth": cloth,
        "operator": operator,
        "config": config or {},
        "software_version": software_version or _software_version(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "format_version": FORMAT_VERSION,
        **extra,
    }


class MemoryLog:
    """A session's records in memory, under the writer's rules, without a file.

    Ids are assigned in order from 0 and every record is checked against its
    type's schema (``analysis.log_schema``) and for values that could not be
    logged, exactly as :class:`SessionLog` does before it writes: a study
    kept in memory refuses what a session on disk would. :class:`SessionLog`
    is a ``MemoryLog`` that also writes each record durably.

    Attributes
    ----------
    records : list of dict
        Every record of the session, in order (with ``id`` and ``t_wall``).
    session_id : str
    path : Path or None
        The session folder (None in memory).
    """

    path: Path | None = None

    def __init__(self, records: list[dict] | None = None, next_id: int = 0, session_id: str = "memory"):
        self._lock = threading.Lock()
        self.records: list[dict] = records if records is not None else []
        self._next_id = next_id
        self.session_id = session_id
        for rec in self.records:
            if rec.get("type") == "session":
                self.session_id = rec["session_id"]
                break

    @classmethod
    def create(cls, *, cloth: str, operator: str, config: dict | None = None,
               software_version: str | None = None, session_id: str = "memory", **extra: Any) -> "MemoryLog":
        """A new in-memory session: its ``session`` record is the first (as :meth:`SessionLog.create`)."""
        log = cls(session_id=session_id)
        log.append(_session_record(session_id, cloth, operator, config, software_version, extra))
        return log

    @property
    def held(self) -> list[dict]:
        """Records accepted but not yet on disk (always none in memory)."""
        return []

    def append(self, record: dict) -> int:
        """Check one record, give it the next id; returns the id.

        Raises
        ------
        ValueError
            Unknown ``type``, a caller-supplied ``id``, or a field that does not
            fit the type's schema (``RecordError``, naming the field).
        TypeError
            A value that cannot be logged (names its place in the record).
        """
        with self._lock:
            rec = self._build(record)
            _encode_value(rec, "record", encode=False)  # what SessionLog could not encode
            check_record(rec)
            self._accept(rec)
            return rec["id"]

    def _build(self, record: dict) -> dict:
        """The record as it will be logged: ``type``, ``id``, ``t_wall`` first (not yet checked)."""
        if not isinstance(record, dict):
            raise TypeError(f"record must be a dict, got {type(record).__name__}")
        if "id" in record:
            raise ValueError("record ids are assigned by the log; do not pass 'id'")
        rec = {"type": record.get("type"), "id": self._next_id, "t_wall": record.get("t_wall", time.time())}
        rec.update((k, v) for k, v in record.items() if k not in ("type", "t_wall"))
        return rec

    def _accept(self, rec: dict) -> None:
        self.records.append(rec)
        self._next_id += 1

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.path or self.session_id)!r}, records={len(self.records)})"


class SessionLog(MemoryLog):
    """Append-only writer of one session's log.

    Use :meth:`create` for a new session or :meth:`open` to resume one.
    :meth:`append` is thread-safe and each record is on disk (flush + fsync)
    when it returns. Only one process may hold a session open (an advisory
    ``flock`` guards it).

    Before each append the writer checks that its file is still the one at
    ``path / session.jsonl`` (same inode, not cut short). When it was deleted,
    replaced or truncated, or the disk is full or read-only, ``append``
    raises a :class:`LogWriteError` subclass with a one-line message and
    *holds* the record (and every later one) in memory, in order;
    :meth:`retry` writes them when the cause is gone, re-creating the file
    first if it vanished (:meth:`recreate`). Nothing the session recorded is lost
    while the process lives.

    Attributes
    ----------
    path : Path
        The session folder.
    session_id : str
    records : list of dict
        Every record read or appended so far, in file order (appended records
        are kept as given, plus ``id`` and ``t_wall``), including held ones.
    held : list of dict
        The tail of ``records`` not yet on disk (after a LogWriteError).
    problems : list of Problem
        What was found (and repaired) when the session was opened.
    """

    def __init__(self, path: Path, fd: int, records: list[dict], problems: list[Problem], next_id: int):
        super().__init__(records, next_id, Path(path).name)
        self.path = Path(path)
        self.file = self.path / LOG_FILE
        self._fd = fd
        self._size = os.fstat(fd).st_size       # what this writer has put in the file
        self._held: collections.deque[bytes] = collections.deque()
        self.problems = problems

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

        Raises
        ------
        ValueError, TypeError
            A bad session id or session record (nothing is created).
        LogWriteError
            The folder cannot be created or written (``LogReadOnly``, ``LogDiskFull``).
        """
        logs_dir = Path(logs_dir)
        base = session_id or make_session_id(cloth)
        if not SESSION_ID.match(base):
            raise ValueError(f"session id {base!r}: use letters, digits, '_', '-', '.' (a folder name, no path)")
        fields = _session_record(base, cloth, operator, config, software_version, extra)
        probe = {**fields, "id": 0, "t_wall": 0.0}
        encode_record(probe)  # a bad config fails here, before any folder exists
        check_record(probe)
        try:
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
            fd = os.open(path / LOG_FILE, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o644)
        except OSError as exc:
            raise _os_error(exc, f"cannot create a session in {logs_dir}") from None
        cls._lock_fd(fd, path)
        log = cls(path, fd, [], [], 0)
        log.session_id = candidate
        rec = log._build({**fields, "session_id": candidate})
        line = encode_record(rec)
        check_record(rec)
        try:
            _write_all(fd, line)
            os.fsync(fd)
            _fsync_dir(path)
            _fsync_dir(logs_dir)
        except OSError as exc:  # e.g. the disk is full: leave no empty session behind
            log.close()
            for leftover in (path / LOG_FILE, path):
                try:
                    leftover.unlink() if leftover.is_file() else leftover.rmdir()
                except OSError:
                    pass
            raise _os_error(exc, f"cannot create a session in {logs_dir}") from None
        log._accept(rec)
        log._size = len(line)
        return log

    @classmethod
    def open(cls, session_dir: str | os.PathLike) -> "SessionLog":
        """Reopen a session for appending (e.g. after a crash).

        A torn last line (no newline: the record being written when the
        process died) is saved to ``session.jsonl.torn-<offset>``, cut off, and
        a ``log_repair`` record is appended saying so; the problem is also in
        :attr:`problems`. Complete but bad lines in the middle are left in
        place (the reader reports them) and their ids are never given again.
        No good record is ever removed.
        """
        path = Path(session_dir)
        file = path / LOG_FILE
        if not file.is_file():
            raise LogError(f"{file}: no session log here")
        try:
            fd = os.open(file, os.O_RDWR | os.O_APPEND)
        except OSError as exc:
            raise _os_error(exc, f"cannot open the session log {file} for writing") from None
        try:
            cls._lock_fd(fd, path)
            data = _read_all(fd)
            scan = _scan(data, str(file))
            repair = None
            if scan.last_newline < len(data):
                tail = data[scan.last_newline:]
                try:
                    decode_line(tail)
                except ValueError:
                    repair = cls._cut_tail(fd, file, tail, scan.last_newline)
                else:
                    # A complete record missing only its newline: finish the line.
                    os.write(fd, b"\n")
                    os.fsync(fd)
        except OSError as exc:
            os.close(fd)
            raise _os_error(exc, f"cannot repair the session log {file}") from None
        except BaseException:
            os.close(fd)
            raise
        next_id = scan.max_id + 1 + scan.undecodable
        log = cls(path, fd, scan.records, scan.problems, next_id)
        if repair is not None:
            with log._lock:
                log._write(log._build(repair))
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

    @property
    def held(self) -> list[dict]:
        n = len(self._held)
        return self.records[len(self.records) - n:] if n else []

    def append(self, record: dict) -> int:
        """Append one record durably; returns its id.

        Parameters
        ----------
        record : dict
            Must have a known ``type`` and fit its schema. Numpy arrays may
            appear anywhere (nested dicts and lists too). ``id`` is assigned
            here; ``t_wall`` defaults to now.

        Raises
        ------
        ValueError
            Unknown ``type``, a caller-supplied ``id``, or a field that does not
            fit the type's schema (``RecordError``, naming the field). Nothing
            is written or held.
        TypeError
            A value that cannot be logged (names its place in the record).
        LogWriteError
            ``LogVanished`` / ``LogDiskFull`` / ``LogReadOnly`` (or the base
            class for other I/O errors): the record was accepted and is held;
            :meth:`retry` writes it.
        LogError
            The log is closed.
        """
        with self._lock:
            if self._fd < 0:
                raise LogError(f"{self.file}: log is closed")
            if isinstance(record, dict) and record.get("type") == "log_repair":
                raise RecordError("log_repair records are written by the log itself (open, recreate)")
            return self._write(self._build(record))

    def _write(self, rec: dict) -> int:
        line = encode_record(rec)  # a value that cannot be logged: TypeError, nothing held
        check_record(rec)
        self._accept(rec)
        self._held.append(line)
        self._flush(rec["id"])
        return rec["id"]

    def retry(self) -> int:
        """Write the held records now; returns how many were held.

        Call it after a :class:`LogWriteError`, once the cause is gone (space
        freed, the folder writable again). When the file had vanished or was
        replaced, it is written again first (:meth:`recreate`).

        Raises
        ------
        LogWriteError
            The same subclasses as :meth:`append` when it still cannot write
            (the records stay held).
        """
        with self._lock:
            if self._fd < 0:
                raise LogError(f"{self.file}: log is closed")
            n = len(self._held)
            if self._vanished() is not None:
                self._recreate()
            else:
                self._flush(None)
            return n

    def recreate(self) -> Path | None:
        """Write the log file again at its place, from what this writer holds.

        The bytes come from the writer's own open file (still readable after a
        delete or a replacement, so every line, good or bad, is kept); if that
        file was cut short, from the records in memory. A file now at the log's
        place is never overwritten: it is renamed ``session.jsonl.replaced-<n>``
        first. A ``log_repair`` record says what happened. Returns the path the
        replacing file was moved to, or None.
        """
        with self._lock:
            if self._fd < 0:
                raise LogError(f"{self.file}: log is closed")
            return self._recreate()

    def _vanished(self) -> str | None:
        """How the log file is no longer this writer's (deleted, replaced, cut short), or None."""
        mine = os.fstat(self._fd)
        try:
            there = os.stat(self.file)
        except FileNotFoundError:
            return "was deleted"
        if (there.st_dev, there.st_ino) != (mine.st_dev, mine.st_ino):
            return "was replaced by another file"
        if mine.st_size < self._size:
            return "was cut short"
        if mine.st_size > self._size:
            self._size = mine.st_size  # someone else appended; their lines are the reader's business
        return None

    def _keeping(self) -> str:
        return (f"nothing is lost: {len(self._held)} record(s) not yet written are held in memory "
                "and are written when the run continues")

    def _flush(self, record_id: int | None) -> None:
        """Write the held lines in order; on failure they stay held and a LogWriteError says why."""
        try:
            how = self._vanished()
        except OSError as exc:
            raise _os_error(exc, f"cannot check the session log {self.file}", self._keeping(),
                            path=self.file, record_id=record_id, held=len(self._held)) from None
        if how is not None:
            raise LogVanished(
                f"the session log {self.file} {how} while the session ran; nothing is lost: all "
                f"{len(self.records)} records of this session are held in memory and are written to a "
                "new file when the run continues",
                path=self.file, record_id=record_id, held=len(self._held))
        while self._held:
            line = self._held[0]
            start = self._size
            try:
                _write_all(self._fd, line)
                os.fsync(self._fd)
            except OSError as exc:
                # e.g. disk full mid-line: take the partial line back so the next
                # record never lands glued onto it.
                self._take_back(start)
                raise _os_error(exc, f"cannot write the session log {self.file}", self._keeping(),
                                path=self.file, record_id=record_id, held=len(self._held)) from None
            except BaseException:  # Ctrl-C mid-write: the line stays held
                self._take_back(start)
                raise
            self._size = start + len(line)
            self._held.popleft()

    def _recreate(self) -> Path | None:
        how = self._vanished() or "was written again"
        n_written = len(self.records) - len(self._held)
        if os.fstat(self._fd).st_size >= self._size:
            data = _read_all(self._fd)[: self._size]
        else:
            data = b"".join(encode_record(r) for r in self.records[:n_written])
        aside = None
        temp = self.path / f"{LOG_FILE}.rewriting"
        fd = -1
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            if os.path.lexists(self.file):
                aside = _free_name(self.file, "replaced")
                os.rename(self.file, aside)
            fd = os.open(temp, os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o644)
            _write_all(fd, data)
            os.fsync(fd)
            os.link(temp, self.file)  # never onto an existing file
            os.unlink(temp)
            _fsync_dir(self.path)
        except OSError as exc:
            if fd >= 0:
                os.close(fd)
                try:
                    os.unlink(temp)
                except OSError:
                    pass
            raise _os_error(exc, f"cannot write the session log {self.file} again", self._keeping(),
                            path=self.file, held=len(self._held)) from None
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.close(self._fd)
        self._fd, self._size = fd, len(data)
        repair = self._build({
            "type": "log_repair", "file": LOG_FILE, "n_bytes": len(data), "records": n_written,
            "saved_to": None if aside is None else aside.name,
            "reason": f"the log file {how} while the session ran; written again from what the "
                      "session held" + ("" if aside is None else f" (the file found there is {aside.name})"),
        })
        self._write(repair)
        return aside

    def _take_back(self, size: int) -> None:
        try:
            if os.fstat(self._fd).st_size > size:
                os.ftruncate(self._fd, size)
                os.fsync(self._fd)
        except OSError:
            pass  # the reader will report the torn line; open() repairs it

    def close(self) -> None:
        """Close the log (further appends raise LogError). Held records are not written."""
        with self._lock:
            if self._fd >= 0:
                os.close(self._fd)
                self._fd = -1


def _free_name(file: Path, what: str) -> Path:
    n = 1
    while os.path.lexists(file.with_name(f"{file.name}.{what}-{n}")):
        n += 1
    return file.with_name(f"{file.name}.{what}-{n}")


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
        Good records (each fits its type's schema), in file order, each id once.
    offsets : list of int
        Byte offset of each record in ``session.jsonl`` (same order).
    problems : list of Problem
    """

    session_id: str
    path: Path
    records: list[dict] = field(default_factory=list)
    offsets: list[int | None] = field(default_factory=list)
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
    scan = _scan(data, str(file))
    session.records, session.offsets = scan.records, scan.offsets
    session.problems.extend(scan.problems)
    for rec, off in zip(scan.records, scan.offsets):
        if rec["type"] == "log_repair":
            saved = f" (saved in {rec['saved_to']})" if rec.get("saved_to") else ""
            session.problems.append(Problem(str(file), rec.get("offset", off),
                                            f"log repaired: {rec.get('reason', 'no reason given')}{saved}"))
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
    else:
        session.session_id = meta["session_id"]
    return session


@dataclass
class LogSet:
    """All sessions in a logs folder, folded into episodes and trials, with the problems found.

    ``state`` is the ``analysis.session_state.SessionState`` of all sessions
    (in session-id order); ``episodes()`` and ``trials()`` read it.
    """

    root: Path
    sessions: list[Session] = field(default_factory=list)
    problems: list[Problem] = field(default_factory=list)
    state: SessionState | None = field(default=None, repr=False)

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

    def folded(self) -> SessionState:
        """The sessions folded (``analysis.session_state``): experiments, trials, episodes."""
        return self._state()

    # -- episodes

    def episodes(self, include_discarded: bool = False) -> list[Episode]:
        """Episodes with effective labels, in session and file order."""
        return [e for e in self._state().episodes if include_discarded or not e.discarded]

    def episode(self, key: str) -> Episode:
        """Find an episode by ``<session_id>/<id>`` or, if unambiguous, by its id alone; or by
        the number the station shows in its # column: ``<session_id>/#<n>``, or ``#<n>`` when
        only one session has it."""
        key = str(key)
        session, _, rest = key.rpartition("/")
        if rest.startswith("#"):
            found = [e for e in self.episodes(include_discarded=True)
                     if f"#{e.number}" == rest and (not session or e.session_id == session)]
            if len(found) == 1:
                return found[0]
            if not found:
                raise KeyError(f"no episode {key!r} (the station's # column)")
            raise KeyError(f"episode {key!r} is in several sessions; use SESSION/{rest}: "
                           + ", ".join(f"{e.session_id}/{rest}" for e in found))
        found = [e for e in self.episodes(include_discarded=True) if e.key == key or str(e.id) == key]
        if len(found) == 1:
            return found[0]
        if not found:
            raise KeyError(f"no episode {key!r}")
        raise KeyError(f"episode id {key!r} is in several sessions; use SESSION/ID: {', '.join(e.key for e in found)}")

    # -- trials

    def trials(self) -> list[Trial]:
        """Trials with their attempts and effective outcomes, in order."""
        return list(self._state().trials)

    def experiments(self) -> list[tuple[Session, dict]]:
        return list(self.records("experiment"))

    # -- folding

    def _state(self) -> SessionState:
        if self.state is None:
            self._resolve()
        return self.state

    def _resolve(self) -> None:
        self.state = fold((s.session_id, s.records) for s in self.sessions)
        by_id = {s.session_id: s for s in self.sessions}
        for note in self.state.notes:
            s = by_id[note.session_id]
            self.problems.append(Problem(str(s.file), s.offsets[note.index], note.message))


def _session_dirs(root: Path) -> Iterable[Path]:
    if (root / LOG_FILE).is_file():
        return [root]
    return sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))


def read_logs(logs_dir: str | os.PathLike) -> LogSet:
    """Read every session under ``logs_dir`` (or ``logs_dir`` itself if it is one session).

    Never raises on bad content: truncated/corrupt records, records that do
    not fit their schema, duplicated records, corrections of missing episodes
    and the like are in ``LogSet.problems`` (each with file and byte offset)
    and everything good is kept.

    Raises
    ------
    FileNotFoundError
        If ``logs_dir`` does not exist.
    """
    root = Path(logs_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such logs folder")
    logset = LogSet(root=root)
    seen: dict[str, Session] = {}
    for d in _session_dirs(root):
        if not (d / LOG_FILE).is_file():
            logset.problems.append(Problem(str(d), None, f"folder has no {LOG_FILE} (not a session; skipped)"))
            continue
        s = read_session(d)
        logset.problems.extend(s.problems)
        if s.session_id in seen:  # a copied folder: count its records once
            logset.problems.append(Problem(str(s.file), None, f"session {s.session_id} is also in "
                                           f"{seen[s.session_id].path} (this copy is skipped)"))
            continue
        seen[s.session_id] = s
        logset.sessions.append(s)
    logset.sessions.sort(key=lambda s: s.session_id)
    logset._resolve()
    return logset
