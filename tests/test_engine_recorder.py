"""The ReSkin recorder: windows by message timestamps, gaps counted, bad batches refused."""

import threading

import numpy as np
import pytest

from station.recorder import Recorder
from station.rig import RigInterrupted


def batch(first, n, rate=400.0, t0=100.0):
    i = np.arange(first, first + n)
    t = t0 + i / rate
    b = np.repeat(i[:, None], 15, axis=1).astype(np.float32)
    return b, np.full((n, 5), 21.0, np.float32), t, t + 1.7e9


def test_window_is_cut_by_message_timestamps():
    rec = Recorder()
    for first in range(0, 800, 40):
        rec.feed(*batch(first, 40), first_index=first)
    w = rec.window(100.5, 101.0)
    assert len(w) == 200 and w.t_mono[0] >= 100.5 and w.t_mono[-1] < 101.0
    assert w.b[0, 0] == 200  # reading index 200 is at t = 100.5
    assert rec.received == 800 and rec.missed == 0


def test_window_cuts_the_batches_at_its_edges_and_keeps_every_field_aligned():
    rec = Recorder()
    for first in range(0, 800, 40):
        rec.feed(*batch(first, 40), first_index=first)
    w = rec.window(100.55, 100.95)              # inside batches 200-239 and 360-399
    assert len(w) == 160 and (w.t_start, w.t_end) == (100.55, 100.95)
    np.testing.assert_array_equal(w.b[:, 0], np.arange(220, 380))
    np.testing.assert_allclose(w.t_mono, 100 + np.arange(220, 380) / 400.0)
    np.testing.assert_allclose(w.t_wall - w.t_mono, 1.7e9)
    assert w.temp.shape == (160, 5)
    assert len(rec.window(99.0, 99.5)) == 0 and 40 <= len(rec.tail(0.1)) <= 41


def test_gaps_in_first_index_are_counted_and_shown_in_the_window():
    rec = Recorder()
    rec.feed(*batch(0, 40), first_index=0)
    rec.feed(*batch(80, 40), first_index=80)  # 40 readings never arrived
    assert rec.missed == 40
    w = rec.window(100.0, 100.3)
    assert len(w) == 80


def test_malformed_batch_is_counted_and_loses_nothing_good():
    rec = Recorder()
    rec.feed(*batch(0, 40), first_index=0)
    b, temp, t, tw = batch(40, 40)
    rec.feed(b[:, :14], temp, t, tw, first_index=40)
    assert rec.malformed == 1 and "(40, 14)" in rec.last_error
    assert len(rec.window(0, 1e9)) == 40


def test_ring_buffer_keeps_only_the_last_seconds():
    rec = Recorder(keep_s=1.0)
    for first in range(0, 4000, 100):
        rec.feed(*batch(first, 100), first_index=first)
    w = rec.window(0, 1e9)
    assert w.t_mono[-1] - w.t_mono[0] <= 1.0 + 0.25 + 1e-9


def test_record_waits_for_readings_from_now_on():
    rec = Recorder()
    rec.feed(*batch(0, 40), first_index=0)

    def stream():
        for first in range(40, 400, 40):
            rec.feed(*batch(first, 40), first_index=first)
    th = threading.Timer(0.05, stream)
    th.start()
    w = rec.record(0.45, timeout=2.0)
    th.join()
    assert 178 <= len(w) <= 180 and w.t_mono[0] > batch(0, 40)[2][-1]


def test_record_without_stream_returns_none_and_cancel_interrupts():
    rec = Recorder()
    assert rec.record(0.1, timeout=0.05) is None
    rec.feed(*batch(0, 40), first_index=0)
    cancel = threading.Event()
    cancel.set()
    with pytest.raises(RigInterrupted):
        rec.record(0.45, timeout=2.0, cancel=cancel)


def test_record_starts_no_earlier_than_the_command_that_ended_on_the_same_clock():
    rec = Recorder()
    rec.feed(*batch(0, 40), first_index=0)       # stream at t = 100.0975

    def stream():
        for first in range(40, 800, 40):
            rec.feed(*batch(first, 40), first_index=first)
    th = threading.Timer(0.05, stream)
    th.start()
    w = rec.record(0.45, timeout=2.0, not_before=100.5)   # the close replied at 100.5
    th.join()
    assert w.t_mono[0] >= 100.5 and len(w) == 180
    newest = rec.latest_t()
    th = threading.Timer(0.05, lambda: rec.feed(*batch(800, 80), first_index=800))
    th.start()
    w = rec.record(0.1, timeout=2.0, not_before=5.0)      # another clock: ignored
    th.join()
    assert w.t_mono[0] > newest and len(w) == 40


def test_tail_is_the_newest_seconds():
    rec = Recorder()
    assert len(rec.tail(1.0)) == 0
    for first in range(0, 800, 40):
        rec.feed(*batch(first, 40), first_index=first)
    t = rec.tail(0.5)
    assert t.t_mono[-1] == rec.latest_t() and t.b[-1, 0] == 799
    assert len(t) == 201  # readings 599..799: both ends of the half second


def test_stream_messages_without_their_arrays_are_counted_for_both_recorders():
    # the ReSkin and camera recorders share one message path (_StreamBuffer.feed_message)
    from hw_daemons.protocol import StreamMessage
    from station.recorder import FrameRecorder

    b, temp, t, tw = batch(0, 40)
    rec = Recorder()
    rec.feed_message(StreamMessage("reskin", "reskin", 0, 0.0, 0.0, {"b": b, "t_mono": t}, {"first_index": 0}))
    rec.feed_message(StreamMessage("reskin", "reskin", 1, 0.0, 0.0, {"b": b}, {}))
    rec.feed_message(StreamMessage("reskin", "reskin", 2, 0.0, 0.0, {"b": b, "t_mono": t}, {"first_index": "x"}))
    rec.feed_message(StreamMessage("arm", "franka", 0, 0.0, 0.0, {}, {}))            # not its stream
    assert rec.received == 40 and rec.malformed == 2
    cam = FrameRecorder()
    frame = np.zeros((4, 6, 3), np.uint8)
    cam.feed_message(StreamMessage("camera", "camera", 0, 0.0, 0.0, {"frame": frame, "t_mono": t[:1]}, {}))
    cam.feed_message(StreamMessage("camera", "camera", 1, 0.0, 0.0, {"t_mono": t[:1]}, {}))
    cam.feed_message(StreamMessage("hb.camera", "camera", 0, 0.0, 0.0, {}, {}))       # no liveness: ignored
    assert cam.received == 1 and cam.malformed == 1 and "missing arrays frame/t_mono" in cam.last_error
