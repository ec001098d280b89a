"""The command path never dies: whatever a request's bytes, it is that request's error reply.

Issue 9, "What broke" 1 and 7: a map with int keys, an argument nested 1000
deep, a 20 MB value, bad UTF-8 -- each once killed a daemon's I/O thread or
grew its memory. Here each gets a bounded error reply, and ``ping`` and
``stop`` still answer afterwards. A thread that dies anyway is caught by the
watchdog: the heartbeat says ``failed`` with the reason and the runner exits
non-zero.
"""

import threading
import time

import msgpack
import pytest
import zmq

from hw_daemons import protocol as P
from hw_daemons.commands import CommandClient, CommandServer
from hw_daemons.daemon import Daemon, command
from hw_daemons.streams import Subscriber
from tests.helpers import free_port


def ep():
    return f"tcp://127.0.0.1:{free_port()}"


class Arm(Daemon):
    topic = "arm"

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.moves = 0
        self.stops = 0
        self.release = threading.Event()

    @command
    def cmd_move(self, dx: float = 0.0, dz: float = 0.0, tags: dict | None = None) -> dict:
        self.moves += 1
        return {"moves": self.moves}

    @command
    def cmd_slow(self) -> dict:
        self.release.wait(10)
        return {}

    @command
    def cmd_echo(self, text: str = "") -> dict:
        return {"text": text}

    @command(immediate=True)
    def cmd_stop(self) -> dict:
        self.stops += 1
        self.release.set()
        return {"stopped": True}


@pytest.fixture
def arm():
    d = Arm("arm", ep(), ep(), heartbeat_period=0.1)
    d.start()
    yield d
    d.release.set()
    d.stop()


def raw_call(endpoint: str, body: bytes, timeout: float = 3.0, sock_type=zmq.REQ) -> dict:
    """Send raw bytes as a request; the decoded reply (fails the test on silence)."""
    s = zmq.Context.instance().socket(sock_type)
    s.setsockopt(zmq.LINGER, 0)
    s.connect(endpoint)
    try:
        s.send_multipart([b"", body] if sock_type == zmq.DEALER else [body])
        assert s.poll(int(timeout * 1000)), "no reply: the command path died"
        frames = s.recv_multipart()
        return msgpack.unpackb(frames[-1], raw=False, strict_map_key=False)
    finally:
        s.close(0)


def still_answers(d: Daemon) -> None:
    with CommandClient(d.cmd_endpoint, timeout=2.0, retries=1) as c:
        assert c.call("ping")["daemon"] == d.name
        assert c.call("stop") == {"stopped": True}
    assert all(t.is_alive() for t in d._threads)


class Nested:
    """A list nested ``depth`` deep, packed by hand (msgpack's packer stops at 512)."""

    def __init__(self, depth: int):
        self.depth = depth


def _packb(obj) -> bytes:
    if isinstance(obj, Nested):
        return b"\x91" * obj.depth + b"\x00"
    if isinstance(obj, dict):
        return (b"\xdf" + len(obj).to_bytes(4, "big")
                + b"".join(_packb(k) + _packb(v) for k, v in obj.items()))
    return msgpack.packb(obj, use_bin_type=True)


def request(args, cmd="move", **extra) -> bytes:
    return _packb({"v": 1, "id": "x", "cmd": cmd, "args": args, **extra})


nested = Nested


BAD_REQUESTS = [
    ("int and str keys (issue 9's reproduction)", request({1: 0, "a": 0}, cmd="ping")),
    ("int keys only", request({1: 0})),
    ("a value nested 1000 deep", request({"dx": nested(1000)})),
    ("a map nested 500 deep", request({"tags": {"a": nested(500)}})),
    ("a non-str key inside a value", request({"tags": {1: 2}})),
    ("bytes keys", request({b"dx": 1.0})),
    ("an ext type", request({"dx": msgpack.ExtType(5, b"xx")})),
    ("a 20 MB value", request({"dx": "9" * 20_000_000})),
    ("bad UTF-8 in a string", request({"text": 0}, cmd="echo").replace(b"\xa4text", b"\xa4t\xffxt")),
    ("a cmd that is bytes", msgpack.packb({"v": 1, "id": "x", "cmd": b"ping"}, use_bin_type=True)),
    ("an id that is a map", _packb({"v": 1, "id": {"a": nested(300)}, "cmd": "ping"})),
    ("a 100,000-element list", request({"dx": list(range(100_000))})),
]


@pytest.mark.parametrize("what, body", BAD_REQUESTS, ids=[w for w, _ in BAD_REQUESTS])
@pytest.mark.parametrize("sock_type", [zmq.REQ, zmq.DEALER], ids=["REQ", "DEALER"])
def test_any_bad_request_is_its_own_error_reply_and_the_daemon_goes_on(arm, what, body, sock_type):
    rep = raw_call(arm.cmd_endpoint, body, sock_type=sock_type)
    assert rep["ok"] is False, what
    assert rep["error"]["code"] in (P.BAD_REQUEST, P.BAD_ARGUMENT), rep
    assert len(rep["error"]["message"]) < 400, "the error echoes unbounded input"
    still_answers(arm)
    assert arm.moves == 0


def test_a_move_while_the_flood_of_bad_requests_runs_is_still_stopped(arm):
    """A slow command runs; garbage and good requests interleave; stop still reaches it."""
    done = {}
    slow = threading.Thread(target=lambda: done.update(
        r=CommandClient(arm.cmd_endpoint, timeout=12, retries=1).call("slow")))
    slow.start()
    time.sleep(0.2)
    for body in (request({1: 0, "a": 0}, cmd="ping"), request({"dx": nested(1000)})):
        assert raw_call(arm.cmd_endpoint, body)["ok"] is False
    t0 = time.monotonic()
    with CommandClient(arm.cmd_endpoint, timeout=2.0, retries=1) as c:
        assert c.call("stop") == {"stopped": True}
    slow.join(5)
    assert done["r"] == {} and time.monotonic() - t0 < 3


def test_error_messages_name_the_argument_with_a_bounded_value(arm):
    with CommandClient(arm.cmd_endpoint, timeout=3.0, retries=1) as c:
        with pytest.raises(Exception) as e:
            c.call("move", dx="down" * 5000)
    msg = str(e.value)
    assert "'dx'" in msg and "should be float" in msg and len(msg) < 300


def test_the_reply_memory_is_bounded_in_bytes():
    """Many requests with big replies: the memory keeps at most its byte budget."""
    server = CommandServer(ep(), remember_bytes=64_000)
    s = zmq.Context.instance().socket(zmq.DEALER)
    s.setsockopt(zmq.LINGER, 0)
    s.connect(server.endpoint)
    try:
        for i in range(40):
            s.send_multipart([b"", P.encode_request(f"r{i}", "status", {})])
            got = None
            for _ in range(100):
                got = server.recv(timeout=0.02)
                if got is not None:
                    break
            assert got is not None
            server.reply(got[0], got[1]["id"], {"blob": "z" * 10_000})
            assert s.poll(2000)
            s.recv_multipart()
        assert server.remembered_bytes <= 64_000
        assert 0 < len(server._replies) <= 7
    finally:
        s.close(0)
        server.close()


def test_a_reply_remembered_for_one_client_is_never_handed_to_another(arm):
    """Two clients that send the same request id each get their own execution."""
    body = P.encode_request("same-id", "move", {"dz": -0.01})
    first = raw_call(arm.cmd_endpoint, body)
    second = raw_call(arm.cmd_endpoint, body)
    assert first["result"] == {"moves": 1}
    assert second["result"] == {"moves": 2}


def test_a_retry_of_the_same_client_is_still_answered_from_memory(arm):
    """Lazy Pirate resends on a fresh socket; the same client must not move twice."""
    c = CommandClient(arm.cmd_endpoint, timeout=2.0, retries=1)
    body = P.encode_request("retry-1", "move", {"dz": -0.01})
    replies = []
    for _ in range(2):
        sock = c._socket()
        sock.send(body)
        assert sock.poll(2000)
        replies.append(P.decode_reply(sock.recv()))
        c._drop_socket()
    assert replies[0]["result"] == replies[1]["result"] == {"moves": 1}
    assert arm.moves == 1


# ---------------------------------------------------------------- watchdog

class Fragile(Arm):
    """An arm daemon with a bug that kills one of its threads on demand."""

    crash_in = ""   # "device" or "io"

    def poll(self):
        if self.crash_in == "device":
            raise SystemExit("bug in the device thread")  # escapes the loop's per-poll guard
        return False

    def heartbeat_fields(self) -> dict:
        if self.crash_in == "io":
            self.crash_in = ""
            raise KeyError("bug in the heartbeat")
        return super().heartbeat_fields()


@pytest.mark.parametrize("where", ["device", "io"])
def test_a_dead_thread_is_reported_on_the_heartbeat(where):
    d = Fragile("arm", ep(), ep(), heartbeat_period=0.1)
    d.start()
    try:
        with Subscriber(d.pub_endpoint, ["hb.arm"]) as sub:
            assert sub.recv(timeout=3) is not None
            d.crash_in = where
            assert d.failed.wait(3), "the watchdog did not notice the dead thread"
            deadline = time.monotonic() + 3
            seen = None
            while time.monotonic() < deadline:
                msg = sub.recv(timeout=1)
                if msg is not None and msg.fields.get("state") == "failed":
                    seen = msg.fields
                    break
        assert seen is not None, "no heartbeat said 'failed'"
        assert f"arm-{where}" in seen["last_error"]
        assert f"arm-{where}" in d.failure
    finally:
        d.stop()


def test_the_runner_exits_non_zero_with_the_reason_when_a_thread_dies(monkeypatch, capsys):
    from hw_daemons import runner
    from hw_daemons.config import load_config

    d = Fragile("arm", ep(), ep(), heartbeat_period=0.1)
    monkeypatch.setattr(runner, "build_daemons", lambda config, world=None: [d])
    monkeypatch.setattr(runner, "make_world", lambda config: None)
    out = {}
    t = threading.Thread(target=lambda: out.update(code=runner.run(load_config(sim=True))))
    t.start()
    time.sleep(0.5)
    d.crash_in = "device"
    t.join(10)
    assert not t.is_alive(), "the runner kept a half-dead daemon running"
    assert out["code"] not in (0, None)
    err = capsys.readouterr().err
    assert "arm-device" in err and "bug in the device thread" in err
