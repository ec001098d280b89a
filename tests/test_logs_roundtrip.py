"""Session log: round trip, corrections, problems, crash safety."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from analysis.logs import LOG_FILE, LogError, SessionLog, decode_line, read_logs, read_session


def _episode(rng, n=50, label=1):
    return {
        "type": "episode",
        "cloth": "gray_towel",
        "intended_layers": label,
        "height_m": 0.237,
        "label": label,
        "readings": {
            "b": rng.normal(size=(n, 15)).astype(np.float32),
            "temp": np.full((n, 5), np.nan, np.float32),
            "t_mono": np.cumsum(rng.random(n)),
            "t_wall": 1.7e9 + np.cumsum(rng.random(n)),
        },
        "baseline": {"b": rng.normal(size=(3, 15)).astype(np.float32)},
    }


def test_arrays_round_trip_bit_exact_with_dtype_and_shape(tmp_path):
    rng = np.random.default_rng(0)
    arrays = {
        "f32": rng.normal(size=(7, 15)).astype(np.float32),
        "f64": np.array([np.nan, -0.0, np.inf, 1e-300]),
        "i16": np.arange(-5, 5, dtype=np.int16).reshape(2, 5),
        "u8": np.array([0, 255], np.uint8),
        "bool": np.array([True, False]),
        "big_endian": np.arange(3, dtype=">i4"),
        "empty": np.zeros((0, 15), np.float32),
        "scalar0d": np.array(3.5, np.float32),
    }
    with SessionLog.create(tmp_path, cloth="gray_towel", operator="ana") as log:
        rid = log.append({"type": "episode", "nested": {"deeper": [arrays, {"x": arrays["f32"]}]}, **arrays})
    rec = [r for r in read_session(log.path).records if r["id"] == rid][0]
    for name, arr in arrays.items():
        got = rec[name]
        assert got.shape == arr.shape and got.dtype.kind == arr.dtype.kind and got.dtype.itemsize == arr.dtype.itemsize
        assert got.tobytes() == arr.astype(arr.dtype.newbyteorder("=")).tobytes()
    np.testing.assert_array_equal(rec["nested"]["deeper"][1]["x"], arrays["f32"])
    assert rec["nested"]["deeper"][0]["u8"].dtype == np.uint8


def test_each_line_is_plain_json_with_a_checksum(tmp_path):
    import json
    import zlib

    with SessionLog.create(tmp_path, cloth="white towel", operator="bo", config={"k": 10}) as log:
        log.append({"type": "label", "episode": 0, "label": None})
    lines = (log.path / LOG_FILE).read_bytes().splitlines()
    assert len(lines) == 2
    outer = json.loads(lines[0])
    assert outer["rec"]["type"] == "session" and outer["rec"]["config"] == {"k": 10}
    payload = lines[0][len(b'{"crc":"00000000","rec":'):-1]
    assert int(outer["crc"], 16) == zlib.crc32(payload)
    assert log.session_id.endswith("_white_towel") and log.path.name == log.session_id


def test_session_id_collision_gets_a_suffix(tmp_path):
    a = SessionLog.create(tmp_path, cloth="gray_towel", operator="a", session_id="2026-12-14T05-12-03_gray_towel")
    b = SessionLog.create(tmp_path, cloth="gray_towel", operator="a", session_id="2026-12-14T05-12-03_gray_towel")
    assert a.session_id == "2026-12-14T05-12-03_gray_towel"
    assert b.session_id == "2026-12-14T05-12-03_gray_towel_2"
    assert read_session(b.path).meta["session_id"] == b.session_id


def test_append_rejects_bad_records_without_writing(tmp_path):
    with SessionLog.create(tmp_path, cloth="c", operator="o") as log:
        size = (log.path / LOG_FILE).stat().st_size
        with pytest.raises(ValueError, match="unknown record type"):
            log.append({"type": "nonsense"})
        with pytest.raises(TypeError, match=r"record\.readings\.b"):
            log.append({"type": "episode", "readings": {"b": np.array(["a"], dtype=object)}})
        with pytest.raises(ValueError, match="id"):
            log.append({"type": "label", "id": 5})
        assert (log.path / LOG_FILE).stat().st_size == size
    with pytest.raises(LogError):
        log.append({"type": "label", "episode": 0, "label": 1})


def test_threaded_appends_are_all_kept_with_unique_ids(tmp_path):
    log = SessionLog.create(tmp_path, cloth="c", operator="o")

    def work(k):
        for i in range(25):
            log.append({"type": "label", "episode": 0, "label": k % 4, "worker": k, "i": i})

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    log.close()
    s = read_session(log.path)
    assert not s.problems
    assert len(s.records) == 101
    assert len({r["id"] for r in s.records}) == 101


def test_corrections_resolve_last_wins_and_discard_restore(tmp_path):
    rng = np.random.default_rng(1)
    with SessionLog.create(tmp_path, cloth="gray_towel", operator="o") as log:
        e1 = log.append(_episode(rng, label=1))
        e2 = log.append(_episode(rng, label=2))
        e3 = log.append(_episode(rng, label=3))
        log.append({"type": "label", "episode": e1, "label": 0})
        log.append({"type": "label", "episode": e1, "label": 2})
        log.append({"type": "discard", "episode": e2, "reason": "slipped"})
        log.append({"type": "discard", "episode": e3, "reason": "oops"})
        log.append({"type": "restore", "episode": e3})
    logs = read_logs(tmp_path)
    assert not logs.problems
    eps = {e.id: e for e in logs.episodes(include_discarded=True)}
    assert eps[e1].label == 2 and eps[e1].original_label == 1 and eps[e1].relabeled
    assert eps[e2].discarded and eps[e2].discard_reason == "slipped"
    assert not eps[e3].discarded
    assert [e.id for e in logs.episodes()] == [e1, e3]
    assert logs.episode(f"{log.session_id}/{e1}").label == 2


def test_relabel_of_a_missing_episode_and_unknown_type_are_problems(tmp_path):
    rng = np.random.default_rng(2)
    with SessionLog.create(tmp_path, cloth="gray_towel", operator="o") as log:
        e1 = log.append(_episode(rng))
        log.append({"type": "label", "episode": 42, "label": 1})
    # Another tool (a newer version) wrote a record type we don't know.
    from analysis.logs import encode_record

    with open(log.file, "ab") as fh:
        fh.write(encode_record({"type": "future_thing", "id": 99, "t_wall": 0.0}))
    with SessionLog.open(log.path) as log2:
        log2.append({"type": "label", "episode": e1, "label": 3})
    logs = read_logs(tmp_path)
    msgs = [(p.file, p.offset_or_line, p.message) for p in logs.problems]
    assert len(msgs) == 2
    relabel = [m for m in msgs if "42" in m[2]][0]
    assert relabel[0] == str(log.file) and "does not exist" in relabel[2]
    # The offset points at the relabel record itself.
    data = log.file.read_bytes()
    assert decode_line(data[relabel[1]:data.index(b"\n", relabel[1])])["episode"] == 42
    assert any("future_thing" in m[2] for m in msgs)
    assert logs.episodes()[0].label == 3


def test_corrupt_line_in_the_middle_is_reported_and_records_after_it_kept(tmp_path):
    rng = np.random.default_rng(3)
    with SessionLog.create(tmp_path, cloth="gray_towel", operator="o") as log:
        for _ in range(3):
            log.append(_episode(rng))
    data = bytearray(log.file.read_bytes())
    starts = [0] + [i + 1 for i, c in enumerate(data) if c == 10][:-1]
    bad = starts[2] + 200
    data[bad] = ord("A") if data[bad] != ord("A") else ord("B")  # flip one byte of record 2
    log.file.write_bytes(bytes(data))
    s = read_session(log.path)
    assert [r["id"] for r in s.records] == [0, 1, 3]
    assert len(s.problems) == 1 and s.problems[0].offset_or_line == starts[2]
    assert "checksum" in s.problems[0].message


def test_torn_tail_reported_then_repaired_on_reopen(tmp_path):
    rng = np.random.default_rng(4)
    log = SessionLog.create(tmp_path, cloth="gray_towel", operator="o")
    log.append(_episode(rng))
    log.close()
    good_size = log.file.stat().st_size
    from analysis.logs import encode_record

    torn = encode_record({"type": "episode", "id": 2, "t_wall": 1.0, **_episode(rng)})[:333]
    with open(log.file, "ab") as fh:
        fh.write(torn)
    s = read_session(log.path)
    assert len(s.records) == 2
    assert [(p.offset_or_line, "tail" in p.message) for p in s.problems] == [(good_size, True)]

    log2 = SessionLog.open(log.path)
    assert log2.problems and log2.problems[0].offset_or_line == good_size
    rid = log2.append({"type": "label", "episode": 1, "label": 0})
    log2.close()
    assert (log.path / f"{LOG_FILE}.torn-{good_size}").read_bytes() == torn
    s = read_session(log.path)
    types = [r["type"] for r in s.records]
    assert types == ["session", "episode", "log_repair", "label"]
    assert s.records[-1]["id"] == rid and rid > 1
    # Still reported, now as a repair with the same place.
    assert len(s.problems) == 1 and s.problems[0].offset_or_line == good_size


def test_complete_last_record_missing_only_its_newline_is_kept(tmp_path):
    log = SessionLog.create(tmp_path, cloth="c", operator="o")
    log.append({"type": "label", "episode": 0, "label": 1})
    log.close()
    log.file.write_bytes(log.file.read_bytes()[:-1])
    assert len(read_session(log.path).records) == 2
    with SessionLog.open(log.path) as log2:
        log2.append({"type": "label", "episode": 0, "label": 2})
    s = read_session(log.path)
    assert [r["type"] for r in s.records] == ["session", "label", "label"] and not s.problems


def test_second_writer_process_is_refused(tmp_path):
    log = SessionLog.create(tmp_path, cloth="c", operator="o")
    code = f"from analysis.logs import SessionLog; SessionLog.open({str(log.path)!r})"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode != 0 and "another process" in r.stderr
    log.close()


WRITER = """
import sys, numpy as np
from analysis.logs import SessionLog
log = SessionLog.create(sys.argv[1], cloth="gray_towel", operator="crash", session_id="s")
print(log.path, flush=True)
rng = np.random.default_rng(0)
i = 0
while True:
    log.append({"type": "episode", "label": i % 4, "readings": {"b": rng.normal(size=(2000, 15)).astype(np.float32)}})
    i += 1
"""


def test_writer_killed_mid_stream_loses_at_most_one_record(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    path = Path(proc.stdout.readline().strip())
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and read_session(path).records.__len__() < 4:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    size = (path / LOG_FILE).stat().st_size
    s = read_session(path)
    assert len(s.records) >= 4
    assert [r["id"] for r in s.records] == list(range(len(s.records)))
    assert len(s.problems) <= 1  # a record cut mid-write, if the kill landed inside one
    if s.problems:
        assert "tail" in s.problems[0].message and s.problems[0].offset_or_line < size
    with SessionLog.open(path) as log:
        log.append({"type": "label", "episode": 1, "label": 0})
    s2 = read_session(path)
    assert [r["id"] for r in s2.records[: len(s.records)]] == [r["id"] for r in s.records]
    assert s2.records[-1]["type"] == "label" and len(s2.records) >= len(s.records) + 1
    np.testing.assert_array_equal(s2.records[1]["readings"]["b"], s.records[1]["readings"]["b"])


def test_failed_write_is_taken_back_so_the_next_record_is_clean(tmp_path, monkeypatch):
    import errno

    import analysis.logs as logs_mod
    from analysis.logs import LogDiskFull

    log = SessionLog.create(tmp_path, cloth="c", operator="o")
    real = logs_mod._write_all

    def half_then_disk_full(fd, data):
        real(fd, data[: len(data) // 2])
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(logs_mod, "_write_all", half_then_disk_full)
    with pytest.raises(LogDiskFull, match="disk is full") as caught:
        log.append({"type": "label", "episode": 0, "label": 1})
    assert caught.value.record_id == 1 and [r["id"] for r in log.held] == [1]
    assert not read_session(log.path).problems      # the half line was taken back
    monkeypatch.setattr(logs_mod, "_write_all", real)
    rid = log.append({"type": "label", "episode": 0, "label": 2})   # the held record goes first
    log.close()
    s = read_session(log.path)
    assert not s.problems and not log.held
    assert [(r["type"], r["id"], r.get("label")) for r in s.records] == [
        ("session", 0, None), ("label", 1, 1), ("label", rid, 2)]
    assert len(log.records) == 3


@pytest.mark.parametrize("record, message", [
    ({"type": "label", "label": 1}, "needs 'episode'"),
    ({"type": "label", "episode": 1, "label": 4}, "label 4"),
    ({"type": "episode", "label": True}, "label True"),
    ({"type": "outcome", "trial": "t", "outcome": "win"}, "outcome 'win'"),
    ({"type": "outcome", "trial": "t", "outcome": "success", "failure_type": "slipped"}, "does not go with"),
    ({"type": "attempt", "n": 1}, "needs 'trial'"),
])
def test_append_refuses_records_the_reader_would_ignore(tmp_path, record, message):
    with SessionLog.create(tmp_path, cloth="c", operator="o") as log:
        with pytest.raises(ValueError, match=message):
            log.append(record)
        assert len(read_session(log.path).records) == 1


def test_create_refuses_a_bad_session_id_or_config_without_leaving_a_folder(tmp_path):
    with pytest.raises(ValueError, match="session id"):
        SessionLog.create(tmp_path, cloth="c", operator="o", session_id="../escape")
    with pytest.raises(TypeError, match=r"record\.config\.f"):
        SessionLog.create(tmp_path, cloth="c", operator="o", config={"f": object()})
    assert list(tmp_path.iterdir()) == []


def test_a_saved_torn_tail_without_its_repair_record_is_still_reported(tmp_path):
    log = SessionLog.create(tmp_path, cloth="c", operator="o")
    log.close()
    size = log.file.stat().st_size
    # As if the process died right after cutting the tail, before logging the repair.
    (log.path / f"{LOG_FILE}.torn-{size}").write_bytes(b'{"crc":"0')
    s = read_session(log.path)
    assert [(p.offset_or_line, "cut off" in p.message) for p in s.problems] == [(size, True)]
