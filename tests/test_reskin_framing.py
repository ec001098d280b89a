"""The ReSkin frame decoders, fed byte streams built from the real recordings."""

from __future__ import annotations

import numpy as np
import pytest

from hw_daemons.reskin.framing import (
    FRAME_BYTES,
    AsciiFrameDecoder,
    FrameDecoder,
    b_channels,
    encode_ascii,
    encode_binary,
    frame_health,
    make_decoder,
    temperatures,
)
from tests.mocks.fake_reskin import REAL_DATA, float_with_crlf, real_frames, shock_frames

pytestmark = pytest.mark.skipif(not REAL_DATA.exists(), reason="needs ../shared/data")


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32).view(np.uint32)


def feed_chunks(dec, data: bytes, seed: int = 0, max_chunk: int = 700) -> np.ndarray:
    rng = np.random.default_rng(seed)
    parts, i = [], 0
    while i < len(data):
        k = int(rng.integers(1, max_chunk))
        parts.append(dec.feed(data[i : i + k]).readings)
        i += k
    return np.concatenate(parts) if parts else np.empty((0, 20), np.float32)


def test_real_frames_decode_bit_identical_in_one_feed():
    frames = real_frames(5000)
    dec = FrameDecoder()
    out = dec.feed(encode_binary(frames))
    assert out.frames == 5000
    assert np.array_equal(bits(out.readings), bits(frames))
    assert dec.totals["dropped_bytes"] == 0 and dec.totals["parse_errors"] == 0
    assert dec.pending_bytes == 0


def test_any_chunking_gives_the_same_readings_and_keeps_the_partial_frame():
    frames = real_frames(3000, start=20000)
    data = encode_binary(frames)
    dec = FrameDecoder()
    got = feed_chunks(dec, data[:-30], seed=3)
    assert np.array_equal(bits(got), bits(frames[:-1]))
    assert dec.pending_bytes == FRAME_BYTES - 30
    last = dec.feed(data[-30:])
    assert np.array_equal(bits(last.readings), bits(frames[-1:]))


def test_binary_and_feature_order():
    frames = real_frames(10)
    assert np.array_equal(temperatures(frames), frames[:, [0, 4, 8, 12, 16]])
    assert np.array_equal(b_channels(frames)[:, :3], frames[:, 1:4])
    assert b_channels(frames).shape == (10, 15)


def test_joining_mid_stream_drops_only_the_partial_frame():
    frames = real_frames(200)
    dec = FrameDecoder()
    out = dec.feed(encode_binary(frames)[37:])
    assert np.array_equal(bits(out.readings), bits(frames[1:]))
    assert out.dropped_bytes == FRAME_BYTES - 37 and out.dropped_runs == 1


def test_garbage_between_frames_loses_no_good_frame_and_every_run_is_counted():
    rng = np.random.default_rng(7)
    frames = real_frames(1200, start=3000)
    groups = np.split(frames, np.sort(rng.choice(np.arange(3, 1197), 40, replace=False)))
    groups = [g for g in groups if len(g)]
    data, n_garbage, n_runs = b"", 0, 0
    for i, g in enumerate(groups):
        data += encode_binary(g)
        if i < len(groups) - 1 and len(groups[i + 1]) >= 3:
            junk = rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
            data += junk
            n_garbage += len(junk)
            n_runs += 1
    kept = np.concatenate(groups)
    dec = FrameDecoder()
    got = feed_chunks(dec, data, seed=1)
    assert np.array_equal(bits(got), bits(kept))
    assert dec.totals["dropped_bytes"] == n_garbage
    assert dec.totals["dropped_runs"] == n_runs


def test_truncated_frame_is_dropped_and_the_next_ones_kept():
    frames = real_frames(60)
    data = encode_binary(frames[:20]) + encode_binary(frames[20:21])[:50] + encode_binary(frames[21:])
    dec = FrameDecoder()
    out = dec.feed(data)
    assert np.array_equal(bits(out.readings), bits(np.delete(frames, 20, axis=0)))
    assert out.dropped_bytes == 50 and out.dropped_runs == 1 and out.parse_errors == 1


def test_crlf_bytes_inside_floats_do_not_fool_the_lock():
    # every frame carries a plausible Bx0 whose bytes are 0d 0a, so a
    # line-ending-only check sees a "frame end" 6 bytes into each frame
    frames = real_frames(300).copy()
    frames[:, 1] = float_with_crlf(-540.0, at=0)
    frames[:, 6] = float_with_crlf(2735.0, at=1)
    assert abs(float(frames[0, 1]) + 540.0) < 1.0
    data = encode_binary(frames)
    for start in (0, 3, 5, 6, 7, 40, 81):
        dec = FrameDecoder()
        got = feed_chunks(dec, data[start:], seed=start, max_chunk=200)
        skip = 0 if start == 0 else 1
        assert np.array_equal(bits(got), bits(frames[skip:])), start
        assert dec.totals["dropped_bytes"] == (FRAME_BYTES - start) % FRAME_BYTES


def test_static_shock_burst_is_counted_flagged_and_survived():
    good = real_frames(120, start=500)
    shock = shock_frames(40, seed=2)
    noise = np.random.default_rng(5).integers(0, 256, 333, dtype=np.uint8).tobytes()
    data = encode_binary(good[:60]) + encode_binary(shock[:20]) + noise + encode_binary(shock[20:]) \
        + encode_binary(good[60:])
    dec = FrameDecoder()
    got = feed_chunks(dec, data, seed=9)
    assert np.array_equal(bits(got), bits(good))
    t = dec.totals
    # the 20 shocked frames before the noise are framed, so counted as invalid,
    # not as dropped bytes; after the noise the decoder relocks on structure
    assert t["invalid_frames"] >= 20 + 12
    assert t["dropped_runs"] >= 1 and t["dropped_bytes"] >= 333
    assert t["dropped_bytes"] + t["invalid_frames"] * FRAME_BYTES == 333 + 40 * FRAME_BYTES


def test_health_reports_the_reason_of_each_invalid_frame():
    frames = real_frames(10).copy()
    frames[1, [1, 2, 3, 5, 6, 7]] = 0.0  # 6 exact zeros
    frames[2, 5] = np.inf
    frames[3, 8] = 45.0  # too hot
    frames[4, [1, 2, 3, 5]] = 0.0  # 4 zeros: still a good frame
    h = frame_health(frames)
    assert h["bad"].tolist() == [False, True, True, True] + [False] * 6
    out = FrameDecoder().feed(encode_binary(frames))
    assert out.frames == 7 and out.invalid_frames == 3
    assert (out.health["zeros"], out.health["nonfinite"], out.health["temp_range"]) == (1, 1, 1)


def test_stuck_stream_is_flagged_and_clears_when_readings_move():
    frames = np.repeat(real_frames(1), 80, axis=0)
    dec = FrameDecoder()
    assert not dec.feed(encode_binary(frames[:30])).health["stuck"]
    assert dec.feed(encode_binary(frames[30:])).health["stuck"]
    assert not dec.feed(encode_binary(real_frames(5, start=100))).health["stuck"]


@pytest.mark.parametrize("frames_per_feed", [1, 2, 3, 4, 5, 8, 9, 20])
def test_stuck_turns_on_at_the_same_reading_however_the_stream_is_fed(frames_per_feed):
    from hw_daemons.reskin.framing import STUCK_FRAMES

    moving = real_frames(7, start=900)
    frames = np.concatenate([moving[:4], np.repeat(moving[4:5], STUCK_FRAMES + 12, axis=0), moving[5:]])
    data = encode_binary(frames)
    for phase in range(frames_per_feed):
        dec = FrameDecoder()
        dec.feed(data[: (3 + phase) * FRAME_BYTES])      # locked, some frames in
        fed = 3 + phase
        while fed < len(frames):
            k = min(frames_per_feed, len(frames) - fed)
            out = dec.feed(data[fed * FRAME_BYTES : (fed + k) * FRAME_BYTES])
            fed += k
            run = 1                                     # identical readings at the end of what was fed
            while run < fed and np.array_equal(frames[fed - 1 - run], frames[fed - 1]):
                run += 1
            assert out.health["stuck"] == (run >= STUCK_FRAMES), (phase, fed, run)


def test_a_locked_stream_read_frame_by_frame_takes_no_numpy_pass(monkeypatch):
    # the 400 Hz steady state (one frame per read) is decoded by FrameDecoder._feed_few;
    # tests/test_fuzz_devices.py proves it decodes exactly as the general path
    frames = real_frames(200, start=500)
    data = encode_binary(frames)
    dec = FrameDecoder()
    first = dec.feed(data[: 10 * FRAME_BYTES]).readings
    assert dec.locked

    def general_path(*args):
        raise AssertionError("a good frame went through the numpy path")

    monkeypatch.setattr(FrameDecoder, "_decode_aligned", staticmethod(general_path))
    rest = [dec.feed(data[i : i + FRAME_BYTES]) for i in range(10 * FRAME_BYTES, len(data), FRAME_BYTES)]
    got = np.concatenate([first] + [r.readings for r in rest])
    assert np.array_equal(bits(got), bits(frames))
    assert dec.totals["frames"] == 200 and all(r.health == {"stuck": False, "locked": True} for r in rest)


def test_one_frame_reads_give_each_frame_once_and_decline_a_chunk_that_is_no_whole_frame():
    # feed_frame: the daemon's read of one frame at 400 Hz (values only, no arrays)
    frames = real_frames(40, start=700)
    data = encode_binary(frames)
    dec = FrameDecoder()
    assert dec.feed_frame(data[:FRAME_BYTES]) is None            # not locked yet: feed finds the lock
    got = list(dec.feed(data[: 10 * FRAME_BYTES]).readings)
    for i in range(10, 30):
        values = dec.feed_frame(data[i * FRAME_BYTES:(i + 1) * FRAME_BYTES])
        assert values is not None
        got.append(np.array(values, np.float32))
    half = 30 * FRAME_BYTES + FRAME_BYTES // 2
    got += list(dec.feed(data[30 * FRAME_BYTES:half]).readings)   # half a frame held back
    # with bytes held back, even a whole good frame is no frame of the stream: declined, nothing changed
    totals = dict(dec.totals)
    assert dec.feed_frame(data[35 * FRAME_BYTES:36 * FRAME_BYTES]) is None
    assert dec.totals == totals and dec.pending_bytes == FRAME_BYTES // 2
    got += list(dec.feed(data[half:]).readings)
    assert np.array_equal(bits(np.array(got)), bits(frames)) and dec.totals["frames"] == 40


def test_reset_counts_held_back_bytes_and_relocks():
    frames = real_frames(20)
    data = encode_binary(frames)
    dec = FrameDecoder()
    dec.feed(data[: 4 * FRAME_BYTES + 18])
    assert dec.reset() == 18
    out = dec.feed(data[3 * FRAME_BYTES :])
    assert np.array_equal(bits(out.readings), bits(frames[3:]))


# -- ASCII -----------------------------------------------------------------


def test_ascii_decodes_to_binary_order_within_the_printed_precision():
    frames = real_frames(2000, start=7000)
    dec = AsciiFrameDecoder(skip_first_line=False)
    got = feed_chunks(dec, encode_ascii(frames), seed=4, max_chunk=900)
    assert got.shape == frames.shape
    assert np.abs(got - frames).max() <= 0.0051
    # temperature is first in binary order although last on an ASCII line
    assert np.allclose(got[:, 0], frames[:, 0], atol=0.006)


def test_ascii_line_fields_are_reordered():
    line = b"\t".join(f"{v:.2f}".encode() for v in range(11, 31)) + b"\t\r\n"
    out = AsciiFrameDecoder(skip_first_line=False).feed(line)
    # chip 0 prints x=11, y=12, z=13, t=14
    assert out.readings[0, :4].tolist() == [14.0, 11.0, 12.0, 13.0]


def test_ascii_malformed_lines_are_counted_and_good_ones_kept():
    frames = real_frames(50)
    lines = encode_ascii(frames).split(b"\r\n")[:-1]
    bad = [b"12.30\tabc\t", b"1.00\t" * 19, b"", b"1.00\t\t" * 10, b"1..2\t" * 20]
    stream = b"\r\n".join(lines[:20] + bad + lines[20:]) + b"\r\n"
    dec = AsciiFrameDecoder(skip_first_line=False)
    out = dec.feed(stream)
    assert out.frames == 50
    assert np.abs(out.readings - frames).max() <= 0.0051
    assert out.parse_errors == len(bad)
    assert out.dropped_runs == 1
    assert out.dropped_bytes == sum(len(b) + 2 for b in bad)


def test_ascii_first_line_after_joining_is_dropped_not_misread():
    frames = real_frames(30)
    dec = AsciiFrameDecoder()
    out = dec.feed(encode_ascii(frames)[5:])  # a cut line can look well formed
    assert np.abs(out.readings - frames[1:]).max() <= 0.0051
    assert out.parse_errors == 0 and out.dropped_runs == 1


def test_ascii_holds_no_more_than_a_line_after_a_line_end():
    # CI's fuzz case: a line end, then 15,000 digits with no line end in one feed.
    # The tail after the last line end was kept whole, past MAX_LINE_BYTES.
    dec = AsciiFrameDecoder(skip_first_line=False)
    out = dec.feed(b"\n" + b"1" * 15_000)
    assert dec.pending_bytes <= AsciiFrameDecoder.MAX_LINE_BYTES
    assert dec.totals["dropped_bytes"] + dec.pending_bytes == 15_001
    assert out.parse_errors == 2   # the empty line and the overlong tail
    frames = real_frames(10)   # and the stream recovers at the next line
    out = dec.feed(b"\r\n" + encode_ascii(frames))
    assert out.frames == 10 and np.abs(out.readings - frames).max() <= 0.0051


def test_make_decoder_rejects_unknown_format():
    assert make_decoder("ascii").format == "ascii"
    with pytest.raises(ValueError, match="binary' or 'ascii"):
        make_decoder("hex")


def test_random_insertions_and_cuts_never_invent_a_reading_and_keep_intact_runs():
    # bytes inserted or lost anywhere, inside frames too.  (A same-length
    # overwrite inside a frame can't be seen without a checksum, which the
    # firmware doesn't send; only the health rules catch those.)
    rng = np.random.default_rng(11)
    frames = real_frames(3000, start=15000)
    data = encode_binary(frames)
    hit = np.zeros(len(frames), bool)
    cuts = np.sort(rng.choice(len(data), 40, replace=False))
    parts, prev = [], 0
    for pos in cuts:
        parts.append(data[prev:pos])
        if rng.random() < 0.5:
            parts.append(rng.integers(0, 256, int(rng.integers(1, 120)), dtype=np.uint8).tobytes())
            hit[pos // FRAME_BYTES] = True  # the frame the insertion splits (if any)
            prev = pos
        else:
            k = int(rng.integers(1, 120))
            hit[pos // FRAME_BYTES : (pos + k - 1) // FRAME_BYTES + 1] = True
            prev = pos + k
    parts.append(data[prev:])
    dec = FrameDecoder()
    got = feed_chunks(dec, b"".join(parts), seed=2)
    # Nothing made up.  What can't be told apart without a checksum: a cut
    # that joins the head of one frame to the tail of the next (82 bytes,
    # well framed), or a garbage head that passes every rule.  Such a
    # reading is still within a few uT / deg C of a real one.
    known = {row.tobytes() for row in bits(frames)}
    unknown = [row for row in got if bits(row[None]).tobytes() not in known]
    assert len(unknown) <= 3
    for row in unknown:
        assert np.abs(frames - row).max(axis=1).min() <= 20.0
    # every frame in a run of >= 3 untouched frames survives
    run_ok = np.zeros(len(frames), bool)
    i = 0
    while i < len(frames):
        j = i
        while j < len(frames) and not hit[j]:
            j += 1
        if j - i >= 3:
            run_ok[i:j] = True
        i = max(j, i + 1)
    kept = {row.tobytes() for row in got}
    assert all(frames[i].tobytes() in kept for i in np.flatnonzero(run_ok))


def test_endless_garbage_keeps_memory_bounded():
    dec = FrameDecoder()
    rng = np.random.default_rng(0)
    for _ in range(50):
        out = dec.feed(rng.integers(0, 256, 10_000, dtype=np.uint8).tobytes())
        assert out.frames == 0
    assert dec.pending_bytes <= 8 * FRAME_BYTES
    assert dec.totals["dropped_runs"] == 1
    assert dec.totals["dropped_bytes"] + dec.pending_bytes == 500_000


def test_a_few_exact_zeros_per_frame_are_fine():
    frames = real_frames(40).copy()
    frames[np.arange(40), 1 + (np.arange(40) % 3)] = 0.0  # one zero in every frame
    frames[5, [1, 2, 3, 5, 6]] = 0.0  # five in one: still the limit
    out = FrameDecoder().feed(encode_binary(frames))
    assert out.frames == 40 and out.invalid_frames == 0 and out.problems == []


# -- streams that once made the lock search slow (issue 9, item 8) ----------


def test_lock_candidates_are_judged_in_bulk_not_one_python_call_each(monkeypatch):
    # A \r\n-only stream has a lock candidate at every other byte; judging
    # each with its own _plausible call made it decode at 67 kB/s.  The speed
    # itself is measured in bench/bench_reskin_decode.py; here, the cause.
    import hw_daemons.reskin.framing as framing

    calls = []
    real = framing._plausible
    monkeypatch.setattr(framing, "_plausible", lambda v: calls.append(1) or real(v))
    dec = FrameDecoder()
    data = b"\r\n" * 32768
    for i in range(0, len(data), 4096):
        assert dec.feed(data[i : i + 4096]).frames == 0
    assert len(calls) <= 16          # was ~900 per 2 KB searched
    assert dec.pending_bytes <= 9 * FRAME_BYTES   # a structural lock needs 8 frames + 1 to judge
    assert dec.totals["dropped_bytes"] + dec.pending_bytes == len(data)


@pytest.mark.parametrize("every", [3, 4])
def test_a_junk_byte_every_few_frames_loses_no_frame(every):
    # the lock is lost and found again every few frames: every frame still comes out
    frames = real_frames(600, start=2000)
    data = b"".join(encode_binary(frames[k : k + every]) + b"\x00" for k in range(0, len(frames), every))
    dec = FrameDecoder()
    got = feed_chunks(dec, data, seed=every, max_chunk=4096)
    assert np.array_equal(bits(got), bits(frames))
    junk = -(-len(frames) // every)
    assert dec.totals["dropped_bytes"] + dec.pending_bytes == junk   # the last junk byte waits
