"""The simulated skin has the real sensor's character and goes through the real decoder."""

from __future__ import annotations

import numpy as np
import pytest

from hw_daemons.reskin.framing import AsciiFrameDecoder, FrameDecoder, b_channels, temperatures
from hw_daemons.reskin.sim import REST_FRAMES, SimulatedSkin
from hw_daemons.world.clock import ManualClock
from tests.mocks.fake_reskin import REAL_DATA


def skin(seed=0, board=1, contact=None):
    clock = ManualClock()
    return SimulatedSkin(seed=seed, board=board, contact=contact, clock=clock), clock


def test_rate_follows_the_clock():
    s, clock = skin()
    assert len(s.read()) == 1  # the reading at t = 0
    clock.advance(1.0)
    batch = s.read()
    assert len(batch) == 400
    assert np.allclose(np.diff(batch.t), 1 / 400)
    assert batch.t[-1] == pytest.approx(1.0)
    assert len(s.read()) == 0


def test_noise_and_quantization_match_the_real_sensor():
    s, _ = skin(seed=3)
    b = b_channels(s.read(4000).readings).astype(np.float64)
    std = np.diff(b, axis=0).std(0) / np.sqrt(2)  # white noise, whatever the drift
    xy, z = std.reshape(5, 3)[:, :2], std.reshape(5, 3)[:, 2]
    assert np.allclose(xy, 3.2, atol=0.6) and np.allclose(z, 4.7, atol=0.8)
    q = b.reshape(-1, 5, 3)
    assert np.allclose(q[:, :, :2] / 0.2, np.round(q[:, :, :2] / 0.2), atol=1e-3)
    assert np.allclose(q[:, :, 2] / 0.3227, np.round(q[:, :, 2] / 0.3227), atol=1e-2)


def test_baselines_are_the_boards_and_drift_by_tens_of_microtesla():
    for board in (1, 2, 3):
        s, clock = skin(seed=1, board=board)
        r = s.read(400).readings
        rest = np.asarray(REST_FRAMES[board], np.float32)
        assert np.abs(b_channels(r).mean(0) - b_channels(rest[None])[0]).max() < 100
        t = temperatures(r)
        assert (t >= 19).all() and (t <= 25).all()
    s, clock = skin(seed=4)
    first = b_channels(s.read(400).readings).mean(0)
    clock.advance(600.0)
    s.read()
    last = b_channels(s.read(400).readings).mean(0)
    drift = np.abs(last - first)
    assert 5 < np.median(drift) < 100


def test_contact_delta_is_added():
    delta = np.zeros(15)
    s, _ = skin(seed=2, contact=lambda: delta)
    rest = b_channels(s.read(400).readings).mean(0)
    delta[:] = 400.0
    pressed = b_channels(s.read(400).readings).mean(0)
    assert np.allclose(pressed - rest, 400.0, atol=15)


def test_same_seed_same_readings_however_read():
    a, _ = skin(seed=9)
    b, _ = skin(seed=9)
    whole = a.read(1000).readings
    parts = np.concatenate([b.read(n).readings for n in (1, 7, 300, 692)])
    assert np.array_equal(whole, parts)
    c, _ = skin(seed=10)
    assert not np.array_equal(whole, c.read(1000).readings)


def test_sim_bytes_go_through_the_real_decoders():
    s, _ = skin(seed=5)
    data, batch = s.read_bytes(500)
    out = FrameDecoder().feed(data)
    assert np.array_equal(out.readings, batch.readings)
    data, batch = s.read_bytes(500, fmt="ascii")
    out = AsciiFrameDecoder(skip_first_line=False).feed(data)
    assert np.abs(out.readings - batch.readings).max() <= 0.0051


def test_bad_board_is_rejected():
    with pytest.raises(ValueError, match="board"):
        SimulatedSkin(board=7)


@pytest.mark.skipif(not REAL_DATA.exists(), reason="needs ../shared/data")
def test_stored_constants_are_the_real_rest_baselines():
    d = np.load(REAL_DATA)
    for board, frame in REST_FRAMES.items():
        rest = (d["port"] == board) & (d["contact"] == 0)
        assert np.allclose(d["reskin"][rest].astype(np.float64).mean(0), frame, atol=0.051)


def test_simulated_board_on_a_pty_feeds_the_real_driver():
    import threading

    from hw_daemons.reskin.driver import ReskinSerial
    from hw_daemons.reskin.sim import serve_pty

    ready, got = threading.Event(), {}
    skin_ = SimulatedSkin(seed=1)

    def on_ready(path):
        got["drv"] = ReskinSerial(path, timeout=0.01)
        got["drv"].open()  # open before any byte is written: opening flushes input
        ready.set()

    t = threading.Thread(target=serve_pty, args=(skin_,), kwargs={"seconds": 0.5, "on_ready": on_ready})
    t.start()
    assert ready.wait(5)
    drv, n = got["drv"], 0
    while t.is_alive():
        n += len(drv.read())
    n += len(drv.read())
    drv.close()
    t.join()
    assert n >= 100 and drv.decoder.totals["dropped_bytes"] == 0
