"""The ReSkin serial driver over a pty pair and pyserial's loop://."""

from __future__ import annotations

import time

import numpy as np
import pytest

from hw_daemons.reskin.driver import PortUnavailable, ReskinSerial
from hw_daemons.reskin.framing import FRAME_BYTES, encode_ascii, encode_binary
from tests.mocks.fake_reskin import REAL_DATA, FakeReskinBoard, float_with_crlf, real_frames, shock_frames

pytestmark = pytest.mark.skipif(not REAL_DATA.exists(), reason="needs ../shared/data")


@pytest.fixture
def board(tmp_path):
    b = FakeReskinBoard(tmp_path)
    yield b
    b.close()


def bits(a):
    return np.ascontiguousarray(a, dtype=np.float32).view(np.uint32)


def pump(drv: ReskinSerial, board: FakeReskinBoard, data: bytes, chunk: int = 2000):
    """Write ``data`` in chunks (a pty buffer is small) and read after each."""
    batches = []
    for i in range(0, len(data), chunk):
        board.send(data[i : i + chunk])
        batches.append(drv.read())
    batches += drain(drv)
    return batches


def drain(drv: ReskinSerial, idle_reads: int = 3):
    batches, idle = [], 0
    while idle < idle_reads:
        b = drv.read()
        batches.append(b)
        idle = idle + 1 if len(b) == 0 and (b.decoded is None) else 0
    return batches


def readings_of(batches):
    return np.concatenate([b.readings for b in batches])


def test_pty_readings_are_bit_identical_with_rising_timestamps(board):
    frames = real_frames(3000, start=11000)
    with ReskinSerial(board.port, timeout=0.01) as drv:
        batches = pump(drv, board, encode_binary(frames))
    got = readings_of(batches)
    assert np.array_equal(bits(got), bits(frames))
    t = np.concatenate([b.t_mono for b in batches])
    wall = np.concatenate([b.t_wall for b in batches])
    assert len(t) == len(got) and np.all(np.diff(t) > 0)
    assert abs(wall[-1] - time.time()) < 5.0


def test_pty_survives_garbage_crlf_floats_and_shock(board):
    frames = real_frames(400, start=2000).copy()
    frames[:, 2] = float_with_crlf(926.0)
    noise = np.random.default_rng(1).integers(0, 256, 500, dtype=np.uint8).tobytes()
    data = (encode_binary(frames[:150])[40:] + noise + encode_binary(frames[150:250])
            + encode_binary(frames[250:251])[:33] + encode_binary(shock_frames(30))
            + encode_binary(frames[251:]))
    with ReskinSerial(board.port, timeout=0.01) as drv:
        got = readings_of(pump(drv, board, data, chunk=777))
        totals = drv.decoder.totals
    assert np.array_equal(bits(got), bits(np.delete(frames, 250, axis=0)[1:]))
    assert totals["invalid_frames"] == 30
    assert totals["dropped_runs"] == 3
    assert totals["dropped_bytes"] == (FRAME_BYTES - 40) + 500 + 33


def test_ascii_firmware_over_pty(board):
    frames = real_frames(500)
    with ReskinSerial(board.port, fmt="ascii", timeout=0.01) as drv:
        got = readings_of(pump(drv, board, encode_ascii(frames)))
    # the first line is dropped: the port may have opened mid-line
    assert np.abs(got - frames[1:]).max() <= 0.0051


def test_unplug_and_replug_are_survived_and_counted(board):
    frames = real_frames(600, start=30000)
    drv = ReskinSerial(board.port, timeout=0.01, max_backoff=0.2)
    drv.open()
    got = readings_of(pump(drv, board, encode_binary(frames[:200])))
    board.send(encode_binary(frames[200:201])[:40])  # cable yanked mid-frame
    drv.read()
    board.unplug()
    for _ in range(5):
        assert len(drv.read()) == 0
    assert drv.state == "device_gone" and drv.disconnects == 1
    assert "gone" in drv.last_error
    board.replug()
    deadline = time.monotonic() + 5.0
    while drv.state != "running" and time.monotonic() < deadline:
        drv.read()
    assert drv.state == "running" and drv.reconnects == 1
    after = readings_of(pump(drv, board, encode_binary(frames[201:])))
    drv.close()
    assert np.array_equal(bits(got), bits(frames[:200]))
    assert np.array_equal(bits(after), bits(frames[201:]))
    assert drv.decoder.totals["dropped_bytes"] == 40


def test_a_real_port_is_read_from_its_descriptor_not_through_pyserial(board, monkeypatch):
    # pyserial's read (select + ioctl around it) was most of the daemon's CPU at 400 Hz
    import serial

    def no_pyserial(*args, **kwargs):
        raise AssertionError("pyserial read used for a device path")

    monkeypatch.setattr(serial.Serial, "read", no_pyserial)
    monkeypatch.setattr(serial.Serial, "in_waiting", property(no_pyserial))
    frames = real_frames(500, start=7000)
    with ReskinSerial(board.port, timeout=0.01) as drv:
        got = readings_of(pump(drv, board, encode_binary(frames)))
    assert np.array_equal(bits(got), bits(frames))


def test_ready_with_nothing_to_read_is_a_device_gone(board):
    # a USB serial device unplugged on Linux polls readable and reads empty (pyserial's rule too)
    import os
    import select

    drv = ReskinSerial(board.port, timeout=0.01)
    drv.open()
    r, w = os.pipe()
    os.close(w)                                   # a pipe without writer: readable, reads b""
    drv._fd, drv._poll = r, select.poll()
    drv._poll.register(r, select.POLLIN)
    try:
        assert len(drv.read()) == 0
        assert drv.state == "device_gone" and drv.disconnects == 1
        assert "returned no data" in drv.last_error
    finally:
        os.close(r)
        drv.close()


def test_loop_url_round_trip():
    frames = real_frames(300, start=40000)
    data = encode_binary(frames)
    batches = []
    with ReskinSerial("loop://", timeout=0.01) as drv:
        for i in range(0, len(data), 3000):  # loop:// holds at most 4096 bytes
            drv.write(data[i : i + 3000])
            batches += drain(drv, idle_reads=1)
    got = readings_of(batches)
    assert np.array_equal(bits(got), bits(frames))


def test_missing_port_raises_a_clear_error(tmp_path):
    missing = str(tmp_path / "usb-nothing-here")
    with pytest.raises(PortUnavailable, match="usb-nothing-here"):
        ReskinSerial(missing).open()


def test_read_before_open_is_a_programming_error():
    with pytest.raises(RuntimeError, match="before open"):
        ReskinSerial("loop://").read()


def test_socket_url_and_reconnect_after_the_peer_goes_away():
    import socket as sk

    frames = real_frames(200, start=50000)
    server = sk.socket()
    server.setsockopt(sk.SOL_SOCKET, sk.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    url = f"socket://127.0.0.1:{server.getsockname()[1]}"
    drv = ReskinSerial(url, timeout=0.01, max_backoff=0.2)
    drv.open()
    conn, _ = server.accept()
    try:
        conn.sendall(encode_binary(frames[:100]))
        got = readings_of(drain(drv, idle_reads=5))
        assert np.array_equal(bits(got), bits(frames[:100]))
        conn.close()  # the far end goes away
        deadline = time.monotonic() + 5
        while drv.state != "device_gone" and time.monotonic() < deadline:
            drv.read()
        assert drv.state == "device_gone"
        while drv.state != "running" and time.monotonic() < deadline:
            drv.read()
        assert drv.reconnects == 1
        conn, _ = server.accept()
        conn.sendall(encode_binary(frames[100:]))
        got = readings_of(drain(drv, idle_reads=5))
        assert np.array_equal(bits(got), bits(frames[100:]))
    finally:
        drv.close()
        conn.close()
        server.close()
