"""The always-visible status: daemons' liveness, skin rate and drops, the live plot."""

from __future__ import annotations

import numpy as np
import pytest

from station.recorder import Recorder
from station.rig import DaemonState
from station.widgets.reskin_plot import ReskinPlot
from station.widgets.status_panel import summarize_daemon
from tests.station_ui_helpers import SIZE, fake_engine, screen_text, station, until


def feed(recorder: Recorder, n: int, start: int, pinch: float = 0.0) -> None:
    t = (start + np.arange(n)) / 400.0
    b = np.full((n, 15), 100.0, np.float32)
    b[:, 2] += pinch
    recorder.feed(b, np.full((n, 5), 21.0, np.float32), t, t + 1.7e9, first_index=start)


async def test_status_shows_each_daemon_rate_drops_and_session(tmp_path):
    engine = fake_engine(tmp_path)
    engine.rig.recorder = recorder = Recorder()
    engine.rig.health = lambda: [
        DaemonState("reskin", "alive", "running", {"rate_hz": 401.2, "drops": 2}),
        DaemonState("delta", "stale", "running", {"health": {"closed": False}}),
        DaemonState("franka", "gone", "device_gone", {"last_error": "no FCI", "health": {"z": 0.26}}),
    ]
    feed(recorder, 100, 0)
    feed(recorder, 100, 150)      # 50 readings missing on the wire
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await until(pilot, lambda: "reskin" in screen_text(app), "status drawn")
        text = screen_text(app)
        assert "reskin alive" in text and "401 Hz" in text and "drops 52" in text
        assert "delta stale" in text and "open" in text
        assert "franka gone" in text and "device_gone" in text and "no FCI" in text
        assert engine.log.path.name in text and "gray_towel" in text


async def test_live_plot_follows_the_recorder_and_shows_a_pinch(tmp_path):
    engine = fake_engine(tmp_path)
    engine.rig.recorder = recorder = Recorder()
    app = station(engine, plot_hz=20)
    async with app.run_test(size=SIZE) as pilot:
        feed(recorder, 800, 0)
        feed(recorder, 400, 800, pinch=300.0)          # chip 0's Bz rises by 300 µT
        await until(pilot, lambda: app.plot.readings_shown == 1200, "plot caught up")
        frames = app.plot_frames
        await until(pilot, lambda: app.plot_frames > frames + 2, "plot keeps refreshing")
        line = "".join(seg.text for seg in app.plot.render_line(2))   # "cen Bz"
        assert line.startswith("cen Bz") and "+300µT" in line
        assert "█" in line and "▁" in line                              # low before, high after
        flat = "".join(seg.text for seg in app.plot.render_line(0))     # "cen Bx" did not move
        assert "+0µT" in flat and "█" not in flat


def test_plot_rejects_readings_of_the_wrong_shape():
    plot = ReskinPlot()
    with pytest.raises(ValueError, match=r"shape \(n, 15\).*\(10, 20\)"):
        plot.show_readings(np.zeros((10, 20)))


def test_daemon_summary_words():
    assert summarize_daemon("reskin", "alive", "running", {"rate_hz": 400.0, "drops": 0}).detail \
        == "  400 Hz drops 0"
    assert summarize_daemon("delta", "alive", "running", {"health": {"closed": True}}).detail == "closed"
    assert summarize_daemon("franka", "alive", "running",
                            {"health": {"position": [0.45, 0.0, 0.237]}}).detail == "z 237.0 mm"
