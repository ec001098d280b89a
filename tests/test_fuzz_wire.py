"""Fuzzed wire (hypothesis): stream and command decoding, and a running daemon's dispatcher.

Never a crash, a hang or unbounded growth: decoding gives a value or a
``ProtocolError`` with a bounded message; a live daemon answers every fuzzed
request with a well-formed reply and still answers ``ping`` and ``stop``.
About 20 s of CI time together (the example counts below).
"""

import time

import msgpack
import numpy as np
import pytest
import zmq
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hw_daemons import protocol as P
from hw_daemons.commands import CommandClient
from hw_daemons.config import load_config
from hw_daemons.ports import free_base_port

FAST = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

scalars = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1), st.floats(),
                    st.text(max_size=20), st.binary(max_size=20))
plain = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4),
    st.dictionaries(st.one_of(st.text(max_size=8), st.integers(-5, 5), st.binary(max_size=3)), inner, max_size=4)),
    max_leaves=30)


def packb(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True, strict_types=False)


def mutated(data: bytes, cuts: list[tuple[int, int]]) -> bytes:
    """``data`` with bytes overwritten at the given (position, value) pairs."""
    b = bytearray(data)
    for pos, val in cuts:
        if b:
            b[pos % len(b)] = val
    return bytes(b)


# ---------------------------------------------------------------- streams

wire = st.sampled_from(sorted(P._WIRE_DTYPES))
dtypes = st.one_of(wire, wire, wire, st.sampled_from(["|O", ">f4", "<c8", "", "f4"]), plain)
shapes = st.one_of(st.lists(st.integers(-3, 40), max_size=4), st.lists(st.integers(-3, 40), max_size=4), plain)
specs = st.lists(st.fixed_dictionaries({"name": st.one_of(st.text(max_size=5), plain), "dtype": dtypes,
                                        "shape": shapes}), max_size=3)


def _claimed_bytes(spec) -> int | None:
    """What a naive reader computes for a spec: |prod(shape)| * itemsize, when that is not huge."""
    try:
        n = abs(int(np.prod([int(x) for x in spec["shape"]]))) * np.dtype(spec["dtype"]).itemsize
    except Exception:
        return None
    return n if n <= 2 * P.PACK_BYTES else None


@st.composite
def stream_frames(draw):
    def mostly(good, bad=plain):  # mostly well-formed, so the fuzz reaches the layout, arrays and fields
        return draw(bad) if draw(st.integers(0, 9)) == 9 else draw(good)

    header = {"v": mostly(st.just(P.STREAM_VERSION), st.sampled_from([1, 3, "2", None])),
              "src": mostly(st.text(max_size=6)),
              "seq": mostly(st.integers(0, 2**63)), "t_mono": mostly(st.floats()), "t_wall": draw(st.floats()),
              "arrays": mostly(specs), "fields": mostly(st.dictionaries(st.text(max_size=6), plain, max_size=3))}
    if draw(st.integers(0, 5)) == 5:
        header.pop(draw(st.sampled_from(list(header))))
    arrays = header.get("arrays") if isinstance(header.get("arrays"), list) else []
    sizes = [_claimed_bytes(spec) for spec in arrays]
    if None not in sizes and draw(st.booleans()):
        # often the layout the header claims (the small arrays padded in the data frame, a frame
        # for each big one), so decoding gets past the layout check to the arrays themselves
        bufs = [b"\0" * sum(-(-n // 8) * 8 for n in sizes if n <= P.PACK_BYTES),
                *(b"\0" * n for n in sizes if n > P.PACK_BYTES)]
    else:
        bufs = draw(st.lists(st.binary(max_size=200), max_size=len(arrays) + 1))
    bufs += draw(st.lists(st.binary(max_size=50), max_size=1))
    frames = [mostly(st.just(b"reskin"), st.binary(max_size=10)), packb(header), *bufs]
    if draw(st.integers(0, 3)) == 3:
        frames[1] = mutated(frames[1], draw(st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)),
                                                     max_size=3)))
    return frames


@FAST
@given(stream_frames())
def test_stream_decoding_gives_a_message_or_a_protocol_error(frames):
    try:
        msg = P.StreamMessage.decode(frames)
    except P.ProtocolError as exc:
        assert len(str(exc)) < 600
        return
    assert isinstance(msg.seq, int) and isinstance(msg.fields, dict)
    assert all(isinstance(a, np.ndarray) for a in msg.arrays.values())


good_specs = st.lists(st.fixed_dictionaries({
    "name": st.text(max_size=5), "dtype": wire,
    "shape": st.one_of(st.lists(st.integers(0, 9), max_size=3), st.just([300, 250]), st.just([70000]))}),
    max_size=4)


@st.composite
def layouts(draw):
    """Well-formed headers, with data and big-array frames of the right sizes or a few bytes off,
    one missing or one too many."""
    arrays = draw(good_specs)
    head = {"v": P.STREAM_VERSION, "src": "reskin", "seq": 0, "t_mono": 0.0, "t_wall": 0.0, "fields": {},
            "arrays": arrays}
    sizes = [int(np.prod(spec["shape"])) * np.dtype(spec["dtype"]).itemsize for spec in arrays]
    data = sum(-(-n // 8) * 8 for n in sizes if n <= P.PACK_BYTES)
    bufs = [data, *(n for n in sizes if n > P.PACK_BYTES)]
    off = draw(st.lists(st.integers(-9, 9), min_size=len(bufs), max_size=len(bufs)))
    if draw(st.booleans()):   # sizes a few bytes off
        bufs = [max(0, n + d) for n, d in zip(bufs, off)]
    if draw(st.integers(0, 3)) == 3:   # a frame missing or one too many
        bufs = bufs[:-1] if draw(st.booleans()) else bufs + [draw(st.integers(0, 100))]
    return [b"reskin", packb(head), *(bytes(n) for n in bufs)], sizes


@FAST
@given(layouts())
def test_the_data_frame_layout_decodes_exactly_or_is_a_protocol_error(case):
    frames, sizes = case
    right = [sum(-(-n // 8) * 8 for n in sizes if n <= P.PACK_BYTES), *(n for n in sizes if n > P.PACK_BYTES)]
    try:
        msg = P.StreamMessage.decode(frames)
    except P.ProtocolError as exc:
        assert [len(f) for f in frames[2:]] != right, f"a right layout refused: {exc}"
        assert len(str(exc)) < 600
        return
    assert [len(f) for f in frames[2:]] == right, "a wrong layout decoded"
    names = [spec["name"] for spec in msgpack.unpackb(frames[1])["arrays"]]
    assert list(msg.arrays) == list(dict.fromkeys(names))
    assert all(a.flags.aligned for a in msg.arrays.values())


@FAST
@given(st.lists(st.binary(max_size=64), max_size=5))
def test_stream_decoding_of_raw_bytes(frames):
    try:
        P.StreamMessage.decode(frames)
    except P.ProtocolError:
        pass


WIRE_DTYPES = sorted(P._WIRE_DTYPES)
wire_arrays = st.dictionaries(
    st.text(max_size=5),
    st.tuples(st.sampled_from(WIRE_DTYPES),
              st.one_of(st.lists(st.integers(0, 7), max_size=3),        # small: in the data frame
                        st.just([300, 250]), st.just([9000, 8]))),      # big: a frame of their own
    max_size=5)


@FAST
@given(st.floats(allow_nan=False, allow_infinity=False), st.integers(0, 2**62),
       st.dictionaries(st.text(max_size=6), scalars, max_size=4), wire_arrays, st.integers(0, 2**32 - 1))
def test_what_a_publisher_encodes_decodes_the_same(t, seq, fields, described, seed):
    rng = np.random.default_rng(seed)
    arrays = {name: rng.integers(0, 256, int(np.prod(shape)) * np.dtype(dt).itemsize, np.uint8)
              .view(dt).reshape(shape) for name, (dt, shape) in described.items()}
    frames = P.StreamMessage("reskin", "reskin", seq, t, t, arrays, fields).encode()
    small = [a.nbytes for a in arrays.values() if a.nbytes <= P.PACK_BYTES]
    assert len(frames) == 3 + len(arrays) - len(small)
    assert len(frames[2]) == sum(-(-n // 8) * 8 for n in small)
    msg = P.StreamMessage.decode([bytes(f) for f in frames])
    assert msg.seq == seq and msg.t_mono == t and msg.arrays.keys() == arrays.keys()
    for name, a in arrays.items():   # bit for bit (NaN payloads included), aligned
        out = msg.arrays[name]
        assert out.dtype == a.dtype and out.shape == a.shape and out.tobytes() == a.tobytes()
        assert out.flags.aligned


@FAST
@given(wire_arrays)
def test_a_message_in_the_version_1_layout_is_a_version_mismatch(described):
    arrays = {name: np.zeros(shape, dt) for name, (dt, shape) in described.items()}
    head = {"v": 1, "src": "reskin", "seq": 0, "t_mono": 0.0, "t_wall": 0.0, "fields": {},
            "arrays": [{"name": k, "dtype": dt, "shape": shape} for k, (dt, shape) in described.items()]}
    with pytest.raises(P.ProtocolError) as e:
        P.StreamMessage.decode([b"reskin", packb(head), *(a.tobytes() for a in arrays.values())])
    assert e.value.code == P.VERSION_MISMATCH


# ---------------------------------------------------------------- commands

@st.composite
def request_bodies(draw):
    req = {"v": draw(st.sampled_from([1, 1, 1, 0, "1"])), "id": draw(st.one_of(st.text(max_size=10), plain)),
           "cmd": draw(st.one_of(st.sampled_from(["ping", "status", "move", "stop", "help", "close", "open"]), plain)),
           "args": draw(st.one_of(st.dictionaries(st.text(max_size=8), plain, max_size=4), plain))}
    for key in draw(st.lists(st.sampled_from(list(req)), max_size=2)):
        req.pop(key, None)
    body = packb(req)
    if draw(st.booleans()):
        body = mutated(body, draw(st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), max_size=3)))
    return body


@FAST
@given(st.one_of(request_bodies(), st.binary(max_size=100)))
def test_command_decoding_gives_a_checked_request_or_a_protocol_error(body):
    try:
        req = P.decode_request(body)
    except P.ProtocolError as exc:
        assert len(str(exc)) < 600
        return
    assert isinstance(req["cmd"], str) and isinstance(req["id"], str)
    assert isinstance(req["args"], dict) and all(isinstance(k, str) for k in req["args"])
    P.check_plain(req["args"], "args")


# ---------------------------------------------------------------- a running daemon's dispatcher

@pytest.fixture(scope="module")
def live_daemons():
    from hw_daemons.runner import build_daemons, make_world

    cfg = load_config(sim=True)
    cfg.set("network.base_port", free_base_port())
    world = make_world(cfg)
    daemons = [d for d in build_daemons(cfg, world) if d.name in ("franka", "delta", "reskin", "world")]
    for d in daemons:
        d.start()
    yield {d.name: d for d in daemons}
    for d in daemons:
        d.stop()


KNOWN_CODES = {P.BAD_REQUEST, P.VERSION_MISMATCH, P.UNKNOWN_COMMAND, P.BAD_ARGUMENT, P.BUSY, P.REFUSED,
               P.DEVICE_ERROR, P.TIMEOUT, P.INTERNAL}


@st.composite
def daemon_requests(draw, commands):
    """Requests to a real daemon: its own commands with fuzzed arguments, and garbage."""
    cmd = draw(st.one_of(st.sampled_from(commands), st.text(max_size=6)))
    args = draw(st.dictionaries(st.one_of(st.sampled_from(["dx", "dy", "dz", "speed", "n", "fingertips", "cloth"]),
                                          st.text(max_size=4)),
                                st.one_of(st.floats(-0.01, 0.01), st.integers(-3, 3), plain), max_size=3))
    if cmd == "tare":  # a real tare of up to 100,000 readings waits 250 s for them: keep it short
        args["n"] = draw(st.integers(-2, 40))
    return draw(st.one_of(st.just(packb({"v": 1, "id": draw(st.text(max_size=8)), "cmd": cmd, "args": args})),
                          request_bodies(), st.binary(max_size=40)))


@pytest.mark.parametrize("name", ["franka", "delta", "reskin", "world"])
def test_a_running_daemon_answers_every_fuzzed_request_and_still_stops(live_daemons, name):
    d = live_daemons[name]
    commands = sorted(d.commands)
    bodies = []

    @settings(max_examples=120, deadline=None, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
    @given(daemon_requests(commands))
    def collect(body):
        bodies.append(body)
    collect()

    sock = zmq.Context.instance().socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(d.cmd_endpoint)
    replies, codes, joined0 = 0, {}, d.server.joined
    try:
        for body in bodies:
            sock.send_multipart([b"", body])
        deadline = time.monotonic() + 30   # a loaded CI machine; an idle one needs < 1 s
        sent_stop = False
        while replies < len(bodies) - (d.server.joined - joined0) and time.monotonic() < deadline:
            if not sock.poll(500):
                if not sent_stop and "stop" in d.commands:  # a fuzzed motion may run: end it
                    with CommandClient(d.cmd_endpoint, timeout=2, retries=1) as c:
                        c.call("stop")
                    sent_stop = True
                continue
            rep = msgpack.unpackb(sock.recv_multipart()[-1], raw=False)
            replies += 1
            if not rep["ok"]:
                codes[rep["error"]["code"]] = codes.get(rep["error"]["code"], 0) + 1
                assert len(rep["error"]["message"]) < 600
        # every request answered; a repeated id that came while its first ran shares that reply
        assert replies == len(bodies) - (d.server.joined - joined0), \
            f"{name}: {replies} replies to {len(bodies)} requests ({d.server.joined - joined0} joined a running one;" \
            f" busy {d._busy.is_set()}, codes {codes}, last error {d.server.last_error})"
        assert set(codes) <= KNOWN_CODES
        assert codes.get(P.INTERNAL, 0) == 0, f"{name}: a handler crashed on a fuzzed request: {codes}"
    finally:
        sock.close(0)
    with CommandClient(d.cmd_endpoint, timeout=2, retries=1) as c:
        assert c.call("ping")["daemon"] == name
        if "stop" in d.commands:
            c.call("stop")
        if "recover" in d.commands:
            c.call("recover")
    assert all(t.is_alive() for t in d._threads) and not d.failed.is_set()
