"""The wire protocol: round trips, gaps, timeouts, malformed messages, version mismatch."""

import threading
import time

import msgpack
import numpy as np
import pytest
import zmq

from hw_daemons import protocol as P
from hw_daemons.commands import CommandClient, CommandFailed, CommandServer, DaemonUnavailable
from hw_daemons.daemon import CommandError, Daemon, command
from hw_daemons.heartbeat import ALIVE, GONE, STALE, Liveness
from hw_daemons.streams import Publisher, Subscriber
from tests.helpers import free_port


def ep():
    return f"tcp://127.0.0.1:{free_port()}"


def test_stream_message_round_trip_keeps_arrays_exact():
    b = np.random.default_rng(0).normal(size=(7, 15)).astype(np.float32)
    t = np.linspace(0, 1, 7)
    msg = P.StreamMessage("reskin", "reskin", 3, 1.5, 1e9, {"b": b, "t_mono": t}, {"n": 7})
    out = P.StreamMessage.decode(msg.encode())
    assert out.topic == "reskin" and out.seq == 3 and out.fields == {"n": 7}
    assert out.arrays["b"].dtype == np.float32 and np.array_equal(out.arrays["b"], b)
    assert np.array_equal(out.arrays["t_mono"], t)


def test_empty_and_big_endian_arrays_travel():
    a = np.arange(4, dtype=">f4")
    out = P.StreamMessage.decode(P.StreamMessage("x", "s", 0, 0, 0, {"a": a, "e": np.zeros((0, 15), np.float32)}).encode())
    assert np.array_equal(out.arrays["a"], a) and out.arrays["e"].shape == (0, 15)


@pytest.mark.parametrize("seq", [0, 1, 2**64 - 1, -1, -2**63])   # what msgpack can carry
@pytest.mark.parametrize("t", [0, 1.5, np.float64(-2.25), np.float32(3.5), float("inf")])
def test_the_header_written_entry_by_entry_is_the_map_msgpack_gives(seq, t):
    # encode_stream writes the header's entries itself (seq as a uint64 when it fits); fields may
    # come already packed (reskin.wire.one_reading_fields)
    fields = {"n": 1, "health": {"stuck": True}}
    for given in (fields, msgpack.packb(fields)):
        frames = P.encode_stream("reskin", "src", seq, t, -t, {}, given)
        assert msgpack.unpackb(frames[1]) == {"v": P.STREAM_VERSION, "src": "src", "seq": seq, "t_mono": float(t),
                                              "t_wall": -float(t), "fields": fields, "arrays": []}
        msg = P.StreamMessage.decode(frames)
        assert (msg.seq, msg.t_mono, msg.t_wall, msg.fields) == (seq, float(t), -float(t), fields)


def test_the_header_is_plain_msgpack_whatever_the_arrays_and_the_kept_descriptions():
    # encode_stream splices the packed array descriptions it keeps into the header map
    rng = np.random.default_rng(1)
    cases = [{"b": rng.normal(size=(1, 15)).astype(np.float32), "t": np.array([1.0])},
             {"b": rng.normal(size=(3, 15)).astype(np.float32), "t": np.arange(3.0)},    # a new shape
             {"b": rng.normal(size=(1, 15)).astype(np.float32), "t": np.array([2.0])},   # a kept one again
             {"v": rng.normal(size=(4, 6)).astype(np.float32)[:, ::2]},                 # not contiguous
             {"big": rng.integers(0, 255, (300, 300), dtype=np.uint8)},                 # sent from its memory
             {"a": np.arange(3, dtype=">i4"), "z": np.zeros((0, 2)), "s": np.float32(7)},
             {}]
    for seq, arrays in enumerate(cases):
        fields = {"n": seq, "health": {"stuck": False}}
        frames = P.StreamMessage("reskin", "src", seq, 1.5, 2.5, arrays, fields).encode()
        header = msgpack.unpackb(frames[1])
        assert header == {"v": P.STREAM_VERSION, "src": "src", "seq": seq, "t_mono": 1.5, "t_wall": 2.5,
                          "fields": fields,
                          "arrays": [{"name": k, "dtype": np.asarray(a).dtype.newbyteorder("<").str
                                      if np.asarray(a).dtype.byteorder == ">" else np.asarray(a).dtype.str,
                                      "shape": list(np.shape(a))} for k, a in arrays.items()]}
        out = P.StreamMessage.decode([bytes(f) for f in frames])
        assert out.arrays.keys() == arrays.keys()
        for k, a in arrays.items():
            assert np.array_equal(out.arrays[k], a) and out.arrays[k].shape == np.shape(a)


@pytest.mark.parametrize("frames, needle", [
    ([b"x"], "frame"),
    ([b"x", b"\xc1garbage"], "msgpack"),
    ([b"x", msgpack.packb({"v": 99, "src": "s", "seq": 0, "t_mono": 0, "t_wall": 0, "arrays": []})], "version"),
    ([b"x", msgpack.packb({"v": 2, "src": "s", "seq": 0, "t_mono": 0, "t_wall": 0,
                           "arrays": [{"name": "a", "dtype": "<f4", "shape": [4]}]}), b"\0" * 15],
     "16 bytes packed .* data frame of 15 bytes"),
    ([b"x", msgpack.packb({"v": 2, "src": "s", "seq": 0, "t_mono": 0, "t_wall": 0,
                           "arrays": [{"name": "a", "dtype": "<f4", "shape": [3]}]}), b"\0" * 12],
     "16 bytes packed"),   # 12 bytes padded to 16
    ([b"x", msgpack.packb({"v": 2, "src": "s", "seq": 0, "t_mono": 0, "t_wall": 0,
                           "arrays": [{"name": "a", "dtype": "|u1", "shape": [70000]}]}), b"", b"\0" * 69999],
     "needs 70000 bytes, got 69999"),
    ([b"x", msgpack.packb({"v": 2, "src": "s", "seq": 0, "t_mono": 0, "t_wall": 0,
                           "arrays": [{"name": "a", "dtype": "|O", "shape": [1]}]}), b"\0" * 8], "dtype"),
])
def test_malformed_stream_messages_are_clear_errors(frames, needle):
    with pytest.raises(P.ProtocolError, match=needle):
        P.StreamMessage.decode(frames)


def reskin_batch(n: int) -> dict:
    rng = np.random.default_rng(n)
    return {"b": rng.normal(size=(n, 15)).astype(np.float32), "temp": rng.normal(size=(n, 5)).astype(np.float32),
            "t_mono": rng.normal(size=n), "t_wall": rng.normal(size=n)}


def test_a_batchs_small_arrays_travel_in_one_data_frame_each_at_a_multiple_of_8_bytes():
    for n in (1, 2, 3):
        arrays = reskin_batch(n)
        frames = P.StreamMessage("reskin", "reskin", 0, 1.0, 2.0, arrays, {"n": n}).encode()
        assert len(frames) == 3   # topic, header, data: no frame per array
        pad = lambda a: a.tobytes() + b"\0" * (-a.nbytes % 8)
        assert bytes(frames[2]) == b"".join(pad(a) for a in arrays.values())
        out = P.StreamMessage.decode([bytes(f) for f in frames])
        for k, a in arrays.items():
            assert np.array_equal(out.arrays[k], a) and out.arrays[k].flags.aligned
    # a big array (a camera frame) has a frame of its own after the data frame, its small ones in it
    frame = np.zeros((480, 640, 3), np.uint8)
    frames = P.StreamMessage("camera", "camera", 0, 1.0, 2.0, {"frame": frame, "t_mono": np.array([1.0])}).encode()
    assert len(frames) == 4 and len(frames[2]) == 8 and len(frames[3]) == frame.nbytes


def version_1_message(arrays: dict) -> list[bytes]:
    """A stream message as singulate wrote them before the data frame: one frame per array."""
    head = {"v": 1, "src": "reskin", "seq": 0, "t_mono": 1.0, "t_wall": 2.0, "fields": {"n": 1},
            "arrays": [{"name": k, "dtype": a.dtype.str, "shape": list(a.shape)} for k, a in arrays.items()]}
    return [b"reskin", msgpack.packb(head), *(a.tobytes() for a in arrays.values())]


def test_a_stream_message_of_the_other_version_is_a_version_mismatch_the_subscriber_counts():
    old = version_1_message(reskin_batch(1))
    with pytest.raises(P.ProtocolError) as e:
        P.StreamMessage.decode(old)
    assert e.value.code == P.VERSION_MISMATCH and "version 1" in str(e.value)
    endpoint = ep()
    raw = zmq.Context.instance().socket(zmq.PUB)
    raw.bind(endpoint)
    with Subscriber(endpoint, ["reskin"]) as sub:
        time.sleep(0.3)
        raw.send_multipart(old)
        raw.send_multipart(P.StreamMessage("reskin", "reskin", 1, 0, 0, reskin_batch(1)).encode())
        msg = sub.recv(timeout=2)
        assert msg is not None and msg.seq == 1 and sub.malformed == 1 and "version 1" in sub.last_error
    raw.close(0)


def test_version_mismatch_has_its_own_code():
    with pytest.raises(P.ProtocolError) as e:
        P.decode_request(msgpack.packb({"v": 2, "id": "1", "cmd": "x"}))
    assert e.value.code == P.VERSION_MISMATCH and "version 2" in str(e.value)


def test_subscriber_counts_gaps_and_filters_exact_topics():
    endpoint = ep()
    pub = Publisher(endpoint, "src")
    with Subscriber(endpoint, ["reskin"]) as sub:
        time.sleep(0.3)  # slow joiner
        pub.publish("reskin")                   # seq 0
        pub.publish("reskin.tare")              # other topic, same prefix: filtered out
        pub._seq["reskin"] = 5                  # pretend 4 messages were lost on the way
        pub.publish("reskin")                   # seq 5
        pub.publish("reskin")                   # seq 6
        got = [sub.recv(timeout=2) for _ in range(3)]
        assert [m.seq for m in got] == [0, 5, 6]
        assert all(m.topic == "reskin" for m in got)
        assert sub.gaps == 1 and sub.missed == 4
    pub.close()


def test_subscriber_counts_malformed_messages_and_goes_on():
    endpoint = ep()
    ctx = zmq.Context.instance()
    raw = ctx.socket(zmq.PUB)
    raw.bind(endpoint)
    with Subscriber(endpoint, ["t"]) as sub:
        time.sleep(0.3)
        raw.send_multipart([b"t", b"\xc1not msgpack"])
        raw.send_multipart(P.StreamMessage("t", "s", 0, 0, 0).encode())
        msg = sub.recv(timeout=2)
        assert msg is not None and msg.seq == 0 and sub.malformed == 1
    raw.close(0)


class Toy(Daemon):
    topic = "toy"

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.moves = 0
        self.release = threading.Event()

    @command
    def cmd_move(self, dz: float, speed: float | None = None, tags: list[str] | None = None) -> dict:
        self.moves += 1
        return {"moves": self.moves}

    @command
    def cmd_slow(self) -> dict:
        self.release.wait(5)
        return {}

    @command
    def cmd_refuse(self) -> dict:
        raise CommandError(P.REFUSED, "z below the floor")

    @command
    def cmd_crash(self) -> dict:
        raise RuntimeError("bug")

    @command(immediate=True)
    def cmd_stop(self) -> dict:
        self.release.set()
        return {"stopped": True}


@pytest.fixture
def toy():
    d = Toy("toy", ep(), ep(), heartbeat_period=0.1)
    d.start()
    yield d
    d.release.set()
    d.stop()


def test_command_arguments_are_validated_by_name(toy):
    with CommandClient(toy.cmd_endpoint) as c:
        assert c.call("move", dz=-0.01) == {"moves": 1}
        assert c.call("move", dz=1, speed=None, tags=["a"]) == {"moves": 2}
        for args, needle in (({}, "missing argument 'dz'"), ({"dz": "down"}, "'dz' = 'down' should be float"),
                             ({"dz": 0, "dx": 1}, "unknown argument 'dx'"), ({"dz": True}, "'dz'"),
                             ({"dz": 0, "tags": [1]}, "'tags'")):
            with pytest.raises(CommandFailed) as e:
                c.call("move", **args)
            assert e.value.code == P.BAD_ARGUMENT and needle in e.value.message
        with pytest.raises(CommandFailed) as e:
            c.call("fly")
        assert e.value.code == P.UNKNOWN_COMMAND and "move" in e.value.message
    assert toy.moves == 2


def test_refusals_and_crashes_are_replies_and_the_daemon_stays_up(toy):
    with CommandClient(toy.cmd_endpoint) as c:
        with pytest.raises(CommandFailed, match="floor") as e:
            c.call("refuse")
        assert e.value.code == P.REFUSED
        with pytest.raises(CommandFailed) as e:
            c.call("crash")
        assert e.value.code == P.INTERNAL and "bug" in e.value.message
        assert c.call("ping")["daemon"] == "toy"


def test_busy_while_a_command_runs_but_stop_goes_through(toy):
    done = {}
    slow = threading.Thread(target=lambda: done.update(r=CommandClient(toy.cmd_endpoint).call("slow", timeout=6)))
    slow.start()
    time.sleep(0.3)
    with CommandClient(toy.cmd_endpoint) as c:
        with pytest.raises(CommandFailed) as e:
            c.call("move", dz=0.0)
        assert e.value.code == P.BUSY
        assert c.call("stop") == {"stopped": True}   # immediate: answered while "slow" runs
    slow.join(5)
    assert done["r"] == {}


def test_malformed_requests_get_error_replies(toy):
    ctx = zmq.Context.instance()
    s = ctx.socket(zmq.REQ)
    s.setsockopt(zmq.LINGER, 0)
    s.connect(toy.cmd_endpoint)
    for body, code in ((b"\xc1", P.BAD_REQUEST), (msgpack.packb([1, 2]), P.BAD_REQUEST),
                       (msgpack.packb({"v": 7, "id": "a", "cmd": "ping"}), P.VERSION_MISMATCH),
                       (msgpack.packb({"v": 1, "id": "b", "cmd": "move", "args": [1]}), P.BAD_REQUEST)):
        s.send(body)
        assert s.poll(2000)
        rep = msgpack.unpackb(s.recv())
        assert rep["ok"] is False and rep["error"]["code"] == code
    s.close()
    assert toy.server.malformed == 4
    with CommandClient(toy.cmd_endpoint) as c:
        assert c.call("ping")


def test_client_times_out_and_retries_against_a_silent_endpoint():
    endpoint = ep()
    ctx = zmq.Context.instance()
    silent = ctx.socket(zmq.ROUTER)
    silent.setsockopt(zmq.ROUTER_HANDOVER, 1)   # as a CommandServer: each retry's socket takes over
    silent.bind(endpoint)
    c = CommandClient(endpoint, timeout=0.3, retries=3, name="franka")
    t0 = time.monotonic()
    with pytest.raises(DaemonUnavailable, match="franka.*3 tries"):
        c.call("status")
    assert time.monotonic() - t0 >= 3 * 0.3 - 0.05   # it waited out every try (poll rounds to ms)
    bodies = []
    while silent.poll(100):
        bodies.append(silent.recv_multipart()[-1])
    # The same request each time. A retry's socket takes over the client's routing id, and
    # ZeroMQ drops what the silent server never read from the socket it replaced: a server
    # that reads (every CommandServer) gets each try; this one sees one to three of them.
    assert 1 <= len(bodies) <= 3 and len(set(bodies)) == 1
    silent.close(0)


def test_a_retried_request_is_answered_from_memory_not_executed_twice():
    endpoint = ep()
    server = CommandServer(endpoint)
    ctx = zmq.Context.instance()
    body = P.encode_request("req-1", "move", {"dz": -0.02})
    executed = 0
    for _ in range(2):  # the client resends the same id on a fresh socket (Lazy Pirate),
        s = ctx.socket(zmq.REQ)  # which keeps the client's routing id, as CommandClient's do
        s.setsockopt(zmq.LINGER, 0)
        s.setsockopt(zmq.ROUTING_ID, b"client-1")
        s.connect(endpoint)
        s.send(body)
        got = None
        for _ in range(50):
            got = server.recv(timeout=0.05)
            if got is not None or s.poll(0):
                break
        if got is not None:
            executed += 1
            server.reply(got[0], "req-1", {"moved": True})
        assert s.poll(2000)
        assert P.decode_reply(s.recv())["result"] == {"moved": True}
        s.close()
    assert executed == 1
    server.close()


def test_heartbeats_tell_alive_stale_and_gone(toy):
    live = Liveness(["toy", "other"])
    with Subscriber(toy.pub_endpoint, [], prefix_topics=["hb."]) as sub:
        msg = sub.recv(timeout=3)
    h = live.observe(msg, now=100.0)
    assert msg.fields["daemon"] == "toy" and msg.fields["state"] == "running"
    assert {"rate_hz", "frames", "drops", "parse_errors", "last_error"} <= set(msg.fields)
    period = h.period_s
    assert live.state("toy", now=100.0 + period) == ALIVE
    assert live.state("toy", now=100.0 + 5 * period) == STALE
    assert live.state("toy", now=100.0 + 20 * period) == GONE
    assert live.state("other", now=100.0) == GONE


def test_a_publisher_sends_through_zmq_socket_or_the_class_it_derives_from():
    # hw_daemons/streams.py sends each frame with the compiled backend's Socket.send (zmq.Socket's
    # base class; 5,300 instructions a ReSkin reading cheaper) while pyzmq keeps that layout, and
    # falls back to zmq.Socket.send if a release does not
    from importlib.metadata import version

    from hw_daemons import streams

    sends = [klass.__dict__["send"] for klass in zmq.Socket.__mro__ if "send" in klass.__dict__]
    assert streams._send_frame in sends
    if int(version("pyzmq").split(".")[0]) < 28:   # pyproject.toml's pin: the fast one
        assert streams._send_frame is zmq.backend.Socket.send and streams._send_frame is not zmq.Socket.send
