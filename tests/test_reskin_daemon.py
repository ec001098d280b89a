"""The ReSkin daemon over ZeroMQ on 127.0.0.1: stream, heartbeats, tare, start/stop, unplug."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from hw_daemons.commands import CommandClient, CommandFailed
from hw_daemons.config import load_config
from hw_daemons.reskin.daemon import ReskinDaemon, build
from hw_daemons.reskin.driver import ReskinSerial
from hw_daemons.reskin.framing import b_channels, encode_binary, temperatures
from hw_daemons.reskin.sim import REST_FRAMES, SimulatedSkin
from hw_daemons.streams import Subscriber
from tests.helpers import free_port
from tests.mocks.fake_reskin import REAL_DATA, FakeReskinBoard, real_frames


def endpoints():
    return f"tcp://127.0.0.1:{free_port()}", f"tcp://127.0.0.1:{free_port()}"


def collect(sub, until, timeout=5.0):
    """Messages until ``until(messages)`` is true (or the timeout)."""
    msgs, deadline = [], time.monotonic() + timeout
    while time.monotonic() < deadline and not until(msgs):
        m = sub.recv(timeout=0.1)
        if m is not None:
            msgs.append(m)
    return msgs


def of(msgs, topic):
    return [m for m in msgs if m.topic == topic]


@pytest.fixture
def sim_daemon():
    pub, cmd = endpoints()
    d = ReskinDaemon(SimulatedSkin(seed=0, board=2), pub, cmd)
    sub = Subscriber(pub, ["reskin", "reskin.tare", "hb.reskin"])
    d.start()
    client = CommandClient(cmd, timeout=3.0)
    yield d, sub, client
    client.close()
    sub.close()
    d.stop()


def test_sim_stream_batches_follow_the_contract(sim_daemon):
    d, sub, _ = sim_daemon
    msgs = collect(sub, lambda ms: sum(m.fields["n"] for m in of(ms, "reskin")) >= 400
                   and of(ms, "hb.reskin"))
    data = of(msgs, "reskin")
    assert sum(m.fields["n"] for m in data) >= 400
    for m in data:
        n = m.fields["n"]
        assert m.arrays["b"].shape == (n, 15) and m.arrays["b"].dtype == np.float32
        assert m.arrays["temp"].shape == (n, 5) and m.arrays["temp"].dtype == np.float32
        assert m.arrays["t_mono"].shape == (n,) and m.arrays["t_wall"].dtype == np.float64
        assert m.t_mono == m.arrays["t_mono"][-1]
    # consecutive batches: no seq gap, first_index continues, time rises
    idx = [m.fields["first_index"] for m in data]
    assert all(b == a + m.fields["n"] for a, b, m in zip(idx, idx[1:], data))
    assert sub.missed == 0
    t = np.concatenate([m.arrays["t_mono"] for m in data])
    assert np.all(np.diff(t) > 0)
    b = np.concatenate([m.arrays["b"] for m in data])
    assert np.abs(b.mean(0) - b_channels(np.asarray([REST_FRAMES[2]]))[0]).max() < 100
    hb = of(msgs, "hb.reskin")[-1].fields
    assert hb["state"] == "running" and hb["daemon"] == "reskin"
    assert {"frames", "drops", "parse_errors", "health", "rate_hz"} <= set(hb)


def test_tare_round_trip_returns_and_publishes_the_baseline(sim_daemon):
    d, sub, client = sim_daemon
    result = client.call("tare", n=200)
    assert result["n"] == 200 and len(result["baseline"]) == 15
    rest = b_channels(np.asarray([REST_FRAMES[2]]))[0]
    assert np.abs(np.asarray(result["baseline"]) - rest).max() < 100
    msgs = collect(sub, lambda ms: of(ms, "reskin.tare"))
    tare = of(msgs, "reskin.tare")[0]
    assert tare.arrays["baseline"].shape == (15,)
    assert np.allclose(tare.arrays["baseline"], result["baseline"], atol=1e-3)
    assert client.call("status")["baseline"] == pytest.approx(result["baseline"])


def test_tare_rejects_a_bad_count(sim_daemon):
    _, _, client = sim_daemon
    with pytest.raises(CommandFailed) as err:
        client.call("tare", n=0)
    assert err.value.code == "bad_argument" and "'n'" in str(err.value)
    with pytest.raises(CommandFailed) as err:
        client.call("tare", n="many")
    assert err.value.code == "bad_argument"


def test_stop_and_start_streaming(sim_daemon):
    d, sub, client = sim_daemon
    collect(sub, lambda ms: of(ms, "reskin"))
    stopped_at = client.call("stop")["index"]
    assert client.call("status")["streaming"] is False
    time.sleep(0.05)
    collect(sub, lambda ms: False, timeout=0.3)  # drain what was in flight
    assert not of(collect(sub, lambda ms: False, timeout=0.3), "reskin")
    client.call("start")
    first = of(collect(sub, lambda ms: of(ms, "reskin")), "reskin")[0]
    # readings read while stopped are skipped, not replayed
    assert first.fields["first_index"] > stopped_at


@pytest.mark.skipif(not REAL_DATA.exists(), reason="needs ../shared/data")
def test_serial_daemon_publishes_exact_readings_and_survives_unplug(tmp_path):
    board = FakeReskinBoard(tmp_path)
    pub, cmd = endpoints()
    d = ReskinDaemon(ReskinSerial(board.port, timeout=0.005, max_backoff=0.2), pub, cmd)
    sub = Subscriber(pub, ["reskin", "hb.reskin"])
    d.start()
    try:
        time.sleep(0.2)  # let the subscription reach the publisher
        frames = real_frames(400, start=9000)
        for i in range(0, 400, 20):
            board.send(frames[i : i + 20])
        msgs = collect(sub, lambda ms: sum(m.fields["n"] for m in of(ms, "reskin")) >= 400)
        data = of(msgs, "reskin")
        b = np.concatenate([m.arrays["b"] for m in data])
        temp = np.concatenate([m.arrays["temp"] for m in data])
        assert np.array_equal(b, b_channels(frames)) and np.array_equal(temp, temperatures(frames))

        board.unplug()
        msgs = collect(sub, lambda ms: any(m.fields["state"] == "device_gone" for m in of(ms, "hb.reskin")))
        gone = [m for m in of(msgs, "hb.reskin") if m.fields["state"] == "device_gone"]
        assert gone and "gone" in gone[-1].fields["last_error"]

        board.replug()
        msgs = collect(sub, lambda ms: any(m.fields["state"] == "running" for m in of(ms, "hb.reskin")))
        assert any(m.fields["state"] == "running" for m in of(msgs, "hb.reskin"))
        board.send(frames[:50])
        msgs = collect(sub, lambda ms: sum(m.fields["n"] for m in of(ms, "reskin")) >= 50)
        after = np.concatenate([m.arrays["b"] for m in of(msgs, "reskin")])
        assert np.array_equal(after, b_channels(frames[:50]))
        hb = collect(sub, lambda ms: of(ms, "hb.reskin"))
        assert of(hb, "hb.reskin")[-1].fields["health"]["reconnects"] == 1
    finally:
        sub.close()
        d.stop()
        board.close()


def test_serial_daemon_read_a_frame_at_a_time_sends_each_reading_as_a_batch_of_one(tmp_path):
    # the usual read at 400 Hz, one clean frame (ReskinSerial.read_frame -> ReskinDaemon._one_reading):
    # the same message as a batch of one, and a tare taken from such readings
    board = FakeReskinBoard(tmp_path)
    pub, cmd = endpoints()
    d = ReskinDaemon(ReskinSerial(board.port, timeout=0.005), pub, cmd)
    singles = []
    one_reading = d._one_reading
    d._one_reading = lambda *a: singles.append(a[0]) or one_reading(*a)
    sub = Subscriber(pub, ["reskin", "reskin.tare"])
    d.start()
    client = CommandClient(cmd, timeout=5.0)
    try:
        time.sleep(0.2)
        frames = real_frames(200, start=3000)
        board.send(frames[:10])                       # the decoder locks on these
        collect(sub, lambda ms: sum(m.fields["n"] for m in of(ms, "reskin")) >= 10)
        for i in range(10, 60):
            board.send(frames[i:i + 1])
            time.sleep(0.004)
        msgs = of(collect(sub, lambda ms: sum(m.fields["n"] for m in of(ms, "reskin")) >= 50), "reskin")
        assert singles, "no frame took the one-frame read"   # (a loaded machine may join a few reads)
        assert sum(m.fields["n"] for m in msgs) == 50 and msgs[0].fields["first_index"] == 10
        assert all(b.fields["first_index"] == a.fields["first_index"] + a.fields["n"] for a, b in zip(msgs, msgs[1:]))
        assert all(m.fields["health"] == {"stuck": False, "locked": True, "invalid_frames": 0, "dropped_bytes": 0}
                   for m in msgs)
        b = np.concatenate([m.arrays["b"] for m in msgs])
        temp = np.concatenate([m.arrays["temp"] for m in msgs])
        assert np.array_equal(b.view(np.uint32), b_channels(frames[10:60]).view(np.uint32))
        assert np.array_equal(temp.view(np.uint32), temperatures(frames[10:60]).view(np.uint32))
        t = np.concatenate([m.arrays["t_mono"] for m in msgs])
        assert all(m.arrays["t_mono"][-1] == m.t_mono and m.arrays["t_wall"][-1] == m.t_wall for m in msgs)
        assert np.all(np.diff(t) > 0) and d.counters["frames"] == 60 and d.source.decoder.totals["frames"] == 60

        def feed():
            for i in range(60, 200):
                board.send(frames[i:i + 1])
                time.sleep(0.003)

        writer = threading.Thread(target=feed)
        writer.start()
        result = client.call("tare", n=20)
        writer.join()
        # the mean of 20 consecutive readings sent after the call
        means = [b_channels(frames[k:k + 20]).astype(np.float64).mean(axis=0) for k in range(60, 181)]
        assert any(np.allclose(result["baseline"], m, rtol=0, atol=1e-9) for m in means)
    finally:
        client.close()
        sub.close()
        d.stop()
        board.close()


def test_build_from_the_sim_config():
    config = load_config(sim=True)
    d = build(config)
    assert isinstance(d.source, SimulatedSkin)
    assert d.pub_endpoint == config["daemons.reskin.pub"]


def test_sim_backend_reads_the_shared_world():
    from hw_daemons.world import World
    from hw_daemons.world.clock import ManualClock

    world = World(seed=3, clock=ManualClock())
    d = build(load_config(sim=True), world=world)
    assert d.clock is world.clock and d.source.clock is world.clock
    assert d.source.contact == world.tactile_delta
    world.clock.advance(0.5)
    assert len(d.source.read()) == 201  # 400 Hz of the world's time, t = 0 included


@pytest.mark.skipif(not REAL_DATA.exists(), reason="needs ../shared/data")
def test_serial_daemon_counts_garbage_and_says_where(tmp_path):
    board = FakeReskinBoard(tmp_path)
    pub, cmd = endpoints()
    d = ReskinDaemon(ReskinSerial(board.port, timeout=0.005), pub, cmd)
    sub = Subscriber(pub, ["reskin", "hb.reskin"])
    d.start()
    try:
        time.sleep(0.2)
        frames = real_frames(100, start=4000)
        board.send(encode_binary(frames[:50]) + b"\x13\x37 static \x00\xff" * 5 + encode_binary(frames[50:]))
        msgs = collect(sub, lambda ms: sum(m.fields["n"] for m in of(ms, "reskin")) >= 100
                       and any(m.fields["drops"] for m in of(ms, "hb.reskin")))
        b = np.concatenate([m.arrays["b"] for m in of(msgs, "reskin")])
        assert np.array_equal(b, b_channels(frames))
        hb = [m.fields for m in of(msgs, "hb.reskin") if m.fields["drops"]][-1]
        assert hb["drops"] == 1 and hb["parse_errors"] == 1
        assert hb["health"]["dropped_bytes"] == 60
        assert "stream byte" in hb["last_error"] and board.port in hb["last_error"]
    finally:
        sub.close()
        d.stop()
        board.close()


def test_tare_while_unplugged_fails_with_device_error(tmp_path):
    board = FakeReskinBoard(tmp_path)
    pub, cmd = endpoints()
    d = ReskinDaemon(ReskinSerial(board.port, timeout=0.005), pub, cmd)
    d.start()
    client = CommandClient(cmd, timeout=5.0, retries=1)
    try:
        board.unplug()
        with pytest.raises(CommandFailed) as err:
            client.call("tare", n=10)
        assert err.value.code == "device_error"
        assert "0 of 10 readings" in str(err.value) and "device_gone" in str(err.value)
        assert client.call("ping")["daemon"] == "reskin"  # still up
    finally:
        client.close()
        d.stop()
        board.close()
