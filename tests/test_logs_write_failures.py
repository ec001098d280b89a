"""The writer notices its file vanished, was replaced or cut short, and the disk full or read-only:
a clear LogWriteError subclass, every record held in memory, earlier records intact, and
``retry`` writes them (re-creating the file, the replaced one kept aside) so nothing is lost."""

import errno
import os
import subprocess

import numpy as np
import pytest

import analysis.logs as logs_mod
from analysis.logs import (LOG_FILE, LogDiskFull, LogReadOnly, LogVanished, LogWriteError, SessionLog,
                           read_logs, read_session)


def _episode(n=20, label=1):
    return {"type": "episode", "cloth": "gray_towel", "label": label, "intended_layers": label,
            "readings": {"b": np.arange(n * 15, dtype=np.float32).reshape(n, 15)}}


def _labels(log):
    return [r.get("label") for r in read_session(log.path).records if r["type"] == "label"]


def test_deleting_the_log_mid_session_is_noticed_and_nothing_is_lost(tmp_path):
    log = SessionLog.create(tmp_path, cloth="gray_towel", operator="o", session_id="s")
    eid = log.append(_episode())
    log.append({"type": "label", "episode": eid, "label": 2})
    log.file.unlink()
    with pytest.raises(LogVanished) as caught:
        log.append({"type": "label", "episode": eid, "label": 3})
    msg = str(caught.value)
    assert f"the session log {log.file} was deleted while the session ran; nothing is lost" in msg
    assert "\n" not in msg and caught.value.record_id == 3 and caught.value.held == 1
    with pytest.raises(LogVanished):            # still gone: refused again, held in order
        log.append({"type": "label", "episode": eid, "label": 0})
    assert [r["label"] for r in log.held] == [3, 0]
    assert not log.file.exists()
    assert log.retry() == 2
    assert not log.held
    log.append({"type": "label", "episode": eid, "label": 1})
    log.close()
    logs = read_logs(tmp_path)
    assert [r["id"] for r in logs.sessions[0].records] == list(range(7))
    assert _labels(log) == [2, 3, 0, 1] and logs.episodes()[0].label == 1
    assert [("deleted" in p.message, "log repaired" in p.message) for p in logs.problems] == [(True, True)]


def test_a_replaced_log_is_kept_aside_never_overwritten(tmp_path):
    log = SessionLog.create(tmp_path, cloth="gray_towel", operator="o", session_id="s")
    eid = log.append(_episode())
    other = tmp_path / "other.jsonl"
    other.write_bytes(b"someone else's file\n")
    os.replace(other, log.file)
    with pytest.raises(LogVanished, match="was replaced by another file"):
        log.append({"type": "label", "episode": eid, "label": 2})
    aside = log.recreate()
    assert aside == log.path / f"{LOG_FILE}.replaced-1"
    assert aside.read_bytes() == b"someone else's file\n"
    log.retry()
    log.close()
    s = read_session(log.path)
    assert [r["type"] for r in s.records] == ["session", "episode", "label", "log_repair"]
    assert s.records[-1]["saved_to"] == aside.name


def test_a_deleted_session_folder_is_written_again(tmp_path):
    import shutil

    log = SessionLog.create(tmp_path, cloth="gray_towel", operator="o", session_id="s")
    eid = log.append(_episode())
    shutil.rmtree(log.path)
    with pytest.raises(LogVanished, match="was deleted"):
        log.append({"type": "discard", "episode": eid, "reason": "cloth folded"})
    log.retry()
    log.close()
    assert [r["type"] for r in read_session(log.path).records] == ["session", "episode", "discard", "log_repair"]


def test_a_log_cut_short_is_written_again_from_the_records_held(tmp_path):
    log = SessionLog.create(tmp_path, cloth="gray_towel", operator="o", session_id="s")
    eid = log.append(_episode())
    os.truncate(log.file, 10)
    with pytest.raises(LogVanished, match="cut short"):
        log.append({"type": "label", "episode": eid, "label": 0})
    log.retry()
    log.close()
    s = read_session(log.path)
    assert [r["type"] for r in s.records] == ["session", "episode", "label", "log_repair"]
    np.testing.assert_array_equal(s.records[1]["readings"]["b"], _episode()["readings"]["b"])
    assert (log.path / f"{LOG_FILE}.replaced-1").stat().st_size == 10   # the cut file, kept aside


def _mount(args, target):
    r = subprocess.run(["mount", *args, str(target)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount here ({r.stderr.strip() or r.returncode}); needs root")


@pytest.fixture
def small_disk(tmp_path):
    """A 192 KiB tmpfs: a disk that really fills up."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    _mount(["-t", "tmpfs", "-o", "size=192k", "tmpfs"], mnt)
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_a_full_disk_holds_the_record_and_keeps_earlier_records_intact(small_disk):
    log = SessionLog.create(small_disk, cloth="gray_towel", operator="o", session_id="s")
    written = []
    with pytest.raises(LogDiskFull) as caught:
        for i in range(1000):
            written.append(log.append(_episode(n=200, label=i % 4)))
    msg = str(caught.value)
    assert "disk is full" in msg and "nothing is lost" in msg and "\n" not in msg
    assert caught.value.record_id == len(written) + 1 and len(log.held) == 1
    s = read_session(log.path)                    # earlier records intact, no torn line
    assert not s.problems and [r["id"] for r in s.records] == [0, *written]
    with pytest.raises(LogDiskFull):             # still full: the next record is held too
        log.append({"type": "label", "episode": written[0], "label": 3})
    assert len(log.held) == 2
    # the operator makes room (here: the disk grows), then the run continues
    subprocess.run(["mount", "-o", "remount,size=4m", str(small_disk)], check=True)
    assert log.retry() == 2 and not log.held
    log.close()
    s = read_session(log.path)
    assert not s.problems and [r["id"] for r in s.records] == list(range(len(written) + 3))


def test_a_full_disk_at_create_is_one_clear_error_and_leaves_no_session(small_disk):
    (small_disk / "filler").write_bytes(b"\0" * (188 * 1024))
    with pytest.raises(LogDiskFull, match=f"cannot create a session in {small_disk}"):
        for _ in range(50):   # the folder itself may fit; the records do not
            SessionLog.create(small_disk, cloth="gray_towel", operator="o",
                              config={"pad": "x" * 8000})
    assert sorted(p.name for p in small_disk.iterdir() if p.is_dir()) == []


@pytest.fixture
def read_only_view(tmp_path):
    """``tmp_path/rw`` and a read-only bind mount of it at ``tmp_path/ro``."""
    rw, ro = tmp_path / "rw", tmp_path / "ro"
    rw.mkdir()
    ro.mkdir()
    _mount(["--bind", str(rw)], ro)
    r = subprocess.run(["mount", "-o", "remount,bind,ro", str(ro)], capture_output=True, text=True)
    if r.returncode != 0:
        subprocess.run(["umount", str(ro)])
        pytest.skip(f"cannot make a read-only bind mount ({r.stderr.strip()})")
    yield rw, ro
    subprocess.run(["umount", "-l", str(ro)], check=False)


def test_a_read_only_folder_is_one_clear_error_at_create_and_open(read_only_view):
    rw, ro = read_only_view
    with pytest.raises(LogReadOnly, match=f"cannot create a session in {ro}: Read-only file system"):
        SessionLog.create(ro, cloth="gray_towel", operator="o")
    with SessionLog.create(rw, cloth="gray_towel", operator="o", session_id="s") as log:
        log.append(_episode())
    with pytest.raises(LogReadOnly, match="Read-only file system"):
        SessionLog.open(ro / "s")
    assert len(read_session(ro / "s").records) == 2        # reading it still works


def test_a_write_refused_read_only_mid_session_holds_the_record(tmp_path, monkeypatch):
    """A file system remounted read-only under an open file (e.g. after a disk error) cannot be
    produced without a failing disk; the writer's answer to errno 30 is tested by injecting it."""
    log = SessionLog.create(tmp_path, cloth="gray_towel", operator="o", session_id="s")
    real = logs_mod._write_all

    def read_only(fd, data):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(logs_mod, "_write_all", read_only)
    with pytest.raises(LogReadOnly, match="Read-only file system") as caught:
        log.append(_episode())
    assert isinstance(caught.value, LogWriteError) and caught.value.record_id == 1
    with pytest.raises(LogReadOnly):
        log.retry()
    monkeypatch.setattr(logs_mod, "_write_all", real)
    assert log.retry() == 1
    log.close()
    assert [r["id"] for r in read_session(log.path).records] == [0, 1]


def test_recreating_into_a_protected_folder_is_refused_then_succeeds(tmp_path):
    log = SessionLog.create(tmp_path, cloth="gray_towel", operator="o", session_id="s")
    log.append(_episode())
    log.file.unlink()
    r = subprocess.run(["chattr", "+i", str(log.path)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"chattr +i not supported here ({r.stderr.strip()})")
    try:
        with pytest.raises(LogVanished):
            log.append({"type": "label", "episode": 1, "label": 0})
        with pytest.raises(LogReadOnly, match="cannot write the session log .* again"):
            log.retry()
        assert len(log.held) == 1
    finally:
        subprocess.run(["chattr", "-i", str(log.path)], check=True)
    log.retry()
    log.close()
    assert [r["type"] for r in read_session(log.path).records] == ["session", "episode", "label", "log_repair"]
