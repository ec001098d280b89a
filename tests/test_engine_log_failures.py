"""The session log cannot be written (deleted, disk full, read-only): the run pauses, nothing is lost.

The writer (analysis.logs) raises a LogWriteError and holds the record; the
engine turns that into a pause with the log's message (on the station's
screen, one line headless), nothing moves until the operator continues, and
continuing makes the log write what it holds.
"""

from __future__ import annotations

import threading
import time

from analysis.logs import read_logs, read_session
from station.engine import Engine
from station.events import Paused, Resumed
from station.headless import run_headless
from station.policies import FIXED_OPEN_LOOP
from tests.station_ui_helpers import SIZE, fake_engine, keyboard_ready, robot_idle, station, until
from tests.test_engine_fakes import FakeModel, FakeRig


def test_a_deleted_log_pauses_the_run_until_continued_and_loses_nothing(tmp_path):
    rig = FakeRig()
    eng = Engine.create(tmp_path, rig, cloth="gray_towel", operator="t", model=FakeModel(),
                        session_id="s")
    events = []
    eng.control.subscribe(events.append)
    first = eng.collection.collect_episode(1)
    eng.log.file.unlink()                              # someone deletes session.jsonl
    second = eng.collection.collect_episode(2)         # its record is held; the run pauses
    assert eng.control.pause_source == "log" and eng.state == "paused"
    assert "deleted" in events[-1].message and isinstance(events[-1], Paused)
    eng.collection.label_episode(second.episode_id, 2)  # held too (the UI thread never blocks)
    n_calls = len(rig.calls)
    worker = threading.Thread(target=lambda: eng.collection.collect_episode(3))
    worker.start()
    time.sleep(0.2)
    assert len(rig.calls) == n_calls                   # nothing moves while paused
    eng.control.continue_run()                         # the log is written again
    worker.join(5)
    assert not worker.is_alive() and isinstance(events[-1], Resumed)
    eng.close()
    recs = read_session(tmp_path / "s").records
    episodes = [r["id"] for r in recs if r["type"] == "episode"]
    assert episodes[:2] == [first.episode_id, second.episode_id] and len(episodes) == 3
    assert [r["label"] for r in recs if r["type"] == "label"] == [2]
    assert any(r["type"] == "log_repair" for r in recs)


async def test_the_station_shows_the_log_pause_and_r_writes_the_records(tmp_path):
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await keyboard_ready(pilot, app)
        engine.log.file.unlink()
        await pilot.press("space")                     # the episode's record cannot be written
        await robot_idle(pilot, app)
        await until(pilot, lambda: "session log" in str(app.banner.render()), "pause banner")
        assert "PAUSED" in str(app.banner.render()) and engine.state == "paused"
        await pilot.press("r")
        await until(pilot, lambda: engine.state == "idle", "written again")
        assert not app.banner.has_class("-shown")
    assert len([r for r in read_session(engine.log.path).records if r["type"] == "episode"]) == 1


def test_a_headless_run_says_it_in_one_line_retries_and_keeps_every_trial(tmp_path, monkeypatch):
    from station.headless import _PauseWatcher

    monkeypatch.setattr(_PauseWatcher, "LOG_RETRY_S", 0.1)
    lines = []
    deleted = []

    def say(line):
        lines.append(line)
        if line.startswith("trial 1/") and not deleted:
            deleted.append(True)
            (tmp_path / "night" / "session.jsonl").unlink()
    table = run_headless({}, methods=[FIXED_OPEN_LOOP], trials_per_method=4, seed=0,
                         auto_judge=True, rig=FakeRig(), logs_dir=tmp_path, models_dir=tmp_path,
                         session="night", say=say)
    paused = [line for line in lines if line.startswith("PAUSED")]
    assert len(paused) == 1 and "session log" in paused[0] and "deleted" in paused[0]
    assert table is not None and sum(r.n for r in table.rows) == 4
    trials = read_logs(tmp_path).trials()
    assert len(trials) == 4 and all(t.status == "done" for t in trials)


def test_a_full_disk_pauses_collection_until_space_is_freed(tmp_path):
    import subprocess

    import pytest

    mnt = tmp_path / "small"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a small disk here ({r.stderr.strip() or r.returncode}); needs root")
    try:
        rig = FakeRig()
        eng = Engine.create(mnt, rig, cloth="gray_towel", operator="t", model=FakeModel(),
                            session_id="s")
        made = 0
        while eng.state != "paused" and made < 50:
            eng.collection.collect_episode(made % 4)
            made += 1
        assert eng.control.pause_source == "log" and "full" in eng.control.pause_reason
        eng.control.continue_run()                      # still full: still paused, said again
        assert eng.state == "paused"
        subprocess.run(["mount", "-o", "remount,size=8m", str(mnt)], check=True)
        eng.control.continue_run()
        assert eng.state == "idle"
        eng.close()
        kept = [r for r in read_session(mnt / "s").records if r["type"] == "episode"]
        assert len(kept) == made                        # every episode, the held one too
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)
