"""Fuzzed device inputs (hypothesis): the ReSkin decoders, the gripper's reply and frame
parsers, and the config loader. Never a crash or a hang; always a value, or a counted,
clear error; nothing that was good is lost. About 10-20 s of CI together."""

from __future__ import annotations

import math
import string

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from hw_daemons.config import DAEMON_SECTIONS, SECTIONS, ConfigError, load_config
from hw_daemons.delta.protocol import (MAX_REPLY_LINE, AckParser, DeltaProtocolError, FrameParser,
                                       decode_lin_actuator, encode_command)
from hw_daemons.reskin.driver import ReskinSerial
from hw_daemons.reskin.framing import (FRAME_BYTES, AsciiFrameDecoder, FrameDecoder, encode_ascii,
                                       encode_binary, frame_health)
from tests.mocks.fake_reskin import REAL_DATA, real_frames

FUZZ = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])

needs_data = pytest.mark.skipif(not REAL_DATA.exists(), reason="needs ../shared/data")


def _pieces():
    """Stream pieces: real frames (whole or cut), junk, the bytes framing cares about."""
    frames = real_frames(64) if REAL_DATA.exists() else np.full((64, 20), 20.0, np.float32)
    good = st.integers(0, 60).flatmap(lambda i: st.integers(1, 4).map(lambda k: encode_binary(frames[i:i + k])))
    return st.one_of(
        good,
        good.flatmap(lambda b: st.integers(0, len(b)).map(lambda c: b[:c])),       # a cut frame
        st.binary(max_size=120),
        st.sampled_from([b"\r\n", b"\r", b"\n", b"\x00" * 8, b"\r\n" * 41, b"\t", b"~"]),
    )


def _chunks(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    return [data[a:b] for a, b in zip(points, points[1:])]


# -- ReSkin -----------------------------------------------------------------------

@needs_data
@FUZZ
@given(st.lists(_pieces(), max_size=40), st.lists(st.integers(0, 10_000), max_size=12))
def test_binary_decoder_accounts_for_every_byte_and_lets_only_valid_frames_out(pieces, cuts):
    data = b"".join(pieces)
    dec = FrameDecoder()
    out = [dec.feed(c) for c in _chunks(data, cuts)]
    readings = np.concatenate([o.readings for o in out]) if out else np.empty((0, 20), np.float32)
    assert readings.dtype == np.float32 and readings.shape[1:] == (20,)
    assert not frame_health(readings)["bad"].any()
    t = dec.totals
    assert t["frames"] == len(readings)
    # every byte is in a good frame, an invalid frame, dropped, or still held back
    assert (t["frames"] + t["invalid_frames"]) * FRAME_BYTES + t["dropped_bytes"] + dec.pending_bytes == len(data)
    assert dec.pending_bytes <= 9 * FRAME_BYTES + 4096


class _GeneralPathOnly(FrameDecoder):
    """The binary decoder without its 400 Hz shortcut (``_feed_few``): every feed takes the numpy path."""

    def _feed_few(self, buf):
        return None


def _steady_pieces():
    """What a locked decoder meets at 400 Hz: good frames, repeats (stuck runs), a frame with
    -0.0 where the last had 0.0, frames a health rule refuses, and now and then a broken one."""
    frames = real_frames(64) if REAL_DATA.exists() else np.full((64, 20), 20.0, np.float32)
    zeros = frames[:2].copy()
    zeros[:, [1, 2, 3, 5, 6]] = 0.0                      # 5 zeros: still good
    signed = zeros.copy()
    signed[1, 1] = -0.0                                   # equal to zeros[0]... as floats
    signed[0] = signed[1]
    signed[0, 1] = 0.0
    bad = frames[:4].copy()
    bad[0, [1, 2, 3, 5, 6, 7]] = 0.0                      # 6 zeros
    bad[1, 9] = np.nan
    bad[2, 4] = 41.0                                      # too hot
    bad[3, 2] = np.inf
    good = st.integers(0, 60).flatmap(lambda i: st.integers(1, 4).map(lambda k: encode_binary(frames[i:i + k])))
    return st.one_of(
        good, good, good,
        st.integers(0, 63).flatmap(lambda i: st.integers(2, 60).map(
            lambda k: encode_binary(np.repeat(frames[i:i + 1], k, axis=0)))),
        st.sampled_from([encode_binary(zeros), encode_binary(signed)]),
        st.integers(0, 3).map(lambda i: encode_binary(bad[i:i + 1])),
        good.flatmap(lambda b: st.integers(0, len(b)).map(lambda c: b[:c])),   # a cut frame
        st.sampled_from([b"\r\n", b"\x00" * 7, b"junk"]),
    )


@needs_data
@FUZZ
@given(st.lists(_steady_pieces(), max_size=40),
       st.lists(st.sampled_from([FRAME_BYTES, FRAME_BYTES, 2 * FRAME_BYTES, 4 * FRAME_BYTES, 41, 1, 123, 700]),
                max_size=80))
def test_the_400_hz_shortcut_decodes_exactly_as_the_general_path(pieces, sizes):
    data = b"".join(pieces)
    fast, general = FrameDecoder(), _GeneralPathOnly()
    at = 0
    for size in sizes + [FRAME_BYTES] * (len(data) // FRAME_BYTES + 1):   # the rest frame by frame, as at 400 Hz
        chunk, at = data[at:at + size], at + size
        a, b = fast.feed(chunk), general.feed(chunk)
        assert np.array_equal(a.readings.view(np.uint32), b.readings.view(np.uint32))
        assert a.readings.dtype == b.readings.dtype == np.float32 and a.readings.flags.c_contiguous
        assert (a.frames, a.invalid_frames, a.dropped_runs, a.dropped_bytes, a.parse_errors) == \
            (b.frames, b.invalid_frames, b.dropped_runs, b.dropped_bytes, b.parse_errors)
        assert a.health == b.health and a.problems == b.problems
    assert fast.totals == general.totals and fast.pending_bytes == general.pending_bytes


@needs_data
@FUZZ
@given(st.lists(_steady_pieces(), max_size=40),
       st.lists(st.sampled_from([FRAME_BYTES, FRAME_BYTES, FRAME_BYTES, 2 * FRAME_BYTES, 41, 1, 123]), max_size=80))
def test_the_one_frame_read_decodes_exactly_as_the_general_path(pieces, sizes):
    """``feed_frame`` (the daemon's read of one frame at 400 Hz, values only) either gives the
    frame the general path gives, bit for bit, with the same state after it, or declines having
    changed nothing (then ``feed`` takes the bytes)."""
    data = b"".join(pieces)
    one, general = FrameDecoder(), _GeneralPathOnly()
    at, taken = 0, 0
    for size in sizes + [FRAME_BYTES] * (len(data) // FRAME_BYTES + 1):
        chunk, at = data[at:at + size], at + size
        before = (dict(one.totals), one.pending_bytes, one.locked, one.stuck)
        values = one.feed_frame(chunk)
        b = general.feed(chunk)
        if values is None:
            assert (dict(one.totals), one.pending_bytes, one.locked, one.stuck) == before
            a = one.feed(chunk)
            assert np.array_equal(a.readings.view(np.uint32), b.readings.view(np.uint32))
        else:
            taken += 1
            assert b.frames == 1 and not (b.invalid_frames or b.dropped_bytes or b.parse_errors or b.problems)
            assert np.array([values], np.float32).view(np.uint32).tobytes() == b.readings.view(np.uint32).tobytes()
            assert b.health == {"stuck": one.stuck, "locked": True}
        assert one.totals == general.totals and one.pending_bytes == general.pending_bytes
        assert one.stuck == general.stuck and one.locked == general.locked
    event(f"one-frame reads: {min(taken, 10)}{'+' if taken >= 10 else ''}")


@FUZZ
@given(st.floats(0.0, 1e7), st.one_of(st.none(), st.floats(-0.01, 0.05), st.floats(0.0, 1e7)), st.integers(1, 12),
       st.sampled_from([1 / 400, 0.0025, 1e-3, 0.1]))
def test_a_few_frames_get_the_same_timestamps_as_the_array_rule(t_arrival, since_last, n, period):
    """A read of a few frames spreads their times in plain floats (``ReskinSerial._spread``):
    the same numbers, bit for bit, as the numpy rule a big batch takes (the previous batch
    ended ``since_last`` s before this one arrived, within a few frames when it matters)."""
    from hw_daemons.reskin import driver

    few, general = ReskinSerial("loop://", frame_period=period), ReskinSerial("loop://", frame_period=period)
    few._last_t = general._last_t = -math.inf if since_last is None else t_arrival - since_last
    got = np.asarray(few._spread(t_arrival, n), np.float64)
    saved, driver._FEW = driver._FEW, 0
    try:
        want = general._spread(t_arrival, n)
    finally:
        driver._FEW = saved
    assert isinstance(want, np.ndarray) and np.array_equal(got.view(np.uint64), want.view(np.uint64))
    assert got[-1] == t_arrival and (n == 1 or (np.diff(got) >= 0).all())


@FUZZ
@given(st.lists(st.one_of(
    st.binary(max_size=200),
    st.sampled_from([b"\r\n", b"\t", b"1.5\t" * 20 + b"\r\n", b"nan\t" * 20 + b"\r\n", b"e\t" * 20 + b"\r\n",
                     b"-\t", b"1" * 5000]),
    st.lists(st.floats(-7000, 7000, width=32), min_size=20, max_size=20).map(
        lambda v: encode_ascii(np.array([v], np.float32)))), max_size=30),
    st.lists(st.integers(0, 10_000), max_size=12))
def test_ascii_decoder_never_raises_and_lets_only_valid_frames_out(pieces, cuts):
    data = b"".join(pieces)
    dec = AsciiFrameDecoder(skip_first_line=False)
    got = [dec.feed(c).readings for c in _chunks(data, cuts)]
    readings = np.concatenate(got) if got else np.empty((0, 20), np.float32)
    assert readings.shape[1:] == (20,) and not frame_health(readings)["bad"].any()
    assert dec.pending_bytes <= AsciiFrameDecoder.MAX_LINE_BYTES + 10_000


# -- the gripper ------------------------------------------------------------------

def _reference_acks(data: bytes) -> tuple[int, int]:
    """(ack lines, their bytes) by the plain rule: a whole line that is exactly '~'."""
    lines = [ln for ln in data.split(b"\n")[:-1] if len(ln) <= MAX_REPLY_LINE and ln.removesuffix(b"\r") == b"~"]
    return len(lines), sum(len(ln) + 1 for ln in lines)


@FUZZ
@given(st.lists(st.one_of(st.binary(max_size=40), st.sampled_from(
    [b"~\r\n", b"~\n", b"~", b"\r\n", b"~oops\r\n", b"MC dbg\r\n", b"~ \r\n", b"~~\r\n", b"x" * 300])),
    max_size=40), st.lists(st.integers(0, 5000), max_size=10))
def test_ack_parser_counts_exactly_the_ack_lines_in_any_chunking(pieces, cuts):
    data = b"".join(pieces)
    p = AckParser()
    acks = sum(p.feed(c) for c in _chunks(data, cuts))
    want, ack_bytes = _reference_acks(data)
    assert acks == want
    # every byte is in an ack line, counted as garbage, or in the line still open
    assert ack_bytes + p.garbage_bytes + p.pending_bytes == len(data)
    assert p.pending_bytes <= MAX_REPLY_LINE


@FUZZ
@given(st.binary(max_size=300))
def test_lin_actuator_decoding_raises_only_its_own_error(payload):
    try:
        msg = decode_lin_actuator(payload)
    except DeltaProtocolError:
        return
    assert isinstance(msg.id, int) and all(isinstance(v, float) for v in msg.joint_pos)


@FUZZ
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=6, max_size=6),
       st.lists(st.integers(0, 200), max_size=6))
def test_any_strokes_encode_to_a_frame_that_parses_back_or_are_refused(strokes, cuts):
    try:
        wire = encode_command(strokes)
    except DeltaProtocolError:
        assert not all(math.isfinite(s) for s in strokes)
        return
    parser = FrameParser()
    payloads = [p for c in _chunks(wire, cuts) for p in parser.feed(c)]
    assert len(payloads) == 1
    back = decode_lin_actuator(payloads[0]).joint_pos[:6]
    assert all(0.0002 - 1e-6 <= v <= 0.0998 + 1e-6 for v in back)


# -- the config loader --------------------------------------------------------------

def _keys() -> list[tuple[str, ...]]:
    import dataclasses

    out = [(name, f.name) for name, cls in SECTIONS.items() for f in dataclasses.fields(cls)]
    out += [("daemons", name, f.name) for name, cls in DAEMON_SECTIONS.items() for f in dataclasses.fields(cls)]
    return out


KEYS = _keys()
_text = st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=30)
_scalar = st.one_of(
    st.integers(-2**70, 2**70), st.integers(-5, 70_000),
    st.floats(allow_nan=True, allow_infinity=True), st.floats(-1, 1),
    st.booleans(), _text, st.sampled_from(["", "sim", "serial", "ascii", "INFO", "gray_towel", "tcp://127.0.0.1:1",
                                           "tcp://*:65536", "/tmp/x.log", "no/such/dir/x.log"]),
)
_value = st.one_of(_scalar, st.lists(_scalar, max_size=8), st.dictionaries(_text, _scalar, max_size=3))


_DEFAULTS = load_config().to_dict()


def _near(default):
    """Values close to a key's default, so that many configs load and the cross checks run."""
    if isinstance(default, bool):
        return st.booleans()
    if isinstance(default, int):
        return st.integers(max(default // 2, 0), default * 2 + 3)
    if isinstance(default, float):
        lo, hi = sorted((default * 0.5, default * 1.5)) if default else (-0.1, 0.1)
        return st.floats(lo, hi)
    if isinstance(default, str):
        return st.sampled_from([default, "sim", "serial", "opencv", "ascii", "DEBUG", "white_towel", ""])
    if isinstance(default, list):
        return st.tuples(*[_near(v) for v in default]).map(list)
    if isinstance(default, dict):
        return st.fixed_dictionaries({k: _near(v) for k, v in default.items()})
    return _value


def _entry(path):
    node = _DEFAULTS
    for part in path:
        node = node.get(part) if isinstance(node, dict) else None
    return st.tuples(st.just(path), _value if node is None else st.one_of(_near(node), _value))


def _nest(path: tuple[str, ...], value) -> dict:
    out: dict = value
    for part in reversed(path):
        out = {part: out}
    return out


def _deep_merge(a: dict, b: dict) -> dict:
    for k, v in b.items():
        a[k] = _deep_merge(a[k], v) if isinstance(a.get(k), dict) and isinstance(v, dict) else v
    return a


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                   HealthCheck.function_scoped_fixture])
@given(st.lists(st.sampled_from(KEYS + [("sim", "nope"), ("daemons", "camra", "x"), ("extra",)]).flatmap(_entry),
                min_size=1, max_size=4))
def test_config_loader_gives_a_config_or_one_clear_line(tmp_path_factory, entries):
    over: dict = {}
    for path, value in entries:
        _deep_merge(over, _nest(path, value))
    p = tmp_path_factory.mktemp("cfg") / "fuzz.toml"
    try:
        p.write_text(tomli_w.dumps(over))
    except (TypeError, ValueError):
        return                               # not expressible in TOML
    try:
        cfg = load_config(p)
    except ConfigError as exc:
        msg = str(exc)
        assert "fuzz.toml" in msg and "\n" not in msg and len(msg) < 400, msg
        event("ConfigError")
        return
    event("loaded")
    # a config that loads is usable: typed sections, ports in range, start inside the box
    assert cfg.limits.z_min <= cfg.sim.start[2] <= cfg.limits.z_max
    assert all(1 <= int(cfg.bind_endpoint(n, k).rsplit(":", 1)[1]) <= 65535
               for n in cfg.reachable_daemons for k in ("pub", "cmd") if cfg.bind_endpoint(n, k).startswith("tcp"))
    assert cfg.sim.speed > 0 and math.isfinite(cfg.sim.speed) and cfg.sim.seed >= 0


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.one_of(st.binary(max_size=200),
                 st.text(alphabet=string.printable, max_size=200).map(str.encode)))
def test_config_file_of_any_bytes_is_a_config_or_one_clear_line(tmp_path_factory, raw):
    p = tmp_path_factory.mktemp("cfg") / "raw.toml"
    p.write_bytes(raw)
    try:
        load_config(p)
    except ConfigError as exc:
        assert "raw.toml" in str(exc) and "\n" not in str(exc)


@FUZZ
@given(st.lists(st.tuples(st.lists(st.floats(width=32, allow_nan=False, allow_infinity=False), min_size=15, max_size=15),
                          st.lists(st.floats(10, 40, width=32), min_size=5, max_size=5)), min_size=1, max_size=8),
       st.lists(st.floats(allow_nan=False), min_size=16, max_size=16))
def test_a_few_frames_packed_straight_from_their_values_are_the_arrays_bytes(frames, times):
    """The daemon packs a few frames' checked values straight into the stream's data frame
    (``reskin.wire.packed_batch``): the same message, bit for bit, as the arrays give
    (``batch_arrays``), signed zeros and float32's subnormals and extremes included."""
    from hw_daemons import protocol as P
    from hw_daemons.reskin.wire import batch_arrays, packed_batch

    readings = np.empty((len(frames), 20), np.float32)
    for row, (b, t) in zip(readings, frames):
        row[0::4], row[[c for c in range(20) if c % 4]] = t, b
    dec = FrameDecoder()
    dec.feed(encode_binary(np.full((3, 20), 25.0, np.float32)))   # locked, as at 400 Hz
    decoded = dec.feed(encode_binary(readings))
    n = len(frames)
    t_mono, t_wall = np.array(times[:n]), np.array(times[8:8 + n])
    general = P.encode_stream("reskin", "reskin", 7, 1.0, 2.0, batch_arrays(decoded.readings, t_mono, t_wall), {"n": n})
    if decoded.values is None:   # a frame with more than 5 zeros: the general path counted it
        event("more than 5 zeros")
        assert decoded.invalid_frames
        return
    packed = P.encode_stream("reskin", "reskin", 7, 1.0, 2.0,
                             packed_batch(decoded.values, t_mono.tolist(), t_wall.tolist()), {"n": n})
    assert packed == general
    msg = P.StreamMessage.decode(packed)
    assert msg.arrays["b"].tobytes() == readings[:, [c for c in range(20) if c % 4]].tobytes()


@FUZZ
@given(st.lists(st.floats(width=32, allow_nan=False, allow_infinity=False), min_size=15, max_size=15),
       st.lists(st.floats(10, 40, width=32), min_size=5, max_size=5), st.floats(allow_nan=False),
       st.floats(allow_nan=False), st.integers(0, 2**64 - 1), st.integers(0, 2**64 - 1), st.booleans())
def test_a_reading_sent_on_its_own_is_the_same_message_as_a_batch_of_one(b, temp, t_mono, t_wall, seq, first, stuck):
    """The daemon's one-frame message (``reskin.wire.packed_one`` and ``one_reading_fields``,
    header written entry by entry): the same arrays, bit for bit, the same header and fields
    as the generic encoding of the batch's arrays and fields."""
    import msgpack

    from hw_daemons import protocol as P
    from hw_daemons.reskin.wire import batch_arrays, one_reading_fields, packed_one

    reading = np.empty((1, 20), np.float32)
    reading[0, 0::4], reading[0, [c for c in range(20) if c % 4]] = temp, b
    values = tuple(reading[0].tolist())
    fields = {"n": 1, "first_index": first,
              "health": {"stuck": stuck, "locked": True, "invalid_frames": 0, "dropped_bytes": 0}}
    general = P.encode_stream("reskin", "reskin", seq, t_mono, t_wall,
                              batch_arrays(reading, np.array([t_mono]), np.array([t_wall])), fields)
    one = P.encode_stream("reskin", "reskin", seq, t_mono, t_wall, packed_one(values, t_mono, t_wall),
                          one_reading_fields(first, stuck))
    assert one[0] == general[0] and one[2:] == general[2:]          # topic, data frame: the same bytes
    assert msgpack.unpackb(one[1]) == msgpack.unpackb(general[1])
    assert msgpack.unpackb(one[1])["fields"] == fields
    msg = P.StreamMessage.decode(one)
    assert (msg.seq, msg.t_mono, msg.t_wall) == (seq, t_mono, t_wall)
    assert msg.arrays["b"].tobytes() == reading[:, [c for c in range(20) if c % 4]].tobytes()
    assert msg.arrays["temp"].tobytes() == reading[:, 0::4].tobytes()
