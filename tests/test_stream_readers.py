"""Readers survive any stream: a rogue or broken publisher costs a counted message, never a reader.

Issue 9, "What broke" 6: a header with shape [-1, -1] made ``tap`` and
``status`` exit with ValueError; a heartbeat with ``period_s = "abc"`` killed
the station's recorder thread. ``StreamMessage.decode`` raises only
``ProtocolError``; the recorder, ``tap`` and ``status`` count what they could
not use and go on.
"""

import subprocess
import sys
import threading
import time

import msgpack
import numpy as np
import pytest
import zmq

from hw_daemons import protocol as P
from hw_daemons.config import load_config
from hw_daemons.heartbeat import Liveness
from hw_daemons.streams import Subscriber
from station.recorder import Recorder
from tests.helpers import REPO, free_base_port, free_port, write_sim_config


def header(**over) -> bytes:
    h = {"v": P.STREAM_VERSION, "src": "reskin", "seq": 0, "t_mono": 1.0, "t_wall": 2.0,
         "arrays": [{"name": "b", "dtype": "<f4", "shape": [1, 15]}], "fields": {"n": 1}}
    h.update(over)
    return msgpack.packb(h, use_bin_type=True)


def spec(**over):
    return [{"name": "b", "dtype": "<f4", "shape": [1, 15], **over}]


GOOD_BUF = b"\0" * 64   # the data frame: one (1, 15) float32 array, padded to a multiple of 8 bytes
ROGUE = [
    ("shape [-1, -1]", [b"reskin", header(arrays=spec(shape=[-1, -1])), b"\0" * 4]),
    ("shape [-1, -15] (positive product)", [b"reskin", header(arrays=spec(shape=[-1, -15])), GOOD_BUF]),
    ("shape that overflows int64", [b"reskin", header(arrays=spec(shape=[2**40, 2**40])), GOOD_BUF]),
    ("shape too big for int64", [b"reskin", header(arrays=spec(shape=[2**64 - 1])), GOOD_BUF]),
    ("shape of 40 dimensions", [b"reskin", header(arrays=spec(shape=[1] * 40)), b"\0" * 4]),
    ("shape a string", [b"reskin", header(arrays=spec(shape="15")), GOOD_BUF]),
    ("shape a map", [b"reskin", header(arrays=spec(shape={"a": 1})), GOOD_BUF]),
    ("shape of floats", [b"reskin", header(arrays=spec(shape=[1.5, 10])), GOOD_BUF]),
    ("dtype a list", [b"reskin", header(arrays=spec(dtype=["<f4"])), GOOD_BUF]),
    ("dtype a map", [b"reskin", header(arrays=spec(dtype={"a": 1})), GOOD_BUF]),
    ("name a list", [b"reskin", header(arrays=spec(name=[1])), GOOD_BUF]),
    ("spec a string", [b"reskin", header(arrays=["b"]), GOOD_BUF]),
    ("arrays a map", [b"reskin", header(arrays={"b": 1}), GOOD_BUF]),
    ("buffer too short", [b"reskin", header(), b"\0" * 59]),
    ("data frame without its padding", [b"reskin", header(), b"\0" * 60]),
    ("no data frame", [b"reskin", header()]),
    ("a big array's frame missing", [b"reskin", header(arrays=spec(shape=[1000, 1000])), b""]),
    ("a frame too many", [b"reskin", header(), GOOD_BUF, GOOD_BUF]),
    ("the old layout (version 1)", [b"reskin", header(v=1), b"\0" * 60]),
    ("t_mono a string", [b"reskin", header(t_mono="abc"), GOOD_BUF]),
    ("t_mono a list", [b"reskin", header(t_mono=[1]), GOOD_BUF]),
    ("seq a string", [b"reskin", header(seq="x"), GOOD_BUF]),
    ("seq a float nan", [b"reskin", header(seq=float("nan")), GOOD_BUF]),
    ("fields with int keys", [b"reskin", header(fields={1: 2}), GOOD_BUF]),
    ("fields a list", [b"reskin", header(fields=[1, 2]), GOOD_BUF]),
    ("header a list", [b"reskin", msgpack.packb([1, 2, 3]), GOOD_BUF]),
    ("header nested 1000 deep", [b"reskin", b"\x91" * 1000 + b"\x00", GOOD_BUF]),
    ("fields nested 1000 deep", [b"reskin", header(fields={}).replace(
        b"\xa6fields\x80", b"\xa6fields\x81\xa1x" + b"\x91" * 1000 + b"\x00"), GOOD_BUF]),
    ("header an ext type", [b"reskin", msgpack.packb(msgpack.ExtType(1, b"x")), GOOD_BUF]),
    ("topic not UTF-8", [b"res\xffkin", header(), GOOD_BUF]),
    ("header not UTF-8", [b"reskin", header(src="reskin").replace(b"reskin", b"re\xffkin"), GOOD_BUF]),
]


@pytest.mark.parametrize("what, frames", ROGUE, ids=[w for w, _ in ROGUE])
def test_decode_raises_only_protocol_errors(what, frames):
    with pytest.raises(P.ProtocolError) as e:
        P.StreamMessage.decode(frames)
    assert len(str(e.value)) < 400, "the error echoes unbounded input"


def test_a_good_message_still_decodes():
    msg = P.StreamMessage.decode([b"reskin", header(), GOOD_BUF])
    assert msg.arrays["b"].shape == (1, 15) and msg.fields == {"n": 1}


@pytest.mark.parametrize("period", ["abc", None, [1], float("nan"), -1.0, 0.0, float("inf"), 1e300])
def test_liveness_takes_any_period_and_keeps_a_sane_one(period):
    live = Liveness(["reskin"])
    msg = P.StreamMessage("hb.reskin", "reskin", 0, 0.0, 0.0, {}, {"period_s": period, "state": "running"})
    h = live.observe(msg, now=100.0)
    assert 0 < h.period_s < 60
    assert live.state("reskin", now=100.0) == "alive"
    assert live.malformed == (0 if period is None else 1)


def rogue_publisher(endpoint: str):
    s = zmq.Context.instance().socket(zmq.PUB)
    s.setsockopt(zmq.LINGER, 0)
    s.bind(endpoint)
    return s


def good_reskin(seq: int, t: float) -> list[bytes]:
    b = np.full((2, 15), 100.0, np.float32)
    return P.StreamMessage("reskin", "reskin", seq, t, time.time(),
                           {"b": b, "temp": np.full((2, 5), 25.0, np.float32),
                            "t_mono": np.array([t - 0.0025, t]), "t_wall": np.array([0.0, 0.0])},
                           {"n": 2, "first_index": 2 * seq}).encode()


def test_the_recorder_counts_what_a_rogue_publisher_sends_and_goes_on():
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    pub = rogue_publisher(endpoint)
    live = Liveness(["reskin"])
    rec = Recorder(subscriber=Subscriber(endpoint, ["reskin"], prefix_topics=["hb."]), liveness=live).start()
    try:
        time.sleep(0.3)  # slow joiner
        bad = [frames for _, frames in ROGUE if frames[0] == b"reskin"]
        hb_bad = P.StreamMessage("hb.reskin", "reskin", 0, 0, 0, {}, {"period_s": "abc"}).encode()
        shapes_bad = P.StreamMessage("reskin", "reskin", 0, 1.0, 0, {"b": np.zeros((3, 14), np.float32),
                                                                    "t_mono": np.zeros(3)}).encode()
        for i, frames in enumerate([*bad, hb_bad, shapes_bad]):
            pub.send_multipart(frames)
            pub.send_multipart(good_reskin(i, 1.0 + i))
        deadline = time.monotonic() + 5
        while rec.received < 2 * (len(bad) + 2) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert rec._thread.is_alive(), "the recorder thread died"
        assert rec.received == 2 * (len(bad) + 2)
        assert rec.subscriber.malformed == len(bad)
        assert rec.malformed == 1 and live.malformed == 1
        assert live.state("reskin") == "alive"
    finally:
        rec.stop()
        pub.close(0)


@pytest.fixture
def rogue_rig(tmp_path):
    """A config whose reskin stream is a rogue publisher's."""
    base = free_base_port()
    cfg_path = write_sim_config(tmp_path / "rogue.toml", base)
    cfg = load_config(cfg_path, sim=True)
    pub = rogue_publisher(cfg["daemons.reskin.pub"])
    stop = threading.Event()

    def send():
        i = 0
        while not stop.is_set():
            for _, frames in ROGUE:
                pub.send_multipart(frames)
            pub.send_multipart(P.StreamMessage("hb.reskin", "reskin", i, 0, 0, {},
                                               {"period_s": "abc", "state": ["x"], "rate_hz": "fast"}).encode())
            pub.send_multipart(good_reskin(i, 1.0 + i))
            i += 1
            time.sleep(0.05)
    t = threading.Thread(target=send, daemon=True)
    t.start()
    yield cfg_path
    stop.set()
    t.join(2)
    pub.close(0)


def singulate(*args, timeout=30):
    return subprocess.run([sys.executable, "-m", "station.cli", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def test_tap_prints_the_good_messages_between_rogue_ones(rogue_rig):
    r = singulate("tap", "reskin", "--config", str(rogue_rig), "--count", "3", "--timeout", "10")
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    assert len(r.stdout.strip().splitlines()) == 3
    assert "malformed" in r.stderr  # counted, and said


def test_status_survives_a_rogue_heartbeat(rogue_rig):
    r = singulate("status", "--config", str(rogue_rig), "--json", "--wait", "1.0")
    assert "Traceback" not in r.stderr, r.stderr
    rows = {row["daemon"]: row for row in __import__("json").loads(r.stdout)}
    assert rows["reskin"]["liveness"] == "alive"
