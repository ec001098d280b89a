"""Fuzz of the session log's writer and reader (hypothesis): random records through ``append``,
random bytes and mutated valid files through the reader. The reader never raises on content and
never loses a good record next to a bad one; whatever the writer accepts, the reader accepts."""

import json
import tempfile
import zlib
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from analysis.log_schema import SCHEMAS, record_problem
from analysis.logs import LOG_FILE, SessionLog, decode_line, encode_record, read_logs, read_session
from analysis.session_state import fold_session
from analysis.verbs import summary
from analysis.vocabulary import METHODS, OUTCOMES, RECORD_TYPES

# Derandomized: the same examples on every run (CI stays reproducible); about 6 s of CPU in all.
FAST = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
FEWER = settings(FAST, max_examples=100)

# -- values: what a careless caller or an attacker may put in a record

arrays = st.builds(
    lambda dtype, shape, seed: np.random.default_rng(seed).integers(0, 4, size=shape).astype(dtype),
    st.sampled_from(["<f4", ">f8", "<i2", "u1", "?", "<c8", "O"]),
    st.lists(st.integers(0, 4), min_size=1, max_size=3).map(tuple),
    st.integers(0, 2**16))
scalars = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(allow_nan=True),
                    st.text(max_size=8), st.sampled_from([*METHODS, *OUTCOMES, "premature", "slipped", "lift"]),
                    st.integers(0, 5), st.integers(0, 3))
values = st.recursive(st.one_of(scalars, arrays),
                      lambda inner: st.one_of(st.lists(inner, max_size=4),
                                              st.dictionaries(st.text(max_size=5), inner, max_size=4)),
                      max_leaves=12)
FIELDS = sorted({f for schema in SCHEMAS.values() for f in schema} | {"session", "t_wall", "n", "id"})


@st.composite
def records(draw):
    rtype = draw(st.sampled_from([*sorted(RECORD_TYPES - {"session"}), "nonsense"]))
    schema = SCHEMAS.get(rtype, {})
    rec = {"type": rtype}
    for name in draw(st.lists(st.sampled_from(FIELDS + list(schema) * 3), max_size=8)):
        if name == "id" and draw(st.integers(0, 9)):
            continue  # mostly without an id (a caller-supplied id is always refused)
        rec[name] = draw(values)
    for name, spec in schema.items():  # often give the required fields plausible values
        if spec.required and name not in rec and draw(st.booleans()):
            rec[name] = draw(st.sampled_from([1, 2, "t1", "e", [METHODS[0]], "gray_towel", "success", None]))
    return rec


def _normal(value):
    """A record value as the reader gives it back (tuples are lists, numpy scalars plain)."""
    if isinstance(value, dict):
        return {k: _normal(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_normal(v) for v in value]
    if isinstance(value, np.ndarray):
        native = value.astype(value.dtype.newbyteorder("="))  # the reader gives native byte order back
        return ("array", native.dtype.str, native.shape, native.tobytes())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and value != value:
        return "nan"
    return value


def _tmp():
    """Scratch folders in memory where there is one: the writer fsyncs every record."""
    shm = Path("/dev/shm")
    return tempfile.TemporaryDirectory(dir=shm if shm.is_dir() else None)


def _session(root: Path) -> SessionLog:
    # fixed times and version: every example's file has the same bytes (hypothesis replays them)
    return SessionLog.create(root, cloth="gray_towel", operator="fuzz", session_id="fuzz",
                             software_version="fuzz", t_wall=1.0)


@FEWER
@given(st.lists(records(), min_size=1, max_size=6))
def test_append_either_refuses_with_nothing_written_or_the_reader_gets_the_record_back(batch):
    with _tmp() as tmp, _session(Path(tmp)) as log:
        for rec in batch:
            before = log.file.read_bytes()
            try:
                rid = log.append(rec)
            except (ValueError, TypeError):
                assert log.file.read_bytes() == before and not log.held
                continue
            line = log.file.read_bytes()[len(before):]
            back = decode_line(line)
            assert record_problem(back) is None, (rec, back)
            assert back["id"] == rid
            assert _normal({k: v for k, v in back.items() if k not in ("id", "t_wall")}) == \
                _normal({k: v for k, v in rec.items() if k not in ("id", "t_wall")})
        fold_session(log.records, log.session_id)   # whatever was accepted folds
        s = read_session(log.path)
        assert not s.problems and [r["id"] for r in s.records] == [r["id"] for r in log.records]


_VALID: list = []


def _valid_file(root: Path) -> tuple[Path, list[dict]]:
    """A small good session under ``root`` (written once with the writer, then copied: fast)."""
    if not _VALID:
        with tempfile.TemporaryDirectory() as tmp, _session(Path(tmp)) as log:
            for rec in ({"type": "episode", "cloth": "gray_towel", "label": 1,
                         "readings": {"b": np.arange(45, dtype=np.float32).reshape(3, 15)}},
                        {"type": "label", "episode": 1, "label": 2},
                        {"type": "trial_start", "trial": "t1", "method": "Feedback-Tactile", "target_k": 1},
                        {"type": "attempt", "trial": "t1", "n": 1, "action": "lift", "predictions": [1, 1]},
                        {"type": "outcome", "trial": "t1", "outcome": "success", "failure_type": None}):
                log.append({**rec, "t_wall": 2.0})
            _VALID.append(log.file.read_bytes())
    path = root / "fuzz"
    path.mkdir()
    (path / LOG_FILE).write_bytes(_VALID[0])
    return path, read_session(path).records


def _reads_cleanly(root: Path):
    """read_logs, the reducer and summary on whatever is in ``root``: must not raise."""
    logs = read_logs(root)
    summary.render(summary.summarize(logs))
    for s in logs.sessions:
        assert all(record_problem(r) is None for r in s.records)
    return logs


@FAST
@given(st.lists(st.tuples(st.integers(0, 5), st.binary(max_size=40)), max_size=4))
def test_random_bytes_between_good_lines_lose_none_of_them(garbage):
    with _tmp() as tmp:
        path, good = _valid_file(Path(tmp))
        lines = (path / LOG_FILE).read_bytes().splitlines(keepends=True)
        for where, junk in sorted(garbage, reverse=True):
            lines.insert(min(where, len(lines)), junk + b"\n")   # its own line(s)
        (path / LOG_FILE).write_bytes(b"".join(lines))
        logs = _reads_cleanly(Path(tmp))
        assert [r["id"] for r in logs.sessions[0].records] == [r["id"] for r in good]
        assert logs.trials()[0].outcome == "success" and logs.episodes()[0].label == 2


@FAST
@given(st.data())
def test_a_mutated_valid_file_never_makes_the_reader_raise(data):
    with _tmp() as tmp:
        path, good = _valid_file(Path(tmp))
        raw = bytearray((path / LOG_FILE).read_bytes())
        for _ in range(data.draw(st.integers(1, 4))):
            op = data.draw(st.sampled_from(["flip", "cut", "copy", "insert", "truncate"]))
            i = data.draw(st.integers(0, max(0, len(raw) - 1)))
            j = data.draw(st.integers(i, min(len(raw), i + 300)))
            if op == "flip" and raw:
                raw[i] = data.draw(st.integers(0, 255))
            elif op == "cut":
                del raw[i:j]
            elif op == "copy":
                raw[j:j] = raw[i:j]
            elif op == "insert":
                raw[i:i] = data.draw(st.binary(max_size=20))
            else:
                del raw[i:]
        (path / LOG_FILE).write_bytes(bytes(raw))
        logs = _reads_cleanly(Path(tmp))
        ids = [r["id"] for s in logs.sessions for r in s.records]
        assert len(ids) == len(set(ids))          # duplicates counted once
        with SessionLog.open(path) as again:       # resuming it never raises on content either
            rid = again.append({"type": "label", "episode": 1, "label": 0})
            assert all(rid > r["id"] for r in again.records[:-1])


@FAST
@given(st.integers(0, 4), st.integers(0, 255), st.data())
def test_one_flipped_byte_costs_one_record_at_most(line_no, byte, data):
    with _tmp() as tmp:
        path, good = _valid_file(Path(tmp))
        lines = (path / LOG_FILE).read_bytes().splitlines(keepends=True)
        target = bytearray(lines[line_no + 1])
        at = data.draw(st.integers(0, len(target) - 2))   # not its newline
        if target[at] == byte:
            return
        target[at] = byte
        lines[line_no + 1] = bytes(target)
        (path / LOG_FILE).write_bytes(b"".join(lines))
        s = read_session(path)
        kept = [r["id"] for r in s.records]
        assert kept == [r["id"] for k, r in enumerate(good) if k != line_no + 1]
        assert s.problems


json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-2**80, 2**80), st.floats(allow_nan=False),
              st.text(max_size=6), st.sampled_from(["<f4", "|u1", "O", "<f8", "AAAA", "t1", *METHODS])),
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(
        st.sampled_from(["__ndarray__", "dtype", "shape", "data", "b", "n", "trial", "episode", "label",
                         "readings", "id", "type", "x"]), inner, max_size=4)),
    max_leaves=15)


@FEWER
@given(st.lists(st.fixed_dictionaries({"type": st.sampled_from(sorted(RECORD_TYPES)),
                                        "id": st.one_of(st.integers(0, 8), json_values)},
                                       optional={"t_wall": json_values, "trial": json_values,
                                                 "episode": json_values, "n": json_values,
                                                 "label": json_values, "readings": json_values,
                                                 "session_id": json_values, "x": json_values}),
                max_size=8))
def test_records_with_valid_checksums_and_any_content_are_read_or_reported(recs):
    """What an attacker with a text editor and zlib.crc32 can write."""
    with _tmp() as tmp:
        path, good = _valid_file(Path(tmp))
        with open(path / LOG_FILE, "ab") as fh:
            for rec in recs:
                payload = json.dumps({**rec, "id": rec["id"] if not isinstance(rec["id"], int) else rec["id"] + 100},
                                     separators=(",", ":")).encode()
                fh.write(b'{"crc":"%08x","rec":' % (zlib.crc32(payload) & 0xFFFFFFFF) + payload + b"}\n")
        logs = _reads_cleanly(Path(tmp))
        assert [r["id"] for r in logs.sessions[0].records][: len(good)] == [r["id"] for r in good]
