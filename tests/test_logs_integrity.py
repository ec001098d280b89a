"""Log integrity: a record schema per type, checked by the writer (nothing written when it fails)
and by the reader (a bad record is a Problem and is skipped; the reader never raises on content);
a duplicated record is reported and counted once."""

import argparse
import json
import zlib

import numpy as np
import pytest

from analysis.logs import LOG_FILE, SessionLog, read_logs, read_session
from analysis.verbs import summary


def raw_line(payload: bytes) -> bytes:
    """A log line with a valid checksum around any payload (what an attacker or a bug could write)."""
    return b'{"crc":"%08x","rec":' % (zlib.crc32(payload) & 0xFFFFFFFF) + payload + b"}\n"


def rec_line(rec: dict) -> bytes:
    return raw_line(json.dumps(rec, separators=(",", ":")).encode())


def _good_session(root, name="good"):
    with SessionLog.create(root, cloth="gray_towel", operator="o", session_id=name) as log:
        eid = log.append({"type": "episode", "cloth": "gray_towel", "label": 1,
                          "readings": {"b": np.zeros((5, 15), np.float32)}})
        log.append({"type": "trial_start", "trial": "t1", "method": "Feedback-Tactile", "cloth": "gray_towel",
                    "target_k": 1})
        log.append({"type": "attempt", "trial": "t1", "n": 1, "height_m": 0.239, "action": "lift"})
        log.append({"type": "outcome", "trial": "t1", "outcome": "success", "failure_type": None})
    return log, eid


DEEP = b"[" * 100_000 + b"]" * 100_000
BAD_PAYLOADS = {
    "id is a list": rec_line({"type": "episode", "id": [1], "t_wall": 0.0, "label": 1}),
    "trial is a dict": rec_line({"type": "trial_start", "id": 50, "t_wall": 0.0, "trial": {"a": 1}}),
    "attempt n is a str": rec_line({"type": "attempt", "id": 51, "t_wall": 0.0, "trial": "t1", "n": "2"}),
    "nested 100k deep": raw_line(b'{"type":"episode","id":52,"t_wall":0.0,"x":' + DEEP + b"}"),
    "array shape 1e23": rec_line({"type": "episode", "id": 53, "t_wall": 0.0, "readings": {
        "b": {"__ndarray__": {"dtype": "<f4", "shape": [1e23], "data": ""}}}}),
    "array of objects": rec_line({"type": "episode", "id": 54, "t_wall": 0.0, "x": {
        "__ndarray__": {"dtype": "|O", "shape": [1], "data": "AAAAAAAAAAA="}}}),
    "int session_id": rec_line({"type": "session", "id": 55, "t_wall": 0.0, "session_id": 7}),
    "readings is a list": rec_line({"type": "episode", "id": 56, "t_wall": 0.0, "label": 2,
                                    "readings": [1, 2, 3]}),
    "label is a str": rec_line({"type": "label", "id": 57, "t_wall": 0.0, "episode": 1, "label": "2"}),
    "episode ref is a float": rec_line({"type": "discard", "id": 58, "t_wall": 0.0, "episode": 1.5}),
    "huge int": raw_line(b'{"type":"episode","id":59,"t_wall":0.0,"x":' + b"9" * 5000 + b"}"),
    "not a dict": raw_line(b"[1,2,3]"),
    "t_wall is a str": rec_line({"type": "label", "id": 60, "t_wall": "now", "episode": 1, "label": 1}),
}


@pytest.mark.parametrize("name", sorted(BAD_PAYLOADS))
def test_the_reader_reports_and_skips_a_bad_record_with_a_valid_checksum(tmp_path, name):
    log, eid = _good_session(tmp_path, "good")
    with SessionLog.create(tmp_path, cloth="gray_towel", operator="o", session_id="hit") as hit:
        hit.append({"type": "episode", "cloth": "gray_towel", "label": 0,
                    "readings": {"b": np.zeros((3, 15), np.float32)}})
    before = hit.file.stat().st_size
    with open(hit.file, "ab") as fh:
        fh.write(BAD_PAYLOADS[name])
        fh.write(rec_line({"type": "label", "id": 99, "t_wall": 1.0, "episode": 1, "label": 3}))
    logs = read_logs(tmp_path)          # must not raise
    hit_problems = [p for p in logs.problems if p.file == str(hit.file)]
    assert len(hit_problems) == 1 and hit_problems[0].offset_or_line == before, logs.problems
    # the good record after the bad one, and the whole other session, are kept
    eps = {e.key: e for e in logs.episodes()}
    assert eps["hit/1"].label == 3
    assert eps[f"good/{eid}"].label == 1
    assert [t.outcome for t in logs.trials()] == ["success"]
    out = summary.summarize(logs)       # must not raise either
    assert out["episodes"]["total"] == 2
    assert summary.render(out)


def test_attempts_whose_n_are_int_and_str_do_not_break_the_trial(tmp_path):
    log, _ = _good_session(tmp_path)
    with open(log.file, "ab") as fh:
        fh.write(rec_line({"type": "attempt", "id": 80, "t_wall": 0.0, "trial": "t1", "n": "2"}))
    trials = read_logs(tmp_path).trials()
    assert [a["n"] for a in trials[0].attempts] == [1]


@pytest.mark.parametrize("record, field", [
    ({"type": "attempt", "trial": "T", "n": "2"}, "n"),
    ({"type": "attempt", "trial": {"a": 1}, "n": 1}, "trial"),
    ({"type": "episode", "readings": [1, 2]}, "readings"),
    ({"type": "episode", "readings": {"b": np.zeros((4, 3))}}, "readings"),
    ({"type": "episode", "readings": {"b": np.zeros((4, 15)), "t_mono": np.zeros(3)}}, "readings"),
    ({"type": "label", "episode": [1], "label": 1}, "episode"),
    ({"type": "label", "episode": 1}, "label"),
    ({"type": "label", "episode": 1, "label": 1, "session": 5}, "session"),
    ({"type": "experiment", "experiment": "e", "target_k": 1, "cloth": "c", "methods": ["Nope"],
      "trials_per_method": 1, "seed": 0}, "methods"),
    ({"type": "experiment", "experiment": "e", "target_k": 1}, "cloth"),
    ({"type": "trial_start", "trial": "t", "index": -1}, "index"),
    ({"type": "attempt", "trial": "t", "n": 1, "action": "jump"}, "action"),
    ({"type": "attempt", "trial": "t", "n": 1, "height_m": float("nan")}, "height_m"),
    ({"type": "outcome", "trial": "t", "outcome": "success", "attempts": 1.5}, "attempts"),
    ({"type": "episode", "label": 1, "t_wall": "now"}, "t_wall"),
    ({"type": "episode", "x": [[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[1]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]}, "nested"),
])
def test_the_writer_refuses_a_record_that_does_not_fit_its_schema_and_writes_nothing(tmp_path, record, field):
    log = SessionLog.create(tmp_path, cloth="c", operator="o", session_id="s")
    size = log.file.stat().st_size
    with pytest.raises((ValueError, TypeError), match=field):
        log.append(record)
    assert log.file.stat().st_size == size and len(log.records) == 1
    log.append({"type": "label", "episode": 0, "label": 1})   # the log goes on
    log.close()
    assert len(read_session(log.path).records) == 2


def test_an_attempt_with_a_str_n_appended_by_an_old_writer_does_not_take_the_folder_down(tmp_path):
    """The issue's case: append accepted it, then read_logs of the whole folder raised."""
    _good_session(tmp_path, "a_good")
    with SessionLog.create(tmp_path, cloth="c", operator="o", session_id="b_bad") as log:
        log.append({"type": "trial_start", "trial": "T", "method": "Random-Tactile", "target_k": 1})
        log.append({"type": "attempt", "trial": "T", "n": 1, "action": "redraw"})
    with open(log.file, "ab") as fh:
        fh.write(rec_line({"type": "attempt", "id": 3, "t_wall": 0.0, "trial": "T", "n": "2"}))
    logs = read_logs(tmp_path)
    assert len(logs.trials()) == 2 and len(logs.problems) == 1
    assert "n '2'" in logs.problems[0].message


def test_a_duplicated_record_is_reported_and_counted_once(tmp_path):
    with SessionLog.create(tmp_path, cloth="gray_towel", operator="o", session_id="s") as log:
        for k in range(3):
            log.append({"type": "episode", "cloth": "gray_towel", "label": k,
                        "readings": {"b": np.zeros((2, 15), np.float32)}})
    lines = log.file.read_bytes().splitlines(keepends=True)
    copy_at = sum(map(len, lines))
    (log.path / LOG_FILE).write_bytes(b"".join(lines) + lines[2])       # episode id 2 twice
    logs = read_logs(tmp_path)
    assert len(logs.episodes()) == 3
    assert [(p.offset_or_line, "twice" in p.message) for p in logs.problems] == [(copy_at, True)]
    out = summary.summarize(logs)
    assert out["episodes"]["total"] == 3 and len(out["problems"]) == 1


def test_a_different_record_reusing_an_id_is_reported_and_the_first_kept(tmp_path):
    with SessionLog.create(tmp_path, cloth="gray_towel", operator="o", session_id="s") as log:
        eid = log.append({"type": "episode", "cloth": "gray_towel", "label": 1})
    with open(log.file, "ab") as fh:
        fh.write(rec_line({"type": "label", "id": eid, "t_wall": 0.0, "episode": eid, "label": 3}))
    logs = read_logs(tmp_path)
    assert logs.episodes()[0].label == 1
    assert len(logs.problems) == 1 and f"id {eid}" in logs.problems[0].message


def test_reopening_a_log_with_bad_records_skips_them_and_never_reuses_their_ids(tmp_path):
    log, _ = _good_session(tmp_path)
    with open(log.file, "ab") as fh:
        fh.write(rec_line({"type": "attempt", "id": 40, "t_wall": 0.0, "trial": "t1", "n": "x"}))
    with SessionLog.open(log.path) as again:
        assert len(again.problems) == 1 and all(r["id"] != 40 for r in again.records)
        assert again.append({"type": "label", "episode": 1, "label": 2}) > 40


def test_docs_logs_md_has_one_table_per_record_type_true_to_the_schemas():
    import re

    from analysis.log_schema import COMMON, SCHEMAS
    from tests.helpers import REPO

    text = (REPO / "docs" / "logs.md").read_text()
    records = text[text.index("## Records"):text.index("## How the records fold")]
    sections = re.split(r"^### `(\w+)`\n", records, flags=re.M)
    documented = {}
    for name, body in zip(sections[1::2], sections[2::2]):
        rows = [line for line in body.splitlines() if line.startswith("| `")]
        documented[name] = {f for row in rows for f in re.findall(r"`(\w+)`", row.split("|")[1])}
    assert set(documented) == set(SCHEMAS)
    for name, schema in SCHEMAS.items():
        assert documented[name] == set(schema), name
        required = {f for f, spec in schema.items() if spec.required}
        rows = {f: row for row in records.split(f"### `{name}`\n")[1].split("###")[0].splitlines()
                if row.startswith("| `") for f in re.findall(r"`(\w+)`", row.split("|")[1])}
        assert {f for f, row in rows.items() if "| required" in row} == required, name
    common = records.split("Every record has:")[1].split("###")[0]
    assert {f for f in re.findall(r"^\| `(\w+)`", common, flags=re.M)} == set(COMMON)
